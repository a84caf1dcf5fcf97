//! The rigid-body plant: Newton-Euler dynamics (3.2) in the body frame, integrated on
//! SE(3) × ℝ⁶ with the core's fourth-order Munthe-Kaas Runge-Kutta step
//! ([`ClosedLoopState::step`]), six rotors with first-order lag and saturation, external loads,
//! and a floor at z = 0.
//!
//! The plant can differ from the model the controllers use, as a real vehicle does: a centre of
//! mass away from the point the rotor positions are given about (that point, the body frame's
//! origin, is what [`Plant::state`] reports and the motion capture tracks), an inertia error, a
//! per-rotor counter-torque error, and a payload attached or released in flight (mass step).
//! The dynamics are integrated about the true centre of mass.

use fahex_core::analytic::{AnalyticError, ClosedLoopLaw, ClosedLoopState};
use nalgebra::{Matrix3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::airframe::Airframe;

/// Pose and body twist of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidState {
    /// Attitude `R_oc` (body → world).
    pub r: Matrix3<f64>,
    /// Position of the centre of mass in the world frame, m.
    pub p: Vector3<f64>,
    /// Body linear velocity `v_c^b`, m/s.
    pub v: Vector3<f64>,
    /// Body angular velocity `ω_c^b`, rad/s.
    pub w: Vector3<f64>,
}

impl RigidState {
    /// At rest at `p` with attitude `r`.
    pub fn at_rest(r: Matrix3<f64>, p: Vector3<f64>) -> Self {
        Self {
            r,
            p,
            v: Vector3::zeros(),
            w: Vector3::zeros(),
        }
    }

    /// World-frame linear velocity `ṗ = R v`, m/s.
    pub fn world_velocity(&self) -> Vector3<f64> {
        self.r * self.v
    }

    /// Body twist `[v; ω]`.
    pub fn twist(&self) -> Vector6<f64> {
        Vector6::new(self.v.x, self.v.y, self.v.z, self.w.x, self.w.y, self.w.z)
    }
}

/// Plant settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Integration step, s (2 kHz by default, so the 400 Hz rate loop runs every 5 steps).
    pub dt_s: f64,
    /// Motor time constant τ of the first-order thrust lag, s (0 = instantaneous).
    pub motor_tau_s: f64,
    /// Relative thrust-coefficient error per rotor: actual thrust = (1 + e_i) · thrust.
    pub thrust_error: [f64; 6],
    /// Whether the floor at z = 0 exists.
    pub floor: bool,
    /// Propeller radius for the ground effect, m (0: no ground effect). A rotor at height h
    /// above the floor produces `1 / (1 − (R / 4h)²)` times its thrust (Cheeseman-Bennett),
    /// with h held at R/2 or more (at most a third more thrust).
    pub ground_effect_radius_m: f64,
    /// Height of the rotor hubs above the floor when the centre of mass is at z = 0 (landing
    /// gear), m; used by the ground effect.
    pub rotor_clearance_m: f64,
    /// Fraction of thrust lost per second of flight time (battery sag), 1/s.
    pub thrust_decay_per_s: f64,
    /// Centre of mass of the vehicle (without payload) in the body frame, relative to the point
    /// the rotor positions are given about, m.
    pub com_offset_m: [f64; 3],
    /// Relative error of the inertia per body axis: the true inertia is `D 𝓘 D` with
    /// `D = diag(√(1 + e))` (the diagonal moments scaled by `1 + e`).
    pub inertia_error: [f64; 3],
    /// Relative error of each rotor's counter-torque constant: rotor i's drag torque is
    /// `ς_i κ (1 + e_i) f_i` about its axis.
    pub drag_error: [f64; 6],
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            dt_s: 5e-4,
            motor_tau_s: 0.03,
            thrust_error: [0.0; 6],
            floor: true,
            ground_effect_radius_m: 0.0,
            rotor_clearance_m: 0.05,
            thrust_decay_per_s: 0.0,
            com_offset_m: [0.0; 3],
            inertia_error: [0.0; 3],
            drag_error: [0.0; 6],
        }
    }
}

/// Loads other than the rotors, held constant over one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExternalLoads {
    /// Force in the world frame (wind), N.
    pub force_world: Vector3<f64>,
    /// Wrench `[f; τ]` in the body frame, N and N·m.
    pub wrench_body: Vector6<f64>,
}

/// What happened at the floor during a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ContactEvent {
    /// The vehicle left the floor.
    Liftoff,
    /// The vehicle hit the floor with this downward speed, m/s.
    Touchdown { speed_m_s: f64 },
}

/// Newton-Euler (3.2) in the body frame with the loads of one step held constant:
/// `v̇ = f/m − ω × v + Rᵀ(0, 0, −G)`, `ω̇ = 𝓘⁻¹(τ − ω × 𝓘ω)`, where `[f; τ]` is the rotors'
/// and the external body wrench plus the external world force rotated into the body.
struct Dynamics {
    /// Rotor and external body wrench `[f; τ]` about the centre of mass, N and N·m.
    wrench_body: Vector6<f64>,
    /// External force in the world frame, N.
    force_world: Vector3<f64>,
    mass: f64,
    gravity: f64,
    inertia: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
}

/// Mass, centre of mass (body frame, from the rotors' reference point) and inertia about it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct MassProperties {
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
}

impl MassProperties {
    /// The vehicle of `af` as `cfg` makes it differ from its model.
    fn vehicle(af: &Airframe, cfg: &PlantConfig) -> Self {
        let d = Matrix3::from_diagonal(
            &Vector3::from(cfg.inertia_error).map(|e| (1.0 + e).max(0.0).sqrt()),
        );
        Self {
            mass: af.mass,
            com: Vector3::from(cfg.com_offset_m),
            inertia: d * af.inertia * d,
        }
    }

    /// With a point mass `m` (kg) at `r` (body frame, m), by the parallel-axis theorem.
    fn with_point_mass(&self, m: f64, r: &Vector3<f64>) -> Self {
        let total = self.mass + m;
        let com = (self.com * self.mass + r * m) / total;
        let s = |x: Vector3<f64>| Matrix3::identity() * x.norm_squared() - x * x.transpose();
        Self {
            mass: total,
            com,
            inertia: self.inertia + s(self.com - com) * self.mass + s(r - com) * m,
        }
    }
}

impl Dynamics {
    fn new(
        af: &Airframe,
        mp: &MassProperties,
        drag_error: &[f64; 6],
        thrusts: &[f64; 6],
        ext: &ExternalLoads,
    ) -> Self {
        let w = af.wrench(thrusts);
        let f = w.fixed_rows::<3>(0).into_owned();
        // About the centre of mass: τ_c = τ − c × f, plus the counter-torque errors.
        let mut tau = w.fixed_rows::<3>(3).into_owned() - mp.com.cross(&f);
        let kappa = af.structure.kappa;
        for (i, r) in af.structure.rotors.iter().enumerate() {
            if drag_error[i] != 0.0 {
                tau += r.axis() * (f64::from(r.spin) * kappa * drag_error[i] * thrusts[i]);
            }
        }
        Self {
            wrench_body: Vector6::new(f.x, f.y, f.z, tau.x, tau.y, tau.z) + ext.wrench_body,
            force_world: ext.force_world,
            mass: mp.mass,
            gravity: af.gravity,
            inertia: mp.inertia,
            inertia_inv: mp.inertia.try_inverse().unwrap_or_else(Matrix3::zeros),
        }
    }

    /// Non-gravitational body force at attitude `r`, N.
    fn force_body(&self, r: &Matrix3<f64>) -> Vector3<f64> {
        self.wrench_body.fixed_rows::<3>(0) + r.transpose() * self.force_world
    }
}

impl ClosedLoopLaw for Dynamics {
    /// `(V̇, 0)`: the body acceleration; the plant accrues no cost.
    fn closed_loop(
        &self,
        rot: &Matrix3<f64>,
        _pos: &Vector3<f64>,
        twist: &Vector6<f64>,
    ) -> Result<(Vector6<f64>, f64), AnalyticError> {
        let v = twist.fixed_rows::<3>(0).into_owned();
        let w = twist.fixed_rows::<3>(3).into_owned();
        let g_body = rot.transpose() * Vector3::new(0.0, 0.0, -self.gravity);
        let vd = self.force_body(rot) / self.mass - w.cross(&v) + g_body;
        let tau = self.wrench_body.fixed_rows::<3>(3).into_owned();
        let wd = self.inertia_inv * (tau - w.cross(&(self.inertia * w)));
        Ok((Vector6::new(vd.x, vd.y, vd.z, wd.x, wd.y, wd.z), 0.0))
    }
}

/// Largest tilt at touchdown from which the landing gear brings the vehicle level, rad.
pub const LEGS_TILT_RAD: f64 = 0.5;

/// The attitude with the same heading as `r` and no roll or pitch.
fn level(r: &Matrix3<f64>) -> Matrix3<f64> {
    let x = r.column(0);
    let yaw = if x.x.abs() + x.y.abs() > 1e-9 {
        x.y.atan2(x.x)
    } else {
        (-r[(0, 1)]).atan2(r[(1, 1)])
    };
    let (s, c) = yaw.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Plant {
    pub airframe: Airframe,
    pub config: PlantConfig,
    /// State of the centre of mass (integrated).
    com_state: RigidState,
    /// State of the rotors' reference point (reported).
    state: RigidState,
    /// The vehicle's own mass properties and, with a payload, the combined ones.
    base: MassProperties,
    body: MassProperties,
    /// Rotors stuck at full thrust.
    stuck: [bool; 6],
    /// Rotor thrust states after the lag, before the coefficient error, N.
    thrust_state: [f64; 6],
    /// Per-rotor efficiency (1 healthy, 0 failed).
    efficiency: [f64; 6],
    landed: bool,
    /// Time since the start, s.
    elapsed_s: f64,
    /// Specific force measured by an ideal body-fixed accelerometer, m/s² (body frame).
    specific_force: Vector3<f64>,
}

impl Plant {
    /// A plant starting at `state`; if the floor is on and the vehicle is at or below z = 0 and
    /// at rest, it starts landed.
    pub fn new(airframe: Airframe, config: PlantConfig, mut state: RigidState) -> Self {
        let mut landed = false;
        if config.floor && state.p.z <= 0.0 {
            state.p.z = 0.0;
            state.v = Vector3::zeros();
            state.w = Vector3::zeros();
            landed = true;
        }
        let g = airframe.gravity;
        let sf = state.r.transpose() * Vector3::new(0.0, 0.0, g);
        let base = MassProperties::vehicle(&airframe, &config);
        let com_state = Self::at_point(&state, &base.com);
        Self {
            airframe,
            config,
            com_state,
            state,
            base,
            body: base,
            stuck: [false; 6],
            thrust_state: [0.0; 6],
            efficiency: [1.0; 6],
            landed,
            specific_force: if landed { sf } else { Vector3::zeros() },
            elapsed_s: 0.0,
        }
    }

    /// State of the body frame's origin (the rotors' reference point, which the motion
    /// capture tracks; the centre of mass when there is no offset).
    pub fn state(&self) -> &RigidState {
        &self.state
    }

    /// The state of the point at `c` (body frame) of a body whose origin is in state `s`:
    /// `p + R c`, `v + ω × c`.
    fn at_point(s: &RigidState, c: &Vector3<f64>) -> RigidState {
        RigidState {
            r: s.r,
            p: s.p + s.r * c,
            v: s.v + s.w.cross(c),
            w: s.w,
        }
    }

    /// Total mass now (with the payload), kg.
    pub fn mass(&self) -> f64 {
        self.body.mass
    }

    /// Centre of mass now (body frame, from the rotors' reference point), m.
    pub fn com(&self) -> Vector3<f64> {
        self.body.com
    }

    /// Attaches a point-mass payload of `mass_kg` at `offset_m` (body frame, from the rotors'
    /// reference point), replacing any other; `None` or a non-positive mass releases it. The
    /// reference point's motion is continuous.
    pub fn set_payload(&mut self, payload: Option<(f64, Vector3<f64>)>) {
        self.body = match payload {
            Some((m, r)) if m > 0.0 && m.is_finite() && r.iter().all(|x| x.is_finite()) => {
                self.base.with_point_mass(m, &r)
            }
            _ => self.base,
        };
        self.com_state = Self::at_point(&self.state, &self.body.com);
    }

    /// The landing gear near the floor: legs reach out to the rotors' radius `ρ` at the height
    /// of the centre of mass, so at height `z` a tilt beyond `asin(z/ρ)` puts a leg on the
    /// floor. A roughly upright vehicle (tilt below [`LEGS_TILT_RAD`]) then pivots no further:
    /// the tilt is held at that bound about its axis and the roll and pitch rates (world
    /// frame) stop, the yaw rate is kept. A steeper one falls over.
    fn legs_on_floor(&self, s: &mut RigidState) {
        let rho = self
            .airframe
            .structure
            .rotors
            .iter()
            .map(|r| (r.pos.x * r.pos.x + r.pos.y * r.pos.y).sqrt())
            .fold(0.0, f64::max);
        let ez = s.r.column(2).into_owned();
        let tilt = ez.z.clamp(-1.0, 1.0).acos();
        if rho.is_nan() || rho <= 0.0 || tilt >= LEGS_TILT_RAD {
            return;
        }
        let allowed = (s.p.z.max(0.0) / rho).min(1.0).asin();
        if tilt <= allowed {
            return;
        }
        // Rotate body z back toward world z about the horizontal axis ez × ẑ.
        let axis = ez.cross(&Vector3::z());
        let n = axis.norm();
        if n < 1e-12 {
            return;
        }
        let back = fahex_core::lie::exp_so3(&(axis * ((tilt - allowed) / n)));
        s.r = back * s.r;
        let mut w_world = s.r * s.w;
        w_world.x = 0.0;
        w_world.y = 0.0;
        s.w = s.r.transpose() * w_world;
    }

    /// Rotor `i` (0-based) keeps full thrust whatever it is commanded (a runaway ESC).
    pub fn set_rotor_stuck(&mut self, i: usize) {
        if i < 6 {
            self.stuck[i] = true;
        }
    }

    /// Whether the vehicle rests on the floor.
    pub fn landed(&self) -> bool {
        self.landed
    }

    /// Thrust each rotor currently produces, N: the lagged thrust times the coefficient
    /// error, the efficiency, the battery sag and the ground effect.
    pub fn thrusts(&self) -> [f64; 6] {
        let c = &self.config;
        let sag = (1.0 - c.thrust_decay_per_s.max(0.0) * self.elapsed_s).max(0.0);
        let mut f = [0.0; 6];
        for (i, x) in f.iter_mut().enumerate() {
            let mut k = (1.0 + c.thrust_error[i]) * self.efficiency[i] * sag;
            let radius = c.ground_effect_radius_m;
            if c.floor && radius > 0.0 {
                let hub = self.state.p + self.state.r * self.airframe.structure.rotors[i].pos;
                let h = (hub.z + c.rotor_clearance_m).max(0.5 * radius);
                k /= 1.0 - (radius / (4.0 * h)).powi(2);
            }
            *x = self.thrust_state[i] * k;
        }
        f
    }

    /// Ideal accelerometer: specific force in the body frame, m/s².
    pub fn specific_force(&self) -> Vector3<f64> {
        self.specific_force
    }

    /// Sets rotor `i`'s (0-based) efficiency: 0 fails it, 1 restores it.
    pub fn set_rotor_efficiency(&mut self, i: usize, efficiency: f64) {
        if i < 6 && efficiency.is_finite() {
            self.efficiency[i] = efficiency.clamp(0.0, 1.0);
        }
    }

    /// Advances one step `config.dt_s` with rotor commands `cmd` (N, clamped to `[0, f_max]`;
    /// non-finite commands count as 0) and loads `ext`.
    pub fn step(&mut self, cmd: &[f64; 6], ext: &ExternalLoads) -> Option<ContactEvent> {
        let h = self.config.dt_s;
        let alpha = if self.config.motor_tau_s > 0.0 {
            1.0 - (-h / self.config.motor_tau_s).exp()
        } else {
            1.0
        };
        for (i, c) in cmd.iter().enumerate() {
            let c = if self.stuck[i] {
                self.airframe.rotor_f_max(i)
            } else if c.is_finite() {
                c.clamp(0.0, self.airframe.rotor_f_max(i))
            } else {
                0.0
            };
            self.thrust_state[i] += alpha * (c - self.thrust_state[i]);
        }

        let mut event = None;
        let (af, body, drag) = (&self.airframe, &self.body, &self.config.drag_error);
        if self.landed {
            let dynamics = Dynamics::new(af, body, drag, &self.thrusts(), ext);
            let up = (self.com_state.r * dynamics.force_body(&self.com_state.r)).z;
            if up > self.body.mass * self.airframe.gravity {
                self.landed = false;
                event = Some(ContactEvent::Liftoff);
            } else {
                self.specific_force =
                    self.com_state.r.transpose() * Vector3::new(0.0, 0.0, self.airframe.gravity);
                return None;
            }
        }

        // Fourth-order Munthe-Kaas step on SE(3) × ℝ⁶ (the core's integrator), the rotor
        // thrusts and loads held over the step.
        let (af, body, drag) = (&self.airframe, &self.body, &self.config.drag_error);
        let dynamics = Dynamics::new(af, body, drag, &self.thrusts(), ext);
        let s0 = self.com_state;
        let Ok(next) = ClosedLoopState::new(s0.r, s0.p, s0.twist()).step(&dynamics, h) else {
            // Keep the last finite state rather than propagate NaN; the caller sees no motion.
            return event;
        };
        let mut s1 = RigidState {
            r: next.rot,
            p: next.pos,
            v: next.twist.fixed_rows::<3>(0).into_owned(),
            w: next.twist.fixed_rows::<3>(3).into_owned(),
        };
        self.specific_force = dynamics.force_body(&s1.r) / self.body.mass;

        if self.config.floor && s1.p.z < 0.0 {
            let vz = (s1.r * s1.v).z;
            s1.p.z = 0.0;
            if vz <= 0.0 {
                s1.v = Vector3::zeros();
                s1.w = Vector3::zeros();
                // On its legs: a touchdown within LEGS_TILT_RAD settles level (the yaw kept);
                // a steeper one lies where it fell.
                let tilt = s1.r[(2, 2)].clamp(-1.0, 1.0).acos();
                if tilt < LEGS_TILT_RAD {
                    s1.r = level(&s1.r);
                }
                self.landed = true;
                self.specific_force =
                    s1.r.transpose() * Vector3::new(0.0, 0.0, self.airframe.gravity);
                event = Some(ContactEvent::Touchdown { speed_m_s: -vz });
            }
        }
        if self.config.floor && !self.landed {
            self.legs_on_floor(&mut s1);
        }
        self.com_state = s1;
        self.state = Self::at_point(&s1, &-self.body.com);
        self.elapsed_s += h;
        event
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::from_rpy;
    use fahex_core::lie::exp_so3;
    use fahex_core::model::Vehicle;

    fn airframe(gravity: f64) -> Airframe {
        let v = Vehicle {
            gravity,
            ..Vehicle::table_3_2()
        };
        Airframe::experimental(&v).unwrap()
    }

    fn free_config(dt: f64) -> PlantConfig {
        PlantConfig {
            dt_s: dt,
            motor_tau_s: 0.0,
            thrust_error: [0.0; 6],
            floor: false,
            ..PlantConfig::default()
        }
    }

    fn spinning(af: Airframe, dt: f64) -> Plant {
        let s = RigidState {
            r: from_rpy(&Vector3::new(0.3, -0.2, 1.0)),
            p: Vector3::new(0.0, 0.0, 1.0),
            v: Vector3::new(0.4, -0.1, 0.2),
            w: Vector3::new(3.0, 0.5, 8.0),
        };
        Plant::new(af, free_config(dt), s)
    }

    fn energy(p: &Plant) -> f64 {
        let s = p.state();
        let af = &p.airframe;
        0.5 * af.mass * s.v.norm_squared() + 0.5 * s.w.dot(&(af.inertia * s.w))
    }

    fn momentum(p: &Plant) -> Vector3<f64> {
        let s = p.state();
        s.r * (p.airframe.inertia * s.w)
    }

    #[test]
    fn torque_free_motion_conserves_energy_momentum_and_orthonormality() {
        // An asymmetric inertia makes the rotation non-trivial (intermediate-axis dynamics).
        let mut af = airframe(0.0);
        af.inertia = Matrix3::from_diagonal(&Vector3::new(2.5e-3, 3.5e-3, 4.6e-3));
        let mut p = spinning(af, 1e-3);
        let e0 = energy(&p);
        let l0 = momentum(&p);
        let pv0 = p.state().world_velocity();
        let p0 = p.state().p;
        let mut max_orth: f64 = 0.0;
        for _ in 0..10_000 {
            p.step(&[0.0; 6], &ExternalLoads::default());
            let r = p.state().r;
            max_orth = max_orth.max((r.transpose() * r - Matrix3::identity()).norm());
        }
        let e1 = energy(&p);
        assert!(
            ((e1 - e0) / e0).abs() < 1e-8,
            "energy drift {}",
            (e1 - e0) / e0
        );
        assert!((momentum(&p) - l0).norm() / l0.norm() < 1e-8);
        assert!(max_orth < 1e-12, "orthonormality error {max_orth}");
        // The centre of mass moves in a straight line at constant world velocity.
        assert!((p.state().world_velocity() - pv0).norm() < 1e-8);
        assert!((p.state().p - (p0 + pv0 * 10.0)).norm() < 1e-6);
    }

    #[test]
    fn step_is_fourth_order() {
        let mut af = airframe(0.0);
        af.inertia = Matrix3::from_diagonal(&Vector3::new(2.5e-3, 3.5e-3, 4.6e-3));
        let run = |dt: f64| {
            let mut p = spinning(af.clone(), dt);
            let n = (1.0 / dt).round() as usize;
            for _ in 0..n {
                p.step(&[0.0; 6], &ExternalLoads::default());
            }
            *p.state()
        };
        let exact = run(1e-4);
        let err = |s: RigidState| (s.r - exact.r).norm() + (s.w - exact.w).norm() * 1e-2;
        let e1 = err(run(4e-3));
        let e2 = err(run(2e-3));
        let ratio = e1 / e2;
        assert!(
            ratio > 12.0 && ratio < 20.0,
            "error ratio {ratio} ({e1}, {e2})"
        );
    }

    #[test]
    fn free_fall_follows_the_parabola_while_spinning() {
        let mut p = spinning(airframe(9.8), 1e-3);
        let p0 = p.state().p;
        let v0 = p.state().world_velocity();
        for _ in 0..1000 {
            p.step(&[0.0; 6], &ExternalLoads::default());
        }
        let expect = p0 + v0 - Vector3::new(0.0, 0.0, 0.5 * 9.8);
        assert!(
            (p.state().p - expect).norm() < 1e-9,
            "{:?}",
            p.state().p - expect
        );
        // An ideal accelerometer reads zero in free fall.
        assert!(p.specific_force().norm() < 1e-12);
    }

    /// A plant that differs from its model, checked against the Newton-Euler equations about
    /// the true centre of mass for one short step from rest (the accelerations are constant to
    /// first order): the hover thrusts of the model give `τ = −c × F` with a COM offset `c`,
    /// the counter-torque errors `ς κ e f` about each axis, the inertia error scales the
    /// angular acceleration, and a payload slows the climb.
    #[test]
    fn a_mismatched_vehicle_follows_newton_euler_about_its_true_centre_of_mass() {
        let af = airframe(9.8);
        let f = af.allocate(&af.hover_wrench(&Matrix3::identity()));
        let c = Vector3::new(0.01, -0.005, 0.002);
        let e = [0.2, -0.1, 0.3];
        let drag = [0.1, 0.0, -0.2, 0.0, 0.05, 0.0];
        let cfg = PlantConfig {
            com_offset_m: c.into(),
            inertia_error: e,
            drag_error: drag,
            ..free_config(1e-4)
        };
        let s0 = RigidState::at_rest(Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
        let mut p = Plant::new(af.clone(), cfg, s0);
        // Reported at the reference point, integrated at the COM.
        assert_eq!(p.state(), &s0);
        assert_eq!(p.com(), c);
        let h = 1e-4;
        p.step(&f, &ExternalLoads::default());
        let force = af.wrench(&f).fixed_rows::<3>(0).into_owned();
        let mut tau = af.wrench(&f).fixed_rows::<3>(3).into_owned() - c.cross(&force);
        for (i, r) in af.structure.rotors.iter().enumerate() {
            tau += r.axis() * (f64::from(r.spin) * af.structure.kappa * drag[i] * f[i]);
        }
        let d = Matrix3::from_diagonal(&Vector3::from(e).map(|x| (1.0 + x).sqrt()));
        let inertia = d * af.inertia * d;
        let wdot = inertia.try_inverse().unwrap() * tau;
        let w = p.state().w;
        assert!(
            (w - wdot * h).norm() < 1e-6 * wdot.norm() * h,
            "{w} vs {}",
            wdot * h
        );
        assert!(wdot.norm() > 0.5, "the offset must matter: {wdot}");

        // A 60 g payload at the reference point: the hover thrusts of the model now accelerate
        // 0.69 kg, so the vehicle sinks at G (m / (m + 0.06) − 1).
        let mut p = Plant::new(af.clone(), free_config(1e-4), s0);
        p.set_payload(Some((0.06, Vector3::zeros())));
        assert!((p.mass() - (af.mass + 0.06)).abs() < 1e-15);
        for _ in 0..100 {
            p.step(&f, &ExternalLoads::default());
        }
        let az = 9.8 * (af.mass / (af.mass + 0.06) - 1.0);
        let vz = p.state().world_velocity().z;
        assert!((vz - az * 0.01).abs() < 1e-9, "{vz} vs {}", az * 0.01);
        // Released: back to the model's equilibrium (the velocity gained stays).
        p.set_payload(None);
        let v = p.state().world_velocity();
        for _ in 0..100 {
            p.step(&f, &ExternalLoads::default());
        }
        assert!((p.state().world_velocity() - v).norm() < 1e-9);
        // A payload off the centre makes a torque m g r about the new centre of mass.
        let mut p = Plant::new(af.clone(), free_config(1e-4), s0);
        let r = Vector3::new(0.05, 0.0, 0.0);
        p.set_payload(Some((0.06, r)));
        let com = r * 0.06 / (af.mass + 0.06);
        assert!((p.com() - com).norm() < 1e-15);
        assert_eq!(p.state().p, s0.p, "the reference point does not jump");
        p.step(&f, &ExternalLoads::default());
        // Thrust F through the reference point, weight through the COM: τ = −com × F.
        assert!(
            p.state().w.y > 0.0 && p.state().w.x.abs() < 1e-9,
            "{}",
            p.state().w
        );
    }

    #[test]
    fn a_stuck_rotor_runs_at_full_thrust_whatever_it_is_commanded() {
        let af = airframe(9.8);
        let s0 = RigidState::at_rest(Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
        let mut p = Plant::new(af.clone(), free_config(1e-3), s0);
        p.set_rotor_stuck(2);
        p.step(&[0.0; 6], &ExternalLoads::default());
        let f = p.thrusts();
        assert_eq!(f[2], af.rotor_f_max(2));
        assert!(f.iter().enumerate().all(|(i, x)| i == 2 || *x == 0.0));
    }

    #[test]
    fn hover_with_allocation_thrusts_is_an_equilibrium() {
        let af = airframe(9.8);
        for r in [
            Matrix3::identity(),
            from_rpy(&Vector3::new(0.1, -0.15, 0.7)),
        ] {
            let f = af.allocate(&af.hover_wrench(&r));
            assert!(f.iter().all(|x| *x > 0.0 && *x < af.f_max));
            let s = RigidState::at_rest(r, Vector3::new(0.0, 0.0, 0.8));
            let mut p = Plant::new(af.clone(), free_config(1e-3), s);
            for _ in 0..5000 {
                p.step(&f, &ExternalLoads::default());
            }
            let s1 = p.state();
            assert!((s1.p - s.p).norm() < 1e-9);
            assert!(s1.v.norm() < 1e-9 && s1.w.norm() < 1e-9);
            assert!((s1.r - r).norm() < 1e-9);
        }
    }

    #[test]
    fn known_wrench_gives_the_analytic_acceleration() {
        let af = airframe(9.8);
        let r = from_rpy(&Vector3::new(0.2, 0.1, -0.5));
        let w = Vector6::new(0.5, -0.3, 7.0, 0.01, -0.02, 0.004);
        let f = af.allocate(&w);
        let h = 1e-5;
        let s = RigidState::at_rest(r, Vector3::new(0.0, 0.0, 1.0));
        let mut p = Plant::new(af.clone(), free_config(h), s);
        p.step(&f, &ExternalLoads::default());
        let g = r.transpose() * Vector3::new(0.0, 0.0, -9.8);
        let vd = w.fixed_rows::<3>(0) / af.mass + g;
        let wd = af.inertia.try_inverse().unwrap() * w.fixed_rows::<3>(3);
        assert!((p.state().v / h - vd).norm() < 1e-4 * vd.norm());
        assert!((p.state().w / h - wd).norm() < 1e-4 * wd.norm());
        // The accelerometer reads the thrust acceleration (no gravity).
        assert!((p.specific_force() - w.fixed_rows::<3>(0) / af.mass).norm() < 1e-3);
    }

    #[test]
    fn external_loads_act_in_their_frames() {
        let af = airframe(9.8);
        let r = exp_so3(&Vector3::new(0.0, 0.0, core::f64::consts::FRAC_PI_2));
        let hover = af.allocate(&af.hover_wrench(&r));
        let h = 1e-5;
        // World force along +x; body force along body +x (= world +y after the yaw).
        let ext = ExternalLoads {
            force_world: Vector3::new(0.63, 0.0, 0.0),
            wrench_body: Vector6::new(1.26, 0.0, 0.0, 0.0, 0.0, 0.0),
        };
        let mut p = Plant::new(
            af,
            free_config(h),
            RigidState::at_rest(r, Vector3::new(0.0, 0.0, 1.0)),
        );
        p.step(&hover, &ext);
        let a = p.state().world_velocity() / h;
        assert!((a - Vector3::new(1.0, 2.0, 0.0)).norm() < 1e-3, "{a:?}");
    }

    #[test]
    fn rests_on_the_floor_until_thrust_exceeds_weight_then_lands_without_penetrating() {
        let af = airframe(9.8);
        let cfg = PlantConfig {
            motor_tau_s: 0.0,
            dt_s: 1e-3,
            ..PlantConfig::default()
        };
        let mut p = Plant::new(
            af.clone(),
            cfg,
            RigidState::at_rest(Matrix3::identity(), Vector3::zeros()),
        );
        assert!(p.landed());
        let hover = af.allocate(&af.hover_wrench(&Matrix3::identity()));
        let weak = hover.map(|x| 0.9 * x);
        for _ in 0..500 {
            assert_eq!(p.step(&weak, &ExternalLoads::default()), None);
        }
        assert_eq!(p.state().p, Vector3::zeros());
        assert!((p.specific_force() - Vector3::new(0.0, 0.0, 9.8)).norm() < 1e-12);
        let strong = hover.map(|x| 1.2 * x);
        assert_eq!(
            p.step(&strong, &ExternalLoads::default()),
            Some(ContactEvent::Liftoff)
        );
        for _ in 0..500 {
            p.step(&strong, &ExternalLoads::default());
        }
        assert!(p.state().p.z > 0.1);
        // Motors off: it falls back, touches down once and stays at z = 0.
        let mut touchdowns = 0;
        for _ in 0..3000 {
            if let Some(ContactEvent::Touchdown { speed_m_s }) =
                p.step(&[0.0; 6], &ExternalLoads::default())
            {
                assert!(speed_m_s > 0.5);
                touchdowns += 1;
            }
            assert!(p.state().p.z >= 0.0);
        }
        assert_eq!(touchdowns, 1);
        assert!(p.landed() && p.state().v.norm() == 0.0);
    }

    #[test]
    fn motor_lag_is_first_order_and_thrust_saturates() {
        let af = airframe(9.8);
        let f_max = af.f_max;
        let mut p = Plant::new(
            af,
            PlantConfig {
                floor: false,
                dt_s: 1e-3,
                ..PlantConfig::default()
            },
            RigidState::at_rest(Matrix3::identity(), Vector3::new(0.0, 0.0, 5.0)),
        );
        let cmd = [1.0, 1.0, 1.0, 1.0, 1.0, 10.0];
        for _ in 0..30 {
            p.step(&cmd, &ExternalLoads::default());
        }
        // After one time constant: 1 - e^-1 of the (clamped) command.
        let k = 1.0 - (-1.0f64).exp();
        assert!((p.thrusts()[0] - k).abs() < 1e-9);
        assert!((p.thrusts()[5] - k * f_max).abs() < 1e-9);
        p.set_rotor_efficiency(2, 0.0);
        assert_eq!(p.thrusts()[2], 0.0);
    }

    #[test]
    fn ground_effect_and_battery_sag_scale_the_thrust() {
        let af = airframe(9.8);
        let cfg = PlantConfig {
            motor_tau_s: 0.0,
            floor: true,
            ground_effect_radius_m: 0.05,
            rotor_clearance_m: 0.05,
            thrust_decay_per_s: 0.001,
            ..PlantConfig::default()
        };
        let one = [1.0; 6];
        let at = |z: f64| {
            let mut p = Plant::new(
                af.clone(),
                cfg,
                RigidState::at_rest(Matrix3::identity(), Vector3::new(0.0, 0.0, z)),
            );
            p.thrust_state = one;
            p.thrusts()[0]
        };
        // Rotors in the body plane: hub height = z + clearance.
        let expect = |h: f64| 1.0 / (1.0 - (0.05 / (4.0 * h)).powi(2));
        assert!((at(0.0) - expect(0.05)).abs() < 1e-12);
        assert!((at(0.2) - expect(0.25)).abs() < 1e-12);
        assert!((at(20.0) - 1.0).abs() < 1e-5);
        let mut p = Plant::new(
            af,
            PlantConfig {
                ground_effect_radius_m: 0.0,
                floor: false,
                ..cfg
            },
            RigidState::at_rest(Matrix3::identity(), Vector3::new(0.0, 0.0, 5.0)),
        );
        for _ in 0..2000 {
            p.step(&one, &ExternalLoads::default());
        }
        // 1 s of flight at 0.1 %/s.
        assert!((p.thrusts()[0] - 0.999).abs() < 1e-9);
    }
}
