//! One step of the Cayley-parametrised kinematics (5.5), (5.6) and its Jacobians.
//!
//! With the pose `g_k = Cay(ψ̂⊙_k)` and a Cayley twist `V⊙_k` held over one period `T`, the pose
//! after the period is `Cay(ψ̂⊙_k) Cay(V̂⊙_k T)`; this module gives its Cayley parameter
//! `ψ⊙_{k+1}` in closed form (5.4)-(5.6) and its exact derivatives.
//!
//! Notation used below: `ψ = [ξ; η]`, `V⊙ = [v; ω]`, `a = ωT`, `b = vT`, `d = 1 − ηᵀa`.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::sixvec::{join, split};
use super::so3::hat3;
use super::LieError;

/// Smallest accepted `|1 − η⊙ᵀω⊙T|` in [`cay_step`] (Remark 5.1). Below it the composed
/// rotation is within about `2·√(1e-9)` rad of a half turn and its Cayley parameter exceeds
/// roughly `‖η⊙‖·‖ω⊙T‖ / 1e-9`, so the step is rejected rather than returned as a huge number.
pub const STEP_DENOMINATOR_MIN: f64 = 1e-9;

/// `(ψ⊙_{k+1}, ∂ψ⊙_{k+1}/∂ψ⊙_k, ∂ψ⊙_{k+1}/∂V⊙_k)` from [`cay_step_jacobians`].
pub type StepJacobians = (Vector6<f64>, Matrix6<f64>, Matrix6<f64>);

/// `(H_ψψ, H_ψV, H_VV)` from [`cay_step_hessian`].
pub type StepHessian = (Matrix6<f64>, Matrix6<f64>, Matrix6<f64>);

/// `(ψ⊙_{k+1}, (∂ψ⊙_{k+1}/∂ψ⊙_k)ᵀλ, (∂ψ⊙_{k+1}/∂V⊙_k)ᵀλ)` from [`cay_step_vjp`].
pub type StepVjp = (Vector6<f64>, Vector6<f64>, Vector6<f64>);

/// Whether every entry of the vectors is finite, by one sum: NaN or an infinity makes it
/// non-finite (so does an overflowing sum of huge entries, which is as unusable).
#[inline]
fn all_finite(xs: &[&Vector6<f64>]) -> bool {
    xs.iter().map(|x| x.sum()).sum::<f64>().is_finite()
}

/// Denominator `d = 1 − ηᵀa` of (5.5)/(5.6), checked against [`STEP_DENOMINATOR_MIN`].
#[inline]
fn denominator(eta: &Vector3<f64>, a: &Vector3<f64>) -> Result<f64, LieError> {
    let d = 1.0 - eta.dot(a);
    if !d.is_finite() {
        return Err(LieError::NonFinite);
    }
    if libm::fabs(d) < STEP_DENOMINATOR_MIN {
        return Err(LieError::Singular);
    }
    Ok(d)
}

/// The quantities every derivative of the step starts from: `ξ, η`, `a = ωT`, `b = vT`,
/// `1/d` and the stepped `ξ', η'`.
#[derive(Clone, Copy)]
struct Step {
    xi: Vector3<f64>,
    eta: Vector3<f64>,
    a: Vector3<f64>,
    b: Vector3<f64>,
    inv_d: f64,
    xi1: Vector3<f64>,
    eta1: Vector3<f64>,
}

impl Step {
    #[inline(always)]
    fn new(psi_c: &Vector6<f64>, vc: &Vector6<f64>, t: f64) -> Result<Self, LieError> {
        let (xi, eta) = split(psi_c);
        let (v, w) = split(vc);
        let a = w * t;
        let b = v * t;
        let d = denominator(&eta, &a)?;
        let inv_d = 1.0 / d;
        let (n_xi, n_eta) = numerators(&xi, &eta, &a, &b);
        Ok(Step {
            xi,
            eta,
            a,
            b,
            inv_d,
            xi1: n_xi * inv_d,
            eta1: n_eta * inv_d,
        })
    }

    /// `(∂ψ'/∂ξ)ᵀλ, (∂ψ'/∂η)ᵀλ, (∂ψ'/∂v)ᵀλ, (∂ψ'/∂ω)ᵀλ` for the co-vector `lam` of `ψ'`.
    #[inline(always)]
    fn vjp(
        &self,
        t: f64,
        lam: &Vector6<f64>,
    ) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let Step {
            xi,
            eta,
            a,
            b,
            inv_d,
            xi1,
            eta1,
        } = *self;
        let (lx, le) = split(lam);
        let lx = lx * inv_d;
        let le = le * inv_d;
        // Scalars shared by several products.
        let a_lx = a.dot(&lx);
        let xi1_lx = xi1.dot(&lx);
        let eta1_le = eta1.dot(&le);
        let eta_lx = eta.dot(&lx);
        // (∂ξ'/∂ξ)ᵀ lx: (I − η aᵀ + â) lx
        let g_xi = lx - eta * a_lx + a.cross(&lx);
        // (∂ξ'/∂η)ᵀ lx + (∂η'/∂η)ᵀ le: (−ξ aᵀ − (aᵀb)I + b̂ + a ξ'ᵀ) lx + (I + â + a η'ᵀ) le
        let g_eta = -xi * a_lx - lx * a.dot(&b)
            + b.cross(&lx)
            + a * xi1_lx
            + le
            + a.cross(&le)
            + a * eta1_le;
        // (∂ξ'/∂v)ᵀ lx: T (I − a ηᵀ − η̂) lx
        let g_v = (lx - a * eta_lx - eta.cross(&lx)) * t;
        // (∂ξ'/∂ω)ᵀ lx + (∂η'/∂ω)ᵀ le: T[(−ξ̂ − (ηᵀξ)I − b ηᵀ + η ξ'ᵀ) lx + (I − η̂ + η η'ᵀ) le]
        let g_w = (-xi.cross(&lx) - lx * eta.dot(&xi) - b * eta_lx + eta * xi1_lx + le
            - eta.cross(&le)
            + eta * eta1_le)
            * t;
        (g_xi, g_eta, g_v, g_w)
    }
}

/// Numerators of (5.5) and (5.6) for `ψ = [ξ; η]`, `a = ωT`, `b = vT`.
#[inline]
fn numerators(
    xi: &Vector3<f64>,
    eta: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    // (I − a ηᵀ − â) ξ + (I − η aᵀ + η̂) b
    let n_xi = xi - a * eta.dot(xi) - a.cross(xi) + b - eta * a.dot(b) + eta.cross(b);
    // η + (I + η̂) a
    let n_eta = eta + a + eta.cross(a);
    (n_xi, n_eta)
}

/// One Cayley step (5.5), (5.6): `ψ⊙_{k+1} = Cay⁻¹(Cay(ψ̂⊙_k) Cay(V̂⊙_k T))∨`.
///
/// `psi_c` is the Cayley parameter of the pose (dimensionless rotation part, metres for the
/// translation part), `vc` the Cayley twist `[v⊙; ω⊙]` (m/s, 1/s) held over `t` seconds.
/// Errors: [`LieError::Singular`] when `|1 − η⊙ᵀω⊙T| < STEP_DENOMINATOR_MIN` (Remark 5.1),
/// [`LieError::NonFinite`] for non-finite inputs or results. A negative denominator (the
/// rotation passes a half turn during the step, Remark 5.2) is accepted.
pub fn cay_step(psi_c: &Vector6<f64>, vc: &Vector6<f64>, t: f64) -> Result<Vector6<f64>, LieError> {
    let (xi, eta) = split(psi_c);
    let (v, w) = split(vc);
    let a = w * t;
    let b = v * t;
    let d = denominator(&eta, &a)?;
    let (n_xi, n_eta) = numerators(&xi, &eta, &a, &b);
    let inv_d = 1.0 / d;
    let out = join(&(n_xi * inv_d), &(n_eta * inv_d));
    if all_finite(&[&out]) {
        Ok(out)
    } else {
        Err(LieError::NonFinite)
    }
}

/// One Cayley step with its Jacobians: returns `(ψ⊙_{k+1}, ∂ψ⊙_{k+1}/∂ψ⊙_k, ∂ψ⊙_{k+1}/∂V⊙_k)`.
///
/// Derived from (5.5), (5.6) by differentiating numerator and denominator; with
/// `ψ' = [ξ'; η']`:
/// - `∂ξ'/∂ξ = (I − aηᵀ − â)/d`, `∂ξ'/∂η = (−aξᵀ − (aᵀb)I − b̂ + ξ'aᵀ)/d`,
/// - `∂η'/∂η = (I − â + η'aᵀ)/d`, `∂η'/∂ξ = 0`,
/// - `∂ξ'/∂v = T(I − ηaᵀ + η̂)/d`, `∂ξ'/∂ω = T(ξ̂ − (ηᵀξ)I − ηbᵀ + ξ'ηᵀ)/d`,
/// - `∂η'/∂ω = T(I + η̂ + η'ηᵀ)/d`, `∂η'/∂v = 0`.
///
/// Errors as [`cay_step`].
pub fn cay_step_jacobians(
    psi_c: &Vector6<f64>,
    vc: &Vector6<f64>,
    t: f64,
) -> Result<StepJacobians, LieError> {
    let Step {
        xi,
        eta,
        a,
        b,
        inv_d,
        xi1,
        eta1,
    } = Step::new(psi_c, vc, t)?;
    let out = join(&xi1, &eta1);
    if !all_finite(&[&out]) {
        return Err(LieError::NonFinite);
    }
    let i3 = Matrix3::identity();
    let ha = hat3(&a);
    let d_xi_xi = (i3 - a * eta.transpose() - ha) * inv_d;
    let d_xi_eta = (-a * xi.transpose() - i3 * a.dot(&b) - hat3(&b) + xi1 * a.transpose()) * inv_d;
    let d_eta_eta = (i3 - ha + eta1 * a.transpose()) * inv_d;
    let ti = t * inv_d;
    let d_xi_v = (i3 - eta * a.transpose() + hat3(&eta)) * ti;
    let d_xi_w = (hat3(&xi) - i3 * eta.dot(&xi) - eta * b.transpose() + xi1 * eta.transpose()) * ti;
    let d_eta_w = (i3 + hat3(&eta) + eta1 * eta.transpose()) * ti;

    let mut jp = Matrix6::zeros();
    jp.fixed_view_mut::<3, 3>(0, 0).copy_from(&d_xi_xi);
    jp.fixed_view_mut::<3, 3>(0, 3).copy_from(&d_xi_eta);
    jp.fixed_view_mut::<3, 3>(3, 3).copy_from(&d_eta_eta);
    let mut jv = Matrix6::zeros();
    jv.fixed_view_mut::<3, 3>(0, 0).copy_from(&d_xi_v);
    jv.fixed_view_mut::<3, 3>(0, 3).copy_from(&d_xi_w);
    jv.fixed_view_mut::<3, 3>(3, 3).copy_from(&d_eta_w);
    if jp
        .as_slice()
        .iter()
        .chain(jv.as_slice())
        .all(|c| c.is_finite())
    {
        Ok((out, jp, jv))
    } else {
        Err(LieError::NonFinite)
    }
}

/// One Cayley step and the vector-Jacobian products of a co-vector `lam` (the adjoint of
/// `ψ⊙_{k+1}`): returns `(ψ⊙_{k+1}, (∂ψ⊙_{k+1}/∂ψ⊙_k)ᵀ lam, (∂ψ⊙_{k+1}/∂V⊙_k)ᵀ lam)`.
///
/// Same derivatives as [`cay_step_jacobians`], applied transposed without forming the
/// matrices (about a tenth of the arithmetic); this is the step of the NMPC's adjoint sweep.
pub fn cay_step_vjp(
    psi_c: &Vector6<f64>,
    vc: &Vector6<f64>,
    t: f64,
    lam: &Vector6<f64>,
) -> Result<StepVjp, LieError> {
    let step = Step::new(psi_c, vc, t)?;
    let (g_xi, g_eta, g_v, g_w) = step.vjp(t, lam);
    let (xi1, eta1) = (step.xi1, step.eta1);
    let out = join(&xi1, &eta1);
    let gp = join(&g_xi, &g_eta);
    let gv = join(&g_v, &g_w);
    if all_finite(&[&out, &gp, &gv]) {
        Ok((out, gp, gv))
    } else {
        Err(LieError::NonFinite)
    }
}

/// `(H_ψψ, H_ψV, H_VV)`: the Hessian of the scalar `lamᵀψ⊙_{k+1}(ψ⊙_k, V⊙_k)` in blocks over
/// `(ψ⊙_k, V⊙_k)` (the second-order term of the step in a Newton model), in closed form.
///
/// With `F = lamᵀn` (the numerators of (5.5), (5.6)), `f = F/d` and `∇d = (0, −a, 0, −η)`
/// over `z = (ξ, η, b, a)`: `∇²f = (∇²F − ∇f∇dᵀ − ∇d∇fᵀ − f∇²d)/d`, where `∇²d` is `−I` in the
/// `(η, a)` blocks and `∇²F` has the non-zero blocks (`λ = [l; m]`)
/// `F_ξη = −(lᵀa)I`, `F_ξa = −ηlᵀ − l̂`, `F_ηb = −laᵀ − l̂`, `F_ηa = −ξlᵀ − lbᵀ − m̂`,
/// `F_ba = −(lᵀη)I` and their transposes; `b = vT`, `a = ωT` scale the `V` rows and columns
/// by `T`. Errors as [`cay_step`].
pub fn cay_step_hessian(
    psi_c: &Vector6<f64>,
    vc: &Vector6<f64>,
    t: f64,
    lam: &Vector6<f64>,
) -> Result<StepHessian, LieError> {
    cay_step_vjp_hessian(psi_c, vc, t, lam).map(|(_, h)| h)
}

/// [`cay_step_vjp`] and [`cay_step_hessian`] from one set-up: what a Newton model's backward
/// sweep needs at each stage. Errors as [`cay_step`].
pub fn cay_step_vjp_hessian(
    psi_c: &Vector6<f64>,
    vc: &Vector6<f64>,
    t: f64,
    lam: &Vector6<f64>,
) -> Result<(StepVjp, StepHessian), LieError> {
    let step = Step::new(psi_c, vc, t)?;
    let Step {
        xi,
        eta,
        a,
        b,
        inv_d,
        xi1,
        eta1,
    } = step;
    let (l, m) = split(lam);
    let f = l.dot(&xi1) + m.dot(&eta1);
    // ∇f over z = (ξ, η, b, a): the vector-Jacobian product with the V part divided by T.
    let (g_xi, g_eta, g_v, g_w) = step.vjp(t, lam);
    let vjp = (join(&xi1, &eta1), join(&g_xi, &g_eta), join(&g_v, &g_w));
    if !all_finite(&[&vjp.0, &vjp.1, &vjp.2]) {
        return Err(LieError::NonFinite);
    }
    let (g_b, g_a) = (g_v / t, g_w / t);
    let i3 = Matrix3::identity();
    let hl = hat3(&l);
    // The non-zero blocks of d·∇²f over z; the (ξ, ξ), (ξ, b) and (b, b) blocks vanish.
    let xe = g_xi * a.transpose() - i3 * l.dot(&a);
    let ee = g_eta * a.transpose() + a * g_eta.transpose();
    let xa = g_xi * eta.transpose() - eta * l.transpose() - hl;
    let eb = a * g_b.transpose() - l * a.transpose() - hl;
    let ea = g_eta * eta.transpose() + a * g_a.transpose()
        - xi * l.transpose()
        - l * b.transpose()
        - hat3(&m)
        + i3 * f;
    let ba = g_b * eta.transpose() - i3 * l.dot(&eta);
    let aa = g_a * eta.transpose() + eta * g_a.transpose();
    // To (ψ, V) = (ξ, η, v, ω): b = vT and a = ωT scale the V rows and columns by T.
    let (s0, s1, s2) = (inv_d, t * inv_d, t * t * inv_d);
    let mut hpp = Matrix6::zeros();
    hpp.fixed_view_mut::<3, 3>(0, 3).copy_from(&(xe * s0));
    hpp.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(xe.transpose() * s0));
    hpp.fixed_view_mut::<3, 3>(3, 3).copy_from(&(ee * s0));
    let mut hpv = Matrix6::zeros();
    hpv.fixed_view_mut::<3, 3>(0, 3).copy_from(&(xa * s1));
    hpv.fixed_view_mut::<3, 3>(3, 0).copy_from(&(eb * s1));
    hpv.fixed_view_mut::<3, 3>(3, 3).copy_from(&(ea * s1));
    let mut hvv = Matrix6::zeros();
    hvv.fixed_view_mut::<3, 3>(0, 3).copy_from(&(ba * s2));
    hvv.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(ba.transpose() * s2));
    hvv.fixed_view_mut::<3, 3>(3, 3).copy_from(&(aa * s2));
    let out = [hpp, hpv, hvv];
    if out
        .iter()
        .all(|x| x.as_slice().iter().all(|c| c.is_finite()))
    {
        Ok((vjp, (out[0], out[1], out[2])))
    } else {
        Err(LieError::NonFinite)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Matrix4;
    use proptest::prelude::*;

    /// se(3) hat as a 4×4 matrix, `ψ = [ξ; η]`.
    pub(crate) fn hat6(x: &Vector6<f64>) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&hat3(&Vector3::new(x[3], x[4], x[5])));
        m[(0, 3)] = x[0];
        m[(1, 3)] = x[1];
        m[(2, 3)] = x[2];
        m
    }

    pub(crate) fn vee6(m: &Matrix4<f64>) -> Vector6<f64> {
        Vector6::new(
            m[(0, 3)],
            m[(1, 3)],
            m[(2, 3)],
            m[(2, 1)],
            m[(0, 2)],
            m[(1, 0)],
        )
    }

    /// Cay by the direct 4×4 formula (2.10).
    pub(crate) fn cay4(x: &Vector6<f64>) -> Matrix4<f64> {
        let h = hat6(x);
        (Matrix4::identity() - h).try_inverse().unwrap() * (Matrix4::identity() + h)
    }

    /// Cay⁻¹ by the direct 4×4 formula (2.10).
    pub(crate) fn cay_inv4(g: &Matrix4<f64>) -> Vector6<f64> {
        let i = Matrix4::identity();
        vee6(&((g + i).try_inverse().unwrap() * (g - i)))
    }

    pub(crate) fn v6(r: f64) -> impl Strategy<Value = Vector6<f64>> {
        proptest::array::uniform6(-r..r).prop_map(|a| Vector6::from_column_slice(&a))
    }

    fn rel(a: &Matrix6<f64>, b: &Matrix6<f64>) -> f64 {
        (a - b).norm() / (1.0 + b.norm())
    }

    /// Central finite differences of `f` at `x` (columns = d f / d x_j).
    pub(crate) fn fd6(f: impl Fn(&Vector6<f64>) -> Vector6<f64>, x: &Vector6<f64>) -> Matrix6<f64> {
        let mut j = Matrix6::zeros();
        for c in 0..6 {
            let h = 1e-6 * (1.0 + x[c].abs());
            let mut xp = *x;
            let mut xm = *x;
            xp[c] += h;
            xm[c] -= h;
            j.set_column(c, &((f(&xp) - f(&xm)) / (2.0 * h)));
        }
        j
    }

    proptest! {
        #[test]
        fn step_equals_direct_4x4(psi in v6(1.5), vc in v6(1.5), t in 0.01..0.5f64) {
            let g = cay4(&psi) * cay4(&(vc * t));
            let direct = cay_inv4(&g);
            match cay_step(&psi, &vc, t) {
                Ok(x) => prop_assert!((x - direct).norm() < 1e-9 * (1.0 + direct.norm()),
                                      "{x} vs {direct}"),
                Err(e) => prop_assert_eq!(e, LieError::Singular),
            }
        }

        #[test]
        fn step_jacobians_match_finite_differences(psi in v6(1.0), vc in v6(1.0),
                                                   t in 0.01..0.3f64) {
            let (x, jp, jv) = cay_step_jacobians(&psi, &vc, t).unwrap();
            prop_assert!((x - cay_step(&psi, &vc, t).unwrap()).norm() < 1e-15);
            let fp = fd6(|p| cay_step(p, &vc, t).unwrap(), &psi);
            let fv = fd6(|v| cay_step(&psi, v, t).unwrap(), &vc);
            prop_assert!(rel(&jp, &fp) < 1e-7, "{jp} vs {fp}");
            prop_assert!(rel(&jv, &fv) < 1e-7, "{jv} vs {fv}");
        }

        #[test]
        fn step_hessian_is_the_jacobian_of_the_vjp(psi in v6(1.0), vc in v6(1.0),
                                                   t in 0.01..0.3f64, lam in v6(2.0)) {
            let (vjp, (hpp, hpv, hvv)) = cay_step_vjp_hessian(&psi, &vc, t, &lam).unwrap();
            prop_assert_eq!(cay_step_hessian(&psi, &vc, t, &lam).unwrap(), (hpp, hpv, hvv));
            prop_assert_eq!(vjp, cay_step_vjp(&psi, &vc, t, &lam).unwrap());
            // Central differences of the exact vector-Jacobian product.
            let fpp = fd6(|p| cay_step_vjp(p, &vc, t, &lam).unwrap().1, &psi);
            let fvp = fd6(|v| cay_step_vjp(&psi, v, t, &lam).unwrap().1, &vc);
            let fvv = fd6(|v| cay_step_vjp(&psi, v, t, &lam).unwrap().2, &vc);
            prop_assert!(rel(&hpp, &fpp) < 1e-7, "{hpp} vs {fpp}");
            prop_assert!(rel(&hpv, &fvp) < 1e-7, "{hpv} vs {fvp}");
            prop_assert!(rel(&hvv, &fvv) < 1e-7, "{hvv} vs {fvv}");
            prop_assert!((hpp - hpp.transpose()).amax() < 1e-12 * (1.0 + hpp.amax()));
            prop_assert!((hvv - hvv.transpose()).amax() < 1e-12 * (1.0 + hvv.amax()));
        }

        #[test]
        fn step_vjp_is_transposed_jacobian(psi in v6(1.0), vc in v6(1.0), t in 0.01..0.3f64,
                                           lam in v6(2.0)) {
            let (x, jp, jv) = cay_step_jacobians(&psi, &vc, t).unwrap();
            let (y, gp, gv) = cay_step_vjp(&psi, &vc, t, &lam).unwrap();
            prop_assert!((x - y).norm() < 1e-15);
            prop_assert!((gp - jp.transpose() * lam).norm() < 1e-12 * (1.0 + gp.norm()));
            prop_assert!((gv - jv.transpose() * lam).norm() < 1e-12 * (1.0 + gv.norm()));
        }
    }

    #[test]
    fn singular_step_is_an_error() {
        // η = (1, 0, 0), ω T = (1, 0, 0): the composed rotation is a half turn.
        let psi = Vector6::new(0.1, 0.2, 0.3, 1.0, 0.0, 0.0);
        let vc = Vector6::new(0.0, 0.0, 0.0, 10.0, 0.0, 0.0);
        assert_eq!(cay_step(&psi, &vc, 0.1), Err(LieError::Singular));
        assert_eq!(
            cay_step_jacobians(&psi, &vc, 0.1).map(|r| r.0),
            Err(LieError::Singular)
        );
        let nan = Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(cay_step(&nan, &vc, 0.1), Err(LieError::NonFinite));
        // Past the half turn (denominator < 0, Remark 5.2) the step still matches 4×4 algebra.
        let vc2 = Vector6::new(0.3, 0.0, 0.1, 20.0, 1.0, 0.0);
        let x = cay_step(&psi, &vc2, 0.1).unwrap();
        let direct = cay_inv4(&(cay4(&psi) * cay4(&(vc2 * 0.1))));
        assert!((x - direct).norm() < 1e-10);
    }
}
