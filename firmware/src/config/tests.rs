use super::*;

fn err(text: &str) -> ConfigError {
    FirmwareConfig::from_toml_str(text, None).unwrap_err()
}

#[test]
fn empty_file_is_the_seed_experiment() {
    let c = FirmwareConfig::from_toml_str("", None).unwrap();
    assert_eq!(c.controller.horizon, 20);
    assert_eq!(c.controller.period_s, 0.05);
    assert_eq!(c.controller.q_pose, [5.0; 6]);
    assert_eq!(c.controller.input_upper[0], 0.5);
    assert_eq!(c.vehicle.mass_kg, 0.63);
    // The fallback weight from the SCTR structure is diagonal and positive.
    let d = c.fallback_weight_diag().unwrap();
    assert!(d.iter().all(|x| *x > 0.0));
    assert_eq!(c.reference.position_m, [0.0, 0.0, 0.8]);
}

#[test]
fn a_full_file_round_trips() {
    let c = FirmwareConfig::default();
    let text = toml::to_string(&c).unwrap();
    let back = FirmwareConfig::from_toml_str(&text, None).unwrap();
    assert_eq!(back, c);
}

#[test]
fn type_errors_name_the_field() {
    let e = err("[vehicle]\nmass_kg = \"heavy\"\n");
    assert_eq!(e.field, "vehicle.mass_kg", "{e}");
    let e = err("[controller]\nq_pose = [1.0, 2.0]\n");
    assert_eq!(e.field, "controller.q_pose", "{e}");
    let e = err("[failsafe]\non_mocap_lost = \"panic\"\n");
    assert_eq!(e.field, "failsafe.on_mocap_lost", "{e}");
    let e = err("[mavlink]\nlow_level_protocol = \"ardupilot\"\n");
    assert!(e.to_string().contains("low_level_protocol"), "{e}");
    let e = err("[controller]\nsolver = \"newton_spread\"\n");
    assert_eq!(e.field, "controller.solver", "{e}");
    // The path serde walked, array elements and tables of arrays included.
    let e = err("[controller]\nq_pose = [1.0, 2.0, \"three\", 4.0, 5.0, 6.0]\n");
    assert_eq!(e.field, "controller.q_pose[2]", "{e}");
    let e = err("[[reference.schedule]]\nat_s = 1.0\nposition_m = [0, 0, 1]\n[[reference.schedule]]\nat_s = \"later\"\nposition_m = [0, 0, 1]\n");
    assert_eq!(e.field, "reference.schedule[1].at_s", "{e}");
}

#[test]
fn the_shipped_file_states_the_offset_free_defaults() {
    // deploy/vehicle.toml writes the observer, tilt, disturbance and integral-action keys
    // out in full; they must be the defaults, so the file documents what runs.
    let text = include_str!("../../deploy/vehicle.toml");
    let cfg = FirmwareConfig::from_toml_str(text, None).unwrap();
    let d = FirmwareConfig::default();
    assert_eq!(cfg.observer, d.observer);
    assert_eq!(cfg.failsafe.max_tilt_rad, d.failsafe.max_tilt_rad);
    assert_eq!(cfg.failsafe.tilt_time_s, d.failsafe.tilt_time_s);
    assert_eq!(
        cfg.failsafe.on_disturbance_fault,
        d.failsafe.on_disturbance_fault
    );
    assert_eq!(cfg.fallback.integral_gain, d.fallback.integral_gain);
    assert_eq!(
        cfg.fallback.integral_limit_m_s2,
        d.fallback.integral_limit_m_s2
    );
    assert_eq!(
        cfg.controller.rate_integral_gain_s2,
        d.controller.rate_integral_gain_s2
    );
    assert_eq!(
        cfg.controller.rate_integral_limit_rad,
        d.controller.rate_integral_limit_rad
    );
    // A bad observer value is refused by its field name.
    let bad = "[observer]\nbandwidth_rad_s = -1.0\n";
    let e = FirmwareConfig::from_toml_str(bad, None).unwrap_err();
    assert!(e.to_string().contains("observer.bandwidth_rad_s"), "{e}");
    let bad = "[observer]\nbandwith_rad_s = 1.0\n";
    let e = FirmwareConfig::from_toml_str(bad, None).unwrap_err();
    assert!(e.to_string().contains("bandwith_rad_s"), "{e}");
}

#[test]
fn solver_names_parse() {
    for (name, kind) in [
        ("flight", SolverKind::Flight),
        ("newton", SolverKind::Newton),
        ("newton-spread", SolverKind::NewtonSpread),
    ] {
        let text = format!("[controller]\nsolver = \"{name}\"\n");
        let c = FirmwareConfig::from_toml_str(&text, None).unwrap();
        assert_eq!(c.controller.solver, kind, "{name}");
        // And back to the same name.
        assert!(toml::to_string(&c)
            .unwrap()
            .contains(&format!("solver = \"{name}\"")));
    }
    // The former name of the flight preset still reads, and is written back as `flight`.
    let c = FirmwareConfig::from_toml_str("[controller]\nsolver = \"lbfgs\"\n", None).unwrap();
    assert_eq!(c.controller.solver, SolverKind::Flight);
    assert!(toml::to_string(&c).unwrap().contains("solver = \"flight\""));
}

/// Keys renamed for consistent unit suffixes are refused with the new name, and every new
/// name is a key of the schema.
#[test]
fn renamed_keys_are_refused_naming_the_new_key() {
    for (old, new) in RENAMED_KEYS {
        let (table, key) = old.split_once('.').unwrap();
        let e = err(&format!("[{table}]\n{key} = 1.0\n"));
        assert_eq!(e.field, *old);
        assert!(e.to_string().contains(new), "{e}");
        let (table, key) = new.split_once('.').unwrap();
        FirmwareConfig::from_toml_str(&format!("[{table}]\n{key} = 1.0\n"), None)
            .unwrap_or_else(|e| panic!("{new}: {e}"));
    }
}

#[test]
fn unknown_fields_are_named() {
    let e = err("[controller]\nhorizn = 20\n");
    assert!(e.to_string().contains("horizn"), "{e}");
    assert_eq!(e.field, "controller.horizn", "{e}");
}

/// A complete `[vehicle]` table with one key replaced.
fn veh(line: &str) -> String {
    let key = line.split('=').next().unwrap().trim();
    let mut t = String::from("[vehicle]\n");
    for l in [
        "mass_kg = 0.63",
        "inertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]",
        "arm_m = 0.11",
        "kappa_m = 0.016",
        "f_max_n = 3.0",
    ] {
        t.push_str(if l.starts_with(key) { line } else { l });
        t.push('\n');
    }
    t
}

#[test]
fn invalid_values_name_the_field() {
    for (text, field) in [
        ("[controller]\nperiod_s = 0.0\n", "controller.period_s"),
        ("[controller]\nhorizon = 17\n", "controller.horizon"),
        ("[controller]\nq_input = [1,1,0,1,1,1]\n", "controller.q_input[2]"),
        ("[controller]\ninput_lower = [-1, -1, -1, nan, -1, -1]\n", "controller.input_lower[3]"),
        (&veh("mass_kg = -1.0"), "vehicle.mass_kg"),
        (&veh("f_max_n = 0.5"), "vehicle.f_max_n"),
        (&veh("inertia_kg_m2 = [1.0, -1.0, 1.0]"), "vehicle.inertia_kg_m2"),
        ("[vehicle]\nmass_kg = 1.0\n", "vehicle"),
        ("[structure]\nclass = \"gtr\"\nbeta = 0.0\ngamma = 0.1\n", "structure.class"),
        ("[structure]\nclass = \"pctr\"\nbeta = 0.3\n", "structure.gamma"),
        ("[failsafe]\nmocap_timeout_s = nan\n", "failsafe.mocap_timeout_s"),
        ("[fallback]\nmocap_hold_s = -0.1\n", "fallback.mocap_hold_s"),
        ("[fallback]\nmocap_hold_s = 2.0\n", "fallback.mocap_hold_s"),
        ("[reference]\nposition_m = [0, 0, 50]\n", "reference.position_m"),
        ("[mavlink]\nheartbeat_hz = 1.0\n", "mavlink.heartbeat_hz"),
        ("[px4]\nodometry_hz = 10.0\n", "px4.odometry_hz"),
        ("[px4]\nthrust_scale_n = -1.0\n", "px4.thrust_scale_n"),
        ("[px4]\nproof_of_life_s = 0.5\n", "px4.proof_of_life_s"),
        ("[px4]\nattitude_gain_per_s = [6.5, 0.0, 2.8]\n", "px4.attitude_gain_per_s[1]"),
        ("[links]\nmocap = \"carrier-pigeon:1\"\n", "links.mocap"),
        ("[security]\nmocap_source = \"not an address\"\n", "security.mocap_source"),
        ("[security]\ngcs_system_ids = []\n", "security.gcs_system_ids"),
        (
            "[[reference.schedule]]\nat_s = 5.0\nposition_m = [0,1,1]\n[[reference.schedule]]\nat_s = 1.0\nposition_m = [0,1,1]\n",
            "reference.schedule[1].at_s",
        ),
        (
            "[[reference.schedule]]\nat_s = 5.0\nposition_m = [0,1,1]\nyaw_rad = inf\n",
            "reference.schedule[0].yaw_rad",
        ),
        ("[links]\ngcs = [\"udpout:127.0.0.1:14550\", \"pigeon\"]\n", "links.gcs[1]"),
    ] {
        let e = err(text);
        assert_eq!(e.field, field, "{text}: {e}");
        assert!(e.to_string().contains(field));
    }
}

#[test]
fn load_reports_the_file() {
    let dir = std::env::temp_dir().join(format!("fahex-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.toml");
    std::fs::write(&p, "[controller]\nperiod_s = -1\n").unwrap();
    let e = FirmwareConfig::load(&p).unwrap_err();
    let s = e.to_string();
    assert!(
        s.contains("bad.toml") && s.contains("controller.period_s"),
        "{s}"
    );
    let sched = dir.join("steps.toml");
    std::fs::write(
        &sched,
        "[[schedule]]\nat_s = 15.0\nposition_m = [0.0, -1.0, 0.8]\n",
    )
    .unwrap();
    let p = dir.join("good.toml");
    std::fs::write(&p, "[reference]\nschedule_file = \"steps.toml\"\n").unwrap();
    let (c, h) = FirmwareConfig::load(&p).unwrap();
    assert_eq!(c.reference.schedule.len(), 1);
    assert_eq!(c.reference.schedule[0].position_m[1], -1.0);
    assert_ne!(h, fnv1a64(b""));
}

#[test]
fn signing_keys_parse_raw_and_hex() {
    let raw: Vec<u8> = (0..32).collect();
    assert_eq!(parse_signing_key(&raw).unwrap().to_vec(), raw);
    let hex: String = raw.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(
        parse_signing_key(format!("{hex}\n").as_bytes())
            .unwrap()
            .to_vec(),
        raw
    );
    assert!(parse_signing_key(b"short").is_err());
    assert!(parse_signing_key(&[b'z'; 64]).is_err());
}
