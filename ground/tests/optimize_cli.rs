//! `ground optimize`, `ground export px4` and `ground plot` run as real processes, chained the
//! way a designer uses them.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{ground, ok};
use serde_json::Value;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fahex-ground-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn is_png(path: &Path) -> bool {
    let bytes = std::fs::read(path).unwrap_or_default();
    bytes.len() > 5000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

#[test]
fn optimize_then_analyze_export_and_plot_the_result() {
    let dir = temp_dir("workflow");
    let d = dir.to_str().unwrap();
    let text = ok(&ground(&[
        "optimize",
        "--class",
        "sctr",
        "--task",
        "lift",
        "--particles",
        "4",
        "--iterations",
        "2",
        "--polish-evaluations",
        "10",
        "--seed",
        "3",
        "--out",
        d,
        "--json",
    ]));
    assert_eq!(text.lines().count(), 1);
    let v: Value = serde_json::from_str(&text).unwrap();
    for key in [
        "class",
        "beta",
        "gamma",
        "cost",
        "per_state_costs",
        "w_d",
        "evaluations",
        "wall_s",
        "solves",
        "solves_per_s",
        "status",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(v["class"], "sctr");
    assert_eq!(v["status"], "complete");
    assert_eq!(v["per_state_costs"].as_array().unwrap().len(), 21);
    let file: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("optimum.json")).unwrap()).unwrap();
    assert_eq!(file["cost"], v["cost"]);

    // The structure file loads in `ground analyze` and is the optimum's structure.
    let s = dir.join("structure.toml");
    let a: Value = serde_json::from_str(&ok(&ground(&[
        "analyze",
        "--json",
        "--structure",
        s.to_str().unwrap(),
    ])))
    .unwrap();
    let w_d = v["w_d"].as_f64().unwrap();
    assert!((a["w_d"].as_f64().unwrap() - w_d).abs() <= 1e-9 * w_d);
    assert_eq!(a["hover_feasible"], true);

    // PX4 parameters of the same file.
    let params = ok(&ground(&["export", "px4", s.to_str().unwrap()]));
    assert!(params.contains("\tCA_ROTOR_COUNT\t6\t6\n"), "{params}");
    assert_eq!(
        params.lines().filter(|l| l.contains("CA_ROTOR5_")).count(),
        8
    );
    // With the parameters for flight under the companion, unless only the geometry is asked.
    assert!(params.contains("\tEKF2_EV_CTRL\t11\t6\n"), "{params}");
    let geometry = ok(&ground(&[
        "export",
        "px4",
        s.to_str().unwrap(),
        "--geometry-only",
    ]));
    assert!(!geometry.contains("EKF2_"), "{geometry}");

    // All four figures from the output directory.
    let listed = ok(&ground(&["plot", "all", d, "--samples", "3"]));
    for f in [
        "structure.png",
        "dme.png",
        "trajectories.png",
        "convergence.png",
    ] {
        assert!(is_png(&dir.join(f)), "{f}");
        assert!(listed.contains(f), "{listed}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn gtr_output_is_an_explicit_rotor_file() {
    let dir = temp_dir("gtr");
    let d = dir.to_str().unwrap();
    let v: Value = serde_json::from_str(&ok(&ground(&[
        "optimize",
        "--class",
        "gtr",
        "--task",
        "lift",
        "--particles",
        "2",
        "--iterations",
        "1",
        "--no-polish",
        "--start",
        "pctr:0.05,0.02",
        "--out",
        d,
        "--json",
    ])))
    .unwrap();
    assert_eq!(v["betas"].as_array().unwrap().len(), 6);
    assert!(v.get("beta").is_none());
    let toml = std::fs::read_to_string(dir.join("structure.toml")).unwrap();
    assert_eq!(toml.matches("[[rotors]]").count(), 6);
    let a: Value = serde_json::from_str(&ok(&ground(&[
        "analyze",
        "--json",
        "--structure",
        dir.join("structure.toml").to_str().unwrap(),
    ])))
    .unwrap();
    let w_d = v["w_d"].as_f64().unwrap();
    assert!((a["w_d"].as_f64().unwrap() - w_d).abs() <= 1e-9 * w_d);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn ctrl_c_leaves_the_best_so_far_written() {
    let dir = temp_dir("sigint");
    let child = Command::new(env!("CARGO_BIN_EXE_ground"))
        .args([
            "optimize",
            "--task",
            "lift",
            "--particles",
            "3",
            "--iterations",
            "100000",
            "--out",
            dir.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let history = dir.join("history.json");
    let start = Instant::now();
    while !history.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no checkpoint written"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("interrupted"));
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("optimum.json")).unwrap()).unwrap();
    assert_eq!(v["status"], "interrupted");
    assert!(v["cost"].as_f64().unwrap().is_finite());
    assert!(v["iterations"].as_u64().unwrap() < 100000);
    assert!(dir.join("structure.toml").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_options_name_the_option() {
    for (args, needle) in [
        (vec!["optimize", "--n", "7"], "--n"),
        (vec!["optimize", "--t=-1"], "--t"),
        (
            vec!["optimize", "--task", "/nonexistent/task.toml"],
            "task.toml",
        ),
        (
            vec!["optimize", "--class", "sctr", "--start", "pctr:0.1,0.1"],
            "--start",
        ),
        (vec!["optimize", "--beta-range", "0.5,0.1"], "LO < HI"),
        (
            vec!["export", "px4", "kaufman", "--ev-delay-ms", "500"],
            "--ev-delay-ms",
        ),
        (
            vec!["export", "px4", "kaufman", "--mav-instance", "3"],
            "--mav-instance",
        ),
    ] {
        let out = ground(&args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn standalone_figures() {
    let dir = temp_dir("figs");
    std::fs::create_dir_all(&dir).unwrap();
    let f = |n: &str| dir.join(n).to_str().unwrap().to_owned();
    ok(&ground(&[
        "plot",
        "structure",
        "--structure",
        "pctr:0.45,0.14",
        "--out",
        &f("s.png"),
    ]));
    ok(&ground(&[
        "plot",
        "dme",
        "--structure",
        "pctr:0.18,0.056",
        "--structure",
        "sctr:0,0.8148",
        "--out",
        &f("d.png"),
    ]));
    ok(&ground(&[
        "plot",
        "trajectories",
        "--structure",
        "sctr:0.04,-0.45",
        "--task",
        "manipulation",
        "--n",
        "10",
        "--t",
        "1",
        "--samples",
        "3",
        "--out",
        &f("t.png"),
    ]));
    for n in ["s.png", "d.png", "t.png"] {
        assert!(is_png(&dir.join(n)), "{n}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--fail-safe`: on a 1.05 kg vehicle the best manipulation design leaves only 1.05 × the
/// weight of zero-torque thrust when a rotor is lost; with the constraint the optimum keeps at
/// least 1.1 ×, and pays for it in the task value.
#[test]
fn fail_safe_constraint_binds_on_a_heavy_vehicle() {
    let dir = temp_dir("failsafe");
    std::fs::create_dir_all(&dir).unwrap();
    let vehicle = dir.join("v105.toml");
    std::fs::write(
        &vehicle,
        "mass_kg = 1.05\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\narm_m = 0.11\n\
         kappa_m = 0.016\nf_max_n = 3.0\n",
    )
    .unwrap();
    let run = |fail_safe: bool| -> Value {
        let out = dir.join(if fail_safe { "fs" } else { "free" });
        let mut args = vec![
            "optimize",
            "--class",
            "sctr",
            "--task",
            "manipulation",
            "--vehicle",
            vehicle.to_str().unwrap(),
            "--particles",
            "6",
            "--iterations",
            "4",
            "--polish-evaluations",
            "30",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ];
        if fail_safe {
            args.push("--fail-safe");
        }
        serde_json::from_str(&ok(&ground(&args))).unwrap()
    };
    let free = run(false);
    let safe = run(true);
    let margin = |v: &Value| v["rotor_loss_margin"].as_f64().unwrap();
    assert!(margin(&free) < 1.1, "{free}");
    assert!(free["fail_safe_margin"].is_null());
    assert!(margin(&safe) >= 1.1 - 1e-9, "{safe}");
    assert_eq!(safe["fail_safe_margin"], 1.1);
    assert!(safe["rejected"].as_u64().unwrap() > free["rejected"].as_u64().unwrap());
    // The constraint cuts off the unconstrained optimum: the value can only get worse.
    assert!(
        safe["cost"].as_f64().unwrap() > free["cost"].as_f64().unwrap(),
        "{} vs {}",
        safe["cost"],
        free["cost"]
    );
}
