//! Cayley twist and Cayley acceleration maps (docs/design.md, "Cayley twist", "Cayley acceleration")
//! with their inverses and Jacobians.
//!
//! For a body twist `V = [v; ω]` (m/s, rad/s) held over a period `T` (s), the Cayley twist is
//! `V⊙ = Cay⁻¹(exp(V̂T))∨ / T`, so that one Cayley step (5.7) with `V⊙` reproduces the
//! exponential-map integration (5.2) exactly. By (2.11), (2.12) at `η = ωT`, `θ = ‖η‖`:
//! `ω⊙ = t(θ)·ω` and `v⊙ = A(η)·v` with `t(θ) = tan(θ/2)/θ` and
//! `A(η) = t·I + c₂·ηηᵀ`, `c₂ = (½ − t)/θ²` (the printed (2.11) rewritten with `η̂² = ηηᵀ − θ²I`).
//!
//! The Cayley acceleration is `u⊙ = J(V)·u` with `J = ∂V⊙/∂V`, block upper triangular:
//! `J = [A(η), T·G(η, v); 0, W(η)]`, `W = t·I + c₃·ηηᵀ` (5.12) and `G(η, v) = ∂(A(η)v)/∂η`
//! (the matrix `B` of (5.11), times `T` because the blocks are evaluated at `ωT`).
//!
//! All scalar coefficients are evaluated by Taylor series below [`SERIES_ANGLE`], so every map
//! is smooth through `ω = 0` (no 0/0). Physical twists with `‖ωT‖ ≥ π − HALF_TURN_MARGIN` are
//! rejected with [`LieError::Singular`]; maps that start from a Cayley twist are total for
//! finite input (any finite `ω⊙` corresponds to `‖ωT‖ < π`).

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::sixvec::{finite as finite6, join, split};
use super::LieError;

/// Physical twists whose rotation over one period, `‖ωT‖`, is at least `π − HALF_TURN_MARGIN`
/// rad are rejected: there `tan(‖ωT‖/2)` exceeds about `2/HALF_TURN_MARGIN`.
pub const HALF_TURN_MARGIN: f64 = 1e-6;

/// Below this rotation angle `θ = ‖ωT‖` (rad) the coefficient functions use their Taylor series.
pub const SERIES_ANGLE: f64 = 0.5;

/// Taylor coefficients in `θ²` of the scalar functions (from the series of `tan`).
const SER_T: [f64; 10] = [
    0.5,
    0.041666666666666664,
    0.004166666666666667,
    0.00042162698412698415,
    4.271384479717813e-05,
    4.327751723585057e-06,
    4.384921919644142e-07,
    4.4428539643900096e-08,
    4.501552131237686e-09,
    4.5610258911810394e-10,
];
const SER_C2: [f64; 10] = [
    -0.041666666666666664,
    -0.004166666666666667,
    -0.00042162698412698415,
    -4.271384479717813e-05,
    -4.327751723585057e-06,
    -4.384921919644142e-07,
    -4.4428539643900096e-08,
    -4.501552131237686e-09,
    -4.5610258911810394e-10,
    -4.6212854179999594e-11,
];
const SER_C3: [f64; 10] = [
    0.08333333333333333,
    0.016666666666666666,
    0.002529761904761905,
    0.00034171075837742505,
    4.327751723585057e-05,
    5.26190630357297e-06,
    6.219995550146013e-07,
    7.202483409980297e-08,
    8.20984660412587e-09,
    9.242570835999919e-10,
];
const SER_C4: [f64; 10] = [
    -0.008333333333333333,
    -0.0016865079365079366,
    -0.00025628306878306876,
    -3.462201378868046e-05,
    -4.384921919644142e-06,
    -5.331424757268011e-07,
    -6.302172983732761e-08,
    -7.297641425889663e-09,
    -8.318313752399926e-10,
    -9.364682169751367e-11,
];
const SER_C5: [f64; 10] = [
    0.03333333333333333,
    0.01011904761904762,
    0.00205026455026455,
    0.00034622013788680457,
    5.2619063035729704e-05,
    7.463994660175216e-06,
    1.0083476773972417e-06,
    1.3135754566601393e-07,
    1.6636627504799852e-08,
    2.0602300773453007e-09,
];
const SER_C6: [f64; 10] = [
    -0.003373015873015873,
    -0.001025132275132275,
    -0.00020773208273208274,
    -3.5079375357153136e-05,
    -5.331424757268012e-06,
    -7.562607580479313e-07,
    -1.0216697996245529e-07,
    -1.3309302003839882e-08,
    -1.6856427905552458e-09,
    -2.0874495001151396e-10,
];

/// Below this `θ²` five series terms reach rounding (the sixth is below 1e-13 relative).
const SHORT_SERIES_TH2: f64 = 0.01;

#[inline]
fn horner(c: &[f64; 10], x: f64, terms: usize) -> f64 {
    c[..terms].iter().rev().fold(0.0, |acc, &ci| acc * x + ci)
}

/// Scalar coefficient functions of the twist maps at one rotation angle `θ = ‖ωT‖`:
/// `t = tan(θ/2)/θ`, `s = (tθ)' = 1/(1 + cos θ)`, `c₂ = (½ − t)/θ²`, `c₃ = t'/θ`,
/// `c₄ = c₂'/θ`, `c₅ = c₃'/θ`, `c₆ = c₄'/θ` (primes: d/dθ).
#[derive(Debug, Clone, Copy)]
struct Coeffs {
    t: f64,
    s: f64,
    c2: f64,
    c3: f64,
    c4: f64,
    c5: f64,
    c6: f64,
}

impl Coeffs {
    /// From the angle `theta` (rad, `0 ≤ θ < π`) and `rho = tan(θ/2)`.
    fn new(theta: f64, rho: f64) -> Self {
        if theta < SERIES_ANGLE {
            Self::series(theta)
        } else {
            Self::closed(theta, rho)
        }
    }

    /// Taylor series in `θ²` (accurate to rounding for `θ ≤ SERIES_ANGLE`).
    fn series(theta: f64) -> Self {
        let th2 = theta * theta;
        Self::series_terms(th2, if th2 < SHORT_SERIES_TH2 { 5 } else { 10 })
    }

    /// The series truncated to `terms` terms.
    fn series_terms(th2: f64, terms: usize) -> Self {
        let t = horner(&SER_T, th2, terms);
        let c3 = horner(&SER_C3, th2, terms);
        Coeffs {
            t,
            s: t + c3 * th2,
            c2: horner(&SER_C2, th2, terms),
            c3,
            c4: horner(&SER_C4, th2, terms),
            c5: horner(&SER_C5, th2, terms),
            c6: horner(&SER_C6, th2, terms),
        }
    }

    /// Closed forms from `θ` and `ρ = tan(θ/2)` (cancellation-prone for small `θ`).
    fn closed(theta: f64, rho: f64) -> Self {
        let th2 = theta * theta;
        let q = 1.0 + rho * rho;
        let t = rho / theta;
        let s = 0.5 * q;
        // s'/θ with s' = sin θ · s², sin θ = 2ρ/(1 + ρ²).
        let ds_over_theta = 0.5 * rho * q / theta;
        let c2 = (0.5 - t) / th2;
        let c3 = (s - t) / th2;
        let c4 = -(c3 + 2.0 * c2) / th2;
        let c5 = (ds_over_theta - 3.0 * c3) / th2;
        let c6 = -(c5 + 4.0 * c4) / th2;
        Coeffs {
            t,
            s,
            c2,
            c3,
            c4,
            c5,
            c6,
        }
    }
}

#[inline]
fn outer(a: &Vector3<f64>, b: &Vector3<f64>) -> Matrix3<f64> {
    a * b.transpose()
}

/// The twist maps evaluated at one twist and period: holds the physical twist `V = [v; ω]`,
/// `η = ωT` and the scalar coefficients, so that `V⊙`, `J(V)`, `J(V)⁻¹` and the derivatives of
/// `J(V)a` can be applied without recomputing transcendental functions.
#[derive(Debug, Clone, Copy)]
pub struct TwistMap {
    v: Vector3<f64>,
    w: Vector3<f64>,
    eta: Vector3<f64>,
    period: f64,
    k: Coeffs,
}

impl TwistMap {
    /// All fields zero: not a map of any twist, only a placeholder for storage that is written
    /// before it is read (a workspace built at compile time).
    pub(crate) const PLACEHOLDER: TwistMap = {
        const Z: Vector3<f64> = Vector3::new(0.0, 0.0, 0.0);
        TwistMap {
            v: Z,
            w: Z,
            eta: Z,
            period: 0.0,
            k: Coeffs {
                t: 0.0,
                s: 0.0,
                c2: 0.0,
                c3: 0.0,
                c4: 0.0,
                c5: 0.0,
                c6: 0.0,
            },
        }
    };
}

impl Default for TwistMap {
    /// The map at the zero twist for a period of 1 s.
    fn default() -> Self {
        TwistMap {
            v: Vector3::zeros(),
            w: Vector3::zeros(),
            eta: Vector3::zeros(),
            period: 1.0,
            k: Coeffs::series(0.0),
        }
    }
}

impl TwistMap {
    /// At a physical body twist `v = [v; ω]` (m/s, rad/s) held over `t` s.
    /// Errors: [`LieError::NonFinite`] for non-finite input or `t ≤ 0`;
    /// [`LieError::Singular`] when `‖ωT‖ ≥ π − HALF_TURN_MARGIN`.
    pub fn from_physical(v: &Vector6<f64>, t: f64) -> Result<Self, LieError> {
        if !(t > 0.0 && t.is_finite() && finite6(v)) {
            return Err(LieError::NonFinite);
        }
        let (lin, w) = split(v);
        let eta = w * t;
        let theta = eta.norm();
        if theta >= core::f64::consts::PI - HALF_TURN_MARGIN {
            return Err(LieError::Singular);
        }
        let rho = libm::tan(0.5 * theta);
        Ok(TwistMap {
            v: lin,
            w,
            eta,
            period: t,
            k: Coeffs::new(theta, rho),
        })
    }

    /// At the physical twist whose Cayley twist is `vc = [v⊙; ω⊙]` (m/s, 1/s) for period `t` s
    /// (`V = log(Cay(V̂⊙T))∨/T`). Total for finite input with `t > 0` (any finite `ω⊙` is a
    /// rotation of less than a half turn); errors with [`LieError::NonFinite`] otherwise.
    pub fn from_cayley(vc: &Vector6<f64>, t: f64) -> Result<Self, LieError> {
        if !(t > 0.0 && t.is_finite() && finite6(vc)) {
            return Err(LieError::NonFinite);
        }
        let (lin_c, w_c) = split(vc);
        let eta_c = w_c * t;
        let rho = eta_c.norm();
        if !rho.is_finite() {
            return Err(LieError::NonFinite);
        }
        let theta = 2.0 * libm::atan(rho);
        let k = Coeffs::new(theta, rho);
        let inv_t = 1.0 / k.t;
        let w = w_c * inv_t;
        let eta = w * t;
        // v = A⁻¹ v⊙ with A⁻¹ = (1/t) I − (2 c₂ / t) ηηᵀ.
        let lin = (lin_c - eta * (2.0 * k.c2 * eta.dot(&lin_c))) * inv_t;
        let m = TwistMap {
            v: lin,
            w,
            eta,
            period: t,
            k,
        };
        if finite6(&m.physical()) {
            Ok(m)
        } else {
            Err(LieError::NonFinite)
        }
    }

    /// The physical twist `V = [v; ω]`.
    pub fn physical(&self) -> Vector6<f64> {
        join(&self.v, &self.w)
    }

    /// The Cayley twist `V⊙ = [A(ωT)v; t·ω]`.
    pub fn cayley(&self) -> Vector6<f64> {
        join(&self.apply_a(&self.v), &(self.w * self.k.t))
    }

    #[inline]
    fn apply_a(&self, x: &Vector3<f64>) -> Vector3<f64> {
        x * self.k.t + self.eta * (self.k.c2 * self.eta.dot(x))
    }

    #[inline]
    fn apply_a_inv(&self, x: &Vector3<f64>) -> Vector3<f64> {
        (x - self.eta * (2.0 * self.k.c2 * self.eta.dot(x))) / self.k.t
    }

    #[inline]
    fn apply_w(&self, x: &Vector3<f64>) -> Vector3<f64> {
        x * self.k.t + self.eta * (self.k.c3 * self.eta.dot(x))
    }

    #[inline]
    fn apply_w_inv(&self, x: &Vector3<f64>) -> Vector3<f64> {
        // W⁻¹ = (1/t) I − c₃/(s t) ηηᵀ.
        (x - self.eta * (self.k.c3 / self.k.s * self.eta.dot(x))) / self.k.t
    }

    /// `G(η, p)·x = ∂(A(η)p)/∂η · x`.
    #[inline]
    fn apply_g(&self, p: &Vector3<f64>, x: &Vector3<f64>) -> Vector3<f64> {
        let k = &self.k;
        let e = &self.eta;
        let ep = e.dot(p);
        let ex = e.dot(x);
        p * (k.c3 * ex) + x * (k.c2 * ep) + e * (k.c2 * p.dot(x) + k.c4 * ep * ex)
    }

    /// `G(η, p)` as a matrix.
    fn g_matrix(&self, p: &Vector3<f64>) -> Matrix3<f64> {
        let k = &self.k;
        let e = &self.eta;
        let ep = e.dot(p);
        outer(p, e) * k.c3
            + Matrix3::identity() * (k.c2 * ep)
            + outer(e, p) * k.c2
            + outer(e, e) * (k.c4 * ep)
    }

    /// The Cayley acceleration `u⊙ = J(V)·u` (5.11), (5.12), without forming `J`.
    pub fn cayley_accel(&self, u: &Vector6<f64>) -> Vector6<f64> {
        let (ut, ur) = split(u);
        let top = self.apply_a(&ut) + self.apply_g(&self.v, &ur) * self.period;
        join(&top, &self.apply_w(&ur))
    }

    /// The physical acceleration `u = J(V)⁻¹·u⊙` (inverse of (5.11), (5.12)) by block
    /// back-substitution.
    pub fn physical_accel(&self, uc: &Vector6<f64>) -> Vector6<f64> {
        let (ct, cr) = split(uc);
        let ur = self.apply_w_inv(&cr);
        let ut = self.apply_a_inv(&(ct - self.apply_g(&self.v, &ur) * self.period));
        join(&ut, &ur)
    }

    /// `J(V) = ∂V⊙/∂V`.
    pub fn accel_matrix(&self) -> Matrix6<f64> {
        let k = &self.k;
        let ee = outer(&self.eta, &self.eta);
        let i3 = Matrix3::identity();
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(i3 * k.t + ee * k.c2));
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(self.g_matrix(&self.v) * self.period));
        j.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(i3 * k.t + ee * k.c3));
        j
    }

    /// `J(V)⁻¹ = [A⁻¹, −T·A⁻¹ G W⁻¹; 0, W⁻¹]` in closed form.
    pub fn accel_matrix_inv(&self) -> Matrix6<f64> {
        let k = &self.k;
        let ee = outer(&self.eta, &self.eta);
        let i3 = Matrix3::identity();
        let inv_t = 1.0 / k.t;
        let a_inv = i3 * inv_t - ee * (2.0 * k.c2 * inv_t);
        let w_inv = i3 * inv_t - ee * (k.c3 / (k.s * k.t));
        let top_right = -(a_inv * self.g_matrix(&self.v) * w_inv) * self.period;
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&a_inv);
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&top_right);
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&w_inv);
        j
    }

    /// `∂(J(V)·a)/∂V` for a fixed six-vector `a` (the derivative of the Cayley image of a
    /// fixed physical acceleration, e.g. gravity, with respect to the twist).
    pub fn accel_dir_jacobian(&self, a: &Vector6<f64>) -> Matrix6<f64> {
        let k = &self.k;
        let e = &self.eta;
        let tp = self.period;
        let (av, aw) = split(a);
        let i3 = Matrix3::identity();
        let ee = outer(e, e);
        let ea = e.dot(&aw);
        let ev = e.dot(&self.v);
        let va = self.v.dot(&aw);
        // H(a) = ∂(G(η, v)a)/∂v.
        let h = i3 * (k.c3 * ea) + outer(&aw, e) * k.c2 + outer(e, &aw) * k.c2 + ee * (k.c4 * ea);
        // K(v, a) = ∂(G(η, v)a)/∂η.
        let vv = &self.v;
        let kk = outer(vv, e) * (k.c5 * ea)
            + outer(vv, &aw) * k.c3
            + outer(&aw, e) * (k.c4 * ev)
            + outer(&aw, vv) * k.c2
            + ee * (k.c4 * va + k.c6 * ev * ea)
            + i3 * (k.c2 * va + k.c4 * ev * ea)
            + outer(e, vv) * (k.c4 * ea)
            + outer(e, &aw) * (k.c4 * ev);
        // L(a) = ∂(W(η)a)/∂η.
        let l = outer(&aw, e) * k.c3 + ee * (k.c5 * ea) + i3 * (k.c3 * ea) + outer(e, &aw) * k.c3;
        let mut d = Matrix6::zeros();
        d.fixed_view_mut::<3, 3>(0, 0).copy_from(&(h * tp));
        d.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&((self.g_matrix(&av) + kk * tp) * tp));
        d.fixed_view_mut::<3, 3>(3, 3).copy_from(&(l * tp));
        d
    }

    /// `∂(J(V)·[a_v; 0])/∂ω` applied from the left by the co-vector `lam_v` (the only non-zero
    /// block of [`Self::accel_dir_jacobian`] for an acceleration with no angular part, e.g.
    /// gravity): returns `(T·G(η, a_v))ᵀ lam_v`.
    pub fn linear_accel_dir_vjp(&self, a_v: &Vector3<f64>, lam_v: &Vector3<f64>) -> Vector3<f64> {
        // G(η, p)ᵀ y = c₃ η (pᵀy) + c₂ (ηᵀp) y + c₂ p (ηᵀy) + c₄ (ηᵀp)(ηᵀy) η
        let k = &self.k;
        let e = &self.eta;
        let ep = e.dot(a_v);
        let ey = e.dot(lam_v);
        (e * (k.c3 * a_v.dot(lam_v) + k.c4 * ep * ey) + lam_v * (k.c2 * ep) + a_v * (k.c2 * ey))
            * self.period
    }

    /// `T·G(η, a_v)`: the block `∂(J(V)[a_v; 0])/∂ω` of [`Self::accel_dir_jacobian`].
    pub fn linear_accel_dir_matrix(&self, a_v: &Vector3<f64>) -> Matrix3<f64> {
        self.g_matrix(a_v) * self.period
    }

    /// The linear block `A(ωT)` of `J(V)` (symmetric).
    pub fn linear_matrix(&self) -> Matrix3<f64> {
        Matrix3::identity() * self.k.t + outer(&self.eta, &self.eta) * self.k.c2
    }

    /// `W(η)⁻¹ = ∂ω/∂ω⊙`, the inverse of the angular block of `J(V)` (symmetric).
    pub fn angular_inv_matrix(&self) -> Matrix3<f64> {
        (Matrix3::identity() - outer(&self.eta, &self.eta) * (self.k.c3 / self.k.s)) / self.k.t
    }

    /// `W(η)⁻ᵀ x = W(η)⁻¹ x` (symmetric): the transpose of `∂ω/∂ω⊙`.
    pub fn angular_inv_apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.apply_w_inv(x)
    }

    /// The linear block `A(ωT)·x` (the Cayley image of a purely linear acceleration).
    pub fn linear_apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.apply_a(x)
    }
}

/// The Cayley twist `V⊙ = Cay⁻¹(exp(V̂T))∨ / T` of a physical body twist `v = [v; ω]` held over
/// `t` s: `ω⊙ = tan(‖ωT‖/2)/‖ωT‖·ω`, `v⊙ = A(ωT)v` ((2.11), (2.12) with `ψ = VT`); `≈ V/2`
/// near zero. Errors as [`TwistMap::from_physical`].
pub fn cayley_twist(v: &Vector6<f64>, t: f64) -> Result<Vector6<f64>, LieError> {
    Ok(TwistMap::from_physical(v, t)?.cayley())
}

/// The physical twist `V = log(Cay(V̂⊙T))∨ / T` of a Cayley twist `vc` for period `t` s; the
/// inverse of [`cayley_twist`]. Total for finite `vc` and `t > 0`; for other input (which has no
/// meaning) it returns the zero twist.
pub fn physical_twist(vc: &Vector6<f64>, t: f64) -> Vector6<f64> {
    match TwistMap::from_cayley(vc, t) {
        Ok(m) => m.physical(),
        Err(_) => Vector6::zeros(),
    }
}

/// The Cayley acceleration matrix `J(V) = ∂V⊙/∂V` at the physical twist `v` (docs/design.md
/// "Cayley acceleration"; blocks (5.11), (5.12) at `ωT`). Errors as [`TwistMap::from_physical`].
pub fn cayley_accel_matrix(v: &Vector6<f64>, t: f64) -> Result<Matrix6<f64>, LieError> {
    Ok(TwistMap::from_physical(v, t)?.accel_matrix())
}

/// `J(V)⁻¹` in closed form (block back-substitution). Errors as [`TwistMap::from_physical`].
pub fn cayley_accel_matrix_inv(v: &Vector6<f64>, t: f64) -> Result<Matrix6<f64>, LieError> {
    Ok(TwistMap::from_physical(v, t)?.accel_matrix_inv())
}

/// The physical acceleration `u = J(V)⁻¹ u⊙` (m/s², rad/s²) from a Cayley acceleration `u_c`
/// at the physical twist `v` (section 5.2). Errors as [`TwistMap::from_physical`].
pub fn physical_accel(
    v: &Vector6<f64>,
    t: f64,
    u_c: &Vector6<f64>,
) -> Result<Vector6<f64>, LieError> {
    let u = TwistMap::from_physical(v, t)?.physical_accel(u_c);
    if finite6(&u) {
        Ok(u)
    } else {
        Err(LieError::NonFinite)
    }
}

/// The Cayley acceleration `u⊙ = J(V) u` of a physical acceleration `u` at the twist `v`.
/// Errors as [`TwistMap::from_physical`].
pub fn cayley_accel(v: &Vector6<f64>, t: f64, u: &Vector6<f64>) -> Result<Vector6<f64>, LieError> {
    let uc = TwistMap::from_physical(v, t)?.cayley_accel(u);
    if finite6(&uc) {
        Ok(uc)
    } else {
        Err(LieError::NonFinite)
    }
}

/// `∂(J(V)a)/∂V` for a fixed vector `a` at the physical twist `v` (used for the gradient of
/// the gravity term). Errors as [`TwistMap::from_physical`].
pub fn cayley_accel_dir_jacobian(
    v: &Vector6<f64>,
    t: f64,
    a: &Vector6<f64>,
) -> Result<Matrix6<f64>, LieError> {
    Ok(TwistMap::from_physical(v, t)?.accel_dir_jacobian(a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::step::cay_step;
    use crate::lie::step::tests::{cay4, cay_inv4, fd6, hat6, v6};
    use nalgebra::Matrix4;
    use proptest::prelude::*;

    /// Matrix exponential of `V̂` by scaling and squaring of the Taylor series (independent of
    /// any closed form).
    fn exp4(v: &Vector6<f64>) -> Matrix4<f64> {
        let m = hat6(v) / 1024.0;
        let mut term = Matrix4::identity();
        let mut sum = Matrix4::identity();
        for k in 1..20 {
            term = term * m / k as f64;
            sum += term;
        }
        for _ in 0..10 {
            sum = sum * sum;
        }
        sum
    }

    fn rel(a: &Matrix6<f64>, b: &Matrix6<f64>) -> f64 {
        (a - b).norm() / (1.0 + b.norm())
    }

    /// Twists whose rotation over `t` is below `max_angle`, including exactly zero and tiny
    /// angular velocities (series branch).
    fn twist(max_angle: f64) -> impl Strategy<Value = (Vector6<f64>, f64)> {
        (v6(2.0), 0.01..0.5f64, 0..4usize, 0.0..1.0f64).prop_map(move |(mut v, t, kind, r)| {
            let w = Vector3::new(v[3], v[4], v[5]);
            let n = w.norm().max(1e-300);
            let angle = match kind {
                0 => 0.0,
                1 => 1e-7 * r,
                2 => SERIES_ANGLE * (0.9 + 0.2 * r),
                _ => max_angle * r,
            };
            let w = w * (angle / (n * t));
            v[3] = w.x;
            v[4] = w.y;
            v[5] = w.z;
            (v, t)
        })
    }

    proptest! {
        #[test]
        fn cayley_twist_is_cay_inv_of_exp((v, t) in twist(3.0)) {
            let vc = cayley_twist(&v, t).unwrap();
            let direct = cay_inv4(&exp4(&(v * t))) / t;
            prop_assert!((vc - direct).norm() < 1e-9 * (1.0 + direct.norm()), "{vc} {direct}");
        }

        #[test]
        fn twist_round_trips((v, t) in twist(3.0), vc in v6(20.0)) {
            let back = physical_twist(&cayley_twist(&v, t).unwrap(), t);
            prop_assert!((back - v).norm() < 1e-9 * (1.0 + v.norm()));
            let p = physical_twist(&vc, t);
            let again = cayley_twist(&p, t).unwrap();
            prop_assert!((again - vc).norm() < 1e-8 * (1.0 + vc.norm()));
            // The physical twist reproduces the pose of the Cayley twist: exp(V̂T) = Cay(V̂⊙T).
            prop_assert!((exp4(&(p * t)) - cay4(&(vc * t))).norm() < 1e-8 * (1.0 + vc.norm()));
        }

        #[test]
        fn accel_matrix_is_jacobian_of_cayley_twist((v, t) in twist(2.5)) {
            let j = cayley_accel_matrix(&v, t).unwrap();
            let f = fd6(|x| cayley_twist(x, t).unwrap(), &v);
            prop_assert!(rel(&j, &f) < 1e-7, "{j} vs {f}");
            // Block upper triangular.
            prop_assert!(j.fixed_view::<3, 3>(3, 0).norm() == 0.0);
        }

        #[test]
        fn accel_inverse_and_round_trip((v, t) in twist(2.5), u in v6(3.0)) {
            let j = cayley_accel_matrix(&v, t).unwrap();
            let ji = cayley_accel_matrix_inv(&v, t).unwrap();
            prop_assert!((j * ji - Matrix6::identity()).norm() < 1e-10 * (1.0 + j.norm()));
            let uc = cayley_accel(&v, t, &u).unwrap();
            prop_assert!((uc - j * u).norm() < 1e-12 * (1.0 + uc.norm()));
            let back = physical_accel(&v, t, &uc).unwrap();
            prop_assert!((back - u).norm() < 1e-10 * (1.0 + u.norm()));
        }

        #[test]
        fn dir_jacobian_matches_finite_differences((v, t) in twist(2.5), a in v6(3.0)) {
            let d = cayley_accel_dir_jacobian(&v, t, &a).unwrap();
            let f = fd6(|x| cayley_accel_matrix(x, t).unwrap() * a, &v);
            prop_assert!(rel(&d, &f) < 1e-6, "{d} vs {f}");
            // The gravity shortcut: only ∂/∂ω of the linear part is non-zero for a_ω = 0.
            let m = TwistMap::from_physical(&v, t).unwrap();
            let av = Vector3::new(a[0], a[1], a[2]);
            let lin = Vector6::new(a[0], a[1], a[2], 0.0, 0.0, 0.0);
            let dl = m.accel_dir_jacobian(&lin);
            let lam = Vector3::new(a[3], a[4], a[5]);
            let expect = dl.fixed_view::<3, 3>(0, 3).transpose() * lam;
            prop_assert!((m.linear_accel_dir_vjp(&av, &lam) - expect).norm()
                         < 1e-12 * (1.0 + expect.norm()));
        }

        #[test]
        fn held_twist_step_is_exp_integration(psi in v6(1.0), (v, t) in twist(2.5)) {
            let vc = cayley_twist(&v, t).unwrap();
            if let Ok(x) = cay_step(&psi, &vc, t) {
                let direct = cay_inv4(&(cay4(&psi) * exp4(&(v * t))));
                prop_assert!((x - direct).norm() < 1e-8 * (1.0 + direct.norm()));
            }
        }
    }

    #[test]
    fn small_angle_limit_is_half_the_twist() {
        let v = Vector6::new(0.5, -1.0, 2.0, 0.2, 0.1, 0.3);
        for &t in &[1e-3, 1e-5, 1e-8] {
            let vc = cayley_twist(&v, t).unwrap();
            assert!((vc - v / 2.0).norm() < 2.0 * t, "{t}: {vc}");
            let j = cayley_accel_matrix(&v, t).unwrap();
            assert!((j - Matrix6::identity() / 2.0).norm() < 4.0 * t);
        }
        // Exactly zero angular velocity: no 0/0.
        let v0 = Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0);
        assert_eq!(cayley_twist(&v0, 0.1).unwrap(), v0 / 2.0);
        assert_eq!(physical_twist(&(v0 / 2.0), 0.1), v0);
        let d = cayley_accel_dir_jacobian(&v0, 0.1, &v0).unwrap();
        assert!(d.iter().all(|c| c.is_finite()));
    }

    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        let below = Coeffs::series(SERIES_ANGLE);
        let above = Coeffs::closed(SERIES_ANGLE, libm::tan(SERIES_ANGLE / 2.0));
        let pairs = [
            (below.t, above.t),
            (below.s, above.s),
            (below.c2, above.c2),
            (below.c3, above.c3),
            (below.c4, above.c4),
            (below.c5, above.c5),
            (below.c6, above.c6),
        ];
        // The closed forms lose digits to cancellation (worst for the highest derivatives).
        let tol = [1e-14, 1e-14, 1e-13, 1e-13, 1e-12, 1e-11, 1e-10];
        for (i, (a, b)) in pairs.iter().enumerate() {
            assert!(
                (a - b).abs() < tol[i] * b.abs(),
                "coefficient {i}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn short_series_is_exact_to_rounding() {
        let th2 = SHORT_SERIES_TH2 * (1.0 - 1e-12);
        let a = Coeffs::series_terms(th2, 5);
        let b = Coeffs::series_terms(th2, 10);
        let pairs = [
            (a.t, b.t),
            (a.s, b.s),
            (a.c2, b.c2),
            (a.c3, b.c3),
            (a.c4, b.c4),
            (a.c5, b.c5),
            (a.c6, b.c6),
        ];
        for (i, (x, y)) in pairs.iter().enumerate() {
            assert!(
                (x - y).abs() <= 1e-13 * y.abs(),
                "coefficient {i}: {x} vs {y}"
            );
        }
    }

    #[test]
    fn near_half_turn_is_rejected() {
        let t = 0.1;
        let v = Vector6::new(0.0, 0.0, 0.0, core::f64::consts::PI / t, 0.0, 0.0);
        assert_eq!(cayley_twist(&v, t), Err(LieError::Singular));
        assert_eq!(cayley_accel_matrix(&v, t), Err(LieError::Singular));
        assert_eq!(cayley_twist(&v, 0.0), Err(LieError::NonFinite));
        // From the Cayley side a huge ω⊙ is still a valid rotation just short of a half turn.
        let vc = Vector6::new(1.0, 0.0, 0.0, 1e6, 0.0, 0.0);
        let p = physical_twist(&vc, t);
        assert!(p.iter().all(|c| c.is_finite()));
        assert!(p[3] * t < core::f64::consts::PI);
        let m = TwistMap::from_cayley(&vc, t).unwrap();
        assert!(m.accel_matrix().iter().all(|c| c.is_finite()));
        assert!(m.accel_matrix_inv().iter().all(|c| c.is_finite()));
        assert_eq!(physical_twist(&vc, -1.0), Vector6::zeros());
    }

    #[test]
    fn fig_5_2_cayley_integration_matches_exp() {
        // Constant twist V = (0.5, 0, 0, 0.2, 0.1, 0.3), T = 0.3, 100 steps.
        let v = Vector6::new(0.5, 0.0, 0.0, 0.2, 0.1, 0.3);
        let t = 0.3;
        let vc = cayley_twist(&v, t).unwrap();
        let mut psi = Vector6::zeros();
        let mut g = Matrix4::identity();
        let step = exp4(&(v * t));
        for _ in 0..100 {
            psi = cay_step(&psi, &vc, t).unwrap();
            g *= step;
            let c = cay4(&psi);
            assert!((c - g).norm() < 1e-9, "{c} vs {g}");
        }
    }
}
