//! What the `ground` process tests share: running the binary and the small design study of the
//! sweep tests.

#![allow(dead_code)]

use std::process::{Command, Output};

/// Runs the `ground` binary with `args`.
pub fn ground(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ground"))
        .args(args)
        .output()
        .expect("run ground")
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
