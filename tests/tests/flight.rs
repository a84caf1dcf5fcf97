//! The real binaries fly the seed experiment, shortened to one y step, in real time: the
//! harness on a pseudo-terminal serial pair, the firmware on that device at 921600 baud, mocap
//! and the ground station over UDP on 127.0.0.1.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{
    assert_firmware_succeeded, binaries, exclusive, one_y_step_flight, reference, short_scenario,
    test_dir, write_one_y_step, HEXAROTOR, Y_STEP_TARGET,
};
use fahex_e2e::flight::{write_scenario, Flight, FlightSpec, FIRMWARE_EXTRA_S};
use fahex_e2e::ports::free_udp_port;
use fahex_e2e::procs::{lines_of, ChildGuard};

#[test]
fn one_y_step_settles_and_telemetry_reaches_a_ground_station_socket() {
    let _one = exclusive();
    one_y_step_flight("one_y_step", None, Vec::new());
}

/// The same one-step flight through PX4's protocol (`--low-level-protocol px4` on both: the
/// firmware's OFFBOARD sequence, attitude + 3-D thrust setpoints and ODOMETRY; the harness's
/// stand-in keeping PX4's rules and attitude law) against the default protocol: it settles to
/// 5 cm within 1.5 times the default's settling time, 1 cm steady-state error, no failsafe,
/// mocap forwarded at 30 Hz or more while armed.
#[test]
fn one_y_step_through_the_px4_protocol_flies_like_the_default() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("px4_protocol");
    let target = Y_STEP_TARGET;
    let scenario = write_one_y_step(&dir);
    let fly = |protocol: &str| {
        let mut spec = FlightSpec::new(dir.join(protocol));
        spec.scenario = Some(scenario.clone());
        spec.plots = false;
        spec.low_level_protocol = Some(protocol.to_string());
        Flight::start(&bins, &spec).unwrap().finish().unwrap()
    };
    let settling = |o: &fahex_e2e::flight::FlightOutcome| {
        let step = o
            .summary
            .metrics
            .steps
            .iter()
            .find(|st| st.target_m == target)
            .expect("the y step in the metrics");
        (step.settling_time_s, step.steady_state_error_m)
    };
    let fahex = fly("fahex");
    let px4 = fly("px4");
    let report = fahex_e2e::report::render(&px4);
    let (t_px4, sse) = settling(&px4);
    let (t_fahex, _) = settling(&fahex);
    let (t_px4, t_fahex) = (t_px4.expect(&report), t_fahex.expect("default settles"));
    eprintln!("settling: px4 protocol {t_px4:.2} s, default {t_fahex:.2} s; sse {sse:.4} m");
    assert!(t_px4 <= 1.5 * t_fahex, "{t_px4} vs {t_fahex}\n{report}");
    assert!(sse <= 0.01, "{report}");
    let s = &px4.summary;
    assert!(s.armed_at_end && s.touchdowns == 0, "{report}");
    assert_eq!(s.failsafe_events, 0, "{report}");
    assert_eq!(s.setpoints_rejected, 0, "{report}");
    let armed = s.metrics.armed_time_s;
    assert!(
        s.odometry_received as f64 >= 30.0 * armed,
        "{} ODOMETRY in {armed:.1} s armed\n{report}",
        s.odometry_received
    );
    assert_firmware_succeeded(&px4);
    // The default protocol sends no ODOMETRY.
    assert_eq!(fahex.summary.odometry_received, 0);
}

#[test]
fn pymavlink_decodes_everything_the_firmware_sends() {
    if !common::have_pymavlink() {
        return;
    }
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("pymavlink");
    let duration = 8.0;
    let sc = short_scenario(duration, 1.0, vec![reference(0.0, [0.0, 0.0, 0.8])]);
    let scenario = write_scenario(&dir, "hover.toml", &sc).unwrap();

    let port = free_udp_port().unwrap();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/support/pymavlink_peer.py"
    );
    let mut cmd = Command::new("python3");
    cmd.arg(script)
        .arg(port.to_string())
        // Until after the firmware has ended (it outlives the harness by FIRMWARE_EXTRA_S).
        .arg((duration + FIRMWARE_EXTRA_S + 2.0).to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut peer = ChildGuard::spawn("pymavlink peer", &mut cmd).unwrap();
    let out = lines_of(peer.child_mut().stdout.take().unwrap());
    let err = BufReader::new(peer.child_mut().stderr.take().unwrap());
    let ready = out.recv_timeout(Duration::from_secs(30));
    assert_eq!(ready.as_deref(), Ok("ready"), "peer did not start");

    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    spec.extra_gcs = vec![format!("udpout:127.0.0.1:{port}")];
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();

    let line = out.recv_timeout(Duration::from_secs(10));
    let status = peer.wait_timeout(Duration::from_secs(5)).unwrap();
    let Ok(line) = line else {
        let e: Vec<String> = err.lines().map_while(Result::ok).collect();
        panic!("no result from the peer ({status:?}): {}", e.join("\n"));
    };
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    let mine = &o.telemetry;

    // Every frame decoded: no bad data, no CRC failure, no gap in the sequence numbers.
    assert_eq!(v["bad_data"], 0, "{v}");
    assert_eq!(v["receive_errors"], 0, "{v}");
    assert_eq!(v["sequence_gaps"], 0, "{v}");
    assert_eq!(v["senders"], serde_json::json!([[1, 1]]), "{v}");
    // Every message the firmware sent to the flight's own socket reached pymavlink decoded
    // (both sockets get the same stream, and both listened the whole time).
    for (name, n) in &mine.messages {
        let theirs = v["counts"][name].as_u64().unwrap_or(0);
        assert!(
            theirs > 0 && (theirs as f64) >= 0.95 * (*n as f64),
            "{name}: pymavlink {theirs}, ours {n}\n{v}"
        );
    }
    assert_eq!(v["heartbeat_types"], serde_json::json!([HEXAROTOR]), "{v}");
    assert_eq!(v["armed"], true, "{v}");
    assert!(
        v["modes"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!(1)),
        "{v}"
    );
    assert!(v["quat_norm_err"].as_f64().unwrap() < 1e-3, "{v}");
    // Hovering at 0.8 m: NED z = −0.8.
    let z = v["position_ned"][2].as_f64().unwrap();
    assert!((z + 0.8).abs() < 0.05, "{v}");
    for name in ["solve_ms", "cost", "iters", "status"] {
        assert!(v["named"].get(name).is_some(), "{name}: {v}");
    }
    assert!(
        v["texts"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t == "armed: NMPC active"),
        "{v}"
    );
}
