//! `reset-il nn fit-demo`: a process killed while writing a checkpoint (fault injection) or
//! by SIGKILL mid-training leaves a loadable previous checkpoint, and `--resume` reaches the
//! same final weights as an uninterrupted run.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{bin, tmp};

use reset_nn::demo::{DemoNet, FitDemoConfig};
use reset_nn::train::checkpoint::{read_f32_tensors, Checkpointer, ABORT_ENV};

fn fit(out: &Path, steps: u64, every: u64, extra: &[&str]) -> Command {
    let mut c = bin();
    c.args([
        "nn",
        "fit-demo",
        "--steps",
        &steps.to_string(),
        "--ckpt-every",
        &every.to_string(),
        "--out",
    ])
    .arg(out)
    .args(extra)
    .env_remove(ABORT_ENV)
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    c
}

fn run_ok(mut c: Command) {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&o.stdout).expect("JSON report on stdout");
    assert!(report["final_loss"].is_number());
}

fn assert_same_final_weights(a: &Path, b: &Path) {
    for f in ["final.safetensors", "final_ema.safetensors"] {
        let wa = read_f32_tensors(&a.join(f)).unwrap();
        assert!(!wa.is_empty());
        assert_eq!(wa, read_f32_tensors(&b.join(f)).unwrap(), "{f} differs");
    }
}

fn latest(dir: &Path) -> Option<String> {
    std::fs::read_to_string(dir.join("latest"))
        .ok()
        .map(|s| s.trim().to_string())
}

#[test]
fn abort_while_writing_a_checkpoint_keeps_the_previous_one_and_resume_matches() {
    let (crashed, clean) = (tmp("abort"), tmp("abort-clean"));
    run_ok(fit(&clean, 12, 4, &[]));

    let mut c = fit(&crashed, 12, 4, &[]);
    c.env(ABORT_ENV, "8");
    let o = c.output().unwrap();
    assert!(!o.status.success(), "the fault hook must kill the process");
    assert!(String::from_utf8_lossy(&o.stderr).contains("half written"));
    // The step-8 checkpoint died half-written; `latest` still names step 4, and it loads.
    assert_eq!(latest(&crashed).as_deref(), Some("ckpt-00000004"));
    let half = std::fs::read_dir(crashed.join("ckpt-00000008.tmp"))
        .unwrap()
        .count();
    assert_eq!(half, 1, "exactly the half-written temp file");
    let cfg = FitDemoConfig::new(12).with_ckpt_every(4);
    let config = serde_json::to_value(&cfg).unwrap();
    let dev = reset_nn::parse_train_device("cpu").unwrap();
    let mut model = DemoNet::new(&cfg, &dev);
    let (info, _) = Checkpointer::new(&crashed)
        .load_latest(
            &mut model,
            reset_nn::train::adamw(cfg.weight_decay),
            None::<&mut DemoNet>,
            Some(&config),
        )
        .unwrap();
    assert_eq!(info.step, 4);

    run_ok(fit(&crashed, 12, 4, &["--resume"]));
    assert_same_final_weights(&clean, &crashed);
    assert!(
        !crashed.join("ckpt-00000008.tmp").exists(),
        "stale temp directory cleaned up"
    );
    for d in [crashed, clean] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn sigkill_during_training_then_resume_matches_uninterrupted_run() {
    let (killed, clean) = (tmp("kill"), tmp("kill-clean"));
    run_ok(fit(&clean, 24, 3, &[]));

    let mut child = fit(&killed, 24, 3, &["--sleep-ms", "40"]).spawn().unwrap();
    let t0 = Instant::now();
    loop {
        let step = latest(&killed).and_then(|s| s.trim_start_matches("ckpt-").parse::<u64>().ok());
        if step.is_some_and(|s| s >= 6) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no checkpoint appeared"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(
        !killed.join("final.safetensors").exists(),
        "killed before the end"
    );

    run_ok(fit(&killed, 24, 3, &["--resume"]));
    assert_same_final_weights(&clean, &killed);
    for d in [killed, clean] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn resume_with_another_config_is_a_clear_error() {
    let d = tmp("mismatch");
    run_ok(fit(&d, 4, 2, &[]));
    let o = fit(&d, 4, 2, &["--resume", "--seed", "3"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("seed") && err.contains("state.json"), "{err}");
    std::fs::remove_dir_all(d).unwrap();
}
