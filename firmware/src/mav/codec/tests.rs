use super::*;
use crate::control::Setpoint;
use crate::flight::{AckResult, GcsMsg, LowLevelMsg};
use crate::reference::ReferenceRequest;
use fahex_core::frames::quat_from_ned_frd;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavFrame, MavResult, MavType, PositionTargetTypemask,
    ATT_POS_MOCAP_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{Quaternion, UnitQuaternion};

fn codec() -> Codec {
    Codec {
        system_id: 1,
        component_id: 191,
        low_level_component_id: 1,
        gcs_component_id: 1,
        origin: LabOrigin {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        },
        odometry_std: [0.005, 0.01],
        px4_thrust_scale_n: [18.0; 3],
    }
}

fn gcs_header() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

/// Values beyond the range of `f32` reach the wire as `±f32::MAX`, not as infinities;
/// values inside it are the nearest `f32`, as with a cast.
#[test]
fn wire_floats_saturate_instead_of_overflowing() {
    assert_eq!(wire_f32(1e40), f32::MAX);
    assert_eq!(wire_f32(-1e300), -f32::MAX);
    assert_eq!(wire_f32(f64::from(f32::MAX)), f32::MAX);
    for x in [0.0, -0.0, 1.0 / 3.0, -2.5e-39, 3.4e38, 123_456.789] {
        assert_eq!(wire_f32(x).to_bits(), (x as f32).to_bits(), "{x}");
    }
    let m = codec().encode_gcs(&GcsMsg::Position {
        t_s: 1.0,
        p: [1e300, 2.0, -1e39],
        v: [0.0, -1e50, 0.0],
    });
    let MavMessage::LOCAL_POSITION_NED(d) = m else {
        panic!("{m:?}")
    };
    // NED: (x, −y, −z).
    assert_eq!((d.x, d.y, d.z), (f32::MAX, -2.0, f32::MAX));
    assert_eq!((d.vx, d.vy, d.vz), (0.0, f32::MAX, 0.0));
}

#[test]
fn mocap_is_converted_from_ned() {
    // Body yawed by +0.3 rad about world z-up at (1, 2, 3): in NED, yaw −0.3 at (1, −2, −3).
    let (s, c) = (0.15f32.sin(), 0.15f32.cos());
    let m = MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        q: [c, 0.0, 0.0, -s],
        x: 1.0,
        y: -2.0,
        z: -3.0,
        ..ATT_POS_MOCAP_DATA::default()
    });
    match codec().decode(LinkRole::Mocap, 0.5, &gcs_header(), &m) {
        Decoded::Input(Input::Mocap { t_s, q, p, .. }) => {
            assert_eq!(t_s, 0.5);
            assert_eq!(p, [1.0, 2.0, 3.0]);
            assert!((q[3] - f64::from(s)).abs() < 1e-7 && (q[0] - f64::from(c)).abs() < 1e-7);
        }
        other => panic!("{other:?}"),
    }
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    assert_eq!(
        codec().decode(LinkRole::Mocap, 0.5, &gcs_header(), &hb),
        Decoded::Ignored
    );
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA::default());
    assert_eq!(
        codec().decode(LinkRole::Mocap, 0.5, &gcs_header(), &cmd),
        Decoded::Unexpected
    );
}

#[test]
fn setpoint_follows_the_interface_table() {
    let sp = Setpoint {
        rate: Vector3::new(0.1, 0.2, 0.3),
        force: Vector3::new(1.8, -3.6, 9.0),
        saturated: false,
    };
    match codec().encode_low_level(&LowLevelMsg::Setpoint(sp), 3.0, 1.0) {
        MavMessage::SET_ATTITUDE_TARGET(s) => {
            assert_eq!(
                [s.body_roll_rate, s.body_pitch_rate, s.body_yaw_rate],
                [0.1, -0.2, -0.3]
            );
            let want = [0.1f32, 0.2, -0.5];
            for (got, want) in s.thrust_body.iter().zip(want) {
                assert!((got - want).abs() < 1e-6);
            }
            assert_eq!((s.target_system, s.target_component), (1, 1));
            assert!(s
                .type_mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE));
            assert!(s
                .type_mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET));
            assert_eq!(s.time_boot_ms, 1000);
        }
        other => panic!("{other:?}"),
    }
    match codec().encode_low_level(&LowLevelMsg::Heartbeat { active: false }, 3.0, 0.0) {
        MavMessage::HEARTBEAT(h) => assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER),
        other => panic!("{other:?}"),
    }
}

/// PX4's receiver takes the attitude branch (attitude not ignored) and the three thrust_body
/// components only with bit 32 set; the attitude and thrust are those of the setpoint, in
/// NED/FRD, and the yaw rate is PX4's feed-forward about NED's down axis.
#[test]
fn px4_attitude_setpoint_is_quaternion_and_3d_thrust() {
    use crate::flight::AttitudeSetpoint;
    // Body yawed +0.4 rad about world z-up and rolled 0.1 rad.
    let r = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.4);
    let a = AttitudeSetpoint {
        setpoint: Setpoint {
            rate: Vector3::new(0.0, 0.0, 0.2),
            force: Vector3::new(1.8, -3.6, 9.0),
            saturated: false,
        },
        q: [r.w, r.i, r.j, r.k],
        yaw_rate: 0.2,
    };
    let MavMessage::SET_ATTITUDE_TARGET(s) =
        codec().encode_low_level(&LowLevelMsg::Attitude(a), 3.0, 2.0)
    else {
        panic!()
    };
    let t = AttitudeTargetTypemask::from_bits_truncate(s.type_mask.bits());
    assert!(!t.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE));
    assert!(t.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET));
    assert!(!t.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE));
    assert_eq!(s.type_mask.bits() & 32, 32);
    // Back from NED/FRD: the same attitude.
    let q = quat_from_ned_frd(s.q.map(f64::from));
    let back = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    assert!(back.angle_to(&r) < 1e-6);
    // FRD thrust: (x, −y, −z) / PX4's scale (18 N here).
    for (got, want) in s.thrust_body.iter().zip([0.1f32, 0.2, -0.5]) {
        assert!((got - want).abs() < 1e-6);
    }
    assert!((s.body_yaw_rate + 0.2).abs() < 1e-7);
    assert_eq!((s.target_system, s.target_component), (1, 1));
}

#[test]
fn px4_mode_switch_odometry_and_acks() {
    let c = codec();
    let MavMessage::COMMAND_LONG(m) = c.encode_low_level(&LowLevelMsg::RequestOffboard, 3.0, 0.0)
    else {
        panic!()
    };
    assert_eq!(m.command, MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!((m.param1, m.param2, m.param3), (1.0, 6.0, 0.0));
    // A pose at (1, 2, 3) m yawed +0.3 rad, captured at 2.5 s.
    let r = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3);
    let odom = LowLevelMsg::Odometry {
        t_s: 2.5,
        q: [r.w, r.i, r.j, r.k],
        p: [1.0, 2.0, 3.0],
        v_body: [0.5, 0.0, -0.25],
        omega: [0.0, 0.0, 0.1],
    };
    let MavMessage::ODOMETRY(o) = c.encode_low_level(&odom, 3.0, 2.6) else {
        panic!()
    };
    assert_eq!(o.time_usec, 2_500_000);
    assert_eq!((o.x, o.y, o.z), (1.0, -2.0, -3.0));
    assert_eq!((o.vx, o.vy, o.vz), (0.5, 0.0, 0.25));
    assert!((o.yawspeed + 0.1).abs() < 1e-7);
    assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
    let q = quat_from_ned_frd(o.q.map(f64::from));
    let back = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    assert!(back.angle_to(&r) < 1e-6);
    // Variances on the diagonal of the upper-right triangle, nothing else.
    for (i, v) in o.pose_covariance.iter().enumerate() {
        let want = match i {
            0 | 6 | 11 => 2.5e-5,
            15 | 18 | 20 => 1e-4,
            _ => 0.0,
        };
        assert!((f64::from(*v) - want).abs() < 1e-9, "[{i}] = {v}");
    }
    assert!(o.velocity_covariance.iter().all(|v| v.is_finite()));
    // A PX4 heartbeat's custom mode and its acks reach the loop.
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 6 << 16,
        base_mode: mavlink::dialects::common::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        ..HEARTBEAT_DATA::default()
    });
    let got = c.decode(LinkRole::Autopilot, 1.0, &gcs_header(), &hb);
    assert!(
        matches!(
            got,
            Decoded::Input(Input::LowLevelHeartbeat {
                custom_mode: 393216,
                armed: false,
                ..
            })
        ),
        "{got:?}"
    );
    let ack = MavMessage::COMMAND_ACK(mavlink::dialects::common::COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        ..Default::default()
    });
    assert_eq!(
        c.decode(LinkRole::Autopilot, 1.0, &gcs_header(), &ack),
        Decoded::Input(Input::LowLevelAck {
            t_s: 1.0,
            command: crate::flight::LowLevelCommand::SetMode,
            accepted: false,
            result: 1,
        })
    );
}

#[test]
fn gcs_commands_and_references() {
    let c = codec();
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 191,
        ..COMMAND_LONG_DATA::default()
    });
    assert_eq!(
        c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &arm),
        Decoded::Input(Input::ArmDisarm {
            from: Peer {
                system_id: 255,
                component_id: 190
            },
            arm: true
        })
    );
    // Addressed to another vehicle: ignored.
    let other = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 2,
        ..COMMAND_LONG_DATA::default()
    });
    assert_eq!(
        c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &other),
        Decoded::Ignored
    );
    let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: 0.5,
        y: 1.0,
        z: -0.8,
        yaw: 0.25,
        target_system: 1,
        target_component: 191,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: PositionTargetTypemask::empty(),
        ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
    });
    match c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &sp) {
        Decoded::Input(Input::Reference {
            request:
                ReferenceRequest::Position {
                    p,
                    yaw,
                    velocity,
                    accel,
                },
            ..
        }) => {
            assert!((p[0] - 0.5).abs() < 1e-7 && (p[1] + 1.0).abs() < 1e-7);
            assert!((p[2] - 0.8).abs() < 1e-7);
            assert!((yaw.unwrap() + 0.25).abs() < 1e-7);
            // Nothing ignored: zero velocity and acceleration are meant.
            assert_eq!(velocity.map(|v| v.map(f64::abs)), Some([0.0; 3]));
            assert_eq!(accel.map(|a| a.map(f64::abs)), Some([0.0; 3]));
        }
        other => panic!("{other:?}"),
    }
    // Feed-forward in NED becomes world (z up); a force is not an acceleration, and an
    // ignored velocity component drops the velocity.
    let ff = |mask: PositionTargetTypemask| {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            z: -0.8,
            vx: 0.3,
            vy: -0.2,
            vz: 0.1,
            afx: 1.0,
            afy: 0.5,
            afz: -0.25,
            target_system: 1,
            target_component: 191,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: mask,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        })
    };
    let yaw_rate = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    for (mask, want_v, want_a) in [
        (yaw_rate, Some([0.3, 0.2, -0.1]), Some([1.0, -0.5, 0.25])),
        (
            yaw_rate | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET,
            Some([0.3, 0.2, -0.1]),
            None,
        ),
        (
            yaw_rate | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
            None,
            Some([1.0, -0.5, 0.25]),
        ),
    ] {
        match c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &ff(mask)) {
            Decoded::Input(Input::Reference {
                request:
                    ReferenceRequest::Position {
                        velocity, accel, ..
                    },
                ..
            }) => {
                let close = |a: Option<[f64; 3]>, b: Option<[f64; 3]>| match (a, b) {
                    (Some(a), Some(b)) => (0..3).all(|i| (a[i] - b[i]).abs() < 1e-6),
                    (None, None) => true,
                    _ => false,
                };
                assert!(close(velocity, want_v), "{mask:?}: {velocity:?}");
                assert!(close(accel, want_a), "{mask:?}: {accel:?}");
            }
            other => panic!("{other:?}"),
        }
    }
    // Body rates in FRD become body FLU; ignored rates are no feed-forward.
    let att = |mask: AttitudeTargetTypemask| {
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            q: [1.0, 0.0, 0.0, 0.0],
            body_roll_rate: 0.1,
            body_pitch_rate: 0.2,
            body_yaw_rate: 0.3,
            target_system: 1,
            target_component: 191,
            type_mask: mask,
            ..SET_ATTITUDE_TARGET_DATA::default()
        })
    };
    let thrust = AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE;
    for (mask, want) in [
        (thrust, Some([0.1, -0.2, -0.3])),
        (
            thrust | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
            None,
        ),
    ] {
        match c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &att(mask)) {
            Decoded::Input(Input::Reference {
                request: ReferenceRequest::Attitude { q, omega },
                ..
            }) => {
                let q0 = quat_from_ned_frd([1.0, 0.0, 0.0, 0.0]);
                assert!((0..4).all(|i| (q[i] - q0[i]).abs() < 1e-9), "{q:?}");
                match (omega, want) {
                    (Some(w), Some(e)) => {
                        assert!((0..3).all(|i| (w[i] - e[i]).abs() < 1e-6), "{w:?}")
                    }
                    (None, None) => {}
                    other => panic!("{other:?}"),
                }
            }
            other => panic!("{other:?}"),
        }
    }
    let ack = c.encode_gcs(&GcsMsg::Ack {
        to: Peer {
            system_id: 255,
            component_id: 190,
        },
        command: crate::flight::CMD_ARM_DISARM,
        result: AckResult::Accepted,
    });
    match ack {
        MavMessage::COMMAND_ACK(a) => {
            assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
            assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
            assert_eq!((a.target_system, a.target_component), (255, 190));
        }
        other => panic!("{other:?}"),
    }
}

/// Arming is plain; a disarm carries PX4's force code (21196 in param2), which PX4 needs to
/// disarm in the air.
#[test]
fn a_disarm_is_forced_and_an_arm_is_plain() {
    let c = codec();
    for (arm, p1, p2) in [(true, 1.0, 0.0), (false, 0.0, 21196.0)] {
        match c.encode_low_level(&LowLevelMsg::Arm(arm), 3.0, 1.0) {
            MavMessage::COMMAND_LONG(m) => {
                assert_eq!(m.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
                assert_eq!((m.param1, m.param2), (p1, p2));
                assert_eq!((m.target_system, m.target_component), (1, 1));
            }
            other => panic!("{other:?}"),
        }
    }
}

proptest::proptest! {
    /// A trajectory sample streamed with [`setpoint_messages`] decodes to the same position,
    /// yaw, attitude and (with feed-forward) velocity, acceleration and body rates.
    #[test]
    fn setpoint_messages_decode_to_their_sample(
        pos in proptest::array::uniform3(-50.0f64..50.0),
        vel in proptest::array::uniform3(-5.0f64..5.0),
        acc in proptest::array::uniform3(-10.0f64..10.0),
        omega in proptest::array::uniform3(-3.0f64..3.0),
        rpy in (-1.0f64..1.0, -1.0f64..1.0, -3.1f64..3.1),
        feed_forward: bool,
    ) {
        use fahex_core::lie::Se3;
        use fahex_core::trajectory::Sample;
        use nalgebra::Rotation3;
        let rot = Rotation3::from_euler_angles(rpy.0, rpy.1, rpy.2).into_inner();
        let s = Sample {
            t_s: 1.0,
            pose: Se3::new(rot, v3(pos)),
            velocity_m_s: v3(vel),
            accel_m_s2: v3(acc),
            omega_rad_s: v3(omega),
            alpha_rad_s2: Vector3::zeros(),
        };
        let to = Peer { system_id: 1, component_id: 1 };
        let close = |a: [f64; 3], b: [f64; 3]| (0..3).all(|i| (a[i] - b[i]).abs() < 1e-4);
        let [position, attitude] = setpoint_messages(&s, to, 1000, feed_forward);
        let c = codec();
        let Decoded::Input(Input::Reference {
            request: ReferenceRequest::Position { p, yaw, velocity, accel },
            ..
        }) = c.decode(LinkRole::Gcs, 1.0, &gcs_header(), &position)
        else {
            panic!("not a position reference");
        };
        proptest::prop_assert!(close(p, pos), "{p:?} {pos:?}");
        proptest::prop_assert!((yaw.unwrap() - rpy.2).abs() < 1e-5);
        proptest::prop_assert_eq!(velocity.is_some(), feed_forward);
        proptest::prop_assert_eq!(accel.is_some(), feed_forward);
        if feed_forward {
            proptest::prop_assert!(close(velocity.unwrap(), vel));
            proptest::prop_assert!(close(accel.unwrap(), acc));
        }
        let Decoded::Input(Input::Reference {
            request: ReferenceRequest::Attitude { q, omega: w },
            ..
        }) = c.decode(LinkRole::Gcs, 1.0, &gcs_header(), &attitude)
        else {
            panic!("not an attitude reference");
        };
        let q = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
        proptest::prop_assert!((q.to_rotation_matrix().into_inner() - rot).amax() < 1e-5);
        proptest::prop_assert_eq!(w.is_some(), feed_forward);
        if feed_forward {
            proptest::prop_assert!(close(w.unwrap(), omega));
        }
    }
}

/// PX4's thrust normalisation, per axis: 6 f_max on z for an untilted hexarotor (each rotor
/// takes a sixth of a vertical force; no rotor serves x or y, which take the z scale), and
/// 6 f_max cos γ on z for rotors tilted by γ (each takes a sixth of the vertical force through
/// the cosine); the z scale does not change under a yaw rotation of the whole layout.
#[test]
fn px4_thrust_scale_of_untilted_and_tilted_structures() {
    use fahex_core::model::{Structure, Vehicle};
    let v = Vehicle::table_3_2();
    let flat = Structure::sctr(&v, 0.0, 0.0).unwrap();
    let s = super::px4_thrust_scale_n(&flat).unwrap();
    for x in s {
        assert!((x - 6.0 * v.f_max).abs() < 1e-9, "{s:?}");
    }
    let gamma: f64 = 0.4234;
    let tilted = Structure::sctr(&v, 0.0, gamma).unwrap();
    let t = super::px4_thrust_scale_n(&tilted).unwrap();
    assert!((t[2] - 6.0 * v.f_max * gamma.cos()).abs() < 1e-9, "{t:?}");
    assert!(
        t[0] > 0.0 && t[1] > 0.0 && t[0] < t[2] && t[1] < t[2],
        "{t:?}"
    );
    eprintln!("PX4 thrust scale: untilted {s:.3?} N, default structure {t:.3?} N");
    let mut turned = tilted;
    let rz = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7);
    for r in turned.rotors.iter_mut() {
        r.pos = rz * r.pos;
        r.rot = rz.matrix() * r.rot;
    }
    let u = super::px4_thrust_scale_n(&turned).unwrap();
    assert!((u[2] - t[2]).abs() < 1e-9 * t[2], "{u:?} vs {t:?}");
}
