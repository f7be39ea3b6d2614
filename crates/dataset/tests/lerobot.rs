//! LeRobotDataset v3.0: our writer and reader round-trip exactly; datasets written by the
//! `lerobot` package (fixtures from `tests/fixtures/make_lerobot_fixtures.py`) read correctly;
//! every kind of bad input gives one clear error naming the file.

use reset_dataset::*;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reset-dataset-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn spec() -> DatasetSpec {
    DatasetSpec {
        fps: 10.0,
        robot_type: Some("reset_sim".into()),
        features: vec![
            (
                "observation.images.top".into(),
                FeatureInfo::video(32, 48, 10.0),
            ),
            (
                "observation.state".into(),
                FeatureInfo::vector(Dtype::Float32, 3, Some(&["x", "y", "theta"])),
            ),
            (
                "action".into(),
                FeatureInfo::vector(Dtype::Float32, 5, None),
            ),
            (
                "play.primitive_class".into(),
                FeatureInfo {
                    dtype: Dtype::Int64,
                    shape: vec![1],
                    names: None,
                    info: None,
                },
            ),
        ],
    }
}

fn episode(k: usize, n: usize) -> EpisodeRecord {
    let frames = (0..n)
        .map(|t| {
            let mut f = vec![0u8; 32 * 48 * 3];
            for (i, px) in f.chunks_exact_mut(3).enumerate() {
                let (x, y) = (i % 48, i / 48);
                let on = x >= 4 + 2 * t && x < 14 + 2 * t && (10..20).contains(&y);
                let c = if on {
                    [240, 200, 30]
                } else {
                    [30, 90, (x * 5) as u8]
                };
                px.copy_from_slice(&c);
            }
            f
        })
        .collect();
    EpisodeRecord {
        task: if k.is_multiple_of(2) {
            "serve burger".into()
        } else {
            "serve banana".into()
        },
        length: n,
        columns: vec![
            (
                "observation.state".into(),
                Column::F32 {
                    width: 3,
                    data: (0..n * 3).map(|i| (i + k) as f32 * 0.01).collect(),
                },
            ),
            (
                "action".into(),
                Column::F32 {
                    width: 5,
                    data: (0..n * 5).map(|i| -(i as f32) * 0.5).collect(),
                },
            ),
            (
                "play.primitive_class".into(),
                Column::I64 {
                    width: 1,
                    data: (0..n as i64).map(|i| i % 3).collect(),
                },
            ),
        ],
        videos: vec![("observation.images.top".into(), frames)],
    }
}

fn write(root: &Path, lengths: &[usize]) -> WriteSummary {
    let mut w = LeRobotWriter::create(root, spec()).unwrap();
    for (k, &n) in lengths.iter().enumerate() {
        assert_eq!(w.add_episode(&episode(k, n)).unwrap(), k);
    }
    w.finish().unwrap()
}

#[test]
fn round_trip_gives_back_identical_arrays() {
    let d = tmp("roundtrip");
    let root = d.join("ds");
    let s = write(&root, &[7, 12, 5]);
    assert_eq!((s.episodes, s.frames), (3, 24));
    let ds = LeRobotDataset::open(&root).unwrap();
    assert_eq!(ds.num_episodes(), 3);
    assert_eq!(
        ds.tasks,
        vec!["serve burger".to_string(), "serve banana".to_string()]
    );
    for (k, n) in [(0usize, 7usize), (1, 12), (2, 5)] {
        let e = ds.episode(k).unwrap();
        let orig = episode(k, n);
        for (key, col) in &orig.columns {
            assert_eq!(e.get(key).unwrap(), col, "{key} of episode {k}");
        }
        assert_eq!(
            e.get("frame_index").unwrap().i64().unwrap(),
            (0..n as i64).collect::<Vec<_>>()
        );
        assert_eq!(
            e.get("episode_index").unwrap().i64().unwrap(),
            vec![k as i64; n]
        );
        assert_eq!(e.task, orig.task);
        let frames = ds.frames(k, "observation.images.top").unwrap();
        assert_eq!(frames.len(), n);
        // Video is lossy: check it is close (mean absolute error of a few levels).
        let mae: f64 = frames
            .iter()
            .zip(&orig.videos[0].1)
            .map(|(a, b)| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (*x as f64 - *y as f64).abs())
                    .sum::<f64>()
                    / a.len() as f64
            })
            .sum::<f64>()
            / n as f64;
        assert!(mae < 6.0, "episode {k}: mean abs error {mae}");
    }
    validate(&ds).unwrap();
}

#[test]
fn episode_instructions_number_the_distinct_instructions_in_order() {
    let d = tmp("instructions");
    let root = d.join("ds");
    write(&root, &[4, 6, 5, 3]);
    let ds = LeRobotDataset::open(&root).unwrap();
    let ins = ds.episode_instructions().unwrap();
    // Episodes alternate burger, banana (`episode`): two texts, ids by first appearance.
    assert_eq!(ins.texts, vec!["serve burger", "serve banana"]);
    assert_eq!(ins.ids, vec![0, 1, 0, 1]);
    assert_eq!(ins.lens, vec![4, 6, 5, 3]);
}

#[test]
fn same_input_same_bytes() {
    let d = tmp("bytes");
    write(&d.join("a"), &[6, 4]);
    write(&d.join("b"), &[6, 4]);
    for f in [
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
        "videos/observation.images.top/chunk-000/file-000.mp4",
    ] {
        assert_eq!(
            std::fs::read(d.join("a").join(f)).unwrap(),
            std::fs::read(d.join("b").join(f)).unwrap(),
            "{f} differs"
        );
    }
}

#[test]
fn reads_a_dataset_written_by_lerobot() {
    let ds = LeRobotDataset::open(&fixture("lerobot_v3_h264")).unwrap();
    assert_eq!((ds.num_episodes(), ds.num_frames()), (2, 24));
    assert_eq!(
        ds.tasks,
        vec!["serve burger".to_string(), "serve banana".to_string()]
    );
    let e = ds.episode(1).unwrap();
    assert_eq!(e.task, "serve banana");
    // make_lerobot_fixtures.py: state = [t * 0.01, ep * 0.1, 0], action = state + 0.01.
    let state = e.get("observation.state").unwrap().f32().unwrap();
    assert!((state[3 * 5] - 0.05).abs() < 1e-6 && (state[1] - 0.1).abs() < 1e-6);
    let action = e.get("action").unwrap().f32().unwrap();
    assert!((action[3 * 5] - 0.06).abs() < 1e-6);
    let frames = ds.frames(1, "observation.images.top").unwrap();
    assert_eq!(frames.len(), 12);
    // The yellow square moves 3 px a frame to the right.
    let cx = |f: &Vec<u8>| {
        let xs: Vec<usize> = f
            .chunks_exact(3)
            .enumerate()
            .filter(|(_, p)| p[0] > 200 && p[1] > 150 && p[2] < 100)
            .map(|(i, _)| i % 64)
            .collect();
        xs.iter().sum::<usize>() as f64 / xs.len().max(1) as f64
    };
    let (a, b) = (cx(&frames[0]), cx(&frames[10]));
    assert!(
        ((b - a) / 10.0 - 3.0).abs() < 0.3,
        "square moved {a} -> {b}"
    );
}

#[test]
#[cfg(not(feature = "ffmpeg"))]
fn av1_dataset_reads_rows_and_says_why_frames_fail() {
    let ds = LeRobotDataset::open(&fixture("lerobot_v3_av1")).unwrap();
    assert_eq!(ds.episode(0).unwrap().len(), 12);
    let err = ds
        .frames(0, "observation.images.top")
        .unwrap_err()
        .to_string();
    assert!(
        err.to_lowercase().contains("av1") && err.contains("file-000.mp4"),
        "{err}"
    );
}

#[test]
#[cfg(feature = "ffmpeg")]
fn av1_dataset_written_by_lerobot_reads_with_ffmpeg() {
    let ds = LeRobotDataset::open(&fixture("lerobot_v3_av1")).unwrap();
    for k in 0..2 {
        let frames = ds.frames(k, "observation.images.top").unwrap();
        assert_eq!(frames.len(), 12);
        assert_eq!(frames[0].len(), 64 * 64 * 3);
    }
    validate(&ds).unwrap();
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

fn broken(name: &str, f: impl FnOnce(&Path)) -> (PathBuf, String) {
    let d = tmp(name);
    let root = d.join("ds");
    copy_dir(&fixture("lerobot_v3_h264"), &root);
    f(&root);
    let msg = match LeRobotDataset::open(&root).and_then(|ds| validate(&ds)) {
        Ok(()) => panic!("{name}: broken dataset was accepted"),
        Err(e) => e.to_string(),
    };
    (root, msg)
}

fn truncate(path: &Path) {
    let b = std::fs::read(path).unwrap();
    std::fs::write(path, &b[..b.len() / 2]).unwrap();
}

#[test]
fn truncated_parquet_names_the_file() {
    let (_, msg) = broken("trunc-parquet", |r| {
        truncate(&r.join("data/chunk-000/file-000.parquet"))
    });
    assert!(
        msg.contains("data/chunk-000/file-000.parquet") && msg.contains("parquet"),
        "{msg}"
    );
}

#[test]
fn truncated_mp4_names_the_file() {
    let (_, msg) = broken("trunc-mp4", |r| {
        truncate(&r.join("videos/observation.images.top/chunk-000/file-000.mp4"))
    });
    assert!(msg.contains("file-000.mp4"), "{msg}");
}

#[test]
fn missing_info_is_reported() {
    let (_, msg) = broken("no-info", |r| {
        std::fs::remove_file(r.join("meta/info.json")).unwrap()
    });
    assert!(
        msg.contains("meta/info.json") && msg.contains("missing"),
        "{msg}"
    );
}

#[test]
fn wrong_feature_shape_is_reported() {
    let (_, msg) = broken("shape", |r| {
        let p = r.join("meta/info.json");
        let s = std::fs::read_to_string(&p).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&s).unwrap();
        v["features"]["action"]["shape"] = serde_json::json!([4]);
        std::fs::write(&p, v.to_string()).unwrap();
    });
    assert!(
        msg.contains("'action'") && msg.contains("[4]") && msg.contains("file-000.parquet"),
        "{msg}"
    );
}

#[test]
fn empty_dataset_is_reported() {
    let (_, msg) = broken("empty", |r| {
        std::fs::remove_dir_all(r.join("meta/episodes")).unwrap()
    });
    assert!(
        msg.contains("no episodes") && msg.contains("meta/episodes"),
        "{msg}"
    );
}

#[test]
fn mismatched_episode_indices_are_reported() {
    // Our own dataset, then claim the second episode starts where the first does.
    let d = tmp("mismatch");
    let root = d.join("ds");
    write(&root, &[4, 4]);
    let p = root.join("meta/info.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    v["total_episodes"] = serde_json::json!(3);
    std::fs::write(&p, v.to_string()).unwrap();
    let msg = LeRobotDataset::open(&root).err().unwrap().to_string();
    assert!(
        msg.contains("total_episodes is 3") && msg.contains("info.json"),
        "{msg}"
    );
}

#[test]
fn bad_episodes_are_rejected_and_leave_nothing() {
    let d = tmp("bad-episode");
    let root = d.join("ds");
    let mut w = LeRobotWriter::create(&root, spec()).unwrap();
    let mut e = episode(0, 4);
    e.columns[1].1 = Column::F32 {
        width: 4,
        data: vec![0.0; 16],
    };
    let msg = w.add_episode(&e).unwrap_err().to_string();
    assert!(msg.contains("'action'") && msg.contains("width 4"), "{msg}");
    let mut e = episode(0, 4);
    if let Column::F32 { data, .. } = &mut e.columns[0].1 {
        data[2] = f32::NAN;
    }
    assert!(w.add_episode(&e).unwrap_err().to_string().contains("NaN"));
    drop(w);
    assert!(!root.exists());
    assert_eq!(
        std::fs::read_dir(&d).unwrap().count(),
        0,
        "temporary files left behind"
    );
    // An empty writer finishes with an error, not an empty dataset.
    let w = LeRobotWriter::create(&root, spec()).unwrap();
    assert!(w.finish().unwrap_err().to_string().contains("no episodes"));
    assert!(!root.exists());
}

#[test]
fn an_interrupted_write_leaves_no_dataset_and_is_cleaned_up() {
    let d = tmp("interrupted");
    let root = d.join("ds");
    // A run killed mid-way leaves its temporary directory (another process id).
    let stale = d.join(".ds.tmp-999999");
    std::fs::create_dir_all(stale.join("data")).unwrap();
    assert!(LeRobotDataset::open(&root).is_err());
    write(&root, &[3]);
    assert!(!stale.exists(), "stale temporary directory was not removed");
    assert_eq!(LeRobotDataset::open(&root).unwrap().num_episodes(), 1);
}

#[test]
fn rows_with_the_wrong_episode_index_are_reported() {
    use arrow_array::{ArrayRef, Int64Array};
    // Our own dataset, then rewrite the data file so episode 1's rows claim episode 0.
    let d = tmp("wrong-episode-index");
    let root = d.join("ds");
    write(&root, &[3, 3]);
    let path = root.join("data/chunk-000/file-000.parquet");
    let b = reset_dataset::table::read_parquet(&path).unwrap();
    let idx = b.schema().index_of("episode_index").unwrap();
    let mut cols: Vec<ArrayRef> = b.columns().to_vec();
    cols[idx] = std::sync::Arc::new(Int64Array::from(vec![0i64; 6]));
    let b = arrow_array::RecordBatch::try_new(b.schema(), cols).unwrap();
    reset_dataset::table::write_parquet(&path, &b).unwrap();
    let ds = LeRobotDataset::open(&root).unwrap();
    assert!(ds.episode(0).is_ok());
    let msg = ds.episode(1).unwrap_err().to_string();
    assert!(
        msg.contains("mismatched episode indices") && msg.contains("file-000.parquet"),
        "{msg}"
    );
}

#[test]
fn info_json_matches_lerobots_number_style() {
    let d = tmp("fps-style");
    let root = d.join("ds");
    write(&root, &[2]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(v["fps"], serde_json::json!(10));
    assert_eq!(
        v["features"]["observation.images.top"]["info"]["video.fps"],
        serde_json::json!(10)
    );
    assert_eq!(v["codebase_version"], "v3.0");
}
