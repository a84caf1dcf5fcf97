//! A vehicle that is not its model, flown by the real binaries in real time with the seed's
//! 0.15 s mocap latency and mocap noise: a rotor that loses half its thrust is named to the
//! ground station and in the flight log while the flight goes on (docs/rotor-failure.md). The
//! in-process SIL tests of the firmware crate (`firmware/tests/rotor_failure.rs`,
//! `offset_free.rs`) cover this and the offset-free cases with exact timing; this shows that the
//! shipped binaries, over their real links, do the same.

mod common;

use common::{binaries, exclusive, reference, short_scenario, test_dir};
use fahex_e2e::flight::{write_scenario, Flight, FlightOutcome, FlightSpec};
use fahex_e2e::summary::{read_state, StateRow};
use fahex_sim::scenario::{RotorFailure, Scenario};

fn fly(name: &str, sc: &Scenario) -> (FlightOutcome, Vec<StateRow>) {
    let bins = binaries();
    let dir = test_dir(name);
    let scenario = write_scenario(&dir, &format!("{name}.toml"), sc).unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    (o, rows)
}

/// Distance of the mean position over `[from, to)` from `target`, m.
fn offset(rows: &[StateRow], from: f64, to: f64, target: [f64; 3]) -> f64 {
    let window: Vec<_> = rows
        .iter()
        .filter(|r| r.t_s >= from && r.t_s < to)
        .collect();
    assert!(window.len() > 50, "{} rows in [{from}, {to})", window.len());
    let mut mean = [0.0; 3];
    for r in &window {
        for (m, p) in mean.iter_mut().zip(r.position_m) {
            *m += p / window.len() as f64;
        }
    }
    common::distance(mean, target)
}

/// Rotor 3 at half thrust from 8 s in a hover at 1 m: named to the ground station as degraded
/// with about its efficiency, logged, and the vehicle keeps flying on its reference.
#[test]
fn a_weak_rotor_is_named_and_the_hover_goes_on() {
    let _one = exclusive();
    let hover = [0.0, 0.0, 1.0];
    let fail_at = 8.0;
    let mut sc = short_scenario(16.0, 1.0, vec![reference(0.0, hover)]);
    sc.mocap.position_noise_m = 1e-3;
    sc.mocap.attitude_noise_rad = 2e-3;
    sc.rotor_failures = vec![RotorFailure {
        rotor: 3,
        at_s: fail_at,
        efficiency: 0.5,
        stuck_full: false,
        period_s: 0.0,
        off_s: 0.0,
    }];
    let (o, rows) = fly("weak_rotor", &sc);
    let report = fahex_e2e::report::render(&o);
    let s = &o.summary;
    assert!(s.armed_at_end, "{report}");
    assert_eq!(s.touchdowns, 0, "{report}");

    // The ground station's STATUSTEXT names rotor 3 and nothing else.
    let texts: Vec<&String> = o
        .telemetry
        .texts
        .iter()
        .map(|(_, t)| t)
        .filter(|t| t.starts_with("rotor "))
        .collect();
    eprintln!("rotor texts at the ground station: {texts:?}");
    assert_eq!(texts.len(), 1, "{texts:?}\n{report}");
    let pct: f64 = texts[0]
        .strip_prefix("rotor 3 degraded: ")
        .and_then(|t| t.strip_suffix(" % thrust"))
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{:?}", texts[0]));
    assert!((40.0..=60.0).contains(&pct), "{pct} %");

    // The flight log has the event, after the failure (firmware clock = flight clock − the
    // offset; the harness's clock starts a little after the flight's).
    let fw = o.firmware.as_ref().expect("firmware log");
    let logged: Vec<_> = fw
        .events
        .iter()
        .filter(|e| e.text.starts_with("rotor "))
        .collect();
    assert_eq!(logged.len(), 1, "{logged:?}");
    assert!(logged[0].text.starts_with("rotor 3 degraded"), "{logged:?}");
    let at = logged[0].t_s + o.firmware_offset_s;
    assert!(at > fail_at && at < fail_at + 2.0, "logged at {at} s");

    // Still on its reference at the end.
    let end = offset(&rows, 15.0, 16.0, hover);
    eprintln!(
        "weak rotor (real binaries): logged at {at:.2} s (failure at {fail_at} s), {:.1} mm off \
         at the end",
        end * 1e3
    );
    assert!(end <= 0.02, "{end} m off at the end\n{report}");
}

/// `sim-harness/scenarios/mismatched.toml` as shipped: the seed experiment flown by a vehicle
/// 10 % heavier than the firmware's model, with ±5 % thrust coefficients, its centre of mass
/// 1 cm off and a 0.3 N wind. Without the offset-free estimators this vehicle never leaves the
/// floor (firmware/tests/offset_free.rs). Six release-build real-time flights: steady-state
/// errors 0.9-5.5 mm, peak tilt 0.136-0.210 rad, take-off settled 4.9-5.8 s after arming at
/// 2 s; this test's build: 2.1-2.9 mm, 0.204 rad, 5.8 s. The steady-state and tilt bounds are the acceptance figures of offset-free flight
/// (1 cm, 0.3 rad); the take-off bound keeps half a second over the acceptance's 6 s for a
/// loaded machine (docs/offset-free.md).
#[test]
fn the_mismatched_vehicle_flies_the_seed_experiment() {
    let _one = exclusive();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../sim-harness/scenarios/mismatched.toml");
    let mut sc = Scenario::load(&path).unwrap();
    assert!((sc.vehicle.mass_kg / 0.63 - 1.1).abs() < 1e-9);
    assert_eq!(sc.plant.com_offset_m, [0.01, 0.0, 0.0]);
    sc.duration_s = 35.0;
    let (o, _) = fly("mismatched", &sc);
    let report = fahex_e2e::report::render(&o);
    let s = &o.summary;
    assert_eq!(s.failsafe_events, 0, "{report}");
    assert!(s.armed_at_end, "{report}");
    let fw = o.firmware.as_ref().expect("firmware log");
    assert_eq!(fw.fallback_periods, 0, "{report}");
    let m = &s.metrics;
    assert_eq!(m.steps.len(), 3, "{report}");
    for st in &m.steps {
        assert!(
            st.settling_time_s.is_some(),
            "step {} never settles\n{report}",
            st.index
        );
        assert!(
            st.steady_state_error_m <= 0.01,
            "step {}: {} m off\n{report}",
            st.index,
            st.steady_state_error_m
        );
    }
    // The take-off reference holds from 0 s, arming at 2 s: measured 6.9-7.8 s from 0 s.
    let takeoff = m.steps[0].settling_time_s.unwrap();
    eprintln!(
        "mismatched vehicle (real binaries): settles in {:.2} / {:.2} / {:.2} s, steady-state \
         error {:.1} / {:.1} / {:.1} mm, peak tilt {:.3} rad",
        takeoff,
        m.steps[1].settling_time_s.unwrap(),
        m.steps[2].settling_time_s.unwrap(),
        m.steps[0].steady_state_error_m * 1e3,
        m.steps[1].steady_state_error_m * 1e3,
        m.steps[2].steady_state_error_m * 1e3,
        m.peak_tilt_rad
    );
    assert!(takeoff <= 8.5, "take-off settles in {takeoff} s\n{report}");
    assert!(m.peak_tilt_rad <= 0.3, "{report}");
}
