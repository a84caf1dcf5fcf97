//! Helpers shared by the end-to-end tests.

#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use fahex_e2e::bins::Binaries;
use fahex_e2e::flight::Flight;
use fahex_sim::operator::ReferencePose;
use fahex_sim::scenario::Scenario;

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
