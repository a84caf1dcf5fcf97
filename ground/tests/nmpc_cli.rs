//! `ground nmpc` run as a binary.

mod common;

use common::{ground_text, json_of_run as json};

/// A fresh directory for one test's files (`tag` and the process id).
fn scratch_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn solve_prints_inputs_and_trajectory() {
    let v = json(&[
        "nmpc",
        "solve",
        "--p",
        "1,0.5,0",
        "--rotvec",
        "0.3,-0.2,0.1",
        "--twist",
        "0.1,0,0,0,0.2,0",
        "--n",
        "10",
        "--t",
        "0.1",
        "--g",
        "9.8",
        "--ub",
        "1,1,inf,0.3,0.3,0.3",
        "--lb=-1,-1,0,-0.3,-0.3,-0.3",
        "--json",
    ]);
    assert_eq!(v["status"], "converged");
    assert!(v["cost"].as_f64().unwrap() > 0.0);
    let u = v["u"].as_array().unwrap();
    assert_eq!(u.len(), 10);
    for row in u {
        let r: Vec<f64> = row
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(r.len(), 6);
        assert!(r[0].abs() <= 1.0 && r[2] >= 0.0 && r[3].abs() <= 0.3);
    }
    let pred = v["predicted"].as_array().unwrap();
    assert_eq!(pred.len(), 10);
    // The initial rotation vector is recovered through the Cayley parameter.
    let rv: Vec<f64> = pred[0]["rotvec"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!((rv[0] - 0.3).abs() < 0.05 && (rv[1] + 0.2).abs() < 0.05);
    // The physical twist goes in, the Cayley twist (about half of it) is what the state holds.
    let tc = v["initial_twist_cayley"].as_array().unwrap();
    assert!((tc[0].as_f64().unwrap() - 0.05).abs() < 1e-3);
}

#[test]
fn solve_text_output_and_horizons() {
    for n in ["10", "20", "40"] {
        let (code, out, err) =
            ground_text(&["nmpc", "solve", "--p", "2,0,0", "--n", n, "--t", "0.1"]);
        assert_eq!(code, 0, "{err}");
        assert!(out.contains("status: converged"), "{out}");
        assert!(out.contains("cost:") && out.contains("iterations:"));
    }
}

#[test]
fn bad_values_exit_with_status_2_and_name_the_option() {
    let (code, _, err) = ground_text(&["nmpc", "solve", "--n", "15"]);
    assert_eq!(code, 2);
    assert!(err.contains("--n"), "{err}");
    let (code, _, err) = ground_text(&["nmpc", "solve", "--p", "1,2"]);
    assert_eq!(code, 2);
    assert!(err.contains("--p"), "{err}");
    let (code, _, err) = ground_text(&["nmpc", "solve", "--twist", "1,2,3,4,5,x"]);
    assert_eq!(code, 2);
    assert!(err.contains("--twist"), "{err}");
    let (code, _, err) = ground_text(&["nmpc", "solve", "--rotvec", "3.14159265358979,0,0"]);
    assert_eq!(code, 2);
    assert!(err.contains("initial state"), "{err}");
    let (code, _, err) = ground_text(&[
        "nmpc",
        "solve",
        "--ub",
        "1,1,1,1,1,1",
        "--lb",
        "2,2,2,2,2,2",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("--lb/--ub"), "{err}");
    let (code, _, _) = ground_text(&["nmpc", "closed-loop", "--scenario", "5c"]);
    assert_eq!(code, 2);
}

#[test]
fn closed_loop_5b_parallel_reproduces_the_seed() {
    let v = json(&["nmpc", "closed-loop", "--scenario", "5b-parallel", "--json"]);
    let cost = v["input_cost"].as_f64().unwrap();
    assert!((cost - 74.81).abs() < 0.005, "{cost}");
    assert!(v["final_psi_norm"].as_f64().unwrap() < 1e-3);
    for key in ["min", "median", "mean", "max", "first"] {
        assert!(v["solve_s"][key].as_f64().unwrap() > 0.0, "{key}");
    }
    assert!(v["iterations_mean"].as_f64().unwrap() >= 1.0);
}

#[test]
fn closed_loop_5a_and_5b_converge_and_write_csv() {
    let dir = scratch_dir("fahex-nmpc-cli");
    let csv = dir.join("5a.csv");
    let v = json(&[
        "nmpc",
        "closed-loop",
        "--scenario",
        "5a",
        "--steps",
        "400",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
        "--out",
        dir.join("plots").to_str().unwrap(),
    ]);
    assert!(v["final_psi_norm"].as_f64().unwrap() < 1e-2);
    assert!(v["max_bound_excess"].as_f64().unwrap() < 0.1);
    // Every period converged to the default tolerance (1e-6), up to a flat-cost stop.
    assert_eq!(v["not_converged"], 0);
    let pg = v["max_converged_pg"].as_f64().unwrap();
    assert!(pg > 0.0 && pg < 1e-5, "{pg}");
    // Also in the Newton configuration, where inputs leave their bounds within a solve.
    let nv = json(&[
        "nmpc",
        "closed-loop",
        "--scenario",
        "5a",
        "--n",
        "40",
        "--t",
        "0.1",
        "--steps",
        "60",
        "--solver",
        "newton",
        "--json",
    ]);
    assert_eq!(nv["not_converged"], 0);
    let pg = nv["max_converged_pg"].as_f64().unwrap();
    assert!(pg > 0.0 && pg < 1e-5, "Newton: {pg}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 401);
    assert!(text.starts_with("k,time_s,px"));
    // Figs. 5.3-5.5 (and the solve time) as PNG files named in the JSON.
    let plots = v["plots"].as_object().unwrap();
    for kind in ["pose", "cayley", "input", "accel", "solve_time"] {
        let path = std::path::PathBuf::from(plots[kind].as_str().unwrap());
        assert_eq!(path, dir.join("plots").join(format!("5a_{kind}.png")));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{kind}");
        assert!(bytes.len() > 10_000, "{kind}: {} bytes", bytes.len());
    }
    let v = json(&[
        "nmpc",
        "closed-loop",
        "--scenario",
        "5b",
        "--n",
        "10",
        "--t",
        "0.1",
        "--json",
    ]);
    assert!(v["final_psi_norm"].as_f64().unwrap() < 1e-3);
    assert_eq!(v["n"], 10);
    assert!(v["max_bound_excess"].is_null());
    assert!(v["plots"].as_object().unwrap().is_empty());
    let (code, out, _) = ground_text(&["nmpc", "closed-loop", "--scenario", "5b", "--steps", "50"]);
    assert_eq!(code, 0);
    assert!(out.contains("input_cost:") && out.contains("solve_ms:"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_nmpc_prints_the_seven_settings_of_table_5_1() {
    let (code, out, err) = ground_text(&[
        "bench",
        "nmpc",
        "--json",
        "--periods",
        "2",
        "--repeats",
        "1",
    ]);
    assert_eq!(code, 0, "stderr: {err}");
    // Progress goes to stderr, one line per run.
    assert_eq!(err.lines().count(), 14, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let rows = v["rows"].as_array().unwrap();
    let settings: Vec<(String, u64, f64)> = rows
        .iter()
        .map(|r| {
            (
                r["scenario"].as_str().unwrap().to_string(),
                r["n"].as_u64().unwrap(),
                r["t"].as_f64().unwrap(),
            )
        })
        .collect();
    let expected = [
        ("5A", 10, 0.1),
        ("5A", 20, 0.05),
        ("5A", 20, 0.1),
        ("5A", 40, 0.1),
        ("5B", 20, 0.05),
        ("5B", 20, 0.1),
        ("5B", 40, 0.1),
    ];
    assert_eq!(settings.len(), expected.len());
    for ((s, n, t), (es, en, et)) in settings.iter().zip(expected) {
        assert_eq!((s.as_str(), *n), (es, en));
        assert!((t - et).abs() < 1e-12);
    }
    for r in rows {
        let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
        let (min, median, max) = (f("min_s"), f("median_s"), f("max_s"));
        assert!(0.0 < min && min <= median && median <= max, "{r}");
        assert!(f("baseline_median_s") > 0.0);
        let ratio = f("ratio");
        assert!(ratio.is_finite() && ratio > 0.0, "{r}");
        assert!((ratio - f("baseline_median_s") / median).abs() <= 1e-9 * ratio);
        assert!(f("iterations") >= 0.0 && f("first_s") > 0.0);
        assert!(
            f("max_converged_pg") < 1e-5 && f("baseline_max_converged_pg") < 1e-5,
            "{r}"
        );
        assert_eq!(r["periods"], 2);
    }
    assert!(v["workspace_bytes"]["n20"].as_u64().unwrap() > 0);
    assert_eq!(
        (v["repeats"].as_u64(), v["retime"].as_u64()),
        (Some(1), Some(10))
    );
    let (code, _, err) = ground_text(&["bench", "nmpc", "--periods", "1"]);
    assert_eq!(code, 2);
    assert!(err.contains("--periods"), "{err}");
}

/// The seed's tilting value 46.03 is what its solver gives when stopped early: the
/// seed-faithful configuration capped at four iterations per period lands next to it, while the
/// converged run gives 62.72.
#[test]
fn closed_loop_5b_stopped_early_matches_the_seed_tilting_value() {
    let capped = json(&[
        "nmpc",
        "closed-loop",
        "--scenario",
        "5b",
        "--solver",
        "seed-faithful",
        "--max-iter",
        "4",
        "--json",
    ]);
    let cost = capped["input_cost"].as_f64().unwrap();
    assert!((cost - 46.03).abs() < 2.0, "{cost}");
    assert!(capped["not_converged"].as_u64().unwrap() > 0);
    let converged = json(&["nmpc", "closed-loop", "--scenario", "5b", "--json"]);
    let full = converged["input_cost"].as_f64().unwrap();
    assert!((full - 62.72).abs() < 0.01, "{full}");
    assert_eq!(converged["not_converged"], 0);
    let (code, _, err) =
        ground_text(&["nmpc", "closed-loop", "--scenario", "5b", "--max-iter", "0"]);
    assert_eq!(code, 2);
    assert!(err.contains("--max-iter"), "{err}");
}

/// The per-period records of `--json` and `--csv` describe the same run as the summary: the
/// summary's statistics recomputed from them agree, and the two files agree row by row.
#[test]
fn closed_loop_periods_agree_with_the_summary_and_the_csv() {
    let dir = scratch_dir("fahex-nmpc-periods");
    let csv = dir.join("5a.csv");
    // A capped spread-Newton run of the bounded transient (a rebuild at every solve there), so
    // that statuses other than `converged` occur.
    let args = format!(
        "nmpc closed-loop --scenario 5a --steps 80 --solver newton-spread --max-iter 2 --json \
         --csv {}",
        csv.display()
    );
    let v = json(&args.split_whitespace().collect::<Vec<_>>());
    let periods = v["periods"].as_array().unwrap();
    assert_eq!(periods.len(), 80);
    let status: Vec<&str> = periods
        .iter()
        .map(|p| p["status"].as_str().unwrap())
        .collect();
    let not_converged = status.iter().filter(|s| **s != "converged").count();
    assert_eq!(v["not_converged"].as_u64().unwrap() as usize, not_converged);
    assert!(not_converged > 0 && not_converged < 80, "{not_converged}");
    assert!(status
        .iter()
        .all(|s| ["converged", "max_iterations"].contains(s)));
    let its: Vec<f64> = periods
        .iter()
        .map(|p| p["iterations"].as_f64().unwrap())
        .collect();
    assert!(its.iter().all(|i| *i <= 2.0));
    let mean = its.iter().sum::<f64>() / 80.0;
    assert!((mean - v["iterations_mean"].as_f64().unwrap()).abs() < 1e-12);
    // The largest projected gradient of a converged period, and the capped periods' above the
    // tolerance.
    let pg: Vec<f64> = periods
        .iter()
        .map(|p| p["projected_gradient"].as_f64().unwrap())
        .collect();
    let max_converged = status
        .iter()
        .zip(&pg)
        .filter(|(s, _)| **s == "converged")
        .fold(0.0f64, |m, (_, g)| m.max(*g));
    assert_eq!(max_converged, v["max_converged_pg"].as_f64().unwrap());
    for (s, g) in status.iter().zip(&pg) {
        if *s == "max_iterations" {
            assert!(*g > 1e-6, "{g}");
        }
    }
    // Solve times: the first period apart, then min / median / max over the rest and the
    // period of the maximum.
    let t: Vec<f64> = periods
        .iter()
        .map(|p| p["solve_s"].as_f64().unwrap())
        .collect();
    let s = &v["solve_s"];
    assert_eq!(s["first"].as_f64().unwrap(), t[0]);
    let mut rest = t[1..].to_vec();
    rest.sort_by(f64::total_cmp);
    assert_eq!(s["min"].as_f64().unwrap(), rest[0]);
    assert_eq!(s["median"].as_f64().unwrap(), rest[rest.len() / 2]);
    assert_eq!(s["max"].as_f64().unwrap(), rest[rest.len() - 1]);
    let k = s["max_period"].as_u64().unwrap() as usize;
    assert!(k >= 1);
    assert_eq!(t[k], rest[rest.len() - 1]);
    // The CSV holds the same periods (numbers to the last digit or so: serde_json's parser
    // is not exact to the ulp).
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-14 * b.abs();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (ci, cs, cg, ct) = (
        col("iterations"),
        col("status"),
        col("projected_gradient"),
        col("solve_s"),
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 80);
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), head.len());
        assert_eq!(r[0].parse::<usize>().unwrap(), k);
        assert_eq!(r[ci].parse::<f64>().unwrap(), its[k]);
        assert_eq!(r[cs], status[k]);
        assert!(close(r[cg].parse().unwrap(), pg[k]), "{} {}", r[cg], pg[k]);
        assert!(close(r[ct].parse().unwrap(), t[k]), "{} {}", r[ct], t[k]);
    }
    // Timed three times per period with the slowest five re-timed: the same run, the
    // options recorded.
    let v3 = json(
        &format!("{args} --repeats 3 --retime 5")
            .split_whitespace()
            .collect::<Vec<_>>(),
    );
    assert_eq!(
        (v3["repeats"].as_u64(), v3["retime"].as_u64()),
        (Some(3), Some(5))
    );
    assert_eq!(
        (v["repeats"].as_u64(), v["retime"].as_u64()),
        (Some(1), Some(0))
    );
    assert_eq!(v3["input_cost"], v["input_cost"]);
    for (a, b) in periods.iter().zip(v3["periods"].as_array().unwrap()) {
        for key in [
            "k",
            "iterations",
            "evaluations",
            "status",
            "projected_gradient",
            "cost",
        ] {
            assert_eq!(a[key], b[key], "{key}");
        }
    }
    let (code, _, err) =
        ground_text(&["nmpc", "closed-loop", "--scenario", "5a", "--repeats", "0"]);
    assert_eq!(code, 2);
    assert!(err.contains("--repeats"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
