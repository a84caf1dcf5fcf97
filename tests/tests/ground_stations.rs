//! Standard ground stations against the real binaries over UDP: the harness flies the
//! simulated vehicle (its own operator silent: no arming, no references) and the firmware
//! presents itself to a ground-station client as the vehicle's autopilot.
//!
//! - MAVSDK (pip `mavsdk` ≥ 4): discovers the autopilot, arms it, takes off to the configured
//!   1 m, reads telemetry that matches the harness's true state, lands and sees the disarm.
//! - MAVProxy (pip `mavproxy`), scripted on its command line: connects, fetches the
//!   parameters, arms, takes off, lands and sees the disarm.
//!
//! Without the Python package a test is skipped, unless CI (`CI=true`) or its
//! `FAHEX_REQUIRE_*` variable is set: then it fails.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{binaries, exclusive, have_python_module, short_scenario, test_dir};
use fahex_e2e::flight::{write_scenario, Flight, FlightSpec};
use fahex_e2e::ports::free_udp_port;
use fahex_e2e::procs::{lines_of, ChildGuard};
use fahex_e2e::summary::{read_state, StateRow};

/// The harness's true state nearest to flight time `t_s`.
fn truth_at(rows: &[StateRow], t_s: f64) -> &StateRow {
    rows.iter()
        .min_by(|a, b| (a.t_s - t_s).abs().total_cmp(&(b.t_s - t_s).abs()))
        .expect("state rows")
}

/// Runs `script PORT [args]` as a ground station on the firmware's extra `udpout` link during
/// a silent-operator flight; returns its JSON line, the true states and the flight's wall-clock
/// zero.
fn fly_with_peer(
    name: &str,
    script: &str,
    args: &[&str],
    budget_s: f64,
) -> (serde_json::Value, Vec<StateRow>, f64) {
    let bins = binaries();
    let dir = test_dir(name);
    let mut sc = short_scenario(120.0, 0.0, Vec::new());
    sc.operator.silent = true;
    let scenario = write_scenario(&dir, "silent_operator.toml", &sc).unwrap();
    let port = free_udp_port().unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    spec.extra_gcs = vec![format!("udpout:127.0.0.1:{port}")];
    let mut flight = Flight::start(&bins, &spec).unwrap();
    let t0_unix = flight.started_at_unix_s();

    let path = format!("{}/tests/support/{script}", env!("CARGO_MANIFEST_DIR"));
    let mut cmd = Command::new("python3");
    cmd.arg(&path)
        .current_dir(&dir)
        .arg(port.to_string())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut peer = ChildGuard::spawn(script, &mut cmd).unwrap();
    let out = lines_of(peer.child_mut().stdout.take().unwrap());
    let err = BufReader::new(peer.child_mut().stderr.take().unwrap());
    let line = loop {
        match out.recv_timeout(Duration::from_secs_f64(budget_s)) {
            Ok(l) if l.starts_with('{') => break Some(l),
            Ok(_) => continue,
            Err(_) => break None,
        }
    };
    let _ = peer.wait_timeout(Duration::from_secs(5));
    flight.request_stop();
    let outcome = flight.finish().unwrap();
    let Some(line) = line else {
        let e: Vec<String> = err.lines().map_while(Result::ok).collect();
        panic!("no result from {script}: {}", e.join("\n"));
    };
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    let rows = read_state(&outcome.out_dir.join("state.csv")).unwrap();
    (v, rows, t0_unix)
}

#[test]
fn mavsdk_discovers_arms_takes_off_to_1_m_lands_and_sees_the_disarm() {
    if !have_python_module("mavsdk", "mavsdk>=4", "FAHEX_REQUIRE_MAVSDK") {
        return;
    }
    let _one = exclusive();
    let (v, rows, t0) = fly_with_peer("mavsdk", "mavsdk_client.py", &[], 120.0);
    let report = serde_json::to_string(&v["steps"]).unwrap();
    eprintln!(
        "mavsdk: {report}\nerrors: {}\ntexts: {}",
        v["errors"], v["texts"]
    );
    assert_eq!(v["errors"], serde_json::json!([]), "{report}");
    let steps: Vec<&str> = v["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        steps,
        [
            "discovered",
            "params_listed",
            "param_read",
            "param_set",
            "param_refused",
            "takeoff_altitude_set",
            "arm_acknowledged",
            "param_refused_armed",
            "takeoff_acknowledged",
            "at_takeoff_height",
            "hover_done",
            "goto_acknowledged",
            "goto_done",
            "land_acknowledged",
            "disarmed"
        ],
        "{report}"
    );
    // Discovered as the autopilot: component 1 of system 1.
    let d = &v["steps"][0];
    assert_eq!(d["system_id"], 1, "{report}");
    assert_eq!(d["has_autopilot"], true, "{report}");
    assert!(
        d["component_ids"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!(1)),
        "{report}"
    );
    let step = |name: &str| {
        v["steps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap()
            .clone()
    };
    // Parameters: every tunable one listed with its configured value, read, set, and the
    // refused sets (a negative landing speed; a rate limit while armed) leave the value.
    let floats = &step("params_listed")["floats"];
    let cfg = fahex_firmware::config::FirmwareConfig::default();
    for p in fahex_firmware::params::PARAMS {
        let got = floats[p.name]
            .as_f64()
            .or_else(|| floats[p.name].as_str().and_then(|s| s.parse().ok()))
            .unwrap_or(f64::NAN);
        let want = (p.get)(&cfg);
        assert!(
            (want - got).abs() < 1e-6 || (want.is_infinite() && want == got),
            "{}: {got}\n{report}",
            p.name
        );
    }
    assert_eq!(
        floats.as_object().unwrap().len(),
        fahex_firmware::params::PARAMS.len(),
        "{report}"
    );
    assert_eq!(step("param_read")["value"], 0.3f32 as f64, "{report}");
    assert_eq!(step("param_set")["value"], 1.0, "{report}");
    let refused = step("param_refused");
    assert!(refused["error"].is_string(), "{report}");
    assert_eq!(refused["value"], 0.3f32 as f64, "{report}");
    let refused = step("param_refused_armed");
    assert!(refused["error"].is_string(), "{report}");
    assert_eq!(refused["value"], 6.0, "{report}");
    let texts = v["texts"].to_string();
    assert!(
        texts.contains("GS_LAND_SPEED: must be positive and finite"),
        "{texts}"
    );
    assert!(
        texts.contains("LIM_MAX_RATE: refused while armed"),
        "{texts}"
    );
    let at = |name: &str| {
        v["steps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .and_then(|s| s["at"].as_f64())
            .unwrap()
    };
    // Telemetry against the truth at the time MAVSDK received it: in the hover (from 1 s after
    // reaching the height to the reposition) and at the repositioned pose (from 4 s after the
    // reposition to the landing command: yawed by 30 degrees).
    let windows = [
        (at("at_takeoff_height") + 1.0, at("goto_acknowledged")),
        (at("goto_acknowledged") + 4.0, at("land_acknowledged")),
    ];
    let home = &step("goto_acknowledged")["home"];
    let (lat0, lon0) = (home[0].as_f64().unwrap(), home[1].as_f64().unwrap());
    // MAVSDK's home altitude is a float32.
    assert!((home[2].as_f64().unwrap() - 488.0).abs() < 1e-4, "{report}");
    let r = 6_378_137.0f64;
    let inside = |t: f64| windows.iter().any(|(a, b)| t >= *a && t <= *b);
    let mut worst_alt = 0.0f64;
    let mut worst_pos = 0.0f64;
    let mut n = 0;
    for p in v["positions"].as_array().unwrap() {
        let t = p[0].as_f64().unwrap();
        if !inside(t) {
            continue;
        }
        n += 1;
        let (rel, lat, lon) = (
            p[1].as_f64().unwrap(),
            p[2].as_f64().unwrap(),
            p[3].as_f64().unwrap(),
        );
        let truth = truth_at(&rows, t - t0);
        // World x north, y west: from the latitude and longitude about home.
        let x = (lat - lat0).to_radians() * r;
        let y = -(lon - lon0).to_radians() * r * lat0.to_radians().cos();
        if t < windows[0].1 {
            worst_alt = worst_alt.max((rel - 1.0).abs());
        }
        for (got, want) in [x, y, rel].into_iter().zip(truth.position_m) {
            worst_pos = worst_pos.max((got - want).abs());
        }
    }
    let mut worst_att = 0.0f64;
    let mut m = 0;
    for a in v["attitudes"].as_array().unwrap() {
        let t = a[0].as_f64().unwrap();
        if !inside(t) {
            continue;
        }
        m += 1;
        let truth = truth_at(&rows, t - t0);
        // NED/FRD from the z-up world: roll, −pitch, −yaw.
        let want = [truth.rpy_rad[0], -truth.rpy_rad[1], -truth.rpy_rad[2]];
        for k in 0..3 {
            let got = a[k + 1].as_f64().unwrap().to_radians();
            let e = (got - want[k] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            worst_att = worst_att.max(e.abs());
        }
    }
    let yawed = truth_at(&rows, at("land_acknowledged") - t0);
    eprintln!(
        "{n} positions, relative altitude in the hover within {worst_alt:.4} m of 1 m, \
         position within {worst_pos:.4} m of the truth; {m} attitudes within {worst_att:.4} rad \
         of the truth; repositioned to {:?} m, yaw {:.4} rad",
        yawed.position_m, yawed.rpy_rad[2]
    );
    assert!(n >= 60 && m >= 60, "{n} {m}");
    assert!(worst_alt < 0.1, "{worst_alt}");
    assert!(worst_pos < 0.02, "{worst_pos}");
    assert!(worst_att < 0.01, "{worst_att}");
    // The reposition reached its target: 0.3 m north, 0.2 m east (world y −0.2), 1.2 m up,
    // yawed 30 degrees clockwise (world yaw −30 degrees).
    let want = [0.3, -0.2, 1.2];
    for (got, want) in yawed.position_m.iter().zip(want) {
        assert!((got - want).abs() < 0.03, "{yawed:?}");
    }
    assert!(
        (yawed.rpy_rad[2] + 30f64.to_radians()).abs() < 0.01,
        "{yawed:?}"
    );
    // Landed states as MAVSDK reads them: on the ground, in the air, landing, on the ground.
    let landed: Vec<u64> = v["landed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s[1].as_u64().unwrap())
        .collect();
    assert_eq!(landed.first(), Some(&1), "{landed:?}");
    assert!(landed.contains(&2) && landed.contains(&4), "{landed:?}");
    assert_eq!(landed.last(), Some(&1), "{landed:?}");
    // The harness: on its legs and disarmed after the landing.
    let end = truth_at(&rows, at("disarmed") - t0 + 0.5);
    assert!(!end.armed && end.position_m[2] < 0.1, "{end:?}");
}

#[test]
fn mavproxy_connects_fetches_the_parameters_arms_takes_off_and_lands() {
    if !have_python_module("MAVProxy", "mavproxy", "FAHEX_REQUIRE_MAVPROXY") {
        return;
    }
    let _one = exclusive();
    let n = fahex_firmware::params::PARAMS.len().to_string();
    let (v, rows, t0) = fly_with_peer("mavproxy", "mavproxy_client.py", &[&n], 150.0);
    let transcript = v["transcript"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let steps = v["steps"].as_array().unwrap();
    for s in steps {
        assert_eq!(s["seen"], true, "{s}\n{transcript}");
    }
    assert_eq!(steps.len(), 9, "{transcript}");
    // The harness flew: up near 1 m, and disarmed on its legs at the end.
    let top = rows
        .iter()
        .map(|r| r.position_m[2])
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((top - 1.0).abs() < 0.1, "highest {top} m");
    let last = rows.last().unwrap();
    assert!(
        !last.armed && last.position_m[2] < 0.1,
        "{last:?} (t0 {t0})"
    );
}
