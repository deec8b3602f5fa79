//! Weights from safetensors: the contract's full tensor list, a whole-file check against it (every missing, unexpected and wrongly shaped tensor in one error), and a flat `name → tensor` map read strictly.
//!
//! Two layers, on purpose. [`check_layout`] runs first, on the names and shapes alone (from the
//! file's header with [`read_safetensors_shapes`], before any data is read): a checkpoint exported
//! with the wrong prefixes or sizes fails with the complete list, which is what someone fixing an
//! export needs, instead of the first key a head happens to read. [`WeightMap::get`] and
//! [`WeightMap::check_all_read`] stay strict per tensor as the second line. The names are CogACT's
//! (`hvla-model.md` §1.3) under `kam.` / `mpm.`; `tools/export_hvla_checkpoint.py` writes them.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Read;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::HeadsError;
use super::dit::{Dit, UNUSED_KEYS};
use super::heads::{HEAD_LAYOUT, dit_config, encoder_tensors, head_spec};
use crate::contract::ModelContract;

/// A tensor name and its shape.
pub type NamedShape = (String, Vec<usize>);

/// The safetensors format caps the JSON header at 100 MB; a larger length prefix is not a
/// safetensors file, and reading it would allocate that much for nothing.
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// Every tensor the heads read for `contract`, name and shape, head by head in load order: the
/// DiT (`{head}net.*`, [`Dit::expected_tensors`]) then its condition encoders (`{head}encoders.*`).
/// CogACT's unused `history_embedder` is not listed; [`is_tolerated`] lets it through.
pub fn expected_tensors(contract: &ModelContract) -> Result<Vec<NamedShape>, HeadsError> {
    let mut out = Vec::new();
    for (name, prefix, horizon) in HEAD_LAYOUT {
        let spec = head_spec(contract, name);
        let config = dit_config(name, spec, horizon)?;
        out.extend(Dit::expected_tensors(&format!("{prefix}net."), &config));
        out.extend(encoder_tensors(name, spec, prefix)?);
    }
    Ok(out)
}

/// Whether `key` is a tensor the heads accept and ignore: CogACT creates and saves
/// `net.history_embedder` but never uses it (past window 0, `hvla-model.md` §1.1), so a faithful
/// export of a real checkpoint may carry it under either head.
pub fn is_tolerated(key: &str) -> bool {
    HEAD_LAYOUT.iter().any(|(_, prefix, _)| {
        key.strip_prefix(prefix)
            .and_then(|rest| rest.strip_prefix("net."))
            .is_some_and(|rest| UNUSED_KEYS.iter().any(|u| rest.starts_with(u)))
    })
}

/// Compares a file's tensors (`found`: name, shape) with the contract's list as a whole: one
/// [`HeadsError::WeightsMismatch`] naming every missing tensor with the shape it should have,
/// every tensor nothing reads (tolerated ones aside) and every shape that differs.
pub fn check_layout(expected: &[NamedShape], found: impl IntoIterator<Item = NamedShape>) -> Result<(), HeadsError> {
    let mut found: BTreeMap<String, Vec<usize>> = found.into_iter().collect();
    let (mut missing, mut wrong_shape) = (Vec::new(), Vec::new());
    for (key, shape) in expected {
        match found.remove(key) {
            None => missing.push((key.clone(), shape.clone())),
            Some(dims) if dims != *shape => wrong_shape.push((key.clone(), shape.clone(), dims)),
            Some(_) => {}
        }
    }
    let unexpected: Vec<NamedShape> = found.into_iter().filter(|(k, _)| !is_tolerated(k)).collect();
    if missing.is_empty() && unexpected.is_empty() && wrong_shape.is_empty() {
        Ok(())
    } else {
        Err(HeadsError::WeightsMismatch { missing, unexpected, wrong_shape })
    }
}

/// The names and shapes in a safetensors file, from its header only (8 bytes of little-endian
/// header length, then a JSON object `name → {dtype, shape, data_offsets}`): no tensor data is
/// read, so checking a 400 MB checkpoint's layout costs one small read.
pub fn read_safetensors_shapes(path: &Path) -> Result<Vec<NamedShape>, HeadsError> {
    let err = |message: String| HeadsError::WeightsFile { path: path.display().to_string(), message };
    let mut file = std::fs::File::open(path).map_err(|e| err(format!("cannot open it: {e}")))?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|e| err(format!("cannot read the safetensors header length: {e}")))?;
    let len = u64::from_le_bytes(len);
    let file_len = file.metadata().map_err(|e| err(format!("cannot stat it: {e}")))?.len();
    if len > MAX_HEADER_BYTES || len > file_len.saturating_sub(8) {
        return Err(err(format!(
            "header length {len} does not fit (file {file_len} bytes, format limit {MAX_HEADER_BYTES}); not a safetensors file"
        )));
    }
    let mut header = Vec::with_capacity(len as usize);
    file.take(len).read_to_end(&mut header).map_err(|e| err(format!("cannot read the header: {e}")))?;
    let entries: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&header).map_err(|e| err(format!("the header is not a JSON object: {e}")))?;
    let mut out = Vec::with_capacity(entries.len());
    for (name, entry) in entries {
        if name == "__metadata__" {
            continue;
        }
        let shape = entry
            .get("shape")
            .and_then(|s| s.as_array())
            .and_then(|dims| dims.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<Vec<_>>>())
            .ok_or_else(|| err(format!("tensor `{name}` has no valid `shape` in the header")))?;
        out.push((name, shape));
    }
    Ok(out)
}

/// The `WeightsMismatch` message: the counts, every entry, then what to do.
pub(crate) fn fmt_mismatch(
    f: &mut core::fmt::Formatter<'_>,
    missing: &[NamedShape],
    unexpected: &[NamedShape],
    wrong_shape: &[(String, Vec<usize>, Vec<usize>)],
) -> core::fmt::Result {
    write!(
        f,
        "the weights do not match the model contract's tensor list: {} missing, {} unexpected, {} with another shape",
        missing.len(),
        unexpected.len(),
        wrong_shape.len()
    )?;
    for (key, shape) in missing {
        write!(f, "\n  missing     `{key}` {shape:?}")?;
    }
    for (key, shape) in unexpected {
        write!(f, "\n  unexpected  `{key}` {shape:?}")?;
    }
    for (key, expected, found) in wrong_shape {
        write!(f, "\n  wrong shape `{key}`: {found:?} in the file, the contract implies {expected:?}")?;
    }
    let prefixed = |k: &String| HEAD_LAYOUT.iter().any(|(_, p, _)| k.starts_with(p));
    if !missing.is_empty() && !unexpected.is_empty() && !unexpected.iter().any(|(k, _)| prefixed(k)) {
        write!(
            f,
            "\n  (no unexpected key is under `kam.` or `mpm.`: this looks like a checkpoint that was not exported; \
             pass its head prefixes to the exporter with --kam-prefix / --mpm-prefix)"
        )?;
    }
    write!(
        f,
        "\nwhat to do: re-export the checkpoint with `tools/export_hvla_checkpoint.py CHECKPOINT OUT.safetensors \
         --contract model_contract.json` (it checks the same list before writing), or, if the weights are right, \
         fix the contract's heads.*.dit (hidden, depth, mlp_ratio), condition widths and uncondition_shape to match them"
    )
}

/// Tensors of one file, with the set of keys read so far (for the strictness check).
#[derive(Debug)]
pub struct WeightMap {
    tensors: HashMap<String, Tensor>,
    read: BTreeSet<String>,
}

/// One tensor on the host: f32 values in row-major order and its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl WeightMap {
    /// Reads a safetensors file (every dtype candle knows is converted to f32 when read).
    pub fn from_file(path: &Path) -> Result<Self, HeadsError> {
        Ok(Self::from_tensors(candle_core::safetensors::load(path, &Device::Cpu)?))
    }

    pub fn from_tensors(tensors: HashMap<String, Tensor>) -> Self {
        WeightMap { tensors, read: BTreeSet::new() }
    }

    pub fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// The tensor `key`, which must have exactly `shape`.
    pub fn get(&mut self, key: &str, shape: &[usize]) -> Result<HostTensor, HeadsError> {
        let t = self.tensors.get(key).ok_or_else(|| HeadsError::MissingTensor { key: key.to_string() })?;
        if t.dims() != shape {
            return Err(HeadsError::TensorShape {
                key: key.to_string(),
                expected: shape.to_vec(),
                found: t.dims().to_vec(),
            });
        }
        let data = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
        self.read.insert(key.to_string());
        Ok(HostTensor { shape: shape.to_vec(), data })
    }

    /// Every tensor's name and shape (for [`check_layout`]).
    pub fn shapes(&self) -> Vec<NamedShape> {
        self.tensors.iter().map(|(k, t)| (k.clone(), t.dims().to_vec())).collect()
    }

    /// The keys read so far by [`WeightMap::get`].
    pub fn read_keys(&self) -> &BTreeSet<String> {
        &self.read
    }

    /// The dims of `key` without reading it (shape probing, e.g. the block count).
    pub fn dims(&self, key: &str) -> Option<Vec<usize>> {
        self.tensors.get(key).map(|t| t.dims().to_vec())
    }

    /// Every key under `prefix` that was not read, except the allowed ones: the first is an error.
    pub fn check_all_read(&self, prefix: &str, allowed: &[&str]) -> Result<(), HeadsError> {
        let mut keys: Vec<&String> = self.tensors.keys().filter(|k| k.starts_with(prefix)).collect();
        keys.sort();
        for key in keys {
            let rest = &key[prefix.len()..];
            if !self.read.contains(key.as_str()) && !allowed.iter().any(|a| rest.starts_with(a)) {
                return Err(HeadsError::UnexpectedTensor { key: key.clone() });
            }
        }
        Ok(())
    }
}
