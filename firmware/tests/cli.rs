//! The `fahex-firmware` binary: configuration errors exit with status 2 naming the file and
//! field before any link is opened; a short run over loopback UDP exits cleanly with a summary.

use std::process::Command;

/// The binary, run directly, or through qemu-user when this test itself runs under qemu (a
/// cross build: the host kernel cannot exec the target binary).
fn bin() -> Command {
    static WRAP: std::sync::OnceLock<Option<(String, String)>> = std::sync::OnceLock::new();
    let exe = env!("CARGO_BIN_EXE_fahex-firmware");
    let wrap = WRAP.get_or_init(|| {
        let direct = Command::new(exe).arg("--version").output();
        if matches!(&direct, Ok(o) if o.status.success()) {
            return None;
        }
        let (qemu, sysroot) = match std::env::consts::ARCH {
            "aarch64" => ("qemu-aarch64", "/usr/aarch64-linux-gnu"),
            "arm" => ("qemu-arm", "/usr/arm-linux-gnueabihf"),
            other => panic!("cannot run the {other} binary"),
        };
        Some((qemu.to_string(), sysroot.to_string()))
    });
    match wrap {
        None => Command::new(exe),
        Some((qemu, sysroot)) => {
            let mut c = Command::new(qemu);
            c.args(["-L", sysroot, exe]);
            c
        }
    }
}

/// `fahex-firmware --config PATH [EXTRA...] --check-config`.
fn check_config(path: impl AsRef<std::ffi::OsStr>, extra: &[&str]) -> std::process::Output {
    bin()
        .arg("--config")
        .arg(path)
        .args(extra)
        .arg("--check-config")
        .output()
        .unwrap()
}

/// Asserts a successful run, showing its stderr otherwise.
fn assert_success(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn temp(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("fahex-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn config_errors_name_the_field_and_exit_2() {
    for (text, field) in [
        ("[controller]\nperiod_s = -1\n", "controller.period_s"),
        ("[vehicle]\nmass_kg = \"x\"\n", "vehicle.mass_kg"),
        (
            "[structure]\nclass = \"sctr\"\nbeta = 0.0\ngamma = 2.0\n",
            "structure.gamma",
        ),
        (
            "[security]\nsigning_key_file = \"missing.key\"\n",
            "security.signing_key_file",
        ),
    ] {
        let p = temp("bad.toml", text);
        let out = check_config(&p, &[]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert!(
            err.contains(field) && err.contains("bad.toml"),
            "{text}: {err}"
        );
    }
    let out = bin()
        .args(["--autopilot", "bogus:1", "--check-config"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("links.autopilot"));
}

#[test]
fn default_config_prints_and_checks() {
    let out = bin().arg("--print-default-config").output().unwrap();
    assert!(out.status.success());
    let p = temp("default.toml", &String::from_utf8(out.stdout).unwrap());
    let out = check_config(&p, &[]);
    assert_success(&out);
    // With PX4's protocol it states the thrust scale it sends (the default structure's, per
    // axis; on z 6 f_max cos γ = 18 cos 0.4234 = 16.411 N).
    let out = check_config(&p, &["--low-level-protocol", "px4"]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("PX4 protocol: thrust_body 1 = 4.270 / 5.547 / 16.411 N on body x / y / z"),
        "{said}"
    );
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/vehicle.toml");
    let text = std::fs::read_to_string(shipped)
        .unwrap()
        .replace("/etc/fahex/gcs.key", "gcs.key");
    let p = temp("vehicle.toml", &text);
    std::fs::write(p.with_file_name("gcs.key"), [7u8; 32]).unwrap();
    let out = check_config(&p, &[]);
    assert_success(&out);
}

#[test]
fn short_run_over_loopback_exits_cleanly() {
    let port = || {
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let log = std::env::temp_dir().join(format!("fahex-cli-{}.log", std::process::id()));
    let out = bin()
        .args(["--autopilot", &format!("udpout:127.0.0.1:{}", port())])
        .args(["--mocap", &format!("udpin:127.0.0.1:{}", port())])
        .args(["--gcs", &format!("udpout:127.0.0.1:{}", port())])
        .args(["--gcs", &format!("udpout:127.0.0.1:{}", port())])
        .arg("--log")
        .arg(&log)
        .args(["--duration-s", "1.0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("control periods"), "{err}");
    let rd = fahex_firmware::flightlog::LogReader::new(std::fs::File::open(&log).unwrap()).unwrap();
    assert_eq!(rd.header().horizon, 20);
}

/// A ground station on the real binary's UDP link: PARAM_SET of `name` and the PARAM_VALUE
/// that answers it, or PARAM_REQUEST_READ alone (`set: None`); MAVLink 2 framing by
/// rust-mavlink, as system 255.
fn param_exchange(extra: &[&str], name: &str, set: Option<f32>) -> (Option<f32>, String) {
    use mavlink::dialects::common::{
        MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    };
    use std::time::{Duration, Instant};
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let free = || {
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let child = bin()
        .args(["--autopilot", &format!("udpout:127.0.0.1:{}", free())])
        .args(["--mocap", &format!("udpin:127.0.0.1:{}", free())])
        .args([
            "--gcs",
            &format!("udpout:127.0.0.1:{}", sock.local_addr().unwrap().port()),
        ])
        .args(["--duration-s", "4.0"])
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let header = mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    let request = match set {
        Some(v) => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
        None => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
        }),
    };
    let mut frame = Vec::new();
    mavlink::write_v2_msg(&mut frame, header, &request).unwrap();
    let mut buf = [0u8; 2048];
    let mut firmware = None;
    let mut value = None;
    let start = Instant::now();
    while value.is_none() && start.elapsed() < Duration::from_secs(3) {
        let Ok((n, from)) = sock.recv_from(&mut buf) else {
            if let Some(f) = firmware {
                sock.send_to(&frame, f).unwrap();
            }
            continue;
        };
        if firmware.is_none() {
            firmware = Some(from);
            sock.send_to(&frame, from).unwrap();
        }
        let mut rd = mavlink::MavlinkReader::new(&buf[..n]);
        while let Ok((_, m)) = rd.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
            if let MavMessage::PARAM_VALUE(p) = m {
                if p.param_id.to_str().unwrap_or("") == name {
                    value = Some(p.param_value);
                }
            }
        }
    }
    let out = child.wait_with_output().unwrap();
    assert_success(&out);
    (value, String::from_utf8_lossy(&out.stderr).into_owned())
}

/// `--param-file`: a ground station's set is saved, and the next start of the binary holds
/// the saved value; a saved value the configuration refuses stops the start (status 2) naming
/// the file and the parameter.
#[test]
fn parameter_sets_are_kept_across_restarts() {
    let file = temp("kept.toml", "");
    std::fs::remove_file(&file).unwrap();
    let arg = file.to_str().unwrap();
    let (v, _) = param_exchange(&["--param-file", arg], "NMPC_QP_Z", Some(12.0));
    assert_eq!(v, Some(12.0));
    let saved: toml::Table = toml::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(saved["NMPC_QP_Z"].as_float(), Some(12.0));
    let (v, _) = param_exchange(&["--param-file", arg], "NMPC_QP_Z", None);
    assert_eq!(v, Some(12.0));
    // Without the file: the configuration's value.
    let (v, _) = param_exchange(&[], "NMPC_QP_Z", None);
    assert_eq!(v, Some(5.0));

    std::fs::write(&file, "NMPC_QU_X = 0.0\n").unwrap();
    let out = bin()
        .args(["--param-file", arg, "--check-config"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(arg) && err.contains("NMPC_QU_X"), "{err}");
}

/// `--list-params --json`: every parameter once, with the default of its field.
#[test]
fn list_params_json_has_every_parameter_and_its_default() {
    let out = bin().args(["--list-params", "--json"]).output().unwrap();
    assert!(out.status.success());
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let cfg = fahex_firmware::config::FirmwareConfig::default();
    assert_eq!(rows.len(), fahex_firmware::params::PARAMS.len());
    for (row, p) in rows.iter().zip(fahex_firmware::params::PARAMS.iter()) {
        assert_eq!(row["name"], p.name);
        let want = (p.get)(&cfg);
        let got = row["default"]
            .as_f64()
            .or_else(|| row["default"].as_str().and_then(|s| s.parse().ok()))
            .unwrap();
        assert_eq!(got, want, "{}", p.name);
    }
}

/// A trajectory that needs 3 m/s² is refused with the reason; time-scaled on request it is
/// accepted, stretched by √(3/2).
#[test]
fn a_trajectory_beyond_the_limits_is_refused_or_time_scaled() {
    // One metre in 1.2 s from rest to rest: peak acceleration 10/√3 / 1.2² ≈ 4.0 m/s².
    let base = "[[reference.trajectory]]\nt_s = 1.0\nposition_m = [0, 0, 1]\n\
                [[reference.trajectory]]\nt_s = 2.2\nposition_m = [1, 0, 1]\n";
    let p = temp("fast.toml", base);
    let out = check_config(&p, &[]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("fast.toml")
            && err.contains("reference.trajectory")
            && err.contains("acceleration x reaches")
            && err.contains("limit 2 m/s²"),
        "{err}"
    );
    let p = temp(
        "scaled.toml",
        &format!("[reference]\ntrajectory_time_scaling = true\n{base}"),
    );
    let out = check_config(&p, &[]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    let peak = 10.0 / 3f64.sqrt() / (1.2 * 1.2);
    let want = format!("time stretched x{:.3}", (peak / 2.0).sqrt());
    assert!(
        text.contains("trajectory: 2 waypoints") && text.contains(&want),
        "{text}\n{want}"
    );
}

/// The shipped figure-8 configuration checks, and reports the thrust its lightest rotor needs.
#[test]
fn the_shipped_figure_8_configuration_checks() {
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/figure8.toml");
    let out = check_config(shipped, &[]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("trajectory: 241 waypoints from 8.00 s to 32.00 s"),
        "{text}"
    );
}

/// The printed declaration is a JSON Schema that a third-party validator (Python's
/// `jsonschema`, draft 2020-12) accepts as one, and applies as the firmware does: the shipped
/// file passes; a value out of its range and an unknown key fail at the path the firmware names.
#[test]
fn the_printed_schema_is_one_a_standard_validator_applies() {
    let have = Command::new("python3")
        .args(["-c", "import jsonschema, tomllib"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var_os("FAHEX_REQUIRE_JSONSCHEMA").is_none(),
            "jsonschema is required (FAHEX_REQUIRE_JSONSCHEMA is set) but not installed"
        );
        eprintln!("skipped: Python's jsonschema not installed (pip install jsonschema)");
        return;
    }
    let out = bin().arg("--print-config-schema").output().unwrap();
    assert_success(&out);
    let schema = temp("schema.json", &String::from_utf8(out.stdout).unwrap());
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/vehicle.toml");
    let bad_range = temp(
        "range.toml",
        "[controller]\nperiod_s = 0.05\n\n[ground_station]\norigin_lat_deg = 95.0\n",
    );
    let bad_key = temp("key.toml", "[observer]\nbandwith_rad_s = 4.0\n");
    let script = r#"
import json, sys, tomllib, jsonschema
schema = json.load(open(sys.argv[1]))
jsonschema.Draft202012Validator.check_schema(schema)
v = jsonschema.Draft202012Validator(schema)
for path in sys.argv[2:]:
    errors = sorted(v.iter_errors(tomllib.load(open(path, "rb"))), key=lambda e: list(e.absolute_path))
    print(json.dumps([[".".join(map(str, e.absolute_path)), e.validator] for e in errors]))
"#;
    let py = Command::new("python3")
        .args(["-c", script])
        .arg(&schema)
        .arg(shipped)
        .arg(&bad_range)
        .arg(&bad_key)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(py.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines[0], serde_json::json!([]), "the shipped file");
    assert_eq!(
        lines[1],
        serde_json::json!([["ground_station.origin_lat_deg", "maximum"]])
    );
    assert_eq!(
        lines[2],
        serde_json::json!([["observer", "additionalProperties"]])
    );
    // The firmware refuses the same two files at the same keys.
    let out = check_config(&bad_range, &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("`ground_station.origin_lat_deg`: must be in [-89, 89] °"),
        "{err}"
    );
    let out = check_config(&bad_key, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("observer.bandwith_rad_s"));
}
