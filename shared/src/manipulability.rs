//! Dynamic manipulability (section 3.3): the thrust → acceleration Jacobian Γ at an output
//! point (3.6), the DMM w_d, w_dt, w_dr (Definition 3.4), the DME (Definition 3.5), the
//! special point p_cq of (3.10) / Lemma 3.2, and the decomposed DMMs of Appendix A.2.
//!
//! Accelerations are body-frame `[v̇ (m/s²); ω̇ (rad/s²)]` per newton of rotor thrust, at
//! hover with gravity compensated (so gravity does not enter Γ).

use core::fmt;

use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Vector3, Vector6};

use crate::alloc::allocation_matrix;
use crate::lie::{hat3, vee3};
use crate::model::{ModelError, Structure, Vehicle};

/// Failures of the manipulability computations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ManipError {
    /// The structure itself is invalid.
    InvalidStructure(ModelError),
    /// The output point is not finite.
    NonFinitePoint,
    /// `Γ_r Γ_rᵀ` is singular: the rotors cannot produce every angular acceleration.
    RotationDeficient,
}

impl fmt::Display for ManipError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ManipError::InvalidStructure(e) => write!(f, "invalid structure: {e}"),
            ManipError::NonFinitePoint => f.write_str("output point is not finite"),
            ManipError::RotationDeficient => {
                f.write_str("rotors cannot produce every angular acceleration")
            }
        }
    }
}

/// Γ at the output point `p_cp` (body frame, m), (3.6):
/// `Γ = [[I, −p̂_cp], [0, I]] · diag(m I, 𝓘_c)⁻¹ · B`.
/// Rows 0-2 are Γ_t (translational), rows 3-5 are Γ_r (rotational).
pub fn gamma(s: &Structure, p_cp: &Vector3<f64>) -> Result<Matrix6<f64>, ManipError> {
    s.validate().map_err(ManipError::InvalidStructure)?;
    if !p_cp.iter().all(|x| x.is_finite()) {
        return Err(ManipError::NonFinitePoint);
    }
    let b = allocation_matrix(s);
    // Validation guarantees 𝓘 is SPD, so the inverse exists.
    let i_inv = s
        .inertia
        .try_inverse()
        .ok_or(ManipError::InvalidStructure(ModelError::NotSpd(
            crate::model::Field::Inertia,
        )))?;
    let bf = b.fixed_view::<3, 6>(0, 0) / s.mass;
    let gr = i_inv * b.fixed_view::<3, 6>(3, 0);
    let gt = bf - hat3(p_cp) * gr;
    let mut g = Matrix6::zeros();
    g.fixed_view_mut::<3, 6>(0, 0).copy_from(&gt);
    g.fixed_view_mut::<3, 6>(3, 0).copy_from(&gr);
    Ok(g)
}

/// The dynamic manipulability measures of Definition 3.4.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dmm {
    /// Total DMM `w_d = |det Γ|`.
    pub w_d: f64,
    /// Translational DMM `w_dt = √det(Γ_t Γ_tᵀ)`.
    pub w_dt: f64,
    /// Rotational DMM `w_dr = √det(Γ_r Γ_rᵀ)`.
    pub w_dr: f64,
}

/// Iteration cap for the symmetric eigendecomposition (it converges in a few dozen sweeps).
const EIGEN_MAX_ITER: usize = 1000;

fn all_finite(g: &Matrix6<f64>) -> bool {
    g.iter().all(|x| x.is_finite())
}

/// w_d, w_dt, w_dr of a Γ (Definition 3.4). Determinants of the PSD Gram matrices that
/// round to tiny negative values are taken as 0. `None` when Γ (or a result) is not finite.
pub fn dmm(g: &Matrix6<f64>) -> Option<Dmm> {
    if !all_finite(g) {
        return None;
    }
    let gt = g.fixed_view::<3, 6>(0, 0);
    let gr = g.fixed_view::<3, 6>(3, 0);
    let sqrt_det = |m: Matrix3<f64>| libm::sqrt(m.determinant().max(0.0));
    let d = Dmm {
        w_d: g.lu().determinant().abs(),
        w_dt: sqrt_det(gt * gt.transpose()),
        w_dr: sqrt_det(gr * gr.transpose()),
    };
    (d.w_d.is_finite() && d.w_dt.is_finite() && d.w_dr.is_finite()).then_some(d)
}

/// One principal axis of the DME `uᵀ(ΓΓᵀ)⁻¹u = 1` (Definition 3.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmeAxis {
    /// Semi-axis length: a singular value of Γ (acceleration per unit thrust norm).
    pub length: f64,
    /// Unit direction in acceleration space `[v̇; ω̇]`, sign fixed so that its largest
    /// component is positive.
    pub axis: Vector6<f64>,
}

fn gram_eigen(g: &Matrix6<f64>) -> Option<SymmetricEigen<f64, nalgebra::Const<6>>> {
    if !all_finite(g) {
        return None;
    }
    let ggt = g * g.transpose();
    let e = SymmetricEigen::try_new((ggt + ggt.transpose()) * 0.5, f64::EPSILON, EIGEN_MAX_ITER)?;
    let finite = e
        .eigenvalues
        .iter()
        .chain(e.eigenvectors.iter())
        .all(|x| x.is_finite());
    finite.then_some(e)
}

/// Principal axes of the DME, longest first: eigenvectors of ΓΓᵀ with lengths the square
/// roots of its eigenvalues (the singular values of Γ). Within a repeated length the axes
/// are any orthonormal basis of the eigenspace. `None` when Γ is not finite.
pub fn dme_axes(g: &Matrix6<f64>) -> Option<[DmeAxis; 6]> {
    let e = gram_eigen(g)?;
    let mut axes: [DmeAxis; 6] = core::array::from_fn(|i| {
        let mut axis: Vector6<f64> = e.eigenvectors.column(i).into_owned();
        let k = axis.iamax();
        if axis[k] < 0.0 {
            axis = -axis;
        }
        DmeAxis {
            length: libm::sqrt(e.eigenvalues[i].max(0.0)),
            axis,
        }
    });
    axes.sort_unstable_by(|a, b| b.length.total_cmp(&a.length));
    Some(axes)
}

/// The symmetric square root `(ΓΓᵀ)^½ = V diag(√λ) Vᵀ`. `None` when Γ is not finite.
pub fn gamma_gamma_t_sqrt(g: &Matrix6<f64>) -> Option<Matrix6<f64>> {
    let e = gram_eigen(g)?;
    let d = Matrix6::from_diagonal(&e.eigenvalues.map(|l| libm::sqrt(l.max(0.0))));
    Some(e.eigenvectors * d * e.eigenvectors.transpose())
}

/// The special output point of (3.10).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpecialPoint {
    /// `p_cq = vee(skew part of M)` with `M = (1/m)(∂f_c/∂f) Γ_rᵀ (Γ_r Γ_rᵀ)⁻¹`, body frame, m.
    /// For SCTR / PCTR in their canonical frame this is `[0, 0, z_q]`.
    pub point: Vector3<f64>,
    /// `‖M − p̂_cq‖_F`, m: zero exactly when translation and rotation decouple at p_cq
    /// (`Γ_t Γ_rᵀ = 0` there); nonzero for general structures, for which `point` is the
    /// least-squares choice.
    pub residual: f64,
}

/// The special point p_cq computed numerically from (3.10).
pub fn special_point(s: &Structure) -> Result<SpecialPoint, ManipError> {
    let g = gamma(s, &Vector3::zeros())?;
    let b = allocation_matrix(s);
    let gr = g.fixed_view::<3, 6>(3, 0);
    let grr = (gr * gr.transpose())
        .try_inverse()
        .ok_or(ManipError::RotationDeficient)?;
    let m = b.fixed_view::<3, 6>(0, 0) * gr.transpose() * grr / s.mass;
    let p = vee3(&m);
    let residual = (m - hat3(&p)).norm();
    if !p.iter().all(|x| x.is_finite()) || !residual.is_finite() {
        return Err(ManipError::RotationDeficient);
    }
    Ok(SpecialPoint { point: p, residual })
}

/// `κ²A + r²cβ²cγ² + κ r cβ sin 2γ` with `A = 1 − cβ²cγ²`: the common factor of z_q and
/// σ_rx² (I_h² σ_rx² / 3).
fn d_term(v: &Vehicle, beta: f64, gamma: f64) -> f64 {
    let (cb, cg) = (libm::cos(beta), libm::cos(gamma));
    let (r, k) = (v.arm, v.kappa);
    let a = 1.0 - cb * cb * cg * cg;
    k * k * a + r * r * cb * cb * cg * cg + k * r * cb * libm::sin(2.0 * gamma)
}

/// z_q of Lemma 3.2 for SCTR:
/// `z_q = I_h r cβ cγ² sβ / (m (κ² − κ² cβ² cγ² + r² cβ² cγ² + κ r cβ sin 2γ))`, m.
/// `None` when the denominator vanishes (no full rotational actuation). For PCTR z_q = 0.
pub fn z_q_sctr(v: &Vehicle, beta: f64, gamma: f64) -> Option<f64> {
    let d = d_term(v, beta, gamma);
    let (cb, cg) = (libm::cos(beta), libm::cos(gamma));
    let z = v.i_h() * v.arm * cb * cg * cg * libm::sin(beta) / (v.mass * d);
    (d > 0.0 && z.is_finite()).then_some(z)
}

/// The decomposed DMMs of Theorem 3.3: square roots of the diagonal of ΓΓᵀ at p_cq.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sigmas {
    /// σ_tx, m/s² per N.
    pub tx: f64,
    /// σ_ty, m/s² per N.
    pub ty: f64,
    /// σ_tz, m/s² per N.
    pub tz: f64,
    /// σ_rx, rad/s² per N.
    pub rx: f64,
    /// σ_ry, rad/s² per N.
    pub ry: f64,
    /// σ_rz, rad/s² per N.
    pub rz: f64,
}

impl Sigmas {
    /// `[tx, ty, tz, rx, ry, rz]`.
    pub fn to_array(&self) -> [f64; 6] {
        [self.tx, self.ty, self.tz, self.rx, self.ry, self.rz]
    }

    /// `σ_tx σ_ty σ_tz σ_rx σ_ry σ_rz`, equal to w_d for SCTR / PCTR (Theorem 3.3).
    pub fn product(&self) -> f64 {
        self.to_array().iter().product()
    }
}

/// Square roots of the diagonal of ΓΓᵀ at the numeric special point. For SCTR / PCTR in
/// canonical form ΓΓᵀ is diagonal there and these are the σ's of Theorem 3.3.
pub fn sigmas_numeric(s: &Structure) -> Result<Sigmas, ManipError> {
    let q = special_point(s)?;
    let g = gamma(s, &q.point)?;
    let d = (g * g.transpose())
        .diagonal()
        .map(|x| libm::sqrt(x.max(0.0)));
    Ok(Sigmas {
        tx: d[0],
        ty: d[1],
        tz: d[2],
        rx: d[3],
        ry: d[4],
        rz: d[5],
    })
}

fn sigmas_from_squares(sq: [f64; 6]) -> Option<Sigmas> {
    if !sq.iter().all(|x| x.is_finite()) {
        return None;
    }
    let s = sq.map(|x| libm::sqrt(x.max(0.0)));
    Some(Sigmas {
        tx: s[0],
        ty: s[1],
        tz: s[2],
        rx: s[3],
        ry: s[4],
        rz: s[5],
    })
}

/// σ_rx² = σ_ry² and σ_rz², common to both classes (Appendix A.2).
fn rotational_squares(v: &Vehicle, beta: f64, gamma: f64) -> (f64, f64) {
    let (cb, cg, sg) = (libm::cos(beta), libm::cos(gamma), libm::sin(gamma));
    let (r, k) = (v.arm, v.kappa);
    let rx = 3.0 * d_term(v, beta, gamma) / (v.i_h() * v.i_h());
    // r²sγ² + κ²cβ²cγ² − κ r cβ sin 2γ, kept as the square it is: expanded, it cancels to a few
    // digits where the drag torque nearly balances the tilt torque (σ_rz → 0).
    let z = r * sg - k * cb * cg;
    let rz = 6.0 * z * z / (v.i_v() * v.i_v());
    (rx, rz)
}

/// Appendix A.2 closed forms for SCTR (uses m, I_h = 𝓘[(0,0)], I_v = 𝓘[(2,2)], r, κ).
///
/// σ_tx² here is `3(κ²A² + r²cβ²cγ²sγ² + κ A r cβ sin 2γ) / (m² D)` with
/// `A = 1 − cβ²cγ²` and `D = κ²A + r²cβ²cγ² + κ r cβ sin 2γ`; the printed appendix has an
/// extra factor cγ in the last numerator term, which does not match the numeric Γ (it
/// follows from `σ_tx² = 3A/m² − z_q² σ_rx²`). `None` when D vanishes.
pub fn sigmas_sctr(v: &Vehicle, beta: f64, gamma: f64) -> Option<Sigmas> {
    let (cb, cg, sg) = (libm::cos(beta), libm::cos(gamma), libm::sin(gamma));
    let (m, r, k) = (v.mass, v.arm, v.kappa);
    let a = 1.0 - cb * cb * cg * cg;
    let d = d_term(v, beta, gamma);
    if d <= 0.0 {
        return None;
    }
    // κ²A² + r²cβ²cγ²sγ² + κ A r cβ sin 2γ = (κA + r cβ cγ sγ)², formed as the square.
    let num = k * a + r * cb * cg * sg;
    let tx = 3.0 * num * num / (m * m * d);
    let tz = 6.0 * cb * cb * cg * cg / (m * m);
    let (rx, rz) = rotational_squares(v, beta, gamma);
    sigmas_from_squares([tx, tx, tz, rx, rx, rz])
}

/// Appendix A.2 closed forms for PCTR (uses m, I_h, I_v, r, κ as [`sigmas_sctr`]).
pub fn sigmas_pctr(v: &Vehicle, beta: f64, gamma: f64) -> Option<Sigmas> {
    let (cb, cg) = (libm::cos(beta), libm::cos(gamma));
    let m = v.mass;
    let tx = 3.0 * (1.0 - cb * cb * cg * cg) / (m * m);
    let tz = 6.0 * cb * cb * cg * cg / (m * m);
    let (rx, rz) = rotational_squares(v, beta, gamma);
    sigmas_from_squares([tx, tx, tz, rx, rx, rz])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alloc::rotor_wrench;
    use crate::model::{classify, Class};
    use proptest::prelude::*;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-300)
    }

    /// Acceleration of the point p from rigid-body kinematics at rest: v̇_p = v̇_c + ω̇ × p.
    fn accel(s: &Structure, p: &Vector3<f64>, f: &Vector6<f64>) -> Vector6<f64> {
        let w: Vector6<f64> = s
            .rotors
            .iter()
            .enumerate()
            .map(|(i, r)| rotor_wrench(r, s.kappa, f[i]))
            .sum();
        let vdot = Vector3::new(w[0], w[1], w[2]) / s.mass;
        let wdot = s.inertia.try_inverse().unwrap() * Vector3::new(w[3], w[4], w[5]);
        let vp = vdot + wdot.cross(p);
        Vector6::new(vp.x, vp.y, vp.z, wdot.x, wdot.y, wdot.z)
    }

    fn v3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..r, -r..r, -r..r).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    fn tilt() -> impl Strategy<Value = f64> {
        -1.3..1.3f64
    }

    #[test]
    fn dme_axes_are_the_singular_vectors() {
        let s = Structure::gtr(
            &Vehicle::table_3_2(),
            [0.1, -0.3, 0.5, 0.2, -0.7, 0.4],
            [0.6, 0.2, -0.4, 0.9, -0.1, 0.3],
        )
        .unwrap();
        let g = gamma(&s, &Vector3::new(0.01, 0.02, -0.03)).unwrap();
        let axes = dme_axes(&g).unwrap();
        let ggt = g * g.transpose();
        let mut prod = 1.0;
        for a in &axes {
            assert!((ggt * a.axis - a.axis * a.length * a.length).norm() < 1e-8 * ggt.norm());
            assert!((a.axis.norm() - 1.0).abs() < 1e-12);
            prod *= a.length;
        }
        assert!(rel(prod, dmm(&g).unwrap().w_d) < 1e-9);
        let root = gamma_gamma_t_sqrt(&g).unwrap();
        assert!((root * root - ggt).norm() < 1e-9 * ggt.norm());
        assert!((root - root.transpose()).norm() < 1e-9 * root.norm());
    }

    #[test]
    fn non_finite_gamma_gives_none() {
        let mut g = Matrix6::identity();
        g[(2, 4)] = f64::NAN;
        assert!(dmm(&g).is_none());
        assert!(dme_axes(&g).is_none());
        assert!(gamma_gamma_t_sqrt(&g).is_none());
        g[(2, 4)] = f64::INFINITY;
        assert!(dmm(&g).is_none());
        assert!(dme_axes(&g).is_none());
        let s = Structure::kaufman(&Vehicle::unit()).unwrap();
        let p = Vector3::new(0.0, f64::NAN, 0.0);
        assert_eq!(gamma(&s, &p), Err(ManipError::NonFinitePoint));
    }

    #[test]
    fn special_point_of_pctr_is_the_centre_of_mass() {
        let s = Structure::pctr(&Vehicle::table_3_2(), 0.4, -0.3).unwrap();
        let q = special_point(&s).unwrap();
        assert!(q.point.norm() < 1e-12 && q.residual < 1e-12);
    }

    #[test]
    fn general_structure_has_a_coupling_residual() {
        let s = Structure::gtr(
            &Vehicle::table_3_2(),
            [0.1, -0.3, 0.5, 0.2, -0.7, 0.4],
            [0.6, 0.2, -0.4, 0.9, -0.1, 0.3],
        )
        .unwrap();
        assert!(special_point(&s).unwrap().residual > 1e-6);
    }

    #[test]
    fn okuma_closed_forms_via_classification() {
        let v = Vehicle::unit();
        let s = Structure::okuma(&v).unwrap();
        let c = classify(&s);
        assert_eq!(c.class, Class::Pctr);
        let fit = c.fit.unwrap();
        let sig = sigmas_pctr(&Vehicle { arm: fit.arm, ..v }, fit.beta, fit.gamma).unwrap();
        assert!(rel(sig.product(), 2.8284) < 2e-5);
        // Spherical DMEs: equal translational and equal rotational σ's (up to κ terms).
        assert!(rel(sig.tx, sig.tz) < 1e-12);
        assert!(rel(sig.rx, sig.rz) < 0.05);
    }

    proptest! {
        #[test]
        fn gamma_matches_finite_differences(
            b in proptest::array::uniform6(-1.2..1.2f64),
            g in proptest::array::uniform6(-1.2..1.2f64),
            p in v3(0.3),
            f0 in proptest::array::uniform6(0.0..3.0f64),
        ) {
            let s = Structure::gtr(&Vehicle::table_3_2(), b, g).unwrap();
            let gm = gamma(&s, &p).unwrap();
            let f0 = Vector6::from_column_slice(&f0);
            let h = 1e-4;
            for j in 0..6 {
                let mut e = Vector6::zeros();
                e[j] = h;
                let col = (accel(&s, &p, &(f0 + e)) - accel(&s, &p, &(f0 - e))) / (2.0 * h);
                prop_assert!((col - gm.column(j)).norm() < 1e-7 * (1.0 + gm.norm()));
            }
        }

        #[test]
        fn dmm_invariant_under_output_point(
            b in proptest::array::uniform6(-1.2..1.2f64),
            g in proptest::array::uniform6(-1.2..1.2f64),
            p in v3(1.0),
        ) {
            // Theorem 3.2 / Lemma 3.3 (they hold for every structure, as det[[I, −p̂], [0, I]] = 1).
            let s = Structure::gtr(&Vehicle::table_3_2(), b, g).unwrap();
            let d0 = dmm(&gamma(&s, &Vector3::zeros()).unwrap()).unwrap();
            let d1 = dmm(&gamma(&s, &p).unwrap()).unwrap();
            prop_assert!((d1.w_d - d0.w_d).abs() <= 1e-9 * (d0.w_d + 1.0));
            prop_assert!((d1.w_dr - d0.w_dr).abs() <= 1e-9 * (d0.w_dr + 1.0));
        }

        #[test]
        fn z_q_numeric_matches_lemma_3_2(b in tilt(), g in tilt()) {
            let v = Vehicle::table_3_2();
            let s = Structure::sctr(&v, b, g).unwrap();
            let q = special_point(&s).unwrap();
            let z = z_q_sctr(&v, b, g).unwrap();
            prop_assert!(q.residual < 1e-9);
            prop_assert!(q.point.x.abs() < 1e-9 && q.point.y.abs() < 1e-9);
            prop_assert!((q.point.z - z).abs() < 1e-9 * (1.0 + z.abs()));
        }

        #[test]
        fn decoupled_at_special_point(b in tilt(), g in tilt(), pctr in any::<bool>()) {
            // Corollary 3.2: ΓΓᵀ diagonal at p_cq and w_d = w_dt w_dr.
            let v = Vehicle::table_3_2();
            let s = if pctr { Structure::pctr(&v, b, g) } else { Structure::sctr(&v, b, g) }.unwrap();
            let q = special_point(&s).unwrap();
            let gm = gamma(&s, &q.point).unwrap();
            let ggt = gm * gm.transpose();
            let off = ggt - Matrix6::from_diagonal(&ggt.diagonal());
            prop_assert!(off.abs().max() < 1e-9 * ggt.abs().max());
            let d = dmm(&gm).unwrap();
            prop_assert!(rel(d.w_dt * d.w_dr, d.w_d) < 1e-8 || d.w_d < 1e-6);
        }

        #[test]
        fn sigma_rz_near_the_drag_balance(b in tilt(), kappa in 0.005..0.05f64, dg in -1e-3..1e-3f64) {
            // At tan γ = κ cβ / r the rotors' drag torque cancels the tilt torque about z and
            // σ_rz = 0; just off it the closed form must keep its relative accuracy.
            let v = Vehicle { kappa, ..Vehicle::table_3_2() };
            let g = libm::atan(kappa * libm::cos(b) / v.arm) + dg;
            let n = sigmas_numeric(&Structure::sctr(&v, b, g).unwrap()).unwrap().rz;
            let c = sigmas_sctr(&v, b, g).unwrap().rz;
            prop_assert!((n - c).abs() < 1e-9 * c.abs() + 1e-13, "{n} vs {c}");
        }

        #[test]
        fn sigmas_match_appendix_a2(b in tilt(), g in tilt(), kappa in 0.0..0.05f64) {
            let v = Vehicle { kappa, ..Vehicle::table_3_2() };
            let sc = sigmas_numeric(&Structure::sctr(&v, b, g).unwrap()).unwrap();
            let sc_closed = sigmas_sctr(&v, b, g).unwrap();
            let pc = sigmas_numeric(&Structure::pctr(&v, b, g).unwrap()).unwrap();
            let pc_closed = sigmas_pctr(&v, b, g).unwrap();
            // Relative agreement per σ, so that a small σ (σ_rz where the drag torque nearly
            // balances the tilt torque) is held to the same digits as the large ones.
            for (n, c) in sc.to_array().iter().zip(sc_closed.to_array()).chain(pc.to_array().iter().zip(pc_closed.to_array())) {
                prop_assert!((n - c).abs() < 1e-9 * c.abs() + 1e-13, "{n} vs {c}");
            }
            let w = dmm(&gamma(&Structure::sctr(&v, b, g).unwrap(), &Vector3::zeros()).unwrap()).unwrap()
            .w_d;
            prop_assert!((sc_closed.product() - w).abs() < 1e-9 * w + 1e-12, "{} vs {w}", sc_closed.product());
        }
    }
}
