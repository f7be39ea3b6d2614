//! Helpers the CLI's end-to-end test binaries share: running the built `reset-il`, reading
//! its JSON, temporary directories. (Each test binary compiles this module on its own and uses
//! only some of it, hence the `dead_code` allowance.)
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The built binary, ready for arguments.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_reset-il"))
}

/// Run `reset-il ARGS` and collect what it printed.
pub fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("binary runs")
}

/// Run `reset-il ARGS` in the directory `cwd`.
pub fn run_in(cwd: &Path, args: &[&str]) -> Output {
    bin()
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("binary runs")
}

/// `o`, after checking that the command succeeded (its stderr otherwise).
pub fn ok(o: &Output) -> &Output {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The one JSON object a successful `--json` command printed on stdout.
pub fn ok_json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&ok(o).stdout).expect("stdout is one JSON object")
}

/// A failed command's stderr, after checking that it failed.
pub fn failed(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A path as the `&str` an argument list takes.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// A temporary path of this test process's own (`name` apart), removed if left by an earlier
/// run and not created.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reset-il-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// [`tmp`], created empty.
pub fn fresh_dir(name: &str) -> PathBuf {
    let d = tmp(name);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Copy the directory tree `from` to `to`.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create the copy");
    for entry in std::fs::read_dir(from).expect("read the directory") {
        let entry = entry.expect("an entry");
        let target = to.join(entry.file_name());
        if entry.file_type().expect("its type").is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).expect("copy a file");
        }
    }
}

/// A tiny default encoder at `path` (40 frames, 3 steps): enough for the end-to-end tests.
pub fn tiny_encoder(path: &Path) {
    ok_json(&run(&[
        "encoder",
        "train",
        "--out",
        s(path),
        "--frames",
        "40",
        "--steps",
        "3",
        "--json",
    ]));
}
