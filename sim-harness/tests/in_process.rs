//! The harness driven in-process on its virtual clock: a test companion plays the firmware's
//! role on the low-level link.

use fahex_sim::core::frames::quat_from_ned_frd;
use fahex_sim::geom::rotation_distance;
use fahex_sim::mavio::Msg;
use fahex_sim::mocap::Window;
use fahex_sim::operator::ReferencePose;
use fahex_sim::scenario::{RotorFailure, Scenario};
use fahex_sim::sim::Sim;
use fahex_sim::standin::{arm, companion, heartbeat, setpoint, PdCompanion};
use mavlink::dialects::common::{MavModeFlag, MavResult};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

fn sim_with(f: impl FnOnce(&mut Scenario)) -> Sim {
    let mut s = Scenario {
        real_time: false,
        ..Scenario::default()
    };
    s.operator.arm_at_s = None;
    f(&mut s);
    Sim::new(s).unwrap()
}

/// Arms the low-level controller and returns the COMMAND_ACK result.
fn arm_sim(sim: &mut Sim) -> MavResult {
    sim.handle_autopilot(&companion(), &heartbeat());
    sim.handle_autopilot(&companion(), &arm(true));
    let ack = sim.outbox.autopilot.iter().find_map(|m| match m {
        Msg::COMMAND_ACK(a) => Some(a.result),
        _ => None,
    });
    ack.expect("COMMAND_ACK")
}

/// A companion with full state knowledge: PD on position with gravity feed-forward.
const PD: PdCompanion = PdCompanion {
    kp: 4.0,
    kd: 3.0,
    k_att: 5.0,
    max_accel_m_s2: f64::INFINITY,
};

fn step_for(sim: &mut Sim, seconds: f64) {
    let end = sim.now_us() + (seconds * 1e6) as u64;
    sim.run_until(end);
}

/// The world attitude (z-up) of a MAVLink quaternion (FRD → NED).
fn rotation_of(q: [f32; 4]) -> Matrix3<f64> {
    let q = quat_from_ned_frd(q.map(f64::from));
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
        .to_rotation_matrix()
        .into_inner()
}

/// What the companion sends at 20 Hz for `seconds` while the vehicle hovers in place.
#[derive(Clone, Copy)]
struct Sends {
    heartbeat: bool,
    setpoint: bool,
}

/// Runs `seconds` with the companion sending what `sends` says each 50 ms (hover force, zero
/// rate); returns the time of the last message it sent, s.
fn companion_for(sim: &mut Sim, seconds: f64, sends: Sends) -> f64 {
    let af = sim.plant.airframe.clone();
    let hover = Vector3::new(0.0, 0.0, af.mass * af.gravity);
    let mut last = sim.now_s();
    for _ in 0..(seconds / 0.05).round() as usize {
        if sends.heartbeat {
            sim.handle_autopilot(&companion(), &heartbeat());
        }
        if sends.setpoint {
            sim.handle_autopilot(&companion(), &setpoint(hover, Vector3::zeros(), af.f_max));
        }
        last = sim.now_s();
        step_for(sim, 0.05);
    }
    last
}

const BOTH: Sends = Sends {
    heartbeat: true,
    setpoint: true,
};

/// The failsafe events so far, as (time, reason).
fn failsafes(sim: &Sim) -> Vec<(f64, String)> {
    sim.events()
        .iter()
        .filter(|e| e.detail["event"] == "failsafe")
        .map(|e| (e.t_s, e.detail["reason"].as_str().unwrap_or("").to_string()))
        .collect()
}

#[test]
fn disarmed_vehicle_rests_on_the_floor_and_streams_telemetry_and_mocap() {
    let mut sim = sim_with(|_| {});
    step_for(&mut sim, 3.0);
    assert_eq!(sim.plant.state().p, Vector3::zeros());
    assert!(sim.plant.landed());
    let ob = &sim.outbox;
    let count = |f: fn(&Msg) -> bool| ob.autopilot.iter().filter(|m| f(m)).count();
    let att = count(|m| matches!(m, Msg::ATTITUDE_QUATERNION(_)));
    let imu = count(|m| matches!(m, Msg::HIGHRES_IMU(_)));
    let hb = count(
        |m| matches!(m, Msg::HEARTBEAT(h) if !h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)),
    );
    assert!(att >= 300 && imu >= 300, "{att} {imu}");
    assert!(hb >= 3);
    // At rest on the floor the accelerometer reads -G along FRD z.
    let Some(Msg::HIGHRES_IMU(i)) = ob
        .autopilot
        .iter()
        .rev()
        .find(|m| matches!(m, Msg::HIGHRES_IMU(_)))
    else {
        panic!()
    };
    assert!((i.zacc + 9.8).abs() < 1e-5 && i.xacc.abs() < 1e-6);
    // 3 s at 100 Hz, the last 0.15 s still in the delay line.
    assert_eq!(ob.mocap.len(), 285);
}

#[test]
fn arming_is_acknowledged_and_the_rate_loop_tracks_the_command_with_force_feedforward() {
    let mut sim = sim_with(|s| s.initial.position_m = [0.0, 0.0, 1.0]);
    assert_eq!(arm_sim(&mut sim), MavResult::MAV_RESULT_ACCEPTED);
    assert!(sim.lowlevel.armed());
    let af = sim.plant.airframe.clone();
    let rate = Vector3::new(0.0, 0.0, 0.5);
    let mut vz_1s = 0.0;
    for k in 0..60 {
        if k == 20 {
            vz_1s = sim.plant.state().world_velocity().z;
        }
        // 20 Hz setpoints for 3 s: hover force (the body z stays vertical) and a yaw rate.
        sim.handle_autopilot(&companion(), &heartbeat());
        let f = sim.plant.state().r.transpose() * Vector3::new(0.0, 0.0, af.mass * af.gravity);
        sim.handle_autopilot(&companion(), &setpoint(f, rate, af.f_max));
        step_for(&mut sim, 0.05);
    }
    let s = sim.plant.state();
    assert!((s.w - rate).norm() < 0.01 * 0.5, "rate {:?}", s.w);
    // The force feed-forward balances the weight: after the motor-lag transient the vertical
    // velocity stays constant and nothing moves sideways.
    assert!(
        (s.world_velocity().z - vz_1s).abs() < 1e-3,
        "{vz_1s} {:?}",
        s.world_velocity()
    );
    assert!(s.p.xy().norm() < 1e-9);
    assert!(!sim.failsafe_fired());
    // Telemetry reports the armed state and the body rate in FRD (yaw rate sign flipped).
    let ob = &sim.outbox.autopilot;
    assert!(ob.iter().any(|m| matches!(m, Msg::HEARTBEAT(h) if h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))));
    let Some(Msg::ATTITUDE_QUATERNION(a)) = ob
        .iter()
        .rev()
        .find(|m| matches!(m, Msg::ATTITUDE_QUATERNION(_)))
    else {
        panic!()
    };
    assert!((a.yawspeed + 0.5).abs() < 0.01);
    let r = rotation_of([a.q1, a.q2, a.q3, a.q4]);
    // The last report is at most one telemetry period (5 ms at 0.5 rad/s) old.
    assert!(rotation_distance(&r, &s.r) < 3e-3);
}

#[test]
fn failsafe_stops_the_rotors_within_timeout_plus_one_control_period() {
    let mut sim = sim_with(|s| s.initial.position_m = [0.0, 0.0, 2.0]);
    arm_sim(&mut sim);
    let last = companion_for(&mut sim, 1.0, BOTH);
    assert!(sim.lowlevel.output().iter().all(|f| *f > 0.5));
    sim.outbox.autopilot.clear();
    // The companion falls silent.
    step_for(&mut sim, 0.6);
    let fs = failsafes(&sim);
    assert_eq!(fs.len(), 1, "{fs:?}");
    assert_eq!(fs[0].1, "companion_timeout");
    let delay = fs[0].0 - last;
    let timeout = sim.scenario.lowlevel.companion_timeout_s;
    assert_eq!(timeout, 0.3);
    assert!(
        delay > timeout && delay <= timeout + 1.0 / 400.0 + 1e-9,
        "delay {delay}"
    );
    assert!(!sim.lowlevel.armed());
    assert_eq!(sim.lowlevel.output(), [0.0; 6]);
    // The thrust decays with the motor lag: 0.3 s after the failsafe, nearly nothing.
    assert!(sim.plant.thrusts().iter().all(|f| *f < 0.01));
    assert!(sim
        .outbox
        .autopilot
        .iter()
        .any(|m| matches!(m, Msg::STATUSTEXT(t)
        if t.text.to_str().unwrap_or("").contains("failsafe: companion silent"))));
    assert!(sim.outbox.autopilot.iter().any(|m| matches!(m, Msg::HEARTBEAT(h) if !h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))));
}

#[test]
fn heartbeats_without_setpoints_stop_the_rotors_after_the_same_timeout() {
    let mut sim = sim_with(|s| s.initial.position_m = [0.0, 0.0, 2.0]);
    arm_sim(&mut sim);
    let last_setpoint = companion_for(&mut sim, 1.0, BOTH);
    // Heartbeats keep the link alive, but without setpoints the rotors stop.
    let only_heartbeats = Sends {
        heartbeat: true,
        setpoint: false,
    };
    companion_for(&mut sim, 1.0, only_heartbeats);
    let fs = failsafes(&sim);
    assert_eq!(fs.len(), 1, "{fs:?}");
    assert_eq!(fs[0].1, "setpoint_timeout");
    let delay = fs[0].0 - last_setpoint;
    assert!(delay > 0.3 && delay <= 0.3 + 1.0 / 400.0 + 1e-9, "{delay}");
    assert!(!sim.lowlevel.armed() && !sim.lowlevel.companion_silent(sim.now_us()));
}

#[test]
fn setpoints_alone_keep_the_companion_link_alive() {
    let mut sim = sim_with(|s| s.initial.position_m = [0.0, 0.0, 2.0]);
    arm_sim(&mut sim);
    let only_setpoints = Sends {
        heartbeat: false,
        setpoint: true,
    };
    companion_for(&mut sim, 2.0, only_setpoints);
    assert_eq!(failsafes(&sim), vec![]);
    assert!(sim.lowlevel.armed());
    assert!(sim.lowlevel.output().iter().all(|f| *f > 0.5));
}

#[test]
fn a_companion_heartbeating_at_2_hz_can_arm_between_its_heartbeats() {
    let mut sim = sim_with(|s| s.initial.position_m = [0.0, 0.0, 2.0]);
    sim.handle_autopilot(&companion(), &heartbeat());
    step_for(&mut sim, 0.45);
    // Disarmed, a silent companion changes nothing; arming restarts both timers.
    assert!(sim.lowlevel.companion_silent(sim.now_us()));
    sim.handle_autopilot(&companion(), &arm(true));
    assert!(sim.lowlevel.armed());
    step_for(&mut sim, 0.25);
    assert!(sim.lowlevel.armed());
    companion_for(&mut sim, 1.0, BOTH);
    assert_eq!(failsafes(&sim), vec![]);
    assert!(sim.lowlevel.armed());
}

#[test]
fn non_finite_and_absurd_setpoints_are_dropped_and_counted() {
    let mut sim = sim_with(|_| {});
    arm_sim(&mut sim);
    let f_max = sim.plant.airframe.f_max;
    sim.handle_autopilot(
        &companion(),
        &setpoint(Vector3::new(f64::NAN, 0.0, 1.0), Vector3::zeros(), f_max),
    );
    sim.handle_autopilot(
        &companion(),
        &setpoint(Vector3::zeros(), Vector3::new(0.0, 1e3, 0.0), f_max),
    );
    sim.handle_autopilot(
        &companion(),
        &setpoint(Vector3::new(0.0, 0.0, 100.0), Vector3::zeros(), f_max),
    );
    assert_eq!(sim.lowlevel.setpoints_rejected, 3);
    step_for(&mut sim, 0.1);
    assert_eq!(sim.lowlevel.output(), [0.0; 6]);
    assert!(sim.plant.landed());
}

#[test]
fn mocap_latency_and_dropouts_on_the_emitted_stream() {
    let mut sim = sim_with(|s| {
        s.mocap.latency_s = 0.15;
        s.mocap.dropouts = vec![Window {
            start_s: 1.0,
            end_s: 1.3,
        }];
    });
    let mut seen = Vec::new();
    for _ in 0..4000 {
        let now = sim.now_us();
        sim.step();
        for m in sim.outbox.mocap.drain(..) {
            let Msg::ATT_POS_MOCAP(d) = m else { panic!() };
            seen.push((now, d.time_usec));
        }
    }
    assert!(seen.iter().all(|(now, cap)| now - cap == 150_000));
    let gaps: Vec<_> = seen
        .windows(2)
        .map(|w| w[1].1 - w[0].1)
        .filter(|g| *g != 10_000)
        .collect();
    assert_eq!(gaps, vec![310_000]);
}

#[test]
fn closed_loop_flight_takes_off_follows_the_schedule_and_reports_metrics() {
    let mut sim = sim_with(|s| {
        s.duration_s = 12.0;
        s.operator.reference = vec![
            ReferencePose::level(0.0, [0.0, 0.0, 0.8]),
            ReferencePose::level(6.0, [0.0, -1.0, 0.8]),
        ];
    });
    arm_sim(&mut sim);
    while sim.now_s() < 12.0 {
        let t = sim.now_s();
        let p_ref = if t < 6.0 {
            Vector3::new(0.0, 0.0, 0.8)
        } else {
            Vector3::new(0.0, -1.0, 0.8)
        };
        sim.handle_autopilot(&companion(), &heartbeat());
        let cmd = PD.command(sim.plant.state(), &sim.plant.airframe, &p_ref);
        sim.handle_autopilot(&companion(), &cmd);
        step_for(&mut sim, 0.05);
    }
    let s = sim.summary(Default::default());
    assert_eq!(s.failsafe_events, 0);
    assert!(s.events.iter().any(|e| e.detail["event"] == "liftoff"));
    let step = &s.metrics.steps[1];
    assert!((step.step_m - 1.0).abs() < 1e-12);
    assert!(
        step.rise_time_s.unwrap() > 0.3 && step.rise_time_s.unwrap() < 3.0,
        "{step:?}"
    );
    assert!(
        step.settling_time_s.is_some() && step.steady_state_error_m < 0.02,
        "{step:?}"
    );
    assert!((Vector3::from(s.final_position_m) - Vector3::new(0.0, -1.0, 0.8)).norm() < 0.03);
    // Fully actuated: the horizontal step needs no tilt.
    assert!(
        s.metrics.peak_tilt_rad < 0.02,
        "{}",
        s.metrics.peak_tilt_rad
    );
}

#[test]
fn a_failed_rotor_stops_producing_thrust_at_its_time() {
    let mut sim = sim_with(|s| {
        s.initial.position_m = [0.0, 0.0, 2.0];
        s.rotor_failures = vec![RotorFailure {
            rotor: 3,
            at_s: 0.5,
            efficiency: 0.0,
            stuck_full: false,
            period_s: 0.0,
            off_s: 0.0,
        }];
    });
    arm_sim(&mut sim);
    companion_for(&mut sim, 1.0, BOTH);
    assert_eq!(sim.plant.thrusts()[2], 0.0);
    assert!(sim.plant.thrusts()[0] > 0.5);
    assert!(sim
        .events()
        .iter()
        .any(|e| e.source == "fault" && e.detail["rotor"] == 3));
}

#[test]
fn the_operator_arms_the_companion_and_streams_the_default_schedule_in_ned() {
    let s = Scenario {
        real_time: false,
        ..Scenario::default()
    };
    let mut sim = Sim::new(s).unwrap();
    let mut arm_at = None;
    let mut y_ned_at_16 = None;
    while sim.now_s() < 16.0 {
        sim.step();
        let now = sim.now_s();
        for m in sim.outbox.gcs.drain(..) {
            match m {
                Msg::COMMAND_LONG(c) if arm_at.is_none() && c.param1 == 1.0 => arm_at = Some(now),
                Msg::SET_POSITION_TARGET_LOCAL_NED(p) if now > 15.5 => {
                    assert_eq!(p.z, -0.8);
                    y_ned_at_16 = Some(p.y);
                }
                _ => {}
            }
        }
    }
    assert!((arm_at.unwrap() - 2.0).abs() < 1e-3);
    // World y = -1 (east of the origin, y pointing west) is NED y = +1.
    assert_eq!(y_ned_at_16, Some(1.0));
}
