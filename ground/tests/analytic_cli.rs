//! `ground design analytic`, `ground plot dmm` and `ground simulate analytic` run as real
//! processes: JSON values against the seed's numbers, PNG files written, bad arguments → exit 2
//! with a one-line message naming the option or field.

mod common;

use std::path::PathBuf;

use common::{ground, num, one_line_json as json};

/// A fresh directory for this process and test.
fn temp_dir(name: &str) -> PathBuf {
    common::fresh_dir("fahex-ground", name)
}

/// Checks the PNG signature and IHDR and returns the image size.
fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.len() > 1000,
        "{} is only {} bytes",
        path.display(),
        bytes.len()
    );
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

fn assert_input_error(args: &[&str], names: &str) {
    let out = ground(args);
    assert_eq!(out.status.code(), Some(2), "status for {args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "one line for {args:?}: {err}"
    );
    assert!(
        err.contains(names),
        "{args:?}: `{err}` does not name {names}"
    );
    assert!(out.stdout.is_empty());
}

/// The rotation vector of R_x(π/8) R_y(π/10) (Simulations 4A/4B).
fn sim4_rotvec() -> String {
    let (a, b) = (std::f64::consts::PI / 8.0, std::f64::consts::PI / 10.0);
    let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
    // R = Rx(a)·Ry(b)
    let r = [
        [cb, 0.0, sb],
        [sa * sb, ca, -sa * cb],
        [-ca * sb, sa, ca * cb],
    ];
    let th = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).acos();
    let k = th / (2.0 * th.sin());
    let w = [
        k * (r[2][1] - r[1][2]),
        k * (r[0][2] - r[2][0]),
        k * (r[1][0] - r[0][1]),
    ];
    format!("{},{},{}", w[0], w[1], w[2])
}

#[test]
fn design_analytic_json_is_the_table_3_2_optimum() {
    let v = json(&["design", "analytic", "--json"]);
    assert_eq!(v["class"], "both");
    assert!(num(&v, "beta").abs() < 1e-4);
    assert!((num(&v, "gamma") - 0.8148).abs() < 1e-4);
    assert!((num(&v, "w_d") / 1.43e6 - 1.0).abs() < 3.5e-3);
    assert_eq!(v["on_boundary"], true);
    let g = v["gamma_gamma_t"].as_array().unwrap();
    assert_eq!(g.len(), 6);
    let root = [2.0, 2.0, 2.667, 60.35, 60.35, 36.77];
    for (i, row) in g.iter().enumerate() {
        let row = row.as_array().unwrap();
        assert_eq!(row.len(), 6);
        for (j, x) in row.iter().enumerate() {
            let x = x.as_f64().unwrap();
            if i == j {
                assert!(
                    (x.sqrt() - root[i]).abs() < 0.005 * root[i],
                    "({i},{i}) = {x}"
                );
            } else {
                assert!(x.abs() < 1e-9, "({i},{j}) = {x}");
            }
        }
    }
    let fams = v["families"].as_array().unwrap();
    assert_eq!(fams.len(), 2);
    assert_eq!(fams[0]["class"], "sctr");
    assert_eq!(fams[1]["class"], "pctr");
    // One family only.
    let p = json(&["design", "analytic", "--family", "pctr", "--json"]);
    assert_eq!(p["families"].as_array().unwrap().len(), 1);
    assert!((num(&p, "gamma") - 0.8148).abs() < 1e-4);
}

#[test]
fn design_analytic_report_and_vehicle_errors() {
    let out = ground(&["design", "analytic"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("optimum: class both"), "{text}");
    assert!(text.contains("gamma = 0.814819"), "{text}");

    let dir = temp_dir("design-vehicle");
    let weak = dir.join("weak.toml");
    std::fs::write(&weak, "mass_kg = 0.63\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\narm_m = 0.11\nkappa_m = 0.016\nf_max_n = 1.0\n").unwrap();
    assert_input_error(
        &["design", "analytic", "--vehicle", weak.to_str().unwrap()],
        "--vehicle",
    );
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "mass_kg = -1\ninertia_kg_m2 = [1, 1, 1]\narm_m = 1\nkappa_m = 0.01\nf_max_n = 10\n",
    )
    .unwrap();
    assert_input_error(
        &["design", "analytic", "--vehicle", bad.to_str().unwrap()],
        "mass_kg",
    );
    assert_input_error(
        &["design", "analytic", "--vehicle", "/nonexistent/v.toml"],
        "/nonexistent/v.toml",
    );
    assert_eq!(
        ground(&["design", "analytic", "--family", "x"])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn plot_dmm_writes_a_png() {
    let dir = temp_dir("plot-dmm");
    let path = dir.join("sub").join("dmm.png");
    let out = ground(&[
        "plot",
        "dmm",
        "--resolution",
        "24",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(png_size(&path), (1500, 640));
    assert_input_error(
        &[
            "plot",
            "dmm",
            "--resolution",
            "3",
            "--out",
            path.to_str().unwrap(),
        ],
        "--resolution",
    );
}

#[test]
fn simulate_analytic_reproduces_4a_and_4b() {
    let rv = sim4_rotvec();
    for (structure, value, name) in [
        ("sctr:0,0.8148", 5.7476, "4a"),
        ("pctr:0.3141592653589793,0", 6.9937, "4b"),
    ] {
        let dir = temp_dir(&format!("sim-{name}"));
        let v = json(&[
            "simulate",
            "analytic",
            "--structure",
            structure,
            "--p",
            "1,2,-0.5",
            "--rotvec",
            &rv,
            "--twist",
            "2,0,0.5,0,0,0",
            "--mu",
            "0.1",
            "--duration",
            "8",
            "--step",
            "2e-3",
            "--out",
            dir.to_str().unwrap(),
            "--json",
        ]);
        let u = num(&v, "value");
        let j = num(&v, "cost");
        assert!((u - value).abs() < 1e-3, "{name}: U = {u}");
        assert!((j / u - 1.0).abs() < 0.005, "{name}: J = {j}, U = {u}");
        assert!(num(&v, "final_q_norm") < 1e-4);
        let plot = PathBuf::from(v["plot"].as_str().unwrap());
        assert_eq!(plot, dir.join("simulate_analytic.png"));
        assert_eq!(png_size(&plot), (1000, 1050));
    }
}

#[test]
fn simulate_analytic_bad_arguments_exit_2() {
    let dir = temp_dir("sim-bad");
    let d = dir.to_str().unwrap();
    let base = |over: &[(&str, &str)]| {
        let mut a: Vec<(&str, String)> = vec![
            ("--structure", "sctr:0,0.8148".into()),
            ("--p", "1,2,-0.5".into()),
            ("--rotvec", "0.1,0,0".into()),
            ("--twist", "0,0,0,0,0,0".into()),
            ("--mu", "0.1".into()),
            ("--out", d.into()),
        ];
        for (k, v) in over {
            a.iter_mut().find(|(n, _)| n == k).unwrap().1 = v.to_string();
        }
        let mut out = vec!["simulate".to_string(), "analytic".to_string()];
        for (k, v) in a {
            out.push(k.to_string());
            out.push(v);
        }
        out
    };
    let run = |over: &[(&str, &str)], names: &str| {
        let args = base(over);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_input_error(&refs, names);
    };
    run(&[("--mu", "-1")], "--mu");
    run(&[("--mu", "0")], "--mu");
    run(&[("--p", "1,2")], "--p");
    run(&[("--rotvec", "a,b,c")], "--rotvec");
    run(&[("--twist", "1,2,3,4,5")], "--twist");
    run(&[("--twist", "1,2,3,4,5,inf")], "--twist");
    run(&[("--structure", "sctr:0,0")], "--structure");
    run(&[("--structure", "sctr:2,0")], "--structure");
    assert_eq!(
        ground(&["simulate", "analytic", "--p", "1,2,3"])
            .status
            .code(),
        Some(2)
    );
    let out = ground(&[
        "simulate",
        "analytic",
        "--structure",
        "sctr:0,0.8148",
        "--p",
        "0,0,0",
        "--rotvec",
        "0,0,0",
        "--twist",
        "0,0,0,0,0,0",
        "--mu",
        "0.1",
        "--step",
        "-1",
        "--out",
        d,
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn every_new_command_has_help() {
    for args in [
        &["design", "--help"][..],
        &["design", "analytic", "--help"],
        &["plot", "--help"],
        &["plot", "dmm", "--help"],
        &["simulate", "--help"],
        &["simulate", "analytic", "--help"],
    ] {
        let out = ground(args);
        assert!(out.status.success(), "{args:?}");
        let text = String::from_utf8(out.stdout).unwrap();
        assert!(text.contains("Usage:"), "{args:?}: {text}");
    }
}
