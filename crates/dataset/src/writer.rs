//! Writing a LeRobotDataset v3.0: episodes are appended to shared parquet/MP4 files (rotated by
//! size), then `finish` writes `meta/` and moves the whole dataset into place atomically.

use crate::error::{io, DatasetError, Result};
use crate::fsutil::{atomic_bytes, temp_sibling};
use crate::meta::{
    format_path, Dtype, FeatureInfo, FeatureStats, Info, CODEBASE_VERSION, DATA_PATH, VIDEO_PATH,
};
use crate::table::{batch, write_parquet, Column};
use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Int64Array, LargeStringArray};
use arrow_schema::Field;
use reset_video::Mp4Writer;
use serde_json::{json, Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Frames per MP4 file before a new file is started (about 33 minutes at 10 fps).
const FRAMES_PER_VIDEO_FILE: usize = 20_000;
/// Rows per data parquet file before a new file is started.
const ROWS_PER_DATA_FILE: usize = 200_000;
const CHUNKS_SIZE: usize = 1000;

/// What a dataset holds: frame rate, robot type and the per-frame features (besides the five
/// LeRobot adds to every frame: timestamp, frame_index, episode_index, index, task_index).
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    pub fps: f32,
    pub robot_type: Option<String>,
    pub features: Vec<(String, FeatureInfo)>,
}

/// One episode to append.
#[derive(Debug, Clone, Default)]
pub struct EpisodeRecord {
    /// Natural-language task (LeRobot's `task`).
    pub task: String,
    pub length: usize,
    /// Every declared numeric feature, `length` rows each.
    pub columns: Vec<(String, Column)>,
    /// Every declared video feature: `length` RGB24 frames each.
    pub videos: Vec<(String, Vec<Vec<u8>>)>,
}

/// What `finish` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteSummary {
    pub root: PathBuf,
    pub episodes: usize,
    pub frames: usize,
    pub bytes: u64,
}

struct VideoStream {
    writer: Mp4Writer,
    width: u32,
    height: u32,
    chunk: usize,
    file: usize,
    frames_in_file: usize,
}

struct EpisodeMeta {
    index: usize,
    task: String,
    length: usize,
    data_chunk: usize,
    data_file: usize,
    from: usize,
    videos: Vec<(usize, usize, f64, f64)>,
    stats: Vec<(String, FeatureStats)>,
}

/// Per-channel pixel statistics from sampled pixels (values in [0, 1], as LeRobot reports).
#[derive(Clone)]
struct PixelStats {
    hist: [[u64; 256]; 3],
}

impl PixelStats {
    fn new() -> Self {
        Self {
            hist: [[0; 256]; 3],
        }
    }
    fn add_frame(&mut self, rgb: &[u8]) {
        for px in rgb.chunks_exact(3).step_by(7) {
            for (hist, &v) in self.hist.iter_mut().zip(px) {
                hist[v as usize] += 1;
            }
        }
    }
    fn merge(&mut self, o: &PixelStats) {
        for c in 0..3 {
            for v in 0..256 {
                self.hist[c][v] += o.hist[c][v];
            }
        }
    }
    fn stats(&self, frames: usize) -> FeatureStats {
        let mut s = FeatureStats::compute(&[], 0);
        s.count = vec![frames as u64];
        for c in 0..3 {
            let h = &self.hist[c];
            let n: u64 = h.iter().sum();
            let nf = n.max(1) as f64;
            let mean = h
                .iter()
                .enumerate()
                .map(|(v, &k)| v as f64 * k as f64)
                .sum::<f64>()
                / nf
                / 255.0;
            let var = h
                .iter()
                .enumerate()
                .map(|(v, &k)| (v as f64 / 255.0 - mean).powi(2) * k as f64)
                .sum::<f64>()
                / nf;
            let q = |p: f64| {
                let target = (p * (n.saturating_sub(1)) as f64).round() as u64;
                let mut acc = 0;
                for (v, &k) in h.iter().enumerate() {
                    acc += k;
                    if acc > target {
                        return v as f64 / 255.0;
                    }
                }
                1.0
            };
            s.min
                .push(h.iter().position(|&k| k > 0).unwrap_or(0) as f64 / 255.0);
            s.max
                .push(h.iter().rposition(|&k| k > 0).unwrap_or(0) as f64 / 255.0);
            s.mean.push(mean);
            s.std.push(var.sqrt());
            s.q01.push(q(0.01));
            s.q10.push(q(0.10));
            s.q50.push(q(0.50));
            s.q90.push(q(0.90));
            s.q99.push(q(0.99));
        }
        s
    }
}

/// Writes one dataset. Nothing appears at `root` until [`LeRobotWriter::finish`] succeeds.
pub struct LeRobotWriter {
    root: PathBuf,
    tmp: PathBuf,
    spec: DatasetSpec,
    tasks: Vec<String>,
    episodes: Vec<EpisodeMeta>,
    /// Rows of the current data file, by column (declared features then LeRobot's own).
    data: BTreeMap<String, Column>,
    data_rows: usize,
    data_file: usize,
    videos: BTreeMap<String, VideoStream>,
    video_stats: BTreeMap<String, PixelStats>,
    all_rows: BTreeMap<String, Column>,
    total_frames: usize,
}

const DEFAULT_INT: [&str; 4] = ["frame_index", "episode_index", "index", "task_index"];

impl LeRobotWriter {
    /// Start a dataset at `root` (which must not exist yet).
    pub fn create(root: &Path, spec: DatasetSpec) -> Result<Self> {
        if root.exists() {
            return Err(DatasetError::Invalid {
                path: root.to_path_buf(),
                message: "already exists".into(),
            });
        }
        if !(spec.fps.is_finite() && spec.fps > 0.0) {
            return Err(DatasetError::Invalid {
                path: root.to_path_buf(),
                message: format!("fps {} must be positive", spec.fps),
            });
        }
        let tmp = temp_sibling(root);
        remove_stale_temps(root);
        std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
        Ok(Self {
            root: root.to_path_buf(),
            tmp,
            spec,
            tasks: Vec::new(),
            episodes: Vec::new(),
            data: BTreeMap::new(),
            data_rows: 0,
            data_file: 0,
            videos: BTreeMap::new(),
            video_stats: BTreeMap::new(),
            all_rows: BTreeMap::new(),
            total_frames: 0,
        })
    }

    fn bad(&self, message: String) -> DatasetError {
        DatasetError::Episode {
            path: self.root.clone(),
            episode: self.episodes.len(),
            message,
        }
    }

    /// Append an episode; returns its index. Checks every feature's presence and shape.
    pub fn add_episode(&mut self, ep: &EpisodeRecord) -> Result<usize> {
        let n = ep.length;
        if n == 0 {
            return Err(self.bad("has no frames".into()));
        }
        let index = self.episodes.len();
        let mut cols: Vec<(String, Column)> = Vec::new();
        for (key, f) in &self.spec.features {
            match f.dtype {
                Dtype::Video => {
                    let frames = ep.videos.iter().find(|(k, _)| k == key).map(|(_, v)| v);
                    let frames =
                        frames.ok_or_else(|| self.bad(format!("video '{key}' missing")))?;
                    let (h, w) = (f.shape[0], f.shape[1]);
                    if frames.len() != n || frames.iter().any(|fr| fr.len() != h * w * 3) {
                        return Err(
                            self.bad(format!("video '{key}' needs {n} frames of {w}x{h}x3 bytes"))
                        );
                    }
                }
                _ => {
                    let c = ep.columns.iter().find(|(k, _)| k == key).map(|(_, c)| c);
                    let c = c.ok_or_else(|| self.bad(format!("feature '{key}' missing")))?;
                    if c.width() != f.width() || c.rows() != n || c.width() * n != c.as_f64().len()
                    {
                        return Err(self.bad(format!(
                            "feature '{key}' has {} rows of width {}, expected {n} rows of width {}",
                            c.rows(),
                            c.width(),
                            f.width()
                        )));
                    }
                    if c.as_f64().iter().any(|v| !v.is_finite()) {
                        return Err(self.bad(format!("feature '{key}' contains NaN or infinity")));
                    }
                    cols.push((key.clone(), c.clone()));
                }
            }
        }
        let task_index = match self.tasks.iter().position(|t| *t == ep.task) {
            Some(i) => i,
            None => {
                self.tasks.push(ep.task.clone());
                self.tasks.len() - 1
            }
        };
        if self.data_rows + n > ROWS_PER_DATA_FILE && self.data_rows > 0 {
            self.flush_data()?;
        }
        let from = self.total_frames;
        let fps = self.spec.fps;
        cols.push((
            "timestamp".into(),
            Column::F32 {
                width: 1,
                data: (0..n).map(|t| t as f32 / fps).collect(),
            },
        ));
        let ints: [Vec<i64>; 4] = [
            (0..n as i64).collect(),
            vec![index as i64; n],
            (from as i64..(from + n) as i64).collect(),
            vec![task_index as i64; n],
        ];
        for (name, data) in DEFAULT_INT.iter().zip(ints) {
            cols.push((name.to_string(), Column::I64 { width: 1, data }));
        }
        let mut stats = Vec::new();
        for (key, c) in &cols {
            stats.push((key.clone(), FeatureStats::compute(&c.as_f64(), c.width())));
            for target in [&mut self.data, &mut self.all_rows] {
                match target.get_mut(key) {
                    Some(acc) => {
                        acc.extend(c);
                    }
                    None => {
                        target.insert(key.clone(), c.clone());
                    }
                }
            }
        }
        let mut videos = Vec::new();
        for (key, frames) in &ep.videos {
            let f = self
                .spec
                .features
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, f)| f.clone());
            let f =
                f.ok_or_else(|| self.bad(format!("video '{key}' is not a declared feature")))?;
            let stream = self.video_stream(key, &f)?;
            let from_ts = stream.frames_in_file as f64 / fps as f64;
            // Each episode starts on a keyframe, so it decodes on its own.
            stream.writer.start_episode();
            for fr in frames {
                stream.writer.push_frame(fr)?;
            }
            stream.frames_in_file += n;
            videos.push((
                stream.chunk,
                stream.file,
                from_ts,
                from_ts + n as f64 / fps as f64,
            ));
            let mut ps = PixelStats::new();
            let step = (n / 20).max(1);
            for fr in frames.iter().step_by(step) {
                ps.add_frame(fr);
            }
            stats.push((key.clone(), ps.stats(n)));
            self.video_stats
                .entry(key.clone())
                .or_insert_with(PixelStats::new)
                .merge(&ps);
        }
        self.episodes.push(EpisodeMeta {
            index,
            task: ep.task.clone(),
            length: n,
            data_chunk: self.data_file / CHUNKS_SIZE,
            data_file: self.data_file % CHUNKS_SIZE,
            from,
            videos,
            stats,
        });
        self.data_rows += n;
        self.total_frames += n;
        Ok(index)
    }

    fn video_stream(&mut self, key: &str, f: &FeatureInfo) -> Result<&mut VideoStream> {
        let rotate = self
            .videos
            .get(key)
            .is_some_and(|s| s.frames_in_file >= FRAMES_PER_VIDEO_FILE);
        if rotate {
            let old = self.videos.remove(key).expect("present");
            let (chunk, file) = next_file(old.chunk, old.file);
            old.writer.finish()?;
            let path = self
                .tmp
                .join(format_path(VIDEO_PATH, Some(key), chunk, file));
            create_parent(&path)?;
            let writer = Mp4Writer::create(&path, old.width, old.height, self.spec.fps)?;
            self.videos.insert(
                key.to_string(),
                VideoStream {
                    writer,
                    width: old.width,
                    height: old.height,
                    chunk,
                    file,
                    frames_in_file: 0,
                },
            );
        }
        if !self.videos.contains_key(key) {
            let (h, w) = (f.shape[0] as u32, f.shape[1] as u32);
            let path = self.tmp.join(format_path(VIDEO_PATH, Some(key), 0, 0));
            create_parent(&path)?;
            let writer = Mp4Writer::create(&path, w, h, self.spec.fps)?;
            self.videos.insert(
                key.to_string(),
                VideoStream {
                    writer,
                    width: w,
                    height: h,
                    chunk: 0,
                    file: 0,
                    frames_in_file: 0,
                },
            );
        }
        Ok(self.videos.get_mut(key).expect("inserted"))
    }

    fn feature_infos(&self) -> Vec<(String, FeatureInfo)> {
        let mut all = self.spec.features.clone();
        all.push((
            "timestamp".into(),
            FeatureInfo {
                dtype: Dtype::Float32,
                shape: vec![1],
                names: None,
                info: None,
            },
        ));
        for k in DEFAULT_INT {
            all.push((
                k.into(),
                FeatureInfo {
                    dtype: Dtype::Int64,
                    shape: vec![1],
                    names: None,
                    info: None,
                },
            ));
        }
        all
    }

    fn flush_data(&mut self) -> Result<()> {
        if self.data_rows == 0 {
            return Ok(());
        }
        let path = self.tmp.join(format_path(
            DATA_PATH,
            None,
            self.data_file / CHUNKS_SIZE,
            self.data_file % CHUNKS_SIZE,
        ));
        let mut fields = Vec::new();
        let mut hf = Map::new();
        for (key, f) in self.feature_infos() {
            if f.dtype == Dtype::Video {
                continue;
            }
            let col = self.data.get(&key).expect("every feature has a column");
            let vector = f.shape != [1];
            fields.push(col.to_arrow(&key, vector));
            let dtype = match col {
                Column::F32 { .. } => "float32",
                Column::I64 { .. } => "int64",
            };
            let value = json!({"dtype": dtype, "_type": "Value"});
            hf.insert(
                key.clone(),
                if vector {
                    json!({"feature": value, "length": f.width(), "_type": "List"})
                } else {
                    value
                },
            );
        }
        let meta = HashMap::from([(
            "huggingface".to_string(),
            json!({"info": {"features": hf}}).to_string(),
        )]);
        let b = batch(fields, meta).map_err(|m| DatasetError::Invalid {
            path: path.clone(),
            message: m,
        })?;
        write_parquet(&path, &b)?;
        self.data.clear();
        self.data_rows = 0;
        self.data_file += 1;
        Ok(())
    }

    /// Write `meta/`, close the videos and move the dataset into place.
    pub fn finish(mut self) -> Result<WriteSummary> {
        if self.episodes.is_empty() {
            let _ = std::fs::remove_dir_all(&self.tmp);
            return Err(DatasetError::Empty {
                path: self.root.clone(),
            });
        }
        self.flush_data()?;
        for (_, s) in std::mem::take(&mut self.videos) {
            s.writer.finish()?;
        }
        self.write_tasks()?;
        self.write_episodes()?;
        self.write_stats()?;
        self.write_info()?;
        std::fs::rename(&self.tmp, &self.root).map_err(io(&self.root))?;
        Ok(WriteSummary {
            root: self.root.clone(),
            episodes: self.episodes.len(),
            frames: self.total_frames,
            bytes: crate::fsutil::dir_size(&self.root),
        })
    }

    fn write_tasks(&self) -> Result<()> {
        let path = self.tmp.join("meta/tasks.parquet");
        let idx: ArrayRef = Arc::new(Int64Array::from(
            (0..self.tasks.len() as i64).collect::<Vec<_>>(),
        ));
        let names: ArrayRef = Arc::new(LargeStringArray::from(
            self.tasks.iter().map(String::as_str).collect::<Vec<_>>(),
        ));
        // The task string is the pandas index, as LeRobot writes it.
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "attributes": {}, "creator": {"library": "reset-dataset", "version": env!("CARGO_PKG_VERSION")}, "pandas_version": "2.2.0"
        });
        let b = batch(
            vec![
                (
                    Field::new("task_index", arrow_schema::DataType::Int64, false),
                    idx,
                ),
                (
                    Field::new(
                        "__index_level_0__",
                        arrow_schema::DataType::LargeUtf8,
                        false,
                    ),
                    names,
                ),
            ],
            HashMap::from([("pandas".to_string(), pandas.to_string())]),
        )
        .map_err(|m| DatasetError::Invalid {
            path: path.clone(),
            message: m,
        })?;
        write_parquet(&path, &b)
    }

    fn write_episodes(&self) -> Result<()> {
        let path = self.tmp.join("meta/episodes/chunk-000/file-000.parquet");
        let int_col = |name: &str, f: &dyn Fn(&EpisodeMeta) -> i64| -> (Field, ArrayRef) {
            let a: ArrayRef = Arc::new(Int64Array::from(
                self.episodes.iter().map(f).collect::<Vec<_>>(),
            ));
            (Field::new(name, arrow_schema::DataType::Int64, false), a)
        };
        let mut cols = vec![int_col("episode_index", &|e| e.index as i64)];
        let mut tasks =
            ListBuilder::new(StringBuilder::new()).with_field(item(arrow_schema::DataType::Utf8));
        for e in &self.episodes {
            tasks.values().append_value(&e.task);
            tasks.append(true);
        }
        let tasks: ArrayRef = Arc::new(tasks.finish());
        cols.push((Field::new("tasks", tasks.data_type().clone(), true), tasks));
        cols.push(int_col("length", &|e| e.length as i64));
        cols.push(int_col("data/chunk_index", &|e| e.data_chunk as i64));
        cols.push(int_col("data/file_index", &|e| e.data_file as i64));
        cols.push(int_col("dataset_from_index", &|e| e.from as i64));
        cols.push(int_col("dataset_to_index", &|e| (e.from + e.length) as i64));
        for (v, key) in self
            .spec
            .features
            .iter()
            .filter(|(_, f)| f.dtype == Dtype::Video)
            .map(|(k, _)| k)
            .enumerate()
        {
            cols.push(int_col(&format!("videos/{key}/chunk_index"), &|e| {
                e.videos[v].0 as i64
            }));
            cols.push(int_col(&format!("videos/{key}/file_index"), &|e| {
                e.videos[v].1 as i64
            }));
            for (suffix, pick) in [("from_timestamp", 2usize), ("to_timestamp", 3)] {
                let vals: Vec<f64> = self
                    .episodes
                    .iter()
                    .map(|e| {
                        if pick == 2 {
                            e.videos[v].2
                        } else {
                            e.videos[v].3
                        }
                    })
                    .collect();
                let a: ArrayRef = Arc::new(arrow_array::Float64Array::from(vals));
                cols.push((
                    Field::new(
                        format!("videos/{key}/{suffix}"),
                        arrow_schema::DataType::Float64,
                        false,
                    ),
                    a,
                ));
            }
        }
        // Per-episode statistics, one list column per feature and statistic.
        let names: Vec<String> = self.episodes[0]
            .stats
            .iter()
            .map(|(k, _)| k.clone())
            .collect();
        let infos = self.feature_infos();
        for (fi, key) in names.iter().enumerate() {
            let dtype = infos.iter().find(|(k, _)| k == key).map(|(_, f)| f.dtype);
            for si in 0..9 {
                let stat_name = self.episodes[0].stats[fi].1.named()[si].0;
                let values = self.episodes.iter().map(|e| e.stats[fi].1.named()[si].1);
                let a: ArrayRef = match dtype {
                    // Image statistics are per channel, shaped [3, 1, 1] as LeRobot stores them.
                    Some(Dtype::Video) => {
                        let f64s = ListBuilder::new(Float64Builder::new())
                            .with_field(item(arrow_schema::DataType::Float64));
                        let inner_t =
                            arrow_schema::DataType::List(item(arrow_schema::DataType::Float64));
                        let mid = ListBuilder::new(f64s).with_field(item(inner_t.clone()));
                        let mid_t = arrow_schema::DataType::List(item(inner_t));
                        let mut b = ListBuilder::new(mid).with_field(item(mid_t));
                        for v in values {
                            for &x in v {
                                b.values().values().values().append_value(x);
                                b.values().values().append(true);
                                b.values().append(true);
                            }
                            b.append(true);
                        }
                        Arc::new(b.finish())
                    }
                    // Integer features keep integer min/max, as LeRobot writes them.
                    Some(Dtype::Int64) if stat_name == "min" || stat_name == "max" => {
                        let mut b = ListBuilder::new(Int64Builder::new())
                            .with_field(item(arrow_schema::DataType::Int64));
                        for v in values {
                            b.values()
                                .append_slice(&v.iter().map(|&x| x as i64).collect::<Vec<_>>());
                            b.append(true);
                        }
                        Arc::new(b.finish())
                    }
                    _ => {
                        let mut b = ListBuilder::new(Float64Builder::new())
                            .with_field(item(arrow_schema::DataType::Float64));
                        for v in values {
                            b.values().append_slice(v);
                            b.append(true);
                        }
                        Arc::new(b.finish())
                    }
                };
                cols.push((
                    Field::new(
                        format!("stats/{key}/{stat_name}"),
                        a.data_type().clone(),
                        true,
                    ),
                    a,
                ));
            }
            let mut b = ListBuilder::new(Int64Builder::new())
                .with_field(item(arrow_schema::DataType::Int64));
            for e in &self.episodes {
                b.values().append_slice(
                    &e.stats[fi]
                        .1
                        .count
                        .iter()
                        .map(|&c| c as i64)
                        .collect::<Vec<_>>(),
                );
                b.append(true);
            }
            let a: ArrayRef = Arc::new(b.finish());
            cols.push((
                Field::new(format!("stats/{key}/count"), a.data_type().clone(), true),
                a,
            ));
        }
        cols.push(int_col("meta/episodes/chunk_index", &|_| 0));
        cols.push(int_col("meta/episodes/file_index", &|_| 0));
        let b = batch(cols, HashMap::new()).map_err(|m| DatasetError::Invalid {
            path: path.clone(),
            message: m,
        })?;
        write_parquet(&path, &b)
    }

    fn write_stats(&self) -> Result<()> {
        let mut out = Map::new();
        let to_json = |s: &FeatureStats, video: bool| {
            let mut m = Map::new();
            for (name, v) in s.named() {
                // Image statistics are per channel with shape [3, 1, 1], as LeRobot stores them.
                let val = if video {
                    json!(v.iter().map(|x| json!([[x]])).collect::<Vec<_>>())
                } else {
                    json!(v)
                };
                m.insert(name.into(), val);
            }
            m.insert("count".into(), json!(s.count));
            Value::Object(m)
        };
        for (key, f) in self.feature_infos() {
            if f.dtype == Dtype::Video {
                let ps = self
                    .video_stats
                    .get(&key)
                    .cloned()
                    .unwrap_or_else(PixelStats::new);
                out.insert(key, to_json(&ps.stats(self.total_frames), true));
            } else if let Some(c) = self.all_rows.get(&key) {
                out.insert(
                    key,
                    to_json(&FeatureStats::compute(&c.as_f64(), c.width()), false),
                );
            }
        }
        let path = self.tmp.join("meta/stats.json");
        let text =
            serde_json::to_string_pretty(&Value::Object(out)).map_err(|e| DatasetError::Json {
                path: path.clone(),
                message: e.to_string(),
            })?;
        atomic_bytes(&path, text.as_bytes())
    }

    fn write_info(&self) -> Result<()> {
        let mut features = Map::new();
        for (key, f) in self.feature_infos() {
            features.insert(key, serde_json::to_value(&f).expect("features serialise"));
        }
        let has_video = self
            .spec
            .features
            .iter()
            .any(|(_, f)| f.dtype == Dtype::Video);
        let info = Info {
            codebase_version: CODEBASE_VERSION.into(),
            robot_type: self.spec.robot_type.clone(),
            total_episodes: self.episodes.len(),
            total_frames: self.total_frames,
            total_tasks: self.tasks.len(),
            chunks_size: CHUNKS_SIZE,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            fps: self.spec.fps as f64,
            splits: Map::from_iter([(
                "train".to_string(),
                Value::from(format!("0:{}", self.episodes.len())),
            )]),
            data_path: DATA_PATH.into(),
            video_path: has_video.then(|| VIDEO_PATH.into()),
            features,
            extra: Map::new(),
        };
        let path = self.tmp.join("meta/info.json");
        let mut info = serde_json::to_value(&info).map_err(|e| DatasetError::Json {
            path: path.clone(),
            message: e.to_string(),
        })?;
        info["fps"] = crate::meta::number(self.spec.fps as f64);
        let text = serde_json::to_string_pretty(&info).map_err(|e| DatasetError::Json {
            path: path.clone(),
            message: e.to_string(),
        })?;
        atomic_bytes(&path, text.as_bytes())
    }
}

impl Drop for LeRobotWriter {
    fn drop(&mut self) {
        // An unfinished dataset leaves nothing behind.
        if self.tmp.exists() && !self.root.exists() {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Remove what interrupted runs left: `.NAME.tmp-PID` siblings of `root`.
fn remove_stale_temps(root: &Path) {
    let (Some(dir), Some(name)) = (root.parent(), root.file_name()) else {
        return;
    };
    let prefix = format!(".{}.tmp-", name.to_string_lossy());
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
}

fn item(dt: arrow_schema::DataType) -> Arc<Field> {
    Arc::new(Field::new(crate::table::LIST_ITEM, dt, true))
}

fn create_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(dir) => std::fs::create_dir_all(dir).map_err(io(dir)),
        None => Ok(()),
    }
}

fn next_file(chunk: usize, file: usize) -> (usize, usize) {
    if file + 1 >= CHUNKS_SIZE {
        (chunk + 1, 0)
    } else {
        (chunk, file + 1)
    }
}
