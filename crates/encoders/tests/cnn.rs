//! The simulator CNN on a tiny configuration and synthetic data (a few training steps; the
//! full training is `reset-il encoder train`).

use std::path::PathBuf;

use burn::prelude::*;
use reset_encoders::cnn::SplitMix64;
use reset_encoders::{
    ensure_default_encoder, frames_from_rgb8, pretext_fingerprint, to_host, train_sim_cnn, Encoder,
    EncoderError, OnStale, PretextData, SimCnnConfig, SimCnnEncoder, TrainOptions,
};

const S: usize = 32;
const G: usize = 4;
const K: usize = 3;

fn tiny() -> SimCnnConfig {
    SimCnnConfig {
        name: "tiny-cnn".into(),
        image_size: S,
        grid: G,
        widths: [6, 8, 8],
        channels: 8,
        classes: K,
        orientation: false,
    }
}

/// Frames of 4×4 cells, each grey "table" (class 0), a red block (1) or a blue block (2),
/// with noise; the targets are the cells' classes.
fn synthetic(n: usize, seed: u64) -> PretextData {
    let mut rng = SplitMix64::new(seed);
    let mut rgb = vec![0u8; n * S * S * 3];
    let mut targets = vec![0f32; n * G * G * K];
    let cell = S / G;
    for f in 0..n {
        for cy in 0..G {
            for cx in 0..G {
                let class = rng.below(K);
                targets[((f * G + cy) * G + cx) * K + class] = 1.0;
                let base = match class {
                    0 => [128, 128, 128],
                    1 => [200, 40, 40],
                    _ => [40, 40, 200],
                };
                for y in cy * cell..(cy + 1) * cell {
                    for x in cx * cell..(cx + 1) * cell {
                        for (c, b) in base.iter().enumerate() {
                            let noise = (rng.unit() * 40.0) as i32 - 20;
                            rgb[((f * S + y) * S + x) * 3 + c] = (b + noise).clamp(0, 255) as u8;
                        }
                    }
                }
            }
        }
    }
    PretextData::new(rgb, targets, [n, S, G, K]).unwrap()
}

fn options(seed: u64, steps: usize) -> TrainOptions {
    TrainOptions {
        seed,
        steps,
        batch: 8,
        lr: 1e-2,
        weight_decay: 1e-4,
        warmup: 5,
    }
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reset-cnn-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn pretext_training_learns_and_is_deterministic() {
    let dev = Device::flex();
    let (train, held) = (synthetic(48, 1), synthetic(16, 2));
    let (enc, report) =
        train_sim_cnn(&tiny(), &train, &held, &options(7, 200), &dev, &mut |_| {}).unwrap();
    assert!(report.final_loss < 0.5 * report.first_loss, "{report:?}");
    assert!(report.held_out.accuracy > 0.9, "{report:?}");
    assert!(report.held_out.object_accuracy > 0.85, "{report:?}");
    // Same seed ⇒ same weights; another seed ⇒ others.
    let (again, _) =
        train_sim_cnn(&tiny(), &train, &held, &options(7, 200), &dev, &mut |_| {}).unwrap();
    assert_eq!(enc.weight_hash(), again.weight_hash());
    let (other, _) =
        train_sim_cnn(&tiny(), &train, &held, &options(8, 200), &dev, &mut |_| {}).unwrap();
    assert_ne!(enc.weight_hash(), other.weight_hash());
}

#[test]
fn output_shape_grid_and_normalisation() {
    let dev = Device::flex();
    let (enc, _) = train_sim_cnn(
        &tiny(),
        &synthetic(8, 1),
        &synthetic(4, 2),
        &options(0, 2),
        &dev,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(enc.grid(32, 32).unwrap(), [4, 4]);
    assert_eq!(enc.grid(32, 64).unwrap(), [4, 8]);
    assert_eq!(enc.channels(), 8);
    let data = synthetic(3, 5);
    let x = frames_from_rgb8(&data.rgb, 3, S, S, &dev).unwrap();
    let (shape, v) = to_host(enc.encode(x).unwrap());
    assert_eq!(shape, vec![3, 4, 4, 8]);
    // LayerNorm over channels: each cell has mean ≈ 0 (affine starts at identity and barely moves).
    let mean: f32 = v[..8].iter().sum::<f32>() / 8.0;
    assert!(mean.abs() < 0.2, "{mean}");
    let wide = Tensor::<4>::zeros([1, 3, 32, 64], &dev);
    assert_eq!(enc.encode(wide).unwrap().dims(), [1, 4, 8, 8]);
    assert!(matches!(
        enc.encode(Tensor::<4>::zeros([1, 3, 8, 8], &dev)),
        Err(EncoderError::InputShape { .. })
    ));
}

/// The frames a seed gives, as [`ensure_default_encoder`] fingerprints them.
type Fingerprint<'a> = &'a dyn Fn(u64) -> reset_encoders::Result<String>;

/// [`ensure_default_encoder`] at `path` with the tests' tiny options (3 steps, seed 3).
fn ensure(
    path: &std::path::Path,
    on_stale: OnStale,
    frames: Fingerprint,
    make: impl FnOnce() -> reset_encoders::Result<(PretextData, PretextData)>,
) -> (SimCnnEncoder, Option<reset_encoders::TrainReport>) {
    let dev = Device::flex();
    ensure_default_encoder(
        path,
        &dev,
        &options(3, 3),
        on_stale,
        frames,
        make,
        &mut |_| {},
    )
    .unwrap()
}

#[test]
fn save_load_roundtrip_and_ensure_default() {
    let dev = Device::flex();
    let dir = tmp("save");
    let path = dir.join("enc.safetensors");
    let calls = std::cell::Cell::new(0);
    let make = || {
        calls.set(calls.get() + 1);
        Ok((synthetic(8, 1), synthetic(4, 2)))
    };
    let same = |seed: u64| Ok(pretext_fingerprint(&synthetic(2, seed)));
    let (enc, report) = ensure(&path, OnStale::Retrain, &same, make);
    assert!(report.is_some());
    assert!(path.exists() && path.with_extension("json").exists());
    let (loaded, report) = ensure(&path, OnStale::Retrain, &same, make);
    assert!(report.is_none());
    assert_eq!(calls.get(), 1);
    assert_eq!(loaded.weight_hash(), enc.weight_hash());
    let x = frames_from_rgb8(&synthetic(2, 9).rgb, 2, S, S, &dev).unwrap();
    let (_, a) = to_host(enc.encode(x.clone()).unwrap());
    let (_, b) = to_host(loaded.encode(x).unwrap());
    assert_eq!(a, b);
    // No temporary files are left.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");

    // A damaged checkpoint is an error on load, and ensure_default_encoder retrains.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
    let err = SimCnnEncoder::load(&path, &dev).unwrap_err();
    assert!(err.to_string().contains("enc.safetensors"), "{err}");
    let (_, report) = ensure(&path, OnStale::Retrain, &same, make);
    assert!(report.is_some());
    assert_eq!(calls.get(), 2);
    // Weights that differ from the recorded hash are refused.
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n - 1] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    assert!(matches!(
        SimCnnEncoder::load(&path, &dev),
        Err(EncoderError::Checkpoint { .. })
    ));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn divergence_is_a_typed_error() {
    let dev = Device::flex();
    let mut o = options(0, 30);
    o.lr = 1e25;
    o.warmup = 0;
    let r = train_sim_cnn(
        &tiny(),
        &synthetic(8, 1),
        &synthetic(4, 2),
        &o,
        &dev,
        &mut |_| {},
    );
    assert!(
        matches!(r, Err(EncoderError::NonFiniteLoss { .. })),
        "{:?}",
        r.map(|x| x.1)
    );
}

#[test]
fn bad_training_data_is_rejected() {
    assert!(PretextData::new(vec![0; 10], vec![], [1, S, G, K]).is_err());
    let mut t = vec![0f32; G * G * K];
    t[0] = 0.5;
    assert!(PretextData::new(vec![0; S * S * 3], t, [1, S, G, K]).is_err());
    let dev = Device::flex();
    let wrong = SimCnnConfig {
        classes: 5,
        ..tiny()
    };
    let r = train_sim_cnn(
        &wrong,
        &synthetic(4, 1),
        &synthetic(4, 2),
        &options(0, 1),
        &dev,
        &mut |_| {},
    );
    assert!(matches!(r, Err(EncoderError::TrainingData(_))));
}

#[test]
fn feature_cache_encodes_through_an_encoder() {
    use reset_encoders::{CacheStats, FeatureCache};
    let dev = Device::flex();
    let train = synthetic(8, 1);
    let held = synthetic(4, 2);
    let (enc, _) =
        train_sim_cnn(&tiny(), &train, &held, &options(0, 2), &dev, &mut |_| {}).unwrap();
    let (enc2, _) =
        train_sim_cnn(&tiny(), &train, &held, &options(1, 2), &dev, &mut |_| {}).unwrap();
    let root = tmp("feature-cache");
    let cache = FeatureCache::new(&root);
    let frames = synthetic(5, 3);
    let (cold, s1) = cache.encode(&enc, &frames.rgb, [5, S, S], None, 2).unwrap();
    assert_eq!(
        s1,
        CacheStats {
            hits: 0,
            misses: 5,
            recomputed: 0
        }
    );
    let (warm, s2) = cache.encode(&enc, &frames.rgb, [5, S, S], None, 2).unwrap();
    assert_eq!(
        s2,
        CacheStats {
            hits: 5,
            misses: 0,
            recomputed: 0
        }
    );
    assert_eq!(cold, warm);
    let (_, direct) = to_host(
        enc.encode(frames_from_rgb8(&frames.rgb, 5, S, S, &dev).unwrap())
            .unwrap(),
    );
    assert_eq!(cold[0].shape, vec![G, G, 8]);
    assert_eq!(
        cold.iter().flat_map(|f| f.data.clone()).collect::<Vec<_>>(),
        direct
    );
    // Other weights: all misses.
    let (_, s3) = cache
        .encode(&enc2, &frames.rgb, [5, S, S], None, 8)
        .unwrap();
    assert_eq!(s3.misses, 5);
    // Caller keys instead of pixel hashes.
    let keys: Vec<String> = (0..5).map(|i| format!("ds|0|{i}")).collect();
    let (_, s4) = cache
        .encode(&enc, &frames.rgb, [5, S, S], Some(&keys), 8)
        .unwrap();
    assert_eq!(s4.misses, 5);
    let (_, s5) = cache
        .encode(&enc, &frames.rgb, [5, S, S], Some(&keys), 8)
        .unwrap();
    assert_eq!(s5.hits, 5);
    assert!(cache.encode(&enc, &frames.rgb, [4, S, S], None, 8).is_err());
    let _ = std::fs::remove_dir_all(root);
}

#[test]
fn orientation_head_learns_a_synthetic_angle() {
    // Red cells lie at 0°, blue cells at 90°: (cos 2θ, sin 2θ) = (1, 0) and (−1, 0).
    let dev = Device::flex();
    let with_angles = |d: PretextData| {
        let mut o = Vec::with_capacity(d.n * G * G * 3);
        for cell in d.targets.chunks_exact(K) {
            match cell.iter().position(|v| *v == 1.0) {
                Some(1) => o.extend([1.0, 0.0, 1.0]),
                Some(2) => o.extend([-1.0, 0.0, 1.0]),
                _ => o.extend([0.0, 0.0, 0.0]),
            }
        }
        d.with_orientation(o).unwrap()
    };
    let (train, held) = (with_angles(synthetic(48, 1)), with_angles(synthetic(16, 2)));
    let config = SimCnnConfig {
        orientation: true,
        ..tiny()
    };
    let (enc, report) =
        train_sim_cnn(&config, &train, &held, &options(7, 200), &dev, &mut |_| {}).unwrap();
    let err = report.held_out.orientation_error_deg.unwrap();
    assert!(err < 20.0, "{report:?}");
    assert!(report.held_out.orientation_cells > 100);
    assert!(report.held_out.accuracy > 0.9, "{report:?}");
    // Class probabilities leave the orientation outputs out.
    let x = frames_from_rgb8(&held.rgb[..S * S * 3], 1, S, S, &dev).unwrap();
    assert_eq!(enc.class_probabilities(x).unwrap().dims(), [1, G, G, K]);
    assert!(synthetic(2, 1).with_orientation(vec![0.0; 5]).is_err());
}

#[test]
fn a_cached_encoder_trained_on_other_frames_is_kept_aside_and_retrained() {
    let dev = Device::flex();
    let dir = tmp("stale");
    let path = dir.join("enc.safetensors");
    let calls = std::cell::Cell::new(0);
    let make = || {
        // Other data each time, so that each training gives other weights.
        calls.set(calls.get() + 1);
        Ok((synthetic(8, calls.get()), synthetic(4, 50)))
    };
    // The frames a seed gives, before and after a (pretend) simulator change.
    let before = |seed: u64| Ok(pretext_fingerprint(&synthetic(2, seed)));
    let after = |seed: u64| Ok(pretext_fingerprint(&synthetic(2, seed + 100)));
    assert_ne!(before(3).unwrap(), after(3).unwrap());
    let (old, _) = ensure(&path, OnStale::Retrain, &before, make);
    assert_eq!(old.pretext_fingerprint(), Some(before(3).unwrap().as_str()));
    // Recorded in the description, so a reload knows it.
    let reloaded = SimCnnEncoder::load(&path, &dev).unwrap();
    assert_eq!(reloaded.pretext_fingerprint(), old.pretext_fingerprint());
    // With the seed it was trained with, whose frames the check fingerprints.
    assert_eq!(
        (old.training_seed(), reloaded.training_seed()),
        (Some(3), Some(3))
    );
    // The same frames: reused.
    let (_, report) = ensure(&path, OnStale::Retrain, &before, make);
    assert!(report.is_none());
    assert_eq!(calls.get(), 1);
    // Other frames: retrained, and the old one kept under its weight hash.
    let (new, report) = ensure(&path, OnStale::Retrain, &after, make);
    assert!(report.is_some());
    assert_eq!(calls.get(), 2);
    assert_eq!(new.pretext_fingerprint(), Some(after(3).unwrap().as_str()));
    let aside = dir.join(format!("enc.{}.safetensors", old.weight_hash()));
    let kept = SimCnnEncoder::load(&aside, &dev).unwrap();
    assert_eq!(kept.weight_hash(), old.weight_hash());
    assert!(aside.with_extension("json").exists());
    // An encoder saved without a fingerprint (files from before it was recorded) is stale too.
    let (again, _) = ensure(&path, OnStale::Retrain, &after, make);
    assert_eq!(calls.get(), 2);
    let json = path.with_extension("json");
    let mut desc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    desc.as_object_mut().unwrap().remove("pretext");
    std::fs::write(&json, serde_json::to_string(&desc).unwrap()).unwrap();
    let (_, report) = ensure(&path, OnStale::Retrain, &after, make);
    assert!(report.is_some());
    assert_eq!(calls.get(), 3);
    assert_ne!(again.weight_hash(), old.weight_hash());
    assert!(dir
        .join(format!("enc.{}.safetensors", again.weight_hash()))
        .exists());
    assert!(aside.exists());
    // A stale encoder a user named is used as it is, not moved.
    let (used, report) = ensure(&aside, OnStale::Use, &after, make);
    assert!(report.is_none());
    assert_eq!(calls.get(), 3);
    assert_eq!(used.weight_hash(), old.weight_hash());
    assert!(aside.exists());
    let _ = std::fs::remove_dir_all(dir);
}
