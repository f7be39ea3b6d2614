//! Metrics as JSON lines: one JSON object per line, flushed as written, so a crashed run
//! keeps every line it wrote and `tail -f` shows progress.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::TrainError;

/// Appends JSON objects to a `.jsonl` file.
#[derive(Debug)]
pub struct MetricsWriter {
    path: PathBuf,
    file: File,
}

impl MetricsWriter {
    /// Create (or truncate) `path`.
    pub fn create(path: &Path) -> Result<Self, TrainError> {
        let file = File::create(path).map_err(|e| TrainError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Open `path` for appending (resume), keeping only the lines with `"step" < keep_below`:
    /// lines written after the checkpoint being resumed from are dropped, so the file
    /// matches an uninterrupted run.
    pub fn resume(path: &Path, keep_below: u64) -> Result<Self, TrainError> {
        let mut kept = Vec::new();
        if path.exists() {
            let f = File::open(path).map_err(|e| TrainError::io(path, e))?;
            for line in BufReader::new(f).lines() {
                let line = line.map_err(|e| TrainError::io(path, e))?;
                let step = serde_json::from_str::<Value>(&line)
                    .ok()
                    .and_then(|v| v.get("step").and_then(Value::as_u64));
                if matches!(step, Some(s) if s < keep_below) {
                    kept.push(line);
                }
            }
        }
        let mut w = Self::create(path)?;
        for line in kept {
            writeln!(w.file, "{line}").map_err(|e| TrainError::io(path, e))?;
        }
        w.file.flush().map_err(|e| TrainError::io(path, e))?;
        w.file = OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| TrainError::io(path, e))?;
        Ok(w)
    }

    /// Write one object as a line.
    pub fn write(&mut self, record: &Value) -> Result<(), TrainError> {
        let line = serde_json::to_string(record).map_err(|e| TrainError::Json {
            path: self.path.clone(),
            source: e,
        })?;
        writeln!(self.file, "{line}").map_err(|e| TrainError::io(&self.path, e))?;
        self.file.flush().map_err(|e| TrainError::io(&self.path, e))
    }
}

/// Read a JSON-lines file back.
pub fn read_jsonl(path: &Path) -> Result<Vec<Value>, TrainError> {
    let f = File::open(path).map_err(|e| TrainError::io(path, e))?;
    let mut out = Vec::new();
    for line in BufReader::new(f).lines() {
        let line = line.map_err(|e| TrainError::io(path, e))?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(serde_json::from_str(&line).map_err(|e| TrainError::Json {
            path: path.to_path_buf(),
            source: e,
        })?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn jsonl_roundtrip_and_resume_truncation() {
        let dir = std::env::temp_dir().join(format!("reset-nn-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.jsonl");
        let mut w = MetricsWriter::create(&p).unwrap();
        for s in 0..5u64 {
            w.write(&json!({"step": s, "loss": s as f64 * 0.5}))
                .unwrap();
        }
        drop(w);
        assert_eq!(read_jsonl(&p).unwrap().len(), 5);
        let mut w = MetricsWriter::resume(&p, 3).unwrap();
        w.write(&json!({"step": 3, "loss": 9.0})).unwrap();
        let v = read_jsonl(&p).unwrap();
        assert_eq!(v.len(), 4);
        assert_eq!(v[3]["loss"], 9.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
