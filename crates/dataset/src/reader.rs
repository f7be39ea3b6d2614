//! Reading a LeRobotDataset v3.0 (ours, or one written by the `lerobot` package): metadata,
//! per-episode rows from the shared parquet files, and frames from the shared MP4s by
//! timestamp range. Every inconsistency is reported with the file it was found in.

use crate::error::{DatasetError, Result};
use crate::meta::{format_path, Dtype, Info};
use crate::table::{column, ints, numeric, read_parquet, Column};
use arrow_array::cast::AsArray;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where an episode's rows and frames live.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeIndex {
    pub index: usize,
    pub tasks: Vec<String>,
    pub length: usize,
    pub data_chunk: usize,
    pub data_file: usize,
    pub from: usize,
    pub to: usize,
    /// Per video key: (chunk, file, from_timestamp, to_timestamp).
    pub videos: BTreeMap<String, (usize, usize, f64, f64)>,
}

/// One episode's numeric features (all of them, LeRobot's own included).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRows {
    pub index: usize,
    pub task: String,
    pub columns: BTreeMap<String, Column>,
}

/// The instructions of a dataset's episodes ([`LeRobotDataset::episode_instructions`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeInstructions {
    /// The distinct instructions (episode task strings) in order of first appearance.
    pub texts: Vec<String>,
    /// Each episode's id among `texts`.
    pub ids: Vec<i64>,
    /// Each episode's length in frames.
    pub lens: Vec<usize>,
}

/// An opened dataset.
pub struct LeRobotDataset {
    root: PathBuf,
    pub info: Info,
    pub tasks: Vec<String>,
    pub episodes: Vec<EpisodeIndex>,
}

fn glob_parquet(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(chunks) = std::fs::read_dir(dir) {
        let mut chunks: Vec<_> = chunks
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        chunks.sort();
        for c in chunks {
            if let Ok(files) = std::fs::read_dir(&c) {
                let mut files: Vec<_> = files
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
                    .collect();
                files.sort();
                out.extend(files);
            }
        }
    }
    out
}

impl LeRobotDataset {
    /// Open and check a dataset: info, tasks, episode index (and its consistency).
    pub fn open(root: &Path) -> Result<Self> {
        if !root.is_dir() {
            return Err(DatasetError::Io {
                path: root.to_path_buf(),
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "dataset directory not found",
                ),
            });
        }
        let info = Info::load(&root.join("meta/info.json"))?;
        let tasks_path = root.join("meta/tasks.parquet");
        let tb = read_parquet(&tasks_path)?;
        let idx = ints(&tasks_path, &tb, "task_index")?;
        let names_col = ["__index_level_0__", "task"]
            .iter()
            .find_map(|n| tb.column_by_name(n))
            .ok_or_else(|| DatasetError::Column {
                path: tasks_path.clone(),
                column: "__index_level_0__".into(),
                message: "missing (no task strings)".into(),
            })?;
        let names: Vec<String> = if let Some(s) = names_col.as_string_opt::<i64>() {
            s.iter()
                .map(|v| v.unwrap_or_default().to_string())
                .collect()
        } else if let Some(s) = names_col.as_string_opt::<i32>() {
            s.iter()
                .map(|v| v.unwrap_or_default().to_string())
                .collect()
        } else {
            return Err(DatasetError::Column {
                path: tasks_path,
                column: "__index_level_0__".into(),
                message: "not strings".into(),
            });
        };
        let mut tasks = vec![String::new(); names.len()];
        for (i, name) in idx.iter().zip(names) {
            let i = *i as usize;
            if i >= tasks.len() {
                return Err(DatasetError::Column {
                    path: tasks_path,
                    column: "task_index".into(),
                    message: format!("index {i} out of range"),
                });
            }
            tasks[i] = name;
        }
        let mut episodes = Vec::new();
        let files = glob_parquet(&root.join("meta/episodes"));
        for path in &files {
            let b = read_parquet(path)?;
            let get = |name: &str| ints(path, &b, name);
            let (ep, len, dc, df, from, to) = (
                get("episode_index")?,
                get("length")?,
                get("data/chunk_index")?,
                get("data/file_index")?,
                get("dataset_from_index")?,
                get("dataset_to_index")?,
            );
            let tcol = column(path, &b, "tasks")?;
            let tlist = tcol
                .as_list_opt::<i32>()
                .ok_or_else(|| DatasetError::Column {
                    path: path.clone(),
                    column: "tasks".into(),
                    message: "not a list of strings".into(),
                })?;
            let mut video_cols = BTreeMap::new();
            for key in info.video_keys() {
                let c = ints(path, &b, &format!("videos/{key}/chunk_index"))?;
                let f = ints(path, &b, &format!("videos/{key}/file_index"))?;
                let ts = |s: &str| -> Result<Vec<f64>> {
                    let name = format!("videos/{key}/{s}");
                    Ok(numeric(path, &b, &name)?.as_f64())
                };
                video_cols.insert(
                    key.clone(),
                    (c, f, ts("from_timestamp")?, ts("to_timestamp")?),
                );
            }
            for r in 0..b.num_rows() {
                let t = tlist.value(r);
                let t = t
                    .as_string_opt::<i32>()
                    .map(|s| {
                        s.iter()
                            .map(|v| v.unwrap_or_default().to_string())
                            .collect()
                    })
                    .unwrap_or_default();
                let videos = video_cols
                    .iter()
                    .map(|(k, (c, f, a, z))| {
                        (k.clone(), (c[r] as usize, f[r] as usize, a[r], z[r]))
                    })
                    .collect();
                episodes.push(EpisodeIndex {
                    index: ep[r] as usize,
                    tasks: t,
                    length: len[r] as usize,
                    data_chunk: dc[r] as usize,
                    data_file: df[r] as usize,
                    from: from[r] as usize,
                    to: to[r] as usize,
                    videos,
                });
            }
        }
        let ep_path = root.join("meta/episodes");
        if episodes.is_empty() || info.total_episodes == 0 {
            return Err(DatasetError::Empty { path: ep_path });
        }
        episodes.sort_by_key(|e| e.index);
        for (k, e) in episodes.iter().enumerate() {
            if e.index != k {
                return Err(DatasetError::Episode {
                    path: ep_path,
                    episode: k,
                    message: format!(
                        "episode indices are not 0..n: found {} at position {k}",
                        e.index
                    ),
                });
            }
            if e.to < e.from || e.to - e.from != e.length {
                return Err(DatasetError::Episode {
                    path: ep_path,
                    episode: k,
                    message: format!(
                        "length {} does not match rows {}..{}",
                        e.length, e.from, e.to
                    ),
                });
            }
        }
        if episodes.len() != info.total_episodes {
            return Err(DatasetError::Invalid {
                path: root.join("meta/info.json"),
                message: format!(
                    "total_episodes is {} but meta/episodes lists {}",
                    info.total_episodes,
                    episodes.len()
                ),
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
            info,
            tasks,
            episodes,
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }
    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }
    pub fn num_frames(&self) -> usize {
        self.episodes.iter().map(|e| e.length).sum()
    }
    pub fn fps(&self) -> f64 {
        self.info.fps
    }

    fn episode_meta(&self, k: usize) -> Result<&EpisodeIndex> {
        self.episodes.get(k).ok_or(DatasetError::NoSuchEpisode {
            path: self.root.clone(),
            episode: k,
            count: self.episodes.len(),
        })
    }

    /// Path of a data file.
    pub fn data_path(&self, chunk: usize, file: usize) -> PathBuf {
        self.root
            .join(format_path(&self.info.data_path, None, chunk, file))
    }

    /// Path of a video file.
    pub fn video_path(&self, key: &str, chunk: usize, file: usize) -> PathBuf {
        let t = self
            .info
            .video_path
            .as_deref()
            .unwrap_or(crate::meta::VIDEO_PATH);
        self.root.join(format_path(t, Some(key), chunk, file))
    }

    /// The rows of episode `k`, every numeric feature checked against `info.json`.
    pub fn episode(&self, k: usize) -> Result<EpisodeRows> {
        let e = self.episode_meta(k)?.clone();
        let path = self.data_path(e.data_chunk, e.data_file);
        let b = read_parquet(&path)?;
        let index = ints(&path, &b, "index")?;
        let eps = ints(&path, &b, "episode_index")?;
        // Rows of this episode: by the global `index` column (files may hold several episodes).
        let start = index
            .iter()
            .position(|&i| i as usize == e.from)
            .ok_or_else(|| DatasetError::Episode {
                path: path.clone(),
                episode: k,
                message: format!("no row with index {} in this data file", e.from),
            })?;
        let end = start + e.length;
        if end > b.num_rows() || eps[start..end].iter().any(|&x| x as usize != k) {
            return Err(DatasetError::Episode {
                path: path.clone(),
                episode: k,
                message: format!(
                    "rows {}..{} do not all have episode_index {k} (mismatched episode indices)",
                    e.from, e.to
                ),
            });
        }
        let mut columns = BTreeMap::new();
        for key in self.info.features.keys() {
            let f = self.info.feature(&self.root.join("meta/info.json"), key)?;
            if matches!(f.dtype, Dtype::Video | Dtype::Image | Dtype::String) {
                continue;
            }
            let c = numeric(&path, &b, key)?;
            if c.width() != f.width() {
                return Err(DatasetError::Shape {
                    path: path.clone(),
                    feature: key.clone(),
                    expected: f.shape.clone(),
                    found: vec![c.width()],
                });
            }
            columns.insert(key.clone(), c.slice(start, end));
        }
        let task_index = columns
            .get("task_index")
            .and_then(|c| c.i64().map(|v| v[0]))
            .unwrap_or(0) as usize;
        let task = self
            .tasks
            .get(task_index)
            .cloned()
            .or_else(|| e.tasks.first().cloned())
            .unwrap_or_default();
        Ok(EpisodeRows {
            index: k,
            task,
            columns,
        })
    }

    /// The instructions of the episodes, read in one pass over their rows: the distinct
    /// instructions in order of first appearance, each episode's id among them and its length.
    /// (A trained network numbers its instructions this way, so a task of one's own gets the
    /// same ids from its data in every crate that reads it.)
    pub fn episode_instructions(&self) -> Result<EpisodeInstructions> {
        let mut out = EpisodeInstructions::default();
        for k in 0..self.num_episodes() {
            let rows = self.episode(k)?;
            out.lens.push(rows.len());
            let id = match out.texts.iter().position(|t| *t == rows.task) {
                Some(i) => i,
                None => {
                    out.texts.push(rows.task);
                    out.texts.len() - 1
                }
            };
            out.ids.push(id as i64);
        }
        Ok(out)
    }

    /// The RGB24 frames of episode `k` from camera `key`.
    pub fn frames(&self, k: usize, key: &str) -> Result<Vec<Vec<u8>>> {
        let e = self.episode_meta(k)?;
        let &(chunk, file, from, to) =
            e.videos
                .get(key)
                .ok_or_else(|| DatasetError::NoSuchFeature {
                    path: self.root.join("meta/info.json"),
                    feature: key.to_string(),
                    valid: self.info.video_keys().join(", "),
                })?;
        let path = self.video_path(key, chunk, file);
        // Half a frame of slack on both ends: timestamps are floats.
        let half = 0.5 / self.info.fps;
        let (_, frames) =
            reset_video::read_mp4_range(&path, (from - half) as f32, (to - half) as f32)?;
        if frames.len() != e.length {
            return Err(DatasetError::Episode {
                path,
                episode: k,
                message: format!(
                    "video has {} frames in [{from:.3}, {to:.3}) s, the episode has {}",
                    frames.len(),
                    e.length
                ),
            });
        }
        Ok(frames)
    }
}

/// Validate a whole dataset: every episode's rows and every video's frame count.
pub fn validate(ds: &LeRobotDataset) -> Result<()> {
    for k in 0..ds.num_episodes() {
        ds.episode(k)?;
        for key in ds.info.video_keys() {
            ds.frames(k, &key)?;
        }
    }
    Ok(())
}

impl EpisodeRows {
    pub fn get(&self, key: &str) -> Option<&Column> {
        self.columns.get(key)
    }
    pub fn len(&self) -> usize {
        self.columns.values().next().map(Column::rows).unwrap_or(0)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
