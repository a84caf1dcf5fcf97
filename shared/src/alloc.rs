//! Control allocation: the rotor wrench (3.1), the 6×6 allocation matrix B with
//! `[f_c; τ_c] = B · (f₁..f₆)` (3.12), wrench → thrust with thrust limits, a saturating
//! allocation that keeps the torque first, and hover feasibility.
//!
//! Wrenches are body-frame `[force (N); torque (N·m)]` about the centre of mass.

use core::fmt;

use nalgebra::{Matrix6, Vector3, Vector6};

use crate::model::{ModelError, Rotor, Structure, Vehicle};

/// Thrust values within this distance (N) of a limit count as inside it; returned thrusts are
/// clamped into the limits.
pub const THRUST_TOL: f64 = 1e-9;

/// Smallest accepted inverse condition number σ_min/σ_max of B.
pub const MIN_INVERSE_CONDITION: f64 = 1e-9;

/// Allocation failures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AllocError {
    /// The structure itself is invalid.
    InvalidStructure(ModelError),
    /// B is singular (or nearly): the rotors do not span all six wrench directions.
    /// `inverse_condition` is σ_min/σ_max of B.
    NotFullyActuated {
        /// σ_min/σ_max of B.
        inverse_condition: f64,
    },
    /// The requested wrench is not finite.
    NonFinite,
    /// The exact allocation needs rotor `rotor` (0-based, the first one in order) to produce
    /// `value` N, outside its limits.
    Saturated {
        /// 0-based rotor index.
        rotor: usize,
        /// The thrust it would need, N.
        value: f64,
    },
}

impl fmt::Display for AllocError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AllocError::InvalidStructure(e) => write!(f, "invalid structure: {e}"),
            AllocError::NotFullyActuated { inverse_condition } => write!(
                f,
                "structure is not fully actuated (inverse condition number {inverse_condition:.3e})"
            ),
            AllocError::NonFinite => f.write_str("requested wrench is not finite"),
            AllocError::Saturated { rotor, value } => {
                write!(f, "rotor {} saturates at {value:.4} N", rotor + 1)
            }
        }
    }
}

/// Wrench (3.1) of one rotor producing `thrust` N, in the body frame at the centre of mass:
/// `F_cri = Ad_{g_ri c}ᵀ [0, 0, f, 0, 0, ς κ f]ᵀ`, i.e. force `t f` and torque
/// `p × t f + ς κ t f` with `t = R_cri e3`.
pub fn rotor_wrench(rotor: &Rotor, kappa: f64, thrust: f64) -> Vector6<f64> {
    let t = rotor.axis();
    let force = t * thrust;
    let torque = rotor.pos.cross(&force) + force * (f64::from(rotor.spin) * kappa);
    Vector6::new(force.x, force.y, force.z, torque.x, torque.y, torque.z)
}

/// The allocation matrix B of (3.12): column i is the wrench of rotor i per newton of thrust,
/// so `[f_c; τ_c] = B f`.
pub fn allocation_matrix(s: &Structure) -> Matrix6<f64> {
    let mut b = Matrix6::zeros();
    for (i, r) in s.rotors.iter().enumerate() {
        b.set_column(i, &rotor_wrench(r, s.kappa, 1.0));
    }
    b
}

/// The hover wrench `[0, 0, mG, 0, 0, 0]` at level attitude (body z up), N.
pub fn hover_wrench(mass: f64, gravity: f64) -> Vector6<f64> {
    Vector6::new(0.0, 0.0, mass * gravity, 0.0, 0.0, 0.0)
}

/// Distance of `thrusts` from the limits, N: `min_i min(f_i − f_min_i, f_max_i − f_i)`,
/// negative when some rotor is outside.
pub fn thrust_margin(thrusts: &[f64; 6], f_min: &[f64; 6], f_max: &[f64; 6]) -> f64 {
    (0..6)
        .map(|i| (thrusts[i] - f_min[i]).min(f_max[i] - thrusts[i]))
        .fold(f64::INFINITY, f64::min)
}

/// The seed's hover constraint for SCTR / PCTR (section 4.3.2): `mG / (3 cos β cos γ) ≤ f_max`,
/// i.e. the rotors can lift twice the weight. Returns the margin `f_max − mG/(3 cos β cos γ)`
/// in N (≥ 0 when satisfied); `None` unless both angles lie in (−π/2, π/2) and the result is
/// finite.
pub fn seed_hover_margin(vehicle: &Vehicle, beta: f64, gamma: f64) -> Option<f64> {
    let in_range = |a: f64| a.abs() < core::f64::consts::FRAC_PI_2;
    let c = libm::cos(beta) * libm::cos(gamma);
    let m = vehicle.f_max - vehicle.mass * vehicle.gravity / (3.0 * c);
    (in_range(beta) && in_range(gamma) && c > 0.0 && m.is_finite()).then_some(m)
}

/// Hover at level attitude: the unique thrusts `B⁻¹ [0, 0, mG, 0, 0, 0]` and their margin to
/// the limits (see [`thrust_margin`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hover {
    /// Thrusts, N (not clamped).
    pub thrusts: [f64; 6],
    /// `min_i min(f_i − f_min_i, f_max_i − f_i)`, N; negative means infeasible.
    pub margin: f64,
}

impl Hover {
    /// Whether the hover thrusts lie within the limits.
    pub fn feasible(&self) -> bool {
        self.margin >= 0.0
    }
}

/// What [`Allocator::allocate_saturating`] had to give up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SaturationReport {
    /// Factor s ∈ [0, 1] applied to the requested force (1: force delivered).
    pub force_scale: f64,
    /// Factor t ∈ [0, 1] applied to the requested torque (1: torque delivered).
    pub torque_scale: f64,
    /// The limits could not be met even with zero wrench (f_min > 0): the thrusts are the
    /// exact allocation clamped into the limits and the wrench is only approximate.
    pub clamped: bool,
}

impl SaturationReport {
    /// Nothing was reduced: the requested wrench is delivered exactly.
    pub fn is_exact(&self) -> bool {
        self.force_scale == 1.0 && self.torque_scale == 1.0 && !self.clamped
    }
}

/// Precomputed allocation for one structure: B, B⁻¹ (LU, computed once) and the limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocator {
    b: Matrix6<f64>,
    b_inv: Matrix6<f64>,
    f_min: [f64; 6],
    f_max: [f64; 6],
    weight: f64,
    inverse_condition: f64,
}

impl Allocator {
    /// Builds B and B⁻¹. Fails when the structure is invalid or B is singular
    /// (σ_min/σ_max below [`MIN_INVERSE_CONDITION`]).
    pub fn new(s: &Structure) -> Result<Self, AllocError> {
        s.validate().map_err(AllocError::InvalidStructure)?;
        let b = allocation_matrix(s);
        // A validated structure gives a finite B; the iteration cap only guards the SVD.
        let inverse_condition = nalgebra::SVD::try_new(b, false, false, f64::EPSILON, 1000)
            .map(|svd| {
                let (lo, hi) = (svd.singular_values.min(), svd.singular_values.max());
                if hi > 0.0 {
                    lo / hi
                } else {
                    0.0
                }
            })
            .unwrap_or(0.0);
        if inverse_condition.is_nan() || inverse_condition < MIN_INVERSE_CONDITION {
            return Err(AllocError::NotFullyActuated { inverse_condition });
        }
        let b_inv = b
            .lu()
            .try_inverse()
            .ok_or(AllocError::NotFullyActuated { inverse_condition })?;
        Ok(Allocator {
            b,
            b_inv,
            f_min: s.f_min,
            f_max: s.f_max,
            weight: s.mass * s.gravity,
            inverse_condition,
        })
    }

    /// The allocation matrix B.
    pub fn matrix(&self) -> &Matrix6<f64> {
        &self.b
    }

    /// B⁻¹ (wrench → thrust).
    pub fn inverse(&self) -> &Matrix6<f64> {
        &self.b_inv
    }

    /// σ_min/σ_max of B (1 is best; small means nearly not fully actuated).
    pub fn inverse_condition(&self) -> f64 {
        self.inverse_condition
    }

    /// Lower thrust limits, N.
    pub fn f_min(&self) -> &[f64; 6] {
        &self.f_min
    }

    /// Upper thrust limits, N.
    pub fn f_max(&self) -> &[f64; 6] {
        &self.f_max
    }

    /// The wrench `B f` the thrusts produce.
    pub fn wrench(&self, thrusts: &[f64; 6]) -> Vector6<f64> {
        self.b * Vector6::from_column_slice(thrusts)
    }

    /// `B⁻¹ w` without limits (3.12).
    pub fn unconstrained(&self, wrench: &Vector6<f64>) -> Result<[f64; 6], AllocError> {
        if !wrench.iter().all(|x| x.is_finite()) {
            return Err(AllocError::NonFinite);
        }
        Ok(to_array(&(self.b_inv * wrench)))
    }

    /// The thrusts producing exactly `wrench` (3.12); [`AllocError::Saturated`] names the
    /// first rotor (lowest index) whose thrust leaves `[f_min, f_max]` by more than
    /// [`THRUST_TOL`]. Thrusts within the tolerance are clamped into the limits.
    pub fn allocate(&self, wrench: &Vector6<f64>) -> Result<[f64; 6], AllocError> {
        let mut f = self.unconstrained(wrench)?;
        for (i, fi) in f.iter_mut().enumerate() {
            if *fi < self.f_min[i] - THRUST_TOL || *fi > self.f_max[i] + THRUST_TOL {
                return Err(AllocError::Saturated {
                    rotor: i,
                    value: *fi,
                });
            }
            *fi = fi.clamp(self.f_min[i], self.f_max[i]);
        }
        Ok(f)
    }

    /// Thrusts within the limits that keep the torque first:
    /// 1. if the exact allocation fits, it is returned (report exact);
    /// 2. otherwise the torque is kept exactly and the force is scaled down along its own
    ///    direction, `f = s u + v` with `u = B⁻¹[f_c; 0]`, `v = B⁻¹[0; τ_c]` and the largest
    ///    feasible `s ∈ [0, 1]` (closed form: each rotor bounds s by an interval);
    /// 3. if no such s exists, the torque is scaled by the largest feasible `t ∈ [0, 1]`
    ///    (bisection, 60 steps), then the force by the largest feasible s for that t;
    /// 4. if even zero wrench is infeasible (`f_min > 0`), the exact allocation is clamped
    ///    into the limits (`clamped`).
    ///
    /// The thrusts are always finite and within the limits; only a non-finite request fails.
    pub fn allocate_saturating(
        &self,
        wrench: &Vector6<f64>,
    ) -> Result<([f64; 6], SaturationReport), AllocError> {
        if !wrench.iter().all(|x| x.is_finite()) {
            return Err(AllocError::NonFinite);
        }
        let full = SaturationReport {
            force_scale: 1.0,
            torque_scale: 1.0,
            clamped: false,
        };
        if let Ok(f) = self.allocate(wrench) {
            return Ok((f, full));
        }
        let u = self.b_inv * Vector6::new(wrench[0], wrench[1], wrench[2], 0.0, 0.0, 0.0);
        let v = self.b_inv * Vector6::new(0.0, 0.0, 0.0, wrench[3], wrench[4], wrench[5]);
        let (t, s) = if let Some(s) = self.max_force_scale(&u, &v, 1.0) {
            (1.0, s)
        } else if let Some(s0) = self.max_force_scale(&u, &v, 0.0) {
            // Feasible at t = 0, infeasible at t = 1; the feasible t form an interval.
            let (mut lo, mut hi, mut s_lo) = (0.0, 1.0, s0);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                match self.max_force_scale(&u, &v, mid) {
                    Some(s) => {
                        lo = mid;
                        s_lo = s;
                    }
                    None => hi = mid,
                }
            }
            (lo, s_lo)
        } else {
            let f = self.clamp(&(self.b_inv * wrench));
            let report = SaturationReport {
                force_scale: 1.0,
                torque_scale: 1.0,
                clamped: true,
            };
            return Ok((f, report));
        };
        let f = self.clamp(&(u * s + v * t));
        Ok((
            f,
            SaturationReport {
                force_scale: s,
                torque_scale: t,
                clamped: false,
            },
        ))
    }

    /// Largest `s ∈ [0, 1]` with `f_min ≤ s u + t v ≤ f_max` (within [`THRUST_TOL`]).
    fn max_force_scale(&self, u: &Vector6<f64>, v: &Vector6<f64>, t: f64) -> Option<f64> {
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for i in 0..6 {
            let a = self.f_min[i] - THRUST_TOL - t * v[i];
            let b = self.f_max[i] + THRUST_TOL - t * v[i];
            // a ≤ s u_i ≤ b
            if u[i].abs() <= f64::EPSILON * (1.0 + a.abs().max(b.abs())) {
                if a > 0.0 || b < 0.0 {
                    return None;
                }
            } else if u[i] > 0.0 {
                lo = lo.max(a / u[i]);
                hi = hi.min(b / u[i]);
            } else {
                lo = lo.max(b / u[i]);
                hi = hi.min(a / u[i]);
            }
        }
        (lo <= hi).then_some(hi)
    }

    fn clamp(&self, f: &Vector6<f64>) -> [f64; 6] {
        core::array::from_fn(|i| f[i].clamp(self.f_min[i], self.f_max[i]))
    }

    /// Hover at level attitude: `B⁻¹[0, 0, mG, 0, 0, 0]` and its margin to the limits.
    pub fn hover(&self) -> Hover {
        let f = to_array(&(self.b_inv * hover_wrench(self.weight, 1.0)));
        Hover {
            thrusts: f,
            margin: thrust_margin(&f, &self.f_min, &self.f_max),
        }
    }
}

/// Hover feasibility of a structure (see [`Allocator::hover`]).
pub fn hover(s: &Structure) -> Result<Hover, AllocError> {
    Ok(Allocator::new(s)?.hover())
}

fn to_array(v: &Vector6<f64>) -> [f64; 6] {
    core::array::from_fn(|i| v[i])
}

/// Splits a wrench into its force and torque parts.
pub fn split_wrench(w: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(w[0], w[1], w[2]),
        Vector3::new(w[3], w[4], w[5]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::hat3;
    use crate::model::Vehicle;
    use nalgebra::Matrix3;
    use proptest::prelude::*;

    /// Ad_g for g = (R, p), twists ordered [v; ω]: [[R, p̂R], [0, R]].
    fn adjoint(r: &Matrix3<f64>, p: &Vector3<f64>) -> Matrix6<f64> {
        let mut a = Matrix6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
        a.fixed_view_mut::<3, 3>(0, 3).copy_from(&(hat3(p) * r));
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(r);
        a
    }

    fn angle() -> impl Strategy<Value = f64> {
        -1.2..1.2f64
    }

    fn table() -> Allocator {
        Allocator::new(&Structure::sctr(&Vehicle::table_3_2(), 0.0, 0.8148).unwrap()).unwrap()
    }

    #[test]
    fn rotor_wrench_is_the_transposed_adjoint() {
        let s = Structure::gtr(
            &Vehicle::table_3_2(),
            [0.1, -0.3, 0.5, 0.2, -0.7, 0.4],
            [0.6, 0.2, -0.4, 0.9, -0.1, 0.3],
        )
        .unwrap()
        .slid(&[0.1, -0.2, 0.3, 0.0, 0.05, -0.15]);
        for r in &s.rotors {
            // g_{r c} = g_{c r}⁻¹, so Ad_{g_{rc}}ᵀ = (Ad_{g_{cr}}⁻¹)ᵀ.
            let ad_rc = adjoint(&r.rot, &r.pos).try_inverse().unwrap();
            let f = 1.7;
            let local = Vector6::new(0.0, 0.0, f, 0.0, 0.0, f64::from(r.spin) * s.kappa * f);
            let want = ad_rc.transpose() * local;
            assert!((rotor_wrench(r, s.kappa, f) - want).norm() < 1e-14);
        }
    }

    #[test]
    fn allocation_matrix_matches_3_12() {
        let s = Structure::sctr(&Vehicle::table_3_2(), 0.2, 0.5).unwrap();
        let b = allocation_matrix(&s);
        for (i, r) in s.rotors.iter().enumerate() {
            let t = r.axis();
            let tau = hat3(&r.pos) * t + t * (f64::from(r.spin) * s.kappa);
            for k in 0..3 {
                assert!((b[(k, i)] - t[k]).abs() < 1e-15);
                assert!((b[(k + 3, i)] - tau[k]).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn parallel_hexarotor_is_not_fully_actuated() {
        let s = Structure::sctr(&Vehicle::table_3_2(), 0.0, 0.0).unwrap();
        match Allocator::new(&s) {
            Err(AllocError::NotFullyActuated { inverse_condition }) => {
                assert!(inverse_condition < 1e-12)
            }
            other => panic!("expected NotFullyActuated, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_requests_are_errors() {
        let a = table();
        let w = Vector6::new(0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(a.allocate(&w), Err(AllocError::NonFinite));
        assert_eq!(a.allocate_saturating(&w), Err(AllocError::NonFinite));
        let w = Vector6::new(0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0);
        assert_eq!(a.unconstrained(&w), Err(AllocError::NonFinite));
    }

    #[test]
    fn saturation_names_the_first_bad_rotor() {
        let a = table();
        // Thrusts with rotor 3 (index 2) far above f_max and rotor 5 (index 4) below zero.
        let f = [1.0, 1.2, 4.5, 1.1, -0.5, 1.0];
        let w = a.wrench(&f);
        match a.allocate(&w) {
            Err(AllocError::Saturated { rotor, value }) => {
                assert_eq!(rotor, 2);
                assert!((value - 4.5).abs() < 1e-9);
            }
            other => panic!("expected Saturated, got {other:?}"),
        }
        let f = [1.0, 1.2, 1.5, 1.1, -0.5, 1.0];
        assert!(matches!(
            a.allocate(&a.wrench(&f)),
            Err(AllocError::Saturated { rotor: 4, .. })
        ));
    }

    #[test]
    fn hover_at_the_table_optimum() {
        let v = Vehicle::table_3_2();
        let h = table().hover();
        let each = v.mass * v.gravity / (6.0 * libm::cos(0.8148));
        for f in h.thrusts {
            assert!((f - each).abs() < 1e-12);
        }
        assert!((h.margin - each.min(v.f_max - each)).abs() < 1e-12);
        assert!(h.feasible());
        // The seed's constraint is active: mG / (3 cos γ) ≈ f_max.
        let m = seed_hover_margin(&v, 0.0, 0.8148).unwrap();
        assert!(m.abs() < 2e-3, "seed margin {m}");
        assert!(seed_hover_margin(&v, 0.0, 0.82).unwrap() < 0.0);
        assert!(seed_hover_margin(&v, 0.0, 0.81).unwrap() > 0.0);
        assert!(seed_hover_margin(&v, core::f64::consts::FRAC_PI_2, 0.0).is_none());
    }

    #[test]
    fn hover_infeasible_when_too_heavy() {
        let mut v = Vehicle::table_3_2();
        v.mass = 3.0;
        let h = hover(&Structure::sctr(&v, 0.0, 0.8148).unwrap()).unwrap();
        assert!(!h.feasible());
        assert!(h.margin < 0.0);
    }

    #[test]
    fn saturating_scales_force_and_keeps_torque() {
        let a = table();
        let h = a.hover();
        let w_hover = a.wrench(&h.thrusts);
        // Ask for three times the weight plus a small torque: force must shrink.
        let w = Vector6::new(0.5, -0.3, w_hover[2] * 3.0, 0.02, -0.01, 0.005);
        assert!(a.allocate(&w).is_err());
        let (f, rep) = a.allocate_saturating(&w).unwrap();
        assert!(!rep.is_exact() && !rep.clamped);
        assert_eq!(rep.torque_scale, 1.0);
        assert!(rep.force_scale > 0.0 && rep.force_scale < 1.0);
        let got = a.wrench(&f);
        for k in 0..3 {
            assert!((got[k] - rep.force_scale * w[k]).abs() < 1e-8);
            assert!((got[k + 3] - w[k + 3]).abs() < 1e-9);
        }
        for (i, fi) in f.iter().enumerate() {
            assert!(*fi >= a.f_min()[i] && *fi <= a.f_max()[i]);
        }
        // Maximal: a slightly larger force is out of bounds.
        let mut w2 = w * (rep.force_scale + 1e-6);
        w2.fixed_rows_mut::<3>(3).copy_from(&w.fixed_rows::<3>(3));
        assert!(a.allocate(&w2).is_err());
    }

    #[test]
    fn saturating_scales_torque_when_it_must() {
        let a = table();
        // A yaw torque far beyond what the rotors can give.
        let w = Vector6::new(0.0, 0.0, 6.0, 0.0, 0.0, 5.0);
        let (f, rep) = a.allocate_saturating(&w).unwrap();
        assert!(rep.torque_scale < 1.0 && rep.torque_scale > 0.0);
        assert!(!rep.clamped);
        let got = a.wrench(&f);
        assert!((got[5] - rep.torque_scale * 5.0).abs() < 1e-6);
        assert!((got[2] - rep.force_scale * 6.0).abs() < 1e-6);
        assert!(f.iter().all(|x| (0.0..=3.0).contains(x)));
        // Maximal: compare with an independent exact solution of the 2-D linear program
        // max t s.t. 0 ≤ s u + t v ≤ f_max, 0 ≤ s, t ≤ 1, by enumerating its vertices.
        let u = a.inverse() * Vector6::new(0.0, 0.0, 6.0, 0.0, 0.0, 0.0);
        let v = a.inverse() * Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 5.0);
        // Half-planes p·(s, t) ≤ c.
        let mut planes = [(0.0, 0.0, 0.0); 16];
        for i in 0..6 {
            planes[2 * i] = (u[i], v[i], 3.0);
            planes[2 * i + 1] = (-u[i], -v[i], 0.0);
        }
        planes[12] = (1.0, 0.0, 1.0);
        planes[13] = (-1.0, 0.0, 0.0);
        planes[14] = (0.0, 1.0, 1.0);
        planes[15] = (0.0, -1.0, 0.0);
        let mut best_t = f64::NEG_INFINITY;
        for (j, p) in planes.iter().enumerate() {
            for q in &planes[j + 1..] {
                let det = p.0 * q.1 - p.1 * q.0;
                if det.abs() < 1e-14 {
                    continue;
                }
                let s = (p.2 * q.1 - p.1 * q.2) / det;
                let t = (p.0 * q.2 - p.2 * q.0) / det;
                if planes.iter().all(|r| r.0 * s + r.1 * t <= r.2 + 1e-9) {
                    best_t = best_t.max(t);
                }
            }
        }
        assert!(
            (rep.torque_scale - best_t).abs() < 1e-8,
            "{} vs {best_t}",
            rep.torque_scale
        );
    }

    #[test]
    fn saturating_clamps_when_zero_is_infeasible() {
        let mut s = Structure::sctr(&Vehicle::table_3_2(), 0.0, 0.8148).unwrap();
        s.f_min = [0.5; 6];
        let a = Allocator::new(&s).unwrap();
        let (f, rep) = a.allocate_saturating(&Vector6::zeros()).unwrap();
        assert!(rep.clamped);
        assert_eq!(f, [0.5; 6]);
    }

    proptest! {
        #[test]
        fn allocation_round_trip(
            b in angle(), g in angle(),
            w in proptest::array::uniform6(-3.0..3.0f64),
        ) {
            let s = Structure::sctr(&Vehicle::table_3_2(), b, g).unwrap();
            let Ok(a) = Allocator::new(&s) else { return Ok(()); };
            prop_assume!(a.inverse_condition() > 1e-4);
            let w = Vector6::from_column_slice(&w);
            let f = a.unconstrained(&w).unwrap();
            let back = a.wrench(&f);
            prop_assert!((back - w).norm() < 1e-9 * (1.0 + w.norm()) / a.inverse_condition());
            prop_assert!((a.matrix() * a.inverse() - Matrix6::identity()).norm() < 1e-9 / a.inverse_condition());
        }

        #[test]
        fn saturating_is_exact_when_feasible_and_always_in_bounds(
            f in proptest::array::uniform6(-1.0..4.0f64),
            b in -0.5..0.5f64, g in 0.3..1.0f64,
        ) {
            let a = Allocator::new(&Structure::pctr(&Vehicle::table_3_2(), b, g).unwrap()).unwrap();
            let w = a.wrench(&f);
            let (out, rep) = a.allocate_saturating(&w).unwrap();
            prop_assert!(out.iter().all(|x| (0.0..=3.0).contains(x)));
            let inside = f.iter().all(|x| (0.0..=3.0).contains(x));
            if inside {
                prop_assert!(rep.is_exact());
                for i in 0..6 { prop_assert!((out[i] - f[i]).abs() < 1e-9); }
            } else {
                prop_assert!(!rep.is_exact());
            }
            // Whatever is delivered keeps the requested torque direction, scaled by t.
            let got = a.wrench(&out);
            let (gf, gt) = split_wrench(&got);
            let (wf, wt) = split_wrench(&w);
            prop_assert!((gt - wt * rep.torque_scale).norm() < 1e-6 * (1.0 + wt.norm()));
            prop_assert!((gf - wf * rep.force_scale).norm() < 1e-6 * (1.0 + wf.norm()));
        }
    }
}
