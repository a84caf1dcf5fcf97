//! The real-time shell over real links: UDP sockets on 127.0.0.1 and a pseudo-terminal pair.
//! The test plays the low-level controller, the mocap bridge and a ground station with raw
//! MAVLink frames, including spoofed, unsigned and corrupt ones.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::peers::{decode_all, ll_heartbeat, send_ll_status};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::AnalyticController;
use fahex_firmware::mav::frame::{Encoder, FrameCheck, FrameParser, RxCounters, SenderFilter};
use fahex_firmware::shell::{run, RunOptions, RunReport};
use mavlink::dialects::common::{
    MavCmd, MavMessage, MavResult, MavType, ATT_POS_MOCAP_DATA, COMMAND_LONG_DATA,
};
use serialport::SerialPort;

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn mocap_msg(z_ned: f32) -> MavMessage {
    MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        q: [1.0, 0.0, 0.0, 0.0],
        z: z_ned,
        ..ATT_POS_MOCAP_DATA::default()
    })
}

fn arm_cmd() -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 191,
        ..COMMAND_LONG_DATA::default()
    })
}

fn start(cfg: FirmwareConfig, opts: RunOptions) -> std::thread::JoinHandle<RunReport> {
    std::thread::spawn(move || {
        let c = AnalyticController::from_config(&cfg, cfg.controller.period_s).unwrap();
        run(&cfg, c, &opts, Arc::new(AtomicBool::new(false))).expect("run")
    })
}

#[test]
fn udp_links_security_and_arming() {
    let dir = std::env::temp_dir().join(format!("fahex-links-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = [0x5Au8; 32];
    let key_file = dir.join("gcs.key");
    std::fs::write(
        &key_file,
        key.iter().map(|b| format!("{b:02x}")).collect::<String>(),
    )
    .unwrap();

    // The test's sockets.
    let ll = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mocap_good = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mocap_spoof = UdpSocket::bind("127.0.0.1:0").unwrap();
    for s in [&ll, &gcs] {
        s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    }
    let mocap_port = free_udp_port();
    let mocap_addr: SocketAddr = format!("127.0.0.1:{mocap_port}").parse().unwrap();

    let mut cfg = FirmwareConfig::default();
    cfg.security.mocap_source = Some(mocap_good.local_addr().unwrap().to_string());
    cfg.security.signing_key_file = Some(key_file);
    cfg.security.gcs_system_ids = vec![255];
    let opts = RunOptions {
        autopilot: format!("udpout:{}", ll.local_addr().unwrap()),
        mocap: format!("udpin:{mocap_addr}"),
        gcs: vec![format!("udpout:{}", gcs.local_addr().unwrap())],
        log: Some(dir.join("flight.log")),
        duration_s: Some(4.0),
        config_hash: 7,
        params: None,
    };
    let handle = start(cfg, opts);
    let t0 = Instant::now();

    // The low-level controller: heartbeats and rates at 50 Hz; it arms on command.
    let armed = Arc::new(AtomicBool::new(false));
    let ll_seen = Arc::new(Mutex::new(Vec::<MavMessage>::new()));
    let ll_thread = {
        let armed = armed.clone();
        let seen = ll_seen.clone();
        let ll = ll.try_clone().unwrap();
        std::thread::spawn(move || {
            let mut enc = Encoder::new(1, 1, None, 0);
            let mut parser = FrameParser::new();
            let check = FrameCheck::new(SenderFilter::Any, None, 0);
            let mut buf = [0u8; 2048];
            let mut fw: Option<SocketAddr> = None;
            let mut next = Instant::now();
            while t0.elapsed() < Duration::from_millis(4300) {
                if let Ok((n, from)) = ll.recv_from(&mut buf) {
                    fw = Some(from);
                    for d in decode_all(&buf[..n], &mut parser, &check) {
                        if let MavMessage::COMMAND_LONG(c) = &d.message {
                            if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                                armed.store(c.param1 == 1.0, Ordering::Relaxed);
                            }
                        }
                        seen.lock().unwrap().push(d.message);
                    }
                }
                if let (Some(fw), true) = (fw, Instant::now() >= next) {
                    next += Duration::from_millis(20);
                    send_ll_status(&ll, &mut enc, fw, armed.load(Ordering::Relaxed));
                }
            }
        })
    };
    // The low-level only hears from the firmware after its first heartbeat; the firmware's
    // udpout sends heartbeats at 2 Hz from the start.

    // Mocap at 100 Hz from the allowed source (hovering at 0.8 m), plus spoofed and garbage
    // datagrams from another port.
    let mocap_thread = std::thread::spawn(move || {
        let mut enc = Encoder::new(1, 197, None, 0);
        let mut k = 0u32;
        while t0.elapsed() < Duration::from_millis(4100) {
            let f = enc.encode(&mocap_msg(-0.8));
            let _ = mocap_good.send_to(f.raw_bytes(), mocap_addr);
            if k % 10 == 0 {
                let s = enc.encode(&mocap_msg(-5.0));
                let _ = mocap_spoof.send_to(s.raw_bytes(), mocap_addr);
                let _ = mocap_good.send_to(&[0x13, 0x37, 0xFD, 0x09], mocap_addr);
            }
            k += 1;
            std::thread::sleep(Duration::from_millis(10));
        }
    });

    // The ground station: wait for the firmware's heartbeat, then send an unsigned arm, an
    // arm from a foreign system id, and finally a properly signed arm.
    let mut signed = Encoder::new(255, 190, Some(key), 1);
    let mut foreign = Encoder::new(42, 190, Some(key), 1);
    let mut unsigned = Encoder::new(255, 190, None, 0);
    let mut parser = FrameParser::new();
    let gcs_check = FrameCheck::new(SenderFilter::Any, Some(key), 0);
    let mut buf = [0u8; 4096];
    let mut fw_addr = None;
    let mut got: Vec<MavMessage> = Vec::new();
    let mut sent_arm = false;
    while t0.elapsed() < Duration::from_millis(4300) {
        if let Ok((n, from)) = gcs.recv_from(&mut buf) {
            fw_addr = Some(from);
            for d in decode_all(&buf[..n], &mut parser, &gcs_check) {
                assert!(d.signed, "telemetry to the ground station is signed");
                got.push(d.message);
            }
        }
        if let (Some(fw), false) = (fw_addr, sent_arm) {
            if t0.elapsed() > Duration::from_millis(1500) {
                gcs.send_to(unsigned.encode(&arm_cmd()).raw_bytes(), fw)
                    .unwrap();
                gcs.send_to(foreign.encode(&arm_cmd()).raw_bytes(), fw)
                    .unwrap();
                std::thread::sleep(Duration::from_millis(100));
                gcs.send_to(signed.encode(&arm_cmd()).raw_bytes(), fw)
                    .unwrap();
                sent_arm = true;
            }
        }
    }
    let report = handle.join().unwrap();
    ll_thread.join().unwrap();
    mocap_thread.join().unwrap();

    // Exactly one arm command was accepted and acknowledged.
    let acks: Vec<_> = got
        .iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some(a),
            _ => None,
        })
        .collect();
    assert_eq!(acks.len(), 1, "{acks:?}");
    assert_eq!(acks[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(acks[0].target_system, 255);
    // On the ground-station link the firmware is the vehicle: a hexarotor.
    assert!(got.iter().any(
        |m| matches!(m, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_HEXAROTOR)
    ));
    assert!(got
        .iter()
        .any(|m| matches!(m, MavMessage::LOCAL_POSITION_NED(p) if (p.z + 0.8).abs() < 1e-3)));
    assert!(got.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").starts_with("armed"))));
    assert!(got
        .iter()
        .any(|m| matches!(m, MavMessage::NAMED_VALUE_FLOAT(_))));

    // The low-level got heartbeats, the arm command and finite setpoints.
    let seen = ll_seen.lock().unwrap();
    let hb = seen
        .iter()
        .filter(|m| matches!(m, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER))
        .count();
    assert!(hb >= 4, "{hb} heartbeats in 4 s");
    assert!(seen
        .iter()
        .any(|m| matches!(m, MavMessage::COMMAND_LONG(c) if c.param1 == 1.0)));
    let sps: Vec<_> = seen
        .iter()
        .filter_map(|m| match m {
            MavMessage::SET_ATTITUDE_TARGET(s) => Some(s),
            _ => None,
        })
        .collect();
    assert!(!sps.is_empty());
    for s in &sps {
        assert!(s
            .thrust_body
            .iter()
            .all(|x| x.is_finite() && x.abs() <= 1.0));
        // Hover: thrust_body z (FRD, down) = −m g / (6 f_max).
        assert!((s.thrust_body[2] + 0.63 * 9.8 / 18.0).abs() < 0.05, "{s:?}");
    }

    // Rejections were counted.
    let st = &report.status;
    assert!(st.mocap.wrong_source > 0, "{st:?}");
    assert!(
        st.mocap.garbage_bytes > 0 || st.mocap.truncated > 0,
        "{st:?}"
    );
    assert_eq!(st.gcs.unsigned, 1, "{st:?}");
    assert_eq!(st.gcs.wrong_sender, 1, "{st:?}");
    assert!(st.autopilot.accepted > 0);

    // The log reads back.
    let f = std::fs::File::open(dir.join("flight.log")).unwrap();
    let mut rd = fahex_firmware::flightlog::LogReader::new(f).unwrap();
    assert_eq!(rd.header().config_hash, 7);
    let recs: Vec<_> = (&mut rd).map(|r| r.unwrap()).collect();
    assert!(recs
        .iter()
        .any(|r| matches!(r, fahex_firmware::flightlog::Record::Period(_))));
    assert_eq!(rd.corrupt, 0);
}

#[test]
fn serial_link_over_a_pty_with_garbage_and_a_silent_reader() {
    let (mut master, slave) = serialport::TTYPort::pair().expect("pty pair");
    let path = slave.name().expect("pty name");
    master.set_timeout(Duration::from_millis(20)).unwrap();
    let mut cfg = FirmwareConfig::default();
    cfg.links.gcs.clear();
    let mocap_port = free_udp_port();
    let opts = RunOptions {
        autopilot: format!("serial:{path}:921600"),
        mocap: format!("udpin:127.0.0.1:{mocap_port}"),
        // Nobody listens there: sends fail or vanish, the loop must not care.
        gcs: vec![format!("udpout:127.0.0.1:{}", free_udp_port())],
        log: None,
        duration_s: Some(2.0),
        config_hash: 0,
        params: None,
    };
    let handle = start(cfg, opts);
    let t0 = Instant::now();
    let mut enc = Encoder::new(1, 1, None, 0);
    let mut parser = FrameParser::new();
    let check = FrameCheck::new(SenderFilter::Any, None, 0);
    let counters = RxCounters::default();
    let mut heartbeats = 0;
    let mut buf = [0u8; 1024];
    use std::io::{Read, Write};
    // Phase 1 (1 s): talk and listen. Phase 2: keep writing, stop reading.
    while t0.elapsed() < Duration::from_millis(1000) {
        let hb = enc.encode(&ll_heartbeat(false));
        let mut bytes = vec![0xFD, 0x55, 0x00];
        bytes.extend_from_slice(hb.raw_bytes());
        let mut corrupt = enc.encode(&ll_heartbeat(false)).raw_bytes().to_vec();
        let n = corrupt.len();
        corrupt[n - 2] ^= 0x5A;
        bytes.extend_from_slice(&corrupt);
        bytes.extend_from_slice(&hb.raw_bytes()[..5]); // truncated: swallowed by the next
        master.write_all(&bytes).unwrap();
        if let Ok(n) = master.read(&mut buf) {
            parser.push_stream(&buf[..n], &check, &counters, &mut |d| {
                if matches!(d.message, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER) {
                    heartbeats += 1;
                }
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    while t0.elapsed() < Duration::from_millis(2100) {
        let _ = master.write_all(enc.encode(&ll_heartbeat(false)).raw_bytes());
        std::thread::sleep(Duration::from_millis(50));
    }
    let report = handle.join().unwrap();
    assert!(heartbeats >= 2, "{heartbeats} heartbeats over the pty");
    let st = &report.status.autopilot;
    assert!(st.accepted >= 10, "{st:?}");
    assert!(st.crc >= 1 && st.garbage_bytes >= 3, "{st:?}");
    // The control loop kept its schedule (generous: a tenth of the nominal 200 steps).
    assert!(report.timing.steps >= 20, "{}", report.timing.steps);
    drop(slave);
}
