//! The heads' weights loader as a whole: the contract's tensor list, the whole-file check (every missing, unexpected and wrongly shaped tensor named at once), `history_embedder` tolerated, and a checkpoint exported by `tools/export_hvla_checkpoint.py` through the real load path.
//!
//! Variants of the parity fixture's weights (`tests/fixtures/hvla_heads/`, the reference script's
//! random state dict with CogACT key names under `kam.` / `mpm.`) are written as real safetensors
//! files, so [`HvlaHeads::load`] checks them from the file header as it would a real checkpoint.
#![cfg(feature = "heads")]

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use hvla_policy::DualVector;
use hvla_policy::contract::ModelContract;
use hvla_policy::hvla::weights::{self, NamedShape, WeightMap};
use hvla_policy::hvla::{Engine, HeadsError, HeadsQuery, HvlaHeads};

fn heads_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hvla_heads")
}

fn exported_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hvla_weights/exported_tiny.safetensors")
}

fn contract() -> ModelContract {
    ModelContract::from_path(&heads_dir().join("model_contract.json")).expect("fixture contract")
}

fn fixture_tensors() -> HashMap<String, Tensor> {
    candle_core::safetensors::load(heads_dir().join("weights.safetensors"), &Device::Cpu).expect("weights.safetensors")
}

/// Writes `tensors` as a safetensors file under this test target's scratch directory.
fn write(name: &str, tensors: &HashMap<String, Tensor>) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("hvla_weights");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.safetensors"));
    candle_core::safetensors::save(tensors, &path).unwrap();
    path
}

fn zeros(shape: &[usize]) -> Tensor {
    Tensor::zeros(shape, DType::F32, &Device::Cpu).unwrap()
}

type Mismatch = (Vec<NamedShape>, Vec<NamedShape>, Vec<(String, Vec<usize>, Vec<usize>)>);

/// Loads `path` through the real path (header check, then the heads) and returns the mismatch.
fn mismatch_of(path: &Path) -> (Mismatch, String) {
    match HvlaHeads::load(&contract(), path, Engine::Cpu) {
        Err(e @ HeadsError::WeightsMismatch { .. }) => {
            let text = e.to_string();
            let HeadsError::WeightsMismatch { missing, unexpected, wrong_shape } = e else { unreachable!() };
            ((missing, unexpected, wrong_shape), text)
        }
        Err(e) => panic!("expected a WeightsMismatch, got: {e}"),
        Ok(_) => panic!("{} loaded; expected a WeightsMismatch", path.display()),
    }
}

fn s(key: &str) -> String {
    key.to_string()
}

#[test]
fn the_expected_list_is_exactly_what_the_heads_read() {
    let k = contract();
    let expected = weights::expected_tensors(&k).unwrap();
    let keys: BTreeSet<&str> = expected.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys.len(), expected.len(), "no key listed twice");
    // The tiny heads: each DiT has 4 embedder linears, 4 per block × 2 blocks, the final layer
    // (26 tensors with the biases) plus uncondition and positional_embedding; KAM's state MLP has 2
    // layers, MPM's mask and state+key MLPs 2 each and one shared wrist projector.
    assert_eq!(expected.len(), (28 + 4) + (28 + 4 + 4 + 2));
    let mut map = WeightMap::from_tensors(fixture_tensors());
    HvlaHeads::from_contract(&k, &mut map, Engine::Cpu).unwrap();
    let read: BTreeSet<&str> = map.read_keys().iter().map(String::as_str).collect();
    assert_eq!(read, keys, "the list and the loader name the same tensors");
    for (key, shape) in &expected {
        assert_eq!(map.dims(key).as_deref(), Some(&shape[..]), "{key}");
    }
    // What the reference file holds beyond the list is CogACT's unused history_embedder only.
    let extra: Vec<String> = map.shapes().into_iter().map(|(k, _)| k).filter(|k| !keys.contains(k.as_str())).collect();
    assert_eq!(extra.len(), 4, "{extra:?}");
    assert!(extra.iter().all(|k| weights::is_tolerated(k) && k.contains(".net.history_embedder.")), "{extra:?}");
}

#[test]
fn a_missing_key_is_named_with_the_shape_it_should_have() {
    let mut t = fixture_tensors();
    t.remove("mpm.net.blocks.1.attn.qkv.weight").unwrap();
    let ((missing, unexpected, wrong), text) = mismatch_of(&write("missing", &t));
    assert_eq!(missing, vec![(s("mpm.net.blocks.1.attn.qkv.weight"), vec![96, 32])]);
    assert!(unexpected.is_empty() && wrong.is_empty());
    assert!(text.contains("1 missing, 0 unexpected, 0 with another shape"), "{text}");
    assert!(text.contains("missing     `mpm.net.blocks.1.attn.qkv.weight` [96, 32]"), "{text}");
    assert!(text.contains("tools/export_hvla_checkpoint.py"), "says what to do: {text}");
}

#[test]
fn an_extra_key_is_named() {
    // A separate right-wrist projector: a layout the contract (one shared projector) does not describe.
    let mut t = fixture_tensors();
    t.insert(s("mpm.encoders.wrist_projector_right.weight"), zeros(&[16, 40]));
    let ((missing, unexpected, wrong), text) = mismatch_of(&write("extra", &t));
    assert_eq!(unexpected, vec![(s("mpm.encoders.wrist_projector_right.weight"), vec![16, 40])]);
    assert!(missing.is_empty() && wrong.is_empty());
    assert!(text.contains("unexpected  `mpm.encoders.wrist_projector_right.weight` [16, 40]"), "{text}");
}

#[test]
fn a_wrong_shape_is_named_with_both_shapes() {
    // The §1.3 trap: an uncondition over the cognition block only, where the contract says the
    // whole condition (128) is nulled.
    let mut t = fixture_tensors();
    t.insert(s("mpm.net.z_embedder.uncondition"), zeros(&[1, 48]));
    let ((missing, unexpected, wrong), text) = mismatch_of(&write("wrong_shape", &t));
    assert_eq!(wrong, vec![(s("mpm.net.z_embedder.uncondition"), vec![1, 128], vec![1, 48])]);
    assert!(missing.is_empty() && unexpected.is_empty());
    assert!(
        text.contains(
            "wrong shape `mpm.net.z_embedder.uncondition`: [1, 48] in the file, the contract implies [1, 128]"
        ),
        "{text}"
    );
    assert!(text.contains("uncondition_shape"), "points at the contract fields: {text}");
}

#[test]
fn all_three_at_once_are_all_named_from_the_header_and_from_a_map() {
    let mut t = fixture_tensors();
    t.remove("kam.encoders.state_mlp.2.bias").unwrap();
    t.remove("mpm.net.final_layer.linear.weight").unwrap();
    t.insert(s("kam.net.blocks.2.attn.qkv.weight"), zeros(&[96, 32]));
    t.insert(s("kam.net.positional_embedding"), zeros(&[17, 32]));
    t.insert(s("mpm.net.x_embedder.linear.weight"), zeros(&[32, 7]));
    let ((missing, unexpected, wrong), text) = mismatch_of(&write("all_three", &t));
    // Missing in load order (KAM first), unexpected sorted, wrong shapes in load order.
    assert_eq!(
        missing,
        vec![(s("kam.encoders.state_mlp.2.bias"), vec![16]), (s("mpm.net.final_layer.linear.weight"), vec![14, 32])]
    );
    assert_eq!(unexpected, vec![(s("kam.net.blocks.2.attn.qkv.weight"), vec![96, 32])]);
    assert_eq!(
        wrong,
        vec![
            (s("kam.net.positional_embedding"), vec![2, 32], vec![17, 32]),
            (s("mpm.net.x_embedder.linear.weight"), vec![32, 14], vec![32, 7]),
        ]
    );
    println!("{text}");
    assert!(text.contains("2 missing, 1 unexpected, 2 with another shape"), "{text}");
    for key in [
        "kam.encoders.state_mlp.2.bias",
        "mpm.net.final_layer.linear.weight",
        "kam.net.blocks.2.attn.qkv.weight",
        "kam.net.positional_embedding",
        "mpm.net.x_embedder.linear.weight",
    ] {
        assert!(text.contains(key), "{key} named: {text}");
    }
    // The same list when the tensors are already in memory (`from_contract` on a map).
    let e = HvlaHeads::from_contract(&contract(), &mut WeightMap::from_tensors(t), Engine::Cpu).unwrap_err();
    assert_eq!(e.to_string(), text);
}

#[test]
fn history_embedder_is_tolerated_under_a_heads_dit_only() {
    let k = contract();
    // The reference file carries it (as CogACT checkpoints do) and loads.
    HvlaHeads::load(&k, &heads_dir().join("weights.safetensors"), Engine::Cpu).unwrap();
    // Without it, and with a shape nothing checks (it is never read), it loads too.
    let mut t = fixture_tensors();
    t.retain(|k, _| !k.contains("history_embedder"));
    HvlaHeads::load(&k, &write("no_history", &t), Engine::Cpu).unwrap();
    t.insert(s("mpm.net.history_embedder.linear.weight"), zeros(&[32, 7]));
    HvlaHeads::load(&k, &write("history_7d", &t), Engine::Cpu).unwrap();
    // Outside a head's `net.` it is just an unknown tensor.
    t.insert(s("kam.history_embedder.linear.weight"), zeros(&[32, 14]));
    let ((_, unexpected, _), _) = mismatch_of(&write("history_outside", &t));
    assert_eq!(unexpected, vec![(s("kam.history_embedder.linear.weight"), vec![32, 14])]);
}

#[test]
fn an_unexported_cogact_dict_gets_the_prefix_hint() {
    // KAM's keys without their `kam.` prefix: CogACT's own `net.*` names, not exported.
    let t: HashMap<String, Tensor> = fixture_tensors()
        .into_iter()
        .map(|(k, v)| (k.strip_prefix("kam.").map(str::to_string).unwrap_or(k), v))
        .collect();
    let ((missing, unexpected, _), text) = mismatch_of(&write("unprefixed", &t));
    assert_eq!(missing.len(), 32, "every KAM tensor");
    assert!(unexpected.iter().any(|(k, _)| k == "net.x_embedder.linear.weight"), "{unexpected:?}");
    assert!(
        unexpected.iter().any(|(k, _)| k.starts_with("net.history_embedder")),
        "tolerated only under a head's prefix"
    );
    assert!(text.contains("--kam-prefix"), "{text}");
}

#[test]
fn a_file_that_is_not_safetensors_is_named() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("hvla_weights");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("not_safetensors.safetensors");
    std::fs::write(&path, b"\xff\xff\xff\xff\xff\xff\xff\xffPK zip, not safetensors").unwrap();
    let e = HvlaHeads::load(&contract(), &path, Engine::Cpu).unwrap_err();
    assert!(matches!(&e, HeadsError::WeightsFile { path: p, .. } if p.ends_with("not_safetensors.safetensors")), "{e}");
    let e = HvlaHeads::load(&contract(), &dir.join("absent.safetensors"), Engine::Cpu).unwrap_err();
    assert!(e.to_string().contains("absent.safetensors") && e.to_string().contains("cannot open"), "{e}");
}

#[test]
fn the_exported_reference_checkpoint_loads_and_answers_like_the_reference() {
    // `tools/export_hvla_checkpoint.py --self-test` exported the reference state dict, nested as a
    // CogACT `{"model": {...}}` checkpoint with other groups beside the heads: the result is the
    // reference tensors, bit for bit, under hvla's names, history_embedder dropped.
    let path = exported_path();
    let exported = candle_core::safetensors::load(&path, &Device::Cpu).expect("exported_tiny.safetensors");
    let reference = fixture_tensors();
    let mut want: Vec<&String> = reference.keys().filter(|k| !k.contains("history_embedder")).collect();
    let mut got: Vec<&String> = exported.keys().collect();
    want.sort();
    got.sort();
    assert_eq!(got, want);
    for key in want {
        let (a, b) = (&exported[key], &reference[key]);
        assert_eq!(a.dtype(), DType::F32, "{key} exported as f32");
        assert_eq!(a.dims(), b.dims(), "{key}");
        let (a, b): (Vec<f32>, Vec<f32>) =
            (a.flatten_all().unwrap().to_vec1().unwrap(), b.flatten_all().unwrap().to_vec1().unwrap());
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{key} values");
    }
    // The real load path (header check, heads), then one query: the same answer as the reference
    // weights give.
    let k = contract();
    let heads = HvlaHeads::load(&k, &path, Engine::Cpu).expect("the exported file loads");
    let reference_heads = HvlaHeads::load(&k, &heads_dir().join("weights.safetensors"), Engine::Cpu).unwrap();
    let state: DualVector = core::array::from_fn(|i| if i % 7 == 6 { 1.0 } else { 0.1 * i as f64 - 0.3 });
    let cognition: Vec<f32> = (0..48).map(|i| (i as f32 * 0.37).sin()).collect();
    let cls: Vec<f32> = (0..24).map(|i| (i as f32 * 0.11).cos()).collect();
    let patches: Vec<f32> = (0..6 * 40).map(|i| (i as f32 * 0.05).sin()).collect();
    let q = HeadsQuery { state, cognition: &cognition, dino_cls: &cls, wrist_patches: [Some(&patches), None] };
    let noise_key: Vec<f32> = (0..14).map(|i| (i as f32 * 0.7).sin()).collect();
    let noise_chunk: Vec<f32> = (0..16 * 14).map(|i| (i as f32 * 0.3).cos()).collect();
    let out = heads.query_with_noise(&q, &noise_key, &noise_chunk).unwrap();
    let want = reference_heads.query_with_noise(&q, &noise_key, &noise_chunk).unwrap();
    assert!(out.chunk_normalized.iter().all(|v| v.is_finite()));
    assert_eq!(out, want);
}
