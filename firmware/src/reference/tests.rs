use super::*;
use crate::config::ScheduleEntry;
use fahex_core::config::WaypointFile;
use fahex_core::lie::{exp_so3, log_so3};
use fahex_core::trajectory::rot_of_rpy;

fn cfg() -> FirmwareConfig {
    let mut c = FirmwareConfig::default();
    c.reference.schedule = vec![
        ScheduleEntry {
            at_s: 15.0,
            position_m: [0.0, -1.0, 0.8],
            yaw_rad: 0.0,
        },
        ScheduleEntry {
            at_s: 25.0,
            position_m: [0.0, 1.0, 0.8],
            yaw_rad: 0.5,
        },
    ];
    c
}

fn pos(p: [f64; 3]) -> ReferenceRequest {
    ReferenceRequest::Position {
        p,
        yaw: None,
        velocity: None,
        accel: None,
    }
}

fn wp(t_s: f64, position_m: [f64; 3], rpy_rad: [f64; 3]) -> WaypointFile {
    WaypointFile {
        t_s,
        position_m,
        rpy_rad,
    }
}

fn rot_err(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    log_so3(&(a.transpose() * b)).norm()
}

#[test]
fn schedule_steps_after_arming_and_gcs_overrides() {
    let mut r = ReferenceManager::new(&cfg());
    assert_eq!(r.update(0.0, None, true), None);
    assert_eq!(r.update(14.9, Some(14.9), true), None);
    assert_eq!(r.pose().pos, Vector3::new(0.0, 0.0, 0.8));
    assert_eq!(
        r.update(15.0, Some(15.0), true),
        Some(ReferenceEvent::ScheduleStep)
    );
    assert_eq!(r.pose().pos.y, -1.0);
    assert_eq!(
        r.update(30.0, Some(30.0), true),
        Some(ReferenceEvent::ScheduleStep)
    );
    assert_eq!(r.pose().rot, rot_z(0.5));
    r.on_arm(40.0);
    assert_eq!(r.pose().pos.y, 0.0);
    r.request(41.0, &pos([1.0, 2.0, 1.0])).unwrap();
    assert_eq!(
        r.update(60.0, Some(20.0), true),
        None,
        "a ground-station reference stops the schedule"
    );
    assert_eq!(r.pose().pos, Vector3::new(1.0, 2.0, 1.0));
    let q = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
    r.request(
        61.0,
        &ReferenceRequest::Attitude {
            q: [q.w, q.i, q.j, q.k],
            omega: None,
        },
    )
    .unwrap();
    assert!((r.pose().rot - q.to_rotation_matrix().into_inner()).norm() < 1e-12);
    assert_eq!(r.pose().pos, Vector3::new(1.0, 2.0, 1.0));
    assert!(!r.motion(61.0).is_moving());
}

#[test]
fn yaw_alone_keeps_roll_and_pitch() {
    let mut r = ReferenceManager::new(&cfg());
    r.on_arm(0.0);
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3);
    r.request(
        1.0,
        &ReferenceRequest::Attitude {
            q: [q.w, q.i, q.j, q.k],
            omega: None,
        },
    )
    .unwrap();
    r.request(
        1.0,
        &ReferenceRequest::Position {
            p: [0.0, 0.0, 1.0],
            yaw: Some(0.5),
            velocity: None,
            accel: None,
        },
    )
    .unwrap();
    let want = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.5);
    assert!(rot_err(&r.pose().rot, &want.to_rotation_matrix().into_inner()) < 1e-12);
}

#[test]
fn bad_requests_are_refused_and_change_nothing() {
    let mut r = ReferenceManager::new(&cfg());
    let before = r.pose();
    let nan3 = Some([0.0, f64::NAN, 0.0]);
    for (req, why) in [
        (pos([f64::NAN, 0.0, 1.0]), ReferenceReject::Invalid),
        (
            ReferenceRequest::Position {
                p: [0.0, 0.0, 100.0],
                yaw: Some(0.0),
                velocity: None,
                accel: None,
            },
            ReferenceReject::OutOfBounds,
        ),
        (
            ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: None,
                velocity: nan3,
                accel: None,
            },
            ReferenceReject::Invalid,
        ),
        (
            ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: None,
                velocity: None,
                accel: Some([f64::INFINITY, 0.0, 0.0]),
            },
            ReferenceReject::Invalid,
        ),
        (
            ReferenceRequest::Attitude {
                q: [0.5, 0.0, 0.0, 0.0],
                omega: None,
            },
            ReferenceReject::Invalid,
        ),
        (
            ReferenceRequest::Attitude {
                q: [1.0, 0.0, 0.0, 0.0],
                omega: nan3,
            },
            ReferenceReject::Invalid,
        ),
    ] {
        assert_eq!(r.request(0.0, &req), Err(why));
    }
    assert_eq!(r.pose(), before);
    assert!(!r.motion(0.0).is_moving());
    let mut c = cfg();
    c.reference.accept_gcs = false;
    let mut r = ReferenceManager::new(&c);
    assert_eq!(
        r.request(0.0, &pos([0.0, 0.0, 1.0])),
        Err(ReferenceReject::NotAccepted)
    );
}

fn traj_cfg() -> FirmwareConfig {
    let mut c = cfg();
    c.reference.trajectory = vec![
        wp(2.0, [0.0, 0.0, 0.8], [0.0; 3]),
        wp(4.0, [0.5, 0.2, 1.0], [0.0, 0.1, 0.3]),
        wp(6.0, [1.0, 0.0, 0.8], [0.0; 3]),
    ];
    c
}

#[test]
fn trajectory_flies_after_arming_and_holds_its_end() {
    let c = traj_cfg();
    let planned = plan(&c).unwrap().unwrap();
    assert_eq!(planned.stretch, 1.0);
    let truth = planned.trajectory.clone();
    let mut r = ReferenceManager::with_trajectory(&c, Some(planned));
    assert_eq!(r.trajectory_state(), TrajectoryState::Pending);
    r.on_arm(10.0);
    assert_eq!(r.update(11.0, Some(1.0), true), None);
    assert!(!r.motion(11.0).is_moving());
    assert_eq!(
        r.update(12.0, Some(2.0), true),
        Some(ReferenceEvent::TrajectoryStarted)
    );
    assert_eq!(r.update(13.0, Some(3.0), true), None);
    // The horizon is the trajectory on the arming clock.
    let m = r.motion(13.0);
    for tau in [0.0, 0.35, 1.0] {
        let got = m.pose_after(tau).unwrap();
        let want = truth.sample(3.0 + tau).pose;
        assert!((got.pos - want.pos).norm() < 1e-12 && rot_err(&got.rot, &want.rot) < 1e-12);
    }
    assert!((r.pose_at(13.0).pos - truth.sample(3.0).pose.pos).norm() < 1e-12);
    assert!((r.pose().pos - truth.sample(3.0).pose.pos).norm() < 1e-12);
    assert_eq!(
        r.update(16.0, Some(6.0), true),
        Some(ReferenceEvent::TrajectoryDone)
    );
    assert!(!r.motion(16.5).is_moving());
    assert_eq!(r.pose().pos, Vector3::new(1.0, 0.0, 0.8));
    // The schedule still runs after it.
    assert_eq!(
        r.update(25.0, Some(15.0), true),
        Some(ReferenceEvent::ScheduleStep)
    );

    // Not started in the fallback; a ground station ends it where it is.
    r.on_arm(100.0);
    assert_eq!(
        r.update(102.5, Some(2.5), false),
        Some(ReferenceEvent::TrajectorySkipped)
    );
    assert_eq!(r.trajectory_state(), TrajectoryState::Stopped);
    assert_eq!(r.update(104.0, Some(4.0), true), None);
    r.on_arm(200.0);
    r.update(203.0, Some(3.0), true);
    assert_eq!(r.trajectory_state(), TrajectoryState::Running);
    r.request(
        203.5,
        &ReferenceRequest::Position {
            p: [0.2, 0.0, 1.0],
            yaw: None,
            velocity: None,
            accel: None,
        },
    )
    .unwrap();
    assert_eq!(r.trajectory_state(), TrajectoryState::Stopped);
    assert!(rot_err(&r.pose().rot, &truth.sample(3.5).pose.rot) < 1e-12);
    assert_eq!(r.pose().pos, Vector3::new(0.2, 0.0, 1.0));
    // The fallback's stop holds the pose the trajectory had reached.
    r.on_arm(300.0);
    r.update(303.0, Some(3.0), true);
    assert!(r.stop_trajectory(303.2));
    assert!((r.pose().pos - truth.sample(3.2).pose.pos).norm() < 1e-12);
    assert!(!r.stop_trajectory(303.3));
}

#[test]
fn plan_refuses_what_breaks_the_limits_or_the_box_and_stretches_on_request() {
    // One metre in 1.4 s from rest to rest: a peak acceleration of 10/√3 / 1.4² ≈ 2.95 m/s²
    // against the default 2 m/s².
    let mut c = cfg();
    c.reference.trajectory = vec![
        wp(1.0, [0.0, 0.0, 1.0], [0.0; 3]),
        wp(2.4, [1.0, 0.0, 1.0], [0.0; 3]),
    ];
    let e = plan(&c).unwrap_err();
    assert_eq!(e.field, "reference.trajectory");
    assert!(
        e.reason.contains("acceleration x") && e.reason.contains("limit 2 m/s²"),
        "{e}"
    );
    assert!(e.reason.contains("trajectory_time_scaling"), "{e}");
    c.reference.trajectory_time_scaling = true;
    let p = plan(&c).unwrap().unwrap();
    let peak = 10.0 / 3f64.sqrt() / (1.4 * 1.4);
    assert!(
        (p.stretch - (peak / 2.0).sqrt()).abs() < 1e-3,
        "{}",
        p.stretch
    );
    assert!(p.trajectory.check(&trajectory_limits(&c)).is_ok());
    assert_eq!(p.trajectory.start_s(), 1.0);

    // Inside the box at every waypoint, out of it in between (the spline overshoots).
    let mut c = cfg();
    c.limits.reference_min_m = [-1.0, -1.0, 0.0];
    c.limits.reference_max_m = [1.0, 1.0, 2.0];
    c.reference.trajectory = vec![
        wp(0.0, [0.0, 0.0, 1.0], [0.0; 3]),
        wp(3.0, [1.0, 0.0, 1.0], [0.0; 3]),
        wp(6.0, [1.0, 1.0, 1.0], [0.0; 3]),
    ];
    c.validate().unwrap();
    let e = plan(&c).unwrap_err();
    assert!(e.reason.contains("leaves the reference box"), "{e}");

    // Too many waypoints for the firmware's capacity.
    let mut c = cfg();
    c.reference.trajectory = (0..=TRAJECTORY_CAPACITY)
        .map(|i| wp(i as f64, [0.0, 0.0, 1.0], [0.0; 3]))
        .collect();
    let e = plan(&c).unwrap_err();
    assert!(e.reason.contains("room for 512"), "{e}");
}

#[test]
fn the_rotors_must_leave_a_margin_along_the_trajectory() {
    // At rest and level: every rotor carries mG / (6 cos γ) (sideward tilt γ = 0.4234).
    let mut c = cfg();
    c.reference.trajectory = vec![
        wp(1.0, [0.0, 0.0, 1.0], [0.0; 3]),
        wp(3.0, [0.0, 0.0, 1.0], [0.0; 3]),
    ];
    let env = plan(&c).unwrap().unwrap().thrusts;
    let hover = 0.63 * 9.8 / (6.0 * 0.4234f64.cos());
    assert!(
        (env.min_n - hover).abs() < 1e-9 && (env.max_n - hover).abs() < 1e-9,
        "{env:?}"
    );
    // Pitched 0.2 rad at rest: two rotors near the bottom of their range, still inside.
    let pitched = |p: f64| {
        vec![
            wp(1.0, [0.0, 0.0, 1.0], [0.0, p, 0.0]),
            wp(3.0, [0.0, 0.0, 1.0], [0.0, p, 0.0]),
        ]
    };
    c.reference.trajectory = pitched(0.2);
    let env = plan(&c).unwrap().unwrap().thrusts;
    assert!(env.min_n > 0.15 && env.min_n < 0.3, "{env:?}");
    // Pitched 0.25 rad the lightest rotors would need 0.02 N, less than the margin's 0.15 N.
    c.reference.trajectory = pitched(0.25);
    let e = plan(&c).unwrap_err();
    assert!(
        e.reason.contains("the rotors cannot fly it: rotor")
            && e.reason.contains("below 0.150..2.850 N"),
        "{e}"
    );
    // Without a margin it is flyable.
    c.limits.trajectory_thrust_margin = 0.0;
    assert!(plan(&c).is_ok());
}

#[test]
fn a_stream_is_extrapolated_from_its_feed_forward_and_held_when_it_stops() {
    let mut r = ReferenceManager::new(&cfg());
    r.on_arm(0.0);
    let (v, a, w) = ([0.4, -0.2, 0.1], [0.0, 0.5, 0.0], [0.0, 0.3, -0.2]);
    let r0 = rot_of_rpy(&[0.0, 0.1, 0.2]);
    let q = UnitQuaternion::from_matrix(&r0);
    r.request(
        1.0,
        &ReferenceRequest::Position {
            p: [0.0, 0.0, 1.0],
            yaw: None,
            velocity: Some(v),
            accel: Some(a),
        },
    )
    .unwrap();
    r.request(
        1.0,
        &ReferenceRequest::Attitude {
            q: [q.w, q.i, q.j, q.k],
            omega: Some(w),
        },
    )
    .unwrap();
    let m = r.motion(1.1);
    assert!(m.is_moving());
    for tau in [0.0, 0.2, 0.5] {
        let t = 0.1 + tau;
        let got = m.pose_after(tau).unwrap();
        let want_p =
            Vector3::new(0.0, 0.0, 1.0) + Vector3::from(v) * t + Vector3::from(a) * (0.5 * t * t);
        let want_r = r0 * exp_so3(&(Vector3::from(w) * t));
        assert!((got.pos - want_p).norm() < 1e-12, "{tau}");
        assert!(rot_err(&got.rot, &want_r) < 1e-12, "{tau}");
    }
    // Feed-forward beyond the limits is held to them (2 m/s, 2 m/s², 6 rad/s, 20 rad/s²).
    let mut b = ReferenceManager::new(&cfg());
    b.on_arm(0.0);
    b.request(
        1.0,
        &ReferenceRequest::Position {
            p: [0.0, 0.0, 1.0],
            yaw: None,
            velocity: Some([5.0, -0.5, 0.0]),
            accel: Some([0.0, -9.0, 1.0]),
        },
    )
    .unwrap();
    for (t, w) in [(1.0, [0.0, 0.0, 0.0]), (1.05, [0.0, 50.0, 3.0])] {
        b.request(
            t,
            &ReferenceRequest::Attitude {
                q: [1.0, 0.0, 0.0, 0.0],
                omega: Some(w),
            },
        )
        .unwrap();
    }
    match b.motion(1.05) {
        Motion::Extrapolated {
            velocity,
            accel,
            omega,
            alpha,
            ..
        } => {
            // (2, −0.5, 0) carried 0.05 s on by the bounded acceleration.
            assert!(
                (velocity - Vector3::new(2.0, -0.6, 0.05)).norm() < 1e-12,
                "{velocity}"
            );
            assert!(
                (accel - Vector3::new(0.0, -2.0, 1.0)).norm() < 1e-12,
                "{accel}"
            );
            assert_eq!(omega, Vector3::new(0.0, 6.0, 3.0));
            assert_eq!(alpha, Vector3::new(0.0, 20.0, 20.0));
        }
        other => panic!("{other:?}"),
    }
    // The extrapolation stays in the box.
    let far = m.pose_after(1000.0).unwrap().pos;
    assert!(r.allows([far.x, far.y, far.z]), "{far}");
    // A second body rate 0.05 s later (about the same axis, where the turn has a closed
    // form): the difference is the angular acceleration, and the attitude is carried on
    // with it.
    let w2 = [0.0, 0.45, -0.3];
    r.request(
        1.05,
        &ReferenceRequest::Attitude {
            q: [q.w, q.i, q.j, q.k],
            omega: Some(w2),
        },
    )
    .unwrap();
    let alpha = (Vector3::from(w2) - Vector3::from(w)) / 0.05;
    let m2 = r.motion(1.15);
    let got = m2.pose_after(0.2).unwrap();
    let t = 0.3;
    let want = r0 * exp_so3(&(Vector3::from(w2) * t + alpha * (0.5 * t * t)));
    assert!(
        rot_err(&got.rot, &want) < 1e-12,
        "{}",
        rot_err(&got.rot, &want)
    );
    // A yaw in a position target turns the streamed attitude about world z and keeps it
    // moving.
    r.request(
        1.15,
        &ReferenceRequest::Position {
            p: [0.0, 0.0, 1.0],
            yaw: Some(0.7),
            velocity: Some(v),
            accel: Some(a),
        },
    )
    .unwrap();
    let here = r.pose_at(1.15).rot;
    assert!((here[(1, 0)].atan2(here[(0, 0)]) - 0.7).abs() < 1e-12);
    assert!(r.motion(1.15).is_moving());
    // A fresh message keeps the stream going.
    assert_eq!(r.update(1.2, Some(1.2), true), None);
    // Silence beyond the timeout: the last streamed pose, at rest.
    let last = r.pose();
    assert_eq!(
        r.update(1.15 + STREAM_TIMEOUT_S + 0.01, Some(1.46), true),
        Some(ReferenceEvent::StreamStopped)
    );
    assert!(!r.motion(1.5).is_moving());
    assert_eq!(r.pose(), last);
    assert_eq!(r.pose().pos, Vector3::new(0.0, 0.0, 1.0));
    // A take-off or landing height stops a stream as well.
    r.request(
        2.0,
        &ReferenceRequest::Position {
            p: [0.0, 0.0, 1.0],
            yaw: None,
            velocity: Some(v),
            accel: None,
        },
    )
    .unwrap();
    r.set_height(2.5, 0.5);
    assert!(!r.motion(2.6).is_moving());
    assert!((r.pose().pos - Vector3::new(0.2, -0.1, 0.5)).norm() < 1e-12);
}
