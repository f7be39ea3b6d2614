//! Diffusion Policy replay buffers (zarr v2, Blosc/LZ4) read back the values that
//! `tests/fixtures/make_dp_zarr.py` wrote with zarr and numcodecs.

use reset_dataset::ReplayBuffer;
use std::path::Path;

fn open(name: &str) -> ReplayBuffer {
    ReplayBuffer::open(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/dp_zarr")
            .join(name),
    )
    .unwrap()
}

#[test]
fn reads_noshuffle_and_shuffle_buffers() {
    for name in ["noshuffle.zarr", "shuffle.zarr"] {
        let rb = open(name);
        assert_eq!(rb.episode_ends, vec![4, 9, 15], "{name}");
        // action = [t * 0.5, -t], state = [t, 2t, 3t, sin t, cos t], t = 0..15.
        let (w, a) = rb.episode_f32(1, "action").unwrap();
        assert_eq!(w, 2);
        assert_eq!(
            a,
            vec![2.0, -4.0, 2.5, -5.0, 3.0, -6.0, 3.5, -7.0, 4.0, -8.0]
        );
        let (w, s) = rb.episode_f32(2, "state").unwrap();
        assert_eq!(w, 5);
        assert_eq!(s.len(), 6 * 5);
        assert_eq!(&s[..3], &[9.0, 18.0, 27.0]);
        assert!((s[3] - 9f32.sin()).abs() < 1e-6 && (s[29] - 14f32.cos()).abs() < 1e-6);
        let img = &rb.data["img"];
        assert_eq!(img.shape, vec![15, 16, 16, 3]);
        let expect: Vec<u8> = (0..15 * 16 * 16 * 3).map(|i| (i % 251) as u8).collect();
        assert_eq!(img.bytes, expect, "{name}: image bytes");
    }
}

#[test]
fn missing_keys_and_episodes_are_named() {
    let rb = open("noshuffle.zarr");
    let e = rb.episode_f32(0, "actions").unwrap_err().to_string();
    assert!(
        e.contains("actions") && e.contains("action, img, state"),
        "{e}"
    );
    let e = rb.episode_f32(7, "action").unwrap_err().to_string();
    assert!(e.contains("no episode 7"), "{e}");
}

#[test]
fn truncated_chunk_is_reported_with_its_path() {
    let d = std::env::temp_dir().join(format!("reset-zarr-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dp_zarr/shuffle.zarr");
    copy(&src, &d);
    let chunk = d.join("data/state/1.0");
    let b = std::fs::read(&chunk).unwrap();
    std::fs::write(&chunk, &b[..b.len() / 2]).unwrap();
    let e = ReplayBuffer::open(&d).unwrap_err().to_string();
    assert!(
        e.contains("data/state/1.0") && e.contains("truncated"),
        "{e}"
    );
}

fn copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn converts_to_a_lerobot_dataset() {
    let rb = open("noshuffle.zarr");
    let out = std::env::temp_dir().join(format!("reset-zarr-convert-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let s = reset_dataset::zarr::to_lerobot(&rb, &out, "push the T", 10.0).unwrap();
    assert_eq!((s.episodes, s.frames), (3, 15));
    let ds = reset_dataset::LeRobotDataset::open(&out).unwrap();
    let e = ds.episode(1).unwrap();
    assert_eq!(
        e.get("action").unwrap().f32().unwrap(),
        rb.episode_f32(1, "action").unwrap().1.as_slice()
    );
    assert_eq!(e.get("observation.state").unwrap().width(), 5);
    assert_eq!(e.task, "push the T");
    let frames = ds.frames(2, "observation.images.img").unwrap();
    assert_eq!(frames.len(), 6);
}
