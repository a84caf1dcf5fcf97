//! The harness over real links: a real pseudo-terminal pair and real UDP sockets on 127.0.0.1
//! (ephemeral ports), real MAVLink framing and CRCs. Timing bounds are generous or use the
//! simulation's own timestamps, so a slow machine does not fail them.

use std::io::{BufRead, BufReader, Lines, Read, Write};
use std::net::UdpSocket;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use fahex_sim::link::{Endpoint, Opened};
use fahex_sim::mavio::{Decoder, Encoder, Msg};
use fahex_sim::mocap::Window;
use fahex_sim::runner::{run, Notice, RunOptions};
use fahex_sim::scenario::Scenario;
use fahex_sim::standin::{arm, heartbeat, setpoint};
use mavlink::dialects::common::{MavModeFlag, MavResult, COMMAND_ACK_DATA};
use nalgebra::Vector3;

fn read_until(
    port: &mut dyn Read,
    dec: &mut Decoder,
    seen: &mut Vec<Msg>,
    deadline: Duration,
    mut done: impl FnMut(&Msg) -> bool,
) -> bool {
    let end = Instant::now() + deadline;
    let mut buf = [0u8; 4096];
    while Instant::now() < end {
        if let Ok(n) = port.read(&mut buf) {
            dec.push(&buf[..n]);
        }
        while let Some((_, m)) = dec.next_message() {
            let hit = done(&m);
            seen.push(m);
            if hit {
                return true;
            }
        }
    }
    false
}

/// Links of a run whose peer talks to the low-level controller over UDP (bound to an ephemeral
/// port, told in the `bound` line) and discards the mocap stream.
const UDP_AUTOPILOT: &[&str] = &[
    "--autopilot",
    "udpin:127.0.0.1:0",
    "--mocap",
    "udpout:127.0.0.1:9",
];

/// The `sim-harness run … --json` binary, started and read up to its `started` line.
struct Harness {
    child: Child,
    lines: Lines<BufReader<ChildStdout>>,
    /// The JSON lines before `started` (one per opened link).
    opened: Vec<serde_json::Value>,
}

impl Harness {
    fn start(args: &[&str], piped_stdin: bool) -> Self {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_sim-harness"));
        cmd.arg("run")
            .args(args)
            .arg("--json")
            .stdout(Stdio::piped());
        if piped_stdin {
            cmd.stdin(Stdio::piped());
        }
        let mut child = cmd.spawn().unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let mut opened = Vec::new();
        for line in lines.by_ref() {
            let v: serde_json::Value = serde_json::from_str(&line.unwrap()).unwrap();
            if v["event"] == "started" {
                break;
            }
            opened.push(v);
        }
        Self {
            child,
            lines,
            opened,
        }
    }

    /// The `key` of the opened-link line with `event` for `link`.
    fn opened(&self, event: &str, link: &str, key: &str) -> String {
        let v = self
            .opened
            .iter()
            .find(|v| v["event"] == event && v["link"] == link)
            .unwrap_or_else(|| panic!("no {event} line for {link}: {:?}", self.opened));
        v[key].as_str().unwrap().to_string()
    }

    /// Reads to the end of the output; the summary object, if one came.
    fn summary(&mut self) -> Option<serde_json::Value> {
        let mut summary = None;
        for line in self.lines.by_ref() {
            let v: serde_json::Value = serde_json::from_str(&line.unwrap()).unwrap();
            if v["event"] == "summary" {
                summary = Some(v["summary"].clone());
            }
        }
        summary
    }
}

#[test]
fn pty_peer_arms_reads_telemetry_survives_garbage_and_sees_the_failsafe() {
    let dir = std::env::temp_dir().join(format!("fahex-sim-pty-{}", std::process::id()));
    let mocap_sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mocap = format!("udpout:{}", mocap_sink.local_addr().unwrap());
    let out = dir.to_str().unwrap();
    let mut harness = Harness::start(
        &[
            "--autopilot",
            "pty",
            "--mocap",
            &mocap,
            "--duration",
            "6",
            "--out",
            out,
        ],
        false,
    );
    let path = harness.opened("pty", "autopilot", "path");
    let mut port = serialport::new(&path, 921_600)
        .timeout(Duration::from_millis(5))
        .open_native()
        .unwrap();
    let mut enc = Encoder::new(1, 191);
    let mut dec = Decoder::new();
    let mut seen = Vec::new();

    // Garbage, a frame with a broken CRC, then a valid heartbeat and arm command.
    let mut bytes: Vec<u8> = (0..200u32).map(|i| (i * 37 + 11) as u8).collect();
    let mut bad = Vec::new();
    enc.encode(&arm(true), &mut bad);
    let n = bad.len();
    bad[n - 2] ^= 0x5A;
    bytes.extend_from_slice(&bad);
    enc.encode(&heartbeat(), &mut bytes);
    enc.encode(&arm(true), &mut bytes);
    port.write_all(&bytes).unwrap();
    let acked = read_until(
        &mut port,
        &mut dec,
        &mut seen,
        Duration::from_secs(3),
        |m| {
            matches!(
                m,
                Msg::COMMAND_ACK(COMMAND_ACK_DATA {
                    result: MavResult::MAV_RESULT_ACCEPTED,
                    ..
                })
            )
        },
    );
    assert!(acked, "no COMMAND_ACK");
    let armed = read_until(
        &mut port,
        &mut dec,
        &mut seen,
        Duration::from_secs(2),
        |m| matches!(m, Msg::HEARTBEAT(h) if h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)),
    );
    assert!(armed, "no armed heartbeat");

    // Stream setpoints for 1 s (hover force: it stays on the floor), then fall silent.
    let f_max = 3.0;
    let hover = Vector3::new(0.0, 0.0, 0.63 * 9.8);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(1) {
        let mut b = Vec::new();
        enc.encode(&heartbeat(), &mut b);
        enc.encode(&setpoint(hover, Vector3::zeros(), f_max), &mut b);
        port.write_all(&b).unwrap();
        read_until(
            &mut port,
            &mut dec,
            &mut seen,
            Duration::from_millis(50),
            |_| false,
        );
    }
    let failsafe = read_until(
        &mut port,
        &mut dec,
        &mut seen,
        Duration::from_secs(2),
        |m| matches!(m, Msg::STATUSTEXT(t) if t.text.to_str().unwrap_or("").contains("failsafe")),
    );
    assert!(failsafe, "no failsafe STATUSTEXT");

    // Telemetry rate, counted on the simulation's own timestamps: one full second.
    let stamps: Vec<u32> = seen
        .iter()
        .filter_map(|m| match m {
            Msg::ATTITUDE_QUATERNION(a) => Some(a.time_boot_ms),
            _ => None,
        })
        .collect();
    let first = stamps[0];
    let in_one_second = stamps
        .iter()
        .filter(|t| **t >= first && **t < first + 1000)
        .count();
    assert!(
        in_one_second >= 100,
        "{in_one_second} ATTITUDE_QUATERNION in 1 s"
    );
    let imu = seen
        .iter()
        .filter(|m| matches!(m, Msg::HIGHRES_IMU(_)))
        .count();
    assert!(imu as f64 >= 0.9 * stamps.len() as f64);

    // The run ends by itself; its summary counts what it dropped.
    let summary = harness.summary();
    assert!(harness.child.wait().unwrap().success());
    let s = summary.expect("summary line");
    let ap = &s["links"]["autopilot"];
    assert!(ap["crc_errors"].as_u64().unwrap() >= 1, "{ap}");
    assert!(ap["garbage_bytes"].as_u64().unwrap() >= 200, "{ap}");
    assert_eq!(s["failsafe_events"], 1);
    assert!(s["setpoints_accepted"].as_u64().unwrap() >= 10);
    // Without take-off the vehicle never left the floor.
    assert_eq!(s["final_position_m"][2], 0.0);
    for f in [
        "state.csv",
        "events.jsonl",
        "summary.json",
        "pose.png",
        "twist.png",
        "thrusts.png",
        "commands.png",
    ] {
        assert!(dir.join(f).metadata().unwrap().len() > 0, "{f}");
    }
    let csv = std::fs::read_to_string(dir.join("state.csv")).unwrap();
    assert!(csv.lines().count() > 500);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn udp_links_carry_mocap_with_the_scenario_latency_and_dropouts_and_the_operator_arms() {
    // Telemetry and mocap go to the same socket, so their datagrams arrive in send order and
    // the telemetry timestamps date each mocap arrival on the simulation clock.
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    sink.set_nonblocking(true).unwrap();
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_nonblocking(true).unwrap();
    let mut scenario = Scenario {
        duration_s: 60.0,
        ..Scenario::default()
    };
    scenario.mocap.latency_s = 0.15;
    scenario.mocap.dropouts = vec![Window {
        start_s: 1.0,
        end_s: 1.2,
    }];
    scenario.operator.arm_at_s = Some(0.5);
    let stop = Arc::new(AtomicBool::new(false));
    let opts = RunOptions {
        autopilot: Endpoint::UdpOut(sink.local_addr().unwrap().to_string()),
        px4_sitl: false,
        mocap: Endpoint::UdpOut(sink.local_addr().unwrap().to_string()),
        gcs: Some(Endpoint::UdpOut(gcs.local_addr().unwrap().to_string())),
        duration_s: None,
        as_fast_as_possible: false,
        out_dir: None,
        plots: false,
        stop: Some(stop.clone()),
    };
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::spawn(move || {
        let mut notify = |n: &Notice| {
            let _ = tx.send(n.clone());
        };
        run(scenario, &opts, &mut notify).unwrap()
    });
    let bound: Vec<Notice> = rx.iter().take(4).collect();
    assert!(bound.iter().any(|n| matches!(
        n,
        Notice::Opened {
            link: "gcs",
            opened: Some(Opened::Bound(_)),
            ..
        }
    )));

    let mut dec = Decoder::new();
    let mut gdec = Decoder::new();
    let mut genc = Encoder::new(1, 191);
    let mut latest_imu_us = 0u64;
    let mut mocap = Vec::new();
    let mut arms = 0;
    let mut z_ref = None;
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    while latest_imu_us < 2_500_000 && t0.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(1));
        while let Ok(n) = sink.recv(&mut buf) {
            dec.push(&buf[..n]);
            while let Some((_, m)) = dec.next_message() {
                match m {
                    Msg::HIGHRES_IMU(i) => latest_imu_us = i.time_usec,
                    Msg::ATT_POS_MOCAP(p) => mocap.push((latest_imu_us, p.time_usec)),
                    _ => {}
                }
            }
        }
        while let Ok((n, from)) = gcs.recv_from(&mut buf) {
            gdec.push(&buf[..n]);
            while let Some((_, m)) = gdec.next_message() {
                match m {
                    Msg::COMMAND_LONG(c) if c.param1 == 1.0 => {
                        arms += 1;
                        // Acknowledge as the companion would.
                        let mut out = Vec::new();
                        genc.encode(
                            &Msg::COMMAND_ACK(COMMAND_ACK_DATA {
                                command: c.command,
                                result: MavResult::MAV_RESULT_ACCEPTED,
                                ..COMMAND_ACK_DATA::default()
                            }),
                            &mut out,
                        );
                        gcs.send_to(&out, from).unwrap();
                    }
                    Msg::SET_POSITION_TARGET_LOCAL_NED(p) => z_ref = Some(p.z),
                    _ => {}
                }
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    let summary = handle.join().unwrap();

    assert!(mocap.len() > 150, "{} mocap messages", mocap.len());
    // Each mocap datagram is dated by the newest telemetry (every 5 ms) sent before it. A
    // sample is never early; it can look late by the simulated time one loop of the run
    // covered (1 ms normally, more when a slow machine makes it catch up).
    let mut lat: Vec<i64> = mocap
        .iter()
        .map(|(imu, cap)| *imu as i64 - *cap as i64)
        .collect();
    lat.sort_unstable();
    assert!(lat[0] >= 145_000, "early sample: {} µs", lat[0]);
    assert!(*lat.last().unwrap() < 250_000, "{:?}", lat.last());
    let median = lat[lat.len() / 2];
    assert!(
        (145_000..=160_000).contains(&median),
        "median latency {median} µs"
    );
    assert!(mocap
        .iter()
        .all(|(_, c)| !(1_000_000..1_200_000).contains(c)));
    assert!(mocap.iter().any(|(_, c)| (990_000..1_000_000).contains(c)));
    assert!(mocap
        .iter()
        .any(|(_, c)| (1_200_000..1_210_000).contains(c)));
    assert_eq!(summary.mocap_dropouts, 20);
    assert_eq!(z_ref, Some(-0.8));
    // Acknowledged at once: no retry was needed.
    assert_eq!(arms, 1);
    assert!(
        summary
            .events
            .iter()
            .any(|e| e.detail["event"] == "command_ack"
                && e.detail["result"] == "MAV_RESULT_ACCEPTED")
    );
    assert!(summary.links["gcs"].frames_in >= 1);
}

#[test]
fn a_pymavlink_peer_can_arm_it_and_read_its_telemetry() {
    let have = Command::new("python3")
        .args(["-c", "import pymavlink"])
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var("FAHEX_REQUIRE_PYMAVLINK").is_err(),
            "pymavlink is required (FAHEX_REQUIRE_PYMAVLINK is set) but not installed"
        );
        eprintln!("skipped: pymavlink not installed (pip install pymavlink)");
        return;
    }
    let mut harness = Harness::start(&[UDP_AUTOPILOT, &["--duration", "8"]].concat(), false);
    let addr = harness.opened("bound", "autopilot", "addr");
    let script = format!(
        r#"
import json, time
from pymavlink import mavutil
m = mavutil.mavlink_connection('udpout:{addr}', source_system=1, source_component=191)
m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
hb = m.recv_match(type='HEARTBEAT', blocking=True, timeout=5)
m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
ack = m.recv_match(type='COMMAND_ACK', blocking=True, timeout=5)
armed = False
end = time.time() + 3
while time.time() < end and not armed:
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    h = m.recv_match(type='HEARTBEAT', blocking=True, timeout=1)
    armed = h is not None and (h.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED) != 0
att = [m.recv_match(type='ATTITUDE_QUATERNION', blocking=True, timeout=2) for _ in range(50)]
imu = m.recv_match(type='HIGHRES_IMU', blocking=True, timeout=2)
print(json.dumps(dict(
    heartbeat=hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_HEXAROTOR,
    ack=ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED,
    armed=armed,
    att=sum(a is not None for a in att),
    q0=att[-1].q1 if att[-1] else None,
    zacc=imu.zacc if imu else None)))
"#
    );
    let out = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    let _ = harness.child.kill();
    let _ = harness.child.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["heartbeat"], true, "{v}");
    assert_eq!(v["ack"], true, "{v}");
    assert_eq!(v["armed"], true, "{v}");
    assert_eq!(v["att"], 50, "{v}");
    assert!((v["q0"].as_f64().unwrap() - 1.0).abs() < 1e-6);
    assert!((v["zacc"].as_f64().unwrap() + 9.8).abs() < 1e-3);
}

#[test]
fn closing_stdin_ends_a_long_run_with_its_summary() {
    let args = [UDP_AUTOPILOT, &["--duration", "600", "--stop-on-stdin-eof"]].concat();
    let mut harness = Harness::start(&args, true);
    std::thread::sleep(Duration::from_millis(300));
    drop(harness.child.stdin.take());
    let summary = harness.summary().expect("summary after stdin closed");
    let t = summary["sim_time_s"].as_f64().unwrap();
    assert!(t > 0.0 && t < 600.0, "{t}");
    assert!(harness.child.wait().unwrap().success());
}
