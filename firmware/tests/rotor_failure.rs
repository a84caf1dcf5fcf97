//! Rotor failures in flight, in-process SIL with the seed's 0.15 s mocap latency and mocap
//! noise: the rotor monitor names the rotor from the dynamics alone (no ESC telemetry), or from
//! its ESC's speed where the low level sends ESC telemetry, says so
//! to the ground station and in the flight log, and stays silent when nothing failed (the seed
//! flight; `disturbed.toml`'s wind, gust, turbulence, thrust-coefficient errors and battery
//! sag). The numbers are printed (`cargo test -p fahex-firmware --test rotor_failure --
//! --nocapture`).

mod common;

use common::{mismatched, seed_scenario, Sil};
use fahex_core::failure::{EscFault, RotorHealth};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::Controller;
use fahex_firmware::flightlog::{EventKind, Record};
use fahex_firmware::nmpc::build_controller;
use fahex_sim::scenario::{RotorFailure, Scenario};
use nalgebra::Vector3;

type Flight = Sil<Box<dyn Controller + Send>>;

/// The hover at 1 m the failures happen in.
const HOVER: Vector3<f64> = Vector3::new(0.0, 0.0, 1.0);
/// When the rotor fails, s (the vehicle has hovered 8 s by then).
const FAIL_AT_S: f64 = 10.0;

fn hover_scenario(failure: Option<RotorFailure>) -> Scenario {
    let mut sc = seed_scenario();
    sc.operator.reference.truncate(1);
    sc.operator.reference[0].position_m = HOVER.into();
    sc.rotor_failures = failure.into_iter().collect();
    sc
}

/// Rotor `rotor` giving `efficiency` of its thrust from [`FAIL_AT_S`] on.
fn loss(rotor: usize, efficiency: f64) -> RotorFailure {
    RotorFailure {
        rotor,
        at_s: FAIL_AT_S,
        efficiency,
        stuck_full: false,
        period_s: 0.0,
        off_s: 0.0,
    }
}

fn fly(sc: Scenario, seconds: f64) -> Flight {
    let cfg = FirmwareConfig::default();
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(sc, cfg, controller);
    sil.run_for(seconds);
    sil
}

/// The rotor events of the flight log: (time, rotor, efficiency, failed, the ESC's report).
fn rotor_events(sil: &Flight) -> Vec<(f64, u8, f64, bool, Option<EscFault>)> {
    sil.log
        .iter()
        .filter_map(|r| match r {
            Record::Event(e) => match e.kind {
                EventKind::RotorFault {
                    rotor,
                    efficiency,
                    failed,
                    esc,
                } => Some((e.t_s, rotor, efficiency, failed, esc)),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

/// Mean distance from `target` over `[from, to]` s of true time.
fn offset(sil: &Flight, from: f64, to: f64, target: Vector3<f64>) -> f64 {
    let e: Vec<f64> = sil
        .samples
        .iter()
        .filter(|s| s.t >= from && s.t <= to)
        .map(|s| (s.p - target).norm())
        .collect();
    e.iter().sum::<f64>() / e.len().max(1) as f64
}

/// Each rotor at 50 %: named, with its efficiency within 10 points, by the log and a
/// STATUSTEXT; the flight goes on with all six rotors and the steady-state error stays within
/// 2 cm.
#[test]
fn a_rotor_at_half_thrust_is_named_and_the_flight_goes_on() {
    for rotor in 1..=6 {
        let sil = fly(hover_scenario(Some(loss(rotor, 0.5))), 18.0);
        let events = rotor_events(&sil);
        let steady = offset(&sil, 17.0, 18.0, HOVER);
        eprintln!(
            "rotor {rotor} at 50 % from {FAIL_AT_S} s: events {events:.3?}, steady-state error \
             {:.1} mm",
            steady * 1e3
        );
        assert_eq!(events.len(), 1, "rotor {rotor}: {events:?}");
        let (t, named, eta, failed, esc) = events[0];
        assert_eq!(esc, None, "found from the dynamics");
        assert_eq!(named as usize, rotor);
        assert!(!failed);
        assert!((eta - 0.5).abs() <= 0.1, "rotor {rotor}: {eta}");
        assert!(
            t > FAIL_AT_S && t - FAIL_AT_S < 1.0,
            "rotor {rotor}: at {t} s"
        );
        let text = format!("rotor {rotor} degraded: {:.0} % thrust", eta * 100.0);
        assert!(
            sil.texts.iter().any(|(_, s)| *s == text),
            "{text}: {:?}",
            sil.texts
        );
        assert!(steady <= 0.02, "rotor {rotor}: {steady} m");
        assert!(sil.samples.last().unwrap().armed);
        // SYS_STATUS: the motors present and enabled, no longer healthy.
        const MOTOR_OUTPUTS: u32 = 32768;
        let status = sil.last_sys_status().expect("SYS_STATUS");
        let bits = |b: mavlink::dialects::common::MavSysStatusSensor| b.bits() & MOTOR_OUTPUTS;
        assert_eq!(bits(status.onboard_control_sensors_enabled), MOTOR_OUTPUTS);
        assert_eq!(bits(status.onboard_control_sensors_health), 0);
    }
}

/// Each rotor dead: named as failed within 0.25 s, before the vehicle has tipped over.
#[test]
fn a_dead_rotor_is_named_within_a_quarter_second() {
    for rotor in 1..=6 {
        let sil = fly(hover_scenario(Some(loss(rotor, 0.0))), FAIL_AT_S + 1.0);
        let events = rotor_events(&sil);
        eprintln!("rotor {rotor} dead at {FAIL_AT_S} s: events {events:.3?}");
        let first_failed = events.iter().find(|e| e.3).copied();
        let (t, named, eta, _, _) =
            first_failed.unwrap_or_else(|| panic!("rotor {rotor}: {events:?}"));
        assert!(
            events.iter().all(|e| e.1 as usize == rotor),
            "rotor {rotor}: {events:?}"
        );
        assert_eq!(named as usize, rotor);
        assert!(eta < 0.25, "{eta}");
        assert!(t - FAIL_AT_S <= 0.25, "rotor {rotor}: {} s", t - FAIL_AT_S);
        let text = format!("rotor {rotor} failed: {:.0} % thrust", eta * 100.0);
        assert!(sil.texts.iter().any(|(_, s)| *s == text), "{text}");
        assert!(matches!(
            sil.fl.rotor_health()[rotor - 1],
            RotorHealth::Failed { .. }
        ));
    }
}

/// Nothing failed, nothing named: the seed flight (its steps of 1 m and 2 m), the same flight
/// on a vehicle that is not its model (+10 % mass, ±5 % thrust coefficients, centre of mass
/// 1 cm off, 0.3 N wind), and `disturbed.toml` without its rotor failure (wind, a 0.5 N gust,
/// turbulence, thrust coefficients off by −4 % to +5 %, battery sag).
#[test]
fn no_false_alarm_in_the_seed_flight_or_the_disturbed_scenario() {
    let seed = fly(seed_scenario(), 40.0);
    let other = fly(mismatched(), 40.0);
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../sim-harness/scenarios/disturbed.toml"
    );
    let mut sc = Scenario::load(std::path::Path::new(path)).unwrap();
    sc.real_time = false;
    assert!(
        !sc.rotor_failures.is_empty(),
        "disturbed.toml has its rotor failure"
    );
    sc.rotor_failures.clear();
    let disturbed = fly(sc, 40.0);
    for (name, sil) in [
        ("seed", &seed),
        ("mismatched vehicle", &other),
        ("disturbed.toml", &disturbed),
    ] {
        let events = rotor_events(sil);
        eprintln!(
            "{name}: rotor events {events:?}, health at the end {:?}",
            sil.fl.rotor_health()
        );
        assert!(events.is_empty(), "{name}: {events:?}");
        assert_eq!(sil.fl.rotor_health(), [RotorHealth::Healthy; 6], "{name}");
    }
}

/// An intermittent rotor (rotor 2 at 50 % for 0.5 s of every 2 s from 10 s): named degraded,
/// once, no other rotor named, and the flight goes on.
#[test]
fn an_intermittent_rotor_is_named_and_no_other() {
    let sil = fly(
        hover_scenario(Some(RotorFailure {
            rotor: 2,
            at_s: FAIL_AT_S,
            efficiency: 0.5,
            stuck_full: false,
            period_s: 2.0,
            off_s: 0.5,
        })),
        20.0,
    );
    let events = rotor_events(&sil);
    let worst = sil
        .samples
        .iter()
        .filter(|s| s.t >= FAIL_AT_S)
        .map(|s| (s.p - HOVER).norm())
        .fold(0.0, f64::max);
    eprintln!(
        "rotor 2 at 50 % for 0.5 s every 2 s: events {events:.3?}, largest error {:.1} mm",
        worst * 1e3
    );
    assert!(!events.is_empty());
    assert!(events.iter().all(|e| e.1 == 2 && !e.3), "{events:?}");
    assert!(events[0].0 - FAIL_AT_S < 0.5, "{events:?}");
    assert!(sil.samples.last().unwrap().armed);
}

/// With ESC telemetry (ESC_STATUS at 50 Hz, ESC_INFO once a second), each dead rotor is named
/// failed from its ESC's speed within 0.1 s, before the dynamics would (0.17 s above), once:
/// the dynamics' monitor then leaves that rotor alone.
#[test]
fn with_esc_telemetry_a_dead_rotor_is_named_from_its_speed() {
    for rotor in 1..=6 {
        let mut sc = hover_scenario(Some(loss(rotor, 0.0)));
        sc.lowlevel.esc_telemetry_hz = 50.0;
        let sil = fly(sc, FAIL_AT_S + 1.0);
        let events = rotor_events(&sil);
        eprintln!("rotor {rotor} dead at {FAIL_AT_S} s, ESC telemetry: events {events:.3?}");
        assert_eq!(events.len(), 1, "rotor {rotor}: {events:?}");
        let (t, named, eta, failed, esc) = events[0];
        // The log keeps what the ESC said.
        let Some(fault @ EscFault::Stopped { percent_speed }) = esc else {
            panic!("rotor {rotor}: {esc:?}")
        };
        assert!((eta - fault.efficiency()).abs() < 1e-12 && percent_speed < 10);
        assert_eq!(named as usize, rotor);
        assert!(failed && eta < 0.1, "{eta}");
        assert!(
            t > FAIL_AT_S && t - FAIL_AT_S <= 0.1,
            "rotor {rotor}: {} s",
            t - FAIL_AT_S
        );
        let prefix = format!("rotor {rotor} failed: ESC reports ");
        assert!(
            sil.texts.iter().any(|(_, s)| s.starts_with(&prefix)),
            "{prefix}: {:?}",
            sil.texts
        );
        assert!(matches!(
            sil.fl.rotor_health()[rotor - 1],
            RotorHealth::Failed { .. }
        ));
    }
}

/// ESC telemetry adds no false alarm: the seed flight and the mismatched vehicle, whose
/// rotors' loads differ and whose thrust coefficients are ±5 % off (the ESCs see the speeds,
/// which those errors do not change).
#[test]
fn esc_telemetry_adds_no_false_alarm() {
    for (name, mut sc) in [
        ("seed", seed_scenario()),
        ("mismatched vehicle", mismatched()),
    ] {
        sc.lowlevel.esc_telemetry_hz = 50.0;
        let sil = fly(sc, 40.0);
        let events = rotor_events(&sil);
        assert!(events.is_empty(), "{name}: {events:?}");
        assert_eq!(sil.fl.rotor_health(), [RotorHealth::Healthy; 6], "{name}");
    }
}
