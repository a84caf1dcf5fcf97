//! Tests of the preconditioner against finite differences of the exact gradient.

use super::*;
use crate::lie::rot_x;
use crate::nmpc::model::Rollout;
use crate::nmpc::problem::State;

const N: usize = 8;

/// Gradient of the condensed cost at `u` (exact adjoint).
fn gradient(p: &Problem, x0: &State, u: &[Vector6<f64>; N]) -> [Vector6<f64>; N] {
    let mut ro = Rollout::<N>::default();
    ro.run(p, x0, u).unwrap();
    let mut gr = [Vector6::zeros(); N];
    assert!(ro.adjoint_gradient(p, u, &mut gr));
    gr
}

/// Column `(k, i)` of the Hessian at `u` by central differences of the exact gradient.
fn hessian_column(
    p: &Problem,
    x0: &State,
    u: &[Vector6<f64>; N],
    k: usize,
    i: usize,
) -> [Vector6<f64>; N] {
    let h = 1e-5;
    let (mut up, mut um) = (*u, *u);
    up[k][i] += h;
    um[k][i] -= h;
    let (gp, gm) = (gradient(p, x0, &up), gradient(p, x0, &um));
    let mut col = [Vector6::zeros(); N];
    for j in 0..N {
        col[j] = (gp[j] - gm[j]) / (2.0 * h);
    }
    col
}

/// Largest deviation of `col` from the unit vector `e_(k, i)`.
fn unit_error(col: &[Vector6<f64>; N], k: usize, i: usize) -> f64 {
    let mut worst = 0.0f64;
    for (j, cj) in col.iter().enumerate() {
        for (l, c) in cj.iter().enumerate() {
            let e = if j == k && l == i { 1.0 } else { 0.0 };
            worst = worst.max((c - e).abs());
        }
    }
    worst
}

/// At the reference (zero state, hover input) the co-states vanish, so the Hessian of the
/// condensed cost is exactly the linearised one: the preconditioner must invert it.
#[test]
fn inverts_the_hessian_at_the_reference() {
    let qp = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 0.5, 1.5, 1.0, 3.0));
    let qv = Matrix6::from_diagonal(&Vector6::new(0.5, 1.0, 1.0, 2.0, 0.3, 1.0));
    let mut qu = Matrix6::identity() * 0.7;
    qu[(0, 4)] = 0.2;
    qu[(4, 0)] = 0.2;
    for g in [0.0, 9.8] {
        let p = Problem::new(0.1, g, &qp, &qv, &qu)
            .unwrap()
            .with_reference_attitude(&rot_x(0.3))
            .unwrap();
        let mut pre = LqPreconditioner::<N>::default();
        assert!(pre.ensure(&p));
        let x0 = State::default();
        let u0 = [p.input_reference(); N];
        let free = [Vector6::repeat(1.0); N];
        let mut kappa = [Vector6::zeros(); N];
        for k in 0..N {
            for i in 0..6 {
                let mut col = hessian_column(&p, &x0, &u0, k, i);
                pre.apply(&free, &mut col, &mut kappa);
                let err = unit_error(&col, k, i);
                assert!(err < 1e-6, "G {g}: column ({k},{i}): {err}");
            }
        }
    }
}

/// Away from the reference, along a rollout of arbitrary inputs, the Newton rebuild must
/// invert the exact Hessian of the condensed cost (central differences of the exact
/// gradient), reduced to the free inputs when some are held at a bound.
#[test]
fn newton_rebuild_inverts_the_hessian_along_a_trajectory() {
    let qp = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 0.5, 1.5, 1.0, 3.0));
    let qv = Matrix6::from_diagonal(&Vector6::new(0.5, 1.0, 1.0, 2.0, 0.3, 1.0));
    let mut qu = Matrix6::identity() * 0.7;
    qu[(1, 5)] = 0.1;
    qu[(5, 1)] = 0.1;
    let x0 = far_state();
    for (g, masked) in [(0.0, false), (9.8, false), (9.8, true)] {
        let p = Problem::new(0.1, g, &qp, &qv, &qu)
            .unwrap()
            .with_reference_attitude(&rot_x(0.3))
            .unwrap();
        let u0 = far_inputs(&p);
        let mut free = [Vector6::repeat(1.0); N];
        if masked {
            free[2][1] = 0.0;
            free[5][4] = 0.0;
            free[N - 1][0] = 0.0;
        }
        let mut ro = Rollout::<N>::default();
        ro.run(&p, &x0, &u0).unwrap();
        let mut pre = LqPreconditioner::<N>::default();
        assert!(pre.rebuild_at(&p, &ro, &free, true), "G {g}");
        let mut kappa = [Vector6::zeros(); N];
        for k in 0..N {
            for i in (0..6).filter(|&i| free[k][i] == 1.0) {
                let mut col = hessian_column(&p, &x0, &u0, k, i);
                pre.apply(&free, &mut col, &mut kappa);
                let err = unit_error(&col, k, i);
                assert!(
                    err < 1e-5,
                    "G {g}, masked {masked}: column ({k},{i}): {err}"
                );
            }
        }
        // Gauss–Newton drops the second-order terms: far from the reference it is not
        // the inverse (the test above would fail for it).
        assert!(pre.rebuild_at(&p, &ro, &free, false));
        let mut col = hessian_column(&p, &x0, &u0, 1, 3);
        pre.apply(&free, &mut col, &mut kappa);
        let err = unit_error(&col, 1, 3);
        assert!(err > 1e-3, "G {g}: Gauss–Newton error {err}");
    }
}

/// A problem with gravity and a trajectory far from the reference, for the build tests.
fn gravity_trajectory() -> (Problem, Rollout<N>) {
    let qp = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 0.5, 1.5, 1.0, 3.0));
    let qv = Matrix6::from_diagonal(&Vector6::new(0.5, 1.0, 1.0, 2.0, 0.3, 1.0));
    let qu = Matrix6::identity() * 0.7;
    let p = Problem::new(0.1, 9.8, &qp, &qv, &qu)
        .unwrap()
        .with_reference_attitude(&rot_x(0.3))
        .unwrap();
    let mut ro = Rollout::<N>::default();
    ro.run(&p, &far_state(), &far_inputs(&p)).unwrap();
    (p, ro)
}

/// A state far from the reference, in position, attitude and twist.
fn far_state() -> State {
    State {
        psi: Vector6::new(2.0, -1.0, 0.5, 0.3, -0.2, 0.25),
        twist: Vector6::new(0.5, 0.8, -0.3, 0.2, -0.4, 0.3),
    }
}

/// Inputs varying along the horizon around the input reference of `p`.
fn far_inputs(p: &Problem) -> [Vector6<f64>; N] {
    let mut u0 = [p.input_reference(); N];
    for (k, uk) in u0.iter_mut().enumerate() {
        let s = k as f64;
        *uk += Vector6::new(0.3 * s.sin(), -0.2, 0.1 * s, 0.2 * s.cos(), 0.1, -0.15);
    }
    u0
}

/// A build spread over calls of [`BackgroundBuild::advance`] (any number of stages per call)
/// is the model [`LqPreconditioner::rebuild_at`] computes in one go, to the last bit; it is
/// unusable until its last stage, and starting over for another problem discards it.
#[test]
fn background_build_equals_the_rebuild() {
    let (p, ro) = gravity_trajectory();
    let (qp, qv, qu) = (p.q_pose.matrix(), p.q_twist.matrix(), p.q_input.matrix());
    let mut free = [Vector6::repeat(1.0); N];
    free[2][1] = 0.0;
    free[N - 1][0] = 0.0;
    let mut sync = LqPreconditioner::<N>::default();
    assert!(sync.rebuild_at(&p, &ro, &free, true));
    for stages in [1, 3, N] {
        let mut bg = BackgroundBuild::<N>::default();
        let mut pre = LqPreconditioner::<N>::default();
        assert!(bg.needs_start(&p));
        let (r, f) = bg.snapshot_mut();
        *r = ro;
        *f = free;
        bg.start(&mut pre, &p);
        let mut calls = 0;
        loop {
            assert!(!pre.is_model_of(&p), "usable before its last stage");
            calls += 1;
            match bg.advance(&mut pre, &p, stages) {
                BuildProgress::Building => {}
                BuildProgress::Done => break,
                BuildProgress::Failed => panic!("build failed"),
            }
        }
        assert_eq!(calls, N.div_ceil(stages));
        // Done: the model is usable and the next call starts a new build.
        assert!(pre.is_model_of(&p));
        assert!(bg.needs_start(&p));
        for k in 0..N {
            assert_eq!(pre.gain_t[k], sync.gain_t[k], "stages {stages}, gains {k}");
            assert_eq!(pre.s_inv[k], sync.s_inv[k]);
            assert_eq!(pre.bpa[k], sync.bpa[k]);
            assert_eq!(pre.tv.released[k], sync.tv.released[k]);
        }
    }
    // Another problem (a different period) while a build is in progress: the build must
    // start over rather than mix two problems.
    let mut bg = BackgroundBuild::<N>::default();
    let mut pre = LqPreconditioner::<N>::default();
    let (r, f) = bg.snapshot_mut();
    *r = ro;
    *f = free;
    bg.start(&mut pre, &p);
    assert_eq!(bg.advance(&mut pre, &p, 2), BuildProgress::Building);
    let p2 = Problem::new(0.05, 9.8, &qp, &qv, &qu).unwrap();
    assert!(bg.needs_start(&p2));
    assert_eq!(bg.advance(&mut pre, &p2, N), BuildProgress::Failed);
    assert!(!pre.is_model_of(&p) && !pre.is_model_of(&p2));
}

/// [`LqPreconditioner::realign`] runs the build's Riccati recursion again: for the build's
/// own mask it gives the build's gains to the last bit, for another mask those of a
/// rebuild with that mask, and after the horizon moved on it moves the stage
/// linearisations along (the last one standing in beyond the model).
#[test]
fn realign_reruns_the_riccati_recursion_of_the_build() {
    let (p, ro) = gravity_trajectory();
    let all = [Vector6::repeat(1.0); N];
    let mut masked = all;
    masked[1][2] = 0.0;
    masked[4][5] = 0.0;
    let same = |a: &LqPreconditioner<N>, b: &LqPreconditioner<N>| {
        (0..N).all(|k| {
            a.gain_t[k] == b.gain_t[k]
                && a.s_inv[k] == b.s_inv[k]
                && a.bpa[k] == b.bpa[k]
                && a.tv.released[k] == b.tv.released[k]
        })
    };
    let background = |free: &[Vector6<f64>; N]| {
        let mut bg = BackgroundBuild::<N>::default();
        let mut pre = LqPreconditioner::<N>::default();
        let (r, f) = bg.snapshot_mut();
        *r = ro;
        *f = *free;
        bg.start(&mut pre, &p);
        assert_eq!(bg.advance(&mut pre, &p, N), BuildProgress::Done);
        pre
    };
    let built = background(&all);
    let with_mask = background(&masked);
    assert!(!same(&built, &with_mask));
    // A rebuild keeps no stage Hessians: realigning leaves its gains as they are.
    let mut sync = LqPreconditioner::<N>::default();
    assert!(sync.rebuild_at(&p, &ro, &all, true));
    assert!(same(&sync, &built));
    assert!(sync.realign(&masked) && same(&sync, &built));

    let mut pre = built;
    assert!(!pre.mask_differs(&all) && pre.mask_differs(&masked));
    assert!(pre.realign(&all));
    assert!(same(&pre, &built));
    assert!(pre.realign(&masked));
    assert!(same(&pre, &with_mask) && pre.is_model_of(&p));
    assert!(!pre.mask_differs(&masked));

    // Two periods on: stage k of the horizon is stage k + 2 of the build.
    let mut pre = built;
    pre.advance_offset();
    pre.advance_offset();
    assert!(pre.realign(&all));
    for k in 0..N {
        let b = (k + 2).min(N - 1);
        assert_eq!(pre.tv.stage[k].fp, built.tv.stage[b].fp, "stage {k}");
        assert_eq!(pre.tv.stage[k].gw, built.tv.stage[b].gw, "stage {k}");
        assert_eq!(pre.tv.hess[k], built.tv.hess[b], "stage {k}");
    }
    assert!(pre.is_model_of(&p) && pre.tv.offset == 0);
    // The reference gains are not a relinearised model: nothing to realign.
    let mut reference = LqPreconditioner::<N>::default();
    assert!(reference.ensure(&p));
    assert!(!reference.realign(&all));
}

/// Inputs free at the rebuild that turn active later: after [`LqPreconditioner::prepare`]
/// the model is the exact inverse of the Hessian reduced to the smaller free set (the
/// Schur-complement update), where masking alone is not; the cached columns serve any
/// later subset, and more removals than [`SCHUR_MAX`] fall back to masking.
#[test]
fn prepare_reduces_the_rebuilt_model_to_a_smaller_free_set() {
    let (p, ro) = gravity_trajectory();
    let (x0, u0) = (far_state(), far_inputs(&p));
    let mut built = [Vector6::repeat(1.0); N];
    built[2][1] = 0.0;
    let mut pre = LqPreconditioner::<N>::default();
    assert!(pre.rebuild_at(&p, &ro, &built, true));
    let mut kappa = [Vector6::zeros(); N];
    let worst = |pre: &LqPreconditioner<N>, free: &[Vector6<f64>; N]| {
        let mut kappa = [Vector6::zeros(); N];
        let mut worst = 0.0f64;
        for k in 0..N {
            for i in (0..6).filter(|&i| free[k][i] == 1.0) {
                let mut col = hessian_column(&p, &x0, &u0, k, i);
                pre.apply(free, &mut col, &mut kappa);
                worst = worst.max(unit_error(&col, k, i));
            }
        }
        worst
    };
    let mut smaller = built;
    for (k, i) in [(1, 3), (4, 0), (6, 5), (N - 1, 2)] {
        smaller[k][i] = 0.0;
    }
    // Masking alone is not the reduced inverse.
    let masked = worst(&pre, &smaller);
    assert!(masked > 1e-3, "masked: {masked}");
    pre.prepare(&smaller, &mut kappa);
    let err = worst(&pre, &smaller);
    assert!(err < 1e-5, "after prepare: {err}");
    // A subset of the cached columns, then a set that needs new ones (and evicts).
    let mut fewer = built;
    fewer[4][0] = 0.0;
    pre.prepare(&fewer, &mut kappa);
    assert!(worst(&pre, &fewer) < 1e-5);
    let mut other = smaller;
    for (k, i) in [(0, 0), (3, 4), (5, 1), (7, 0), (2, 3)] {
        other[k][i] = 0.0;
    }
    // Eight removals, five of them new: one cached column, (1, 3), is evicted.
    other[1][3] = 1.0;
    pre.prepare(&other, &mut kappa);
    assert!(worst(&pre, &other) < 1e-5);
    // Beyond SCHUR_MAX removals: masking, finite.
    let mut many = built;
    for m in many.iter_mut() {
        m[0] = 0.0;
        m[4] = 0.0;
    }
    pre.prepare(&many, &mut kappa);
    let mut x = [Vector6::repeat(1.0); N];
    pre.apply(&many, &mut x, &mut kappa);
    assert!(x.iter().all(|v| v.iter().all(|c| c.is_finite())));
    // Back to the build's own free set: no correction.
    pre.prepare(&built, &mut kappa);
    assert!(worst(&pre, &built) < 1e-5);
}

/// Inputs removed at the rebuild (active then) that are free when the gains are applied
/// get a positive diagonal scaling of their own: not a zero direction, and no effect on
/// the other inputs, so the applied operator stays symmetric positive definite.
#[test]
fn inputs_released_after_the_rebuild_get_their_own_scaling() {
    let i6 = Matrix6::identity();
    let p = Problem::new(0.1, 9.8, &i6, &i6, &(i6 * 0.7)).unwrap();
    let x0 = State {
        psi: Vector6::new(1.0, -0.5, 0.2, 0.2, -0.1, 0.3),
        twist: Vector6::new(0.3, -0.2, 0.1, 0.1, 0.2, -0.2),
    };
    let u0 = [p.input_reference() + Vector6::repeat(0.05); N];
    let mut ro = Rollout::<N>::default();
    ro.run(&p, &x0, &u0).unwrap();
    let mut built = [Vector6::repeat(1.0); N];
    built[2][1] = 0.0;
    built[5][4] = 0.0;
    let mut pre = LqPreconditioner::<N>::default();
    assert!(pre.rebuild_at(&p, &ro, &built, true));
    let all = [Vector6::repeat(1.0); N];
    assert!(pre.excludes_free(&all));
    assert!(!pre.excludes_free(&built));
    let mut kappa = [Vector6::zeros(); N];
    let mut x = [Vector6::zeros(); N];
    for (k, xk) in x.iter_mut().enumerate() {
        *xk = Vector6::new(0.3, -1.0, 0.5 * k as f64, 0.2, 1.0, -0.4);
    }
    // On the inputs of the build, the same as the reduced inverse.
    let (mut with_all, mut with_built) = (x, x);
    pre.apply(&all, &mut with_all, &mut kappa);
    pre.apply(&built, &mut with_built, &mut kappa);
    for k in 0..N {
        for i in 0..6 {
            if built[k][i] == 1.0 {
                assert!(
                    (with_all[k][i] - with_built[k][i]).abs() < 1e-12,
                    "({k},{i})"
                );
            }
        }
    }
    // A released input maps onto itself only, with a positive factor.
    for (k, i) in [(2, 1), (5, 4)] {
        let mut e = [Vector6::zeros(); N];
        e[k][i] = 1.0;
        pre.apply(&all, &mut e, &mut kappa);
        assert!(e[k][i] > 0.0 && e[k][i].is_finite());
        e[k][i] = 0.0;
        let off: f64 = e.iter().map(|v| v.amax()).fold(0.0, f64::max);
        assert_eq!(off, 0.0, "({k},{i}) couples to other inputs");
    }
}

#[test]
fn singular_input_weight_is_reported() {
    let i = Matrix6::identity();
    let p = Problem::new(0.1, 9.8, &i, &i, &Matrix6::zeros()).unwrap();
    let mut pre = LqPreconditioner::<N>::default();
    // Q_u = 0 still gives S = T²P_VV > 0 here; a zero twist and pose weight as well does not.
    let z = Matrix6::zeros();
    let p0 = Problem::new(0.1, 9.8, &z, &z, &z).unwrap();
    assert!(pre.ensure(&p));
    assert!(!pre.ensure(&p0));
}
