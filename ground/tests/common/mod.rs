//! What the `ground` process tests share: running the binary, reading what it printed, a fresh
//! directory, and the small design study of the sweep tests.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

/// Runs the `ground` binary with `args`.
pub fn ground(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ground"))
        .args(args)
        .output()
        .expect("run ground")
}

/// Runs the `ground` binary with `args`: its exit code (-1 if killed), stdout and stderr.
pub fn ground_text(args: &[&str]) -> (i32, String, String) {
    let out = ground(args);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

/// The JSON that a run of `args` printed; the run must exit 0.
pub fn json_of_run(args: &[&str]) -> Value {
    let (code, out, err) = ground_text(args);
    assert_eq!(code, 0, "stderr: {err}");
    serde_json::from_str(out.trim()).unwrap()
}

/// The one JSON object, on one line, of a run of `args` that must have succeeded.
pub fn one_line_json(args: &[&str]) -> Value {
    let out = ground(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1, "one JSON object on one line");
    serde_json::from_str(&text).unwrap()
}

/// The number at `key` of `v`.
pub fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number: {}", v[key]))
}

/// An empty directory `<prefix>-<process id>-<name>` in the system temp directory.
pub fn fresh_dir(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The standard output of a run that must have succeeded (else its status and stderr).
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "status {:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

/// A 4-job study (two classes × two seeds), tiny enough for a test: horizon 5, 3 particles,
/// 1 iteration, 4 polish designs.
pub const FOUR_JOB_STUDY: &str = r#"
vehicle = ["table-3.2"]
class = ["pctr", "sctr"]
task = ["lift"]
n = 5
t = 1.0
particles = 3
iterations = 1
seeds = [1, 2]
fail_safe = [false]
polish_evaluations = 4
"#;
