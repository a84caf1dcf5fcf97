//! Validation: every value checked, the error naming the first bad field.

use super::{ConfigError, FirmwareConfig, SUPPORTED_HORIZONS};

fn check(ok: bool, field: &str, reason: &str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::new(field, reason))
    }
}

fn positive(x: f64, field: &str) -> Result<(), ConfigError> {
    check(
        x > 0.0 && x.is_finite(),
        field,
        "must be positive and finite",
    )
}

fn non_negative(x: f64, field: &str) -> Result<(), ConfigError> {
    check(
        x >= 0.0 && x.is_finite(),
        field,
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
        check(
            SUPPORTED_HORIZONS.contains(&c.horizon),
            "controller.horizon",
            "must be one of 10, 20, 30, 40",
        )?;
        positive(c.period_s, "controller.period_s")?;
        for (name, w) in [
            ("controller.q_pose", &c.q_pose),
            ("controller.q_twist", &c.q_twist),
            ("controller.q_input", &c.q_input),
        ] {
            check(
                w.iter().all(|x| x.is_finite() && *x >= 0.0),
                name,
                "weights must be finite and non-negative",
            )?;
        }
        check(
            c.q_input.iter().all(|x| *x > 0.0),
            "controller.q_input",
            "input weights must be positive",
        )?;
        for i in 0..6 {
            check(
                !c.input_lower[i].is_nan(),
                "controller.input_lower",
                "must not be NaN",
            )?;
            check(
                !c.input_upper[i].is_nan(),
                "controller.input_upper",
                "must not be NaN",
            )?;
            check(
                c.input_lower[i] <= c.input_upper[i],
                "controller.input_lower",
                "must not exceed input_upper",
            )?;
        }
        check(
            c.input_lower[2] < self.vehicle.gravity_m_s2 / 2.0
                && c.input_upper[2] > self.vehicle.gravity_m_s2 / 2.0,
            "controller.input_upper",
            "the vertical bounds must contain the hover input G/2",
        )?;
        if let Err(e) = crate::nmpc::problem_of(c, self.vehicle.gravity_m_s2) {
            return Err(ConfigError::new(
                "controller",
                format!("the NMPC problem cannot be built: {e}"),
            ));
        }
        check(
            c.max_iterations > 0,
            "controller.max_iterations",
            "must be positive",
        )?;
        positive(c.tolerance, "controller.tolerance")?;
        non_negative(c.rate_time_constant_s, "controller.rate_time_constant_s")?;
        non_negative(c.rate_integral_gain_s2, "controller.rate_integral_gain_s2")?;
        non_negative(
            c.rate_integral_limit_rad,
            "controller.rate_integral_limit_rad",
        )?;
        check(
            c.deadline_fraction > 0.0 && c.deadline_fraction <= 1.0,
            "controller.deadline_fraction",
            "must be in (0, 1]",
        )?;

        let e = &self.estimator;
        positive(e.rate_hz, "estimator.rate_hz")?;
        check(
            e.rate_hz * c.period_s >= 1.0 - 1e-9,
            "estimator.rate_hz",
            "must be at least the control rate",
        )?;
        non_negative(e.twist_time_constant_s, "estimator.twist_time_constant_s")?;
        non_negative(e.mocap_latency_s, "estimator.mocap_latency_s")?;
        positive(e.rates_timeout_s, "estimator.rates_timeout_s")?;
        positive(e.max_sample_gap_s, "estimator.max_sample_gap_s")?;
        positive(e.quat_norm_tol, "estimator.quat_norm_tol")?;
        positive(e.max_position_m, "estimator.max_position_m")?;
        positive(e.max_speed_m_s, "estimator.max_speed_m_s")?;
        positive(e.max_rate_rad_s, "estimator.max_rate_rad_s")?;

        let f = &self.failsafe;
        positive(f.mocap_timeout_s, "failsafe.mocap_timeout_s")?;
        positive(f.low_level_timeout_s, "failsafe.low_level_timeout_s")?;
        positive(f.fallback_max_s, "failsafe.fallback_max_s")?;
        non_negative(f.recover_after_s, "failsafe.recover_after_s")?;
        positive(f.arm_confirm_timeout_s, "failsafe.arm_confirm_timeout_s")?;
        check(
            f.max_tilt_rad > 0.0 && f.max_tilt_rad <= std::f64::consts::PI,
            "failsafe.max_tilt_rad",
            "must be in (0, π]",
        )?;
        non_negative(f.tilt_time_s, "failsafe.tilt_time_s")?;
        if let Some(field) = self.observer.invalid_field() {
            return Err(ConfigError::new(
                &format!("observer.{field}"),
                "must be finite and positive (liftoff_height_m may be 0)",
            ));
        }
        non_negative(self.fallback.integral_gain, "fallback.integral_gain")?;
        positive(
            self.fallback.integral_limit_m_s2,
            "fallback.integral_limit_m_s2",
        )?;

        positive(self.fallback.mu, "fallback.mu")?;
        check(
            self.fallback.descent_accel_m_s2 >= 0.0
                && self.fallback.descent_accel_m_s2 < self.vehicle.gravity_m_s2,
            "fallback.descent_accel_m_s2",
            "must be in [0, gravity)",
        )?;
        check(
            (0.0..=1.0).contains(&self.fallback.mocap_hold_s),
            "fallback.mocap_hold_s",
            "must be in [0, 1] s",
        )?;
        if let Some(d) = &self.fallback.gamma_sqrt_diag {
            check(
                d.iter().all(|x| *x > 0.0 && x.is_finite()),
                "fallback.gamma_sqrt_diag",
                "must be positive and finite",
            )?;
        }

        let l = &self.limits;
        positive(l.max_rate_rad_s, "limits.max_rate_rad_s")?;
        for i in 0..3 {
            check(
                l.reference_min_m[i].is_finite()
                    && l.reference_max_m[i].is_finite()
                    && l.reference_min_m[i] <= l.reference_max_m[i],
                "limits.reference_min_m",
                "must be finite and not exceed reference_max_m",
            )?;
        }

        let r = &self.reference;
        check(
            self.position_allowed(&r.position_m),
            "reference.position_m",
            "must be finite and inside limits.reference_min_m..reference_max_m",
        )?;
        check(r.yaw_rad.is_finite(), "reference.yaw_rad", "must be finite")?;
        let mut prev = f64::NEG_INFINITY;
        for s in &r.schedule {
            check(
                s.at_s.is_finite() && s.at_s >= prev,
                "reference.schedule.at_s",
                "must be finite and non-decreasing",
            )?;
            check(
                self.position_allowed(&s.position_m),
                "reference.schedule.position_m",
                "must be finite and inside the reference limits",
            )?;
            check(
                s.yaw_rad.is_finite(),
                "reference.schedule.yaw_rad",
                "must be finite",
            )?;
            prev = s.at_s;
        }

        positive(l.max_speed_m_s, "limits.max_speed_m_s")?;
        positive(l.max_accel_m_s2, "limits.max_accel_m_s2")?;
        positive(
            l.max_angular_accel_rad_s2,
            "limits.max_angular_accel_rad_s2",
        )?;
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
        check(m.system_id > 0, "mavlink.system_id", "must be 1..255")?;
        check(
            m.component_id != m.low_level_component_id,
            "mavlink.component_id",
            "must differ from low_level_component_id",
        )?;
        check(
            m.heartbeat_hz >= 2.0 && m.heartbeat_hz.is_finite(),
            "mavlink.heartbeat_hz",
            "must be at least 2 Hz",
        )?;
        positive(m.telemetry_hz, "mavlink.telemetry_hz")?;

        let x = &self.px4;
        for (i, k) in x.attitude_gain_per_s.iter().enumerate() {
            positive(*k, &format!("px4.attitude_gain_per_s[{i}]"))?;
        }
        check(
            x.odometry_hz >= 30.0 && x.odometry_hz <= self.estimator.rate_hz,
            "px4.odometry_hz",
            "must be 30 Hz (what PX4 needs) up to estimator.rate_hz",
        )?;
        positive(x.position_std_m, "px4.position_std_m")?;
        positive(x.attitude_std_rad, "px4.attitude_std_rad")?;
        check(
            x.proof_of_life_s >= 1.0 && x.proof_of_life_s.is_finite(),
            "px4.proof_of_life_s",
            "must be at least 1 s (PX4 enters OFFBOARD after 1 s of setpoints)",
        )?;
        positive(x.resend_s, "px4.resend_s")?;
        check(
            x.thrust_scale_n >= 0.0 && x.thrust_scale_n.is_finite(),
            "px4.thrust_scale_n",
            "must be 0 (PX4's allocation for the structure) or a force in N",
        )?;

        let g = &self.ground_station;
        check(
            g.component_id > 0,
            "ground_station.component_id",
            "must be 1..255",
        )?;
        check(
            g.origin_lat_deg.is_finite() && g.origin_lat_deg.abs() <= 89.0,
            "ground_station.origin_lat_deg",
            "must be a latitude within ±89 degrees",
        )?;
        check(
            g.origin_lon_deg.is_finite() && g.origin_lon_deg.abs() <= 180.0,
            "ground_station.origin_lon_deg",
            "must be a longitude within ±180 degrees",
        )?;
        check(
            g.origin_alt_m.is_finite() && g.origin_alt_m.abs() < 1e5,
            "ground_station.origin_alt_m",
            "must be finite and within ±100 km",
        )?;
        check(
            g.takeoff_height_m.is_finite()
                && g.takeoff_height_m > self.limits.reference_min_m[2]
                && g.takeoff_height_m <= self.limits.reference_max_m[2],
            "ground_station.takeoff_height_m",
            "must be inside the reference limits' z range",
        )?;
        positive(g.land_speed_m_s, "ground_station.land_speed_m_s")?;
        positive(g.touchdown_height_m, "ground_station.touchdown_height_m")?;
        positive(g.touchdown_speed_m_s, "ground_station.touchdown_speed_m_s")?;
        non_negative(g.touchdown_time_s, "ground_station.touchdown_time_s")?;
        positive(g.status_hz, "ground_station.status_hz")?;

        for (name, s) in [
            ("links.autopilot", &self.links.autopilot),
            ("links.mocap", &self.links.mocap),
        ] {
            crate::mav::endpoint::Endpoint::parse(s)
                .map_err(|e| ConfigError::new(name, e.to_string()))?;
        }
        for s in &self.links.gcs {
            crate::mav::endpoint::Endpoint::parse(s)
                .map_err(|e| ConfigError::new("links.gcs", e.to_string()))?;
        }
        if let Some(src) = &self.security.mocap_source {
            crate::mav::endpoint::SourceFilter::parse(src)
                .map_err(|e| ConfigError::new("security.mocap_source", e))?;
        }
        check(
            !self.security.gcs_system_ids.is_empty(),
            "security.gcs_system_ids",
            "must list at least one ground-station system id",
        )?;
        check(
            !self.security.gcs_system_ids.contains(&m.system_id),
            "security.gcs_system_ids",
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
