//! A standard ground station flies the vehicle in-process against the simulation harness,
//! every message as MAVLink bytes: it sees a hexarotor autopilot (component 1), arms it with
//! COMMAND_LONG, takes off to 1 m, reads telemetry that matches the harness's true state, lands
//! and sees the disarm. The harness's own operator stays silent (no arming, no references).

mod common;

use common::{gcs_command, seed_scenario, silent_sil, Sil};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::nmpc::build_controller;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavLandedState, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    COMMAND_INT_DATA,
};

const NAN: f32 = f32::NAN;

/// The COMMAND_ACK results for `cmd` after `from_s`.
fn acks<C: fahex_firmware::control::Controller>(
    sil: &Sil<C>,
    from_s: f64,
    cmd: MavCmd,
) -> Vec<MavResult> {
    sil.gcs_after(from_s)
        .filter_map(|(_, m)| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => {
                assert_eq!((a.target_system, a.target_component), (245, 190));
                Some(a.result)
            }
            _ => None,
        })
        .collect()
}

fn texts<C: fahex_firmware::control::Controller>(sil: &Sil<C>, from_s: f64) -> Vec<String> {
    sil.gcs_after(from_s)
        .filter_map(|(_, m)| match m {
            MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
            _ => None,
        })
        .collect()
}

fn last_heartbeat<C: fahex_firmware::control::Controller>(
    sil: &Sil<C>,
) -> mavlink::dialects::common::HEARTBEAT_DATA {
    sil.gcs_seen
        .iter()
        .rev()
        .find_map(|(_, m)| match m {
            MavMessage::HEARTBEAT(h) => Some(h.clone()),
            _ => None,
        })
        .expect("a heartbeat")
}

fn last_landed<C: fahex_firmware::control::Controller>(sil: &Sil<C>) -> MavLandedState {
    sil.gcs_seen
        .iter()
        .rev()
        .find_map(|(_, m)| match m {
            MavMessage::EXTENDED_SYS_STATE(e) => Some(e.landed_state),
            _ => None,
        })
        .expect("an EXTENDED_SYS_STATE")
}

#[test]
fn a_ground_station_arms_takes_off_lands_and_sees_the_disarm() {
    let mut sil = silent_sil();
    sil.run_for(1.0);
    // Identity: a hexarotor's autopilot, standing by, disarmed, on the ground.
    let hb = last_heartbeat(&sil);
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_HEXAROTOR);
    assert_ne!(
        hb.autopilot,
        mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID
    );
    assert!(!hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
    assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
    assert_eq!(hb.custom_mode, 0);
    assert_eq!(
        last_landed(&sil),
        MavLandedState::MAV_LANDED_STATE_ON_GROUND
    );

    // Take-off before arming is refused, with a reason.
    let t = sil.sim.now_s();
    sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_TAKEOFF, [NAN; 7]));
    sil.run_for(0.1);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_NAV_TAKEOFF),
        vec![MavResult::MAV_RESULT_TEMPORARILY_REJECTED]
    );
    assert!(texts(&sil, t)
        .iter()
        .any(|s| s == "takeoff refused: not armed"));

    // Arm: accepted, the heartbeat reports it.
    let t = sil.sim.now_s();
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    sil.run_for(1.0);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    let hb = last_heartbeat(&sil);
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert_eq!(hb.system_status, MavState::MAV_STATE_ACTIVE);

    // Take-off to the configured 1 m (NaN: the default height).
    let t = sil.sim.now_s();
    sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_TAKEOFF, [NAN; 7]));
    sil.run_for(8.0);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_NAV_TAKEOFF),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    let truth = *sil.samples.last().unwrap();
    eprintln!("8 s after NAV_TAKEOFF: true position {:?}", truth.p);
    assert!((truth.p.z - 1.0).abs() < 0.02, "{:?}", truth.p);
    assert_eq!(last_heartbeat(&sil).custom_mode, 1, "position mode");
    assert_eq!(last_landed(&sil), MavLandedState::MAV_LANDED_STATE_IN_AIR);

    // Telemetry against the harness's truth at the time it was sent (the estimate carries
    // the 0.15 s mocap latency forward; the mocap noise is 1 mm, 2 mrad).
    let at = |t: f64| {
        sil.samples
            .iter()
            .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
            .copied()
            .unwrap()
    };
    let (mut n_local, mut n_global, mut n_att, mut n_odo) = (0, 0, 0, 0);
    for (ts, m) in sil.gcs_after(t + 6.0) {
        let s = at(*ts);
        match m {
            MavMessage::LOCAL_POSITION_NED(d) => {
                // NED = (x, −y, −z) of the z-up world.
                let ned = [s.p.x, -s.p.y, -s.p.z];
                for (got, want) in [d.x, d.y, d.z].iter().zip(ned) {
                    assert!((f64::from(*got) - want).abs() < 0.02, "{d:?} {:?}", s.p);
                }
                n_local += 1;
            }
            MavMessage::GLOBAL_POSITION_INT(d) => {
                assert!(
                    (f64::from(d.relative_alt) * 1e-3 - s.p.z).abs() < 0.02,
                    "{d:?}"
                );
                assert!(
                    (f64::from(d.alt) * 1e-3 - 488.0 - s.p.z).abs() < 0.02,
                    "{d:?}"
                );
                n_global += 1;
            }
            MavMessage::ATTITUDE(d) => {
                // Level and facing north: roll, pitch and yaw near zero, as the truth.
                let yaw_true = -s.r[(1, 0)].atan2(s.r[(0, 0)]);
                assert!((f64::from(d.yaw) - yaw_true).abs() < 0.01, "{d:?}");
                let tilt = s.r[(2, 2)].clamp(-1.0, 1.0).acos();
                let tilt_rep = (f64::from(d.roll).cos() * f64::from(d.pitch).cos()).acos();
                assert!((tilt_rep - tilt).abs() < 0.01, "{d:?} {tilt}");
                n_att += 1;
            }
            MavMessage::ODOMETRY(d) => {
                assert_eq!(d.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
                assert!((f64::from(d.z) + s.p.z).abs() < 0.02, "{d:?}");
                n_odo += 1;
            }
            _ => {}
        }
    }
    // 2 s at the 20 Hz default.
    for n in [n_local, n_global, n_att, n_odo] {
        assert!(
            (39..=41).contains(&n),
            "{n_local} {n_global} {n_att} {n_odo}"
        );
    }

    // Land: descends, touches down, disarms by itself.
    let t = sil.sim.now_s();
    sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_LAND, [NAN; 7]));
    sil.run_for(0.5);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_NAV_LAND),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    assert_eq!(last_heartbeat(&sil).custom_mode, 4, "land mode");
    assert_eq!(last_landed(&sil), MavLandedState::MAV_LANDED_STATE_LANDING);
    sil.run_for(8.0);
    let truth = *sil.samples.last().unwrap();
    let disarmed_at = sil
        .samples
        .iter()
        .find(|s| s.t > t && !s.armed)
        .map(|s| s.t - t);
    eprintln!(
        "NAV_LAND to the low level's disarm: {disarmed_at:?} s, at {:?}",
        truth.p
    );
    assert!(!truth.armed, "the low level is disarmed");
    assert!(truth.p.z < 0.1, "{:?}", truth.p);
    let hb = last_heartbeat(&sil);
    assert!(!hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert_eq!(
        last_landed(&sil),
        MavLandedState::MAV_LANDED_STATE_ON_GROUND
    );
    assert!(texts(&sil, t).iter().any(|s| s == "landed: disarming"));
    // No failsafe on the way.
    assert_eq!(sil.fl.failsafe_counters().fallbacks, 0);
}

#[test]
fn commands_are_acknowledged_and_requests_answered() {
    let mut sil = silent_sil();
    sil.run_for(1.0);
    let t = sil.sim.now_s();
    #[rustfmt::skip]
    let sent = [
        (MavCmd::MAV_CMD_DO_SET_SERVO, 0.0, 0.0),             // unknown: unsupported
        (MavCmd::MAV_CMD_REQUEST_MESSAGE, 148.0, 0.0),        // AUTOPILOT_VERSION
        (MavCmd::MAV_CMD_REQUEST_MESSAGE, 300.0, 0.0),        // PROTOCOL_VERSION
        (MavCmd::MAV_CMD_REQUEST_MESSAGE, 12.5, 0.0),         // no such message: denied
        (MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 1.0, 100_000.0), // SYS_STATUS at 10 Hz
        (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0),              // not for a ground station
    ];
    for (cmd, p1, p2) in sent {
        sil.send_gcs(gcs_command(cmd, [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0]));
    }
    sil.run_for(2.0);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_DO_SET_SERVO),
        vec![MavResult::MAV_RESULT_UNSUPPORTED]
    );
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_REQUEST_MESSAGE),
        vec![
            MavResult::MAV_RESULT_ACCEPTED,
            MavResult::MAV_RESULT_ACCEPTED,
            MavResult::MAV_RESULT_DENIED
        ]
    );
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_DENIED]
    );
    let count = |name: &str| {
        sil.gcs_after(t)
            .filter(|(_, m)| mavlink::Message::message_name(m) == name)
            .count()
    };
    assert_eq!(count("AUTOPILOT_VERSION"), 1);
    assert_eq!(count("PROTOCOL_VERSION"), 1);
    // 2 s at 10 Hz (the first one at once).
    assert!(
        (20..=21).contains(&count("SYS_STATUS")),
        "{}",
        count("SYS_STATUS")
    );
    let v = sil
        .gcs_after(t)
        .find_map(|(_, m)| match m {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.clone()),
            _ => None,
        })
        .unwrap();
    assert!(v.capabilities.contains(
        mavlink::dialects::common::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
    ));
    // Home and the global origin are the configured lab.
    let home = sil
        .gcs_seen
        .iter()
        .find_map(|(_, m)| match m {
            MavMessage::HOME_POSITION(h) => Some(h.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(
        (home.latitude, home.longitude, home.altitude),
        (473_977_420, 85_455_940, 488_000)
    );
    // SYS_STATUS: mocap, the low-level link and the estimator present and healthy.
    let st = sil.last_sys_status().unwrap();
    use mavlink::dialects::common::MavSysStatusSensor as S;
    for bit in [
        S::MAV_SYS_STATUS_SENSOR_VISION_POSITION,
        S::MAV_SYS_STATUS_SENSOR_3D_GYRO,
        S::MAV_SYS_STATUS_AHRS,
        S::MAV_SYS_STATUS_PREARM_CHECK,
    ] {
        assert!(st.onboard_control_sensors_present.contains(bit), "{bit:?}");
        assert!(st.onboard_control_sensors_health.contains(bit), "{bit:?}");
    }
}

/// DO_REPOSITION in COMMAND_INT (global frame, as MAVSDK's goto sends it) flies to the world
/// position the latitude and longitude name, turned to the yaw of param4 (rad, NED).
#[test]
fn reposition_by_latitude_and_longitude() {
    let mut sil = silent_sil();
    sil.run_for(1.0);
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    sil.run_for(6.0);
    // 0.5 m north, 0.5 m east (world y −0.5), 1.2 m up.
    let r = 6_378_137.0f64;
    let lat0 = 47.397742f64;
    let lat = lat0 + (0.5 / r).to_degrees();
    let lon = 8.545594 + (0.5 / (r * lat0.to_radians().cos())).to_degrees();
    let t = sil.sim.now_s();
    sil.send_gcs(MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        command: MavCmd::MAV_CMD_DO_REPOSITION,
        param1: -1.0,
        param2: 0.0,
        param3: 0.0,
        // Yaw 0.5 rad clockwise from north (NED): world yaw −0.5 rad.
        param4: 0.5,
        x: (lat * 1e7).round() as i32,
        y: (lon * 1e7).round() as i32,
        z: 488.0 + 1.2,
        ..COMMAND_INT_DATA::default()
    }));
    sil.run_for(8.0);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_DO_REPOSITION),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    let p = sil.samples.last().unwrap().p;
    // Within the 1e-7 degree resolution (11 mm) and the flight's 2 cm.
    assert!(
        (p.x - 0.5).abs() < 0.03 && (p.y + 0.5).abs() < 0.03,
        "{p:?}"
    );
    assert!((p.z - 1.2).abs() < 0.02, "{p:?}");
    let r = sil.samples.last().unwrap().r;
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    assert!((yaw + 0.5).abs() < 0.01, "yaw {yaw}");
    // Outside the reference box: denied, with the reason.
    let t = sil.sim.now_s();
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_DO_REPOSITION,
        [-1.0, 0.0, 0.0, NAN, NAN, NAN, 488.0 + 50.0],
    ));
    sil.run_for(0.1);
    assert_eq!(
        acks(&sil, t, MavCmd::MAV_CMD_DO_REPOSITION),
        vec![MavResult::MAV_RESULT_DENIED]
    );
    assert!(texts(&sil, t)
        .iter()
        .any(|s| s == "reposition refused: outside the reference limits"));
}

/// A parameter set, as the parameter server hands it to the loop: the take-off height set
/// before arming is the one NAV_TAKEOFF climbs to, and a limit that may not change in flight is
/// refused by the loop itself while armed.
#[test]
fn parameter_sets_reach_the_loop() {
    use fahex_firmware::flight::Input;
    use fahex_firmware::params::{index_of, set, Tunables};
    let mut sil = silent_sil();
    let mut cfg = sil.cfg.clone();
    sil.run_for(1.0);
    let i = index_of("MIS_TAKEOFF_ALT").unwrap();
    set(&mut cfg, i, 1.3, false).unwrap();
    sil.inject.push(Input::Tune {
        index: i,
        tunables: Tunables::of(&cfg),
    });
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    sil.run_for(1.0);
    sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_TAKEOFF, [NAN; 7]));
    sil.run_for(8.0);
    let z = sil.samples.last().unwrap().p.z;
    assert!((z - 1.3).abs() < 0.02, "{z}");
    // The server checked while disarmed; the vehicle armed since: the loop refuses.
    let t = sil.sim.now_s();
    let i = index_of("LIM_MAX_RATE").unwrap();
    set(&mut cfg, i, 0.5, false).unwrap();
    sil.inject.push(Input::Tune {
        index: i,
        tunables: Tunables::of(&cfg),
    });
    sil.run_for(2.0);
    assert!(texts(&sil, t)
        .iter()
        .any(|s| s == "LIM_MAX_RATE: refused while armed"));
    // Still flying where it was (a 0.5 rad/s rate limit would have shown in a reposition).
    let z = sil.samples.last().unwrap().p.z;
    assert!((z - 1.3).abs() < 0.02, "{z}");
}

/// NMPC weights, observer gains and timeouts set as parameters before arming fly exactly as
/// the same values in the configuration file do, and differently from the defaults: the loop
/// applies them to the controller, the observers and the failsafe, not only to its copy.
#[test]
fn controller_and_observer_parameters_equal_the_configured_values() {
    use fahex_firmware::flight::Input;
    use fahex_firmware::params::{index_of, set, Tunables};
    let changes = [
        ("NMPC_QP_Z", 20.0),
        ("NMPC_QV_Y", 3.0),
        ("NMPC_UHI_X", 0.4),
        ("OBS_BW", 2.0),
        ("FS_MOCAP_TO", 0.3),
    ];
    let fly = |cfg: FirmwareConfig, tune: bool| {
        let mut sc = seed_scenario();
        sc.operator.silent = true;
        let mut sil = Sil::new(sc, cfg.clone(), build_controller(&cfg).unwrap());
        let mut tuned = cfg;
        sil.run_for(1.0);
        if tune {
            for (name, v) in changes {
                let i = index_of(name).unwrap();
                set(&mut tuned, i, v, false).unwrap();
                sil.inject.push(Input::Tune {
                    index: i,
                    tunables: Tunables::of(&tuned),
                });
            }
        }
        sil.run_for(0.5);
        sil.send_gcs(gcs_command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ));
        sil.run_for(1.0);
        sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_TAKEOFF, [NAN; 7]));
        sil.run_for(4.0);
        let texts = texts(&sil, 0.0);
        assert!(
            !texts.iter().any(|s| s.contains("not applied")),
            "{texts:?}"
        );
        sil.samples.iter().map(|s| s.p).collect::<Vec<_>>()
    };
    let mut configured = FirmwareConfig::default();
    for (name, v) in changes {
        let i = index_of(name).unwrap();
        set(&mut configured, i, v, false).unwrap();
    }
    assert_eq!(configured.controller.q_pose[2], 20.0);
    assert_eq!(configured.observer.bandwidth_rad_s, 2.0);
    let by_param = fly(FirmwareConfig::default(), true);
    let by_file = fly(configured, false);
    let default = fly(FirmwareConfig::default(), false);
    assert_eq!(by_param.len(), by_file.len());
    let gap = |a: &[nalgebra::Vector3<f64>], b: &[nalgebra::Vector3<f64>]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).norm())
            .fold(0.0, f64::max)
    };
    assert!(
        gap(&by_param, &by_file) < 1e-9,
        "{}",
        gap(&by_param, &by_file)
    );
    assert!(
        gap(&by_param, &default) > 1e-3,
        "{}",
        gap(&by_param, &default)
    );
}

/// While armed, the controller's and the observers' parameters are refused by the loop, and
/// the flight goes on as before.
#[test]
fn controller_parameters_are_refused_in_flight() {
    use fahex_firmware::flight::Input;
    use fahex_firmware::params::{index_of, set, Tunables};
    let mut sil = silent_sil();
    let mut cfg = sil.cfg.clone();
    sil.run_for(1.0);
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    sil.run_for(6.0);
    let t = sil.sim.now_s();
    for name in ["NMPC_QU_Z", "OBS_ANG_BW", "FS_LL_TO"] {
        let i = index_of(name).unwrap();
        let v = 0.5 * (fahex_firmware::params::PARAMS[i].get)(&cfg);
        set(&mut cfg, i, v, false).unwrap();
        sil.inject.push(Input::Tune {
            index: i,
            tunables: Tunables::of(&cfg),
        });
    }
    sil.run_for(1.0);
    let texts = texts(&sil, t);
    for name in ["NMPC_QU_Z", "OBS_ANG_BW", "FS_LL_TO"] {
        assert!(
            texts
                .iter()
                .any(|s| *s == format!("{name}: refused while armed")),
            "{name}: {texts:?}"
        );
    }
}
