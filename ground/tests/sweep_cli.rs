//! `ground sweep` as a real process: a local run, the same study as shards merged by hand,
//! resuming, refusing another study's results, naming missing and failed jobs, bad input.
//! Each study is tiny (horizon 5, 3 particles, 1 iteration, 4 polish designs).

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{ground, ok, FOUR_JOB_STUDY};
use serde_json::Value;

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn temp_dir(name: &str) -> PathBuf {
    common::fresh_dir("fahex-sweep", name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A 4-job study: two classes × two seeds.
const STUDY: &str = FOUR_JOB_STUDY;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn json(text: &str) -> Value {
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// The names of the jobs of shard `k/n` (all jobs without a shard), by `--list`.
fn listed(spec: &Path, shard: Option<&str>) -> Vec<String> {
    let mut args = vec!["sweep", s(spec), "--list", "--json"];
    if let Some(k) = shard {
        args.extend(["--shard", k]);
    }
    let v = json(&ok(&ground(&args)));
    v["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["name"].as_str().unwrap().to_owned())
        .collect()
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn read_text(p: &Path) -> String {
    String::from_utf8(read(p)).unwrap()
}

/// The JSON a run printed, whatever its exit status.
fn stdout_json(out: &Output) -> Value {
    json(&String::from_utf8(out.stdout.clone()).unwrap())
}

/// Runs `ground sweep <spec> --out <out>` and then `more`.
fn sweep(spec: &Path, out: &Path, more: &[&str]) -> Output {
    let mut args = vec!["sweep", s(spec), "--out", s(out)];
    args.extend_from_slice(more);
    ground(&args)
}

/// A vehicle file with the given mass and rotor force limit (the rest fixed).
fn vehicle_toml(mass_kg: &str, f_max_n: &str) -> String {
    format!(
        "mass_kg = {mass_kg}\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\narm_m = 0.11\n\
         kappa_m = 0.016\nf_max_n = {f_max_n}\n"
    )
}

#[test]
fn shards_merged_by_hand_equal_the_local_run_bit_for_bit() {
    let dir = temp_dir("shards");
    let spec = write(&dir, "study.toml", STUDY);
    let local = dir.join("local");
    let run = json(&ok(&sweep(&spec, &local, &["--json"])));
    assert_eq!(run["jobs"], 4);
    assert_eq!(run["computed"], 4);
    let summary = json(&read_text(&local.join("summary.json")));
    assert_eq!(summary["complete"], true);
    assert_eq!(summary["results"].as_array().unwrap().len(), 4);
    assert_eq!(run["summary"], summary, "--json prints the written summary");
    for f in ["summary.txt", "cost-by-class.png", "cost-by-vehicle.png"] {
        assert!(local.join(f).is_file(), "{f}");
    }
    // N = 5 leaves a shard without jobs.
    for n in [1, 3, 5] {
        let mut dirs = Vec::new();
        for k in 0..n {
            let d = dir.join(format!("n{n}-k{k}"));
            let shard = format!("{k}/{n}");
            let r = json(&ok(&sweep(&spec, &d, &["--shard", &shard, "--json"])));
            assert_eq!(r["shard"], shard.as_str());
            assert!(r["summary"].is_null(), "a shard writes no summary");
            assert!(!d.join("summary.json").exists());
            dirs.push(d);
        }
        let merged = dir.join(format!("merged-{n}"));
        let mut args = vec!["sweep", "merge"];
        args.extend(dirs.iter().map(|d| s(d)));
        args.extend(["--out", s(&merged), "--json"]);
        let m = json(&ok(&ground(&args)));
        assert_eq!(m["complete"], true);
        assert_eq!(
            read(&merged.join("summary.json")),
            read(&local.join("summary.json")),
            "N = {n}"
        );
        assert_eq!(
            read(&merged.join("summary.txt")),
            read(&local.join("summary.txt"))
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn merge_names_missing_jobs_and_refuses_another_studys_results() {
    let dir = temp_dir("merge");
    let spec = write(&dir, "study.toml", STUDY);
    let (a, b) = (dir.join("k0"), dir.join("k2"));
    ok(&sweep(&spec, &a, &["--shard", "0/3"]));
    ok(&sweep(&spec, &b, &["--shard", "2/3"]));
    // Shard 1 of 3 is not merged: exactly its jobs are missing, by name.
    let out = ground(&["sweep", "merge", s(&a), s(&b), "--json"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let m = stdout_json(&out);
    let missing: Vec<String> = m["missing"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    let expected = listed(&spec, Some("1/3"));
    assert!(!expected.is_empty());
    assert_eq!(missing, expected);
    for name in &expected {
        assert!(stderr(&out).contains(name.as_str()), "{}", stderr(&out));
    }
    assert_eq!(m["complete"], false);

    // Another study (one more seed): its folder, and one of its result files slipped into
    // this study's folder, are refused.
    let other_spec = write(&dir, "other.toml", &STUDY.replace("[1, 2]", "[1, 2, 3]"));
    let other = dir.join("other");
    ok(&sweep(&other_spec, &other, &["--shard", "0/4"]));
    let out = ground(&["sweep", "merge", s(&a), s(&other)]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("another study"), "{}", stderr(&out));
    assert!(stderr(&out).contains("other"), "{}", stderr(&out));
    let stray = std::fs::read_dir(other.join("jobs"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let planted = a.join("jobs").join(stray.file_name().unwrap());
    std::fs::create_dir_all(&planted).unwrap();
    std::fs::copy(stray.join("result.json"), planted.join("result.json")).unwrap();
    let out = ground(&["sweep", "merge", s(&a), s(&b)]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(s(&planted.join("result.json"))),
        "{}",
        stderr(&out)
    );
    // A run into a folder of another study is refused before any work.
    let out = sweep(&other_spec, &a, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("another study"), "{}", stderr(&out));
    // --spec pins the study a merge accepts.
    let out = ground(&["sweep", "merge", s(&other), "--spec", s(&spec)]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resume_keeps_valid_results_and_recomputes_corrupt_ones() {
    let dir = temp_dir("resume");
    let spec = write(&dir, "study.toml", STUDY);
    let local = dir.join("local");
    ok(&sweep(&spec, &local, &[]));

    let d = dir.join("resumed");
    ok(&sweep(&spec, &d, &["--shard", "0/2"]));
    let first = listed(&spec, Some("0/2"));
    assert_eq!(first.len(), 2);
    // One result file cut short, one with a number changed behind its digest's back.
    let cut = d.join("jobs").join(&first[0]).join("result.json");
    let text = read_text(&cut);
    std::fs::write(&cut, &text[..text.len() / 2]).unwrap();
    let edited = d.join("jobs").join(&first[1]).join("result.json");
    let mut v = json(&read_text(&edited));
    let cost = v["outcome"]["ok"]["cost"].as_f64().unwrap();
    v["outcome"]["ok"]["cost"] = Value::from(cost * 0.5);
    std::fs::write(&edited, serde_json::to_string_pretty(&v).unwrap()).unwrap();

    // Re-run shard 0: both are recomputed, saying why.
    let r = json(&ok(&sweep(&spec, &d, &["--shard", "0/2", "--json"])));
    assert_eq!(r["computed"], 2);
    assert_eq!(r["skipped"], 0);
    for job in r["reports"].as_array().unwrap() {
        assert!(job["replaced"].is_string(), "{job}");
    }
    // The whole study in the same folder keeps shard 0's results and computes shard 1's.
    let r = json(&ok(&sweep(&spec, &d, &["--json"])));
    let action = |name: &str| {
        r["reports"]
            .as_array()
            .unwrap()
            .iter()
            .find(|j| j["name"] == name)
            .map(|j| j["action"].as_str().unwrap().to_owned())
            .unwrap()
    };
    for name in listed(&spec, None) {
        let expect = if first.contains(&name) {
            "skipped"
        } else {
            "computed"
        };
        assert_eq!(action(&name), expect, "{name}");
    }
    assert_eq!(
        read(&d.join("summary.json")),
        read(&local.join("summary.json"))
    );
    // A third run has nothing to do.
    let r = json(&ok(&sweep(&spec, &d, &["--json"])));
    assert_eq!(r["skipped"], 4);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_failing_job_is_recorded_and_the_rest_go_on() {
    let dir = temp_dir("failing");
    // Hovers untilted (m·G/6 = 1.03 N) but at no tilt of the search box (β ≥ 0.9 rad).
    write(&dir, "weak.toml", &vehicle_toml("0.63", "1.1"));
    let spec = write(
        &dir,
        "study.toml",
        "vehicle = [\"table-3.2\", \"weak.toml\"]\nclass = \"pctr\"\ntask = \"lift\"\nn = 5\n\
         particles = 3\niterations = 1\nseeds = [1]\npolish_evaluations = 4\n\
         beta_range = [0.9, 1.0]\ngamma_range = [-0.1, 0.1]\n",
    );
    let out_dir = dir.join("out");
    let out = sweep(&spec, &out_dir, &["--json"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let r = stdout_json(&out);
    let names = listed(&spec, None);
    let summary = &r["summary"];
    assert_eq!(summary["failed"], serde_json::json!([names[1]]));
    assert_eq!(summary["done"], 2);
    let failed = &summary["results"][1]["outcome"]["failed"]["error"];
    assert!(failed.as_str().unwrap().contains("rejected"), "{failed}");
    assert!(summary["results"][0]["outcome"]["ok"]["cost"].is_f64());
    assert!(stderr(&out).contains(names[1].as_str()), "{}", stderr(&out));
    // A recorded failure is a result: a second run keeps it, --retry-failed runs it again.
    let r = stdout_json(&sweep(&spec, &out_dir, &["--json"]));
    assert_eq!(r["skipped"], 2);
    let r = stdout_json(&sweep(&spec, &out_dir, &["--json", "--retry-failed"]));
    assert_eq!(
        (r["skipped"].as_u64(), r["failed"].as_u64()),
        (Some(1), Some(1))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `(study text, words the error must contain)`: each is refused before any work starts.
#[test]
fn bad_input_is_refused_naming_the_field() {
    let dir = temp_dir("bad");
    write(&dir, "heavy.toml", &vehicle_toml("5.0", "3.0"));
    let cases: &[(&str, &[&str])] = &[
        ("class = []", &["`class`", "empty"]),
        ("seed = [1]", &["`seed`", "unknown"]),
        (
            "vehicle = [\"table-3.2\", \"heavy.toml\"]",
            &["`vehicle[1]`", "cannot hover"],
        ),
        (
            "vehicle = \"nowhere.toml\"",
            &["`vehicle[0]`", "nowhere.toml"],
        ),
        ("class = [\"pctr\", \"xtr\"]", &["`class[1]`", "xtr"]),
        ("task = [\"lift\", \"hover\"]", &["`task[1]`", "hover"]),
        ("n = [5, 7]", &["`n[1]`", "horizon 7"]),
        ("t = -1.0", &["`t[0]`", "positive"]),
        ("particles = 0", &["`particles[0]`"]),
        ("seeds = [1, 1]", &["`seeds[1]`", "twice"]),
        ("seeds = [\"a\"]", &["`seeds`"]),
        ("fail_safe = [true, true]", &["`fail_safe[1]`", "twice"]),
        ("beta_range = [1.0, -1.0]", &["`beta_range`"]),
    ];
    for (i, (text, words)) in cases.iter().enumerate() {
        let spec = write(&dir, &format!("case{i}.toml"), text);
        let out_dir = dir.join(format!("out{i}"));
        let out = sweep(&spec, &out_dir, &[]);
        assert_eq!(out.status.code(), Some(2), "{text}: {}", stderr(&out));
        let err = stderr(&out);
        for w in *words {
            assert!(err.contains(w), "{text}: `{w}` not in: {err}");
        }
        assert!(!out_dir.exists(), "{text}: work started");
    }
    let spec = write(&dir, "good.toml", STUDY);
    for shard in ["4/4", "1/0", "x/2", "1"] {
        let out = sweep(&spec, &dir.join("o"), &["--shard", shard]);
        assert_eq!(out.status.code(), Some(2), "{shard}");
        assert!(stderr(&out).contains("--shard"), "{}", stderr(&out));
    }
    assert!(!dir.join("o").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn emit_slurm_writes_an_array_a_merge_job_and_their_submission() {
    let dir = temp_dir("emit");
    let spec = write(&dir, "study.toml", STUDY);
    let out_dir = dir.join("cluster");
    let r = json(&ok(&sweep(
        &spec,
        &out_dir,
        &[
            "--emit-slurm",
            "3",
            "--time",
            "00:20:00",
            "--cpus-per-task",
            "2",
            "--mem",
            "1G",
            "--partition",
            "short",
            "--json",
        ],
    )));
    assert_eq!(
        (r["jobs"].as_u64(), r["shards"].as_u64()),
        (Some(4), Some(3))
    );
    let array = read_text(Path::new(r["array_script"].as_str().unwrap()));
    let merge = read_text(Path::new(r["merge_script"].as_str().unwrap()));
    let submit = read_text(Path::new(r["submit_script"].as_str().unwrap()));
    let bin = std::fs::canonicalize(env!("CARGO_BIN_EXE_ground")).unwrap();
    let out_abs = std::fs::canonicalize(&out_dir).unwrap();
    for line in [
        "#SBATCH --array=0-2",
        "#SBATCH --time=00:20:00",
        "#SBATCH --cpus-per-task=2",
        "#SBATCH --mem=1G",
        "#SBATCH --partition=short",
    ] {
        assert!(array.lines().any(|l| l == line), "{line} not in\n{array}");
    }
    let run = array.lines().last().unwrap();
    assert!(run.starts_with(&format!("exec {}", bin.display())), "{run}");
    assert!(
        run.contains(&format!("--out {}", out_abs.display())),
        "{run}"
    );
    assert!(run.ends_with("--shard \"$SLURM_ARRAY_TASK_ID/3\""), "{run}");
    assert!(
        merge.contains(&format!("sweep merge {}", out_abs.display())),
        "{merge}"
    );
    assert!(submit.contains("--dependency=afterok:"), "{submit}");
    // #SBATCH lines cannot quote a folder with a space; nothing is written.
    let spaced = dir.join("with space");
    let out = sweep(&spec, &spaced, &["--emit-slurm", "2"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--out"), "{}", stderr(&out));
    assert!(!spaced.exists());
    // Without --emit-slurm the Slurm options are refused.
    let out = sweep(&spec, &out_dir, &["--time", "1:00"]);
    assert_eq!(out.status.code(), Some(2));
    // --ground names another binary.
    ok(&sweep(
        &spec,
        &out_dir,
        &["--emit-slurm", "2", "--ground", "/opt/fahex/bin/ground"],
    ));
    let array = read_text(&out_abs.join("slurm/sweep.sbatch"));
    assert!(
        array.contains("exec /opt/fahex/bin/ground sweep"),
        "{array}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn help_documents_every_mode() {
    let h = ok(&ground(&["sweep", "--help"]));
    for w in ["--out", "--shard", "--emit-slurm", "--json", "merge"] {
        assert!(h.contains(w), "{w}");
    }
    let h = ok(&ground(&["sweep", "merge", "--help"]));
    for w in ["--out", "--spec", "--json"] {
        assert!(h.contains(w), "{w}");
    }
}
