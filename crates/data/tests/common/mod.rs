//! Damage for the corrupt-input tests: bytes cut short, and one PNG of a parquet image column
//! replaced in place (the rest of the file rewritten unchanged).

use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, BinaryArray, RecordBatch, StructArray};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

/// Rewrites the data file with `column`'s PNG bytes at file row `row` replaced by `damage(bytes)`.
pub fn damage_image(path: &Path, column: &str, row: usize, damage: impl Fn(&[u8]) -> Vec<u8>) {
    let batches = read_batches(path);
    let schema = batches[0].schema();
    let i = schema.index_of(column).unwrap();
    let mut out = Vec::new();
    let mut row0 = 0;
    for b in batches {
        let mut cols: Vec<ArrayRef> = b.columns().to_vec();
        let s = cols[i].as_any().downcast_ref::<StructArray>().unwrap();
        let bytes = s.column_by_name("bytes").unwrap();
        let bytes = bytes.as_any().downcast_ref::<BinaryArray>().unwrap();
        let rows: Vec<Vec<u8>> = (0..bytes.len())
            .map(|r| {
                let v = bytes.value(r);
                if row0 + r == row { damage(v) } else { v.to_vec() }
            })
            .collect();
        let mut children: Vec<ArrayRef> = s.columns().to_vec();
        let k = s.column_names().iter().position(|n| *n == "bytes").unwrap();
        children[k] = Arc::new(BinaryArray::from_iter_values(rows));
        cols[i] = Arc::new(StructArray::new(s.fields().clone(), children, s.nulls().cloned()));
        row0 += b.num_rows();
        out.push(RecordBatch::try_new(schema.clone(), cols).unwrap());
    }
    let mut w = ArrowWriter::try_new(std::fs::File::create(path).unwrap(), schema, None).unwrap();
    for b in &out {
        w.write(b).unwrap();
    }
    w.close().unwrap();
}

/// The first 60 % of some bytes: a PNG cut mid-stream.
pub fn cut60(b: &[u8]) -> Vec<u8> {
    b[..b.len() * 6 / 10].to_vec()
}

/// Every record batch of a parquet file.
pub fn read_batches(path: &Path) -> Vec<RecordBatch> {
    let file = std::fs::File::open(path).unwrap();
    ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap()
        .map(|b| b.unwrap())
        .collect()
}
