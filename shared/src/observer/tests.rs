//! Tests of the observers.

use super::*;
use crate::alloc::Allocator;
use nalgebra::{Matrix2, Matrix3, Vector3, Vector6};
use proptest::prelude::*;

const G: f64 = 9.8;

/// Characteristic polynomial coefficients of a 3×3 matrix: z³ + c2 z² + c1 z + c0.
fn charpoly(m: &Matrix3<f64>) -> (f64, f64, f64) {
    let tr = m.trace();
    let minors = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)] + m[(0, 0)] * m[(2, 2)]
        - m[(0, 2)] * m[(2, 0)]
        + m[(1, 1)] * m[(2, 2)]
        - m[(1, 2)] * m[(2, 1)];
    (-tr, minors, -m.determinant())
}

proptest! {
    /// The gains place every pole of the error dynamics at e^{−ωh}: the characteristic
    /// polynomial of (I − KC)F is (z − λ)³ (and (z − λ)² for the frozen two-state one).
    #[test]
    fn gains_place_the_poles(h in 1e-3..0.3f64, omega in 0.5..20.0f64) {
        let (k3, k2) = gains(h, omega).unwrap();
        let f = Matrix3::new(1.0, h, 0.5 * h * h, 0.0, 1.0, h, 0.0, 0.0, 1.0);
        let mut ikc = Matrix3::<f64>::identity();
        for i in 0..3 {
            ikc[(i, 0)] -= k3[i];
        }
        let (c2, c1, c0) = charpoly(&(ikc * f));
        let l = (-omega * h).exp();
        prop_assert!((c2 + 3.0 * l).abs() < 1e-9);
        prop_assert!((c1 - 3.0 * l * l).abs() < 1e-9);
        prop_assert!((c0 + l * l * l).abs() < 1e-9);
        let e2 = (Matrix2::identity() - Matrix2::new(k2[0], 0.0, k2[1], 0.0))
            * Matrix2::new(1.0, h, 0.0, 1.0);
        prop_assert!((e2.trace() - 2.0 * l).abs() < 1e-9);
        prop_assert!((e2.determinant() - l * l).abs() < 1e-9);
    }

    /// A constant force on a vehicle that follows the commanded acceleration otherwise is
    /// estimated exactly (to the integration error of the test), from any start.
    #[test]
    fn converges_on_a_constant_force(
        d in proptest::array::uniform3(-2.0..2.0f64),
        p0 in proptest::array::uniform3(-1.0..1.0f64),
        omega in 2.0..8.0f64,
    ) {
        let d = Vector3::from(d);
        let mut obs = ForceObserver::new(ObserverConfig {
            bandwidth_rad_s: omega,
            ..ObserverConfig::default()
        });
        obs.set_frozen(false);
        let h = 0.01;
        // The true motion under a command that leaves the force unopposed: p = p0 + d t²/2.
        let a_cmd = Vector3::new(0.0, 0.0, 0.0);
        for k in 0..(4000.0 / omega) as usize {
            let t = k as f64 * h;
            let p = Vector3::from(p0) + d * (0.5 * t * t);
            obs.update(t, &p, &a_cmd).unwrap();
        }
        prop_assert!((obs.accel() - d).norm() < 1e-6, "{} vs {}", obs.accel(), d);
        prop_assert!(!obs.fault());
    }

    /// Garbage in (NaN, inf, time going backwards, absurd magnitudes) never makes the
    /// estimate non-finite or larger than its bound.
    #[test]
    fn bounded_under_any_input(
        inputs in proptest::collection::vec(
            (prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -1e9..1e9f64, 0.0..0.02f64],
             proptest::array::uniform3(prop_oneof![Just(f64::NAN), -1e12..1e12f64, -1.0..1.0f64]),
             proptest::array::uniform3(prop_oneof![Just(f64::NEG_INFINITY), -1e6..1e6f64])),
            1..60),
    ) {
        let cfg = ObserverConfig::default();
        let mut obs = ForceObserver::new(cfg);
        obs.set_frozen(false);
        let mut t = 0.0;
        for (dt, p, a) in inputs {
            t += dt;
            let _ = obs.update(t, &Vector3::from(p), &Vector3::from(a));
            let d = obs.accel();
            prop_assert!(d.iter().all(|x| x.is_finite()));
            prop_assert!(d.norm() <= cfg.max_accel_m_s2 * (1.0 + 1e-12));
        }
    }
}

#[test]
fn no_drift_with_a_perfect_model() {
    // The vehicle does exactly what is commanded: a manoeuvre whose acceleration changes
    // at every sample (held in between, as the observer assumes), integrated exactly. The
    // estimate stays zero to rounding.
    let mut obs = ForceObserver::new(ObserverConfig::default());
    obs.set_frozen(false);
    let h = 0.01;
    let mut p = Vector3::new(0.0, 0.0, 0.8);
    let mut v = Vector3::zeros();
    obs.update(0.0, &p, &Vector3::zeros()).unwrap();
    for k in 1..3000 {
        let t = k as f64 * h;
        let a = Vector3::new(
            (0.7 * t).sin(),
            0.3 * (2.1 * t).cos(),
            -0.2 * (1.3 * t).sin(),
        );
        p += v * h + a * (0.5 * h * h);
        v += a * h;
        obs.update(t, &p, &a).unwrap();
    }
    assert!(obs.accel().norm() < 1e-9, "{}", obs.accel());
    assert!((obs.velocity() - v).norm() < 1e-9);
}

#[test]
fn frozen_holds_the_estimate_and_reset_forgets_it() {
    let mut obs = ForceObserver::new(ObserverConfig::default());
    assert_eq!(obs.status(), ObserverStatus::Idle);
    let h = 0.01;
    let d = Vector3::new(0.0, 0.0, -0.9);
    obs.set_frozen(false);
    for k in 0..400 {
        let t = k as f64 * h;
        obs.update(t, &(d * (0.5 * t * t)), &Vector3::zeros())
            .unwrap();
    }
    assert_eq!(obs.status(), ObserverStatus::Tracking);
    let held = obs.accel();
    assert!((held - d).norm() < 1e-3);
    // On the ground the floor holds the vehicle: the samples stop moving, the estimate
    // is held.
    obs.set_frozen(true);
    let p_floor = d * (0.5 * 4.0 * 4.0);
    for k in 400..600 {
        obs.update(k as f64 * h, &p_floor, &Vector3::new(0.0, 0.0, -G))
            .unwrap();
    }
    assert_eq!(obs.status(), ObserverStatus::Frozen);
    assert_eq!(obs.accel(), held);
    obs.reset(None);
    assert_eq!(obs.accel(), Vector3::zeros());
    assert_eq!(obs.status(), ObserverStatus::Idle);
}

#[test]
fn held_below_the_liftoff_height_and_silent_when_disabled() {
    let cfg = ObserverConfig::default();
    let mut obs = ForceObserver::new(cfg);
    obs.reset(Some(0.0));
    obs.set_frozen(false);
    let h = 0.01;
    // Resting on the floor with the rotors spinning up: the floor's reaction is not a force
    // to estimate.
    for k in 0..100 {
        obs.update(
            k as f64 * h,
            &Vector3::zeros(),
            &Vector3::new(0.0, 0.0, -3.0),
        )
        .unwrap();
    }
    assert_eq!(obs.status(), ObserverStatus::Frozen);
    assert_eq!(obs.accel(), Vector3::zeros());
    // Airborne: estimating.
    let d = Vector3::new(0.2, 0.0, 0.0);
    for k in 400..900 {
        let t = (k - 400) as f64 * h;
        let p = Vector3::new(0.0, 0.0, 0.5) + d * (0.5 * t * t);
        obs.update(k as f64 * h, &p, &Vector3::zeros()).unwrap();
    }
    assert_eq!(obs.status(), ObserverStatus::Tracking);
    assert!((obs.accel() - d).norm() < 1e-3);
    let mut off = ForceObserver::new(ObserverConfig {
        enabled: false,
        ..cfg
    });
    off.set_frozen(false);
    for k in 0..300 {
        let t = k as f64 * h;
        off.update(
            t,
            &(Vector3::new(0.0, 0.0, -8.0) * (0.5 * t * t)),
            &Vector3::zeros(),
        )
        .unwrap();
    }
    assert_eq!(off.accel(), Vector3::zeros());
    assert!(!off.fault());
    assert_eq!(
        ObserverConfig {
            max_gap_s: 0.0,
            ..cfg
        }
        .invalid_field(),
        Some("max_gap_s")
    );
    assert_eq!(cfg.invalid_field(), None);
}

#[test]
fn the_accelerometers_lift_off_stops_the_take_off_ramp_and_a_false_one_lapses() {
    // A vehicle heavier than its model resting on the floor while the command asks for a
    // climb: the prediction runs above the samples and the vertical estimate ramps down.
    let cfg = ObserverConfig::default();
    let h = 0.01;
    let a_cmd = Vector3::new(0.0, 0.0, 2.0);
    let fly = |lift: Option<f64>, until: f64| {
        let mut obs = ForceObserver::new(cfg);
        obs.reset(Some(0.0));
        obs.set_frozen(false);
        let mut dz = std::vec::Vec::new();
        let mut k = 0;
        while k as f64 * h <= until + 1e-9 {
            let t = k as f64 * h;
            if lift.is_some_and(|l| (t - l).abs() < 1e-9) {
                obs.lift_seen(f64::NAN); // ignored
                obs.lift_seen(t);
                obs.lift_seen(t + 0.3); // the first report counts
            }
            obs.update(t, &Vector3::zeros(), &a_cmd).unwrap();
            dz.push((t, obs.accel().z));
            k += 1;
        }
        dz
    };
    let at = |v: &[(f64, f64)], t: f64| v.iter().find(|(s, _)| (s - t).abs() < 1e-9).unwrap().1;
    let ramp = fly(None, 1.5);
    let lifted = fly(Some(0.6), 1.5);
    // Without the report the ramp runs at its rate.
    let rate = (at(&ramp, 0.6) - at(&ramp, 1.0)) / 0.4;
    assert!(at(&ramp, 0.6) < 0.0, "the ramp runs: {}", at(&ramp, 0.6));
    assert!(
        (rate - cfg.takeoff_ramp_m_s3).abs() < 1e-9,
        "{rate} vs {}",
        cfg.takeoff_ramp_m_s3
    );
    // From the report on, it stops; identical before it.
    assert_eq!(at(&lifted, 0.59), at(&ramp, 0.59));
    let held = at(&lifted, 0.6);
    for t in [0.7, 0.9, 1.05] {
        assert_eq!(at(&lifted, t), held, "at {t} s");
    }
    // Still resting LIFT_CONFIRM_S after the report: no lift-off; the ramp resumes at its rate.
    let resumed = (at(&lifted, 1.2) - at(&lifted, 1.5)) / 0.3;
    assert!(
        (resumed - cfg.takeoff_ramp_m_s3).abs() < 1e-9,
        "{resumed} after {LIFT_CONFIRM_S} s"
    );
    // A reset forgets the report.
    let mut obs = ForceObserver::new(cfg);
    obs.reset(Some(0.0));
    obs.lift_seen(0.0);
    obs.reset(Some(0.0));
    obs.set_frozen(false);
    for k in 0..=60 {
        obs.update(k as f64 * h, &Vector3::zeros(), &a_cmd).unwrap();
    }
    assert!((obs.accel().z - at(&ramp, 0.6)).abs() < 1e-12);
}

#[test]
fn a_force_beyond_the_limit_is_a_fault_and_clamped() {
    let cfg = ObserverConfig::default();
    let mut obs = ForceObserver::new(cfg);
    obs.set_frozen(false);
    let h = 0.01;
    // A rotor failure-like loss: the vehicle falls at 0.8 G without the command.
    let d = Vector3::new(0.0, 0.0, -0.8 * G);
    for k in 0..300 {
        let t = k as f64 * h;
        obs.update(t, &(d * (0.5 * t * t)), &Vector3::zeros())
            .unwrap();
    }
    assert!(obs.fault());
    assert!((obs.accel().norm() - cfg.max_accel_m_s2).abs() < 1e-9);
    assert!(obs.counters().beyond_limit > 0);
}

#[test]
fn bad_samples_are_rejected_counted_and_ignored() {
    let mut obs = ForceObserver::new(ObserverConfig::default());
    obs.set_frozen(false);
    obs.update(0.0, &Vector3::zeros(), &Vector3::zeros())
        .unwrap();
    obs.update(0.01, &Vector3::new(0.0, 0.0, 1e-4), &Vector3::zeros())
        .unwrap();
    let before = (obs.accel(), obs.velocity());
    assert_eq!(
        obs.update(0.02, &Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::zeros()),
        Err(ObserverReject::NonFinite)
    );
    assert_eq!(
        obs.update(
            0.02,
            &Vector3::zeros(),
            &Vector3::new(0.0, f64::INFINITY, 0.0)
        ),
        Err(ObserverReject::NonFinite)
    );
    assert_eq!(
        obs.update(0.01, &Vector3::zeros(), &Vector3::zeros()),
        Err(ObserverReject::OutOfOrder)
    );
    assert_eq!((obs.accel(), obs.velocity()), before);
    let c = obs.counters();
    assert_eq!((c.non_finite, c.out_of_order), (2, 1));
    // A long gap restarts the position, without a jump in the estimate.
    obs.update(5.0, &Vector3::new(3.0, 0.0, 0.0), &Vector3::zeros())
        .unwrap();
    assert_eq!(obs.counters().restarts, 1);
    assert_eq!(obs.accel(), before.0);
}

#[test]
fn equivalent_mass_of_a_payload() {
    // 0.63 kg model carrying 0.06 kg: hover thrust 0.63 G accelerates 0.69 kg by
    // 0.63/0.69 G, i.e. d_z = G (0.63/0.69 − 1).
    let d_z = G * (0.63 / 0.69 - 1.0);
    let m = equivalent_mass(0.63, G, d_z).unwrap();
    assert!((m - 0.69).abs() < 1e-12);
    assert_eq!(equivalent_mass(0.63, G, -G), None);
}

/// A first-order rate loop with an unabsorbed angular acceleration, simulated exactly
/// between gyro samples: the estimate converges to it; with a perfect model it stays zero.
#[test]
fn the_rate_observer_finds_an_unabsorbed_torque() {
    let tau = 0.05;
    for d_true in [Vector3::new(7.0, -3.0, 0.5), Vector3::zeros()] {
        let mut obs = RateObserver::new(ObserverConfig::default(), tau, 0.0, 0.0);
        obs.set_frozen(false);
        let h = 0.005;
        let mut w = Vector3::new(0.1, 0.0, -0.2);
        let mut held = Vector3::zeros();
        for k in 0..800 {
            let t = k as f64 * h;
            // The command in force since the last sample, then a new one (the NMPC's).
            obs.update(t, &w, Some(&held)).unwrap();
            held = Vector3::new((2.0 * t).sin(), 0.3 * (t).cos(), 0.0);
            let a = (-h / tau).exp();
            w = w * a + (held + d_true * tau) * (1.0 - a);
        }
        assert!(
            (obs.accel() - d_true).norm() < 1e-6,
            "{} vs {d_true}",
            obs.accel()
        );
    }
    // Garbage is refused and counted, and the bound holds.
    let mut obs = RateObserver::new(ObserverConfig::default(), tau, 0.0, 0.0);
    obs.set_frozen(false);
    assert_eq!(
        obs.update(0.0, &Vector3::new(f64::NAN, 0.0, 0.0), None),
        Err(ObserverReject::NonFinite)
    );
    obs.update(0.0, &Vector3::zeros(), None).unwrap();
    for k in 1..200 {
        let w = Vector3::new(1e3 * k as f64, 0.0, 0.0);
        let _ = obs.update(k as f64 * 0.005, &w, Some(&Vector3::zeros()));
        assert!(obs.accel().norm() <= ObserverConfig::default().max_angular_accel_rad_s2 + 1e-9);
    }
    assert!(obs.counters().beyond_limit > 0);
}

#[test]
fn the_imu_term_is_the_filtered_difference_of_measured_and_commanded() {
    let cfg = ObserverConfig::default();
    let mut f = ImuForce::new(&cfg);
    let cmd = Vector3::new(0.0, 0.0, G);
    // A payload: the same thrust accelerates 0.69 kg instead of 0.63.
    let meas = cmd * (0.63 / 0.69);
    f.update(0.0, &cmd, &cmd).unwrap();
    for k in 1..=10 {
        f.update(k as f64 * 0.005, &meas, &cmd).unwrap();
    }
    // First order: after 0.05 s = one time constant, 1 − e⁻¹ of the step.
    let want = (meas - cmd) * (1.0 - (-1.0f64).exp());
    assert!((f.value() - want).norm() < 1e-12, "{} vs {want}", f.value());
    assert_eq!(f.update(0.01, &meas, &cmd), Err(ObserverReject::OutOfOrder));
    assert_eq!(
        f.update(1.0, &Vector3::new(f64::NAN, 0.0, 0.0), &cmd),
        Err(ObserverReject::NonFinite)
    );
    assert!((f.value() - want).norm() < 1e-12);
    let mut o = ForceObserver::new(cfg);
    o.shift(&Vector3::new(0.1, 0.0, 0.0));
    o.shift(&Vector3::new(f64::NAN, 0.0, 0.0));
    assert_eq!(o.accel(), Vector3::new(0.1, 0.0, 0.0));
}

/// Near the floor, a leg that catches it stops the roll and pitch rotation within one gyro
/// interval: that sample is an impact and leaves the torque estimate as it was, while a torque
/// step, however large, shows in two samples in a row and is estimated after one sample's
/// delay. Away from the floor no sample is an impact.
#[test]
fn an_impact_is_kept_out_of_the_angular_estimate() {
    let tau = 0.05f64;
    let h = 0.005;
    let a = (-h / tau).exp();
    let d_true = Vector3::new(0.0, 27.0, 0.0);
    let held = Vector3::new(0.0, -0.5, 0.0);
    // Converged on the torque, then a leg stops the pitch rotation and the vehicle goes on
    // from rest: the largest move of the estimate after the catch.
    let catch = |near_floor: bool| {
        let mut obs = RateObserver::new(ObserverConfig::default(), tau, 0.0, 0.0);
        obs.set_frozen(false);
        obs.set_near_floor(near_floor);
        let mut w = Vector3::zeros();
        let mut t = 0.0;
        for _ in 0..600 {
            obs.update(t, &w, Some(&held)).unwrap();
            w = w * a + (held + d_true * tau) * (1.0 - a);
            t += h;
        }
        assert!((obs.accel() - d_true).norm() < 1e-6);
        assert!(w.y > IMPACT_RAD_S, "{w}");
        w = Vector3::zeros();
        let mut worst = 0.0f64;
        for _ in 0..200 {
            obs.update(t, &w, Some(&held)).unwrap();
            worst = worst.max((obs.accel() - d_true).norm());
            w = w * a + (held + d_true * tau) * (1.0 - a);
            t += h;
        }
        (obs, w, t, worst)
    };
    // Away from the floor the same sample is a torque, and it moves the estimate.
    let (high, _, _, moved) = catch(false);
    assert_eq!(high.counters().impacts, 0);
    assert!(moved > 5.0, "{moved} rad/s²");
    let (mut obs, mut w, mut t, worst) = catch(true);
    assert_eq!(obs.counters().impacts, 1);
    assert!(
        worst < 1e-6,
        "the impact moved the estimate by {worst} rad/s²"
    );

    // A torque step far beyond one interval's reach: refused once, then tracked.
    let step = Vector3::new(150.0, 0.0, 0.0);
    for k in 0..400 {
        obs.update(t, &w, Some(&held)).unwrap();
        if k == 1 {
            assert!((obs.accel() - d_true).norm() < 1e-6, "taken at once");
        }
        w = w * a + (held + (d_true + step) * tau) * (1.0 - a);
        t += h;
    }
    assert_eq!(obs.counters().impacts, 2);
    assert_eq!(obs.counters().rejected(), 2, "impacts are refused samples");
    assert!(
        (obs.accel() - d_true - step).norm() < 1e-3,
        "{}",
        obs.accel()
    );
}

/// A PI rate loop (the low level's integrator included, as the stand-in runs it) with a
/// torque: the observer that replays the integrator finds the torque itself, not the part
/// the integrator has not absorbed yet, and without a torque the integrator's own work
/// during a manoeuvre is no disturbance.
#[test]
fn the_rate_observer_replays_the_low_level_integrator() {
    let (tau, ki, lim) = (0.05, 40.0, 2.0);
    for d_true in [Vector3::new(27.0, -5.0, 3.0), Vector3::zeros()] {
        let mut obs = RateObserver::new(ObserverConfig::default(), tau, ki, lim);
        obs.set_frozen(false);
        let h = 0.005;
        let sub = 20;
        let dt = h / sub as f64;
        let mut w = Vector3::zeros();
        let mut integral = Vector3::zeros();
        let mut held = Vector3::zeros();
        let mut worst = 0.0f64;
        for k in 0..1200 {
            let t = k as f64 * h;
            obs.update(t, &w, Some(&held)).unwrap();
            if k > 400 {
                worst = worst.max((obs.accel() - d_true).norm());
            }
            held = Vector3::new((2.0 * t).sin(), 0.5 * (3.0 * t).cos(), 0.2);
            // The plant and the low level's PI loop, finely integrated.
            for _ in 0..sub {
                let e = held - w;
                integral = (integral + e * dt).map(|x| x.clamp(-lim, lim));
                w += (e / tau + integral * ki + d_true) * dt;
            }
        }
        // The replayed integrator differs from the plant's by its coarser steps only.
        assert!(worst < 0.05 * (1.0 + d_true.norm()), "{worst} for {d_true}");
    }
}

/// A rotor at 70 % on the Table 3.2 vehicle: the wrench it leaves missing at hover gives its
/// efficiency back, the others stay at 1; a mass error shows on all six alike.
#[test]
fn a_weak_rotor_shows_as_its_efficiency() {
    use crate::model::{Structure, Vehicle};
    let v = Vehicle::table_3_2();
    let s = Structure::sctr(&v, 0.0, 0.4234).unwrap();
    let alloc = Allocator::new(&s).unwrap();
    let hover = Vector6::new(0.0, 0.0, v.mass * v.gravity, 0.0, 0.0, 0.0);
    let f = alloc.unconstrained(&hover).unwrap();
    let mut eta_true = [1.0; 6];
    eta_true[2] = 0.7;
    let produced: [f64; 6] = core::array::from_fn(|i| f[i] * eta_true[i]);
    let residual = alloc.wrench(&produced) - hover;
    let mut e = RotorEfficiency::new(&alloc, 0.5, 0.05);
    for k in 0..500 {
        e.update(k as f64 * 0.01, &hover, &residual).unwrap();
    }
    for (i, (got, want)) in e.efficiency().iter().zip(eta_true).enumerate() {
        assert!(
            (got - want).abs() < 1e-6,
            "rotor {}: {got} vs {want}",
            i + 1
        );
    }
    // 10 % more mass than the model: the same thrust falls short by the weight's tenth.
    e.reset();
    let short = Vector6::new(0.0, 0.0, -0.1 * v.mass * v.gravity, 0.0, 0.0, 0.0);
    for k in 0..500 {
        e.update(k as f64 * 0.01, &hover, &short).unwrap();
    }
    assert!(
        e.efficiency().iter().all(|x| (x - 0.9).abs() < 1e-6),
        "{:?}",
        e.efficiency()
    );
    assert_eq!(
        e.update(1.0, &hover, &Vector6::repeat(f64::NAN)),
        Err(ObserverReject::NonFinite)
    );
}
