//! In-process SIL flights of the firmware's flight loop against the simulation harness
//! (virtual clock, MAVLink bytes both ways). Numbers are printed for the record
//! (`cargo test -p fahex-firmware --test sil -- --nocapture`).

mod common;

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

use common::{seed_scenario, Sil};
use fahex_core::failsafe::Action;
use fahex_core::failsafe::{Cause, Mode};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::{ControlError, ControlOutput, ControlState, Controller};
use fahex_firmware::flightlog::{CauseCode, EventKind, ModeCode, Record};
use fahex_firmware::nmpc::{build_controller, NmpcController, LBFGS_MEMORY};
use nalgebra::{Vector3, Vector6};

fn nominal_accels(log: &[Record]) -> Vec<(f64, [f64; 6])> {
    log.iter()
        .filter_map(|r| match r {
            Record::Period(p) if p.mode == ModeCode::Nominal => Some((p.t_s, p.accel)),
            _ => None,
        })
        .collect()
}

fn mode_change_time(log: &[Record], to: ModeCode, after: f64) -> Option<f64> {
    log.iter().find_map(|r| match r {
        Record::Event(e) if e.t_s >= after => match e.kind {
            EventKind::ModeChange { to: m, .. } if m == to => Some(e.t_s),
            _ => None,
        },
        _ => None,
    })
}

fn assert_wire_finite<C: Controller>(sil: &Sil<C>) {
    assert!(!sil.wire.is_empty());
    for w in &sil.wire {
        assert!(
            w.rates
                .iter()
                .chain(w.thrust_body.iter())
                .all(|x| x.is_finite()),
            "non-finite setpoint on the wire at {}",
            w.t
        );
        assert!(w.thrust_body.iter().all(|x| x.abs() <= 1.0));
    }
}

#[test]
fn seed_experiment_settles_each_y_step() {
    let mut cfg = FirmwareConfig::default();
    let mut sc = seed_scenario();
    if let Ok(l) = std::env::var("FAHEX_LAT") {
        let l: f64 = l.parse().unwrap();
        sc.mocap.latency_s = l;
        cfg.estimator.mocap_latency_s = l;
    }
    if let Ok(k) = std::env::var("FAHEX_KP") {
        sc.lowlevel.kp = [k.parse().unwrap(); 3];
    }
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(sc, cfg, controller);
    sil.run_for(40.0);
    if std::env::var_os("FAHEX_SIL_TRACE").is_some() {
        let acc = nominal_accels(&sil.log);
        for s in sil.samples.iter().step_by(25) {
            let a = acc
                .iter()
                .rfind(|(t, _)| *t <= s.t)
                .map(|x| x.1)
                .unwrap_or([0.0; 6]);
            eprintln!(
                "{:6.2} p=({:+.3},{:+.3},{:+.3}) tilt={:.3} u=({:+.2},{:+.2},{:+.2} | {:+.2},{:+.2},{:+.2})",
                s.t, s.p.x, s.p.y, s.p.z, s.r[(2, 2)].clamp(-1.0, 1.0).acos(), a[0], a[1], a[2], a[3], a[4], a[5]
            );
        }
    }
    assert_eq!(sil.fl.mode(), Mode::Nominal, "texts: {:?}", sil.texts);
    assert!(!sil.sim.failsafe_fired());
    assert_wire_finite(&sil);

    let take_off = sil.settling_time(2.0, 15.0, Vector3::new(0.0, 0.0, 0.8), 0.05);
    let s1 = sil.settling_time(15.0, 25.0, Vector3::new(0.0, -1.0, 0.8), 0.05);
    let s2 = sil.settling_time(25.0, 40.0, Vector3::new(0.0, 1.0, 0.8), 0.05);
    let tilt1 = sil.peak_tilt(15.0, 25.0);
    let tilt2 = sil.peak_tilt(25.0, 40.0);
    let acc = nominal_accels(&sil.log);
    let max_h = acc
        .iter()
        .filter(|(t, _)| *t > 3.0)
        .map(|(_, a)| a[0].abs().max(a[1].abs()))
        .fold(0.0, f64::max);
    let c = sil.fl.counters();
    let secs = |s: Option<f64>| s.map_or("never".to_string(), |s| format!("{s:.2} s"));
    eprintln!(
        "seed experiment: take-off settles in {}, y=-1 step (1 m) in {}, \
         y=+1 step (2 m) in {} (5 cm band); peak tilt {tilt1:.3} / {tilt2:.3} rad; \
         max |commanded body horizontal accel| {max_h:.3} m/s^2; {} periods, {} deadline \
         stops, {} iteration-cap stops, {} saturations",
        secs(take_off),
        secs(s1),
        secs(s2),
        c.control_periods,
        c.deadline_stops,
        c.iteration_cap_stops,
        c.saturations
    );
    let (a, b, c) = Sil::<Box<dyn Controller + Send>>::stats(&sil.control_step_s);
    let (d, e, f) = Sil::<Box<dyn Controller + Send>>::stats(&sil.other_step_s);
    eprintln!(
        "step wall time (this build, this machine): control steps min/median/max \
         {:.1}/{:.1}/{:.1} us over {}, estimator-only steps {:.1}/{:.1}/{:.1} us",
        a * 1e6,
        b * 1e6,
        c * 1e6,
        sil.control_step_s.len(),
        d * 1e6,
        e * 1e6,
        f * 1e6
    );
    for (name, s) in [("y = -1 step", s1), ("y = +1 step", s2)] {
        let s = s.unwrap_or_else(|| panic!("{name} never settles within 5 cm"));
        assert!(s < 6.0, "{name} settles in {s} s");
    }
    // No faster than physics allows: the true y acceleration (second differences of the
    // sampled position over 50 ms) bounds the time to cover the 1.95 m from rest into the
    // 5 cm band from below, `√(2·1.95/a_max)`. The ±1 m/s² bound is on the body-frame command;
    // tilting into the step adds `G·sin(tilt)` to what the vehicle reaches.
    let ys: Vec<(f64, f64)> = sil
        .samples
        .iter()
        .filter(|s| s.t >= 25.0 && s.t < 40.0)
        .map(|s| (s.t, s.p.y))
        .collect();
    let a_max = ys
        .windows(11)
        .map(|w| {
            let (t0, y0) = w[0];
            let (t1, y1) = w[5];
            let (t2, y2) = w[10];
            let (h1, h2) = (t1 - t0, t2 - t1);
            ((y2 - y1) / h2 - (y1 - y0) / h1).abs() / (0.5 * (h1 + h2))
        })
        .fold(0.0, f64::max);
    let fastest = (2.0 * 1.95 / a_max).sqrt();
    eprintln!("2 m step: largest y acceleration {a_max:.2} m/s^2, so at least {fastest:.2} s");
    assert!(a_max <= 1.0 + 9.81 * tilt2.sin() + 0.2, "{a_max} m/s^2");
    assert!(
        s2.unwrap() >= fastest,
        "faster than the acceleration allows"
    );
    assert!(max_h <= 1.1, "commanded horizontal acceleration {max_h}");
    // The bound is active during the big step (not a lock-up: the step settled above).
    assert!(max_h > 0.9);
    let last = sil.samples.last().unwrap();
    assert!((last.p - Vector3::new(0.0, 1.0, 0.8)).norm() < 0.05);
}

#[test]
fn mocap_loss_falls_back_then_disarms() {
    let cfg = FirmwareConfig::default();
    let lost_at = 8.0;
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(seed_scenario(), cfg.clone(), controller);
    sil.mocap_blackout = Box::new(move |t| t >= lost_at);
    sil.run_for(14.0);
    let timeout = cfg.failsafe.mocap_timeout_s;
    let period = cfg.controller.period_s;
    let t_fb = mode_change_time(&sil.log, ModeCode::Fallback(CauseCode::MocapLost), lost_at)
        .expect("fallback on mocap loss");
    // The last sample arrived just before the blackout.
    assert!(t_fb <= lost_at + timeout + period, "fallback at {t_fb}");
    assert!(
        t_fb >= lost_at + timeout - 0.02,
        "fallback too early at {t_fb}"
    );
    let t_dis = mode_change_time(&sil.log, ModeCode::Disarmed, t_fb).expect("disarm");
    assert!(
        t_dis <= t_fb + cfg.failsafe.fallback_max_s + period,
        "disarm at {t_dis}"
    );
    assert!(sil
        .texts
        .iter()
        .any(|(_, s)| s == "failsafe: mocap lost, fallback"));
    assert!(!sil.sim.lowlevel.armed(), "low-level must be disarmed");
    assert_wire_finite(&sil);
    // During the blind fallback the vehicle stays level.
    let tilt = sil.peak_tilt(t_fb, t_dis);
    eprintln!(
        "mocap loss: fallback after {:.3} s, disarm after {:.3} s, peak tilt {tilt:.3} rad",
        t_fb - lost_at,
        t_dis - lost_at
    );
    assert!(tilt < 0.2);

    // Configured to disarm: motors stop within the timeout plus one period.
    let mut cfg = FirmwareConfig::default();
    cfg.failsafe.on_mocap_lost = Action::Disarm;
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(seed_scenario(), cfg.clone(), controller);
    sil.mocap_blackout = Box::new(move |t| t >= lost_at);
    sil.run_for(9.0);
    let t_dis = mode_change_time(&sil.log, ModeCode::Disarmed, lost_at).expect("disarm");
    assert!(t_dis <= lost_at + timeout + period, "disarm at {t_dis}");
    assert!(sil
        .texts
        .iter()
        .any(|(_, s)| s == "failsafe: mocap lost, disarmed"));
    assert!(!sil.sim.lowlevel.armed());
}

/// Two 0.3 s dropouts 1.5 s apart in the hover; returns the largest altitude loss below the
/// hover height while they and the recovery last, and the simulation.
fn two_short_dropouts(cfg: FirmwareConfig) -> (f64, Sil<Box<dyn Controller + Send>>) {
    let gaps = [(10.0, 10.3), (11.5, 11.8)];
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(seed_scenario(), cfg, controller);
    sil.mocap_blackout = Box::new(move |t| gaps.iter().any(|(a, b)| t >= *a && t < *b));
    sil.run_for(14.5);
    let z0 = 0.8;
    let loss = sil
        .samples
        .iter()
        .filter(|s| s.t >= gaps[0].0)
        .map(|s| z0 - s.p.z)
        .fold(f64::NEG_INFINITY, f64::max);
    (loss, sil)
}

#[test]
fn short_mocap_dropouts_cost_little_altitude() {
    let cfg = FirmwareConfig::default();
    let (loss, sil) = two_short_dropouts(cfg.clone());
    // Both gaps outlast the timeout: the failsafe falls back (and reports it) each time.
    let fallbacks: Vec<f64> = sil
        .log
        .iter()
        .filter_map(|r| match r {
            Record::Event(e) => match e.kind {
                EventKind::ModeChange {
                    to: ModeCode::Fallback(CauseCode::MocapLost),
                    ..
                } => Some(e.t_s),
                _ => None,
            },
            _ => None,
        })
        .collect();
    assert_eq!(fallbacks.len(), 2, "{fallbacks:?}");
    assert_eq!(sil.fl.mode(), Mode::Nominal, "back on the NMPC");
    assert!(sil.sim.lowlevel.armed());
    assert_wire_finite(&sil);
    let horizontal = sil
        .samples
        .iter()
        .filter(|s| s.t >= 10.0)
        .map(|s| (s.p.x * s.p.x + s.p.y * s.p.y).sqrt())
        .fold(0.0, f64::max);
    let tilt = sil.peak_tilt(10.0, 14.5);

    // The same flight with the old behaviour's hold (descend at once).
    let mut old = cfg.clone();
    old.fallback.mocap_hold_s = 0.0;
    let (loss_no_hold, _) = two_short_dropouts(old);
    eprintln!(
        "two 0.3 s mocap dropouts: largest altitude loss {:.1} mm (horizontal drift {:.1} mm, \
         peak tilt {tilt:.3} rad); without the dead-reckoned hold {:.1} mm",
        loss * 1e3,
        horizontal * 1e3,
        loss_no_hold * 1e3
    );
    assert!(loss < 0.10, "lost {loss} m of altitude");
    assert!(horizontal < 0.10, "drifted {horizontal} m");
    assert!(loss < loss_no_hold, "the hold must help");
}

/// Wraps the NMPC; a shared switch makes it fail (0: works, 1: error, 2: NaN output).
struct Breakable {
    inner: NmpcController<20, LBFGS_MEMORY>,
    mode: Arc<AtomicU8>,
}

impl Controller for Breakable {
    fn compute(
        &mut self,
        state: &ControlState,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<ControlOutput, ControlError> {
        let out = self.inner.compute(state, deadline)?;
        match self.mode.load(Ordering::Relaxed) {
            1 => Err(ControlError::SolverFailed),
            2 => Ok(ControlOutput {
                accel: Vector6::repeat(f64::NAN),
                ..out
            }),
            _ => Ok(out),
        }
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
    fn name(&self) -> &'static str {
        "breakable"
    }
}

#[test]
fn solver_failure_falls_back_without_nan_on_the_wire_and_recovers() {
    let cfg = FirmwareConfig::default();
    let mode = Arc::new(AtomicU8::new(0));
    let controller = Breakable {
        inner: NmpcController::new(&cfg.controller, cfg.vehicle.gravity_m_s2).unwrap(),
        mode: mode.clone(),
    };
    let mut sil = Sil::new(seed_scenario(), cfg.clone(), controller);
    sil.run_for(8.0);
    assert_eq!(sil.fl.mode(), Mode::Nominal);
    for (kind, t0) in [(1u8, 8.0), (2u8, 11.0)] {
        mode.store(kind, Ordering::Relaxed);
        sil.run_for(1.0);
        let t = mode_change_time(&sil.log, ModeCode::Fallback(CauseCode::SolverFailure), t0)
            .expect("fallback on solver failure");
        assert!(t <= t0 + cfg.controller.period_s + 0.011, "fallback at {t}");
        assert_eq!(sil.fl.mode(), Mode::Fallback(Cause::SolverFailure));
        // The fallback holds the hover.
        let p = sil.samples.last().unwrap().p;
        assert!((p - Vector3::new(0.0, 0.0, 0.8)).norm() < 0.1, "{p}");
        mode.store(0, Ordering::Relaxed);
        sil.run_for(2.0);
        assert_eq!(
            sil.fl.mode(),
            Mode::Nominal,
            "recovers once the solver works"
        );
    }
    assert!(sil.fl.counters().blocked_non_finite > 0);
    assert!(sil.fl.counters().solver_failures > 0);
    assert!(sil
        .texts
        .iter()
        .any(|(_, s)| s == "failsafe: solver failure, fallback"));
    assert_wire_finite(&sil);
    assert!(sil.sim.lowlevel.setpoints_rejected == 0);

    // Configured to disarm on solver failure.
    let mut cfg = FirmwareConfig::default();
    cfg.failsafe.on_solver_failure = Action::Disarm;
    let mode = Arc::new(AtomicU8::new(0));
    let controller = Breakable {
        inner: NmpcController::new(&cfg.controller, cfg.vehicle.gravity_m_s2).unwrap(),
        mode: mode.clone(),
    };
    let mut sil = Sil::new(seed_scenario(), cfg, controller);
    sil.run_for(6.0);
    mode.store(2, Ordering::Relaxed);
    sil.run_for(0.5);
    assert_eq!(sil.fl.mode(), Mode::Disarmed);
    assert!(!sil.sim.lowlevel.armed());
    assert_wire_finite(&sil);
}
