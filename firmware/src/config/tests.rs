use super::*;
use fahex_core::config::schema;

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

/// The keys of deploy/vehicle.toml that describe one installation, not the defaults: the
/// links, who may talk to the vehicle, the parameter store, and the seed experiment's
/// schedule.
const DEPLOYMENT_KEYS: &[&str] = &[
    "links.autopilot",
    "links.gcs",
    "links.param_file",
    "security.mocap_source",
    "security.gcs_system_ids",
    "security.signing_key_file",
    "reference.schedule",
];

/// Every key deploy/vehicle.toml writes (but the installation's own) holds the default, so the
/// file documents what runs; every section of the declaration stands in it.
#[test]
fn the_shipped_file_states_the_defaults() {
    let text = include_str!("../../deploy/vehicle.toml");
    FirmwareConfig::from_toml_str(text, None).unwrap();
    let file: toml::Value = toml::from_str(text).unwrap();
    let defaults = toml::Value::try_from(FirmwareConfig::default()).unwrap();
    let written = leaves(&file, false);
    assert!(written.len() > 60, "{}", written.len());
    for (path, value) in &written {
        if DEPLOYMENT_KEYS.contains(&path.as_str()) {
            continue;
        }
        let default = path
            .split('.')
            .try_fold(&defaults, |v, k| v.get(k))
            .unwrap_or_else(|| panic!("{path} has no default"));
        // Integers and floats alike (`1` for `1.0`), NaN-free.
        let same = match (value, default) {
            (toml::Value::Integer(a), toml::Value::Float(b)) => *a as f64 == *b,
            (a, b) => a == b,
        };
        assert!(same, "{path} = {value} in vehicle.toml, default {default}");
    }
    for section in schema()["properties"].as_object().unwrap().keys() {
        assert!(file.get(section).is_some(), "[{section}] missing");
    }
}

/// The declaration is complete: every key has a description (its doc comment) and every
/// number a unit; the declared horizons are the compiled ones.
#[test]
fn every_setting_is_declared_with_doc_and_unit() {
    let root = schema();
    let mut missing = Vec::new();
    fn walk(
        root: &serde_json::Value,
        s: &serde_json::Value,
        path: &str,
        missing: &mut Vec<String>,
    ) {
        let defs = &root["$defs"];
        let resolve = |s| schema::resolve(defs, s);
        let r = resolve(s);
        let Some(props) = r.get("properties").and_then(|p| p.as_object()) else {
            return;
        };
        for (k, p) in props {
            let sub = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            let pr = resolve(p);
            if p.get("description").is_none() && pr.get("description").is_none() {
                missing.push(format!("{sub}: no description"));
            }
            if path.is_empty() {
                walk(root, p, &sub, missing);
                continue;
            }
            let numeric = fahex_core::config::schema::unit_at(root, &sub);
            let ty = pr.get("type").map(|t| t.to_string()).unwrap_or_default();
            let items_number = pr
                .get("items")
                .and_then(|i| i.get("type"))
                .is_some_and(|t| t.to_string().contains("number"));
            if (ty.contains("number") || items_number) && numeric.is_none() {
                missing.push(format!("{sub}: no unit"));
            }
            walk(root, p, &sub, missing);
            if let Some(items) = pr.get("items") {
                walk(root, items, &format!("{sub}[]"), missing);
            }
        }
    }
    walk(root, root, "", &mut missing);
    assert!(missing.is_empty(), "{missing:#?}");
    let horizons: Vec<usize> = schema::property(root, "controller.horizon").unwrap()["enum"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(horizons, SUPPORTED_HORIZONS);
}

/// Each declared bound is enforced at its path: every number of the default configuration,
/// set just outside its range (or to NaN, or to an infinity where that is not a value), is
/// refused naming exactly that key.
#[test]
fn each_declared_range_refuses_at_its_path() {
    let root = schema();
    let defaults = toml::Value::try_from(FirmwareConfig::default()).unwrap();
    let numbers: Vec<String> = leaves(&defaults, true)
        .into_iter()
        .filter(|(_, v)| v.is_float() || v.is_integer())
        .map(|(p, _)| p)
        .collect();
    assert!(numbers.len() > 100, "{}", numbers.len());
    let mut checked = 0;
    for path in &numbers {
        let s = schema::property(root, path).unwrap_or_else(|| panic!("{path} undeclared"));
        let integer = s["type"] == "integer";
        let mut bad = Vec::new();
        if let Some(l) = s.get("exclusiveMinimum").and_then(|v| v.as_f64()) {
            bad.push(l);
        } else if let Some(l) = s.get("minimum").and_then(|v| v.as_f64()) {
            // Below an unsigned integer's 0 is a type error, named by serde.
            bad.push(l - 1.0);
        }
        if let Some(h) = s.get("exclusiveMaximum").and_then(|v| v.as_f64()) {
            bad.push(h);
        } else if let Some(h) = s.get("maximum").and_then(|v| v.as_f64()) {
            bad.push(h + 1.0);
        }
        if !integer {
            bad.push(f64::NAN);
            if s.get("infinite").is_none() {
                bad.push(f64::INFINITY);
            }
        }
        for x in bad {
            let mut v = defaults.clone();
            let slot = path_mut(&mut v, path).unwrap();
            *slot = if integer {
                toml::Value::Integer(x as i64)
            } else {
                toml::Value::Float(x)
            };
            let text = toml::to_string(&v).unwrap();
            let e = FirmwareConfig::from_toml_str(&text, None).unwrap_err();
            assert_eq!(&e.field, path, "{path} = {x}: {e}");
            checked += 1;
        }
    }
    assert!(checked > 200, "{checked}");
}

/// The values of a TOML document by their paths (`section.key`, with `[i]` for array elements
/// when `elements`).
fn leaves(doc: &toml::Value, elements: bool) -> Vec<(String, toml::Value)> {
    fn walk(v: &toml::Value, path: String, elements: bool, out: &mut Vec<(String, toml::Value)>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let sub = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(v, sub, elements, out);
                }
            }
            toml::Value::Array(a) if elements => {
                for (i, v) in a.iter().enumerate() {
                    walk(v, format!("{path}[{i}]"), elements, out);
                }
            }
            v => out.push((path, v.clone())),
        }
    }
    let mut out = Vec::new();
    walk(doc, String::new(), elements, &mut out);
    out
}

fn path_mut<'a>(v: &'a mut toml::Value, path: &str) -> Option<&'a mut toml::Value> {
    let mut v = v;
    for (key, index) in schema::path_parts(path) {
        v = v.get_mut(key)?;
        if let Some(i) = index {
            v = v.get_mut(i)?;
        }
    }
    Some(v)
}

/// docs/configuration.md is the reference the declaration writes.
#[test]
fn the_configuration_reference_is_current() {
    let doc = include_str!("../../../docs/configuration.md");
    assert!(
        doc == reference::markdown(),
        "docs/configuration.md is stale: run `cargo run -p fahex-firmware -- \
         --print-config-reference > docs/configuration.md`"
    );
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
