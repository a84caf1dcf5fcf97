//! Helpers shared by the analytic_* tests: independent reference formulas (matrix
//! exponential by Taylor series with scaling and squaring, the hexarotor Γ built from its
//! definition) so the tests do not check the library against itself.
#![allow(dead_code)]

use nalgebra::{Matrix3, Matrix4, Matrix6, Rotation3, Vector3, Vector6};
use proptest::prelude::*;

pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Inverse of the right Jacobian of SO(3), from Jr(φ) = I − (1−cos θ)/θ² φ̂ + (θ − sin θ)/θ³ φ̂²
/// inverted numerically: d/dt log(R)∨ = Jr⁻¹(ψ) ω for Ṙ = R ω̂.
pub fn jr_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t = phi.norm();
    let h = skew(phi);
    let jr = if t < 1e-6 {
        Matrix3::identity() - h * 0.5 + h * h / 6.0
    } else {
        Matrix3::identity() - h * ((1.0 - t.cos()) / (t * t))
            + h * h * ((t - t.sin()) / (t * t * t))
    };
    jr.try_inverse().unwrap()
}

/// A vector with every component in (−r, r).
pub fn v3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-r..r, -r..r, -r..r).prop_map(|(a, b, c)| Vector3::new(a, b, c))
}

/// A twist with every component in (−r, r).
pub fn v6(r: f64) -> impl Strategy<Value = Vector6<f64>> {
    (v3(r), v3(r)).prop_map(|(a, b)| Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z))
}

/// A rotation vector with angle below `max`.
pub fn rotvec(max: f64) -> impl Strategy<Value = Vector3<f64>> {
    (v3(1.0), 0.0..max).prop_filter_map("axis", |(a, t)| {
        let n = a.norm();
        (n > 1e-3).then(|| a * (t / n))
    })
}

/// exp of a 4×4 matrix: scaling and squaring with a 24-term Taylor series.
pub fn expm4(a: &Matrix4<f64>) -> Matrix4<f64> {
    let norm = a.abs().row_sum().max();
    let mut s = 0;
    while norm / f64::from(1u32 << s) > 0.25 && s < 40 {
        s += 1;
    }
    let b = a / f64::from(1u32 << s);
    let mut term = Matrix4::identity();
    let mut sum = Matrix4::identity();
    for k in 1..24 {
        term = term * b / k as f64;
        sum += term;
    }
    for _ in 0..s {
        sum = sum * sum;
    }
    sum
}

/// `(R, p) · exp(t·V̂)` via the 4×4 matrix exponential.
pub fn flow(
    r: &Matrix3<f64>,
    p: &Vector3<f64>,
    v: &Vector6<f64>,
    t: f64,
) -> (Matrix3<f64>, Vector3<f64>) {
    let mut m4 = Matrix4::zeros();
    m4.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(skew(&Vector3::new(v[3], v[4], v[5])) * t));
    m4.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&(Vector3::new(v[0], v[1], v[2]) * t));
    let e = expm4(&m4);
    let er: Matrix3<f64> = e.fixed_view::<3, 3>(0, 0).into_owned();
    let ep: Vector3<f64> = e.fixed_view::<3, 1>(0, 3).into_owned();
    (r * er, p + r * ep)
}

/// Table 3.2 vehicle constants (kg, kg·m², m, m, N) and the gravity that reproduces the
/// seed's optimum (m/s²).
pub const MASS: f64 = 0.63;
pub const I_H: f64 = 2.5e-3;
pub const I_V: f64 = 4.6e-3;
pub const ARM: f64 = 0.11;
pub const KAPPA: f64 = 0.016;
pub const F_MAX: f64 = 3.0;
pub const G: f64 = 9.8;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Class {
    Sctr,
    Pctr,
}

fn rz(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), a).matrix()
}
fn ry(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix()
}
fn rx(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::x_axis(), a).matrix()
}

/// Γ (3.6) at the output point `(0, 0, z)` for the Table 3.2 vehicle, from Definitions 3.2/3.3
/// and the wrench map (3.12).
pub fn gamma(class: Class, beta: f64, gam: f64, z: f64) -> Matrix6<f64> {
    let mut a = Matrix6::zeros();
    for i in 0..6 {
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        let yaw = rz(i as f64 * std::f64::consts::PI / 3.0);
        let r = match class {
            Class::Sctr => yaw * ry(beta) * rx(s * gam),
            Class::Pctr => yaw * ry(s * beta) * rx(s * gam),
        };
        let t = r * Vector3::z();
        let p = yaw * Vector3::new(ARM, 0.0, 0.0);
        let tau = p.cross(&t) + t * (s * KAPPA);
        a.fixed_view_mut::<3, 1>(0, i).copy_from(&t);
        a.fixed_view_mut::<3, 1>(3, i).copy_from(&tau);
    }
    let minv = Matrix6::from_diagonal(&Vector6::new(
        1.0 / MASS,
        1.0 / MASS,
        1.0 / MASS,
        1.0 / I_H,
        1.0 / I_H,
        1.0 / I_V,
    ));
    let mut shift = Matrix6::identity();
    shift
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-skew(&Vector3::new(0.0, 0.0, z))));
    shift * minv * a
}

/// The special point z_q (Lemma 3.2), read from Γ at the centre of mass:
/// Γ_t Γ_rᵀ (Γ_r Γ_rᵀ)⁻¹ = p̂_cq.
pub fn z_q(class: Class, beta: f64, gam: f64) -> f64 {
    let g = gamma(class, beta, gam, 0.0);
    let gt = g.fixed_view::<3, 6>(0, 0).into_owned();
    let gr = g.fixed_view::<3, 6>(3, 0).into_owned();
    let x = gt * gr.transpose() * (gr * gr.transpose()).try_inverse().unwrap();
    x[(1, 0)]
}

/// ΓΓᵀ at the special point.
pub fn ggt_at_zq(class: Class, beta: f64, gam: f64) -> Matrix6<f64> {
    let g = gamma(class, beta, gam, z_q(class, beta, gam));
    g * g.transpose()
}

/// w_d = |det Γ| (invariant under the output point, Theorem 3.2).
pub fn w_d(class: Class, beta: f64, gam: f64) -> f64 {
    gamma(class, beta, gam, 0.0).determinant().abs()
}
