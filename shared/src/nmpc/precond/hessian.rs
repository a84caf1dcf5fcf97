//! The second-order term of the dynamics for the Newton model's stage Hessians.

use nalgebra::{Matrix3, Vector3, Vector6};

use super::super::model::{gravity_vjp_omega, Rollout};
use super::super::problem::Problem;
use super::block::{self, Block};
use crate::lie::step::StepHessian;
use crate::lie::twist::TwistMap;

/// The gravity term's vector-Jacobian product `(g_η, g_ω)` of [`gravity_vjp`].
pub(super) type GravityProducts = (Vector3<f64>, Vector3<f64>);

/// `∂/∂x_k [(∂x_{k+1}/∂x_k)ᵀλ_{k+1}]`: the second-order term of the dynamics at stage `k`
/// with co-state `λ_{k+1} = (lp, lv)`, a symmetric 12×12 matrix over `x = (ξ, η, v, ω)` as its
/// `(ψψ, ψV, VV)` blocks.
///
/// The Cayley step's part is exact (`step`, from [`cay_step_vjp_hessian`] with `lp`). The
/// gravity term `T·A(ω⊙)·r(η⊙)` (`r = R(η⊙)ᵀc`, `A` the linear block of the twist map) depends
/// on `(η, ω)` only; `grav` holds its vector-Jacobian product `(g_η, g_ω)` at the stage and
/// `∂r/∂η⊙`. Since `g_ω` is linear in `r`, the mixed block `∂g_ω/∂η⊙` is exact; the `ηη` and
/// `ωω` blocks come from forward differences (relative step `√ε`) of `g_η` (attitude only) and of
/// `g_ω` (a twist map at each shifted `ω⊙`). This matrix is a Hessian model for the
/// preconditioner; the gradient stays exact.
pub(super) fn lagrangian_hessian<const N: usize>(
    p: &Problem,
    ro: &Rollout<N>,
    k: usize,
    step: &StepHessian,
    lv: &Vector6<f64>,
    grav: Option<(&GravityProducts, &Matrix3<f64>)>,
) -> Option<(Block, Block, Block)> {
    let t = p.period;
    let (hpp, hpv, hvv) = step;
    let mut out = (
        block::from_matrix(hpp),
        block::from_matrix(hpv),
        block::from_matrix(hvv),
    );
    if let Some(((b0e, b0w), dr)) = grav {
        let psi = &ro.psi[k];
        let map = &ro.maps[k];
        let lvv = Vector3::new(lv[0], lv[1], lv[2]) * t;
        let eta = Vector3::new(psi[3], psi[4], psi[5]);
        // g_η = (∂r/∂η)ᵀ A·lvv: A·lvv does not depend on η.
        let a_l = map.linear_apply(&lvv);
        let (mut hee, mut hwe, mut hww) = ([[0.0f64; 3]; 3], [[0.0f64; 3]; 3], [[0.0f64; 3]; 3]);
        for c in 0..3 {
            let step = 1.5e-8 * (1.0 + libm::fabs(eta[c]));
            let mut e = eta;
            e[c] += step;
            let ge = super::super::problem::rot_t_act_vjp(&e, &p.gravity_ref, &a_l);
            // ∂g_ω/∂η_c = W⁻¹ G(η, ∂r/∂η_c)ᵀ lvv, exactly (g_ω is linear in r).
            let gw = gravity_vjp_omega(map, &dr.column(c).into(), &lvv);
            let mut tw = ro.twist[k];
            let step_w = 1.5e-8 * (1.0 + libm::fabs(tw[3 + c]));
            tw[3 + c] += step_w;
            let map_w = TwistMap::from_cayley(&tw, t).ok()?;
            let gww = gravity_vjp_omega(&map_w, &ro.grav_body[k], &lvv);
            for r in 0..3 {
                hee[r][c] = (ge[r] - b0e[r]) / step;
                hwe[r][c] = gw[r];
                hww[r][c] = (gww[r] - b0w[r]) / step_w;
            }
        }
        // (η, ω) sit at rows/columns 3..6 of the ψ and V blocks; the differenced blocks are
        // symmetrised.
        for r in 0..3 {
            for c in 0..3 {
                out.0[3 + r][3 + c] += 0.5 * (hee[r][c] + hee[c][r]);
                out.1[3 + r][3 + c] += hwe[c][r];
                out.2[3 + r][3 + c] += 0.5 * (hww[r][c] + hww[c][r]);
            }
        }
    }
    // Non-finite entries reach the gains of the next stage, which are checked.
    Some(out)
}

/// A 3×3 matrix as rows.
#[inline(always)]
pub(super) fn mat3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}
