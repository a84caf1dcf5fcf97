//! Closed-loop integration of (4.2) on SE(3) × ℝ⁶ with a fourth-order Runge–Kutta–Munthe-Kaas
//! scheme, the running cost (4.5) integrated alongside.
//!
//! The pose is only ever updated by right multiplication with `exp(Ω̂)`, so it stays on SE(3)
//! to rounding; the scheme uses the truncated inverse left-trivialised differential of exp,
//! `dexp⁻¹_{−Ω}(ξ) ≈ ξ + ½[Ω, ξ] + (1/12)[Ω, [Ω, ξ]]`, which is enough for order four.

use nalgebra::{Matrix3, Vector3, Vector6};

use super::{geodesic::GeodesicPd, optimal::OptimalPd, AnalyticError, ErrorCoords};
use crate::lie::Se3;

/// A closed-loop vector field on SE(3) × ℝ⁶: the body acceleration `V̇` of (4.2) under a
/// feedback law, and the running cost it accrues.
pub trait ClosedLoopLaw {
    /// `(V̇, L)` at the pose `(rot, pos)` (body-to-world rotation; world position, m) and body
    /// twist `twist = [v; ω]` (m/s; rad/s): body acceleration (m/s², rad/s²) and cost rate.
    fn closed_loop(
        &self,
        rot: &Matrix3<f64>,
        pos: &Vector3<f64>,
        twist: &Vector6<f64>,
    ) -> Result<(Vector6<f64>, f64), AnalyticError>;
}

impl ClosedLoopLaw for OptimalPd {
    /// `V̇ = u_c* − u_ff` and the running cost `L` of (4.5).
    fn closed_loop(
        &self,
        rot: &Matrix3<f64>,
        pos: &Vector3<f64>,
        twist: &Vector6<f64>,
    ) -> Result<(Vector6<f64>, f64), AnalyticError> {
        let out = self.evaluate(rot, pos, twist)?;
        Ok((out.accel, out.stage_cost))
    }
}

impl ClosedLoopLaw for GeodesicPd {
    /// `V̇ = −[K_v Rᵀp; K_ω ψ] − K_d V`; this law carries no cost (rate 0).
    fn closed_loop(
        &self,
        rot: &Matrix3<f64>,
        pos: &Vector3<f64>,
        twist: &Vector6<f64>,
    ) -> Result<(Vector6<f64>, f64), AnalyticError> {
        if !twist.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        let coords = ErrorCoords::from_pose(rot, pos)?;
        Ok((self.acceleration(&coords, twist), 0.0))
    }
}

/// A state of the closed loop: pose, body twist, elapsed time and accumulated cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosedLoopState {
    /// Body-to-world rotation `R`.
    pub rot: Matrix3<f64>,
    /// World position `p` (m).
    pub pos: Vector3<f64>,
    /// Body twist `V = [v; ω]` (m/s; rad/s).
    pub twist: Vector6<f64>,
    /// Elapsed time (s).
    pub time: f64,
    /// Accumulated running cost `∫L dt` since the start.
    pub cost: f64,
}

/// `g · exp(ψ̂)` for `g = (rot, pos)` and `ψ = [ξ; η]` (2.7).
fn compose_exp(
    rot: &Matrix3<f64>,
    pos: &Vector3<f64>,
    psi: &Vector6<f64>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let g = Se3::new(*rot, *pos).compose(&Se3::exp(psi));
    (g.rot, g.pos)
}

/// `ad_Ω ξ = [η_Ω × ξ_ξ + ξ_Ω × η_ξ; η_Ω × η_ξ]` for `[linear; angular]` vectors.
fn ad(om: &Vector6<f64>, x: &Vector6<f64>) -> Vector6<f64> {
    let a = om.fixed_rows::<3>(0).into_owned();
    let b = om.fixed_rows::<3>(3).into_owned();
    let c = x.fixed_rows::<3>(0).into_owned();
    let d = x.fixed_rows::<3>(3).into_owned();
    let l = b.cross(&c) + a.cross(&d);
    let r = b.cross(&d);
    Vector6::new(l.x, l.y, l.z, r.x, r.y, r.z)
}

fn dexp_inv_neg(om: &Vector6<f64>, x: &Vector6<f64>) -> Vector6<f64> {
    let a1 = ad(om, x);
    x + a1 * 0.5 + ad(om, &a1) * (1.0 / 12.0)
}

impl ClosedLoopState {
    /// The state at time 0 with zero accumulated cost.
    pub fn new(rot: Matrix3<f64>, pos: Vector3<f64>, twist: Vector6<f64>) -> Self {
        Self {
            rot,
            pos,
            twist,
            time: 0.0,
            cost: 0.0,
        }
    }

    /// One fourth-order Runge–Kutta–Munthe-Kaas step of length `h > 0` (s) under `law`.
    ///
    /// Errors: [`AnalyticError::NotPositive`] for `h ≤ 0`, [`AnalyticError::NonFinite`] for a
    /// non-finite `h` or state, and whatever the law reports at a stage.
    pub fn step<L: ClosedLoopLaw>(&self, law: &L, h: f64) -> Result<Self, AnalyticError> {
        if !h.is_finite() {
            return Err(AnalyticError::NonFinite);
        }
        if h <= 0.0 {
            return Err(AnalyticError::NotPositive);
        }
        let (r, p, v) = (&self.rot, &self.pos, &self.twist);
        let (f1, l1) = law.closed_loop(r, p, v)?;
        let k1 = *v;

        let o2 = k1 * (0.5 * h);
        let (r2, p2) = compose_exp(r, p, &o2);
        let v2 = v + f1 * (0.5 * h);
        let (f2, l2) = law.closed_loop(&r2, &p2, &v2)?;
        let k2 = dexp_inv_neg(&o2, &v2);

        let o3 = k2 * (0.5 * h);
        let (r3, p3) = compose_exp(r, p, &o3);
        let v3 = v + f2 * (0.5 * h);
        let (f3, l3) = law.closed_loop(&r3, &p3, &v3)?;
        let k3 = dexp_inv_neg(&o3, &v3);

        let o4 = k3 * h;
        let (r4, p4) = compose_exp(r, p, &o4);
        let v4 = v + f3 * h;
        let (f4, l4) = law.closed_loop(&r4, &p4, &v4)?;
        let k4 = dexp_inv_neg(&o4, &v4);

        let om = (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
        let (rot, pos) = compose_exp(r, p, &om);
        let twist = v + (f1 + (f2 + f3) * 2.0 + f4) * (h / 6.0);
        let cost = self.cost + (l1 + 2.0 * (l2 + l3) + l4) * (h / 6.0);
        let next = Self {
            rot,
            pos,
            twist,
            time: self.time + h,
            cost,
        };
        let finite = next
            .rot
            .iter()
            .chain(next.pos.iter())
            .chain(next.twist.iter())
            .all(|x| x.is_finite())
            && next.cost.is_finite();
        if finite {
            Ok(next)
        } else {
            Err(AnalyticError::NonFinite)
        }
    }
}
