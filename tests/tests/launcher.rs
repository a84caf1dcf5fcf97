//! The `sil-flight` launcher itself: `--help`, and a flight stopped early with Ctrl-C (SIGINT)
//! that still ends both programs cleanly and reports machine-readable results.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{binaries, exclusive, test_dir};
use fahex_e2e::procs::{lines_of, ChildGuard, Collector};

const LAUNCHER: &str = env!("CARGO_BIN_EXE_sil-flight");

#[test]
fn help_names_the_options() {
    let out = Command::new(LAUNCHER).arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for opt in [
        "--duration",
        "--out",
        "--json",
        "--no-plots",
        "--firmware-config",
    ] {
        assert!(text.contains(opt), "{opt} missing from\n{text}");
    }
}

#[test]
fn ctrl_c_ends_the_flight_early_with_outputs_and_a_json_report() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("launcher_ctrl_c");
    let out_dir = dir.join("out");
    let bin_dir = bins.firmware.parent().unwrap().to_path_buf();
    let mut cmd = Command::new(LAUNCHER);
    cmd.args([
        "--duration",
        "60",
        "--json",
        "--no-plots",
        "--no-build",
        "--out",
    ])
    .arg(&out_dir)
    .env(fahex_e2e::bins::BIN_DIR_ENV, &bin_dir)
    .stdin(Stdio::null())
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let mut launcher = ChildGuard::spawn("sil-flight", &mut cmd).unwrap();
    let stdout = lines_of(launcher.child_mut().stdout.take().unwrap());
    let mut stderr = Collector::start(launcher.child_mut().stderr.take().unwrap(), None);

    // Fly until a progress line shows the firmware in NMPC mode, a little longer so that its
    // log holds some solves, then press Ctrl-C.
    let t0 = Instant::now();
    while !stderr.text().contains("mode NMPC") {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no progress line in NMPC mode:\n{}",
            stderr.text()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    launcher.signal(libc::SIGINT).unwrap();
    let status = launcher
        .wait_timeout(Duration::from_secs(30))
        .unwrap()
        .expect("the launcher ended after Ctrl-C");
    let err = stderr.finish(Duration::from_secs(5));
    assert!(status.success(), "{status}\n{err}");
    assert!(err.contains("stopping early"), "{err}");

    let lines: Vec<String> = stdout.iter().collect();
    assert_eq!(lines.len(), 1, "stdout is one JSON object: {lines:?}");
    let v: serde_json::Value = serde_json::from_str(&lines[0]).unwrap();
    let t = v["harness"]["sim_time_s"].as_f64().unwrap();
    assert!(t > 2.0 && t < 30.0, "stopped at {t} s");
    assert!(
        v["firmware"]["solve_ms"]["count"].as_u64().unwrap() > 0,
        "{v}"
    );
    assert!(v["telemetry"]["frames"].as_u64().unwrap() > 0, "{v}");
    assert!(v["pty"].as_str().unwrap().starts_with("/dev/pts/"), "{v}");
    let reported = std::path::PathBuf::from(v["out_dir"].as_str().unwrap());
    assert_eq!(reported, out_dir.canonicalize().unwrap());
    for f in ["summary.json", "events.jsonl", "state.csv", "firmware.log"] {
        assert!(out_dir.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn a_bad_scenario_is_reported_before_anything_starts() {
    let dir = test_dir("launcher_bad_scenario");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "duration_s = 5.0\nno_such_key = 1\n").unwrap();
    let out = Command::new(LAUNCHER)
        .arg(&bad)
        .args(["--no-build", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no_such_key"), "{err}");
    assert!(!dir.join("out").exists(), "outputs were started");
}

/// `--low-level px4` without a PX4 SITL build fails before anything starts, naming where a
/// build is looked for; a folder that is not a build is named as such.
#[test]
fn a_missing_px4_sitl_is_reported_before_anything_starts() {
    let dir = test_dir("launcher_no_px4");
    let not_a_build = dir.join("empty");
    std::fs::create_dir_all(&not_a_build).unwrap();
    let out = Command::new(LAUNCHER)
        .args(["--low-level", "px4", "--no-build", "--out"])
        .arg(dir.join("out"))
        .env("FAHEX_PX4_SITL", &not_a_build)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("FAHEX_PX4_SITL") && err.contains("has no bin/px4 and etc/"),
        "{err}"
    );
    assert!(!dir.join("out").exists(), "outputs were started");
}

/// With a PX4 instance 0 already running (here: this process holding its lock, as a running
/// PX4 does), `--low-level px4` refuses before anything starts instead of flying with it.
#[test]
fn a_running_px4_instance_is_reported_before_anything_starts() {
    use std::os::fd::AsRawFd;
    if !fahex_e2e::px4::Px4Sitl::available() {
        eprintln!("skipped: no PX4 SITL build");
        return;
    }
    let dir = test_dir("launcher_px4_running");
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open("/tmp/px4_lock-0")
        .unwrap();
    // SAFETY: lockf(3) on a descriptor this test owns; the lock ends when it is closed.
    if unsafe { libc::lockf(lock.as_raw_fd(), libc::F_TLOCK, 0) } != 0 {
        eprintln!("skipped: a PX4 instance 0 is running on this machine");
        return;
    }
    let out = Command::new(LAUNCHER)
        .args(["--low-level", "px4", "--no-build", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    drop(lock);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("already running"), "{err}");
    assert!(!dir.join("out").exists(), "outputs were started");
}
