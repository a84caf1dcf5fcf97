//! Tests of the trajectory against independent truth: the waypoints themselves, finite
//! differences, closed forms of the rest-to-rest quintic, and an analytic figure-8.

use core::f64::consts::PI;

use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

use super::*;
use crate::lie::{exp_so3, rot_y, rot_z};

mod limits;

pub(super) fn wp(t: f64, p: [f64; 3], rpy: [f64; 3]) -> Waypoint {
    Waypoint::new(t, p, rpy)
}

/// Rotation angle between two attitudes (rad).
fn angle(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    log_so3(&(a.transpose() * b)).norm()
}

/// `10s³ − 15s⁴ + 6s⁵` and its first two derivatives in `s`.
fn min_jerk(s: f64) -> [f64; 3] {
    let s2 = s * s;
    [
        s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
        30.0 * s2 * (1.0 - 2.0 * s + s2),
        60.0 * s * (1.0 - 3.0 * s + 2.0 * s2),
    ]
}

#[test]
fn refuses_bad_waypoints() {
    let a = wp(0.0, [0.0; 3], [0.0; 3]);
    let b = wp(1.0, [1.0, 0.0, 0.0], [0.0; 3]);
    type T4 = Trajectory<4>;
    assert_eq!(T4::new(&[]), Err(TrajectoryError::TooFew { given: 0 }));
    assert_eq!(T4::new(&[a]), Err(TrajectoryError::TooFew { given: 1 }));
    assert_eq!(
        T4::new(&[a, b, b, b, b]),
        Err(TrajectoryError::TooMany {
            given: 5,
            capacity: 4
        })
    );
    assert_eq!(
        T4::new(&[a, wp(0.0, [1.0; 3], [0.0; 3])]),
        Err(TrajectoryError::NonIncreasingTime { index: 1 })
    );
    assert_eq!(
        T4::new(&[a, b, wp(0.5, [1.0; 3], [0.0; 3])]),
        Err(TrajectoryError::NonIncreasingTime { index: 2 })
    );
    for t in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(
            T4::new(&[a, wp(t, [0.0; 3], [0.0; 3])]),
            Err(TrajectoryError::NonFiniteTime { index: 1 })
        );
    }
    assert_eq!(
        T4::new(&[
            wp(-f64::MAX, [0.0; 3], [0.0; 3]),
            wp(f64::MAX, [0.0; 3], [0.0; 3])
        ]),
        Err(TrajectoryError::NonIncreasingTime { index: 1 })
    );
    assert_eq!(
        T4::new(&[wp(0.0, [0.0, f64::NAN, 0.0], [0.0; 3]), b]),
        Err(TrajectoryError::NonFiniteValue { index: 0 })
    );
    assert_eq!(
        T4::new(&[a, wp(1.0, [0.0; 3], [0.0, 0.0, f64::INFINITY])]),
        Err(TrajectoryError::NonFiniteValue { index: 1 })
    );
    assert_eq!(
        T4::new(&[a, wp(1.0, [0.0; 3], [0.0, 0.0, 3.1])]),
        Err(TrajectoryError::AttitudeStepTooLarge { index: 0 })
    );
    // Yaw 3.1 reached in two steps is fine.
    assert!(T4::new(&[
        a,
        wp(1.0, [0.0; 3], [0.0, 0.0, 1.6]),
        wp(2.0, [0.0; 3], [0.0, 0.0, 3.1])
    ])
    .is_ok());
    // A spacing so tight the system overflows is refused, not a panic.
    assert_eq!(
        T4::new(&[
            a,
            wp(1e-300, [1.0; 3], [0.0; 3]),
            wp(1.0, [0.0; 3], [0.0; 3])
        ]),
        Err(TrajectoryError::Unsolvable)
    );
}

#[test]
fn two_waypoints_are_the_rest_to_rest_quintic() {
    let (t0, tf) = (1.5, 4.0);
    let p0 = Vector3::new(0.5, -1.0, 1.0);
    let p1 = Vector3::new(2.0, 1.0, 1.5);
    let yaw = 1.2;
    let tr = Trajectory::<2>::new(&[
        wp(t0, p0.into(), [0.0; 3]),
        wp(tf, p1.into(), [0.0, 0.0, yaw]),
    ])
    .unwrap();
    let h = tf - t0;
    for k in 0..=50 {
        let t = t0 + h * k as f64 / 50.0;
        let [sg, dsg, ddsg] = min_jerk((t - t0) / h);
        let s = tr.sample(t);
        let d = p1 - p0;
        assert!((s.pose.pos - (p0 + d * sg)).norm() < 1e-14, "t {t}");
        assert!((s.velocity_m_s - d * (dsg / h)).norm() < 1e-13, "t {t}");
        assert!(
            (s.accel_m_s2 - d * (ddsg / (h * h))).norm() < 1e-13,
            "t {t}"
        );
        assert!(angle(&s.pose.rot, &rot_z(yaw * sg)) < 1e-14, "t {t}");
        assert!((s.omega_rad_s - Vector3::z() * (yaw * dsg / h)).norm() < 1e-13);
        assert!((s.alpha_rad_s2 - Vector3::z() * (yaw * ddsg / (h * h))).norm() < 1e-13);
    }
}

#[test]
fn at_rest_outside_and_horizon_fills_every_stage() {
    let tr = Trajectory::<8>::new(&[
        wp(0.0, [0.0; 3], [0.0; 3]),
        wp(1.0, [1.0, 0.5, 1.0], [0.1, 0.0, 0.3]),
        wp(2.5, [2.0, 0.0, 1.0], [0.0, 0.2, 0.6]),
    ])
    .unwrap();
    for (t, k) in [
        (-1.0, 0),
        (f64::NAN, 0),
        (f64::NEG_INFINITY, 0),
        (2.5, 2),
        (9.0, 2),
        (f64::INFINITY, 2),
    ] {
        let s = tr.sample(t);
        assert_eq!(s.pose.pos, Vector3::from(tr.waypoints()[k].position_m));
        assert_eq!(s.pose.rot, rot_of_rpy(&tr.waypoints()[k].rpy_rad));
        assert_eq!(
            s.velocity_m_s + s.accel_m_s2 + s.omega_rad_s + s.alpha_rad_s2,
            Vector3::zeros()
        );
    }
    let mut out = [tr.sample(0.0); 40];
    tr.sample_horizon(-0.3, 0.075, &mut out);
    for (k, s) in out.iter().enumerate() {
        let t = -0.3 + k as f64 * 0.075;
        assert_eq!(*s, tr.sample(t));
        assert_eq!(s.t_s, t);
    }
    assert_eq!(tr.len(), 3);
    assert!(!tr.is_empty());
    assert_eq!(tr.duration_s(), 2.5);
}

/// The figure-8 `x = 0.5 sin(2πt/10)`, `y = 0.15 sin(4πt/10)`, `z = 1`, pitch
/// `0.2 sin(2πt/4)`.
fn figure8(t: f64) -> ([f64; 3], f64) {
    (
        [
            0.5 * libm::sin(2.0 * PI * t / 10.0),
            0.15 * libm::sin(4.0 * PI * t / 10.0),
            1.0,
        ],
        0.2 * libm::sin(2.0 * PI * t / 4.0),
    )
}

#[test]
fn figure8_between_waypoints_follows_the_curve() {
    let mut wps = [Waypoint::ORIGIN; 201];
    for (k, w) in wps.iter_mut().enumerate() {
        let t = 0.1 * k as f64;
        let (p, pitch) = figure8(t);
        *w = wp(t, p, [0.0, pitch, 0.0]);
    }
    let tr = Trajectory::<256>::new(&wps).unwrap();
    let (mut ep, mut er, mut ev, mut ew) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
    let mut t = 2.0 + 0.013;
    while t < 18.0 {
        let s = tr.sample(t);
        let (p, pitch) = figure8(t);
        ep = ep.max((s.pose.pos - Vector3::from(p)).norm());
        er = er.max(angle(&s.pose.rot, &rot_y(pitch)));
        let w = 2.0 * PI / 10.0;
        let v = Vector3::new(
            0.5 * w * libm::cos(w * t),
            0.3 * w * libm::cos(2.0 * w * t),
            0.0,
        );
        ev = ev.max((s.velocity_m_s - v).norm());
        let wp_ = 2.0 * PI / 4.0;
        let omega = Vector3::new(0.0, 0.2 * wp_ * libm::cos(wp_ * t), 0.0);
        ew = ew.max((s.omega_rad_s - omega).norm());
        t += 0.0371;
    }
    assert!(ep < 1e-3 && er < 1e-3, "position {ep} m, attitude {er} rad");
    // Much tighter in fact; the rates too.
    assert!(
        ep < 1e-8 && er < 1e-8 && ev < 1e-6 && ew < 1e-6,
        "{ep} {er} {ev} {ew}"
    );
}

/// Roll, pitch, yaw of a tumbling attitude (yaw winds past a half turn) and their rates.
fn tumble(t: f64) -> ([f64; 3], [f64; 3]) {
    (
        [
            0.3 * libm::sin(0.8 * t),
            0.25 * libm::cos(0.6 * t),
            0.4 * t + 0.2 * libm::sin(t),
        ],
        [
            0.24 * libm::cos(0.8 * t),
            -0.15 * libm::sin(0.6 * t),
            0.4 + 0.2 * libm::cos(t),
        ],
    )
}

#[test]
fn tumbling_attitude_follows_the_euler_kinematics() {
    let mut wps = [Waypoint::ORIGIN; 201];
    for (k, w) in wps.iter_mut().enumerate() {
        let t = 0.1 * k as f64;
        *w = wp(t, [0.0, 0.0, 1.0], tumble(t).0);
    }
    let tr = Trajectory::<256>::new(&wps).unwrap();
    let (mut er, mut ew) = (0.0_f64, 0.0_f64);
    let mut t = 3.0 + 0.007;
    while t < 17.0 {
        let ([r, p, _], [rd, pd, yd]) = tumble(t);
        let s = tr.sample(t);
        er = er.max(angle(&s.pose.rot, &rot_of_rpy(&tumble(t).0)));
        // Body rates of R_z(ψ) R_y(θ) R_x(φ).
        let (sr, cr) = libm::sincos(r);
        let (sp, cp) = libm::sincos(p);
        let w = Vector3::new(
            rd - yd * sp,
            pd * cr + yd * sr * cp,
            -pd * sr + yd * cr * cp,
        );
        ew = ew.max((s.omega_rad_s - w).norm());
        t += 0.0413;
    }
    assert!(er < 1e-8 && ew < 1e-6, "attitude {er} rad, rate {ew} rad/s");
}

pub(super) fn waypoints() -> impl Strategy<Value = ([Waypoint; 12], usize)> {
    (
        2..=12usize,
        proptest::collection::vec(
            (
                0.2..2.0f64,
                proptest::array::uniform3(-5.0..5.0f64),
                proptest::array::uniform3(-0.8..0.8f64),
            ),
            12,
        ),
        -10.0..10.0f64,
    )
        .prop_map(|(n, raw, t0)| {
            let mut out = [Waypoint::ORIGIN; 12];
            let mut t = t0;
            for (w, (dt, p, rpy)) in out.iter_mut().zip(raw) {
                *w = wp(t, p, rpy);
                t += dt;
            }
            (out, n)
        })
}

/// Samples of segment `i` strictly inside it, at the fractions `fr`.
fn inside(tr: &Trajectory<12>, i: usize, fr: f64) -> f64 {
    let w = tr.waypoints();
    w[i].t_s + fr * (w[i + 1].t_s - w[i].t_s)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn passes_through_every_waypoint((wps, n) in waypoints()) {
        let tr = Trajectory::<12>::new(&wps[..n]).unwrap();
        for w in &wps[..n] {
            let s = tr.sample(w.t_s);
            prop_assert!((s.pose.pos - Vector3::from(w.position_m)).norm() < 1e-12);
            prop_assert!(angle(&s.pose.rot, &rot_of_rpy(&w.rpy_rad)) < 1e-12);
            prop_assert!(crate::lie::is_rotation(&s.pose.rot, 1e-12));
        }
        let first = tr.sample(wps[0].t_s);
        prop_assert_eq!(first.velocity_m_s + first.accel_m_s2 + first.omega_rad_s, Vector3::zeros());
    }

    #[test]
    fn rates_are_finite_differences((wps, n) in waypoints(), i in 0..11usize, fr in 0.0..1.0f64) {
        let tr = Trajectory::<12>::new(&wps[..n]).unwrap();
        let i = i % (n - 1);
        let t = inside(&tr, i, fr);
        let d = 1e-5;
        let (m, s, p) = (tr.sample(t - d), tr.sample(t), tr.sample(t + d));
        let scale = 1.0 + s.velocity_m_s.norm() + s.accel_m_s2.norm();
        let v_fd = (p.pose.pos - m.pose.pos) / (2.0 * d);
        let a_fd = (p.velocity_m_s - m.velocity_m_s) / (2.0 * d);
        prop_assert!((v_fd - s.velocity_m_s).norm() < 1e-6 * scale, "{} {}", v_fd, s.velocity_m_s);
        prop_assert!((a_fd - s.accel_m_s2).norm() < 1e-6 * scale, "{} {}", a_fd, s.accel_m_s2);
        let wscale = 1.0 + s.omega_rad_s.norm() + s.alpha_rad_s2.norm();
        let w_fd = log_so3(&(m.pose.rot.transpose() * p.pose.rot)) / (2.0 * d);
        let al_fd = (p.omega_rad_s - m.omega_rad_s) / (2.0 * d);
        prop_assert!((w_fd - s.omega_rad_s).norm() < 1e-6 * wscale, "{} {}", w_fd, s.omega_rad_s);
        prop_assert!((al_fd - s.alpha_rad_s2).norm() < 1e-6 * wscale, "{} {}", al_fd, s.alpha_rad_s2);
        // The one-sided form log(Rᵀ(t) R(t+h))/h agrees to first order.
        let w_fwd = log_so3(&(s.pose.rot.transpose() * p.pose.rot)) / d;
        prop_assert!((w_fwd - s.omega_rad_s).norm() < 1e-4 * wscale);
    }

    #[test]
    fn continuous_across_knots((wps, n) in waypoints()) {
        let tr = Trajectory::<12>::new(&wps[..n]).unwrap();
        for i in 1..n - 1 {
            let l = tr.eval(i - 1, tr.seg_len(i - 1));
            let r = tr.eval(i, 0.0);
            let sc = 1e-9 * (1.0 + r.accel_m_s2.norm() + r.velocity_m_s.norm());
            prop_assert!((l.pose.pos - r.pose.pos).norm() < sc);
            prop_assert!((l.velocity_m_s - r.velocity_m_s).norm() < sc);
            prop_assert!((l.accel_m_s2 - r.accel_m_s2).norm() < sc, "{} {}", l.accel_m_s2, r.accel_m_s2);
            let sw = 1e-9 * (1.0 + r.alpha_rad_s2.norm() + r.omega_rad_s.norm());
            prop_assert!(angle(&l.pose.rot, &r.pose.rot) < 1e-12);
            prop_assert!((l.omega_rad_s - r.omega_rad_s).norm() < sw);
            prop_assert!((l.alpha_rad_s2 - r.alpha_rad_s2).norm() < sw, "{} {}", l.alpha_rad_s2, r.alpha_rad_s2);
            // Position is C⁴: jerk and snap agree on both sides. Acceleration is a cubic on
            // each segment, so the one-sided four-point differences are exact (up to rounding).
            let d = 0.01;
            let hl = tr.seg_len(i - 1);
            let al = |k: f64| tr.eval(i - 1, hl - k * d).accel_m_s2;
            let ar = |k: f64| tr.eval(i, k * d).accel_m_s2;
            let jl = (al(0.0) * 11.0 - al(1.0) * 18.0 + al(2.0) * 9.0 - al(3.0) * 2.0) / (6.0 * d);
            let jr = (ar(0.0) * -11.0 + ar(1.0) * 18.0 - ar(2.0) * 9.0 + ar(3.0) * 2.0) / (6.0 * d);
            let sl = (al(0.0) * 2.0 - al(1.0) * 5.0 + al(2.0) * 4.0 - al(3.0)) / (d * d);
            let sr = (ar(0.0) * 2.0 - ar(1.0) * 5.0 + ar(2.0) * 4.0 - ar(3.0)) / (d * d);
            let amax = (0..4).map(|k| al(k as f64).norm().max(ar(k as f64).norm())).fold(0.0, f64::max);
            let tj = 1e-7 * (1.0 + jl.norm()) + 1e-12 * amax / d;
            let ts = 1e-7 * (1.0 + sl.norm()) + 1e-12 * amax / (d * d);
            prop_assert!((jl - jr).norm() < tj, "jerk {} {}", jl, jr);
            prop_assert!((sl - sr).norm() < ts, "snap {} {}", sl, sr);
        }
    }

    #[test]
    fn time_stretch_scales_the_rates((wps, n) in waypoints(), k in 1.0..4.0f64, fr in 0.0..1.0f64) {
        let tr = Trajectory::<12>::new(&wps[..n]).unwrap();
        let t0 = wps[0].t_s;
        let mut st = wps;
        for w in st.iter_mut() {
            w.t_s = t0 + k * (w.t_s - t0);
        }
        let sc = Trajectory::<12>::new(&st[..n]).unwrap();
        let t = t0 + fr * tr.duration_s();
        let (a, b) = (tr.sample(t), sc.sample(t0 + k * (t - t0)));
        let tol = |x: &Vector3<f64>| 1e-9 * (1.0 + x.norm());
        prop_assert!((a.pose.pos - b.pose.pos).norm() < tol(&a.pose.pos));
        prop_assert!(angle(&a.pose.rot, &b.pose.rot) < 1e-9);
        prop_assert!((a.velocity_m_s / k - b.velocity_m_s).norm() < tol(&a.velocity_m_s));
        prop_assert!((a.accel_m_s2 / (k * k) - b.accel_m_s2).norm() < tol(&a.accel_m_s2));
        prop_assert!((a.omega_rad_s / k - b.omega_rad_s).norm() < tol(&a.omega_rad_s));
        prop_assert!((a.alpha_rad_s2 / (k * k) - b.alpha_rad_s2).norm() < tol(&a.alpha_rad_s2));
    }

    #[test]
    fn large_attitude_steps_stay_smooth(
        steps in proptest::collection::vec(
            (proptest::array::uniform3(-1.0..1.0f64), 0.5..2.9f64, 0.3..1.5f64),
            5,
        ),
        fr in 0.05..0.95f64,
    ) {
        // Attitudes a large turn apart about changing axes, given as roll, pitch, yaw.
        let mut wps = [Waypoint::ORIGIN; 6];
        let mut r = Matrix3::identity();
        let mut t = 0.0;
        for (w, (ax, th, dt)) in wps[1..].iter_mut().zip(&steps) {
            let ax = Vector3::from(*ax);
            prop_assume!(ax.norm() > 0.1);
            r *= exp_so3(&(ax.normalize() * *th));
            t += dt;
            let (ro, pi, ya) = nalgebra::Rotation3::from_matrix_unchecked(r).euler_angles();
            *w = wp(t, [0.0; 3], [ro, pi, ya]);
        }
        let tr = Trajectory::<6>::new(&wps).unwrap();
        for w in &wps {
            prop_assert!(angle(&tr.sample(w.t_s).pose.rot, &rot_of_rpy(&w.rpy_rad)) < 1e-12);
        }
        for i in 0..5 {
            if i > 0 {
                let (l, r) = (tr.eval(i - 1, tr.seg_len(i - 1)), tr.eval(i, 0.0));
                let sw = 1e-9 * (1.0 + r.alpha_rad_s2.norm() + r.omega_rad_s.norm());
                prop_assert!(angle(&l.pose.rot, &r.pose.rot) < 1e-12);
                prop_assert!((l.omega_rad_s - r.omega_rad_s).norm() < sw);
                prop_assert!((l.alpha_rad_s2 - r.alpha_rad_s2).norm() < sw);
            }
            let t = wps[i].t_s + fr * (wps[i + 1].t_s - wps[i].t_s);
            let d = 1e-5;
            let (m, s, p) = (tr.sample(t - d), tr.sample(t), tr.sample(t + d));
            let sc = 1.0 + s.omega_rad_s.norm() + s.alpha_rad_s2.norm();
            let w_fd = log_so3(&(m.pose.rot.transpose() * p.pose.rot)) / (2.0 * d);
            prop_assert!((w_fd - s.omega_rad_s).norm() < 1e-6 * sc);
            let al_fd = (p.omega_rad_s - m.omega_rad_s) / (2.0 * d);
            prop_assert!((al_fd - s.alpha_rad_s2).norm() < 1e-6 * sc);
        }
    }
}
