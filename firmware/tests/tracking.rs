//! Six-degree-of-freedom tracking through the whole flight loop, in-process SIL with the seed's
//! 0.15 s mocap latency and mocap noise: a figure-8 while pitching, given as configured
//! waypoints every 0.1 s and, separately, streamed by a ground station at 20 Hz with its
//! feed-forward (SET_POSITION_TARGET_LOCAL_NED with velocity and acceleration,
//! SET_ATTITUDE_TARGET with body rates). Errors are measured on the true state against the
//! trajectory; the numbers are printed (`cargo test -p fahex-firmware --test tracking --
//! --nocapture`).

mod common;

use std::f64::consts::PI;

use common::{seed_scenario, Sil};
use fahex_core::config::WaypointFile;
use fahex_core::trajectory::{Trajectory, Waypoint};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::Controller;
use fahex_firmware::flight::Peer;
use fahex_firmware::flightlog::{EventKind, ModeCode, Record};
use fahex_firmware::mav::codec::setpoint_messages;
use fahex_firmware::nmpc::build_controller;
use nalgebra::Matrix3;

type Flight = Sil<Box<dyn Controller + Send>>;

/// When the figure-8 starts and ends, s after arming.
const START_S: f64 = 8.0;
const END_S: f64 = 32.0;
/// The 20 s of steady tracking the bounds apply to (after the 2 s ramp-in, before the ramp-out).
const MEASURE: (f64, f64) = (START_S + 2.0, END_S - 2.0);
/// The hover height, m.
const Z: f64 = 0.8;

/// The figure's phase: time since the start, with its rate ramped from 0 to 1 over the first
/// 2 s and back to 0 over the last 2 s (a quintic smoothstep), so that the trajectory starts
/// and ends at rest.
fn phase(tau: f64) -> f64 {
    const RAMP: f64 = 2.0;
    let len = END_S - START_S;
    // ∫ smoothstep over [0, x·RAMP], the smoothstep 6x⁵ − 15x⁴ + 10x³.
    let ramp = |x: f64| RAMP * (x.powi(6) - 3.0 * x.powi(5) + 2.5 * x.powi(4));
    if tau <= RAMP {
        ramp(tau / RAMP)
    } else if tau >= len - RAMP {
        (len - RAMP) - ramp(1.0) + (ramp(1.0) - ramp((len - tau) / RAMP))
    } else {
        tau - ramp(1.0)
    }
}

/// The figure-8 (1.0 m × 0.3 m, 10 s period) while pitching ±`pitch` rad (4 s period), every
/// 0.1 s: x = 0.5 sin(2πφ/10), y = 0.15 sin(4πφ/10), pitch = `pitch` sin(2πφ/4).
fn figure_8(pitch: f64) -> Vec<WaypointFile> {
    let n = ((END_S - START_S) / 0.1).round() as usize;
    (0..=n)
        .map(|i| {
            let t = START_S + i as f64 * 0.1;
            let s = phase(t - START_S);
            WaypointFile {
                t_s: t,
                position_m: [
                    0.5 * (2.0 * PI * s / 10.0).sin(),
                    0.15 * (4.0 * PI * s / 10.0).sin(),
                    Z,
                ],
                rpy_rad: [0.0, pitch * (2.0 * PI * s / 4.0).sin(), 0.0],
            }
        })
        .collect()
}

fn trajectory(pitch: f64) -> Box<Trajectory<512>> {
    let wps: Vec<Waypoint> = figure_8(pitch).into_iter().map(Waypoint::from).collect();
    Box::new(Trajectory::new(&wps).unwrap())
}

/// The configuration the figure-8 is flown with (firmware/deploy/figure8.toml): the defaults,
/// except the horizontal input bounds, the pose weight and the rotor margin of the trajectory
/// check. Holding a pitch of 0.2 rad needs a body-x acceleration of G sin 0.2 ≈ 1.95 m/s², a
/// Cayley input of about 0.97; the defaults (±0.5) leave room for about half of that.
fn config() -> FirmwareConfig {
    let mut cfg = FirmwareConfig::default();
    cfg.controller.input_lower[0] = -1.5;
    cfg.controller.input_lower[1] = -1.5;
    cfg.controller.input_upper[0] = 1.5;
    cfg.controller.input_upper[1] = 1.5;
    // Pitching ±0.2 rad, the lightest rotor comes down to 0.121 N (4 % of f_max): below the
    // default 5 % margin the trajectory check keeps.
    cfg.limits.trajectory_thrust_margin = 0.03;
    // Tracking weights: the pose weight ten times the seed's regulation weight (5), which
    // trades too much pose error for input while the body-frame force swings with the pitch
    // (54 mm RMS at 5, 18 mm at 50; 8..15 times all meet the bounds, 20 times starts to ring).
    cfg.controller.q_pose = [50.0; 6];
    cfg
}

/// The loop time the vehicle armed (the trajectory's clock), s.
fn armed_at(sil: &Flight) -> f64 {
    sil.log
        .iter()
        .find_map(|r| match r {
            Record::Event(e) => match e.kind {
                EventKind::ModeChange {
                    from: ModeCode::Disarmed,
                    ..
                } => Some(e.t_s),
                _ => None,
            },
            _ => None,
        })
        .expect("armed")
}

#[derive(Debug)]
struct Errors {
    pos_rms: f64,
    pos_max: f64,
    /// Roll, pitch, yaw of `R_refᵀ R`: RMS and largest magnitude, rad.
    rpy_rms: [f64; 3],
    rpy_max: [f64; 3],
}

fn rpy_of(r: &Matrix3<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = nalgebra::Rotation3::from_matrix_unchecked(*r).euler_angles();
    [roll, pitch, yaw]
}

/// Tracking errors of the true state over [`MEASURE`] against `traj` on the arming clock.
fn errors(sil: &Flight, traj: &Trajectory<512>, armed_s: f64) -> Errors {
    let mut n = 0.0;
    let (mut p2, mut pmax) = (0.0, 0.0_f64);
    let (mut a2, mut amax) = ([0.0; 3], [0.0_f64; 3]);
    for s in &sil.samples {
        let t = s.t - armed_s;
        if t < MEASURE.0 || t > MEASURE.1 {
            continue;
        }
        let r = traj.sample(t).pose;
        let e = (s.p - r.pos).norm();
        p2 += e * e;
        pmax = pmax.max(e);
        let ea = rpy_of(&(r.rot.transpose() * s.r));
        for i in 0..3 {
            a2[i] += ea[i] * ea[i];
            amax[i] = amax[i].max(ea[i].abs());
        }
        n += 1.0;
    }
    assert!(n > 1000.0, "{n} samples");
    Errors {
        pos_rms: (p2 / n).sqrt(),
        pos_max: pmax,
        rpy_rms: a2.map(|x| (x / n).sqrt()),
        rpy_max: amax,
    }
}

/// The delay (s, 0..0.5 in 5 ms steps) that best explains the position error, and the RMS
/// error (m) at it.
fn lag(sil: &Flight, traj: &Trajectory<512>, armed_s: f64) -> (f64, f64) {
    (0..=100)
        .map(|k| {
            let d = k as f64 * 0.005;
            let (mut e2, mut n) = (0.0, 0.0);
            for s in &sil.samples {
                let t = s.t - armed_s;
                if (MEASURE.0..=MEASURE.1).contains(&t) {
                    e2 += (s.p - traj.sample(t - d).pose.pos).norm_squared();
                    n += 1.0;
                }
            }
            (d, (e2 / n).sqrt())
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
}

fn report(what: &str, e: &Errors) {
    println!(
        "{what}: position RMS {:.1} mm, worst {:.1} mm; roll/pitch/yaw RMS {:.4}/{:.4}/{:.4} \
         rad, worst {:.4}/{:.4}/{:.4} rad",
        e.pos_rms * 1e3,
        e.pos_max * 1e3,
        e.rpy_rms[0],
        e.rpy_rms[1],
        e.rpy_rms[2],
        e.rpy_max[0],
        e.rpy_max[1],
        e.rpy_max[2]
    );
}

/// The acceptance bounds: position RMS ≤ 2 cm and worst ≤ 5 cm, pitch RMS ≤ 0.02 rad, roll and
/// yaw within 0.03 rad.
fn assert_accepted(e: &Errors) {
    assert!(e.pos_rms <= 0.02, "{e:?}");
    assert!(e.pos_max <= 0.05, "{e:?}");
    assert!(e.rpy_rms[1] <= 0.02, "{e:?}");
    assert!(e.rpy_max[0] <= 0.03 && e.rpy_max[2] <= 0.03, "{e:?}");
}

fn hover_only() -> fahex_sim::scenario::Scenario {
    let mut sc = seed_scenario();
    // The harness's operator arms and then stays quiet: the trajectory comes from the
    // configuration, or from the test's own ground station.
    sc.operator.reference.clear();
    sc
}

/// Flies the figure-8 from the configuration; checks the trajectory's events and the hold
/// at its end, and returns the errors.
fn fly_configured(pitch: f64) -> Errors {
    let mut cfg = config();
    cfg.reference.trajectory = figure_8(pitch);
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(hover_only(), cfg, controller);
    sil.run_for(2.0 + END_S + 2.0);
    let armed_s = armed_at(&sil);
    let traj = trajectory(pitch);
    let e = errors(&sil, &traj, armed_s);
    report(&format!("configured figure-8, pitch ±{pitch} rad"), &e);
    let (d, at) = lag(&sil, &traj, armed_s);
    println!(
        "  best-fitting lag {d:.3} s, position RMS there {:.1} mm",
        at * 1e3
    );
    let started: Vec<f64> = sil
        .log
        .iter()
        .filter_map(|r| match r {
            Record::Event(ev) => match ev.kind {
                EventKind::TrajectoryStarted { waypoints, .. } => {
                    assert_eq!(waypoints, 241);
                    Some(ev.t_s - armed_s)
                }
                _ => None,
            },
            _ => None,
        })
        .collect();
    assert_eq!(started.len(), 1, "{started:?}");
    assert!((started[0] - START_S).abs() < 0.011, "{started:?}");
    assert!(
        sil.texts.iter().any(|(_, t)| t == "trajectory done"),
        "{:?}",
        sil.texts
    );
    assert_eq!(sil.fl.counters().solver_failures, 0);
    // Held at the last waypoint.
    let last = sil.samples.last().unwrap();
    let end = traj.sample(END_S).pose.pos;
    assert!((last.p - end).norm() < 0.02, "{} vs {end}", last.p);
    e
}

/// Flies the figure-8 streamed by a ground station; returns the errors.
fn fly_streamed(pitch: f64, feed_forward: bool) -> Errors {
    let cfg = config();
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(hover_only(), cfg, controller);
    let traj = trajectory(pitch);
    stream(&mut sil, &traj, feed_forward);
    let e = errors(&sil, &traj, armed_at(&sil));
    report(
        &format!(
            "streamed figure-8 at 20 Hz, pitch ±{pitch} rad, {}",
            if feed_forward {
                "with feed-forward"
            } else {
                "pose set-points only"
            }
        ),
        &e,
    );
    assert_eq!(sil.fl.counters().references_rejected, 0);
    e
}

/// Level, the figure-8 from the configuration meets the acceptance bounds.
#[test]
fn a_configured_level_figure_8_is_tracked_within_the_bounds() {
    assert_accepted(&fly_configured(0.0));
}

/// Pitching ±0.2 rad, the figure-8 from the configuration meets the acceptance bounds, and is
/// many times closer than the same figure as pose set-points.
#[test]
fn a_configured_figure_8_while_pitching_is_tracked_within_the_bounds() {
    let e = fly_configured(0.2);
    assert_accepted(&e);
    let set_points = fly_streamed(0.2, false);
    assert!(
        set_points.pos_rms > 5.0 * e.pos_rms,
        "{set_points:?} vs {e:?}"
    );
    assert!(
        set_points.rpy_rms[1] > 5.0 * e.rpy_rms[1],
        "{set_points:?} vs {e:?}"
    );
}

/// Level, the figure-8 streamed with its feed-forward meets the acceptance bounds; as pose
/// set-points without it, it does not come close.
#[test]
fn a_streamed_level_figure_8_with_feed_forward_is_tracked_within_the_bounds() {
    let e = fly_streamed(0.0, true);
    assert_accepted(&e);
    let set_points = fly_streamed(0.0, false);
    assert!(
        set_points.pos_rms > 5.0 * e.pos_rms,
        "{set_points:?} vs {e:?}"
    );
}

/// Pitching, the streamed figure keeps its feed-forward's advantage over set-points. It does
/// not meet the bounds: the stream carries no angular acceleration (the firmware takes it
/// from successive body rates), and at the first pitch peak, where the lightest rotor is near
/// the bottom of its range, the vehicle leads the reference and dips (about 20 cm, once).
#[test]
fn a_streamed_figure_8_while_pitching_beats_set_points() {
    let e = fly_streamed(0.2, true);
    let set_points = fly_streamed(0.2, false);
    assert!(
        set_points.pos_rms > 3.0 * e.pos_rms,
        "{set_points:?} vs {e:?}"
    );
    assert!(e.rpy_rms[1] < 0.05, "{e:?}");
}

/// Flies the figure streamed by the second ground station at 20 Hz from the arming on:
/// position and attitude, and with `feed_forward` velocity, acceleration and body rates.
fn stream(sil: &mut Flight, traj: &Trajectory<512>, feed_forward: bool) {
    sil.run_for(2.0);
    let mut armed_s = None;
    let end = 2.0 + END_S + 2.0;
    let mut next = 0.0;
    while (sil.now_us as f64) * 1e-6 < end {
        let now = sil.now_us as f64 * 1e-6;
        if armed_s.is_none() && sil.fl.mode() != fahex_core::failsafe::Mode::Disarmed {
            armed_s = Some(now);
        }
        if let (Some(a), true) = (armed_s, now >= next) {
            next = now + 0.05 - 1e-9;
            let s = traj.sample(now - a);
            let to = Peer {
                system_id: 1,
                component_id: 1,
            };
            for m in setpoint_messages(&s, to, (now * 1e3) as u32, feed_forward) {
                sil.send_gcs(m);
            }
        }
        sil.run_for(0.01);
    }
}
