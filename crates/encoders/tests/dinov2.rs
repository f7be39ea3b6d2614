//! DINOv2 against Hugging Face `transformers` on tiny random checkpoints
//! (`tests/fixtures/make_dinov2_fixtures.py`), and the loader's errors on bad files.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use reset_encoders::{to_host, Dinov2, Dinov2Config, Encoder, EncoderError};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// A tensor of `dinov2_io.safetensors` as (shape, f32 values).
fn io_tensor(name: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(fixtures().join("dinov2_io.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let v = st.tensor(name).unwrap();
    let values = v
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (v.shape().to_vec(), values)
}

fn check_against_hf(model: &str) {
    let dev = Device::flex();
    let enc = Dinov2::load(&fixtures().join(model), &dev).unwrap();
    let (shape, frames) = io_tensor("frames");
    let frames = Tensor::<4>::from_data(
        TensorData::new(frames, [shape[0], shape[1], shape[2], shape[3]]),
        &dev,
    );
    assert_eq!(enc.grid(shape[2], shape[3]).unwrap(), [3, 8]);
    let (got_shape, got) = to_host(enc.encode(frames).unwrap());
    let (want_shape, want) = io_tensor(&format!("expected_{model}"));
    assert_eq!(got_shape, want_shape);
    let err = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    eprintln!("{model}: max abs error {err}");
    assert!(err <= 1e-4, "{model}: max abs error {err}");
    // The fixture is not trivial: outputs vary across patches and batch items.
    let spread = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(spread > 1.0);
}

#[test]
fn dinov2_matches_transformers() {
    check_against_hf("dinov2_tiny");
}

#[test]
fn dinov2_with_registers_matches_transformers() {
    check_against_hf("dinov2_reg_tiny");
}

#[test]
fn dinov2_swiglu_matches_transformers() {
    check_against_hf("dinov2_swiglu_tiny");
}

#[test]
fn batch_items_are_encoded_independently() {
    let dev = Device::flex();
    let enc = Dinov2::load(&fixtures().join("dinov2_reg_tiny"), &dev).unwrap();
    let (shape, frames) = io_tensor("frames");
    let all = Tensor::<4>::from_data(
        TensorData::new(frames, [shape[0], 3, shape[2], shape[3]]),
        &dev,
    );
    let (_, both) = to_host(enc.encode(all.clone()).unwrap());
    let (_, second) = to_host(enc.encode(all.narrow(0, 1, 1)).unwrap());
    let half = both.len() / 2;
    let err = both[half..]
        .iter()
        .zip(&second)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(err < 1e-5, "{err}");
}

#[test]
fn names_sizes_and_hashes() {
    let dev = Device::flex();
    let plain = Dinov2::load(&fixtures().join("dinov2_tiny"), &dev).unwrap();
    let reg = Dinov2::load(&fixtures().join("dinov2_reg_tiny/model.safetensors"), &dev).unwrap();
    assert_eq!(plain.name(), "dinov2-d32-l2-14");
    assert_eq!(reg.name(), "dinov2-d32-l2-14-reg");
    assert_eq!(reg.config().registers(), 4);
    assert_eq!(plain.channels(), 32);
    assert_ne!(plain.weight_hash(), reg.weight_hash());
    let again = Dinov2::load(&fixtures().join("dinov2_tiny"), &dev).unwrap();
    assert_eq!(plain.weight_hash(), again.weight_hash());
    assert_eq!(plain.grid(224, 224).unwrap(), [16, 16]);
    assert!(plain.grid(10, 224).is_err());
    // Real sizes: the SwiGLU hidden width of ViT-g is 4096.
    let g: Dinov2Config = serde_json::from_str(
        r#"{"model_type":"dinov2","hidden_size":1536,"num_hidden_layers":40,
            "num_attention_heads":24,"use_swiglu_ffn":true,"image_size":518}"#,
    )
    .unwrap();
    assert_eq!(g.mlp_hidden(), 4096);
    assert_eq!(g.short_name(), "dinov2-vitg14");
}

/// Copy a fixture model to a fresh temporary directory.
fn scratch(model: &str, tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("reset-enc-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for f in ["config.json", "model.safetensors"] {
        std::fs::copy(fixtures().join(model).join(f), dir.join(f)).unwrap();
    }
    dir
}

/// Rewrite the checkpoint in `dir` with `edit` applied to its tensors.
fn rewrite(dir: &Path, edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<u8>)>)) {
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    edit(&mut tensors);
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                    .unwrap(),
            )
        })
        .collect();
    safetensors::serialize_to_file(views, None, &path).unwrap();
}

#[test]
fn missing_tensor_is_named() {
    let dir = scratch("dinov2_tiny", "missing");
    rewrite(&dir, |t| {
        t.retain(|(n, _, _)| n != "encoder.layer.1.mlp.fc2.bias")
    });
    let err = Dinov2::load(&dir, &Device::flex()).unwrap_err();
    match &err {
        EncoderError::MissingTensor { path, name } => {
            assert_eq!(name, "encoder.layer.1.mlp.fc2.bias");
            assert!(path.ends_with("model.safetensors"));
        }
        e => panic!("unexpected {e}"),
    }
    assert!(err.to_string().contains("model.safetensors"));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn misshaped_tensor_is_named() {
    let dir = scratch("dinov2_tiny", "shape");
    rewrite(&dir, |t| {
        let e = t
            .iter_mut()
            .find(|(n, _, _)| n == "encoder.layer.0.mlp.fc1.weight")
            .unwrap();
        // [128, 32] → [64, 64]: same byte count, wrong shape.
        e.1 = vec![64, 64];
    });
    match Dinov2::load(&dir, &Device::flex()).unwrap_err() {
        EncoderError::TensorShape {
            name,
            expected,
            found,
            ..
        } => {
            assert_eq!(name, "encoder.layer.0.mlp.fc1.weight");
            assert_eq!(expected, vec![128, 32]);
            assert_eq!(found, vec![64, 64]);
        }
        e => panic!("unexpected {e}"),
    }
    let _ = std::fs::remove_dir_all(dir);
}

fn edit_config(dir: &Path, key: &str, value: serde_json::Value) {
    let path = dir.join("config.json");
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    cfg[key] = value;
    std::fs::write(&path, serde_json::to_string(&cfg).unwrap()).unwrap();
}

#[test]
fn config_that_contradicts_the_weights_names_the_field() {
    for (key, value, model) in [
        ("hidden_size", serde_json::json!(64), "dinov2_tiny"),
        ("num_hidden_layers", serde_json::json!(3), "dinov2_tiny"),
        ("image_size", serde_json::json!(224), "dinov2_tiny"),
        (
            "use_swiglu_ffn",
            serde_json::json!(false),
            "dinov2_swiglu_tiny",
        ),
        ("model_type", serde_json::json!("dinov2"), "dinov2_reg_tiny"),
        ("num_attention_heads", serde_json::json!(3), "dinov2_tiny"),
    ] {
        let dir = scratch(model, "config");
        edit_config(&dir, key, value);
        match Dinov2::load(&dir, &Device::flex()).unwrap_err() {
            EncoderError::Config { path, field, .. } => {
                assert_eq!(field, key);
                assert!(path.ends_with("config.json"));
            }
            e => panic!("{key}: unexpected {e}"),
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn truncated_or_corrupt_files_are_reported() {
    let dir = scratch("dinov2_tiny", "corrupt");
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = Dinov2::load(&dir, &Device::flex()).unwrap_err();
    assert!(matches!(err, EncoderError::Safetensors { .. }), "{err}");
    assert!(err.to_string().contains("model.safetensors"));
    std::fs::write(&path, b"not a safetensors file at all").unwrap();
    assert!(matches!(
        Dinov2::load(&dir, &Device::flex()),
        Err(EncoderError::Safetensors { .. })
    ));
    std::fs::write(dir.join("config.json"), b"{ not json").unwrap();
    assert!(matches!(
        Dinov2::load(&dir, &Device::flex()),
        Err(EncoderError::Json { .. })
    ));
    std::fs::remove_file(dir.join("config.json")).unwrap();
    assert!(matches!(
        Dinov2::load(&dir, &Device::flex()),
        Err(EncoderError::Io { .. })
    ));
    match Dinov2::load(&dir.join("nowhere"), &Device::flex()) {
        Err(EncoderError::Io { path, .. }) => assert!(path.ends_with("nowhere")),
        other => panic!("{:?}", other.map(|_| ())),
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn wrong_input_shape_is_an_error() {
    let dev = Device::flex();
    let enc = Dinov2::load(&fixtures().join("dinov2_tiny"), &dev).unwrap();
    let gray = Tensor::<4>::zeros([1, 1, 28, 28], &dev);
    assert!(matches!(
        enc.encode(gray),
        Err(EncoderError::InputShape { .. })
    ));
}
