//! The firmware on a bench: the real binary on one end of a pseudo-terminal pair opened by the
//! test, at 921600 baud, and on the other end a scripted Pixhawk written here (MAVLink framing
//! from the mavlink crate, decoding by the harness's counting decoder), with motion capture
//! and an arm command from a ground-station socket over loopback UDP. No simulation: the pose
//! stays put, and what is checked is the link itself.

mod common;

use std::time::Duration;

use common::bench::{arm_command, mavlink_ids, px4_heartbeat, Bench};
use common::{binaries, exclusive, test_dir};
use fahex_e2e::bench::{level_attitude, level_mocap};
use fahex_firmware::config::FirmwareConfig;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavMessage, MavResult, MavType, COMMAND_ACK_DATA,
};
use mavlink::MavHeader;

/// A frame the scripted Pixhawk received, stamped with the test's clock.
struct Received {
    t_s: f64,
    header: MavHeader,
    msg: MavMessage,
}

#[test]
fn the_firmware_on_a_serial_bench_keeps_its_rates_crcs_and_sequence_numbers() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("bench");
    let cfg = FirmwareConfig::default();
    let (sys, comp, ll_comp) = mavlink_ids(&cfg);
    let heartbeat_hz = cfg.mavlink.heartbeat_hz;
    let setpoint_hz = 1.0 / cfg.controller.period_s;

    const RUN_S: f64 = 12.0;
    const ARM_AT_S: f64 = 2.0;
    let mut b = Bench::start(&bins.firmware, &dir, RUN_S + 1.0, &[], (sys, ll_comp));
    let mut got: Vec<Received> = Vec::new();
    let mut acks_to_operator = Vec::new();
    let mut armed = false;
    let mut armed_at: Option<f64> = None;
    let (mut next_att, mut next_hb, mut next_mocap) = (0.0, 0.0, 0.0);
    let mut arm_sent = false;
    while b.now() < RUN_S {
        let t = b.now();
        // The firmware's frames on the serial line.
        b.read_serial();
        while let Some((header, msg)) = b.dec.next_message() {
            if let MavMessage::COMMAND_LONG(c) = &msg {
                if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                    && c.target_system == sys
                    && c.target_component == ll_comp
                {
                    armed = c.param1 == 1.0;
                    if armed && armed_at.is_none() {
                        armed_at = Some(t);
                    }
                    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        result: MavResult::MAV_RESULT_ACCEPTED,
                        target_system: sys,
                        target_component: comp,
                        ..COMMAND_ACK_DATA::default()
                    });
                    b.send_serial(&ack);
                    // A Pixhawk announces the new state at once.
                    next_hb = t;
                }
            }
            got.push(Received {
                t_s: t,
                header,
                msg,
            });
        }
        // The Pixhawk: heartbeat at 1 Hz, attitude at 125 Hz (level, at rest).
        if t >= next_hb {
            next_hb = t + 1.0;
            b.send_serial(&px4_heartbeat(armed, 0));
        }
        if t >= next_att {
            next_att += 0.008;
            b.send_serial(&level_attitude(t));
        }
        // Motion capture at 100 Hz: hovering at the firmware's reference, 0.8 m up (NED z).
        if t >= next_mocap {
            next_mocap += 0.01;
            b.send_mocap(&level_mocap(t, [0.0, 0.0, -0.8]));
        }
        // The operator arms the vehicle (the firmware answers the ground station it heard).
        if t >= ARM_AT_S && !arm_sent {
            arm_sent = true;
            b.send_gcs(&arm_command(sys, comp)).unwrap();
        }
        b.read_gcs();
        while let Some((_, m)) = b.gcs_dec.next_message() {
            if let MavMessage::COMMAND_ACK(a) = m {
                acks_to_operator.push(a);
            }
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let (status, stderr) = b.finish();
    let s = b.dec.stats;
    let report = format!(
        "firmware stderr:\n{stderr}\nserial link as received: {s:?}\n{} frames, armed at {armed_at:?}, write failures {}",
        got.len(),
        b.write_failures
    );
    eprintln!("{report}");

    // The link: every byte is part of a good frame, sequence numbers run on without a gap.
    assert!(got.len() > 100, "{report}");
    assert_eq!(s.garbage_bytes, 0, "{report}");
    assert_eq!(
        s.crc_errors + s.unknown_messages + s.parse_errors,
        0,
        "{report}"
    );
    assert_eq!(
        s.bytes_in,
        b.dec.frame_bytes() + b.dec.buffered() as u64,
        "{report}"
    );
    for w in got.windows(2) {
        let (a, b) = (&w[0].header, &w[1].header);
        assert_eq!(
            b.sequence,
            a.sequence.wrapping_add(1),
            "sequence gap at {:.3} s\n{report}",
            w[1].t_s
        );
    }
    assert!(
        got.iter()
            .all(|r| r.header.system_id == u32::from(sys) && r.header.component_id == comp),
        "{report}"
    );

    // Heartbeats at the documented rate (mavlink.heartbeat_hz) from start-up to the end.
    let hb: Vec<f64> = got
        .iter()
        .filter(|r| matches!(r.msg, MavMessage::HEARTBEAT(_)))
        .map(|r| r.t_s)
        .collect();
    assert!(hb.len() >= 10, "{report}");
    let hb_rate = (hb.len() - 1) as f64 / (hb[hb.len() - 1] - hb[0]);
    assert!(
        (hb_rate - heartbeat_hz).abs() <= 0.1 * heartbeat_hz,
        "heartbeat at {hb_rate:.3} Hz, documented {heartbeat_hz} Hz\n{report}"
    );
    for r in &got {
        if let MavMessage::HEARTBEAT(h) = &r.msg {
            assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER, "{report}");
        }
    }

    // Arming: the ground station's command reached the firmware, which armed the low level
    // and answered the operator.
    let armed_at = armed_at.unwrap_or_else(|| panic!("the low level was never armed\n{report}"));
    assert!(
        armed_at > ARM_AT_S && armed_at < ARM_AT_S + 0.5,
        "armed at {armed_at:.3} s\n{report}"
    );
    assert!(
        acks_to_operator
            .iter()
            .any(|a| a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                && a.result == MavResult::MAV_RESULT_ACCEPTED),
        "no accepted COMMAND_ACK for the operator: {acks_to_operator:?}\n{report}"
    );

    // Setpoints only once armed, at the control rate, every value finite and in range.
    let sp: Vec<(f64, &mavlink::dialects::common::SET_ATTITUDE_TARGET_DATA)> = got
        .iter()
        .filter_map(|r| match &r.msg {
            MavMessage::SET_ATTITUDE_TARGET(d) => Some((r.t_s, d)),
            _ => None,
        })
        .collect();
    assert!(sp.len() > 100, "{} setpoints\n{report}", sp.len());
    assert!(
        sp[0].0 >= armed_at - 0.05,
        "setpoint before arming\n{report}"
    );
    assert!(
        sp[0].0 < armed_at + 0.2,
        "first setpoint at {:.3} s\n{report}",
        sp[0].0
    );
    let span = sp[sp.len() - 1].0 - sp[0].0;
    let sp_rate = (sp.len() - 1) as f64 / span;
    assert!(
        (sp_rate - setpoint_hz).abs() <= 0.1 * setpoint_hz,
        "setpoints at {sp_rate:.3} Hz over {span:.2} s, expected {setpoint_hz} Hz\n{report}"
    );
    let armed_span = RUN_S - armed_at;
    assert!(
        sp.len() as f64 >= 0.9 * setpoint_hz * (armed_span - 0.5),
        "{} setpoints in {armed_span:.2} s armed\n{report}",
        sp.len()
    );
    for (t, d) in &sp {
        assert_eq!((d.target_system, d.target_component), (sys, ll_comp));
        assert!(d
            .type_mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET));
        let rates = [d.body_roll_rate, d.body_pitch_rate, d.body_yaw_rate];
        for x in d.q.iter().chain(d.thrust_body.iter()).chain(rates.iter()) {
            assert!(x.is_finite(), "non-finite setpoint at {t:.3} s: {d:?}");
        }
        assert!(d.thrust_body.iter().all(|x| x.abs() <= 1.0), "{d:?}");
        // Hovering at rest: the thrust is up (negative FRD z), no large rates.
        assert!(d.thrust_body[2] < 0.0, "{d:?}");
    }
    let mut worst_gap = 0.0f64;
    for w in sp.windows(2) {
        worst_gap = worst_gap.max(w[1].0 - w[0].0);
    }
    eprintln!(
        "heartbeat {hb_rate:.3} Hz, setpoints {sp_rate:.3} Hz ({} in {span:.2} s, worst gap {worst_gap:.3} s), {} frames, {} bytes, 0 bad",
        sp.len(),
        got.len(),
        s.bytes_in
    );
    assert!(
        status.is_some_and(|x| x.success()),
        "the firmware did not end cleanly: {status:?}\n{report}"
    );
}
