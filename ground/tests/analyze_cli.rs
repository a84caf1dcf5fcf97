//! `ground analyze` run as a real process.

mod common;

use std::path::PathBuf;

use common::{ground, num};
use serde_json::Value;

fn json(args: &[&str]) -> Value {
    let mut all = vec!["analyze", "--json"];
    all.extend_from_slice(args);
    common::one_line_json(&all)
}

/// A file in the system temp directory, unique to this process and test.
fn temp_file(name: &str, contents: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!("fahex-ground-{}-{name}", std::process::id()));
    std::fs::write(&path, contents).unwrap();
    path
}

#[test]
fn default_json_reports_the_table_3_2_optimum() {
    let v = json(&[]);
    for key in [
        "w_d",
        "w_dt",
        "w_dr",
        "z_q",
        "dme_axes",
        "class",
        "beta",
        "gamma",
        "hover_feasible",
        "hover_margin",
        "allocation",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert!(
        (num(&v, "w_d") / 1.43e6 - 1.0).abs() < 3.5e-3,
        "w_d {}",
        v["w_d"]
    );
    assert_eq!(v["class"], "both");
    assert_eq!(num(&v, "beta"), 0.0);
    assert!((num(&v, "gamma") - 0.8148).abs() < 1e-12);
    assert!(num(&v, "z_q").abs() < 1e-12);
    assert_eq!(v["hover_feasible"], true);
    assert!((num(&v, "hover_margin") - 1.49997).abs() < 1e-4);
    let b = v["allocation"].as_array().unwrap();
    assert_eq!(b.len(), 6);
    assert!(b.iter().all(|row| row.as_array().unwrap().len() == 6));
    // Row fz: every rotor lifts cos γ per newton.
    for x in b[2].as_array().unwrap() {
        assert!((x.as_f64().unwrap() - 0.8148f64.cos()).abs() < 1e-12);
    }
    let axes = v["dme_axes"].as_array().unwrap();
    let lengths: Vec<f64> = axes.iter().map(|a| a["length"].as_f64().unwrap()).collect();
    for (l, want) in lengths.iter().zip([60.35, 60.35, 36.77, 2.667, 2.0, 2.0]) {
        assert!((l - want).abs() < 0.01 * want, "{lengths:?}");
    }
    assert!(axes
        .iter()
        .all(|a| a["axis"].as_array().unwrap().len() == 6));
}

#[test]
fn presets_by_name() {
    let k = json(&["--vehicle", "unit", "--structure", "kaufman"]);
    assert!((num(&k, "w_d") - 5.7768).abs() < 5e-5);
    let o = json(&["--vehicle", "unit", "--structure", "okuma"]);
    assert!((num(&o, "w_d") - 2.8284).abs() < 5e-5);
    assert_eq!(o["class"], "pctr");
    let beta_p = 2.0 * ((2.0f64 / 3.0).sqrt() - (5.0f64 / 3.0).sqrt()).atan();
    assert!((num(&o, "beta") - beta_p).abs() < 1e-12);
    assert!((num(&o, "gamma") - (0.2f64).sqrt().atan()).abs() < 1e-12);
    let p = json(&["--structure", "pctr:0.3141592653589793,0"]);
    assert!((num(&p, "w_d") / 1.14e5 - 1.0).abs() < 5e-3);
    assert_eq!(p["class"], "pctr");
}

#[test]
fn files_for_vehicle_and_structure() {
    let vehicle = temp_file(
        "unit-vehicle.toml",
        "mass_kg = 1\ninertia_kg_m2 = [1, 1, 1]\narm_m = 1\nkappa_m = 0.01\nf_max_n = 1e6\n",
    );
    let a = 1.0 / 2.0f64.sqrt();
    let rotors = [
        ([0.0, 0.0, a], [0.0, 1.0, 0.0], 1),
        ([0.0, -a, 0.0], [1.0, 0.0, 0.0], -1),
        ([a, 0.0, 0.0], [0.0, 0.0, 1.0], 1),
        ([0.0, 0.0, -a], [0.0, 1.0, 0.0], -1),
        ([0.0, a, 0.0], [1.0, 0.0, 0.0], 1),
        ([-a, 0.0, 0.0], [0.0, 0.0, 1.0], -1),
    ];
    let mut text = String::new();
    for (p, t, s) in rotors {
        text += &format!("[[rotors]]\npos = {p:?}\naxis = {t:?}\nspin = {s}\n");
    }
    let structure = temp_file("okuma.toml", &text);
    let v = json(&[
        "--vehicle",
        vehicle.to_str().unwrap(),
        "--structure",
        structure.to_str().unwrap(),
    ]);
    let preset = json(&["--vehicle", "unit", "--structure", "okuma"]);
    assert_eq!(v["class"], "pctr");
    assert!((num(&v, "w_d") - num(&preset, "w_d")).abs() < 1e-12);
    let class_file = temp_file(
        "class.toml",
        "class = \"sctr\"\nbeta = 0.0\ngamma = 0.8148\n",
    );
    let c = json(&["--structure", class_file.to_str().unwrap()]);
    assert_eq!(c, json(&[]));
    for f in [vehicle, structure, class_file] {
        let _ = std::fs::remove_file(f);
    }
}

fn assert_input_error(args: &[&str], expected_prefix: &str) {
    let out = ground(args);
    assert_eq!(out.status.code(), Some(2), "status for {args:?}");
    assert!(out.stdout.is_empty());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.starts_with(expected_prefix), "{err}");
}

#[test]
fn invalid_files_and_values_exit_2_naming_the_field() {
    let bad = temp_file(
        "bad-vehicle.toml",
        "mass_kg = -0.63\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\narm_m = 0.11\nkappa_m = 0.016\nf_max_n = 3\n",
    );
    let path = bad.to_str().unwrap();
    assert_input_error(
        &["analyze", "--vehicle", path],
        &format!("error: {path}: field `mass_kg`: must be positive"),
    );
    let unknown = temp_file(
        "unknown-field.toml",
        "class = \"sctr\"\nbeta = 0\ngamma = 0.5\ncolour = \"red\"\n",
    );
    let upath = unknown.to_str().unwrap();
    assert_input_error(
        &["analyze", "--structure", upath],
        &format!("error: {upath}: field `colour`: unknown field"),
    );
    assert_input_error(
        &["analyze", "--structure", "sctr:2,0"],
        "error: --structure: field `beta`: must lie strictly between",
    );
    assert_input_error(
        &["analyze", "--structure", "pctr:x,y"],
        "error: --structure: `pctr:x,y`: expected pctr:BETA,GAMMA",
    );
    assert_input_error(
        &["analyze", "--vehicle", "/nonexistent/fahex.toml"],
        "error: /nonexistent/fahex.toml: cannot read",
    );
    for f in [bad, unknown] {
        let _ = std::fs::remove_file(f);
    }
}

#[test]
fn help_works() {
    let out = ground(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("analyze"), "{text}");
    let out = ground(&["analyze", "--help"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for opt in ["--vehicle", "--structure", "--json"] {
        assert!(text.contains(opt), "{text}");
    }
}

#[test]
fn human_report_has_every_section() {
    let out = ground(&["analyze", "--vehicle", "unit", "--structure", "okuma"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "allocation matrix B",
        "w_d  = 2.8284",
        "w_dt",
        "w_dr",
        "DME principal axes",
        "z_q",
        "class pctr",
        "beta  = -0.886077 rad",
        "gamma = 0.420534 rad",
        "hover (level): feasible",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    assert!(!text.contains("-0.0000 "), "{text}");
}

/// `rotor_loss` in the JSON: one object per rotor of the default vehicle's structure, with the
/// opposite rotor to stop and 1.82 × the weight left with zero torque.
#[test]
fn json_reports_every_single_rotor_loss() {
    let v = json(&["--structure", "sctr:0,0.4234"]);
    let losses = v["rotor_loss"].as_array().expect("rotor_loss is an array");
    assert_eq!(losses.len(), 6);
    for (i, l) in losses.iter().enumerate() {
        assert_eq!(l["rotor"], (i + 1) as u64);
        assert!((num(l, "margin") - 1.8164).abs() < 1e-3, "{l}");
        assert_eq!(l["must_stop"], serde_json::json!([(i + 3) % 6 + 1]));
        assert_eq!(l["torque_rank"], 2);
        assert!((num(l, "force_tilt_rad").to_degrees() - 12.70).abs() < 0.01);
    }
}
