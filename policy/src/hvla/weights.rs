//! Weights from safetensors: a flat `name → tensor` map, read strictly (a missing key, a wrong shape or a key nothing reads is a named error).

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::HeadsError;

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
