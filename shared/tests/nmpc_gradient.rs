//! The NMPC gradient: adjoint sweep and forward-sensitivity recursion (5.16) against central
//! finite differences of the cost, on random problems with and without gravity.

use fahex_core::lie::{rot_x, rot_y, rot_z};
use fahex_core::nmpc::{Problem, Rollout, SensitivityScratch, State};
use fahex_core::{Matrix6, Vector6};
use proptest::prelude::*;

const N: usize = 10;

fn v6(r: f64) -> impl Strategy<Value = Vector6<f64>> {
    proptest::array::uniform6(-r..r).prop_map(|a| Vector6::from_column_slice(&a))
}

/// Symmetric positive semidefinite weight: diagonal or L Lᵀ.
fn weight() -> impl Strategy<Value = Matrix6<f64>> {
    (
        proptest::array::uniform6(0.1..3.0f64),
        proptest::bool::ANY,
        v6(0.5),
        v6(0.5),
    )
        .prop_map(|(d, full, a, b)| {
            let diag = Matrix6::from_diagonal(&Vector6::from_column_slice(&d));
            if full {
                let l = diag + a * b.transpose();
                l * l.transpose() * 0.5
            } else {
                diag
            }
        })
}

#[derive(Debug, Clone)]
struct Case {
    problem: Problem,
    state: State,
    u: [Vector6<f64>; N],
}

fn case(gravity: bool) -> impl Strategy<Value = Case> {
    (
        weight(),
        weight(),
        weight(),
        0.02..0.2f64,
        proptest::array::uniform3(-3.0..3.0f64),
        v6(1.0),
        v6(1.0),
        proptest::array::uniform10(v6(2.0)),
        proptest::bool::ANY,
    )
        .prop_map(move |(qp, qv, qu, t, ang, psi, tw, u, raw)| {
            let g = if gravity { 9.8 } else { 0.0 };
            let problem = if raw {
                Problem::energy(t, g, &qp, &qv, &qu).unwrap()
            } else {
                Problem::new(t, g, &qp, &qv, &qu).unwrap()
            };
            let r_ref = rot_z(ang[0]) * rot_y(ang[1]) * rot_x(ang[2]);
            let problem = problem.with_reference_attitude(&r_ref).unwrap();
            Case {
                problem,
                state: State { psi, twist: tw },
                u,
            }
        })
}

fn rel_err(a: &[Vector6<f64>; N], b: &[Vector6<f64>; N]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).norm_squared()).sum();
    let den: f64 = b.iter().map(|y| y.norm_squared()).sum();
    (num / den.max(1e-300)).sqrt()
}

fn check(c: &Case) -> Result<(), TestCaseError> {
    let mut ro = Rollout::<N>::default();
    let Some(_) = ro.run(&c.problem, &c.state, &c.u) else {
        // A random sequence may drive the rotation through a singular step; nothing to check.
        return Ok(());
    };
    // Trajectories that pass close to a half turn (Cayley parameter in the hundreds) make the
    // cost so steep that central differences lose their digits; keep to the flying regime.
    let max_psi = (1..=N)
        .map(|k| ro.predicted(k).unwrap().psi.norm())
        .fold(0.0, f64::max);
    prop_assume!(max_psi < 50.0);
    let mut g_adj = [Vector6::zeros(); N];
    prop_assert!(ro.adjoint_gradient(&c.problem, &c.u, &mut g_adj));
    let mut g_fwd = [Vector6::zeros(); N];
    let mut scratch = SensitivityScratch::<N>::default();
    prop_assert!(scratch.gradient(&c.problem, &ro, &c.u, &mut g_fwd));
    let mut g_fd = [Vector6::zeros(); N];
    let mut probe = Rollout::<N>::default();
    for k in 0..N {
        for i in 0..6 {
            let h = 1e-5 * (1.0 + c.u[k][i].abs());
            let mut up = c.u;
            let mut um = c.u;
            up[k][i] += h;
            um[k][i] -= h;
            let (Some(fp), Some(fm)) = (
                probe.run(&c.problem, &c.state, &up),
                probe.run(&c.problem, &c.state, &um),
            ) else {
                return Ok(());
            };
            g_fd[k][i] = (fp - fm) / (2.0 * h);
        }
    }
    let e_adj = rel_err(&g_adj, &g_fd);
    let e_fwd = rel_err(&g_fwd, &g_fd);
    prop_assert!(e_adj < 1e-6, "adjoint vs finite differences: {e_adj}");
    prop_assert!(
        e_fwd < 1e-6,
        "forward sensitivity vs finite differences: {e_fwd}"
    );
    prop_assert!(rel_err(&g_adj, &g_fwd) < 1e-10);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn gradients_match_finite_differences_with_gravity(c in case(true)) {
        check(&c)?;
    }

    #[test]
    fn gradients_match_finite_differences_without_gravity(c in case(false)) {
        check(&c)?;
    }
}
