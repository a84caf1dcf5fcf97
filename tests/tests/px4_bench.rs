//! The firmware with `mavlink.low_level_protocol = "px4"` on a serial bench: the real binary on
//! one end of a pseudo-terminal pair, on the other a scripted PX4 written here that keeps
//! PX4's rules (its commander refuses OFFBOARD without a second of setpoints at 2 Hz or more,
//! arms only in OFFBOARD, announces its mode and arming in 1 Hz heartbeats, streams its
//! attitude like its `Onboard` MAVLink mode), with motion capture and the operator's commands
//! over loopback UDP. The pose stays put; what is checked is the protocol: the setpoint
//! format, the OFFBOARD sequence, the ODOMETRY stream, PX4 leaving OFFBOARD, a refused arm.

mod common;

use std::ffi::OsStr;
use std::time::Duration;

use common::bench::{arm_command, mavlink_ids, px4_heartbeat, Bench};
use common::{binaries, exclusive, test_dir};
use fahex_e2e::bench::{level_attitude, level_mocap};
use fahex_firmware::config::FirmwareConfig;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, ODOMETRY_DATA, SET_ATTITUDE_TARGET_DATA,
};

/// PX4's custom main modes (`px4_custom_mode.h`).
const POSCTL: u8 = 3;
const OFFBOARD: u8 = 6;

/// The scripted PX4's commander.
struct Px4 {
    armed: bool,
    main_mode: u8,
    /// Start of the unbroken setpoint stream and the latest setpoint, s.
    stream_since: Option<f64>,
    last_setpoint: f64,
    /// Arming is refused with this MAV_RESULT (a failed pre-flight check).
    refuse_arm: Option<MavResult>,
    mode_requests: Vec<(f64, bool)>,
    arm_requests: Vec<(f64, bool, bool)>,
    /// Times PX4 would have left OFFBOARD for want of setpoints (COM_OF_LOSS_T = 0.5 s).
    offboard_losses: u32,
}

impl Px4 {
    fn heartbeat(&self) -> MavMessage {
        px4_heartbeat(self.armed, u32::from(self.main_mode) << 16)
    }

    /// A command from the companion; returns the COMMAND_ACK's result.
    fn command(&mut self, t: f64, c: &COMMAND_LONG_DATA) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let wants_offboard = c.param1 == 1.0 && c.param2 == f32::from(OFFBOARD);
                let streamed = self
                    .stream_since
                    .is_some_and(|s| t - s >= 1.0 && t - self.last_setpoint <= 0.5);
                let ok = wants_offboard && streamed;
                self.mode_requests.push((t, ok));
                if ok {
                    self.main_mode = OFFBOARD;
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                }
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let arm = c.param1 == 1.0;
                let refused = arm && (self.main_mode != OFFBOARD || self.refuse_arm.is_some());
                self.arm_requests.push((t, arm, !refused));
                if refused {
                    self.refuse_arm.unwrap_or(MavResult::MAV_RESULT_DENIED)
                } else {
                    self.armed = arm;
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn setpoint(&mut self, t: f64) {
        if t - self.last_setpoint > 0.5 {
            self.stream_since = Some(t);
        }
        self.last_setpoint = t;
    }

    /// PX4's offboard-loss check, once per loop.
    fn check_offboard(&mut self, t: f64) {
        if self.main_mode == OFFBOARD && t - self.last_setpoint > 0.5 {
            self.offboard_losses += 1;
            self.main_mode = POSCTL;
        }
    }
}

/// What the test saw, in order, stamped with its clock (s since the firmware started).
#[derive(Default)]
struct Seen {
    setpoints: Vec<(f64, SET_ATTITUDE_TARGET_DATA)>,
    odometry: Vec<(f64, ODOMETRY_DATA)>,
    /// Commands from the companion: (t, command, param1).
    commands: Vec<(f64, MavCmd, f32)>,
    /// STATUSTEXT to the operator.
    texts: Vec<(f64, String)>,
    /// The firmware's heartbeats to the operator: (t, armed).
    gcs_heartbeats: Vec<(f64, bool)>,
}

impl Seen {
    fn text_at(&self, needle: &str) -> Option<f64> {
        self.texts
            .iter()
            .find(|(_, s)| s.contains(needle))
            .map(|(t, _)| *t)
    }
    fn armed_at(&self, t: f64) -> bool {
        self.gcs_heartbeats
            .iter()
            .rev()
            .find(|(s, _)| *s <= t)
            .is_some_and(|(_, a)| *a)
    }
}

#[test]
fn the_firmware_flies_px4_by_its_offboard_rules() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("px4_bench");
    let cfg_path = dir.join("px4.toml");
    std::fs::write(&cfg_path, "[mavlink]\nlow_level_protocol = \"px4\"\n").unwrap();
    let cfg = FirmwareConfig::default();
    let (sys, comp, ll_comp) = mavlink_ids(&cfg);
    let odometry_hz = cfg.px4.odometry_hz;
    let thrust_scale =
        fahex_firmware::mav::codec::px4_thrust_scale_n(&cfg.structure().unwrap()).unwrap();

    // The timeline, s: the operator arms; a pilot switches PX4 to POSCTL (PX4 flies on); PX4
    // lands and disarms; the operator arms again and PX4 refuses (a failed pre-flight check).
    const ARM_S: f64 = 2.0;
    const PILOT_S: f64 = 7.0;
    const LANDED_S: f64 = 9.0;
    const REARM_S: f64 = 10.0;
    const RUN_S: f64 = 15.0;

    let mut b = Bench::start(
        &bins.firmware,
        &dir,
        RUN_S + 1.0,
        &[OsStr::new("--config"), cfg_path.as_os_str()],
        (sys, ll_comp),
    );
    let mut px4 = Px4 {
        armed: false,
        main_mode: POSCTL,
        stream_since: None,
        last_setpoint: f64::NEG_INFINITY,
        refuse_arm: None,
        mode_requests: Vec::new(),
        arm_requests: Vec::new(),
        offboard_losses: 0,
    };
    let mut seen = Seen::default();
    let (mut next_att, mut next_hb, mut next_mocap) = (0.0, 0.0, 0.0);
    let (mut armed_sent, mut pilot, mut landed, mut rearm_sent) = (false, false, false, false);
    while b.now() < RUN_S {
        let t = b.now();
        b.read_serial();
        while let Some((_, msg)) = b.dec.next_message() {
            match msg {
                MavMessage::SET_ATTITUDE_TARGET(d) => {
                    px4.setpoint(t);
                    seen.setpoints.push((t, d));
                }
                MavMessage::ODOMETRY(d) => seen.odometry.push((t, d)),
                MavMessage::COMMAND_LONG(c) => {
                    seen.commands.push((t, c.command, c.param1));
                    let result = px4.command(t, &c);
                    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                        target_system: sys,
                        target_component: comp,
                        ..COMMAND_ACK_DATA::default()
                    });
                    b.send_serial(&ack);
                    // PX4 announces a new state at once.
                    next_hb = t;
                }
                _ => {}
            }
        }
        px4.check_offboard(t);
        if t >= next_hb {
            next_hb = t + 1.0;
            b.send_serial(&px4.heartbeat());
        }
        if t >= next_att {
            next_att += 0.02;
            b.send_serial(&level_attitude(t));
        }
        // Motion capture at 100 Hz: the vehicle on its feet at (0.25, 0.5, 0.05) m (world,
        // z up), i.e. NED (0.25, −0.5, −0.05).
        if t >= next_mocap {
            next_mocap += 0.01;
            b.send_mocap(&level_mocap(t, [0.25, -0.5, -0.05]));
        }
        if t >= ARM_S && !armed_sent {
            armed_sent = true;
            let _ = b.send_gcs(&arm_command(sys, comp));
        }
        if t >= PILOT_S && !pilot {
            pilot = true;
            px4.main_mode = POSCTL;
            next_hb = t;
        }
        if t >= LANDED_S && !landed {
            landed = true;
            px4.armed = false;
            px4.refuse_arm = Some(MavResult::MAV_RESULT_DENIED);
            next_hb = t;
        }
        if t >= REARM_S && !rearm_sent {
            rearm_sent = true;
            let _ = b.send_gcs(&arm_command(sys, comp));
        }
        b.read_gcs();
        while let Some((_, m)) = b.gcs_dec.next_message() {
            match m {
                MavMessage::STATUSTEXT(st) => {
                    let text = st.text.to_str().unwrap_or("").trim_end_matches('\0');
                    seen.texts.push((t, text.to_string()));
                }
                MavMessage::HEARTBEAT(h) => seen.gcs_heartbeats.push((
                    t,
                    h.base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                )),
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let (status, stderr) = b.finish();
    let report = format!(
        "firmware stderr:\n{stderr}\nserial link: {:?}\nmode requests {:?}\narm requests {:?}\ntexts {:?}\n{} setpoints, {} odometry, write failures {}",
        b.dec.stats,
        px4.mode_requests,
        px4.arm_requests,
        seen.texts,
        seen.setpoints.len(),
        seen.odometry.len(),
        b.write_failures,
    );
    eprintln!("{report}");
    assert_eq!(
        b.dec.stats.crc_errors + b.dec.stats.garbage_bytes,
        0,
        "{report}"
    );

    // Every setpoint is usable by PX4 as attitude + 3-D thrust: quaternion branch (attitude
    // not ignored), thrust_body flagged, unit quaternion, everything finite, the force within
    // the rotors' reach.
    assert!(seen.setpoints.len() > 100, "{report}");
    for (t, d) in &seen.setpoints {
        assert_eq!((d.target_system, d.target_component), (sys, ll_comp));
        let m = d.type_mask;
        assert!(
            m.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET)
                && !m.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE),
            "type mask {m:?} at {t:.3} s"
        );
        let values = d.q.iter().chain(&d.thrust_body).chain([&d.body_yaw_rate]);
        assert!(values.clone().all(|x| x.is_finite()), "{d:?}");
        let qn = d.q.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((qn - 1.0).abs() < 1e-3, "|q| = {qn} at {t:.3} s");
        // In newtons (PX4's scale for the structure), no more than all six rotors give.
        let force = d
            .thrust_body
            .iter()
            .zip(thrust_scale)
            .map(|(x, s)| (f64::from(*x) * s).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(force <= 6.0 * cfg.vehicle.f_max_n, "{force} N: {d:?}");
    }

    // The OFFBOARD sequence: a second of setpoints at ≥ 2 Hz, then DO_SET_MODE, which PX4
    // never had to refuse; arming after the switch; PX4 never lost its setpoints.
    let first_sp = seen.setpoints[0].0;
    let (mode_t, mode_ok) = px4.mode_requests[0];
    assert!(mode_ok, "{report}");
    assert!(mode_t - first_sp >= 1.0, "{report}");
    let stream: Vec<f64> = seen
        .setpoints
        .iter()
        .map(|(t, _)| *t)
        .filter(|t| *t <= mode_t)
        .collect();
    let worst_gap = stream.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(worst_gap <= 0.5, "gap {worst_gap:.3} s\n{report}");
    assert!(
        mode_t > ARM_S && mode_t < ARM_S + 1.0,
        "OFFBOARD requested at {mode_t:.3} s\n{report}"
    );
    let (arm_t, arm, accepted) = px4.arm_requests[0];
    assert!(arm && accepted && arm_t >= mode_t, "{report}");
    let in_control = seen.text_at("PX4 armed in OFFBOARD").expect(&report);
    assert!(in_control < ARM_S + 1.5, "{report}");
    assert!(seen.armed_at(PILOT_S - 0.1), "{report}");
    assert_eq!(px4.offboard_losses, 0, "{report}");

    // Mocap forwarded as ODOMETRY at the configured rate, in PX4's frames, with the pose
    // (NED in, NED out) and finite covariances.
    let odo: Vec<&(f64, ODOMETRY_DATA)> = seen
        .odometry
        .iter()
        .filter(|(t, _)| (1.0..RUN_S - 1.0).contains(t))
        .collect();
    let rate = odo.len() as f64 / (RUN_S - 2.0);
    assert!(
        rate >= 30.0 && (rate - odometry_hz).abs() <= 0.1 * odometry_hz,
        "ODOMETRY at {rate:.1} Hz\n{report}"
    );
    for (_, o) in &odo {
        assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
        assert!(
            (o.x - 0.25).abs() < 1e-3 && (o.y + 0.5).abs() < 1e-3,
            "{o:?}"
        );
        assert!((o.z + 0.05).abs() < 1e-3, "{o:?}");
        assert!((o.q[0].abs() - 1.0).abs() < 1e-3, "{o:?}");
        assert!(o.pose_covariance[0] > 0.0 && o.pose_covariance[0].is_finite());
        let all = o.pose_covariance.iter().chain(&o.velocity_covariance);
        assert!(all.clone().all(|x| x.is_finite()), "{o:?}");
        assert!(o.time_usec > 0);
    }

    // A pilot's switch to POSCTL: the firmware reports it, stops flying (its heartbeat says
    // disarmed) and sends PX4 neither a disarm nor a new OFFBOARD request.
    let left = seen.text_at("PX4 left OFFBOARD (mode 3)").expect(&report);
    assert!((PILOT_S..PILOT_S + 1.5).contains(&left), "{report}");
    assert!(!seen.armed_at(PILOT_S + 1.5), "{report}");
    assert!(
        !seen
            .commands
            .iter()
            .any(|(t, _, _)| (PILOT_S..REARM_S).contains(t)),
        "{:?}\n{report}",
        seen.commands
    );

    // The operator's second arming: OFFBOARD again, PX4 refuses to arm; reported once, the
    // arming given up at once (the firmware disarms), no retry.
    let refused = seen
        .texts
        .iter()
        .filter(|(_, s)| s.contains("PX4 refused to arm (result 2)"))
        .count();
    assert_eq!(refused, 1, "{report}");
    let rearms: Vec<_> = px4
        .arm_requests
        .iter()
        .filter(|(t, arm, _)| *t >= REARM_S && *arm)
        .collect();
    assert!(rearms.len() == 1 && !rearms[0].2, "{report}");
    assert!(!seen.armed_at(REARM_S + 1.5), "{report}");
    // PX4 was never armed again: nothing to disarm either.
    assert!(
        !px4.arm_requests
            .iter()
            .any(|(t, arm, _)| *t >= REARM_S && !arm),
        "{report}"
    );
    assert!(
        status.is_some_and(|x| x.success()),
        "the firmware did not end cleanly: {status:?}\n{report}"
    );
}

/// The firmware's normalisation of PX4's `thrust_body` (from its allocation matrix) and the
/// harness's stand-in's (from its own airframe's rotor wrenches) agree on fully actuated
/// structures of every class (the harness flies only those).
#[test]
fn firmware_and_harness_agree_on_px4s_thrust_scale() {
    use fahex_core::model::{Structure, Vehicle};
    let v = Vehicle::table_3_2();
    for s in [
        Structure::sctr(&v, 0.0, 0.4234).unwrap(),
        Structure::sctr(&v, 0.0, 0.8148).unwrap(),
        Structure::pctr(&v, 0.45, 0.14).unwrap(),
        Structure::okuma(&v).unwrap(),
    ] {
        let fw = fahex_firmware::mav::codec::px4_thrust_scale_n(&s).unwrap();
        let sim = fahex_sim::airframe::Airframe::new(&v, s)
            .unwrap()
            .px4_thrust_scale_n();
        for j in 0..3 {
            assert!((fw[j] - sim[j]).abs() < 1e-9 * fw[j], "{fw:?} vs {sim:?}");
        }
    }
}
