//! `ground mav` against scripted peers over real links: a pseudo-terminal serial pair and
//! loopback UDP, with frames built by an independent encoder where one is installed
//! (pymavlink) and by the firmware's encoder otherwise.

use std::io::{BufRead, BufReader, Write};
use std::net::UdpSocket;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use fahex_firmware::flight::Input;
use fahex_firmware::mav::codec::{Codec, Decoded as Read, LinkRole};
use fahex_firmware::reference::ReferenceRequest;
use fahex_link::frame::{Decoded, Encoder, FrameCheck, FrameParser, RxCounters, SenderFilter};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA, STATUSTEXT_DATA,
};
use serde_json::Value;
use serialport::SerialPort;

const GROUND: &str = env!("CARGO_BIN_EXE_ground");

/// Kills the child when the test ends, however it ends.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Guard {
    fn output(mut self) -> Output {
        let mut out = Vec::new();
        let mut err = Vec::new();
        if let Some(mut s) = self.0.stdout.take() {
            std::io::Read::read_to_end(&mut s, &mut out).unwrap();
        }
        if let Some(mut s) = self.0.stderr.take() {
            std::io::Read::read_to_end(&mut s, &mut err).unwrap();
        }
        let status = self.0.wait().unwrap();
        Output {
            status,
            stdout: out,
            stderr: err,
        }
    }
}

fn spawn(args: &[&str]) -> Guard {
    Guard(
        Command::new(GROUND)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

/// Reads the monitor's standard error up to its "listening" line (the link is open then).
fn wait_listening(g: &mut Guard) -> BufReader<std::process::ChildStderr> {
    let mut r = BufReader::new(g.0.stderr.take().unwrap());
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    assert!(line.starts_with("listening on"), "{line}");
    r
}

fn json(out: &Output) -> Value {
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_HEXAROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn attitude() -> MavMessage {
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        q1: 1.0,
        ..ATTITUDE_QUATERNION_DATA::default()
    })
}

fn free_udp() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    s
}

/// Asserts that a process exited 0, else shows its stderr.
fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every frame that arrives on `sock` until it falls silent (its read timeout).
fn received(sock: &UdpSocket) -> Vec<Decoded> {
    let check = FrameCheck::new(SenderFilter::Any, None, 0);
    let counters = RxCounters::default();
    let mut parser = FrameParser::new();
    let mut frames = Vec::new();
    let mut buf = [0u8; 2048];
    while let Ok((n, _)) = sock.recv_from(&mut buf) {
        parser.push_datagram(&buf[..n], &check, &counters, &mut |d| frames.push(d));
    }
    frames
}

/// A socket to receive on and the `udpout:` endpoint that sends to it.
fn udp_out() -> (UdpSocket, String) {
    let sock = free_udp();
    let port = sock.local_addr().unwrap().port();
    (sock, format!("udpout:127.0.0.1:{port}"))
}

/// What the firmware's own decoder reads from each frame: a reference request, else a panic.
fn references(frames: &[Decoded]) -> Vec<ReferenceRequest> {
    let codec = Codec::from_config(&fahex_firmware::config::FirmwareConfig::default());
    frames
        .iter()
        .map(
            |d| match codec.decode(LinkRole::Gcs, 0.0, &d.header, &d.message) {
                Read::Input(Input::Reference { request, .. }) => request,
                other => panic!("not a reference: {other:?}"),
            },
        )
        .collect()
}

fn sender(report: &Value, sys: u64, comp: u64) -> &Value {
    report["senders"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["system_id"] == sys && s["component_id"] == comp)
        .unwrap_or_else(|| panic!("no sender {sys}:{comp} in {report}"))
}

fn count(s: &Value, name: &str) -> u64 {
    s["messages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
        .map_or(0, |m| m["count"].as_u64().unwrap())
}

#[test]
fn monitor_over_a_serial_pty_counts_every_frame_gap_and_bad_byte() {
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let ep = format!("serial:{path}:921600");
    let mut g = spawn(&["mav", "monitor", &ep, "--duration", "2", "--json"]);
    let _err = wait_listening(&mut g);

    // 30 frames from 1:1 in sequence 0..29; two are never sent (a gap of 2), one is sent
    // with a broken checksum (its sequence number is missing too), and 13 garbage bytes
    // that hold no start marker go between frames.
    let mut enc = Encoder::new(1, 1, None, 0);
    let mut bytes = Vec::new();
    let (mut hb, mut att) = (0u64, 0u64);
    let mut bad_frame_rest = 0usize;
    for i in 0..30 {
        let m = if i % 3 == 0 { heartbeat() } else { attitude() };
        let raw = enc.encode(&m);
        let mut f = raw.raw_bytes().to_vec();
        match i {
            7 | 8 => continue,
            15 => {
                let n = f.len();
                f[n - 1] ^= 0x5a;
                // After the bad checksum the parser resynchronises one byte later: the rest
                // of the frame is garbage, exactly, if it holds no start marker.
                assert!(!f[1..].iter().any(|b| *b == 0xfd || *b == 0xfe));
                bad_frame_rest = n - 1;
            }
            _ => {
                if i % 3 == 0 {
                    hb += 1;
                } else {
                    att += 1;
                }
            }
        }
        bytes.extend_from_slice(&f);
        if i == 20 {
            bytes.extend_from_slice(b"garbage-13-b!");
        }
    }
    for chunk in bytes.chunks(37) {
        master.write_all(chunk).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    master.flush().unwrap();
    let out = g.output();
    assert_success(&out);
    let r = json(&out);
    assert_eq!(r["bytes"], bytes.len() as u64);
    let c = &r["counters"];
    assert_eq!(c["accepted"], 27);
    assert_eq!(c["crc"], 1);
    assert_eq!(c["garbage_bytes"], (13 + bad_frame_rest) as u64);
    assert_eq!(c["truncated"], 0);
    let s = sender(&r, 1, 1);
    assert_eq!(s["frames"], 27);
    assert_eq!(s["lost"], 3);
    assert_eq!(s["duplicates"], 0);
    assert_eq!(count(s, "HEARTBEAT"), hb);
    assert_eq!(count(s, "ATTITUDE_QUATERNION"), att);
    for m in s["messages"].as_array().unwrap() {
        let hz = m["rate_hz"].as_f64().unwrap();
        assert!(hz.is_finite() && hz > 0.0, "{m}");
    }
}

/// A vehicle on UDP that answers the arm command with `result` (or not at all), sending a
/// STATUSTEXT first; returns the commands it received.
fn vehicle(
    sock: UdpSocket,
    result: Option<MavResult>,
    key: Option<[u8; 32]>,
    for_s: f64,
) -> std::thread::JoinHandle<Vec<(Decoded, bool)>> {
    std::thread::spawn(move || {
        let mut enc = Encoder::new(1, 191, key, 0);
        let open = FrameCheck::new(SenderFilter::Any, None, 0);
        let signed = key.map(|k| FrameCheck::new(SenderFilter::Any, Some(k), 0));
        let (mut p1, mut p2) = (FrameParser::new(), FrameParser::new());
        let (c1, c2) = (RxCounters::default(), RxCounters::default());
        let mut got = Vec::new();
        let mut buf = [0u8; 2048];
        let end = Instant::now() + Duration::from_secs_f64(for_s);
        while Instant::now() < end {
            let Ok((n, from)) = sock.recv_from(&mut buf) else {
                continue;
            };
            let mut frames = Vec::new();
            p1.push_datagram(&buf[..n], &open, &c1, &mut |d| frames.push(d));
            let mut verified = false;
            if let Some(check) = &signed {
                p2.push_datagram(&buf[..n], check, &c2, &mut |_| verified = true);
            }
            for d in frames {
                if let (Some(r), MavMessage::COMMAND_LONG(_)) = (result, &d.message) {
                    let text = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                        text: status_bytes("arm refused: no fresh pose").into(),
                        ..STATUSTEXT_DATA::default()
                    });
                    if r != MavResult::MAV_RESULT_ACCEPTED {
                        sock.send_to(enc.encode(&text).raw_bytes(), from).unwrap();
                    }
                    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        result: r,
                        target_system: 255,
                        target_component: 190,
                        ..COMMAND_ACK_DATA::default()
                    });
                    sock.send_to(enc.encode(&ack).raw_bytes(), from).unwrap();
                }
                got.push((d, verified));
            }
        }
        got
    })
}

fn status_bytes(t: &str) -> [u8; 50] {
    let mut b = [0u8; 50];
    b[..t.len()].copy_from_slice(t.as_bytes());
    b
}

fn arm_command(d: &Decoded) -> (u8, u8, f32) {
    match &d.message {
        MavMessage::COMMAND_LONG(c) => {
            assert_eq!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
            (c.target_system, c.target_component, c.param1)
        }
        m => panic!("not a command: {m:?}"),
    }
}

#[test]
fn arm_reports_acceptance_refusal_with_its_reason_and_silence() {
    // Accepted: exit 0, the command was ARM_DISARM(1) for 1:191, from 255:190.
    let (sock, ep) = udp_out();
    let v = vehicle(sock, Some(MavResult::MAV_RESULT_ACCEPTED), None, 2.0);
    let out = spawn(&["mav", "arm", &ep, "--target-component", "191", "--json"]).output();
    let got = v.join().unwrap();
    assert_success(&out);
    let r = json(&out);
    assert_eq!(r["result"], "MAV_RESULT_ACCEPTED");
    assert_eq!(r["from_component"], 191);
    assert_eq!(r["attempts"], 1);
    assert_eq!(got.len(), 1);
    assert_eq!(arm_command(&got[0].0), (1, 191, 1.0));
    assert_eq!(
        (got[0].0.header.system_id, got[0].0.header.component_id),
        (255, 190)
    );

    // Refused: exit 1, and the reason the vehicle gave is reported.
    let (sock, ep) = udp_out();
    let v = vehicle(
        sock,
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        None,
        2.0,
    );
    let out = spawn(&["mav", "arm", &ep, "--disarm", "--json"]).output();
    let got = v.join().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let r = json(&out);
    assert_eq!(r["result"], "MAV_RESULT_TEMPORARILY_REJECTED");
    assert_eq!(r["status_texts"][0], "arm refused: no fresh pose");
    assert_eq!(arm_command(&got[0].0), (1, 0, 0.0));

    // Nobody answers: exit 3 after the timeout, the command was repeated.
    let (sock, ep) = udp_out();
    let v = vehicle(sock, None, None, 1.5);
    let out = spawn(&["mav", "arm", &ep, "--timeout", "1", "--interval", "0.2"]).output();
    let got = v.join().unwrap();
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no COMMAND_ACK"));
    assert!(got.len() >= 2, "{} commands", got.len());
    let r = got.iter().map(|(d, _)| arm_command(d)).collect::<Vec<_>>();
    assert!(r.iter().all(|c| *c == (1, 0, 1.0)));
}

#[test]
fn with_a_signing_key_commands_are_signed_and_unsigned_answers_are_ignored() {
    let dir = std::env::temp_dir().join(format!("fahex-mav-signing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = [7u8; 32];
    let key_file = dir.join("gcs.key");
    std::fs::write(&key_file, key).unwrap();
    let key_arg = key_file.to_str().unwrap();

    // A vehicle with the same key: the command verifies, and its signed ACK is accepted.
    let (sock, ep) = udp_out();
    let v = vehicle(sock, Some(MavResult::MAV_RESULT_ACCEPTED), Some(key), 2.0);
    let out = spawn(&["mav", "arm", &ep, "--signing-key", key_arg, "--json"]).output();
    let got = v.join().unwrap();
    assert_success(&out);
    assert!(got.iter().all(|(_, verified)| *verified));

    // A vehicle without signing answers unsigned: ignored, so no answer counts (exit 3).
    let (sock, ep) = udp_out();
    let v = vehicle(sock, Some(MavResult::MAV_RESULT_ACCEPTED), None, 1.5);
    let out = spawn(&[
        "mav",
        "arm",
        &ep,
        "--signing-key",
        key_arg,
        "--timeout",
        "1",
    ])
    .output();
    let got = v.join().unwrap();
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!got.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn goto_sends_a_reference_the_firmware_reads_back_as_the_world_position() {
    let (sock, ep) = udp_out();
    let out = spawn(&[
        "mav",
        "goto",
        &ep,
        "--target-component",
        "191",
        "--x",
        "1.5",
        "--y",
        "-2",
        "--z",
        "0.8",
        "--yaw",
        "0.5",
        "--repeat",
        "2",
    ])
    .output();
    assert_success(&out);
    let frames = received(&sock);
    assert_eq!(frames.len(), 2);
    // The firmware's own decoder turns it back into the world-frame reference.
    for r in references(&frames) {
        let ReferenceRequest::Position {
            p,
            yaw,
            velocity,
            accel,
        } = r
        else {
            panic!("not a position reference: {r:?}");
        };
        // A position set-point: no feed-forward is meant.
        assert_eq!((velocity, accel), (None, None));
        for (got, want) in p.iter().zip([1.5, -2.0, 0.8]) {
            assert!((got - want).abs() < 1e-6, "{p:?}");
        }
        assert!((yaw.unwrap() - 0.5).abs() < 1e-6);
    }
}

#[test]
fn monitor_decodes_pymavlink_frames_over_udp() {
    let have = Command::new("python3")
        .args(["-c", "import pymavlink"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var_os("FAHEX_REQUIRE_PYMAVLINK").is_none(),
            "pymavlink is required (FAHEX_REQUIRE_PYMAVLINK is set) but not installed"
        );
        eprintln!("skipped: pymavlink not installed (pip install pymavlink)");
        return;
    }
    let port = free_udp().local_addr().unwrap().port();
    let ep = format!("udpin:127.0.0.1:{port}");
    let mut g = spawn(&["mav", "monitor", &ep, "--duration", "2.5", "--json"]);
    let _err = wait_listening(&mut g);
    // pymavlink, an independent implementation: 12 HEARTBEATs and 5 SYS_STATUS from 42:1,
    // with one sequence number skipped, as MAVLink 2.
    let script = format!(
        r#"
import os, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
m = mavutil.mavlink_connection("udpout:127.0.0.1:{port}", source_system=42, source_component=1)
for i in range(12):
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_HEXAROTOR, mavutil.mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
    if i == 5:
        m.mav.seq = (m.mav.seq + 1) % 256
    if i % 2 == 0 and i < 10:
        m.mav.sys_status_send(0, 0, 0, 500, 11000, -1, -1, 0, 0, 0, 0, 0, 0)
    time.sleep(0.02)
"#
    );
    let py = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert_success(&py);
    let out = g.output();
    assert_success(&out);
    let r = json(&out);
    assert_eq!(r["counters"]["accepted"], 17, "{r}");
    assert_eq!(r["counters"]["crc"], 0);
    assert_eq!(r["counters"]["garbage_bytes"], 0);
    let s = sender(&r, 42, 1);
    assert_eq!(count(s, "HEARTBEAT"), 12);
    assert_eq!(count(s, "SYS_STATUS"), 5);
    assert_eq!(s["lost"], 1);
}

/// `ground mav trajectory` streams a trajectory file in real time; what the firmware's own
/// decoder reads back is the trajectory at each message's time (position, velocity and
/// acceleration in the world frame, attitude and body rates), then the last pose at rest.
#[test]
fn trajectory_streams_the_file_with_its_feed_forward() {
    use fahex_core::trajectory::{Trajectory, Waypoint};
    let dir = std::env::temp_dir().join(format!("fahex-mav-traj-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let wps = [
        Waypoint::new(5.0, [0.0, 0.0, 0.8], [0.0, 0.0, 0.0]),
        Waypoint::new(6.0, [0.4, -0.2, 1.0], [0.05, 0.15, 0.3]),
        Waypoint::new(7.0, [0.8, 0.0, 0.8], [0.0, 0.0, 0.6]),
    ];
    let file = dir.join("t.toml");
    std::fs::write(&file, fahex_core::config::trajectory_to_toml(&wps)).unwrap();
    let truth = Trajectory::<4>::new(&wps).unwrap();

    let (sock, ep) = udp_out();
    let out = spawn(&[
        "mav",
        "trajectory",
        &ep,
        file.to_str().unwrap(),
        "--target-component",
        "191",
        "--rate",
        "20",
        "--hold",
        "0.3",
        "--quiet",
        "--json",
    ])
    .output();
    assert_success(&out);
    let j = json(&out);
    assert_eq!(j["waypoints"], 3);
    let sent = j["messages_sent"].as_u64().unwrap();
    // (2 s + 0.3 s) at 20 Hz, two messages each, the first at time zero.
    assert_eq!(sent, 2 * 47, "{j}");

    let frames = received(&sock);
    assert_eq!(frames.len() as u64, sent);
    let close = |a: [f64; 3], b: nalgebra::Vector3<f64>, tol: f64| {
        (0..3).all(|i| (a[i] - b[i]).abs() < tol)
    };
    let (mut positions, mut attitudes) = (0, 0);
    for (d, r) in frames.iter().zip(references(&frames)) {
        let ms = match &d.message {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => m.time_boot_ms,
            MavMessage::SET_ATTITUDE_TARGET(m) => m.time_boot_ms,
            other => panic!("unexpected {other:?}"),
        };
        let s = truth.sample(5.0 + f64::from(ms) * 1e-3);
        match r {
            ReferenceRequest::Position {
                p,
                yaw,
                velocity,
                accel,
            } => {
                positions += 1;
                // The sample was taken within a millisecond of the stamp (the stamp truncates).
                assert!(
                    close(p, s.pose.pos, 1e-3),
                    "{ms} ms: {p:?} vs {}",
                    s.pose.pos
                );
                assert!(close(velocity.unwrap(), s.velocity_m_s, 5e-3), "{ms} ms");
                assert!(close(accel.unwrap(), s.accel_m_s2, 2e-2), "{ms} ms");
                let want_yaw = s.pose.rot[(1, 0)].atan2(s.pose.rot[(0, 0)]);
                assert!((yaw.unwrap() - want_yaw).abs() < 2e-3, "{ms} ms");
            }
            ReferenceRequest::Attitude { q, omega } => {
                attitudes += 1;
                let got = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    q[0], q[1], q[2], q[3],
                ));
                let want = nalgebra::UnitQuaternion::from_matrix(&s.pose.rot);
                assert!(got.angle_to(&want) < 2e-3, "{ms} ms");
                assert!(close(omega.unwrap(), s.omega_rad_s, 5e-3), "{ms} ms");
            }
        }
    }
    assert_eq!((positions, attitudes), (47, 47));

    // A bad file is an input error naming the waypoint and field; a dry run opens no link.
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "[[trajectory]]\nt_s = 1\nposition_m = [0, 0, 1]\n[[trajectory]]\nt_s = 0.5\nposition_m = [0, 0, 1]\n",
    )
    .unwrap();
    let out = spawn(&["mav", "trajectory", &ep, bad.to_str().unwrap()]).output();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("trajectory[1].t_s"), "{err}");
    let out = spawn(&[
        "mav",
        "trajectory",
        "udpout:127.0.0.1:1",
        file.to_str().unwrap(),
        "--dry-run",
    ])
    .output();
    assert!(out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stdout).starts_with("would stream 3 waypoints over 2.00 s"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
