//! openpi's msgpack extension for NumPy arrays (`openpi_client/msgpack_numpy.py`), both ways: an array is a map `{b"__ndarray__": True, b"data": <C-order bytes>, b"dtype": "<f4", b"shape": [..]}`, a NumPy scalar `{b"__npgeneric__": True, b"data": <value>, b"dtype": ..}`.
//!
//! The wire facts this follows, read from openpi-client 0.1.2 (the pinned version in
//! `tools/requirements-openpi.txt`):
//! - the four keys of an array map are msgpack **bin** (Python `bytes`), not str: the unpacker's
//!   `object_hook` tests `b"__ndarray__" in obj`, so a str key would reach Python as a plain dict;
//! - `dtype` is NumPy's `dtype.str` (a str: `<f4`, `|u1`, `<i8`, …), the byte order part of it;
//! - `data` is `ndarray.tobytes()`, always C order (no order field exists, so none can be refused
//!   on the wire: a Fortran-order array arrives already copied to C order);
//! - `shape` is a tuple, i.e. a msgpack array of non-negative integers.
//!
//! Only the dtypes a policy schema uses are understood; any other (big-endian, complex, strings,
//! structured, object) is refused by its name, never reinterpreted.

use core::fmt;
use std::io;

use rmpv::Value;

/// The element types this codec reads and writes, named by NumPy's `dtype.str`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    /// `|b1`: NumPy bool, one byte 0/1.
    Bool,
    /// `|u1`: images, masks.
    U8,
    /// `<i4`.
    I32,
    /// `<i8`.
    I64,
    /// `<f4`: every float array of the remote schema.
    F32,
    /// `<f8`: NumPy's default float (refused by the schema, decoded to name it).
    F64,
}

impl Dtype {
    /// NumPy's `dtype.str` for this type, as it goes on the wire.
    pub const fn numpy_str(self) -> &'static str {
        match self {
            Dtype::Bool => "|b1",
            Dtype::U8 => "|u1",
            Dtype::I32 => "<i4",
            Dtype::I64 => "<i8",
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
        }
    }

    /// Bytes per element.
    pub const fn item_bytes(self) -> usize {
        match self {
            Dtype::Bool | Dtype::U8 => 1,
            Dtype::I32 | Dtype::F32 => 4,
            Dtype::I64 | Dtype::F64 => 8,
        }
    }

    /// Parses a `dtype.str`; anything else is refused with what it is.
    pub fn parse(s: &str) -> Result<Dtype, NdarrayError> {
        Ok(match s {
            "|b1" => Dtype::Bool,
            "|u1" => Dtype::U8,
            "<i4" => Dtype::I32,
            "<i8" => Dtype::I64,
            "<f4" => Dtype::F32,
            "<f8" => Dtype::F64,
            other => return Err(NdarrayError::UnsupportedDtype { dtype: other.to_string() }),
        })
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.numpy_str())
    }
}

/// Why a msgpack value is not a usable NumPy array.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum NdarrayError {
    /// A required key of the array map is missing or has the wrong msgpack type.
    BadKey { key: &'static str, expected: &'static str },
    /// A `dtype` this codec does not read (named, with why where it is a known trap).
    UnsupportedDtype { dtype: String },
    /// `shape` holds something other than non-negative integers, or is too large.
    BadShape,
    /// `data` does not hold `prod(shape) × item size` bytes.
    DataLength { expected_bytes: usize, got_bytes: usize },
}

impl fmt::Display for NdarrayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NdarrayError::BadKey { key, expected } => {
                write!(f, "ndarray map: key b\"{key}\" missing or not {expected}")
            }
            NdarrayError::UnsupportedDtype { dtype } => {
                let why = if dtype.starts_with('>') {
                    " (big-endian: send little-endian, e.g. `.astype('<f4')`)"
                } else if dtype.starts_with('=') {
                    " (native order is not a wire format)"
                } else {
                    ""
                };
                write!(f, "ndarray dtype {dtype:?} is not one of |b1 |u1 <i4 <i8 <f4 <f8{why}")
            }
            NdarrayError::BadShape => write!(f, "ndarray shape is not a list of non-negative integers"),
            NdarrayError::DataLength { expected_bytes, got_bytes } => {
                write!(f, "ndarray data holds {got_bytes} bytes, its shape and dtype need {expected_bytes}")
            }
        }
    }
}

impl std::error::Error for NdarrayError {}

/// A decoded array: dtype, shape and its C-order little-endian bytes.
#[derive(Clone, PartialEq)]
pub struct NdArray {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

impl fmt::Debug for NdArray {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("NdArray")
            .field("dtype", &self.dtype)
            .field("shape", &self.shape)
            .field("data_bytes", &self.data.len())
            .finish()
    }
}

impl NdArray {
    /// The elements as f32, if the dtype is `<f4` (no conversion from other types: the schema
    /// fixes the dtype, and a silent cast would hide a server bug).
    pub fn f32_values(&self) -> Option<Vec<f32>> {
        (self.dtype == Dtype::F32)
            .then(|| self.data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    }

    /// The elements as u8, if the dtype is `|u1`.
    pub fn u8_values(&self) -> Option<&[u8]> {
        (self.dtype == Dtype::U8).then_some(self.data.as_slice())
    }

    /// `"<f4[16, 14]"`, for messages.
    pub fn describe(&self) -> String {
        let dims: Vec<String> = self.shape.iter().map(|d| d.to_string()).collect();
        format!("{}[{}]", self.dtype, dims.join(", "))
    }
}

/// Looks `key` up in a map whose keys are msgpack bin (the array maps' keys).
fn bin_key<'a>(map: &'a [(Value, Value)], key: &str) -> Option<&'a Value> {
    map.iter().find(|(k, _)| matches!(k, Value::Binary(b) if b.as_slice() == key.as_bytes())).map(|(_, v)| v)
}

/// Whether `value` is an array map (`b"__ndarray__"` present), as the Python unpacker decides.
pub fn is_ndarray(value: &Value) -> bool {
    matches!(value, Value::Map(m) if bin_key(m, "__ndarray__").is_some())
}

/// Decodes an array map. `Ok(None)` when `value` is not one (no `b"__ndarray__"` key).
pub fn decode_ndarray(value: &Value) -> Result<Option<NdArray>, NdarrayError> {
    let Value::Map(map) = value else { return Ok(None) };
    if bin_key(map, "__ndarray__").is_none() {
        return Ok(None);
    }
    let dtype = match bin_key(map, "dtype") {
        Some(Value::String(s)) => match s.as_str() {
            Some(s) => Dtype::parse(s)?,
            None => return Err(NdarrayError::BadKey { key: "dtype", expected: "a UTF-8 str" }),
        },
        _ => return Err(NdarrayError::BadKey { key: "dtype", expected: "a str" }),
    };
    let shape = match bin_key(map, "shape") {
        Some(Value::Array(dims)) => {
            let mut shape = Vec::with_capacity(dims.len());
            for d in dims {
                let n = d.as_u64().and_then(|n| usize::try_from(n).ok()).ok_or(NdarrayError::BadShape)?;
                shape.push(n);
            }
            shape
        }
        _ => return Err(NdarrayError::BadKey { key: "shape", expected: "an array of integers" }),
    };
    let data = match bin_key(map, "data") {
        Some(Value::Binary(b)) => b,
        _ => return Err(NdarrayError::BadKey { key: "data", expected: "bin (bytes)" }),
    };
    let expected_bytes =
        shape.iter().try_fold(dtype.item_bytes(), |acc, &d| acc.checked_mul(d)).ok_or(NdarrayError::BadShape)?;
    if data.len() != expected_bytes {
        return Err(NdarrayError::DataLength { expected_bytes, got_bytes: data.len() });
    }
    Ok(Some(NdArray { dtype, shape, data: data.clone() }))
}

/// A number as f64: a msgpack int or float, or a NumPy scalar (`b"__npgeneric__"`) holding one
/// (a server that returns `np.float32(30.0)` instead of `30.0`).
pub fn number_f64(value: &Value) -> Option<f64> {
    match value {
        Value::F32(v) => Some(f64::from(*v)),
        Value::F64(v) => Some(*v),
        Value::Integer(i) => i.as_f64(),
        Value::Map(m) if bin_key(m, "__npgeneric__").is_some() => bin_key(m, "data").and_then(number_f64),
        _ => None,
    }
}

/// A non-negative integer: a msgpack int or a NumPy integer scalar.
pub fn number_u64(value: &Value) -> Option<u64> {
    match value {
        Value::Integer(i) => i.as_u64(),
        Value::Map(m) if bin_key(m, "__npgeneric__").is_some() => bin_key(m, "data").and_then(number_u64),
        _ => None,
    }
}

/// Writes an array map of `dtype` and `shape` over `data` (C-order little-endian bytes).
pub fn write_ndarray(buf: &mut Vec<u8>, dtype: Dtype, shape: &[usize], data: &[u8]) -> io::Result<()> {
    debug_assert_eq!(shape.iter().product::<usize>() * dtype.item_bytes(), data.len());
    // Key order as `pack_array` writes them; the reader does not depend on it.
    rmp::encode::write_map_len(buf, 4)?;
    rmp::encode::write_bin(buf, b"__ndarray__")?;
    rmp::encode::write_bool(buf, true)?;
    rmp::encode::write_bin(buf, b"data")?;
    rmp::encode::write_bin(buf, data)?;
    rmp::encode::write_bin(buf, b"dtype")?;
    rmp::encode::write_str(buf, dtype.numpy_str())?;
    rmp::encode::write_bin(buf, b"shape")?;
    rmp::encode::write_array_len(buf, shape.len() as u32)?;
    for &d in shape {
        rmp::encode::write_uint(buf, d as u64)?;
    }
    Ok(())
}

/// Writes `values` as a `<f4` array of `shape`.
pub fn write_f32_array(buf: &mut Vec<u8>, shape: &[usize], values: &[f32]) -> io::Result<()> {
    let mut data = Vec::with_capacity(values.len() * 4);
    for v in values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    write_ndarray(buf, Dtype::F32, shape, &data)
}

/// Writes `values` as a `|u1` array of `shape`.
pub fn write_u8_array(buf: &mut Vec<u8>, shape: &[usize], values: &[u8]) -> io::Result<()> {
    write_ndarray(buf, Dtype::U8, shape, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(bytes: &[u8]) -> Value {
        rmpv::decode::read_value(&mut &bytes[..]).expect("valid msgpack")
    }

    #[test]
    fn f32_array_round_trips_with_bin_keys() {
        let mut buf = Vec::new();
        write_f32_array(&mut buf, &[2, 3], &[0.0, 1.5, -2.0, 3.25, f32::MAX, 1e-7]).unwrap();
        let value = read(&buf);
        let Value::Map(m) = &value else { panic!("a map") };
        assert!(m.iter().all(|(k, _)| matches!(k, Value::Binary(_))), "every key is bin, as Python's bytes");
        let a = decode_ndarray(&value).unwrap().unwrap();
        assert_eq!(a.describe(), "<f4[2, 3]");
        assert_eq!(a.f32_values().unwrap(), vec![0.0, 1.5, -2.0, 3.25, f32::MAX, 1e-7]);
        assert!(a.u8_values().is_none());
    }

    #[test]
    fn refuses_other_dtypes_by_name() {
        for (dtype, hint) in [(">f4", "big-endian"), ("<c8", ""), ("|O", ""), ("<U4", ""), ("=f4", "native")] {
            let e = Dtype::parse(dtype).unwrap_err();
            let text = e.to_string();
            assert!(text.contains(dtype) && text.contains(hint), "{text}");
        }
    }

    #[test]
    fn names_a_short_data_buffer_and_bad_shape() {
        let mut buf = Vec::new();
        write_ndarray(&mut buf, Dtype::U8, &[4], &[1, 2, 3, 4]).unwrap();
        let mut value = read(&buf);
        if let Value::Map(m) = &mut value {
            for (k, v) in m.iter_mut() {
                if matches!(k, Value::Binary(b) if b == b"shape") {
                    *v = Value::Array(vec![Value::from(5)]);
                }
            }
        }
        assert_eq!(decode_ndarray(&value).unwrap_err(), NdarrayError::DataLength { expected_bytes: 5, got_bytes: 4 });
        if let Value::Map(m) = &mut value {
            for (k, v) in m.iter_mut() {
                if matches!(k, Value::Binary(b) if b == b"shape") {
                    *v = Value::Array(vec![Value::from(-1)]);
                }
            }
        }
        assert_eq!(decode_ndarray(&value).unwrap_err(), NdarrayError::BadShape);
    }

    #[test]
    fn a_str_keyed_map_is_not_an_array() {
        // What Python would also treat as a plain dict.
        let value = Value::Map(vec![(Value::from("__ndarray__"), Value::from(true))]);
        assert!(!is_ndarray(&value));
        assert_eq!(decode_ndarray(&value).unwrap(), None);
    }

    #[test]
    fn numbers_from_numpy_scalars() {
        let generic = Value::Map(vec![
            (Value::Binary(b"__npgeneric__".to_vec()), Value::from(true)),
            (Value::Binary(b"data".to_vec()), Value::F64(30.0)),
            (Value::Binary(b"dtype".to_vec()), Value::from("<f4")),
        ]);
        assert_eq!(number_f64(&generic), Some(30.0));
        assert_eq!(number_f64(&Value::from(30)), Some(30.0));
        assert_eq!(number_u64(&Value::from(7u64)), Some(7));
        assert_eq!(number_u64(&Value::from(-7)), None);
        assert_eq!(number_f64(&Value::from("30")), None);
    }
}
