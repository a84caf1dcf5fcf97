//! Tests of the low-level stand-in: the rate loop, its failsafe and the PX4 protocol.

use super::*;
use fahex_core::model::Vehicle;
use mavlink::dialects::common::{COMMAND_LONG_DATA, SET_ATTITUDE_TARGET_DATA};

fn ll() -> LowLevel {
    let af = Airframe::experimental(&Vehicle::table_3_2()).unwrap();
    LowLevel::new(LowLevelConfig::default(), af, 1)
}

fn header() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    }
}

fn command(cmd: MavCmd, param1: f32, target_system: u8) -> Msg {
    Msg::COMMAND_LONG(COMMAND_LONG_DATA {
        param1,
        command: cmd,
        target_system,
        target_component: 0,
        ..COMMAND_LONG_DATA::default()
    })
}

#[test]
fn rate_loop_runs_at_400_hz_on_a_2_khz_clock() {
    let mut c = ll();
    let mut out = Vec::new();
    let n = (0..2000u64)
        .filter(|k| c.step(k * 500, &Vector3::zeros(), &mut out))
        .count();
    assert_eq!(n, 400);
}

#[test]
fn commands_for_other_systems_are_ignored_and_unknown_ones_unsupported() {
    let mut c = ll();
    let mut out = Vec::new();
    c.handle(
        0,
        &header(),
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 7),
        &mut out,
    );
    assert!(out.is_empty() && !c.armed());
    c.handle(
        0,
        &header(),
        &command(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 1),
        &mut out,
    );
    assert!(
        matches!(&out[0], Msg::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_UNSUPPORTED)
    );
    out.clear();
    c.handle(
        0,
        &header(),
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0),
        &mut out,
    );
    assert!(c.armed());
    assert!(out
        .iter()
        .any(|m| matches!(m, Msg::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)));
    out.clear();
    c.handle(
        0,
        &header(),
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 1),
        &mut out,
    );
    assert!(!c.armed());
    assert!(out
        .iter()
        .any(|m| matches!(m, Msg::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)));
}

#[test]
fn disarmed_or_without_setpoint_the_rotors_stay_off() {
    let mut c = ll();
    let mut out = Vec::new();
    c.step(0, &Vector3::zeros(), &mut out);
    assert_eq!(c.output(), [0.0; 6]);
    c.handle(
        0,
        &header(),
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1),
        &mut out,
    );
    c.step(2500, &Vector3::zeros(), &mut out);
    assert_eq!(c.output(), [0.0; 6]);
}

#[test]
fn failsafe_fires_at_the_first_step_past_the_timeout_with_its_reason() {
    let hb = Msg::HEARTBEAT(HEARTBEAT_DATA::default());
    let sp = Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        target_system: 1,
        thrust_body: [0.0, 0.0, -0.3],
        ..SET_ATTITUDE_TARGET_DATA::default()
    });
    let arm = command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1);
    for (heartbeats, reason) in [
        (false, FailsafeReason::CompanionTimeout),
        (true, FailsafeReason::SetpointTimeout),
    ] {
        let mut c = ll();
        let mut out = Vec::new();
        c.handle(0, &header(), &hb, &mut out);
        c.handle(0, &header(), &arm, &mut out);
        // The last setpoint at 0.1 s; heartbeats every 50 ms or none.
        c.handle(100_000, &header(), &sp, &mut out);
        let mut fired = None;
        for t in (100_500..2_000_000u64).step_by(500) {
            if heartbeats && t % 50_000 == 0 {
                c.handle(t, &header(), &hb, &mut out);
            }
            c.step(t, &Vector3::zeros(), &mut out);
            assert_eq!(c.companion_silent(t), !heartbeats && t > 400_000);
            let events = c.take_events();
            if let Some((t, LowLevelEvent::Failsafe { reason })) = events.last() {
                fired = Some((*t, *reason));
                break;
            }
        }
        // The timeout is 0.3 s: the first 2 kHz step past 0.4 s.
        assert_eq!(fired, Some((400_500, reason)));
        assert!(!c.armed() && c.output() == [0.0; 6]);
        assert!(reason.text().len() <= 50);
        assert!(out.iter().any(|m| matches!(m, Msg::STATUSTEXT(t)
            if t.text.to_str().unwrap_or("").trim_end_matches('\0') == reason.text())));
    }
}

fn px4() -> LowLevel {
    let af = Airframe::experimental(&Vehicle::table_3_2()).unwrap();
    let cfg = LowLevelConfig {
        protocol: Protocol::Px4,
        ..LowLevelConfig::default()
    };
    LowLevel::new(cfg, af, 1)
}

/// A PX4-protocol setpoint: attitude `q` (body → world, wxyz), yaw rate about world z.
fn attitude_setpoint(q: &UnitQuaternion<f64>, yaw_rate: f64) -> Msg {
    let q = fahex_core::frames::quat_to_ned_frd([q.w, q.i, q.j, q.k]);
    Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        target_system: 1,
        q: q.map(|x| x as f32),
        body_yaw_rate: -yaw_rate as f32,
        thrust_body: [0.0, 0.0, -0.3],
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
        ..SET_ATTITUDE_TARGET_DATA::default()
    })
}

fn ack(out: &[Msg], command: MavCmd) -> Option<MavResult> {
    out.iter().rev().find_map(|m| match m {
        Msg::COMMAND_ACK(a) if a.command == command => Some(a.result),
        _ => None,
    })
}

/// PX4's rules: OFFBOARD only after a second of setpoints, arming only in OFFBOARD, the
/// main mode in the heartbeat; a silent companion leaves OFFBOARD and stops the rotors.
#[test]
fn px4_protocol_keeps_the_offboard_rules() {
    let mut c = px4();
    let mut out = Vec::new();
    let set_mode = Msg::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1: 1.0,
        param2: 6.0,
        target_system: 1,
        ..COMMAND_LONG_DATA::default()
    });
    let arm = command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1);
    let sp = attitude_setpoint(&UnitQuaternion::identity(), 0.0);
    c.handle(0, &header(), &arm, &mut out);
    assert_eq!(
        ack(&out, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert!(!c.armed());
    // 0.9 s of setpoints at 20 Hz: not yet.
    for k in 0..=18u64 {
        c.handle(k * 50_000, &header(), &sp, &mut out);
    }
    c.handle(900_000, &header(), &set_mode, &mut out);
    assert_eq!(
        ack(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    for k in 19..=20u64 {
        c.handle(k * 50_000, &header(), &sp, &mut out);
    }
    c.handle(1_000_000, &header(), &set_mode, &mut out);
    assert_eq!(
        ack(&out, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(c.main_mode(), PX4_OFFBOARD);
    c.handle(1_000_000, &header(), &arm, &mut out);
    assert!(c.armed());
    out.clear();
    c.telemetry(
        1_000_000,
        &RigidState::at_rest(Matrix3::identity(), Vector3::zeros()),
        &Vector3::zeros(),
        &mut out,
    );
    assert!(out.iter().any(|m| matches!(m, Msg::HEARTBEAT(h)
        if h.custom_mode == 6 << 16
            && h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))));
    // A body-rate setpoint (attitude ignored) is not one PX4 takes with 3-D thrust.
    let rates = Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        target_system: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
        ..SET_ATTITUDE_TARGET_DATA::default()
    });
    let rejected = c.setpoints_rejected;
    c.handle(1_010_000, &header(), &rates, &mut out);
    assert_eq!(c.setpoints_rejected, rejected + 1);
    // Silence: out of OFFBOARD, rotors off.
    let mut t = 1_010_000;
    while c.armed() && t < 2_000_000 {
        t += 500;
        c.step(t, &Vector3::zeros(), &mut out);
    }
    assert!(!c.armed() && c.main_mode() == PX4_POSCTL);
}

/// PX4's attitude law against its closed form: for an attitude target R·exp(e) the rate
/// setpoint is k ⊙ 2 sin(|e|/2) ê plus the yaw-rate feed-forward R^T e_z r.
#[test]
fn px4_attitude_law_is_the_gain_times_the_error_plus_the_yaw_feed_forward() {
    let mut c = px4();
    let mut out = Vec::new();
    let r = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
    let e = Vector3::new(0.03, -0.02, 0.01);
    let q_sp = r * UnitQuaternion::from_scaled_axis(e);
    let yaw_rate = 0.4;
    for k in 0..=20u64 {
        c.handle(
            k * 50_000,
            &header(),
            &attitude_setpoint(&q_sp, yaw_rate),
            &mut out,
        );
    }
    let set_mode = Msg::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        param1: 1.0,
        param2: 6.0,
        ..COMMAND_LONG_DATA::default()
    });
    c.handle(1_000_000, &header(), &set_mode, &mut out);
    let arm = command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1);
    c.handle(1_000_000, &header(), &arm, &mut out);
    c.handle(
        1_000_000,
        &header(),
        &attitude_setpoint(&q_sp, yaw_rate),
        &mut out,
    );
    let rm = *r.to_rotation_matrix().matrix();
    c.observe_attitude(&rm);
    c.step(1_000_500, &Vector3::zeros(), &mut out);
    let k = LowLevelConfig::default().px4_attitude_gain;
    let scale = 2.0 * (e.norm() / 2.0).sin() / e.norm();
    let want = Vector3::new(k[0] * e.x, k[1] * e.y, k[2] * e.z) * scale
        + rm.transpose() * Vector3::z() * yaw_rate;
    let got = c.setpoint().rate;
    assert!((got - want).norm() < 1e-5, "{got} vs {want}");
}
