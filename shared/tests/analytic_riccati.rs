//! Remark 4.3: for the scalar double integrator with cost ½∫(xᵀdiag(M^{-1/3}, M^{1/3})x + Mu²),
//! the stabilising Riccati solution, found here numerically by Newton–Kleinman iteration, is
//! the closed form P = [[√3, M^{1/3}], [M^{1/3}, √3M^{2/3}]], and the library's law reduces to
//! u* = −M⁻¹BᵀPx on a pure translation.

use fahex_core::analytic::{CubeRootWeight, ErrorCoords, OptimalPd};
use nalgebra::{Matrix2, Matrix3, Matrix3x1, RowVector2, Vector2, Vector3, Vector6};

/// Solves AᵀP + PA + S = 0 for symmetric P (2×2), as a 3×3 linear system in (p11, p12, p22).
fn lyapunov(a: &Matrix2<f64>, s: &Matrix2<f64>) -> Matrix2<f64> {
    let (a11, a12, a21, a22) = (a[(0, 0)], a[(0, 1)], a[(1, 0)], a[(1, 1)]);
    // (1,1): 2a11 p11 + 2a21 p12 = −s11
    // (1,2): a12 p11 + (a11 + a22) p12 + a21 p22 = −s12
    // (2,2): 2a12 p12 + 2a22 p22 = −s22
    let k = Matrix3::new(
        2.0 * a11,
        2.0 * a21,
        0.0,
        a12,
        a11 + a22,
        a21,
        0.0,
        2.0 * a12,
        2.0 * a22,
    );
    let rhs = Matrix3x1::new(-s[(0, 0)], -s[(0, 1)], -s[(1, 1)]);
    let x = k.lu().solve(&rhs).unwrap();
    Matrix2::new(x[0], x[1], x[1], x[2])
}

/// Newton–Kleinman: K ← M⁻¹BᵀP with P solving (A − BK)ᵀP + P(A − BK) + Q + KᵀMK = 0.
fn care(m: f64) -> Matrix2<f64> {
    let a = Matrix2::new(0.0, 1.0, 0.0, 0.0);
    let b = Vector2::new(0.0, 1.0);
    let q = Matrix2::new(m.powf(-1.0 / 3.0), 0.0, 0.0, m.powf(1.0 / 3.0));
    let mut k = RowVector2::new(1.0, 1.0); // stabilising: s² + s + 1
    let mut p = Matrix2::zeros();
    for _ in 0..60 {
        let acl = a - b * k;
        let p_new = lyapunov(&acl, &(q + k.transpose() * k * m));
        k = b.transpose() * p_new / m;
        if (p_new - p).norm() < 1e-15 * p_new.norm() {
            p = p_new;
            break;
        }
        p = p_new;
    }
    // The residual of the Riccati equation itself.
    let res = a.transpose() * p + p * a - p * b * b.transpose() * p / m + q;
    assert!(
        res.norm() < 1e-10 * p.norm(),
        "CARE residual {}",
        res.norm()
    );
    p
}

#[test]
fn riccati_solution_is_the_closed_form() {
    for &m in &[1e-5, 2.7e-5, 1e-3, 0.025, 0.3, 1.0, 7.0, 150.0] {
        let p = care(m);
        let c = m.cbrt();
        let s3 = 3f64.sqrt();
        let closed = Matrix2::new(s3, c, c, s3 * c * c);
        assert!(
            (p - closed).norm() < 1e-9 * closed.norm(),
            "M = {m}: {p} vs {closed}"
        );
    }
}

#[test]
fn library_law_is_the_lqr_law_on_a_translation() {
    // A pure translation along x with no rotation: q₁ = x₁, V₁ = x₂, and the feedforward is 0.
    let m = 0.025;
    let p = care(m);
    let law =
        OptimalPd::new(CubeRootWeight::new(&Vector6::new(m, 1.0, 1.0, 1.0, 1.0, 1.0)).unwrap());
    for &(x1, x2) in &[(1.0, 0.0), (0.3, -2.0), (-1.5, 0.7)] {
        let c = ErrorCoords::from_pose(&Matrix3::identity(), &Vector3::new(x1, 0.0, 0.0)).unwrap();
        let v = Vector6::new(x2, 0.0, 0.0, 0.0, 0.0, 0.0);
        let x = Vector2::new(x1, x2);
        let u_lqr = -(Vector2::new(0.0, 1.0).transpose() * p * x)[(0, 0)] / m;
        let out = law.evaluate_coords(&c, &v).unwrap();
        assert!((out.u_c[0] - u_lqr).abs() < 1e-9 * (1.0 + u_lqr.abs()));
        assert_eq!(out.u_ff, Vector6::zeros());
        let value = 0.5 * (x.transpose() * p * x)[(0, 0)];
        assert!((out.value - value).abs() < 1e-9 * (1.0 + value));
    }
}
