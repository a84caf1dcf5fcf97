//! pymavlink, an independent MAVLink implementation, as the companion computer on the
//! harness's low-level link: the harness's emulated Pixhawk must understand it (arm, setpoints,
//! disarm) and it must decode everything the harness sends.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{binaries, exclusive, have_pymavlink, short_scenario, test_dir};
use fahex_e2e::flight::write_scenario;
use fahex_e2e::procs::{lines_of, ChildGuard, Collector};
use fahex_e2e::summary::{read_events, read_state, read_summary};

/// MAV_TYPE_HEXAROTOR.
const HEXAROTOR: u64 = 13;
/// MAV_CMD_COMPONENT_ARM_DISARM.
const ARM_DISARM: u64 = 400;

#[test]
fn pymavlink_as_the_companion_arms_the_harness_and_reads_its_telemetry() {
    if !have_pymavlink() {
        return;
    }
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("pymavlink_companion");
    // The companion's own timeline (arm at 1 s, disarm 2 s before its end), counted from its
    // start: how long Python takes to import pymavlink on a loaded machine does not matter,
    // because the harness runs until the test closes its standard input after the peer is
    // done (its scenario duration is only a bound).
    let duration = 7.0;
    let mut sc = short_scenario(60.0, 1.0, Vec::new());
    // No operator: the companion arms the low-level controller itself.
    sc.operator.arm_at_s = None;
    let hover_z = sc.vehicle.mass_kg * sc.vehicle.gravity_m_s2 / (6.0 * sc.vehicle.f_max_n);
    // 90 % of the hover thrust: the vehicle stays on its feet while the rotors turn.
    let thrust_z = -0.9 * hover_z;
    let scenario = write_scenario(&dir, "bench.toml", &sc).unwrap();
    let out_dir = dir.join("out");

    let mut cmd = Command::new(&bins.harness);
    cmd.arg("run")
        .arg(&scenario)
        .args(["--autopilot", "udpin:127.0.0.1:0"])
        // Nobody listens for mocap here; the frames are dropped on the loopback.
        .args(["--mocap", "udpout:127.0.0.1:9"])
        .arg("--out")
        .arg(&out_dir)
        .args(["--no-plots", "--json", "--stop-on-stdin-eof"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut harness = ChildGuard::spawn("sim-harness", &mut cmd).unwrap();
    let stdin = harness.child_mut().stdin.take();
    let lines = lines_of(harness.child_mut().stdout.take().unwrap());
    let mut harness_err = Collector::start(harness.child_mut().stderr.take().unwrap(), None);
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut port = None;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = lines
            .recv_timeout(left)
            .unwrap_or_else(|_| panic!("harness did not start: {}", harness_err.text()));
        let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_default();
        match v["event"].as_str() {
            Some("bound") => {
                // Every socket of the harness's, the sending ones included, is on loopback.
                let addr: std::net::SocketAddr = v["addr"].as_str().unwrap().parse().unwrap();
                assert!(addr.ip().is_loopback(), "{line}");
                if v["link"] == "autopilot" {
                    port = Some(addr.port());
                }
            }
            Some("started") => break,
            _ => {}
        }
    }
    let port = port.expect("the autopilot link's port");

    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/support/pymavlink_companion.py"
    );
    let mut cmd = Command::new("python3");
    cmd.arg(script)
        .arg(port.to_string())
        .arg(duration.to_string())
        .arg(thrust_z.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut peer = ChildGuard::spawn("pymavlink companion", &mut cmd).unwrap();
    let peer_out = lines_of(peer.child_mut().stdout.take().unwrap());
    let peer_err = BufReader::new(peer.child_mut().stderr.take().unwrap());
    let line = peer_out.recv_timeout(Duration::from_secs_f64(duration + 40.0));
    let peer_status = peer.wait_timeout(Duration::from_secs(5)).unwrap();
    let Ok(line) = line else {
        let e: Vec<String> = peer_err.lines().map_while(Result::ok).collect();
        panic!(
            "no result from pymavlink ({peer_status:?}): {}",
            e.join("\n")
        );
    };
    // Closing its standard input ends the harness's run; it writes its outputs.
    drop(stdin);
    let mut got_summary = false;
    let end = Instant::now() + Duration::from_secs(30);
    while let Ok(l) = lines.recv_timeout(end.saturating_duration_since(Instant::now())) {
        if l.contains("\"summary\"") {
            got_summary = true;
            break;
        }
    }
    let status = harness.wait_timeout(Duration::from_secs(10)).unwrap();
    let stderr = harness_err.finish(Duration::from_secs(2));
    assert!(
        got_summary,
        "no summary from the harness ({status:?}): {stderr}"
    );
    assert!(status.is_some_and(|s| s.success()), "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    let s = read_summary(&out_dir.join("summary.json")).unwrap();
    let events = read_events(&out_dir.join("events.jsonl")).unwrap();
    let report = format!("pymavlink: {v}\nharness: {:?}", s.links);
    eprintln!("{report}");

    // pymavlink decoded the harness's whole stream: no bad data, no gap, one sender (the
    // low-level controller), a hexarotor's heartbeats and unit attitude quaternions.
    assert_eq!(v["bad_data"], 0, "{report}");
    assert_eq!(v["receive_errors"], 0, "{report}");
    assert_eq!(v["sequence_gaps"], 0, "{report}");
    assert_eq!(v["non_finite"], 0, "{report}");
    assert_eq!(v["senders"], serde_json::json!([[1, 1]]), "{report}");
    assert_eq!(
        v["heartbeat_types"],
        serde_json::json!([HEXAROTOR]),
        "{report}"
    );
    let count = |name: &str| v["counts"][name].as_u64().unwrap_or(0);
    // 2 Hz heartbeats and 200 Hz attitude over about 7 s (from the first frame it sent).
    assert!(count("HEARTBEAT") >= 10, "{report}");
    assert!(count("ATTITUDE_QUATERNION") >= 1000, "{report}");
    assert!(v["quat_norm_err"].as_f64().unwrap() < 1e-3, "{report}");

    // It armed the low-level controller and disarmed it again, each acknowledged.
    let acks = v["acks"].as_array().unwrap();
    let accepted: Vec<_> = acks
        .iter()
        .filter(|a| a["command"] == ARM_DISARM && a["result"] == 0)
        .collect();
    assert!(accepted.len() >= 2, "{report}");
    assert!(
        acks.iter()
            .all(|a| a["target"] == serde_json::json!([1, 191])),
        "{report}"
    );
    let states = v["armed_states"].as_array().unwrap();
    let flags: Vec<bool> = states.iter().map(|s| s[1].as_bool().unwrap()).collect();
    assert_eq!(flags, vec![false, true, false], "{report}");
    let armed_seen = v["armed_seen_at"].as_f64().unwrap();
    let arm_sent = v["arm_sent_at"].as_f64().unwrap();
    assert!(
        armed_seen > arm_sent && armed_seen < arm_sent + 1.0,
        "{report}"
    );
    assert!(
        v["texts"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t == "low-level: armed"),
        "{report}"
    );

    // The harness understood pymavlink's frames: no garbage or CRC error on its link, every
    // setpoint accepted, no failsafe (the companion kept talking), the rotors turned.
    let ll = s.links["autopilot"];
    let sent = v["setpoints_sent"].as_u64().unwrap();
    assert!(sent > 50, "{report}");
    // Heartbeats, the setpoints, arm and disarm.
    assert!(ll.frames_in >= sent + 2 + 10, "{report}");
    assert_eq!(
        ll.garbage_bytes + ll.crc_errors + ll.unknown_messages + ll.parse_errors,
        0,
        "{report}"
    );
    assert_eq!(ll.sequence_gaps, 0, "{report}");
    assert_eq!(s.setpoints_accepted, sent, "{report}");
    assert_eq!(s.setpoints_rejected, 0, "{report}");
    assert_eq!(s.failsafe_events, 0, "{report}");
    assert!(!s.armed_at_end, "{report}");
    let names: Vec<&str> = events
        .iter()
        .filter(|e| e.source == "lowlevel")
        .map(|e| e.name())
        .collect();
    for n in ["armed", "first_setpoint", "disarmed"] {
        assert!(names.contains(&n), "{n}: {names:?}");
    }
    // The commanded body thrust (the extension field) reached the rotors: 90 % of the weight
    // in total while armed and fed, none after the disarm.
    let rows = read_state(&out_dir.join("state.csv")).unwrap();
    let weight = sc.vehicle.mass_kg * sc.vehicle.gravity_m_s2;
    let fed: Vec<_> = rows
        .iter()
        .filter(|r| r.armed && r.t_s > arm_sent + 1.0 && r.t_s < arm_sent + 3.0)
        .collect();
    assert!(!fed.is_empty(), "{report}");
    for r in &fed {
        let total: f64 = r.thrust_cmd_n.iter().sum();
        assert!(total > 0.5 * weight && total < weight, "{r:?}");
        assert!(r.landed, "lifted off with 90 % of the weight: {r:?}");
    }
    assert!(rows
        .last()
        .is_some_and(|r| !r.armed && r.thrust_cmd_n.iter().all(|c| *c == 0.0)));
}
