//! Columns and their Arrow/Parquet form: numeric per-frame features become `float`/`int64`
//! columns (shape `[1]`) or `fixed_size_list` columns (vectors), as LeRobot writes them.

use crate::error::{io, DatasetError, Result};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int64Type};
use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// Name of list element fields, as pyarrow writes them.
pub const LIST_ITEM: &str = "element";

/// The values of one numeric feature over a run of frames, row-major.
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    F32 { width: usize, data: Vec<f32> },
    I64 { width: usize, data: Vec<i64> },
}

impl Column {
    pub fn width(&self) -> usize {
        match self {
            Column::F32 { width, .. } | Column::I64 { width, .. } => *width,
        }
    }
    pub fn rows(&self) -> usize {
        let w = self.width().max(1);
        match self {
            Column::F32 { data, .. } => data.len() / w,
            Column::I64 { data, .. } => data.len() / w,
        }
    }
    /// Values as f64 (for statistics).
    pub fn as_f64(&self) -> Vec<f64> {
        match self {
            Column::F32 { data, .. } => data.iter().map(|&v| v as f64).collect(),
            Column::I64 { data, .. } => data.iter().map(|&v| v as f64).collect(),
        }
    }
    pub fn f32(&self) -> Option<&[f32]> {
        match self {
            Column::F32 { data, .. } => Some(data),
            _ => None,
        }
    }
    pub fn i64(&self) -> Option<&[i64]> {
        match self {
            Column::I64 { data, .. } => Some(data),
            _ => None,
        }
    }
    /// Rows `from..to`.
    pub fn slice(&self, from: usize, to: usize) -> Column {
        match self {
            Column::F32 { width, data } => Column::F32 {
                width: *width,
                data: data[from * width..to * width].to_vec(),
            },
            Column::I64 { width, data } => Column::I64 {
                width: *width,
                data: data[from * width..to * width].to_vec(),
            },
        }
    }
    pub fn extend(&mut self, other: &Column) -> bool {
        match (self, other) {
            (Column::F32 { width: a, data }, Column::F32 { width: b, data: d }) if a == b => {
                data.extend_from_slice(d)
            }
            (Column::I64 { width: a, data }, Column::I64 { width: b, data: d }) if a == b => {
                data.extend_from_slice(d)
            }
            _ => return false,
        }
        true
    }

    /// The Arrow field and array of this column (`vector` forces a list even for width 1).
    pub fn to_arrow(&self, name: &str, vector: bool) -> (Field, ArrayRef) {
        let (elem, values): (DataType, ArrayRef) = match self {
            Column::F32 { data, .. } => (
                DataType::Float32,
                Arc::new(Float32Array::from(data.clone())),
            ),
            Column::I64 { data, .. } => (DataType::Int64, Arc::new(Int64Array::from(data.clone()))),
        };
        if !vector {
            return (Field::new(name, elem, false), values);
        }
        // pyarrow (and so LeRobot) names the list element field "element".
        let item = Arc::new(Field::new(LIST_ITEM, elem, true));
        let w = self.width() as i32;
        let arr = FixedSizeListArray::new(item.clone(), w, values, None);
        (
            Field::new(name, DataType::FixedSizeList(item, w), false),
            Arc::new(arr),
        )
    }

    /// Read a column from Arrow: primitive, `fixed_size_list` or `list` of f32/f64/i64.
    pub fn from_arrow(arr: &dyn Array) -> std::result::Result<Column, String> {
        fn prim(a: &dyn Array, width: usize) -> std::result::Result<Column, String> {
            if a.null_count() > 0 {
                return Err("contains nulls".into());
            }
            if let Some(p) = a.as_primitive_opt::<Float32Type>() {
                return Ok(Column::F32 {
                    width,
                    data: p.values().to_vec(),
                });
            }
            if let Some(p) = a.as_primitive_opt::<Float64Type>() {
                return Ok(Column::F32 {
                    width,
                    data: p.values().iter().map(|&v| v as f32).collect(),
                });
            }
            if let Some(p) = a.as_primitive_opt::<Int64Type>() {
                return Ok(Column::I64 {
                    width,
                    data: p.values().to_vec(),
                });
            }
            Err(format!("unsupported element type {}", a.data_type()))
        }
        if let Some(l) = arr.as_fixed_size_list_opt() {
            let w = l.value_length() as usize;
            let start = l.offset() * w;
            let vals = l.values().slice(start, l.len() * w);
            return prim(vals.as_ref(), w);
        }
        if let Some(l) = arr.as_list_opt::<i32>() {
            let offs = l.value_offsets();
            let w = if l.is_empty() {
                0
            } else {
                (offs[1] - offs[0]) as usize
            };
            if offs.windows(2).any(|p| (p[1] - p[0]) as usize != w) {
                return Err("list rows have different lengths".into());
            }
            let vals = l
                .values()
                .slice(offs[0] as usize, (offs[l.len()] - offs[0]) as usize);
            return prim(vals.as_ref(), w);
        }
        prim(arr, 1)
    }
}

/// Write record batches to a parquet file (snappy, as LeRobot does) atomically.
pub fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<()> {
    let perr = |e: parquet::errors::ParquetError| DatasetError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    crate::fsutil::atomic_file(path, |file| {
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let mut w = ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(perr)?;
        w.write(batch).map_err(perr)?;
        w.close().map_err(perr)?;
        Ok(())
    })
}

/// Read a whole parquet file into one record batch.
pub fn read_parquet(path: &Path) -> Result<RecordBatch> {
    let perr = |m: String| DatasetError::Parquet {
        path: path.to_path_buf(),
        message: m,
    };
    let file = std::fs::File::open(path).map_err(io(path))?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| perr(e.to_string()))?;
    let schema = builder.schema().clone();
    let reader = builder.build().map_err(|e| perr(e.to_string()))?;
    let mut batches = Vec::new();
    for b in reader {
        batches.push(b.map_err(|e| perr(e.to_string()))?);
    }
    arrow_select_concat(&schema, &batches).map_err(perr)
}

fn arrow_select_concat(
    schema: &Arc<Schema>,
    batches: &[RecordBatch],
) -> std::result::Result<RecordBatch, String> {
    arrow_select::concat::concat_batches(schema, batches).map_err(|e| e.to_string())
}

/// Column `name` of a batch, or a clear error naming file and column.
pub fn column<'a>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| DatasetError::Column {
            path: path.to_path_buf(),
            column: name.to_string(),
            message: "missing".into(),
        })
}

/// A numeric column as [`Column`].
pub fn numeric(path: &Path, batch: &RecordBatch, name: &str) -> Result<Column> {
    Column::from_arrow(column(path, batch, name)?.as_ref()).map_err(|m| DatasetError::Column {
        path: path.to_path_buf(),
        column: name.to_string(),
        message: m,
    })
}

/// An int64 scalar column.
pub fn ints(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<i64>> {
    match numeric(path, batch, name)? {
        Column::I64 { width: 1, data } => Ok(data),
        other => Err(DatasetError::Column {
            path: path.to_path_buf(),
            column: name.to_string(),
            message: format!(
                "expected int64 scalars, found width-{} column",
                other.width()
            ),
        }),
    }
}

/// A batch from named columns, with schema metadata.
pub fn batch(
    fields: Vec<(Field, ArrayRef)>,
    metadata: HashMap<String, String>,
) -> std::result::Result<RecordBatch, String> {
    let (f, a): (Vec<Field>, Vec<ArrayRef>) = fields.into_iter().unzip();
    let schema = Arc::new(Schema::new_with_metadata(f, metadata));
    RecordBatch::try_new(schema, a).map_err(|e| e.to_string())
}
