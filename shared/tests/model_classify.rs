//! Planarization (Theorem 3.1, Lemma 3.1) and classification (section 3.2.3).

use core::f64::consts::PI;

use fahex_core::alloc::allocation_matrix;
use fahex_core::lie::{rot_x, rot_y, rot_z};
use fahex_core::model::{
    classify, planarize, planarize_onto, Class, PlanarizeError, Structure, Vehicle,
};
use fahex_core::{Matrix3, Matrix6, Vector3};
use proptest::prelude::*;

fn rel_diff(a: &Matrix6<f64>, b: &Matrix6<f64>) -> f64 {
    (a - b).norm() / b.norm()
}

fn rotation() -> impl Strategy<Value = Matrix3<f64>> {
    (-PI..PI, -PI..PI, -PI..PI).prop_map(|(a, b, c)| rot_z(a) * rot_y(b) * rot_x(c))
}

fn permutation() -> impl Strategy<Value = [usize; 6]> {
    Just([0usize, 1, 2, 3, 4, 5]).prop_shuffle()
}

/// A valid angle pair away from the class boundaries.
fn angles() -> impl Strategy<Value = (f64, f64)> {
    (-1.3..1.3f64, -1.3..1.3f64)
}

#[test]
fn okuma_is_pctr_with_the_reference_angles() {
    for v in [Vehicle::unit(), Vehicle::table_3_2()] {
        let s = Structure::okuma(&v).unwrap();
        let c = classify(&s);
        assert_eq!(c.class, Class::Pctr);
        let fit = c.fit.unwrap();
        let beta_p = 2.0 * libm::atan(libm::sqrt(2.0 / 3.0) - libm::sqrt(5.0 / 3.0));
        let gamma_p = libm::atan(libm::sqrt(1.0 / 5.0));
        assert!((fit.beta - beta_p).abs() < 1e-12, "beta {}", fit.beta);
        assert!((fit.gamma - gamma_p).abs() < 1e-12, "gamma {}", fit.gamma);
        assert!((fit.arm - v.arm).abs() < 1e-12 * v.arm);
        // The plane normal is (1, 1, 1)/√3 and the frame is the reference's R_oπ.
        let s3 = 1.0 / libm::sqrt(3.0);
        let s2 = 1.0 / libm::sqrt(2.0);
        let s6 = 1.0 / libm::sqrt(6.0);
        let r_opi = Matrix3::new(0.0, 2.0 * s6, s3, -s2, -s6, s3, s2, -s6, s3);
        assert!((fit.plane_rot - r_opi).norm() < 1e-12);
        assert_eq!(fit.order, [0, 1, 2, 3, 4, 5]);
        // Each rotor slides by ±a = ±r/√2 (Fig. 3.8).
        for (i, c) in fit.offsets.iter().enumerate() {
            let want = if i % 2 == 0 { -v.arm * s2 } else { v.arm * s2 };
            assert!((c - want).abs() < 1e-12, "offset {i}: {c}");
        }
    }
    // The unit vehicle's inertia is isotropic, Table 3.2's is not symmetric about (1,1,1).
    let unit = classify(&Structure::okuma(&Vehicle::unit()).unwrap());
    assert!(unit.fit.unwrap().inertia_symmetric);
    let t32 = classify(&Structure::okuma(&Vehicle::table_3_2()).unwrap());
    assert!(!t32.fit.unwrap().inertia_symmetric);
}

#[test]
fn kaufman_is_both() {
    let c = classify(&Structure::kaufman(&Vehicle::unit()).unwrap());
    assert_eq!(c.class, Class::Both);
    let fit = c.fit.unwrap();
    assert_eq!(fit.beta, 0.0);
    assert!((fit.gamma - libm::atan(libm::sqrt(2.0))).abs() < 1e-12);
    assert!(fit.inertia_symmetric);
}

#[test]
fn general_and_broken_layouts_are_other() {
    let v = Vehicle::table_3_2();
    let gtr = Structure::gtr(
        &v,
        [0.1, -0.3, 0.5, 0.2, -0.7, 0.4],
        [0.6, 0.2, -0.4, 0.9, -0.1, 0.3],
    )
    .unwrap();
    assert_eq!(classify(&gtr).class, Class::Other);
    assert!(classify(&gtr).fit.is_none());
    // Same spin on two neighbours.
    let mut s = Structure::sctr(&v, 0.2, 0.3).unwrap();
    s.rotors[1].spin = 1;
    assert_eq!(classify(&s).class, Class::Other);
    // One rotor off the hexagon.
    let mut s = Structure::pctr(&v, 0.2, 0.3).unwrap();
    s.rotors[4].pos.x += 0.01;
    assert_eq!(classify(&s).class, Class::Other);
    // Non-finite data never panics.
    let mut s = Structure::pctr(&v, 0.2, 0.3).unwrap();
    s.rotors[2].pos.y = f64::NAN;
    assert_eq!(classify(&s).class, Class::Other);
}

#[test]
fn planarize_rejects_a_plane_parallel_to_an_axis() {
    let s = Structure::okuma(&Vehicle::unit()).unwrap();
    // Rotors 1 and 4 (indices 0 and 3) thrust along e2, which lies in the plane normal to e1.
    assert_eq!(
        planarize_onto(&s, &Vector3::x()),
        Err(PlanarizeError::ParallelToPlane { rotor: 0 })
    );
    assert_eq!(
        planarize_onto(&s, &Vector3::zeros()),
        Err(PlanarizeError::BadNormal)
    );
}

#[test]
fn okuma_planarizes_to_its_hexagon() {
    let s = Structure::okuma(&Vehicle::unit()).unwrap();
    let p = planarize(&s).unwrap();
    let n = Vector3::new(1.0, 1.0, 1.0).normalize();
    assert!((p.normal - n).norm() < 1e-12);
    for r in &p.structure.rotors {
        assert!(r.pos.dot(&n).abs() < 1e-12);
        assert!((r.pos.norm() - 1.0).abs() < 1e-12);
    }
    assert!(rel_diff(&allocation_matrix(&p.structure), &allocation_matrix(&s)) < 1e-15);
}

proptest! {
    #[test]
    fn planarization_preserves_allocation(
        b in proptest::array::uniform6(-1.4..1.4f64),
        g in proptest::array::uniform6(-1.4..1.4f64),
        slide in proptest::array::uniform6(-0.5..0.5f64),
        rot in rotation(),
    ) {
        let s = Structure::gtr(&Vehicle::table_3_2(), b, g).unwrap().slid(&slide).rotated(&rot);
        let p = planarize(&s).unwrap();
        for r in &p.structure.rotors {
            prop_assert!(r.pos.dot(&p.normal).abs() < 1e-12 * (1.0 + r.pos.norm()));
        }
        let b0 = allocation_matrix(&s);
        let b1 = allocation_matrix(&p.structure);
        prop_assert!(rel_diff(&b1, &b0) < 1e-13, "rel {}", rel_diff(&b1, &b0));
    }

    #[test]
    fn classification_recovers_sctr_and_pctr(
        (beta, gamma) in angles(),
        pctr in any::<bool>(),
        arm in 0.05..2.0f64,
        slide in proptest::array::uniform6(-0.5..0.5f64),
        rot in rotation(),
        order in permutation(),
    ) {
        let v = Vehicle { arm, ..Vehicle::table_3_2() };
        let canon = if pctr { Structure::pctr(&v, beta, gamma) } else { Structure::sctr(&v, beta, gamma) }.unwrap();
        let s = canon.slid(&slide).rotated(&rot).permuted(&order).unwrap();
        let c = classify(&s);
        let want = if beta.abs() < 1e-9 { Class::Both } else if pctr { Class::Pctr } else { Class::Sctr };
        prop_assert_eq!(c.class, want);
        let fit = c.fit.unwrap();
        prop_assert!((fit.beta - beta).abs() < 1e-9, "beta {} vs {}", fit.beta, beta);
        prop_assert!((fit.gamma - gamma).abs() < 1e-9, "gamma {} vs {}", fit.gamma, gamma);
        prop_assert!((fit.arm - arm).abs() < 1e-9 * arm);
        prop_assert!(fit.inertia_symmetric);
        // Rebuilding the canonical form in the found frame and numbering gives the same B.
        let rebuilt = canon.rotated(&fit.plane_rot);
        let b_s = allocation_matrix(&s);
        let b_r = allocation_matrix(&rebuilt);
        for k in 0..6 {
            let d = (b_s.column(fit.order[k]) - b_r.column(k)).norm();
            prop_assert!(d < 1e-9 * b_s.norm(), "column {}: {}", k, d);
        }
        // The recovered frame is the canonical one up to the three-fold symmetry.
        let rel = rot.transpose() * fit.plane_rot;
        let best = (0..3)
            .map(|j| (rel - rot_z(2.0 * PI * j as f64 / 3.0)).norm())
            .fold(f64::INFINITY, f64::min);
        prop_assert!(best < 1e-9, "frame off by {}", best);
    }
}
