//! Tracking a moving reference with the Cayley-map NMPC (`Workspace::solve_tracking`), with the
//! prediction model itself as the plant: the regulation problem as its special case, the
//! figure-8 of docs/trajectory.md against the regulation loop, and the feed-forward on a
//! straight constant-acceleration segment.

use std::time::Instant;

use fahex_core::lie::{cay, cay_inv, rot_x, rot_y, rot_z, Se3};
use fahex_core::nmpc::{
    command, model_step, state_from_pose, ModelStore, NewtonWorkspace, Problem, Settings,
    ShiftFill, SolveStatus, State, Tracking, Workspace,
};
use fahex_core::trajectory::{Trajectory, Waypoint};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};

const G: f64 = 9.81;
const T: f64 = 0.05;

/// The firmware's default controller: `Q_p = 5I`, `Q_v = Q_u = I`, the first two Cayley
/// inputs within ±0.5.
fn default_problem() -> Problem {
    let inf = f64::INFINITY;
    Problem::new(
        T,
        G,
        &(Matrix6::identity() * 5.0),
        &Matrix6::identity(),
        &Matrix6::identity(),
    )
    .unwrap()
    .with_bounds(
        &Vector6::new(-0.5, -0.5, -inf, -inf, -inf, -inf),
        &Vector6::new(0.5, 0.5, inf, inf, inf, inf),
    )
    .unwrap()
}

/// Roll, pitch, yaw of `R = R_z(yaw) R_y(pitch) R_x(roll)`.
fn rpy(r: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        r[(2, 1)].atan2(r[(2, 2)]),
        (-r[(2, 0)]).clamp(-1.0, 1.0).asin(),
        r[(1, 0)].atan2(r[(0, 0)]),
    )
}

/// Per period: the regulation solve and the tracking solve of a constant reference at rest,
/// from the same states, give the same first input.
fn same_as_regulation<S: ModelStore<20>>(
    reg: &mut Workspace<20, 6, S>,
    trk: &mut Workspace<20, 6, S>,
) {
    let g_ref = Se3::new(rot_z(0.4) * rot_x(0.08), Vector3::new(0.3, -0.2, 1.1));
    let problem = default_problem()
        .with_reference_attitude(&g_ref.rot)
        .unwrap()
        .with_external_acceleration(&Vector3::new(0.1, 0.05, -0.2))
        .unwrap();
    let settings = Settings::default();
    let mut tracking = Tracking::<20>::new();
    tracking.set_poses(T, |_| g_ref).unwrap();
    // The vehicle 0.4 m and 0.15 rad off, moving.
    let g0 = g_ref.compose(&Se3::new(rot_y(0.15), Vector3::new(0.4, -0.3, 0.2)));
    let e = g_ref.inverse().compose(&g0);
    let mut x = state_from_pose(
        &e.rot,
        &e.pos,
        &Vector6::new(0.2, 0.0, -0.1, 0.0, 0.1, 0.05),
        T,
    )
    .unwrap();
    let mut worst = 0.0f64;
    for step in 0..15 {
        if step > 0 {
            reg.shift(&problem, ShiftFill::RepeatLast);
            trk.shift(&problem, ShiftFill::RepeatLast);
        }
        let a = reg.solve(&problem, &x, &settings, None).unwrap();
        let b = trk
            .solve_tracking(&problem, &mut tracking, &x, &settings, None)
            .unwrap();
        assert_eq!(a.status, SolveStatus::Converged);
        assert_eq!(b.status, SolveStatus::Converged);
        assert!(
            (a.cost - b.cost).abs() < 1e-9 * (1.0 + a.cost),
            "{a:?} {b:?}"
        );
        let d = (reg.first_input() - trk.first_input()).amax();
        worst = worst.max(d);
        assert!(d < 1e-9, "period {step}: first inputs differ by {d}");
        x = model_step(&problem, &x, &reg.first_input()).unwrap();
    }
    println!("constant reference: first inputs agree to {worst:.1e}");
}

#[test]
fn a_constant_reference_tracks_as_the_regulation_solve() {
    same_as_regulation(
        &mut Workspace::<20, 6>::new(),
        &mut Workspace::<20, 6>::new(),
    );
    same_as_regulation(
        &mut NewtonWorkspace::<20, 6>::new(),
        &mut NewtonWorkspace::<20, 6>::new(),
    );
}

/// The same from a trajectory that stays put (two waypoints at one pose), sampled mid-way.
#[test]
fn a_trajectory_at_rest_tracks_as_the_regulation_solve() {
    let wp = |t: f64| Waypoint::new(t, [0.3, -0.2, 1.1], [0.08, -0.1, 0.4]);
    let traj = Trajectory::<2>::new(&[wp(0.0), wp(5.0)]).unwrap();
    let g_ref = traj.sample(1.0).pose;
    let problem = default_problem()
        .with_reference_attitude(&g_ref.rot)
        .unwrap();
    let mut tracking = Tracking::<20>::new();
    tracking.set_trajectory(&traj, 1.0, T).unwrap();
    let x = State {
        psi: Vector6::new(0.2, -0.1, 0.05, 0.03, 0.0, -0.04),
        twist: Vector6::new(0.0, 0.1, 0.0, 0.05, 0.0, 0.0),
    };
    let mut reg = Workspace::<20, 6>::new();
    let mut trk = Workspace::<20, 6>::new();
    reg.solve(&problem, &x, &Settings::default(), None).unwrap();
    trk.solve_tracking(&problem, &mut tracking, &x, &Settings::default(), None)
        .unwrap();
    let d = (reg.first_input() - trk.first_input()).amax();
    println!("trajectory at rest: first inputs agree to {d:.1e}");
    assert!(d < 1e-9);
}

#[test]
fn the_feed_forward_holds_a_constant_acceleration_segment_exactly() {
    let problem = default_problem();
    let rot = rot_z(0.4) * rot_y(0.05);
    let p0 = Vector3::new(0.1, -0.3, 1.0);
    let v0 = Vector3::new(0.5, 0.2, 0.0);
    let a = Vector3::new(0.3, -0.2, 0.1);
    let pose = |k: usize| {
        let t = k as f64 * T;
        Se3::new(rot, p0 + v0 * t + a * (0.5 * t * t))
    };
    let mut tracking = Tracking::<20>::new();
    tracking.set_poses(T, pose).unwrap();
    // On the reference with its twist: the error stays zero over the horizon.
    let x0 = State {
        psi: Vector6::zeros(),
        twist: tracking.reference_twist(0).unwrap(),
    };
    let mut ws = Workspace::<20, 6>::new();
    let r = ws
        .solve_tracking(&problem, &mut tracking, &x0, &Settings::default(), None)
        .unwrap();
    assert_eq!(r.status, SolveStatus::Converged);
    assert!(r.cost < 1e-18, "{r:?}");
    let ff = tracking.feed_forward(0).unwrap();
    assert!((ws.first_input() - ff).amax() < 1e-9);
    let mut worst = 0.0f64;
    for k in 1..=20 {
        let s = ws.predicted(k).unwrap();
        let dv = s.twist - tracking.reference_twist(k).unwrap();
        worst = worst.max(s.psi.amax()).max(dv.amax());
        // The world pose of the prediction is the reference's.
        let g = tracking.world_pose(k, &s).unwrap();
        assert!((g.pos - pose(k).pos).amax() < 1e-9);
    }
    assert!(worst < 1e-9, "predicted error {worst}");
    // Its physical value is the trajectory's acceleration less gravity, in the body frame.
    let phys = command(&x0.twist, T, &ff).unwrap().accel;
    let want = rot.transpose() * (a + Vector3::new(0.0, 0.0, G));
    assert!(
        (phys - Vector6::new(want.x, want.y, want.z, 0.0, 0.0, 0.0)).amax() < 1e-9,
        "{phys} against {want}"
    );
    println!("constant-acceleration segment: predicted error at most {worst:.1e}");
}

/// The figure-8 of the tracking test: x = 0.5 sin(2πt/10), y = 0.15 sin(4πt/10), z = 1 m,
/// pitch 0.2 sin(2πt/4), waypoints every 0.1 s over 24 s.
fn figure_8() -> Trajectory<256> {
    use std::f64::consts::PI;
    let wps: Vec<Waypoint> = (0..=240)
        .map(|i| {
            let t = i as f64 * 0.1;
            Waypoint::new(
                t,
                [
                    0.5 * (2.0 * PI * t / 10.0).sin(),
                    0.15 * (4.0 * PI * t / 10.0).sin(),
                    1.0,
                ],
                [0.0, 0.2 * (2.0 * PI * t / 4.0).sin(), 0.0],
            )
        })
        .collect();
    Trajectory::new(&wps).unwrap()
}

struct Loop {
    pos_rms: f64,
    pos_max: f64,
    pitch_rms: f64,
    roll_max: f64,
    yaw_max: f64,
    /// Solve times (s), one per period.
    times: Vec<f64>,
    iterations: u64,
    /// Largest `|u⊙_ff|` of the first two (bounded) axes at stage 0 (tracking only).
    ff_max: f64,
    /// Position and pitch errors at the end (m, rad).
    last: (f64, f64),
}

/// 20 s of the figure-8 from t = 2 s, on the reference, with the model as the plant: tracking
/// (`true`) or the regulation to the current sample's pose (`false`, as the firmware does it:
/// the problem re-aligned with the reference attitude and the warm start dropped whenever that
/// attitude changes).
fn figure_8_loop(problem: &Problem, tracking_mode: bool) -> Loop {
    figure_8_loop_with::<20>(problem, tracking_mode, &Se3::identity(), 400)
}

/// The loop from the reference pose displaced by `offset` (body frame), for `periods` periods.
fn figure_8_loop_with<const N: usize>(
    problem: &Problem,
    tracking_mode: bool,
    offset: &Se3,
    periods: usize,
) -> Loop {
    let traj = figure_8();
    let plant = default_problem();
    let settings = Settings::default();
    let mut ws = Workspace::<N, 6>::new();
    let mut tracking = Tracking::<N>::new();
    let t0 = 2.0;
    let s0 = traj.sample(t0);
    let v_body = s0.pose.rot.transpose() * s0.velocity_m_s;
    let w = s0.omega_rad_s;
    let twist0 = Vector6::new(v_body.x, v_body.y, v_body.z, w.x, w.y, w.z);
    let g0 = s0.pose.compose(offset);
    let mut x = state_from_pose(&g0.rot, &g0.pos, &twist0, T).unwrap();
    let mut r_ref = Matrix3::identity();
    let mut reg_problem = *problem;
    let (mut se, mut sp, mut n) = (0.0, 0.0, 0.0);
    let (mut pos_max, mut roll_max, mut yaw_max) = (0.0f64, 0.0f64, 0.0f64);
    let mut times = Vec::new();
    let mut iterations = 0u64;
    let mut warm = false;
    let mut ff_max = 0.0f64;
    let mut last = (0.0, 0.0);
    for i in 0..=periods {
        let t = t0 + i as f64 * T;
        let s = traj.sample(t);
        let g = cay(&x.psi);
        let dp = (g.pos - s.pose.pos).norm();
        let a = rpy(&g.rot);
        let a_ref = rpy(&s.pose.rot);
        se += dp * dp;
        sp += (a.y - a_ref.y).powi(2);
        n += 1.0;
        pos_max = pos_max.max(dp);
        roll_max = roll_max.max(a.x.abs());
        yaw_max = yaw_max.max(a.z.abs());
        if i == periods {
            last = (dp, (a.y - a_ref.y).abs());
            break;
        }
        let e = s.pose.inverse().compose(&g);
        let x0 = State {
            psi: cay_inv(&e).unwrap(),
            twist: x.twist,
        };
        let start = Instant::now();
        let report = if tracking_mode {
            tracking.set_trajectory(&traj, t, T).unwrap();
            if warm {
                ws.shift(problem, ShiftFill::RepeatLast);
            }
            let r = ws
                .solve_tracking(problem, &mut tracking, &x0, &settings, None)
                .unwrap();
            let ff = tracking.feed_forward(0).unwrap();
            ff_max = ff_max.max(ff[0].abs()).max(ff[1].abs());
            r
        } else {
            if s.pose.rot != r_ref {
                reg_problem = problem.with_reference_attitude(&s.pose.rot).unwrap();
                r_ref = s.pose.rot;
                ws.reset();
                warm = false;
            }
            if warm {
                ws.shift(&reg_problem, ShiftFill::RepeatLast);
            }
            ws.solve(&reg_problem, &x0, &settings, None).unwrap()
        };
        times.push(start.elapsed().as_secs_f64());
        warm = true;
        assert_ne!(report.status, SolveStatus::NumericalFailure, "t = {t}");
        iterations += u64::from(report.iterations);
        x = model_step(&plant, &x, &ws.first_input()).unwrap();
    }
    Loop {
        pos_rms: (se / n).sqrt(),
        pos_max,
        pitch_rms: (sp / n).sqrt(),
        roll_max,
        yaw_max,
        times,
        iterations,
        ff_max,
        last,
    }
}

fn summary(name: &str, l: &Loop) {
    let mut t = l.times.clone();
    t.sort_by(f64::total_cmp);
    println!(
        "{name}: position RMS {:.2} mm, worst {:.2} mm; pitch RMS {:.4} rad; |roll| ≤ {:.4} rad, \
         |yaw| ≤ {:.4} rad; {} iterations in {} solves; solve time min {:.1} µs, median {:.1} \
         µs, max {:.1} µs",
        l.pos_rms * 1e3,
        l.pos_max * 1e3,
        l.pitch_rms,
        l.roll_max,
        l.yaw_max,
        l.iterations,
        t.len(),
        t[0] * 1e6,
        t[t.len() / 2] * 1e6,
        t[t.len() - 1] * 1e6,
    );
}

/// The default problem with the first two Cayley inputs within `±b`.
fn bounded(b: f64) -> Problem {
    let inf = f64::INFINITY;
    default_problem()
        .with_bounds(
            &Vector6::new(-b, -b, -inf, -inf, -inf, -inf),
            &Vector6::new(b, b, inf, inf, inf, inf),
        )
        .unwrap()
}

/// The figure-8 with the default weights and the horizontal Cayley inputs within ±1 (the
/// reference's feed-forward peaks at about 1.07, so the bound is touched briefly): tracking stays on it,
/// regulation to the current sample lags far behind.
#[test]
fn tracking_follows_the_figure_8_far_closer_than_regulation() {
    let problem = bounded(1.0);
    let trk = figure_8_loop(&problem, true);
    let reg = figure_8_loop(&problem, false);
    summary("tracking, inputs within ±1", &trk);
    summary("regulation, inputs within ±1", &reg);
    assert!(trk.pos_rms <= 0.02 && trk.pos_max <= 0.05);
    assert!(trk.pitch_rms <= 0.02);
    assert!(trk.roll_max <= 0.03 && trk.yaw_max <= 0.03);
    assert!(reg.pos_rms > 10.0 * trk.pos_rms);
    assert!(reg.pitch_rms > 10.0 * trk.pitch_rms);
}

/// With the firmware's default bounds (±0.5 on the horizontal Cayley inputs, about ±1 m/s²)
/// the figure-8 cannot be flown exactly: holding a pitch of 0.2 rad against gravity alone needs
/// a body-x acceleration of `G sin 0.2 ≈ 1.95 m/s²` (a Cayley input of about 0.97). Tracking
/// then trades pose error within the bounds, and still beats regulation clearly.
#[test]
fn with_the_default_bounds_the_figure_8_is_beyond_reach_and_tracking_still_wins() {
    let problem = bounded(0.5);
    let trk = figure_8_loop(&problem, true);
    let reg = figure_8_loop(&problem, false);
    summary("tracking, default bounds", &trk);
    summary("regulation, default bounds", &reg);
    println!("largest horizontal feed-forward {:.3}", trk.ff_max);
    assert!(trk.ff_max > 0.9);
    assert!(reg.pos_rms > 3.0 * trk.pos_rms);
    assert!(reg.pos_max > 3.0 * trk.pos_max);
}

/// Started 0.3 m and 0.15 rad off the figure-8, tracking joins it within a few seconds.
#[test]
fn tracking_joins_the_figure_8_from_off_the_reference() {
    let offset = Se3::new(rot_z(0.15) * rot_y(-0.1), Vector3::new(0.1, 0.3, -0.2));
    let l = figure_8_loop_with::<20>(&bounded(1.0), true, &offset, 160);
    summary("tracking from off the reference, 8 s", &l);
    println!(
        "error after 8 s: {:.2} mm, pitch {:.1e} rad",
        l.last.0 * 1e3,
        l.last.1
    );
    assert!(l.pos_max > 0.3);
    assert!(l.last.0 < 0.01 && l.last.1 < 0.01);
}

/// Solve times of the two loops (run with `--release --ignored --nocapture`; nothing is
/// asserted about time).
#[test]
#[ignore]
fn bench_figure_8_loops() {
    let problem = bounded(1.0);
    for _ in 0..3 {
        summary("tracking N=20", &figure_8_loop(&problem, true));
        summary("regulation N=20", &figure_8_loop(&problem, false));
    }
    let at = Se3::identity();
    summary(
        "tracking N=40",
        &figure_8_loop_with::<40>(&problem, true, &at, 400),
    );
    summary(
        "regulation N=40",
        &figure_8_loop_with::<40>(&problem, false, &at, 400),
    );
}

/// One loop for an instruction count: `valgrind --tool=callgrind <test binary> --ignored
/// --exact callgrind_tracking_loop` (and `callgrind_regulation_loop`).
#[test]
#[ignore]
fn callgrind_tracking_loop() {
    figure_8_loop(&bounded(1.0), true);
}

/// See [`callgrind_tracking_loop`].
#[test]
#[ignore]
fn callgrind_regulation_loop() {
    figure_8_loop(&bounded(1.0), false);
}
