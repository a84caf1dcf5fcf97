//! Validation: every value checked, the error naming the first bad field by its path in the
//! file (`controller.period_s`, `px4.attitude_gain_per_s[1]`, `reference.schedule[2].at_s`).
//! Each value's own range is its field's declaration ([`super::schema`], checked first); what
//! is written here are the rules between fields and the checks of what the values build (the
//! structure, the NMPC problem, the endpoints). Each path is written once, as the field it
//! reads ([`field!`]), so that a renamed field cannot leave a stale name in a message.

use super::{ConfigError, FirmwareConfig};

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

fn check(ok: bool, field: &str, reason: &str) -> Result<(), ConfigError> {
    rule((&(), field), |_| ok, reason)
}

impl FirmwareConfig {
    /// Checks every value; the error names the first bad field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // Each value in its declared range (the fields' `schemars` attributes); what follows
        // are the rules between fields.
        let value = toml::Value::try_from(self)
            .map_err(|e| ConfigError::new("", format!("cannot be written as TOML: {e}")))?;
        fahex_core::config::schema::check(super::schema(), &value)
            .map_err(|e| ConfigError::new(&e.field, e.reason))?;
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
            field!(self, estimator.rate_hz),
            |hz| hz * c.period_s >= 1.0 - 1e-9,
            "must be at least the control rate",
        )?;

        rule(
            field!(self, observer.resting_height_m),
            |h| *h <= self.observer.liftoff_height_m,
            "must not exceed liftoff_height_m",
        )?;

        rule(
            field!(self, fallback.descent_accel_m_s2),
            |x| *x < self.vehicle.gravity_m_s2,
            "must be below vehicle.gravity_m_s2",
        )?;

        let l = &self.limits;
        for i in 0..3 {
            check(
                l.reference_min_m[i] <= l.reference_max_m[i],
                &format!("limits.reference_min_m[{i}]"),
                "must not exceed reference_max_m",
            )?;
        }

        let r = &self.reference;
        rule(
            field!(self, reference.position_m),
            |p| self.position_allowed(p),
            "must be finite and inside limits.reference_min_m..reference_max_m",
        )?;
        let mut prev = f64::NEG_INFINITY;
        for (i, s) in r.schedule.iter().enumerate() {
            let at = |key: &str| format!("reference.schedule[{i}].{key}");
            check(
                s.at_s >= prev,
                &at("at_s"),
                "must not be before the entry above it",
            )?;
            check(
                self.position_allowed(&s.position_m),
                &at("position_m"),
                "must be finite and inside the reference limits",
            )?;
            prev = s.at_s;
        }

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
            field!(self, mavlink.component_id),
            |id| *id != m.low_level_component_id,
            "must differ from low_level_component_id",
        )?;

        rule(
            field!(self, px4.odometry_hz),
            |hz| *hz <= self.estimator.rate_hz,
            "must not exceed estimator.rate_hz (PX4 needs at least 30 Hz)",
        )?;

        rule(
            field!(self, ground_station.takeoff_height_m),
            |h| *h > self.limits.reference_min_m[2] && *h <= self.limits.reference_max_m[2],
            "must be inside the reference limits' z range",
        )?;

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
