//! Reading typed columns out of Arrow record batches, accepting the real-world variety of LeRobot
//! files: float vectors as `fixed_size_list<float32|float64>`, `list<...>`, `large_list<...>` or a
//! bare scalar column (dim 1); integers of any width; images as the Hugging Face `Image` struct
//! `{bytes: binary, path: string}` or as bare `binary`.
//!
//! Shapes: [`float_matrix`] returns `(rows, dim)` row-major `Vec<f32>`.

use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type, UInt32Type, UInt64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;

use crate::error::{DataError, Result};

/// The column `name`, or a `MissingField` error naming the file.
pub fn column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a ArrayRef> {
    batch.column_by_name(name).ok_or_else(|| DataError::MissingField {
        path: path.into(),
        field: name.into(),
    })
}

fn bad_type(path: &Path, name: &str, expected: &str, got: &DataType) -> DataError {
    DataError::BadShape {
        path: path.into(),
        field: name.into(),
        expected: expected.into(),
        got: format!("{got}"),
    }
}

/// Flat f32 values of a primitive float array (nulls become NaN so validation catches them).
fn float_values(arr: &dyn Array, path: &Path, name: &str) -> Result<Vec<f32>> {
    let null = |i: usize| arr.is_null(i);
    Ok(match arr.data_type() {
        DataType::Float32 => {
            let a = arr.as_primitive::<Float32Type>();
            (0..a.len())
                .map(|i| if null(i) { f32::NAN } else { a.value(i) })
                .collect()
        }
        DataType::Float64 => {
            let a = arr.as_primitive::<Float64Type>();
            (0..a.len())
                .map(|i| if null(i) { f32::NAN } else { a.value(i) as f32 })
                .collect()
        }
        other => return Err(bad_type(path, name, "float32 or float64 values", other)),
    })
}

/// A float-vector column as `(dim, rows × dim values)`. Every row must have the same length.
pub fn float_matrix(batch: &RecordBatch, name: &str, path: &Path) -> Result<(usize, Vec<f32>)> {
    let col = column(batch, name, path)?;
    let rows = col.len();
    match col.data_type() {
        DataType::Float32 | DataType::Float64 => Ok((1, float_values(col.as_ref(), path, name)?)),
        DataType::FixedSizeList(_, dim) => {
            let l = col.as_fixed_size_list();
            let dim = *dim as usize;
            // Slice the child by the list's own offset: a sliced batch shares its parent's values.
            let values = l.values().slice(l.offset() * dim, rows * dim);
            let mut out = float_values(values.as_ref(), path, name)?;
            for r in 0..rows {
                if l.is_null(r) {
                    out[r * dim..(r + 1) * dim].fill(f32::NAN);
                }
            }
            Ok((dim, out))
        }
        DataType::List(_) | DataType::LargeList(_) => {
            let mut dim = None;
            let mut out = Vec::new();
            for r in 0..rows {
                let row = if let Some(l) = col.as_list_opt::<i32>() {
                    l.value(r)
                } else {
                    col.as_list::<i64>().value(r)
                };
                let vals = float_values(row.as_ref(), path, name)?;
                match dim {
                    None => dim = Some(vals.len()),
                    Some(d) if d != vals.len() => {
                        return Err(DataError::BadShape {
                            path: path.into(),
                            field: format!("{name} (row {r})"),
                            expected: format!("{d} values"),
                            got: format!("{} values", vals.len()),
                        });
                    }
                    Some(_) => {}
                }
                out.extend(vals);
            }
            Ok((dim.unwrap_or(0), out))
        }
        other => Err(bad_type(path, name, "a float vector column", other)),
    }
}

/// An integer column as i64 (any signed or unsigned width up to 64 bits).
pub fn int_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<i64>> {
    let col = column(batch, name, path)?;
    Ok(match col.data_type() {
        DataType::Int64 => col.as_primitive::<Int64Type>().values().to_vec(),
        DataType::Int32 => col
            .as_primitive::<Int32Type>()
            .values()
            .iter()
            .map(|&v| v as i64)
            .collect(),
        DataType::UInt32 => col
            .as_primitive::<UInt32Type>()
            .values()
            .iter()
            .map(|&v| v as i64)
            .collect(),
        DataType::UInt64 => col
            .as_primitive::<UInt64Type>()
            .values()
            .iter()
            .map(|&v| v as i64)
            .collect(),
        // A one-element list of ints (some converters wrap scalars as shape [1]).
        DataType::FixedSizeList(_, 1) => {
            let l = col.as_fixed_size_list();
            let child = l.values().slice(l.offset(), l.len());
            let b = RecordBatch::try_from_iter([(name, child)]).map_err(|e| DataError::parquet(path, e))?;
            return int_column(&b, name, path);
        }
        other => return Err(bad_type(path, name, "an integer column", other)),
    })
}

/// A float scalar column as f64 (`timestamp`).
pub fn f64_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<f64>> {
    let (dim, v) = float_matrix(batch, name, path)?;
    if dim != 1 {
        return Err(DataError::BadShape {
            path: path.into(),
            field: name.into(),
            expected: "a scalar per row".into(),
            got: format!("{dim} values per row"),
        });
    }
    // Re-read f64 columns at full precision: timestamps of long episodes need it.
    let col = column(batch, name, path)?;
    if let DataType::Float64 = col.data_type() {
        return Ok(col.as_primitive::<Float64Type>().values().to_vec());
    }
    Ok(v.into_iter().map(f64::from).collect())
}

/// A string column (`tasks.parquet`), also accepting large strings.
pub fn string_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<String>> {
    let col = column(batch, name, path)?;
    match col.data_type() {
        DataType::Utf8 => Ok(col
            .as_string::<i32>()
            .iter()
            .map(|s| s.unwrap_or("").to_string())
            .collect()),
        DataType::LargeUtf8 => Ok(col
            .as_string::<i64>()
            .iter()
            .map(|s| s.unwrap_or("").to_string())
            .collect()),
        DataType::Utf8View => Ok(col
            .as_string_view()
            .iter()
            .map(|s| s.unwrap_or("").to_string())
            .collect()),
        other => Err(bad_type(path, name, "a string column", other)),
    }
}

/// Encoded image bytes per row: the `Image` struct's `bytes` field, or a bare binary column.
pub fn image_bytes(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<u8>>> {
    let col = column(batch, name, path)?;
    let binary = match col.data_type() {
        DataType::Struct(_) => {
            let s = col.as_struct();
            s.column_by_name("bytes")
                .ok_or_else(|| DataError::MissingField {
                    path: path.into(),
                    field: format!("{name}.bytes"),
                })?
                .clone()
        }
        _ => col.clone(),
    };
    let rows: Vec<Option<&[u8]>> = match binary.data_type() {
        DataType::Binary => binary.as_binary::<i32>().iter().collect(),
        DataType::LargeBinary => binary.as_binary::<i64>().iter().collect(),
        DataType::BinaryView => binary.as_binary_view().iter().collect(),
        other => {
            return Err(bad_type(
                path,
                name,
                "an image struct {bytes, path} or binary",
                other,
            ));
        }
    };
    rows.into_iter()
        .enumerate()
        .map(|(frame, b)| {
            b.map(<[u8]>::to_vec).ok_or_else(|| DataError::Image {
                path: path.into(),
                field: name.into(),
                frame,
                message: "no image bytes (null)".into(),
            })
        })
        .collect()
}
