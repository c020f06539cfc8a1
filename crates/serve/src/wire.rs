//! openpi's wire format (SPEC §9): msgpack maps whose numpy arrays are maps
//! `{"__ndarray__": true, "data": <bin>, "dtype": "<f4", "shape": [..]}` and numpy scalars
//! `{"__npgeneric__": true, "data": <value>, "dtype": "<f8"}`. openpi-client writes those keys as msgpack
//! `bin` (Python bytes); plain `str` keys are accepted too. Arrays are C-ordered.
//!
//! ```
//! use bridgevla_serve::wire::{NdArray, decode, encode};
//! let a = NdArray::from_f32(vec![2, 2], &[1.0, 2.0, 3.0, 4.0]);
//! let bytes = encode(&rmpv::Value::Map(vec![("actions".into(), a.to_value())]))?;
//! let back = decode(&bytes)?;
//! let got = NdArray::from_value(&back["actions"], "actions")?;
//! assert_eq!(got.shape, vec![2, 2]);
//! assert_eq!(got.to_f32("actions")?, vec![1.0, 2.0, 3.0, 4.0]);
//! # Ok::<(), bridgevla_serve::wire::WireError>(())
//! ```

use rmpv::Value;
use thiserror::Error;

/// A frame that is not what the protocol says, naming the key where it went wrong.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WireError {
    #[error("not a msgpack frame: {0}")]
    Msgpack(String),
    #[error("missing key {0:?}")]
    Missing(String),
    #[error("{key}: expected {expected}, got {got}")]
    Type {
        key: String,
        expected: String,
        got: String,
    },
    #[error("{key}: unsupported dtype {dtype:?} (expected one of |u1, |b1, <i4, <i8, <f4, <f8)")]
    DType { key: String, dtype: String },
    #[error("{key}: shape {shape:?} needs {expected} bytes of {dtype}, data has {got}")]
    DataLength {
        key: String,
        shape: Vec<usize>,
        dtype: String,
        expected: usize,
        got: usize,
    },
}

/// numpy dtypes the protocol carries. Big-endian arrays are rejected rather than misread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    U8,
    Bool,
    I32,
    I64,
    F32,
    F64,
}

impl DType {
    pub fn parse(s: &str) -> Option<DType> {
        Some(match s {
            "|u1" | "u1" | "uint8" => DType::U8,
            "|b1" | "b1" | "bool" => DType::Bool,
            "<i4" | "int32" => DType::I32,
            "<i8" | "int64" => DType::I64,
            "<f4" | "float32" => DType::F32,
            "<f8" | "float64" => DType::F64,
            _ => return None,
        })
    }

    /// numpy's `dtype.str`.
    pub fn numpy_str(self) -> &'static str {
        match self {
            DType::U8 => "|u1",
            DType::Bool => "|b1",
            DType::I32 => "<i4",
            DType::I64 => "<i8",
            DType::F32 => "<f4",
            DType::F64 => "<f8",
        }
    }

    pub fn size(self) -> usize {
        match self {
            DType::U8 | DType::Bool => 1,
            DType::I32 | DType::F32 => 4,
            DType::I64 | DType::F64 => 8,
        }
    }
}

/// A numpy array as it travels: dtype, shape and raw little-endian bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: DType,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

/// A key of a protocol map, whichever of `bin` or `str` the sender used.
fn key_is(k: &Value, name: &str) -> bool {
    match k {
        Value::String(s) => s.as_str() == Some(name),
        Value::Binary(b) => b.as_slice() == name.as_bytes(),
        _ => false,
    }
}

/// Looks up `name` in a msgpack map.
pub fn get<'a>(map: &'a Value, name: &str) -> Option<&'a Value> {
    map.as_map()?
        .iter()
        .find(|(k, _)| key_is(k, name))
        .map(|(_, v)| v)
}

/// A map key as text (for error messages and request parsing).
pub fn key_text(k: &Value) -> Option<String> {
    match k {
        Value::String(s) => s.as_str().map(str::to_string),
        Value::Binary(b) => std::str::from_utf8(b).ok().map(str::to_string),
        _ => None,
    }
}

pub fn type_name(v: &Value) -> &'static str {
    match v {
        Value::Nil => "nil",
        Value::Boolean(_) => "bool",
        Value::Integer(_) => "integer",
        Value::F32(_) | Value::F64(_) => "float",
        Value::String(_) => "string",
        Value::Binary(_) => "bytes",
        Value::Array(_) => "array",
        Value::Map(_) => "map",
        Value::Ext(..) => "ext",
    }
}

fn type_err(key: &str, expected: &str, v: &Value) -> WireError {
    WireError::Type {
        key: key.into(),
        expected: expected.into(),
        got: type_name(v).into(),
    }
}

impl NdArray {
    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> Self {
        NdArray {
            dtype: DType::F32,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    pub fn from_u8(shape: Vec<usize>, values: Vec<u8>) -> Self {
        NdArray {
            dtype: DType::U8,
            shape,
            data: values,
        }
    }

    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether a msgpack value is an encoded numpy array.
    pub fn is_array(v: &Value) -> bool {
        get(v, "__ndarray__").is_some()
    }

    /// Decodes `{"__ndarray__", "data", "dtype", "shape"}`; `key` names the field in errors.
    pub fn from_value(v: &Value, key: &str) -> Result<NdArray, WireError> {
        if !v.is_map() || !Self::is_array(v) {
            return Err(type_err(key, "a numpy array", v));
        }
        let field = |name: &str| get(v, name).ok_or_else(|| WireError::Missing(format!("{key}.{name}")));
        let data = match field("data")? {
            Value::Binary(b) => b.clone(),
            other => return Err(type_err(&format!("{key}.data"), "bytes", other)),
        };
        let dtype_text = key_text(field("dtype")?).ok_or_else(|| WireError::Type {
            key: format!("{key}.dtype"),
            expected: "string".into(),
            got: "other".into(),
        })?;
        let dtype = DType::parse(&dtype_text).ok_or_else(|| WireError::DType {
            key: key.into(),
            dtype: dtype_text.clone(),
        })?;
        let shape_v = field("shape")?;
        let shape = shape_v
            .as_array()
            .ok_or_else(|| type_err(&format!("{key}.shape"), "an array of integers", shape_v))?
            .iter()
            .map(|d| d.as_u64().map(|d| d as usize))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| type_err(&format!("{key}.shape"), "non-negative integers", shape_v))?;
        let expected = shape.iter().try_fold(dtype.size(), |acc, &d| acc.checked_mul(d));
        if expected != Some(data.len()) {
            return Err(WireError::DataLength {
                key: key.into(),
                shape,
                dtype: dtype_text,
                expected: expected.unwrap_or(usize::MAX),
                got: data.len(),
            });
        }
        Ok(NdArray { dtype, shape, data })
    }

    /// Encodes with `bin` keys, exactly as openpi-client's packer does.
    pub fn to_value(&self) -> Value {
        let k = |s: &str| Value::Binary(s.as_bytes().to_vec());
        Value::Map(vec![
            (k("__ndarray__"), Value::Boolean(true)),
            (k("data"), Value::Binary(self.data.clone())),
            (k("dtype"), Value::String(self.dtype.numpy_str().into())),
            (
                k("shape"),
                Value::Array(self.shape.iter().map(|&d| Value::from(d as u64)).collect()),
            ),
        ])
    }

    /// Values as f32, from any numeric dtype.
    pub fn to_f32(&self, key: &str) -> Result<Vec<f32>, WireError> {
        Ok(self.to_f64(key)?.into_iter().map(|v| v as f32).collect())
    }

    /// Values as f64, from any numeric dtype.
    pub fn to_f64(&self, _key: &str) -> Result<Vec<f64>, WireError> {
        let d = &self.data;
        let n = self.dtype.size();
        let chunks = d.chunks_exact(n);
        Ok(match self.dtype {
            DType::U8 | DType::Bool => d.iter().map(|&b| b as f64).collect(),
            DType::I32 => chunks
                .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            DType::I64 => chunks
                .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f64)
                .collect(),
            DType::F32 => chunks
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            DType::F64 => chunks
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect(),
        })
    }
}

/// A numpy scalar `{"__npgeneric__": true, "data": v, "dtype": ...}`, or a plain msgpack number.
pub fn scalar_f64(v: &Value, key: &str) -> Result<f64, WireError> {
    let inner = if get(v, "__npgeneric__").is_some() {
        get(v, "data").ok_or_else(|| WireError::Missing(format!("{key}.data")))?
    } else {
        v
    };
    match inner {
        Value::Integer(i) => i.as_f64().ok_or_else(|| type_err(key, "a number", inner)),
        Value::F32(f) => Ok(*f as f64),
        Value::F64(f) => Ok(*f),
        Value::Boolean(b) => Ok(*b as u8 as f64),
        other => Err(type_err(key, "a number", other)),
    }
}

pub fn decode(bytes: &[u8]) -> Result<Value, WireError> {
    let mut cursor = bytes;
    // A shallow depth limit: requests are two levels deep, and deep nesting is only an attack on the stack.
    let v = rmpv::decode::read_value_with_max_depth(&mut cursor, 16)
        .map_err(|e| WireError::Msgpack(e.to_string()))?;
    if !cursor.is_empty() {
        return Err(WireError::Msgpack(format!(
            "{} trailing bytes after the first value",
            cursor.len()
        )));
    }
    Ok(v)
}

pub fn encode(v: &Value) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, v).map_err(|e| WireError::Msgpack(e.to_string()))?;
    Ok(out)
}
