//! The disturbed scenario (`sim-harness/scenarios/disturbed.toml`) shortened to a hover: a
//! steady breeze with turbulence, a gust, a body-frame torque pulse, per-rotor thrust
//! coefficient errors (−4 % to +5 %), ground effect, battery sag, sensor noise and mocap
//! jitter, flown by the real binaries in real time. What must hold is what a user wants of a
//! controller without integral action: the error stays bounded, nothing diverges, no failsafe
//! fires. (The file's rotor failure, one rotor at 70 % thrust, is left out: the vehicle does
//! not hold its altitude through it; see tests/README.md. Its mocap dropout is another test's
//! subject.)

mod common;

use std::path::Path;

use common::{binaries, exclusive, reference, test_dir};
use fahex_e2e::flight::{write_scenario, Flight, FlightSpec};
use fahex_e2e::summary::read_state;
use fahex_sim::scenario::{Gust, Scenario};

/// Bounds from the measured runs (see tests/README.md) with margin, m.
const MAX_ERROR_M: f64 = 0.6;
/// The mean error of the last second may exceed the second before by this much (turbulence),
/// m.
const DRIFT_M: f64 = 0.05;
/// Top speed over the last 2 s, m/s.
const MAX_SPEED_MPS: f64 = 0.3;
/// Peak tilt, rad (about 5.7°).
const MAX_TILT_RAD: f64 = 0.1;

#[test]
fn a_gust_and_rotor_thrust_errors_leave_a_bounded_error_and_no_failsafe() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("disturbed");
    let file =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-harness/scenarios/disturbed.toml");
    let mut sc = Scenario::load(&file).unwrap();
    let hover = [0.0, 0.0, 0.8];
    let (gust_at, pulse_at) = (5.0, 8.5);
    sc.duration_s = 14.0;
    sc.operator.arm_at_s = Some(1.0);
    sc.operator.reference = vec![reference(0.0, hover)];
    sc.mocap.dropouts.clear();
    sc.rotor_failures.clear();
    // The file's events, moved into the short flight.
    sc.wind.gusts = vec![Gust {
        start_s: gust_at,
        duration_s: 2.0,
        peak_n: [0.0, 0.5, 0.0],
    }];
    assert_eq!(sc.wrenches.len(), 1);
    sc.wrenches[0].start_s = pulse_at;
    sc.wrenches[0].end_s = pulse_at + 0.5;
    assert!(sc.plant.thrust_error.iter().any(|e| *e != 0.0));
    let scenario = write_scenario(&dir, "disturbed_short.toml", &sc).unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();
    let report = fahex_e2e::report::render(&o);
    let s = &o.summary;

    // No failsafe on either side, still flying at the end.
    assert_eq!(s.failsafe_events, 0, "{report}");
    assert!(s.armed_at_end, "{report}");
    assert_eq!(s.touchdowns, 0, "{report}");
    let fw = o.firmware.as_ref().expect("firmware log");
    assert_eq!(fw.fallback_periods, 0, "{report}");
    assert!(fw.nmpc_periods > 200, "{report}");

    // Bounded error from 4 s on (after the take-off), through the gust and the pulse.
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    let err = |r: &fahex_e2e::summary::StateRow| common::distance(r.position_m, hover);
    let flying: Vec<_> = rows.iter().filter(|r| r.t_s >= 4.0).collect();
    let worst = flying.iter().map(|r| err(r)).fold(0.0, f64::max);
    let phase = |a: f64, b: f64| {
        rows.iter()
            .filter(|r| r.t_s >= a && r.t_s < b)
            .map(err)
            .fold(0.0, f64::max)
    };
    let before = phase(4.0, gust_at);
    let gust = phase(gust_at, pulse_at);
    let after = phase(pulse_at, sc.duration_s);
    let tilt = s.metrics.peak_tilt_rad;
    eprintln!(
        "largest position error: {worst:.3} m (steady {before:.3}, gust {gust:.3}, pulse and after {after:.3}); peak tilt {tilt:.3} rad; saturation {:.2} s",
        s.saturation_time_s
    );
    assert!(worst < MAX_ERROR_M, "{worst:.3} m\n{report}");
    assert!(tilt < MAX_TILT_RAD, "{tilt:.3} rad\n{report}");
    assert!(flying.iter().all(|r| r.position_m[2] > 0.4), "{report}");

    // No divergence: the error over the last 2 s stays within the bound and does not grow
    // (the mean over the last second is no larger than over the second before, up to the
    // turbulence), and the vehicle is not running away (speed from the positions).
    let end = sc.duration_s;
    let mean = |a: f64, b: f64| {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.t_s >= a && r.t_s < b)
            .map(err)
            .collect();
        assert!(v.len() > 50, "{} rows in [{a}, {b})", v.len());
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (m1, m2) = (mean(end - 2.0, end - 1.0), mean(end - 1.0, end + 1.0));
    let late_max = phase(end - 2.0, end + 1.0);
    let last: Vec<_> = rows.iter().filter(|r| r.t_s >= end - 2.0).collect();
    let speed = last
        .windows(10)
        .map(|w| {
            let dt = w[9].t_s - w[0].t_s;
            common::distance(w[9].position_m, w[0].position_m) / dt
        })
        .fold(0.0, f64::max);
    eprintln!(
        "last 2 s: largest error {late_max:.3} m, mean {m1:.3} then {m2:.3} m, top speed {speed:.3} m/s"
    );
    assert!(
        late_max < MAX_ERROR_M,
        "{late_max:.3} m at the end\n{report}"
    );
    assert!(
        m2 <= m1 + DRIFT_M,
        "error growing: {m1:.3} then {m2:.3} m\n{report}"
    );
    assert!(speed < MAX_SPEED_MPS, "{speed:.3} m/s at the end\n{report}");
    eprintln!("{report}");
}
