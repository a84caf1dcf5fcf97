//! The tracking rollout against independent truths: central finite differences of its cost,
//! and the refusals of bad input.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::Tracking;
use crate::lie::{rot_x, rot_z, Se3};
use crate::nmpc::model::Rollout;
use crate::nmpc::{NmpcError, Problem, Settings, State, Workspace};

/// A reference that climbs, turns and rolls: stage `k` at `t = 0.05k` s.
fn moving_pose(k: usize) -> Se3 {
    let t = 0.05 * k as f64;
    let rot = rot_z(0.3 + 0.8 * t) * rot_x(0.2 * libm::sin(3.0 * t));
    Se3::new(rot, Vector3::new(0.4 * t, libm::sin(t), 1.0 + 0.3 * t * t))
}

fn problem(input_raw: bool) -> Problem {
    let q = Matrix6::from_diagonal(&Vector6::new(5.0, 4.0, 3.0, 2.0, 1.5, 1.0));
    let v = Matrix6::identity() * 0.7;
    let u = Matrix6::identity();
    let p = if input_raw {
        Problem::energy(0.05, 9.81, &q, &v, &u).unwrap()
    } else {
        Problem::new(0.05, 9.81, &q, &v, &u).unwrap()
    };
    p.with_external_acceleration(&Vector3::new(0.2, -0.1, 0.3))
        .unwrap()
}

fn inputs<const N: usize>() -> [Vector6<f64>; N] {
    core::array::from_fn(|k| {
        let s = k as f64;
        Vector6::new(
            0.1 * libm::sin(s),
            -0.2 * libm::cos(0.5 * s),
            4.9 + 0.1 * s,
            0.3 * libm::sin(0.7 * s),
            -0.1,
            0.05 * s,
        )
    })
}

#[test]
fn the_adjoint_gradient_matches_central_differences() {
    const N: usize = 8;
    for raw in [false, true] {
        let p = problem(raw);
        let mut tr = Tracking::<N>::new();
        tr.set_poses(p.period(), moving_pose).unwrap();
        tr.prepare(&p).unwrap();
        let x0 = State {
            psi: Vector6::new(0.05, -0.02, 0.03, 0.1, -0.05, 0.08),
            twist: Vector6::new(0.2, 0.1, -0.1, 0.3, -0.2, 0.4),
        };
        let u = inputs::<N>();
        let mut ro = Rollout::<N>::default();
        tr.run(&mut ro, &p, &x0, &u).unwrap();
        let mut g = [Vector6::zeros(); N];
        assert!(tr.gradient(&ro, &p, &u, &mut g));
        let h = 1e-6;
        for k in 0..N {
            for i in 0..6 {
                let mut up = u;
                up[k][i] += h;
                let mut dn = u;
                dn[k][i] -= h;
                let cp = tr.run(&mut ro, &p, &x0, &up).unwrap();
                let cm = tr.run(&mut ro, &p, &x0, &dn).unwrap();
                let fd = (cp - cm) / (2.0 * h);
                assert!(
                    libm::fabs(fd - g[k][i]) < 1e-6 * (1.0 + libm::fabs(fd)),
                    "raw {raw}, stage {k}, axis {i}: adjoint {} against {fd}",
                    g[k][i]
                );
            }
        }
    }
}

#[test]
fn bad_input_is_an_error_status() {
    const N: usize = 5;
    let p = problem(false);
    let mut ws = Workspace::<N, 4>::new();
    let x0 = State::default();
    let s = Settings::default();
    let mut tr = Tracking::<N>::new();
    assert_eq!(
        ws.solve_tracking(&p, &mut tr, &x0, &s, None),
        Err(NmpcError::InvalidReference)
    );
    assert_eq!(
        tr.set_poses(0.0, moving_pose),
        Err(NmpcError::InvalidPeriod)
    );
    let nan_pose = |k: usize| {
        let mut g = moving_pose(k);
        if k == 3 {
            g.pos.x = f64::NAN;
        }
        g
    };
    assert_eq!(
        tr.set_poses(0.05, nan_pose),
        Err(NmpcError::InvalidReference)
    );
    assert!(!tr.is_set());
    let sheared = |k: usize| {
        Se3::new(
            Matrix3::identity() * (1.0 + 0.01 * k as f64),
            Vector3::zeros(),
        )
    };
    assert_eq!(
        tr.set_poses(0.05, sheared),
        Err(NmpcError::InvalidReference)
    );
    // A half turn between two stages has no Cayley twist.
    let flip = |k: usize| {
        Se3::new(
            rot_z(if k > 2 { core::f64::consts::PI } else { 0.0 }),
            Vector3::zeros(),
        )
    };
    assert!(matches!(
        tr.set_poses(0.05, flip),
        Err(NmpcError::Geometry(_))
    ));
    assert_eq!(
        tr.set_trajectory(
            &crate::trajectory::Trajectory::<2>::new(&[
                crate::trajectory::Waypoint::ORIGIN,
                crate::trajectory::Waypoint::new(1.0, [1.0, 0.0, 0.0], [0.0; 3]),
            ])
            .unwrap(),
            f64::NAN,
            0.05
        ),
        Err(NmpcError::InvalidReference)
    );
    tr.set_poses(0.1, moving_pose).unwrap();
    assert_eq!(
        ws.solve_tracking(&p, &mut tr, &x0, &s, None),
        Err(NmpcError::InvalidPeriod)
    );
    tr.set_poses(0.05, moving_pose).unwrap();
    let bad = State {
        psi: Vector6::repeat(f64::NAN),
        twist: Vector6::zeros(),
    };
    assert_eq!(
        ws.solve_tracking(&p, &mut tr, &bad, &s, None),
        Err(NmpcError::NonFiniteState)
    );
    let newton = Settings {
        relinearize: true,
        ..Settings::default()
    };
    assert_eq!(
        ws.solve_tracking(&p, &mut tr, &x0, &newton, None),
        Err(NmpcError::TrackingUnsupported)
    );
    let r = ws.solve_tracking(&p, &mut tr, &x0, &s, None).unwrap();
    assert!(r.cost.is_finite());
    assert!(ws.inputs().iter().all(|u| u.iter().all(|c| c.is_finite())));
}

#[test]
fn the_compile_time_tracking_solves_as_a_new_one() {
    const N: usize = 6;
    let p = problem(false);
    let x0 = State {
        psi: Vector6::new(0.1, 0.0, -0.05, 0.0, 0.02, 0.0),
        twist: Vector6::zeros(),
    };
    let mut reports = [None, None];
    for (i, mut tr) in [Tracking::<N>::EMPTY, Tracking::<N>::new()]
        .into_iter()
        .enumerate()
    {
        tr.set_poses(p.period(), moving_pose).unwrap();
        let mut ws = Workspace::<N, 4>::EMPTY;
        let r = ws
            .solve_tracking(&p, &mut tr, &x0, &Settings::default(), None)
            .unwrap();
        reports[i] = Some((r.cost.to_bits(), ws.first_input()));
    }
    assert_eq!(reports[0], reports[1]);
}
