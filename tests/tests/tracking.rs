//! The real binaries fly the figure-8 of `sim-harness/scenarios/figure8-trajectory.toml`
//! (1.0 m × 0.3 m, 10 s per lap, pitching ±0.2 rad every 4 s, 241 waypoints every 0.1 s) in
//! real time with the seed's 0.15 s mocap latency, once from the firmware's configuration and
//! once streamed by the harness's operator at 20 Hz with its feed-forward. The harness scores
//! the true state against the trajectory over its 24 s; the numbers are printed.

mod common;

use std::path::PathBuf;

use common::{binaries, exclusive, test_dir};
use fahex_e2e::flight::{Flight, FlightSpec};
use fahex_e2e::summary::TrackingMetrics;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(path)
}

fn fly(name: &str, scenario: &str, config: &str) -> (TrackingMetrics, usize) {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir(name);
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(repo(scenario));
    spec.firmware_config = Some(repo(config));
    spec.plots = false;
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();
    let t = o
        .summary
        .tracking
        .clone()
        .expect("the harness's tracking metrics");
    eprintln!(
        "{name}: position RMS {:.1} mm, worst {:.1} mm; roll/pitch/yaw RMS {:.4}/{:.4}/{:.4} rad, \
         worst {:.4}/{:.4}/{:.4} rad; lag {:.3} s",
        t.position_rms_m * 1e3,
        t.position_worst_m * 1e3,
        t.attitude_rms_rpy_rad[0],
        t.attitude_rms_rpy_rad[1],
        t.attitude_rms_rpy_rad[2],
        t.attitude_worst_rpy_rad[0],
        t.attitude_worst_rpy_rad[1],
        t.attitude_worst_rpy_rad[2],
        t.lag_s
    );
    assert_eq!(t.waypoints, 241);
    assert_eq!(t.armed_fraction, 1.0, "{t:?}");
    (t, o.summary.failsafe_events)
}

/// The acceptance bounds: position RMS ≤ 2 cm, worst ≤ 5 cm, pitch RMS ≤ 0.02 rad, roll and
/// yaw within 0.03 rad.
fn assert_within_bounds(t: &TrackingMetrics) {
    assert!(t.position_rms_m <= 0.02, "{t:?}");
    assert!(t.position_worst_m <= 0.05, "{t:?}");
    assert!(t.attitude_rms_rpy_rad[1] <= 0.02, "{t:?}");
    assert!(t.attitude_worst_rpy_rad[0] <= 0.03, "{t:?}");
    assert!(t.attitude_worst_rpy_rad[2] <= 0.03, "{t:?}");
}

/// From the configuration: within the acceptance bounds, no failsafe.
#[test]
fn the_configured_figure_8_is_tracked_within_the_bounds() {
    let (t, failsafes) = fly(
        "figure8_configured",
        "sim-harness/scenarios/figure8-configured.toml",
        "firmware/deploy/figure8.toml",
    );
    assert!(!t.streamed);
    assert_eq!(failsafes, 0);
    assert_within_bounds(&t);
}

/// Streamed at 20 Hz with velocity, acceleration and body-rate feed-forward: the same bounds.
#[test]
fn the_streamed_figure_8_is_tracked_within_the_bounds() {
    let (t, failsafes) = fly(
        "figure8_streamed",
        "sim-harness/scenarios/figure8.toml",
        "firmware/deploy/figure8-streamed.toml",
    );
    assert!(t.streamed);
    assert_eq!(failsafes, 0);
    assert_within_bounds(&t);
}
