//! `meta/info.json`: the dataset description of the LeRobotDataset v3.0 layout, and feature
//! statistics (`meta/stats.json`, the `stats/*` columns of the episodes table).

use crate::error::{DatasetError, Result};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::path::Path;

pub const CODEBASE_VERSION: &str = "v3.0";
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// Element type of a feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dtype {
    Float32,
    Float64,
    Int64,
    Bool,
    Video,
    Image,
    String,
}

/// One entry of `info.json`'s `features`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureInfo {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Option<Value>,
    /// Video details (`video.codec`, `video.fps`, …) for `dtype: video`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<Map<String, Value>>,
}

impl FeatureInfo {
    /// Number of scalar elements per frame (product of the shape).
    pub fn width(&self) -> usize {
        self.shape.iter().product::<usize>().max(1)
    }

    pub fn vector(dtype: Dtype, n: usize, names: Option<&[&str]>) -> Self {
        Self {
            dtype,
            shape: vec![n],
            names: names
                .map(|n| Value::from(n.iter().map(|s| Value::from(*s)).collect::<Vec<_>>())),
            info: None,
        }
    }

    pub fn video(height: u32, width: u32, fps: f32) -> Self {
        let mut info = Map::new();
        info.insert("video.height".into(), height.into());
        info.insert("video.width".into(), width.into());
        info.insert("video.codec".into(), "h264".into());
        info.insert("video.pix_fmt".into(), "yuv420p".into());
        info.insert("video.is_depth_map".into(), false.into());
        info.insert("video.fps".into(), number(fps as f64));
        info.insert("video.channels".into(), 3.into());
        info.insert("has_audio".into(), false.into());
        Self {
            dtype: Dtype::Video,
            shape: vec![height as usize, width as usize, 3],
            names: Some(serde_json::json!(["height", "width", "channels"])),
            info: Some(info),
        }
    }
}

/// `meta/info.json`. Unknown keys are kept and written back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    #[serde(default)]
    pub robot_type: Option<String>,
    pub total_episodes: usize,
    pub total_frames: usize,
    pub total_tasks: usize,
    #[serde(default = "default_chunks")]
    pub chunks_size: usize,
    #[serde(default = "default_data_mb")]
    pub data_files_size_in_mb: usize,
    #[serde(default = "default_video_mb")]
    pub video_files_size_in_mb: usize,
    pub fps: f64,
    #[serde(default)]
    pub splits: Map<String, Value>,
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: Map<String, Value>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

fn default_chunks() -> usize {
    1000
}
fn default_data_mb() -> usize {
    100
}
fn default_video_mb() -> usize {
    200
}

impl Info {
    /// Parse and check `info.json`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(DatasetError::MissingInfo {
                    path: path.to_path_buf(),
                })
            }
            Err(source) => {
                return Err(DatasetError::Io {
                    path: path.to_path_buf(),
                    source,
                })
            }
        };
        let info: Info = serde_json::from_str(&text).map_err(|e| DatasetError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if info.codebase_version != CODEBASE_VERSION {
            return Err(DatasetError::Version {
                path: path.to_path_buf(),
                found: info.codebase_version,
            });
        }
        for key in info.features.keys() {
            info.feature(path, key)?;
        }
        Ok(info)
    }

    /// A typed view of one feature.
    pub fn feature(&self, path: &Path, key: &str) -> Result<FeatureInfo> {
        let v = self
            .features
            .get(key)
            .ok_or_else(|| DatasetError::NoSuchFeature {
                path: path.to_path_buf(),
                feature: key.to_string(),
                valid: self.features.keys().cloned().collect::<Vec<_>>().join(", "),
            })?;
        serde_json::from_value(v.clone()).map_err(|e| DatasetError::Json {
            path: path.to_path_buf(),
            message: format!("feature '{key}': {e}"),
        })
    }

    /// Keys of video features, in declaration order.
    pub fn video_keys(&self) -> Vec<String> {
        self.features
            .iter()
            .filter(|(_, v)| v.get("dtype").and_then(Value::as_str) == Some("video"))
            .map(|(k, _)| k.clone())
            .collect()
    }
}

/// A JSON number, integral when the value is (LeRobot writes `"fps": 10`, not `10.0`).
pub fn number(v: f64) -> Value {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        Value::from(v as i64)
    } else {
        Value::from(v)
    }
}

/// Expand a LeRobot path template (`{chunk_index:03d}`, `{file_index:03d}`, `{video_key}`).
pub fn format_path(template: &str, video_key: Option<&str>, chunk: usize, file: usize) -> String {
    let mut s = template.replace("{chunk_index:03d}", &format!("{chunk:03}"));
    s = s.replace("{file_index:03d}", &format!("{file:03}"));
    if let Some(k) = video_key {
        s = s.replace("{video_key}", k);
    }
    s
}

/// Statistics of one feature, per element (LeRobot's min/max/mean/std/count/q01…q99).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: Vec<u64>,
    pub q01: Vec<f64>,
    pub q10: Vec<f64>,
    pub q50: Vec<f64>,
    pub q90: Vec<f64>,
    pub q99: Vec<f64>,
}

pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// Linear-interpolated quantile of sorted values (numpy's default).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

impl FeatureStats {
    /// Stats of `rows` rows of `width` values each (row-major).
    pub fn compute(values: &[f64], width: usize) -> Self {
        let rows = values.len().checked_div(width).unwrap_or(0);
        let mut s = FeatureStats {
            min: vec![],
            max: vec![],
            mean: vec![],
            std: vec![],
            count: vec![rows as u64],
            q01: vec![],
            q10: vec![],
            q50: vec![],
            q90: vec![],
            q99: vec![],
        };
        for d in 0..width {
            let mut col: Vec<f64> = (0..rows).map(|r| values[r * width + d]).collect();
            col.sort_by(f64::total_cmp);
            let n = col.len().max(1) as f64;
            let mean = col.iter().sum::<f64>() / n;
            let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            s.min.push(col.first().copied().unwrap_or(0.0));
            s.max.push(col.last().copied().unwrap_or(0.0));
            s.mean.push(mean);
            s.std.push(var.sqrt());
            s.q01.push(quantile(&col, 0.01));
            s.q10.push(quantile(&col, 0.10));
            s.q50.push(quantile(&col, 0.50));
            s.q90.push(quantile(&col, 0.90));
            s.q99.push(quantile(&col, 0.99));
        }
        s
    }

    /// The quantile vectors by LeRobot name.
    pub fn named(&self) -> [(&'static str, &Vec<f64>); 9] {
        [
            ("min", &self.min),
            ("max", &self.max),
            ("mean", &self.mean),
            ("std", &self.std),
            ("q01", &self.q01),
            ("q10", &self.q10),
            ("q50", &self.q50),
            ("q90", &self.q90),
            ("q99", &self.q99),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_linear() {
        // numpy.quantile([1, 2, 3, 4], [0.1, 0.5, 0.9]) = [1.3, 2.5, 3.7]
        let v = [1.0, 2.0, 3.0, 4.0];
        assert!((quantile(&v, 0.1) - 1.3).abs() < 1e-12);
        assert!((quantile(&v, 0.5) - 2.5).abs() < 1e-12);
        assert!((quantile(&v, 0.9) - 3.7).abs() < 1e-12);
    }

    #[test]
    fn stats_hand_computed() {
        // Two columns: [0, 10], [2, 10], [4, 10] → mean [2, 10], population std [1.633, 0].
        let s = FeatureStats::compute(&[0.0, 10.0, 2.0, 10.0, 4.0, 10.0], 2);
        assert_eq!(s.min, vec![0.0, 10.0]);
        assert_eq!(s.max, vec![4.0, 10.0]);
        assert_eq!(s.mean, vec![2.0, 10.0]);
        assert!((s.std[0] - (8.0f64 / 3.0).sqrt()).abs() < 1e-12 && s.std[1] == 0.0);
        assert_eq!(s.count, vec![3]);
    }

    #[test]
    fn path_templates() {
        assert_eq!(
            format_path(DATA_PATH, None, 0, 12),
            "data/chunk-000/file-012.parquet"
        );
        assert_eq!(
            format_path(VIDEO_PATH, Some("observation.images.top"), 1, 0),
            "videos/observation.images.top/chunk-001/file-000.mp4"
        );
    }

    #[test]
    fn reads_the_lerobot_fixture_info() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/lerobot_v3_h264/meta/info.json");
        let info = Info::load(&p).unwrap();
        assert_eq!(info.total_episodes, 2);
        assert_eq!(
            info.video_keys(),
            vec!["observation.images.top".to_string()]
        );
        assert_eq!(
            info.feature(&p, "observation.state").unwrap().shape,
            vec![3]
        );
    }
}
