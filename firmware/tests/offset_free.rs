//! Offset-free flight: in-process SIL flights of the firmware against simulated vehicles that
//! differ from the firmware's model (mass, thrust coefficients, centre of mass, wind, a
//! payload, a weak rotor), with the seed's 0.15 s mocap latency and mocap noise. Each flight is
//! also flown with the estimators off (`observer.enabled = false`,
//! `observer.angular_feedforward = false`, `observer.velocity_estimate = false`: the firmware
//! as it was without them) for the
//! comparison. The numbers are printed (`cargo test -p fahex-firmware --test offset_free --
//! --nocapture`; `FAHEX_SIL_TRACE=DT` adds the true state every DT seconds).

mod common;

use common::{mismatched, seed_scenario, Sil};
use fahex_core::failsafe::Mode;
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::Controller;
use fahex_firmware::flightlog::{CauseCode, EventKind, ModeCode, Record};
use fahex_firmware::nmpc::build_controller;
use fahex_sim::scenario::{Payload, RotorFailure, Scenario};
use nalgebra::Vector3;

type Flight = Sil<Box<dyn Controller + Send>>;

fn fly(sc: Scenario, cfg: FirmwareConfig, seconds: f64) -> Flight {
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(sc, cfg, controller);
    sil.run_for(seconds);
    if let Some(dt) = std::env::var("FAHEX_SIL_TRACE")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        let mut next = 0.0;
        for s in &sil.samples {
            if s.t < next {
                continue;
            }
            next = s.t + dt;
            let tilt = s.r[(2, 2)].clamp(-1.0, 1.0).acos();
            eprintln!(
                "{:7.3} p=({:+.3},{:+.3},{:+.3}) tilt={tilt:.3} armed={}",
                s.t, s.p.x, s.p.y, s.p.z, s.armed
            );
        }
    }
    sil
}

/// The configuration without the estimators of offset-free flight.
fn without_estimators() -> FirmwareConfig {
    let mut cfg = FirmwareConfig::default();
    cfg.observer.enabled = false;
    cfg.observer.angular_feedforward = false;
    cfg.observer.velocity_estimate = false;
    cfg
}

/// The seed's references: hover at (0, 0, 0.8) from arming (2 s), y = −1 at 15 s, y = +1 at
/// 25 s, to 40 s; `(from, to, target)`.
fn segments() -> [(f64, f64, Vector3<f64>); 3] {
    [
        (2.0, 15.0, Vector3::new(0.0, 0.0, 0.8)),
        (15.0, 25.0, Vector3::new(0.0, -1.0, 0.8)),
        (25.0, 40.0, Vector3::new(0.0, 1.0, 0.8)),
    ]
}

/// Distance of the mean position over `[from, to)` from `target`, m (the steady-state error
/// when the window ends a reference step).
fn offset(sil: &Flight, from: f64, to: f64, target: Vector3<f64>) -> f64 {
    let ps: Vec<_> = sil
        .samples
        .iter()
        .filter(|s| s.t >= from && s.t < to)
        .map(|s| s.p)
        .collect();
    let mean = ps.iter().fold(Vector3::zeros(), |a, p| a + p) / ps.len().max(1) as f64;
    (mean - target).norm()
}

/// Largest distance from `target` over `[from, to)`, m.
fn worst(sil: &Flight, from: f64, to: f64, target: Vector3<f64>) -> f64 {
    sil.samples
        .iter()
        .filter(|s| s.t >= from && s.t < to)
        .map(|s| (s.p - target).norm())
        .fold(0.0, f64::max)
}

/// Every failsafe mode change and observer fault.
fn failsafe_events(sil: &Flight) -> Vec<(f64, EventKind)> {
    sil.log
        .iter()
        .filter_map(|r| match r {
            Record::Event(e) => match e.kind {
                EventKind::ModeChange { to, .. } if to != ModeCode::Nominal => {
                    Some((e.t_s, e.kind))
                }
                EventKind::ObserverFault { .. } => Some((e.t_s, e.kind)),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

/// The seed experiment's figures of one flight.
struct SeedResult {
    /// Settling time of each reference (5 cm band), s after its start.
    settle: [Option<f64>; 3],
    /// Steady-state error of each reference (mean over its last second), m.
    steady: [f64; 3],
    /// Largest tilt from 3 s on, rad.
    tilt: f64,
}

fn seed_result(name: &str, sil: &Flight) -> SeedResult {
    let segs = segments();
    let settle = segs.map(|(a, b, p)| sil.settling_time(a, b, p, 0.05));
    let steady = segs.map(|(_, b, p)| offset(sil, b - 1.0, b, p));
    let tilt = sil.peak_tilt(3.0, 40.0);
    let s = |x: Option<f64>| x.map_or("never".into(), |x| format!("{x:.2} s"));
    eprintln!(
        "{name}: settles in {} / {} / {} (5 cm), steady-state error {:.1} / {:.1} / {:.1} mm, \
         peak tilt {tilt:.3} rad, failsafe events {:?}",
        s(settle[0]),
        s(settle[1]),
        s(settle[2]),
        steady[0] * 1e3,
        steady[1] * 1e3,
        steady[2] * 1e3,
        failsafe_events(sil),
    );
    SeedResult {
        settle,
        steady,
        tilt,
    }
}

#[test]
fn a_mismatched_vehicle_flies_the_seed_experiment_offset_free() {
    let sil = fly(mismatched(), FirmwareConfig::default(), 40.0);
    let r = seed_result("mismatched vehicle", &sil);
    assert_eq!(sil.fl.mode(), Mode::Nominal, "texts: {:?}", sil.texts);
    assert!(failsafe_events(&sil).is_empty());
    // Every reference settles within 6 s, the take-off included (4.78 s measured).
    for (i, limit) in [6.0, 6.0, 6.0].into_iter().enumerate() {
        let s = r.settle[i].unwrap_or_else(|| panic!("reference {i} never settles"));
        assert!(s <= limit, "reference {i}: settles in {s} s");
        assert!(r.steady[i] <= 0.01, "reference {i}: {} m off", r.steady[i]);
    }
    assert!(r.tilt <= 0.3, "peak tilt {}", r.tilt);

    // Without the estimators the same vehicle does not hold the references.
    let blind = fly(mismatched(), without_estimators(), 40.0);
    let b = seed_result("mismatched vehicle, estimators off", &blind);
    assert!(
        b.steady.iter().any(|e| *e > 0.1) || b.tilt > 1.0,
        "{:?}",
        b.steady
    );
}

#[test]
fn the_accelerometer_sees_the_lift_off_before_the_mocap_altitude_can() {
    // The +10 % vehicle takes off by the ramp; its accelerometer reports the lift-off while
    // the vehicle is still below the resting height (where the mocap rule would see it, a
    // latency later), and not before it has left the floor.
    let sil = fly(mismatched(), FirmwareConfig::default(), 6.0);
    let cfg = FirmwareConfig::default();
    let first_above = |h: f64| {
        sil.samples
            .iter()
            .find(|s| s.armed && s.p.z > h)
            .map(|s| s.t)
            .unwrap_or_else(|| panic!("never above {h} m"))
    };
    let off_floor = first_above(1e-4);
    let resting = first_above(cfg.observer.resting_height_m);
    let seen = sil.fl.observer().lift_time().expect("no lift-off reported");
    eprintln!(
        "lift-off: off the floor at {off_floor:.3} s, accelerometer at {seen:.3} s, at the \
         resting height at {resting:.3} s (+{:.2} s mocap latency)",
        cfg.estimator.mocap_latency_s
    );
    assert!(seen >= off_floor, "{seen} before {off_floor}");
    assert!(seen < resting, "{seen} not before {resting}");
}

#[test]
fn disturbed_scenario_holds_through_the_gust_and_the_weak_rotor() {
    let load = || {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../sim-harness/scenarios/disturbed.toml"
        );
        let mut sc = Scenario::load(std::path::Path::new(path)).unwrap();
        sc.real_time = false;
        sc
    };
    let hover = Vector3::new(0.0, 0.0, 0.8);
    let last = segments()[2].2;
    let figures = |name: &str, sil: &Flight| {
        let _ = seed_result(name, sil);
        let segs = segments();
        // Steady-state errors: the last second before each step, and before the rotor fails.
        let steady = [
            offset(sil, 14.0, 15.0, segs[0].2),
            offset(sil, 24.0, 25.0, segs[1].2),
            offset(sil, 34.0, 35.0, segs[2].2),
        ];
        let gust = worst(sil, 10.0, 13.0, hover);
        let rotor = worst(sil, 35.0, 40.0, last);
        let after = offset(sil, 39.0, 40.0, last);
        eprintln!(
            "{name}: steady-state error {:.1} / {:.1} / {:.1} mm, largest error during the \
             0.5 N gust {:.1} mm, after the rotor at 70 % {:.1} mm, {:.1} mm off 4 s after it",
            steady[0] * 1e3,
            steady[1] * 1e3,
            steady[2] * 1e3,
            gust * 1e3,
            rotor * 1e3,
            after * 1e3
        );
        (steady, gust, rotor, after, sil.peak_tilt(3.0, 40.0))
    };
    let sil = fly(load(), FirmwareConfig::default(), 40.0);
    let (steady, gust, rotor, after, tilt) = figures("disturbed.toml", &sil);
    // Its rotor 2 at 70 %, read among thrust-coefficient errors of −4 % to +5 %, wind,
    // turbulence and battery sag.
    let eff = sil.fl.rotor_efficiency();
    eprintln!("disturbed.toml: estimated rotor efficiencies at the end {eff:.3?}");
    let weakest = (0..6).min_by(|a, b| eff[*a].total_cmp(&eff[*b])).unwrap();
    assert_eq!(weakest, 1, "{eff:?}");
    // The only failsafe is the fallback through the 0.3 s mocap dropout at 20 s.
    for (t, e) in failsafe_events(&sil) {
        assert!(
            matches!(
                e,
                EventKind::ModeChange {
                    to: ModeCode::Fallback(CauseCode::MocapLost),
                    ..
                }
            ) && (20.0..20.5).contains(&t),
            "{t}: {e:?}"
        );
    }
    assert_eq!(sil.fl.mode(), Mode::Nominal);
    assert!(gust <= 0.1, "gust error {gust}");
    assert!(rotor <= 0.6, "error after the rotor {rotor}");
    assert!(after <= 0.1, "{after} m off after the rotor");
    assert!(tilt <= 0.35, "peak tilt {tilt}");
    // Measured 10.3 / 15.2 / 5.1 mm with the scenario's 40 Hz gyro low-pass and the observer's
    // velocity (18.6 / 17.3 / 13.2 mm with the differenced one): the sensor noise keeps the
    // vehicle wandering by 1-2 cm (docs/offset-free.md).
    for (i, e) in steady.iter().enumerate() {
        assert!(*e <= 0.02, "reference {i}: {e} m off");
    }
    let blind = fly(load(), without_estimators(), 40.0);
    let (_, gust_blind, ..) = figures("disturbed.toml, estimators off", &blind);
    assert!(gust_blind > 3.0 * gust, "{gust_blind} vs {gust}");
}

#[test]
fn the_estimated_force_matches_a_steady_wind() {
    // Only wind (0.3 N along x, 0.2 N along y), so the truth is the wind force.
    let mut sc = seed_scenario();
    let wind = Vector3::new(0.3, 0.2, 0.0);
    sc.wind.constant_n = wind.into();
    let cfg = FirmwareConfig::default();
    let mass = cfg.vehicle.mass_kg;
    let sil = fly(sc, cfg, 15.0);
    let f = sil.fl.disturbance() * mass;
    let err = (f - wind).norm();
    eprintln!(
        "steady wind {:?} N: estimated force {:?} N, error {:.4} N",
        wind.as_slice(),
        f.as_slice(),
        err
    );
    assert!(err <= (0.1 * wind.norm()).max(0.02), "{f} vs {wind}");
}

#[test]
fn the_nominal_seed_flight_is_not_worse() {
    let sil = fly(seed_scenario(), FirmwareConfig::default(), 40.0);
    let with = seed_result("nominal", &sil);
    let sil_off = fly(seed_scenario(), without_estimators(), 40.0);
    let without = seed_result("nominal, estimators off", &sil_off);
    // Every step within 10 % of the firmware without the estimators (measured 2.25 / 2.18 /
    // 2.58 s against 3.54 / 2.08 / 3.85 s: the observer's velocity makes the take-off and the
    // 2 m step faster).
    for (i, bound) in [1.1; 3].into_iter().enumerate() {
        let (a, b) = (with.settle[i].unwrap(), without.settle[i].unwrap());
        assert!(a <= b * bound, "reference {i}: {a} s vs {b} s");
    }
    assert!(
        with.tilt <= without.tilt * 1.1,
        "{} vs {}",
        with.tilt,
        without.tilt
    );
    // No overshoot added on the steps: the largest excursion past the target along y.
    let past = |sil: &Flight, from: f64, to: f64, y: f64, dir: f64| {
        sil.samples
            .iter()
            .filter(|s| s.t >= from && s.t < to)
            .map(|s| (s.p.y - y) * dir)
            .fold(0.0, f64::max)
    };
    for (from, to, y, dir) in [(15.0, 25.0, -1.0, -1.0), (25.0, 40.0, 1.0, 1.0)] {
        let a = past(&sil, from, to, y, dir);
        let b = past(&sil_off, from, to, y, dir);
        eprintln!("overshoot after {from} s: {a:.4} m with the estimators, {b:.4} m without");
        assert!(a <= b + 0.005, "{a} vs {b}");
    }
}

#[test]
fn a_payload_attached_and_released_in_hover() {
    let scenario = || {
        let mut sc = seed_scenario();
        sc.operator.reference.truncate(1);
        sc.payloads = vec![Payload {
            attach_s: 10.0,
            detach_s: Some(16.0),
            mass_kg: 0.06,
            offset_m: [0.0, 0.0, 0.0],
        }];
        sc
    };
    let target = Vector3::new(0.0, 0.0, 0.8);
    let figures = |name: &str, sil: &Flight| {
        let dz = |from: f64, to: f64| -> Vec<f64> {
            sil.samples
                .iter()
                .filter(|s| s.t >= from && s.t < to)
                .map(|s| s.p.z - target.z)
                .collect()
        };
        let dip = -dz(10.0, 16.0).into_iter().fold(0.0, f64::min);
        let rise = dz(16.0, 22.0).into_iter().fold(0.0, f64::max);
        // Altitude back within 1 cm: after the last sample of the window outside the band.
        let back = |from: f64, to: f64| {
            sil.samples
                .iter()
                .filter(|s| s.t >= from && s.t < to && (s.p.z - target.z).abs() > 0.01)
                .map(|s| s.t - from)
                .fold(None, |_, t| Some(t))
        };
        let (b1, b2) = (back(10.0, 16.0), back(16.0, 22.0));
        eprintln!(
            "{name}: 60 g payload attached: dip {:.1} mm, altitude within 1 cm again after \
             {b1:?} s; released: rise {:.1} mm, within 1 cm after {b2:?} s",
            dip * 1e3,
            rise * 1e3,
        );
        (dip, rise, b1, b2)
    };
    let sil = fly(scenario(), FirmwareConfig::default(), 22.0);
    let (dip, rise, b1, b2) = figures("payload", &sil);
    assert!(failsafe_events(&sil).is_empty());
    assert!(dip <= 0.05, "dip {dip}");
    assert!(rise <= 0.05, "rise {rise}");
    assert!(b1.is_some_and(|t| t <= 3.0), "{b1:?}");
    assert!(b2.is_some_and(|t| t <= 3.0), "{b2:?}");
    let blind = fly(scenario(), without_estimators(), 22.0);
    let (dip_blind, ..) = figures("payload, estimators off", &blind);
    assert!(dip_blind > 5.0 * dip, "{dip_blind} vs {dip}");
}

/// The seed's first hover with rotor `rotor` giving `efficiency` of its thrust (or stuck at
/// full thrust) from `at_s` on.
fn hover_with_failure(rotor: usize, at_s: f64, efficiency: f64, stuck_full: bool) -> Scenario {
    let mut sc = seed_scenario();
    sc.operator.reference.truncate(1);
    sc.rotor_failures = vec![RotorFailure {
        rotor,
        at_s,
        efficiency,
        stuck_full,
        period_s: 0.0,
        off_s: 0.0,
    }];
    sc
}

#[test]
fn a_rotor_stuck_at_full_thrust_disarms_soon_after_the_tilt_limit() {
    let sc = hover_with_failure(1, 10.0, 1.0, true);
    let cfg = FirmwareConfig::default();
    let limit = cfg.failsafe.max_tilt_rad;
    let sil = fly(sc, cfg, 14.0);
    let beyond = sil
        .samples
        .iter()
        .find(|s| s.t > 10.0 && s.r[(2, 2)].clamp(-1.0, 1.0).acos() > limit)
        .map(|s| s.t)
        .expect("the runaway rotor tilts the vehicle past the limit");
    let disarm = sil.log.iter().find_map(|r| match r {
        Record::Event(e) => match e.kind {
            EventKind::ModeChange {
                to: ModeCode::Disarmed,
                cause: Some(CauseCode::Flip),
                ..
            } => Some(e.t_s),
            _ => None,
        },
        _ => None,
    });
    let disarm = disarm.expect("a flip disarm");
    let off = sil
        .samples
        .iter()
        .find(|s| s.t > 10.0 && !s.armed)
        .map(|s| s.t)
        .expect("the low level stops the motors");
    eprintln!(
        "rotor 1 stuck at full thrust at 10 s: tilt past {limit} rad at {beyond:.3} s, flip \
         disarm at {disarm:.3} s, motors off at {off:.3} s"
    );
    assert!(
        off - beyond <= 0.5,
        "{} s after the tilt limit",
        off - beyond
    );
    assert!(sil
        .texts
        .iter()
        .any(|(_, t)| t.contains("tilt beyond limit")));
}

#[test]
fn a_weak_rotor_is_named_by_its_estimated_efficiency() {
    // The seed's hover with rotor 3 dropping to 70 % at 8 s, nothing else mismatched.
    let sc = hover_with_failure(3, 8.0, 0.7, false);
    let controller = build_controller(&FirmwareConfig::default()).unwrap();
    let mut sil = Sil::new(sc, FirmwareConfig::default(), controller);
    sil.run_for(7.9);
    let before = sil.fl.rotor_efficiency();
    sil.run_for(6.1);
    let after = sil.fl.rotor_efficiency();
    eprintln!("rotor efficiencies before the loss {before:.3?}, 6 s after rotor 3 drops to 70 % {after:.3?}");
    assert!(failsafe_events(&sil).is_empty());
    for (i, (b, a)) in before.iter().zip(after).enumerate() {
        assert!((b - 1.0).abs() < 0.1, "rotor {} before: {b}", i + 1);
        let want = if i == 2 { 0.7 } else { 1.0 };
        assert!((a - want).abs() < 0.1, "rotor {}: {a} vs {want}", i + 1);
    }
    let hover = Vector3::new(0.0, 0.0, 0.8);
    assert!(offset(&sil, 13.0, 14.0, hover) < 0.02);
}

/// Between control periods the rate setpoint goes again with the angular feed-forward's change
/// (`controller.rate_refresh_hz`): each refresh carries the period's force and the period's
/// rates shifted by `−Δf τ`, `Δf` the feed-forward's change since the period; none follows
/// the previous setpoint sooner than the configured interval; off, every setpoint is a
/// period's. Flown through the mismatched vehicle's lift-off, where the torque of its offset
/// centre of mass comes on mid-period.
#[test]
fn the_rate_setpoint_follows_the_feed_forward_between_periods() {
    use fahex_core::frames::frd_to_body;
    for hz in [40.0, 0.0] {
        let mut sc = mismatched();
        // One gyro sample per 10 ms step: the feed-forward after a step is the one the
        // step's refresh was made with.
        sc.lowlevel.telemetry_hz = 100.0;
        let mut cfg = FirmwareConfig::default();
        cfg.controller.rate_refresh_hz = hz;
        let tau = cfg.controller.rate_time_constant_s;
        let max = cfg.limits.max_rate_rad_s;
        let controller = build_controller(&cfg).unwrap();
        let mut sil = Sil::new(sc, cfg, controller);
        let mut period: Option<(Vector3<f64>, [f32; 3], Vector3<f64>)> = None;
        let mut last_t: Option<f64> = None;
        let (mut refreshes, mut periods, mut worst) = (0, 0, 0.0f64);
        while sil.now_us < 6_000_000 {
            let periods_before = sil.fl.counters().control_periods;
            let n = sil.wire.len();
            sil.run_for(0.01);
            let f = sil.fl.rate_observer().feedforward_accel();
            let new: Vec<_> = sil.wire[n..].to_vec();
            let with_period = sil.fl.counters().control_periods != periods_before;
            for (k, w) in new.iter().enumerate() {
                let rates = frd_to_body(&Vector3::from(w.rates).cast::<f64>());
                if with_period && k + 1 == new.len() {
                    periods += 1;
                    period = Some((rates, w.thrust_body, f));
                } else {
                    refreshes += 1;
                    let (p_rates, p_thrust, f0) = period.expect("a refresh before any period");
                    assert_eq!(w.thrust_body, p_thrust, "at {} s", w.t);
                    let want = (p_rates - (f - f0) * tau).map(|x| x.clamp(-max, max));
                    worst = worst.max((rates - want).amax());
                    let gap = w.t - last_t.expect("a setpoint before");
                    assert!(
                        gap >= 1.0 / hz - 1e-9,
                        "refresh {gap} s after the last setpoint"
                    );
                }
                last_t = Some(w.t);
            }
        }
        eprintln!(
            "rate refresh at {hz} Hz: {periods} period setpoints, {refreshes} refreshes, worst \
             rate off −Δf τ {worst:.1e} rad/s"
        );
        assert!(periods > 60, "{periods} periods");
        if hz > 0.0 {
            assert!(refreshes > 10, "{refreshes} refreshes");
            // The wire's f32 rates.
            assert!(worst < 1e-5, "{worst} rad/s");
        } else {
            assert_eq!(refreshes, 0);
        }
    }
}
