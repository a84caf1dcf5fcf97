//! Fig. 5.2 (section 5.1): integrating `ġ = g V̂` with a constant body twist
//! `V = (0.5, 0, 0, 0.2, 0.1, 0.3)` (m/s, rad/s), period `T = 0.3` s, 100 steps from the identity.
//! Forward Euler leaves SE(3); the Cayley integrator stays on it and is exact for a constant twist.

use fahex_core::lie::{cay, exp_to_cay, hat6, Se3};
use fahex_core::{Matrix4, Vector6};

const T: f64 = 0.3;
const STEPS: usize = 100;

fn twist() -> Vector6<f64> {
    Vector6::new(0.5, 0.0, 0.0, 0.2, 0.1, 0.3)
}

/// Forward Euler `g ← g + g V̂ T` on the 4×4 matrix; returns det of the rotation block per step.
fn euler_dets() -> [f64; STEPS] {
    let step = Matrix4::identity() + hat6(&twist()) * T;
    let mut g = Matrix4::identity();
    let mut dets = [0.0; STEPS];
    for d in dets.iter_mut() {
        g *= step;
        *d = g.fixed_view::<3, 3>(0, 0).determinant();
    }
    dets
}

#[test]
fn euler_leaves_so3() {
    let dets = euler_dets();
    let last = dets[STEPS - 1];
    println!("Euler: det of the rotation block after {STEPS} steps = {last:.6}");
    // Each step scales the determinant by det(I + ω̂T) = 1 + ‖ω‖²T², so it grows monotonically.
    let w2 = 0.2f64 * 0.2 + 0.1 * 0.1 + 0.3 * 0.3;
    let closed = libm::pow(1.0 + w2 * T * T, STEPS as f64);
    assert!((last - closed).abs() < 1e-9 * closed, "{last} vs {closed}");
    assert!(dets.windows(2).all(|w| w[1] > w[0]));
    assert!((3.3..3.7).contains(&last), "det {last}");
}

#[test]
fn cayley_integrator_stays_on_se3_and_matches_exp() {
    let v = twist();
    let vc = exp_to_cay(&(v * T)).expect("ωT is far from a half turn") / T;
    let step_cay = cay(&(vc * T));
    let step_exp = Se3::exp(&(v * T));
    let mut g_cay = Se3::identity();
    let mut g_exp = Se3::identity();
    let mut worst_orth: f64 = 0.0;
    let mut worst_gap: f64 = 0.0;
    for _ in 0..STEPS {
        g_cay = g_cay * step_cay;
        g_exp = g_exp * step_exp;
        let e = g_cay.orthonormality_error();
        let det = g_cay.rot.determinant();
        assert!(e < 1e-12, "orthonormality error {e}");
        assert!((det - 1.0).abs() < 1e-12, "det {det}");
        worst_orth = worst_orth.max(e);
        worst_gap = worst_gap.max((g_cay.to_matrix4() - g_exp.to_matrix4()).norm());
    }
    println!(
        "Cayley: worst orthonormality error {worst_orth:.3e}, worst gap to exp-map {worst_gap:.3e}"
    );
    assert!(worst_gap < 1e-12, "gap {worst_gap}");
    // Exact for a constant twist: the pose after k steps lies on the one-parameter subgroup,
    // g_k = exp(k V̂ T) (any angle; here k‖ω‖T ≈ 11.2 rad).
    let direct = Se3::exp(&(v * (T * STEPS as f64)));
    let gap = (g_cay.to_matrix4() - direct.to_matrix4()).norm();
    println!("Cayley: gap to exp(100 V̂ T) {gap:.3e}");
    assert!(gap < 1e-12, "gap {gap}");
}
