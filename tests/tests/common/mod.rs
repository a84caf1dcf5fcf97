//! Helpers shared by the end-to-end tests.

#![allow(dead_code)]

pub mod bench;

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use fahex_e2e::bins::Binaries;
use fahex_e2e::flight::{write_scenario, Flight, FlightOutcome, FlightSpec};
use fahex_e2e::telemetry::{FirmwareMode, GcsMonitor};
use fahex_sim::operator::ReferencePose;
use fahex_sim::scenario::Scenario;

/// Whether pymavlink (the independent MAVLink peer) can be imported. Missing, the caller skips
/// its test, unless `FAHEX_REQUIRE_PYMAVLINK` is set (CI sets it): then this fails the test.
pub fn have_pymavlink() -> bool {
    let have = std::process::Command::new("python3")
        .args(["-c", "import pymavlink"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var_os("FAHEX_REQUIRE_PYMAVLINK").is_none(),
            "pymavlink is required (FAHEX_REQUIRE_PYMAVLINK is set) but not installed"
        );
        eprintln!("skipped: pymavlink not installed (pip install pymavlink)");
    }
    have
}

/// Whether a Python module can be imported. Missing, the caller skips its test, unless
/// `require` names a set variable or `CI` is `true`: then this fails the test.
pub fn have_python_module(module: &str, pip_name: &str, require: &str) -> bool {
    let have = std::process::Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        let ci = std::env::var("CI").is_ok_and(|v| v == "true");
        assert!(
            std::env::var_os(require).is_none() && !ci,
            "{module} is required ({require} or CI is set) but not installed (pip install {pip_name})"
        );
        eprintln!("skipped: {module} not installed (pip install {pip_name})");
    }
    have
}

static ONE_FLIGHT_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Flights of one test binary run one after another: each is real time and the machine may
/// have only two cores.
pub fn exclusive() -> MutexGuard<'static, ()> {
    ONE_FLIGHT_AT_A_TIME
        .lock()
        .unwrap_or_else(|e| e.into_inner())
}

/// The two binaries, or a failure that says how to build them.
pub fn binaries() -> Binaries {
    match Binaries::for_tests() {
        Ok(b) => b,
        Err(e) => panic!("{e}"),
    }
}

/// A fresh folder for one test's files under cargo's temporary directory for tests.
pub fn test_dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("e2e")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn reference(at_s: f64, position_m: [f64; 3]) -> ReferencePose {
    ReferencePose {
        at_s,
        position_m,
        rpy_rad: [0.0; 3],
    }
}

/// The seed experiment (vehicle, structure, latency, plant) shortened: armed at `arm_at_s`,
/// the given reference schedule, `duration_s` long.
pub fn short_scenario(duration_s: f64, arm_at_s: f64, refs: Vec<ReferencePose>) -> Scenario {
    let mut sc = Scenario {
        duration_s,
        ..Scenario::default()
    };
    sc.operator.arm_at_s = Some(arm_at_s);
    sc.operator.reference = refs;
    sc
}

/// Sleeps until the flight's clock reaches `t_s`.
pub fn wait_until(flight: &Flight, t_s: f64) {
    while flight.time_s() < t_s {
        std::thread::sleep(Duration::from_millis(5));
    }
}

pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// MAV_TYPE_HEXAROTOR: what the firmware is on the ground-station links.
pub const HEXAROTOR: u32 = 13;
/// The firmware's MAVLink ids on the ground-station links (the vehicle's autopilot component).
pub const FIRMWARE_ID: (u32, u8) = (1, 1);

/// The harness ended by itself with status 0 (else its standard error is shown).
pub fn assert_harness_succeeded(o: &FlightOutcome) {
    assert!(
        o.harness_status.is_some_and(|x| x.success()),
        "{}",
        o.harness_stderr
    );
}

/// The firmware ended by itself with status 0 (else its standard error is shown).
pub fn assert_firmware_succeeded(o: &FlightOutcome) {
    assert!(
        o.firmware_status.is_some_and(|x| x.success()),
        "{}",
        o.firmware_stderr
    );
}

/// Where the one y step goes: y → −1 m at 0.8 m up.
pub const Y_STEP_TARGET: [f64; 3] = [0.0, -1.0, 0.8];

/// Writes the seed experiment shortened to one y step (armed at 1 s, y → −1 m at 4 s, 13 s)
/// to `one_y_step.toml` in `dir`; returns its path.
pub fn write_one_y_step(dir: &Path) -> PathBuf {
    let sc = short_scenario(
        13.0,
        1.0,
        vec![
            reference(0.0, [0.0, 0.0, 0.8]),
            reference(4.0, Y_STEP_TARGET),
        ],
    );
    write_scenario(dir, "one_y_step.toml", &sc).unwrap()
}

/// The seed experiment shortened to one y step (armed at 1 s, y → −1 m at 4 s, 13 s), flown by
/// the harness and the firmware (`firmware` instead of the native build, started through
/// `runner` if given), with a ground-station socket of the test's own; checks that it settles,
/// that the serial link carried the setpoints, that both programs ended cleanly and that the
/// telemetry reached the socket. Returns the outcome.
pub fn one_y_step_flight(
    name: &str,
    firmware: Option<PathBuf>,
    runner: Vec<String>,
) -> FlightOutcome {
    let mut bins = binaries();
    if let Some(f) = firmware {
        bins.firmware = f;
    }
    let dir = test_dir(name);
    let target = Y_STEP_TARGET;
    let scenario = write_one_y_step(&dir);
    let gcs = GcsMonitor::bind().unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    spec.extra_gcs = vec![gcs.firmware_endpoint()];
    spec.firmware_runner = runner;
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();
    let s = &o.summary;
    let report = fahex_e2e::report::render(&o);

    // Physics: the vehicle took off, made the step and holds the new position.
    assert!(s.armed_at_end, "{report}");
    assert_eq!(s.failsafe_events, 0, "{report}");
    assert_eq!(s.touchdowns, 0, "{report}");
    let err = distance(s.final_position_m, target);
    assert!(err < 0.05, "final position error {err:.3} m\n{report}");
    let step = s
        .metrics
        .steps
        .iter()
        .find(|st| distance(st.target_m, target) < 1e-9)
        .expect("the y step in the metrics");
    assert!(step.settling_time_s.is_some(), "{report}");
    assert!(step.steady_state_error_m < 0.05, "{report}");

    // The low-level link really ran over the serial device: setpoints at about 20 Hz.
    let armed = s.metrics.armed_time_s;
    assert!(
        s.setpoints_accepted as f64 > 0.8 * 20.0 * armed,
        "{} setpoints in {armed:.1} s armed\n{report}",
        s.setpoints_accepted
    );
    assert!(o.pty_path.starts_with("/dev/pts/"), "{}", o.pty_path);
    let ll = s.links["autopilot"];
    assert!(ll.frames_in > 0 && ll.frames_out > 0, "{report}");
    assert_eq!(ll.crc_errors + ll.garbage_bytes, 0, "{report}");

    // Both programs ended by themselves and cleanly.
    assert_harness_succeeded(&o);
    assert_firmware_succeeded(&o);

    // Telemetry at the test's own socket: heartbeats of an onboard controller flying the
    // NMPC, its position estimate at the target, the solver's named values.
    let t = gcs.snapshot();
    assert!(t.senders.contains(&FIRMWARE_ID), "{t:?}");
    assert_eq!(t.heartbeat_type, Some(HEXAROTOR), "{t:?}");
    assert!(t.armed_seen, "{t:?}");
    assert!(t.modes_seen.contains(&FirmwareMode::Nmpc), "{t:?}");
    let p = t.position_m.expect("LOCAL_POSITION_NED received");
    assert!(distance(p, target) < 0.05, "estimate {p:?}");
    for m in ["HEARTBEAT", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"] {
        assert!(t.messages.get(m).copied().unwrap_or(0) >= 10, "{m}: {t:?}");
    }
    assert!(t.named.contains_key("solve_ms"), "{:?}", t.named);
    assert!(
        t.texts.iter().any(|(_, x)| x == "armed: NMPC active"),
        "{:?}",
        t.texts
    );
    assert_eq!(t.crc_errors, 0, "{t:?}");
    assert_eq!(t.garbage_bytes, 0, "{t:?}");
    eprintln!("{report}");
    o
}
