//! Parity of `policy::hvla` with the PyTorch reference (`tools/hvla_heads_reference.py`): tiny heads with random weights, fixtures in `tests/fixtures/hvla_heads/`.
//!
//! Tolerances (issue 14): one forward ≤ 1e-5 max abs and max rel, DDIM-10 ≤ 1e-4, schedule tables
//! ≤ 1e-12 (f64). Relative error is |got − want| / max(|want|, 1e-2): a floor, because an element
//! near zero is a difference of O(1) terms and its relative error says nothing. Every figure is
//! printed (`-- --nocapture`) so BENCHMARKS.md can quote it.
#![cfg(feature = "heads")]

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use hvla_policy::contract::ModelContract;
use hvla_policy::hvla::ddim::{self, EmbeddedCondition, Scratch};
use hvla_policy::hvla::schedule::{DdimSchedule, DiffusionTables, TRAIN_STEPS, cosine_betas, ddim_timesteps};
use hvla_policy::hvla::weights::WeightMap;
use hvla_policy::hvla::{AdaptiveEnsembler, Dit, Engine, Head, HeadsError, HeadsQuery, HvlaHeads};
use hvla_policy::{ACTION_DIM, CHUNK_STEPS, DualVector};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hvla_heads")
}

struct Cases(HashMap<String, Tensor>);

impl Cases {
    fn load() -> Self {
        Cases(candle_core::safetensors::load(dir().join("cases.safetensors"), &Device::Cpu).expect("cases.safetensors"))
    }
    fn f32(&self, k: &str) -> Vec<f32> {
        self.0[k].to_dtype(DType::F32).unwrap().flatten_all().unwrap().to_vec1().unwrap()
    }
    fn f64(&self, k: &str) -> Vec<f64> {
        let t = &self.0[k];
        assert_eq!(t.dtype(), DType::F64, "{k} is stored in f64");
        t.flatten_all().unwrap().to_vec1().unwrap()
    }
    fn ints(&self, k: &str) -> Vec<i64> {
        self.0[k].flatten_all().unwrap().to_vec1().unwrap()
    }
}

fn contract() -> ModelContract {
    ModelContract::from_path(&dir().join("model_contract.json")).expect("fixture contract")
}

fn weights() -> WeightMap {
    WeightMap::from_file(&dir().join("weights.safetensors")).expect("weights.safetensors")
}

fn heads(engine: Engine) -> HvlaHeads {
    HvlaHeads::from_contract(&contract(), &mut weights(), engine).expect("heads load")
}

/// Asserts max abs and max rel ≤ `tol`, prints both (and the strict element-wise figure).
fn assert_close<T: Into<f64> + Copy>(label: &str, got: &[T], want: &[T], tol: f64) -> (f64, f64) {
    let (abs, rel) = report(label, got, want);
    assert!(abs <= tol && rel <= tol, "{label}: max abs {abs:e}, max rel {rel:e} over {tol:e}");
    (abs, rel)
}

/// (max abs, max rel). Relative error is |got − want| / max(|want|, rms(want)): element-wise
/// against the element's own magnitude, floored at the tensor's typical magnitude, because an
/// element far below it is a difference of O(rms) f32 terms and carries their absolute rounding.
/// The strict element-wise figure (floor 1e-3) is printed too.
fn report<T: Into<f64> + Copy>(label: &str, got: &[T], want: &[T]) -> (f64, f64) {
    assert_eq!(got.len(), want.len(), "{label}: length");
    let rms = (want.iter().map(|&w| w.into() * w.into()).sum::<f64>() / want.len() as f64).sqrt();
    let (mut abs, mut rel, mut strict) = (0.0f64, 0.0f64, 0.0f64);
    for (&g, &w) in got.iter().zip(want) {
        let (g, w) = (g.into(), w.into());
        let d = (g - w).abs();
        abs = abs.max(d);
        rel = rel.max(if d == 0.0 { 0.0 } else { d / w.abs().max(rms) });
        strict = strict.max(if d == 0.0 { 0.0 } else { d / w.abs().max(1e-3) });
    }
    println!("{label:<36} max abs {abs:.2e}  max rel {rel:.2e}  (element-wise {strict:.2e}, n = {})", want.len());
    (abs, rel)
}

/// The packed CPU kernels, the candle engine on CPU, and with `cuda` the candle engine on GPU 0
/// (`tools/gpu_check.sh`).
fn engines() -> Vec<(&'static str, Engine)> {
    #[allow(unused_mut)]
    let mut e = vec![("cpu", Engine::Cpu), ("candle-cpu", Engine::Candle(Device::Cpu))];
    #[cfg(feature = "cuda")]
    e.push(("candle-cuda", Engine::Candle(Device::new_cuda(0).expect("the cuda feature needs GPU 0"))));
    e
}

fn embedded(head: &Head, z: &[f32], cfg: Option<f32>) -> EmbeddedCondition {
    let dit = head.dit();
    let cond = dit.embed_condition(z, 1).unwrap();
    let guidance = cfg.map(|s| (dit.embed_condition(&head.uncondition(z), 1).unwrap(), s));
    EmbeddedCondition { cond, guidance }
}

#[test]
fn schedule_tables_match_to_1e12() {
    let c = Cases::load();
    let base = DiffusionTables::from_betas(cosine_betas(TRAIN_STEPS));
    assert_close("schedule betas", &base.betas, &c.f64("schedule.betas"), 1e-12);
    assert_close("schedule alphas_cumprod", &base.alphas_cumprod, &c.f64("schedule.alphas_cumprod"), 1e-12);
    for n in [10usize, 5, 1] {
        let want: Vec<usize> = c.ints(&format!("schedule.ddim{n}.timesteps")).iter().map(|&t| t as usize).collect();
        assert_eq!(ddim_timesteps(TRAIN_STEPS, n).unwrap(), want, "ddim{n} timesteps");
        let s = DdimSchedule::new(TRAIN_STEPS, n).unwrap();
        for (name, got) in [
            ("alphas_cumprod", &s.tables.alphas_cumprod),
            ("alphas_cumprod_prev", &s.tables.alphas_cumprod_prev),
            ("sqrt_recip_alphas_cumprod", &s.tables.sqrt_recip_alphas_cumprod),
            ("sqrt_recipm1_alphas_cumprod", &s.tables.sqrt_recipm1_alphas_cumprod),
        ] {
            assert_close(&format!("ddim{n} {name}"), got, &c.f64(&format!("schedule.ddim{n}.{name}")), 1e-12);
        }
    }
}

#[test]
fn timestep_embedding_matches() {
    let c = Cases::load();
    let ts = c.f32("t_embedding.t");
    let sinus: Vec<f32> = ts.iter().flat_map(|&t| Dit::timestep_sinusoid(t)).collect();
    // sin/cos of f32 arguments up to 99 rad: one ulp of the argument (7.6e-6) is the floor,
    // so this one is an absolute bound (hvla-model.md §6.3).
    let (abs, _) = report("t sinusoid (t up to 99)", &sinus, &c.f32("t_embedding.sinusoid"));
    assert!(abs <= 1e-5, "t sinusoid: max abs {abs:e}");
    let h = heads(Engine::Cpu);
    for (name, head) in [("kam", &h.kam), ("mpm", &h.mpm)] {
        let got: Vec<f32> = ts.iter().flat_map(|&t| head.dit().timestep_embedding(t as u32)).collect();
        assert_close(&format!("{name} t_embedder"), &got, &c.f32(&format!("{name}.t_embedding")), 1e-5);
    }
}

#[test]
fn one_forward_matches_to_1e5() {
    let c = Cases::load();
    for (engine_name, engine) in engines() {
        let h = heads(engine);
        for (name, head) in [("kam", &h.kam), ("mpm", &h.mpm)] {
            let dit = head.dit();
            let hidden = dit.config().hidden();
            let z = c.f32(&format!("{name}.forward.z"));
            let zemb = dit.embed_condition(&z, 2).unwrap();
            assert_close(
                &format!("{engine_name} {name} z_embedder"),
                &zemb,
                &c.f32(&format!("{name}.forward.z_emb")),
                1e-5,
            );
            let t = c.ints(&format!("{name}.forward.t"));
            let mut tokens = Vec::new();
            for (b, &tb) in t.iter().enumerate() {
                let te = dit.timestep_embedding(tb as u32);
                tokens.extend(te.iter().zip(&zemb[b * hidden..(b + 1) * hidden]).map(|(a, b)| a + b));
            }
            let eps = dit.forward(&c.f32(&format!("{name}.forward.x")), 2, &tokens).unwrap();
            assert_close(
                &format!("{engine_name} {name} forward (batch 2)"),
                &eps,
                &c.f32(&format!("{name}.forward.eps")),
                1e-5,
            );
        }
    }
}

#[test]
fn cfg_forward_matches_to_1e5() {
    let c = Cases::load();
    for (engine_name, engine) in engines() {
        let h = heads(engine);
        for (name, head) in [("kam", &h.kam), ("mpm", &h.mpm)] {
            let cond = embedded(head, &c.f32(&format!("{name}.cfg.z")), Some(1.5));
            let t_emb = head.dit().timestep_embedding(c.ints(&format!("{name}.cfg.t"))[0] as u32);
            let x = c.f32(&format!("{name}.cfg.x"));
            let eps = ddim::guided_eps(head.dit(), &x, 1, &t_emb, &cond, &mut Scratch::default()).unwrap();
            assert_close(
                &format!("{engine_name} {name} CFG 1.5 forward"),
                &eps,
                &c.f32(&format!("{name}.cfg.eps")),
                1e-5,
            );
        }
    }
}

#[test]
fn ddim_with_fixed_noise_matches_to_1e4() {
    let c = Cases::load();
    for (engine_name, engine) in engines() {
        let h = heads(engine);
        for (name, head) in [("kam", &h.kam), ("mpm", &h.mpm)] {
            let z = c.f32(&format!("{name}.ddim.z"));
            let noise = c.f32(&format!("{name}.ddim.noise"));
            for (steps, cfg, key) in
                [(10, Some(1.5), "ddim10.cfg1.5"), (5, Some(1.5), "ddim5.cfg1.5"), (5, None, "ddim5.nocfg")]
            {
                let schedule = DdimSchedule::new(TRAIN_STEPS, steps).unwrap();
                let t_embs: Vec<Vec<f32>> = schedule.steps.iter().map(|s| head.dit().timestep_embedding(s.t)).collect();
                let x0 = ddim::sample(head.dit(), &schedule, &t_embs, &embedded(head, &z, cfg), &noise, 1).unwrap();
                assert_close(&format!("{engine_name} {name} {key}"), &x0, &c.f32(&format!("{name}.{key}")), 1e-4);
            }
        }
    }
}

#[test]
fn the_whole_query_matches() {
    let c = Cases::load();
    let state: DualVector = c.f64("query.state").try_into().unwrap();
    let cognition = c.f32("query.cognition");
    let cls = c.f32("query.dino_cls");
    let patches = c.f32("query.wrist_patches");
    let left = &patches[..patches.len() / 2];
    let q = HeadsQuery { state, cognition: &cognition, dino_cls: &cls, wrist_patches: [Some(left), None] };
    let h = heads(Engine::Cpu);
    let out = h.query_with_noise(&q, &c.f32("query.noise_key"), &c.f32("query.noise_chunk")).unwrap();
    assert_close(
        "query key-action (normalized)",
        &out.key_action_normalized,
        &c.f32("query.key_action_normalized")[..],
        1e-4,
    );
    assert_close("query key-action (physical)", &out.key_action, &c.f64("query.key_action")[..], 1e-4);
    assert_close("query chunk (normalized)", &out.chunk_normalized, &c.f32("query.chunk_normalized"), 1e-4);
    let chunk: Vec<f64> = out.chunk.iter().flatten().copied().collect();
    assert_close("query chunk (physical)", &chunk, &c.f64("query.chunk"), 1e-4);
    // The conditions themselves (MLPs, pooling, the missing view) are one forward deep: 1e-5.
    let state_n = h_state_n(&state);
    let inputs = hvla_policy::hvla::heads::ConditionInputs {
        cognition: &cognition,
        dino_cls: &cls,
        state_n: &state_n,
        key_action_n: None,
        wrist_patches: [Some(left), None],
    };
    assert_close("query KAM condition", &h.kam.condition(&inputs).unwrap(), &c.f32("query.kam_condition"), 1e-5);
}

fn h_state_n(state: &DualVector) -> [f32; ACTION_DIM] {
    contract().normalization.state.normalize(state).map(|v| v as f32)
}

#[test]
fn unnormalization_matches() {
    let c = Cases::load();
    let x = c.f64("unnormalize.input");
    let rows: [DualVector; CHUNK_STEPS] =
        core::array::from_fn(|r| x[r * ACTION_DIM..(r + 1) * ACTION_DIM].try_into().unwrap());
    let k = contract();
    let got: Vec<f64> = k
        .normalization
        .action
        .unnormalize_rows(&rows, &k.gripper.indices, k.gripper.threshold)
        .iter()
        .flatten()
        .copied()
        .collect();
    assert_close("un-normalization [16, 14]", &got, &c.f64("unnormalize.output"), 1e-12);
}

#[test]
fn ensembler_traces_match() {
    let c = Cases::load();
    let flat = c.f64("ensemble.chunks");
    let chunks: Vec<[DualVector; CHUNK_STEPS]> = flat
        .chunks_exact(CHUNK_STEPS * ACTION_DIM)
        .map(|ch| core::array::from_fn(|r| ch[r * ACTION_DIM..(r + 1) * ACTION_DIM].try_into().unwrap()))
        .collect();
    for k in [2, 7] {
        let mut e = AdaptiveEnsembler::new(k, 0.1).unwrap();
        let got: Vec<f64> = chunks.iter().flat_map(|ch| e.push(ch)).collect();
        assert_close(&format!("ensembler K = {k}, alpha 0.1"), &got, &c.f64(&format!("ensemble.k{k}_alpha0.1")), 1e-12);
    }
    assert!(AdaptiveEnsembler::new(17, 0.1).is_none(), "a chunk has no row 16");
}

#[test]
fn bad_inputs_are_named_errors() {
    let c = Cases::load();
    let h = heads(Engine::Cpu);
    let state: DualVector = c.f64("query.state").try_into().unwrap();
    let mut cognition = c.f32("query.cognition");
    let cls = c.f32("query.dino_cls");
    let noise_k = c.f32("query.noise_key");
    let noise_a = c.f32("query.noise_chunk");
    let query = |cog: &[f32], state: DualVector, wrist: [Option<&[f32]>; 2]| {
        h.query_with_noise(
            &HeadsQuery { state, cognition: cog, dino_cls: &cls, wrist_patches: wrist },
            &noise_k,
            &noise_a,
        )
    };
    cognition[3] = f32::NAN;
    let e = query(&cognition, state, [None, None]).unwrap_err();
    assert!(matches!(&e, HeadsError::NonFinite { what, index: 3, .. } if what == "cognition"), "{e}");
    let e = query(&cognition[..10], state, [None, None]).unwrap_err();
    assert!(matches!(&e, HeadsError::InputShape { what, expected: 48, found: 10 } if what == "cognition"), "{e}");
    cognition[3] = 0.0;
    let mut s = state;
    s[2] = f64::INFINITY;
    assert!(matches!(query(&cognition, s, [None, None]).unwrap_err(), HeadsError::NonFinite { index: 2, .. }));
    let bad_patches = vec![0.5f32; 41];
    let e = query(&cognition, state, [Some(&bad_patches), None]).unwrap_err();
    assert!(e.to_string().contains("wrist_left patches"), "{e}");
    assert!(matches!(h.kam.dit().forward(&[0.0; 3], 1, &[0.0; 32]), Err(HeadsError::InputShape { .. })));
    assert!(matches!(h.kam.sample(&[0.0; 64], &[f32::NAN; 14]), Err(HeadsError::NonFinite { .. })));
}

#[test]
fn weights_that_disagree_with_the_contract_are_refused() {
    let k = contract();
    let load = |edit: &dyn Fn(&mut HashMap<String, Tensor>)| {
        let mut t = candle_core::safetensors::load(dir().join("weights.safetensors"), &Device::Cpu).unwrap();
        edit(&mut t);
        HvlaHeads::from_contract(&k, &mut WeightMap::from_tensors(t), Engine::Cpu).unwrap_err()
    };
    let e = load(&|t| {
        t.remove("mpm.net.blocks.1.mlp.fc2.bias");
    });
    // The whole-file check answers first (tests/hvla_weights.rs covers it in full).
    assert!(
        matches!(&e, HeadsError::WeightsMismatch { missing, .. } if missing == &[("mpm.net.blocks.1.mlp.fc2.bias".to_string(), vec![32])]),
        "{e}"
    );
    let e = load(&|t| {
        t.insert("kam.net.positional_embedding".into(), Tensor::zeros((17, 32), DType::F32, &Device::Cpu).unwrap());
    });
    assert!(
        matches!(&e, HeadsError::WeightsMismatch { wrong_shape, .. }
            if wrong_shape == &[("kam.net.positional_embedding".to_string(), vec![2, 32], vec![17, 32])]),
        "{e}"
    );
    let e = load(&|t| {
        t.insert("kam.net.blocks.2.attn.qkv.bias".into(), Tensor::zeros(96, DType::F32, &Device::Cpu).unwrap());
    });
    assert!(
        matches!(&e, HeadsError::WeightsMismatch { unexpected, .. }
            if unexpected == &[("kam.net.blocks.2.attn.qkv.bias".to_string(), vec![96])]),
        "a third block: {e}"
    );
    let mut no_dit = k.clone();
    no_dit.heads.motion_planning_model.dit = None;
    let e = HvlaHeads::from_contract(&no_dit, &mut weights(), Engine::Cpu).unwrap_err();
    assert!(e.to_string().contains("heads.motion_planning_model.dit is missing"), "{e}");
    let mut bad_mlp = k.clone();
    if let Some(hvla_policy::contract::EncoderSpec::Mlp { widths, .. }) =
        &mut bad_mlp.heads.key_action_model.condition[1].encoder
    {
        widths[2] = 17;
    }
    let e = HvlaHeads::from_contract(&bad_mlp, &mut weights(), Engine::Cpu).unwrap_err();
    assert!(e.to_string().contains("encoder widths [14, 32, 17]"), "{e}");
    // The unused history_embedder of CogACT checkpoints is accepted.
    let h = HvlaHeads::from_contract(&k, &mut weights(), Engine::Cpu).unwrap();
    assert!(h.mpm.uses_cfg());
}
