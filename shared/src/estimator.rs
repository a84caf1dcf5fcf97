//! State estimation for the flight loop (sections 3.4.1 and 3.4.2).
//!
//! Pose comes from motion capture (about 100 Hz, with a transport latency of about 0.15 s in
//! the reference experiment). The body twist is the geometric backward difference of two
//! consecutive poses, `V = log(g_{k-1}⁻¹ g_k)∨ / Δt`, smoothed by a first-order low-pass. The
//! angular part is replaced by the low-level controller's gyro rates when they are fresh, since
//! those arrive without the mocap latency. The estimate handed to the controller is predicted
//! forward over the latency and the sample's age with the constant-twist model
//! `g(t) = g_k · exp(V̂ (t − t_k))`.
//!
//! Frames: world z-up (x north, y west, z up), body at the centre of mass; twists are body
//! twists `[v; ω]` in m/s and rad/s. Times are seconds on the companion's monotonic clock.
//! Conversions from MAVLink's NED/FRD happen before this module.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3, Vector6};

use crate::lie::se3::Se3;

/// The mocap timeout of the reference experiment, s: a pose this old is lost, to the estimator
/// (a stale estimate) and to the failsafe (mocap lost) alike.
pub const MOCAP_TIMEOUT_S: f64 = 0.2;

/// Tuning and sanity limits of the [`Estimator`]; the `[estimator]` table of the firmware's
/// configuration file. Field names carry their units.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "config",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema),
    serde(deny_unknown_fields, default)
)]
pub struct EstimatorConfig {
    /// Rate of the estimation period (and of the fallback controller), Hz.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub rate_hz: f64,
    /// Time constant of the twist low-pass, s (0 disables smoothing).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::non_negative))]
    pub twist_time_constant_s: f64,
    /// Transport latency of the mocap stream to predict over, s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::non_negative))]
    pub mocap_latency_s: f64,
    /// Pose samples older than this (measured from reception) make the estimate stale, s. Not
    /// a key of the file: the firmware sets it to the failsafe's `mocap_timeout_s`, one
    /// setting for both.
    #[cfg_attr(feature = "config", serde(skip))]
    pub mocap_timeout_s: f64,
    /// Gyro rates older than this are not used, s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub rates_timeout_s: f64,
    /// Gap between mocap samples beyond which the backward difference restarts, s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_sample_gap_s: f64,
    /// Tolerance on `|‖q‖ − 1|` for an incoming quaternion.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub quat_norm_tol: f64,
    /// Samples farther than this from the origin are rejected as absurd, m.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_position_m: f64,
    /// Differenced speeds above this are rejected as absurd (a jump in the pose), m/s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_speed_m_s: f64,
    /// Angular rates above this are rejected as absurd, rad/s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_rate_rad_s: f64,
    /// Predict over the latency by replaying the gyro rates and commanded forces since the
    /// capture (the firmware's predictor); false: the constant-twist extrapolation above.
    pub replay_prediction: bool,
}

impl Default for EstimatorConfig {
    /// The reference experiment: 100 Hz, 0.15 s latency, 0.2 s mocap timeout.
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            twist_time_constant_s: 0.03,
            mocap_latency_s: 0.15,
            mocap_timeout_s: MOCAP_TIMEOUT_S,
            rates_timeout_s: 0.05,
            max_sample_gap_s: 0.1,
            quat_norm_tol: 1e-2,
            max_position_m: 1e3,
            max_speed_m_s: 30.0,
            max_rate_rad_s: 35.0,
            replay_prediction: true,
        }
    }
}

/// Why an input sample was rejected. Rejected samples leave the estimator unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejected {
    /// A value was NaN or infinite.
    NonFinite,
    /// The quaternion's norm is not 1 within tolerance.
    NonUnitQuaternion,
    /// The time stamp did not increase.
    OutOfOrder,
    /// A position, speed or rate beyond the configured sanity limits.
    Absurd,
}

/// Why no estimate can be given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EstimateError {
    /// No pose has been received yet.
    NoPose,
    /// The newest pose is older than the timeout (age in s).
    Stale { age_s: f64 },
}

/// Counters of rejected inputs, for telemetry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounters {
    pub non_finite: u32,
    pub non_unit_quaternion: u32,
    pub out_of_order: u32,
    pub absurd: u32,
}

impl RejectCounters {
    fn count(&mut self, r: Rejected) {
        let c = match r {
            Rejected::NonFinite => &mut self.non_finite,
            Rejected::NonUnitQuaternion => &mut self.non_unit_quaternion,
            Rejected::OutOfOrder => &mut self.out_of_order,
            Rejected::Absurd => &mut self.absurd,
        };
        *c = c.saturating_add(1);
    }

    /// Total number of rejected samples.
    pub fn total(&self) -> u32 {
        self.non_finite
            .saturating_add(self.non_unit_quaternion)
            .saturating_add(self.out_of_order)
            .saturating_add(self.absurd)
    }
}

/// A state estimate at a requested time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Predicted world pose of the body.
    pub pose: Se3,
    /// Body twist `[v; ω]`, m/s and rad/s.
    pub twist: Vector6<f64>,
    /// Age of the newest pose sample at the requested time (from reception), s.
    pub mocap_age_s: f64,
    /// Whether ω came from fresh gyro rates (otherwise from the differenced mocap).
    pub rates_fresh: bool,
    /// Whether the twist is based on at least two consecutive samples.
    pub twist_valid: bool,
}

/// Mocap-plus-gyro estimator. Plain data, no heap; feed it with [`Estimator::on_mocap`] and
/// [`Estimator::on_rates`], read it with [`Estimator::estimate`].
#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    last: Option<(f64, Se3)>,
    twist: Vector6<f64>,
    twist_valid: bool,
    rates: Option<(f64, Vector3<f64>)>,
    rejected: RejectCounters,
}

impl Estimator {
    pub fn new(cfg: EstimatorConfig) -> Self {
        Self {
            cfg,
            last: None,
            twist: Vector6::zeros(),
            twist_valid: false,
            rates: None,
            rejected: RejectCounters::default(),
        }
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.cfg
    }

    /// New settings from the next sample on; the samples held so far are kept.
    pub fn set_config(&mut self, cfg: EstimatorConfig) {
        self.cfg = cfg;
    }

    /// Counters of every sample rejected so far.
    pub fn rejected(&self) -> RejectCounters {
        self.rejected
    }

    /// Forgets all samples (e.g. after a long loss of the mocap stream).
    pub fn reset(&mut self) {
        self.last = None;
        self.twist = Vector6::zeros();
        self.twist_valid = false;
        self.rates = None;
    }

    /// A mocap sample received at `t_rx_s`: attitude quaternion `q = (w, x, y, z)` of the body
    /// in the world frame (z-up, body-to-world) and position `p` in m.
    pub fn on_mocap(&mut self, t_rx_s: f64, q: [f64; 4], p: [f64; 3]) -> Result<(), Rejected> {
        let r = self.check_mocap(t_rx_s, q, p);
        if let Err(e) = r {
            self.rejected.count(e);
        }
        r
    }

    fn check_mocap(&mut self, t: f64, q: [f64; 4], p: [f64; 3]) -> Result<(), Rejected> {
        if !t.is_finite() || q.iter().chain(p.iter()).any(|x| !x.is_finite()) {
            return Err(Rejected::NonFinite);
        }
        let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
        if libm::fabs(quat.norm() - 1.0) > self.cfg.quat_norm_tol {
            return Err(Rejected::NonUnitQuaternion);
        }
        let pos = Vector3::new(p[0], p[1], p[2]);
        if pos.norm() > self.cfg.max_position_m {
            return Err(Rejected::Absurd);
        }
        let rot: Matrix3<f64> = UnitQuaternion::from_quaternion(quat)
            .to_rotation_matrix()
            .into_inner();
        let g = Se3::new(rot, pos);
        match self.last {
            Some((t0, _)) if t <= t0 => return Err(Rejected::OutOfOrder),
            Some((t0, g0)) if t - t0 <= self.cfg.max_sample_gap_s => {
                let dt = t - t0;
                let raw = g0.inverse().compose(&g).log() / dt;
                if raw.fixed_rows::<3>(0).norm() > self.cfg.max_speed_m_s
                    || raw.fixed_rows::<3>(3).norm() > self.cfg.max_rate_rad_s
                {
                    return Err(Rejected::Absurd);
                }
                let a = if self.twist_valid {
                    dt / (self.cfg.twist_time_constant_s + dt)
                } else {
                    1.0
                };
                self.twist += (raw - self.twist) * a;
                self.twist_valid = true;
            }
            _ => {
                // First sample or a gap: the difference would span unknown motion.
                self.twist = Vector6::zeros();
                self.twist_valid = false;
            }
        }
        self.last = Some((t, g));
        Ok(())
    }

    /// Gyro rates `ω` (body frame, rad/s) from the low-level controller, received at `t_rx_s`.
    pub fn on_rates(&mut self, t_rx_s: f64, omega: [f64; 3]) -> Result<(), Rejected> {
        let w = Vector3::new(omega[0], omega[1], omega[2]);
        let r = if !t_rx_s.is_finite() || !w.iter().all(|x| x.is_finite()) {
            Err(Rejected::NonFinite)
        } else if w.norm() > self.cfg.max_rate_rad_s {
            Err(Rejected::Absurd)
        } else if matches!(self.rates, Some((t0, _)) if t_rx_s < t0) {
            Err(Rejected::OutOfOrder)
        } else {
            self.rates = Some((t_rx_s, w));
            Ok(())
        };
        if let Err(e) = r {
            self.rejected.count(e);
        }
        r
    }

    /// Age of the newest pose at `now_s`, if any pose was received.
    pub fn mocap_age(&self, now_s: f64) -> Option<f64> {
        self.last.map(|(t, _)| now_s - t)
    }

    /// The estimate at `now_s`: the newest pose predicted forward over the mocap latency plus
    /// its age, with ω from fresh gyro rates when available.
    pub fn estimate(&self, now_s: f64) -> Result<Estimate, EstimateError> {
        let (t, g) = self.last.ok_or(EstimateError::NoPose)?;
        let age = now_s - t;
        if age.is_nan() || age > self.cfg.mocap_timeout_s {
            return Err(EstimateError::Stale { age_s: age });
        }
        let mut twist = self.twist;
        let rates_fresh = match self.rates {
            Some((tr, w)) if now_s - tr <= self.cfg.rates_timeout_s => {
                twist.fixed_rows_mut::<3>(3).copy_from(&w);
                true
            }
            _ => false,
        };
        let horizon = self.cfg.mocap_latency_s + age.max(0.0);
        let pose = g.compose(&Se3::exp(&(twist * horizon)));
        Ok(Estimate {
            pose,
            twist,
            mocap_age_s: age,
            rates_fresh,
            twist_valid: self.twist_valid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::so3::exp_so3;
    use proptest::prelude::*;

    fn quat_of(r: &Matrix3<f64>) -> [f64; 4] {
        let q = UnitQuaternion::from_matrix(r);
        [q.w, q.i, q.j, q.k]
    }

    fn sample(g: &Se3) -> ([f64; 4], [f64; 3]) {
        (quat_of(&g.rot), [g.pos.x, g.pos.y, g.pos.z])
    }

    fn cfg_no_filter() -> EstimatorConfig {
        EstimatorConfig {
            twist_time_constant_s: 0.0,
            mocap_latency_s: 0.0,
            ..EstimatorConfig::default()
        }
    }

    proptest! {
        /// For motion with a constant body twist, the backward difference recovers the twist
        /// exactly and the prediction reproduces the exact pose at a later time.
        #[test]
        fn constant_twist_is_recovered_and_predicted(
            v in proptest::array::uniform6(-2.0..2.0f64),
            latency in 0.0..0.2f64,
        ) {
            let twist = Vector6::from_row_slice(&v);
            let cfg = EstimatorConfig { mocap_latency_s: latency, ..EstimatorConfig::default() };
            let mut est = Estimator::new(cfg);
            let g0 = Se3::new(exp_so3(&Vector3::new(0.3, -0.2, 0.1)), Vector3::new(1.0, 2.0, 0.5));
            let dt = 0.01;
            let truth = |t: f64| g0.compose(&Se3::exp(&(twist * t)));
            for k in 0..20 {
                let (q, p) = sample(&truth(k as f64 * dt));
                est.on_mocap(k as f64 * dt + latency, q, p).unwrap();
            }
            let now = 19.0 * dt + latency + 0.004;
            let e = est.estimate(now).unwrap();
            prop_assert!((e.twist - twist).norm() < 1e-6 * (1.0 + twist.norm()));
            // The latency-compensated estimate is the true pose at the current time.
            let current = truth(now);
            let err = (e.pose.pos - current.pos).norm() + (e.pose.rot - current.rot).norm();
            prop_assert!(err < 1e-6, "prediction error {err}");
        }
    }

    #[test]
    fn low_pass_smooths_a_step_in_speed() {
        let mut est = Estimator::new(EstimatorConfig {
            twist_time_constant_s: 0.05,
            mocap_latency_s: 0.0,
            ..EstimatorConfig::default()
        });
        let dt = 0.01;
        // At rest for 5 samples, then moving at 1 m/s along x.
        let mut x = 0.0;
        for k in 0..30 {
            if k >= 5 {
                x += dt;
            }
            est.on_mocap(k as f64 * dt, [1.0, 0.0, 0.0, 0.0], [x, 0.0, 0.0])
                .unwrap();
            if k == 5 {
                // First moving difference: a = dt / (τ + dt) = 1/6 of the step.
                let v = est.estimate(k as f64 * dt).unwrap().twist[0];
                assert!((v - 1.0 / 6.0).abs() < 1e-9, "{v}");
            }
        }
        // After 25 moving samples, v = 1 − (5/6)^25.
        let v = est.estimate(0.29).unwrap().twist[0];
        let want = 1.0 - libm::pow(5.0 / 6.0, 25.0);
        assert!((v - want).abs() < 1e-9, "{v} vs {want}");
    }

    #[test]
    fn fresh_gyro_rates_replace_the_differenced_rates() {
        let mut est = Estimator::new(cfg_no_filter());
        est.on_mocap(0.0, [1.0, 0.0, 0.0, 0.0], [0.0; 3]).unwrap();
        est.on_mocap(0.01, [1.0, 0.0, 0.0, 0.0], [0.0; 3]).unwrap();
        est.on_rates(0.01, [0.1, -0.2, 0.3]).unwrap();
        let e = est.estimate(0.02).unwrap();
        assert!(e.rates_fresh);
        assert_eq!(
            e.twist.fixed_rows::<3>(3).into_owned(),
            Vector3::new(0.1, -0.2, 0.3)
        );
        // 0.07 s later the rates are stale (timeout 0.05 s) and ω falls back to mocap (zero).
        let e = est.estimate(0.08).unwrap();
        assert!(!e.rates_fresh);
        assert_eq!(e.twist.fixed_rows::<3>(3).norm(), 0.0);
    }

    #[test]
    fn stale_and_missing_pose_are_errors() {
        let mut est = Estimator::new(EstimatorConfig::default());
        assert_eq!(est.estimate(0.0), Err(EstimateError::NoPose));
        est.on_mocap(1.0, [1.0, 0.0, 0.0, 0.0], [0.0; 3]).unwrap();
        assert!(est.estimate(1.2).is_ok());
        match est.estimate(1.2001) {
            Err(EstimateError::Stale { age_s }) => assert!((age_s - 0.2001).abs() < 1e-12),
            other => panic!("{other:?}"),
        }
        // NaN time is never "fresh".
        assert!(est.estimate(f64::NAN).is_err());
    }

    #[test]
    fn bad_samples_are_rejected_counted_and_ignored() {
        let mut est = Estimator::new(cfg_no_filter());
        est.on_mocap(0.0, [1.0, 0.0, 0.0, 0.0], [1.0, 2.0, 3.0])
            .unwrap();
        let before = est.estimate(0.0).unwrap();
        assert_eq!(
            est.on_mocap(0.01, [f64::NAN, 0.0, 0.0, 0.0], [0.0; 3]),
            Err(Rejected::NonFinite)
        );
        assert_eq!(
            est.on_mocap(0.01, [0.9, 0.0, 0.0, 0.0], [0.0; 3]),
            Err(Rejected::NonUnitQuaternion)
        );
        assert_eq!(
            est.on_mocap(0.0, [1.0, 0.0, 0.0, 0.0], [0.0; 3]),
            Err(Rejected::OutOfOrder)
        );
        // A 1 m jump in 10 ms is 100 m/s: absurd.
        assert_eq!(
            est.on_mocap(0.01, [1.0, 0.0, 0.0, 0.0], [2.0, 2.0, 3.0]),
            Err(Rejected::Absurd)
        );
        assert_eq!(
            est.on_mocap(0.01, [1.0, 0.0, 0.0, 0.0], [1e6, 0.0, 0.0]),
            Err(Rejected::Absurd)
        );
        assert_eq!(
            est.on_rates(0.01, [f64::INFINITY, 0.0, 0.0]),
            Err(Rejected::NonFinite)
        );
        assert_eq!(est.on_rates(0.01, [100.0, 0.0, 0.0]), Err(Rejected::Absurd));
        let c = est.rejected();
        assert_eq!(
            (
                c.non_finite,
                c.non_unit_quaternion,
                c.out_of_order,
                c.absurd
            ),
            (2, 1, 1, 3)
        );
        assert_eq!(c.total(), 7);
        assert_eq!(est.estimate(0.0).unwrap(), before);
    }

    #[test]
    fn a_gap_restarts_the_difference() {
        let mut est = Estimator::new(cfg_no_filter());
        est.on_mocap(0.0, [1.0, 0.0, 0.0, 0.0], [0.0; 3]).unwrap();
        est.on_mocap(0.01, [1.0, 0.0, 0.0, 0.0], [0.01, 0.0, 0.0])
            .unwrap();
        assert!(est.estimate(0.01).unwrap().twist_valid);
        // 0.5 s gap (> max_sample_gap_s): the 1 m/s difference over the gap is not trusted.
        est.on_mocap(0.51, [1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0])
            .unwrap();
        let e = est.estimate(0.51).unwrap();
        assert!(!e.twist_valid);
        assert_eq!(e.twist.norm(), 0.0);
    }
}
