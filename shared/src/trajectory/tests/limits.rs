//! Tests of the limit check and the time stretch: closed forms of the rest-to-rest quintic and
//! dense sampling.

use proptest::prelude::*;

use super::super::*;
use super::{waypoints, wp};

/// Rest to rest along z over `h` s with a peak acceleration of `peak` m/s²: the quintic's peak
/// is `(10/√3) d/h²` at `s = (3 ∓ √3)/6`.
fn vertical_step(h: f64, peak: f64) -> Trajectory<2> {
    let d = peak * h * h * libm::sqrt(3.0) / 10.0;
    Trajectory::new(&[
        wp(0.0, [0.0, 0.0, 1.0], [0.0; 3]),
        wp(h, [0.0, 0.0, 1.0 + d], [0.0; 3]),
    ])
    .unwrap()
}

#[test]
fn check_names_time_axis_value_and_limit() {
    let h = 2.0;
    let tr = vertical_step(h, 3.0);
    let limits = Limits {
        max_speed_m_s: 5.0,
        max_accel_m_s2: 2.0,
        max_rate_rad_s: 1.0,
        max_angular_accel_rad_s2: 1.0,
    };
    let Err(LimitError::Exceeded(v)) = tr.check(&limits) else {
        panic!("not refused");
    };
    assert_eq!(
        (v.quantity, v.axis, v.limit),
        (Quantity::Acceleration, Axis::Z, 2.0)
    );
    assert!((v.value.abs() - 3.0).abs() < 1e-9, "{v:?}");
    let s1 = (3.0 - libm::sqrt(3.0)) / 6.0;
    let near = |t: f64| (t - h * s1).abs() < 1e-5 || (t - h * (1.0 - s1)).abs() < 1e-5;
    assert!(near(v.t_s), "{v:?}");
    assert!(v.value.signum() == if v.t_s < 1.0 { 1.0 } else { -1.0 });
    // The message names them too.
    let mut buf = [0u8; 128];
    let mut w = Buf(&mut buf, 0);
    core::fmt::write(&mut w, format_args!("{v}")).unwrap();
    let msg = core::str::from_utf8(&w.0[..w.1]).unwrap();
    assert!(
        msg.starts_with("acceleration z reaches ") && msg.contains("limit 2 m/s²"),
        "{msg}"
    );
    assert!(tr.check(&Limits::NONE).is_ok());
    assert!(tr
        .check(&Limits {
            max_accel_m_s2: 3.0 + 1e-6,
            ..limits
        })
        .is_ok());
}

/// A fixed buffer for formatting without `alloc`.
struct Buf<'a>(&'a mut [u8], usize);

impl core::fmt::Write for Buf<'_> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let b = s.as_bytes();
        let end = self.1 + b.len();
        if end > self.0.len() {
            return Err(core::fmt::Error);
        }
        self.0[self.1..end].copy_from_slice(b);
        self.1 = end;
        Ok(())
    }
}

#[test]
fn time_scaling_meets_the_closed_form() {
    let h = 2.0;
    let tr = vertical_step(h, 3.0);
    let limits = Limits {
        max_accel_m_s2: 2.0,
        ..Limits::NONE
    };
    let (scaled, k) = tr.time_scaled(&limits).unwrap();
    assert!((k - libm::sqrt(1.5)).abs() < 1e-8, "k {k}");
    assert!(scaled.check(&limits).is_ok());
    assert!((scaled.duration_s() - k * h).abs() < 1e-12);
    // Already feasible: unchanged.
    let (same, k1) = tr.time_scaled(&Limits::NONE).unwrap();
    assert_eq!((same, k1), (tr.clone(), 1.0));
    // Velocity-limited: the quintic's peak speed is (15/8) d/h; half of it doubles the time.
    let d = tr.waypoints()[1].position_m[2] - 1.0;
    let vpk = 15.0 / 8.0 * d / h;
    let (_, k) = tr
        .time_scaled(&Limits {
            max_speed_m_s: vpk / 2.0,
            ..Limits::NONE
        })
        .unwrap();
    assert!((k - 2.0).abs() < 1e-8, "k {k}");
    // Rate-limited: yaw 1 rad in 1 s peaks at 15/8 rad/s.
    let yaw = Trajectory::<2>::new(&[
        wp(0.0, [0.0; 3], [0.0; 3]),
        wp(1.0, [0.0; 3], [0.0, 0.0, 1.0]),
    ])
    .unwrap();
    let (_, k) = yaw
        .time_scaled(&Limits {
            max_rate_rad_s: 15.0 / 8.0 / 3.0,
            ..Limits::NONE
        })
        .unwrap();
    assert!((k - 3.0).abs() < 1e-8, "k {k}");
    let (_, k) = yaw
        .time_scaled(&Limits {
            max_angular_accel_rad_s2: 10.0 / libm::sqrt(3.0) / 4.0,
            ..Limits::NONE
        })
        .unwrap();
    assert!((k - 2.0).abs() < 1e-8, "k {k}");
}

#[test]
fn bad_or_unreachable_limits_are_errors() {
    let tr = vertical_step(1.0, 1.0);
    let nan = Limits {
        max_rate_rad_s: f64::NAN,
        ..Limits::NONE
    };
    assert_eq!(
        tr.check(&nan),
        Err(LimitError::InvalidLimit(Quantity::Rate))
    );
    assert_eq!(
        tr.time_scaled(&nan).unwrap_err(),
        LimitError::InvalidLimit(Quantity::Rate)
    );
    let neg = Limits {
        max_speed_m_s: -1.0,
        ..Limits::NONE
    };
    assert_eq!(
        tr.check(&neg),
        Err(LimitError::InvalidLimit(Quantity::Velocity))
    );
    let zero = Limits {
        max_accel_m_s2: 0.0,
        ..Limits::NONE
    };
    assert!(matches!(tr.check(&zero), Err(LimitError::Exceeded(_))));
    assert_eq!(
        tr.time_scaled(&zero).unwrap_err(),
        LimitError::Unreachable(Quantity::Acceleration)
    );
    // Zero limits on quantities that stay zero are met: the step has no rotation.
    let still = Limits {
        max_rate_rad_s: 0.0,
        max_angular_accel_rad_s2: 0.0,
        ..Limits::NONE
    };
    assert!(tr.check(&still).is_ok());
    assert_eq!(tr.time_scaled(&still).unwrap().1, 1.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn check_agrees_with_dense_sampling((wps, n) in waypoints(), frac in 0.3..0.95f64) {
        let tr = Trajectory::<12>::new(&wps[..n]).unwrap();
        // Dense peaks of each quantity's components.
        let mut pk = [0.0_f64; 4];
        let steps = 20_000;
        for j in 0..=steps {
            let s = tr.sample(tr.start_s() + tr.duration_s() * j as f64 / steps as f64);
            pk[0] = pk[0].max(s.velocity_m_s.amax());
            pk[1] = pk[1].max(s.accel_m_s2.amax());
            pk[2] = pk[2].max(s.omega_rad_s.amax());
            pk[3] = pk[3].max(s.alpha_rad_s2.amax());
        }
        // The refined peak is at least the dense one, and barely more.
        let below = Limits { max_speed_m_s: pk[0] * frac, ..Limits::NONE };
        let Err(LimitError::Exceeded(v)) = tr.check(&below) else {
            return Err(TestCaseError::fail("not refused"));
        };
        prop_assert_eq!(v.quantity, Quantity::Velocity);
        prop_assert!(v.value.abs() >= pk[0] * (1.0 - 1e-9) && v.value.abs() < pk[0] * (1.0 + 1e-4));
        let s = tr.sample(v.t_s);
        prop_assert!((s.velocity_m_s[v.axis as usize] - v.value).abs() < 1e-9 * (1.0 + pk[0]));
        let lim = Limits {
            max_speed_m_s: pk[0] * frac,
            max_accel_m_s2: pk[1] * frac,
            max_rate_rad_s: pk[2] * frac + 1e-12,
            max_angular_accel_rad_s2: pk[3] * frac + 1e-12,
        };
        let (sc, k) = tr.time_scaled(&lim).unwrap();
        prop_assert!(k > 1.0 && k < (1.0 + 1e-4) / frac);
        prop_assert!(sc.check(&lim).is_ok());
        prop_assert!((sc.duration_s() - k * tr.duration_s()).abs() < 1e-9 * sc.duration_s());
    }
}
