//! Validation: every value checked, the error naming the first bad field by its path in the
//! file (`controller.period_s`, `px4.attitude_gain_per_s[1]`, `reference.schedule[2].at_s`).
//! Each path is written once, as the field it reads ([`field!`]), so that a renamed field
//! cannot leave a stale name in a message.

use super::{ConfigError, FirmwareConfig, SUPPORTED_HORIZONS};

/// A field of the configuration and its path in the file, named once:
/// `field!(self, controller.period_s)` is `(&self.controller.period_s, "controller.period_s")`.
macro_rules! field {
    ($cfg:expr, $($path:tt)+) => {
        (&$cfg.$($path)+, stringify!($($path)+))
    };
}

/// The field passes `ok`, or the error names it with `reason`.
fn rule<T: ?Sized>(
    (x, field): (&T, &str),
    ok: impl FnOnce(&T) -> bool,
    reason: &str,
) -> Result<(), ConfigError> {
    if ok(x) {
        Ok(())
    } else {
        Err(ConfigError::new(field, reason))
    }
}

/// Every element of an array field passes `ok`, or the error names the first that does not
/// (`field[i]`).
fn each<const N: usize>(
    (xs, field): (&[f64; N], &str),
    ok: impl Fn(f64) -> bool,
    reason: &str,
) -> Result<(), ConfigError> {
    match xs.iter().position(|x| !ok(*x)) {
        None => Ok(()),
        Some(i) => Err(ConfigError::new(&format!("{field}[{i}]"), reason)),
    }
}

fn check(ok: bool, field: &str, reason: &str) -> Result<(), ConfigError> {
    rule((&(), field), |_| ok, reason)
}

fn positive(f: (&f64, &str)) -> Result<(), ConfigError> {
    rule(
        f,
        |x| *x > 0.0 && x.is_finite(),
        "must be positive and finite",
    )
}

fn non_negative(f: (&f64, &str)) -> Result<(), ConfigError> {
    rule(
        f,
        |x| *x >= 0.0 && x.is_finite(),
        "must be non-negative and finite",
    )
}

impl FirmwareConfig {
    /// Checks every value; the error names the first bad field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let structure = self.structure()?;
        match fahex_core::alloc::hover(&structure) {
            Ok(h) if h.feasible() => {}
            _ => {
                return Err(ConfigError::new(
                    "vehicle.f_max_n",
                    "the structure cannot hover within the rotor thrust limits",
                ))
            }
        }
        if self.fallback.gamma_sqrt_diag.is_none() {
            self.fallback_weight_diag()?;
        }

        let c = &self.controller;
        rule(
            field!(self, controller.horizon),
            |h| SUPPORTED_HORIZONS.contains(h),
            "must be one of 10, 20, 30, 40",
        )?;
        positive(field!(self, controller.period_s))?;
        for weights in [
            field!(self, controller.q_pose),
            field!(self, controller.q_twist),
            field!(self, controller.q_input),
        ] {
            each(
                weights,
                |x| x.is_finite() && x >= 0.0,
                "weights must be finite and non-negative",
            )?;
        }
        each(
            field!(self, controller.q_input),
            |x| x > 0.0,
            "input weights must be positive",
        )?;
        for bound in [
            field!(self, controller.input_lower),
            field!(self, controller.input_upper),
        ] {
            each(bound, |x| !x.is_nan(), "must not be NaN")?;
        }
        for i in 0..6 {
            check(
                c.input_lower[i] <= c.input_upper[i],
                &format!("controller.input_lower[{i}]"),
                "must not exceed input_upper",
            )?;
        }
        let half_g = self.vehicle.gravity_m_s2 / 2.0;
        check(
            c.input_lower[2] < half_g && c.input_upper[2] > half_g,
            "controller.input_upper[2]",
            "the vertical bounds must contain the hover input G/2",
        )?;
        if let Err(e) = crate::nmpc::problem_of(c, self.vehicle.gravity_m_s2) {
            return Err(ConfigError::new(
                "controller",
                format!("the NMPC problem cannot be built: {e}"),
            ));
        }
        rule(
            field!(self, controller.max_iterations),
            |n| *n > 0,
            "must be positive",
        )?;
        positive(field!(self, controller.tolerance))?;
        non_negative(field!(self, controller.rate_time_constant_s))?;
        non_negative(field!(self, controller.rate_integral_gain_s2))?;
        non_negative(field!(self, controller.rate_integral_limit_rad))?;
        rule(
            field!(self, controller.deadline_fraction),
            |x| *x > 0.0 && *x <= 1.0,
            "must be in (0, 1]",
        )?;

        positive(field!(self, estimator.rate_hz))?;
        rule(
            field!(self, estimator.rate_hz),
            |hz| hz * c.period_s >= 1.0 - 1e-9,
            "must be at least the control rate",
        )?;
        non_negative(field!(self, estimator.twist_time_constant_s))?;
        non_negative(field!(self, estimator.mocap_latency_s))?;
        positive(field!(self, estimator.rates_timeout_s))?;
        positive(field!(self, estimator.max_sample_gap_s))?;
        positive(field!(self, estimator.quat_norm_tol))?;
        positive(field!(self, estimator.max_position_m))?;
        positive(field!(self, estimator.max_speed_m_s))?;
        positive(field!(self, estimator.max_rate_rad_s))?;

        positive(field!(self, failsafe.mocap_timeout_s))?;
        positive(field!(self, failsafe.low_level_timeout_s))?;
        positive(field!(self, failsafe.fallback_max_s))?;
        non_negative(field!(self, failsafe.recover_after_s))?;
        positive(field!(self, failsafe.arm_confirm_timeout_s))?;
        positive(field!(self, failsafe.arm_resend_s))?;
        rule(
            field!(self, failsafe.max_tilt_rad),
            |x| *x > 0.0 && *x <= std::f64::consts::PI,
            "must be in (0, π]",
        )?;
        non_negative(field!(self, failsafe.tilt_time_s))?;
        if let Some(field) = self.observer.invalid_field() {
            return Err(ConfigError::new(
                &format!("observer.{field}"),
                "must be finite and positive (liftoff_height_m may be 0)",
            ));
        }
        non_negative(field!(self, fallback.integral_gain))?;
        positive(field!(self, fallback.integral_limit_m_s2))?;

        positive(field!(self, fallback.mu))?;
        rule(
            field!(self, fallback.descent_accel_m_s2),
            |x| *x >= 0.0 && *x < self.vehicle.gravity_m_s2,
            "must be in [0, gravity)",
        )?;
        rule(
            field!(self, fallback.mocap_hold_s),
            |x| (0.0..=1.0).contains(x),
            "must be in [0, 1] s",
        )?;
        if let Some(d) = &self.fallback.gamma_sqrt_diag {
            each(
                (d, "fallback.gamma_sqrt_diag"),
                |x| x > 0.0 && x.is_finite(),
                "must be positive and finite",
            )?;
        }

        let l = &self.limits;
        positive(field!(self, limits.max_rate_rad_s))?;
        for i in 0..3 {
            check(
                l.reference_min_m[i].is_finite()
                    && l.reference_max_m[i].is_finite()
                    && l.reference_min_m[i] <= l.reference_max_m[i],
                &format!("limits.reference_min_m[{i}]"),
                "must be finite and not exceed reference_max_m",
            )?;
        }

        let r = &self.reference;
        rule(
            field!(self, reference.position_m),
            |p| self.position_allowed(p),
            "must be finite and inside limits.reference_min_m..reference_max_m",
        )?;
        rule(
            field!(self, reference.yaw_rad),
            |x| x.is_finite(),
            "must be finite",
        )?;
        let mut prev = f64::NEG_INFINITY;
        for (i, s) in r.schedule.iter().enumerate() {
            let at = |key: &str| format!("reference.schedule[{i}].{key}");
            check(
                s.at_s.is_finite() && s.at_s >= prev,
                &at("at_s"),
                "must be finite and non-decreasing",
            )?;
            check(
                self.position_allowed(&s.position_m),
                &at("position_m"),
                "must be finite and inside the reference limits",
            )?;
            check(s.yaw_rad.is_finite(), &at("yaw_rad"), "must be finite")?;
            prev = s.at_s;
        }

        positive(field!(self, limits.max_speed_m_s))?;
        positive(field!(self, limits.max_accel_m_s2))?;
        positive(field!(self, limits.max_angular_accel_rad_s2))?;
        if !r.trajectory.is_empty() {
            fahex_core::config::check_waypoints(&r.trajectory, "", "reference.trajectory")
                .map_err(|e| {
                    ConfigError::new(
                        e.field.as_deref().unwrap_or("reference.trajectory"),
                        e.reason,
                    )
                })?;
            check(
                r.trajectory[0].t_s >= 0.0,
                "reference.trajectory[0].t_s",
                "must not be before arming (t_s >= 0)",
            )?;
            for (i, w) in r.trajectory.iter().enumerate() {
                check(
                    self.position_allowed(&w.position_m),
                    &format!("reference.trajectory[{i}].position_m"),
                    "must be inside limits.reference_min_m..reference_max_m",
                )?;
            }
        }

        let m = &self.mavlink;
        rule(
            field!(self, mavlink.system_id),
            |id| *id > 0,
            "must be 1..255",
        )?;
        rule(
            field!(self, mavlink.component_id),
            |id| *id != m.low_level_component_id,
            "must differ from low_level_component_id",
        )?;
        rule(
            field!(self, mavlink.heartbeat_hz),
            |hz| *hz >= 2.0 && hz.is_finite(),
            "must be at least 2 Hz",
        )?;
        positive(field!(self, mavlink.telemetry_hz))?;

        each(
            field!(self, px4.attitude_gain_per_s),
            |k| k > 0.0 && k.is_finite(),
            "must be positive and finite",
        )?;
        rule(
            field!(self, px4.odometry_hz),
            |hz| *hz >= 30.0 && *hz <= self.estimator.rate_hz,
            "must be 30 Hz (what PX4 needs) up to estimator.rate_hz",
        )?;
        positive(field!(self, px4.position_std_m))?;
        positive(field!(self, px4.attitude_std_rad))?;
        rule(
            field!(self, px4.proof_of_life_s),
            |s| *s >= 1.0 && s.is_finite(),
            "must be at least 1 s (PX4 enters OFFBOARD after 1 s of setpoints)",
        )?;
        positive(field!(self, px4.resend_s))?;
        rule(
            field!(self, px4.thrust_scale_n),
            |f| *f >= 0.0 && f.is_finite(),
            "must be 0 (PX4's allocation for the structure) or a force in N",
        )?;

        rule(
            field!(self, ground_station.component_id),
            |id| *id > 0,
            "must be 1..255",
        )?;
        rule(
            field!(self, ground_station.origin_lat_deg),
            |x| x.is_finite() && x.abs() <= 89.0,
            "must be a latitude within ±89 degrees",
        )?;
        rule(
            field!(self, ground_station.origin_lon_deg),
            |x| x.is_finite() && x.abs() <= 180.0,
            "must be a longitude within ±180 degrees",
        )?;
        rule(
            field!(self, ground_station.origin_alt_m),
            |x| x.is_finite() && x.abs() < 1e5,
            "must be finite and within ±100 km",
        )?;
        rule(
            field!(self, ground_station.takeoff_height_m),
            |h| {
                h.is_finite()
                    && *h > self.limits.reference_min_m[2]
                    && *h <= self.limits.reference_max_m[2]
            },
            "must be inside the reference limits' z range",
        )?;
        positive(field!(self, ground_station.land_speed_m_s))?;
        positive(field!(self, ground_station.touchdown_height_m))?;
        positive(field!(self, ground_station.touchdown_speed_m_s))?;
        non_negative(field!(self, ground_station.touchdown_time_s))?;
        positive(field!(self, ground_station.status_hz))?;

        for (s, name) in [field!(self, links.autopilot), field!(self, links.mocap)] {
            crate::mav::endpoint::Endpoint::parse(s)
                .map_err(|e| ConfigError::new(name, e.to_string()))?;
        }
        for (i, s) in self.links.gcs.iter().enumerate() {
            crate::mav::endpoint::Endpoint::parse(s)
                .map_err(|e| ConfigError::new(&format!("links.gcs[{i}]"), e.to_string()))?;
        }
        if let Some(src) = &self.security.mocap_source {
            crate::mav::endpoint::SourceFilter::parse(src)
                .map_err(|e| ConfigError::new("security.mocap_source", e))?;
        }
        rule(
            field!(self, security.gcs_system_ids),
            |ids| !ids.is_empty(),
            "must list at least one ground-station system id",
        )?;
        rule(
            field!(self, security.gcs_system_ids),
            |ids| !ids.contains(&m.system_id),
            "must not contain the vehicle's own system id",
        )?;
        Ok(())
    }

    /// The diagonal of `ΓΓᵀ` at the special point, for the fallback weight `M = μ(ΓΓᵀ)⁻¹`
    /// (from `fallback.gamma_sqrt_diag` when given, else from the structure).
    pub fn fallback_weight_diag(&self) -> Result<[f64; 6], ConfigError> {
        if let Some(d) = self.fallback.gamma_sqrt_diag {
            return Ok(d.map(|x| x * x));
        }
        let s = self.structure()?;
        let bad = |why: &str| ConfigError::new("fallback.gamma_sqrt_diag", why.to_string());
        let p = fahex_core::manipulability::special_point(&s)
            .map_err(|_| bad("the structure has no special point; give gamma_sqrt_diag"))?;
        let g = fahex_core::manipulability::gamma(&s, &p.point)
            .map_err(|_| bad("the structure's Γ cannot be computed; give gamma_sqrt_diag"))?;
        let ggt = g * g.transpose();
        let d = ggt.diagonal();
        for i in 0..6 {
            for j in 0..6 {
                if i != j && ggt[(i, j)].abs() > 1e-6 * (d[i] * d[j]).sqrt() {
                    return Err(bad(
                        "ΓΓᵀ of this structure is not diagonal; give gamma_sqrt_diag",
                    ));
                }
            }
        }
        if !d.iter().all(|x| *x > 0.0 && x.is_finite()) {
            return Err(bad("ΓΓᵀ is singular; give gamma_sqrt_diag"));
        }
        Ok([d[0], d[1], d[2], d[3], d[4], d[5]])
    }

    fn position_allowed(&self, p: &[f64; 3]) -> bool {
        let l = &self.limits;
        (0..3).all(|i| {
            p[i].is_finite() && p[i] >= l.reference_min_m[i] && p[i] <= l.reference_max_m[i]
        })
    }
}
