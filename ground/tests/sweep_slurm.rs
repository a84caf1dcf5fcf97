//! `ground sweep --emit-slurm` on a real Slurm: a single-node cluster on this machine
//! (`scripts/slurm-single-node.sh`), a 4-job study submitted as a 3-task array plus the merge
//! job, whose summary must equal the local run's byte for byte; then a re-submission that
//! recomputes only a deleted result.
//!
//! Needs root and Debian's `slurmctld`, `slurmd` and `munge`. Without them the test is skipped
//! with a message, unless `FAHEX_REQUIRE_SLURM=1` (as in CI), when it fails.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::{ground, FOUR_JOB_STUDY};

/// Longest wait for one submission to finish.
const TIMEOUT: Duration = Duration::from_secs(300);

fn on_path(bin: &str) -> bool {
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).any(|d| d.join(bin).is_file()))
        .unwrap_or(false)
        || ["/usr/sbin", "/sbin"]
            .iter()
            .any(|d| Path::new(d).join(bin).is_file())
}

/// Why this machine cannot run the cluster, if it cannot.
fn missing() -> Option<String> {
    let absent: Vec<&str> = [
        "slurmctld",
        "slurmd",
        "munged",
        "sbatch",
        "squeue",
        "scontrol",
    ]
    .into_iter()
    .filter(|b| !on_path(b))
    .collect();
    if !absent.is_empty() {
        return Some(format!(
            "not installed: {} (apt-get install slurmctld slurmd munge)",
            absent.join(", ")
        ));
    }
    let uid = Command::new("id").arg("-u").output().ok()?;
    (String::from_utf8_lossy(&uid.stdout).trim() != "0")
        .then(|| "the single-node cluster needs root".to_string())
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/slurm-single-node.sh")
}

/// The running cluster; stopped when dropped.
struct Cluster {
    dir: PathBuf,
    conf: String,
}

impl Cluster {
    fn start(dir: PathBuf) -> Self {
        let out = Command::new("bash")
            .arg(script())
            .arg("start")
            .arg(&dir)
            .output()
            .expect("run slurm-single-node.sh");
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "cluster did not start: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let conf = text
            .lines()
            .find_map(|l| l.strip_prefix("export SLURM_CONF="))
            .expect("SLURM_CONF line")
            .to_owned();
        Cluster { dir, conf }
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    fn diagnostics(&self, out_dir: &Path) -> String {
        let mut s = String::new();
        for (what, args) in [("squeue", vec![]), ("scontrol", vec!["show", "job"])] {
            if let Ok(o) = self.command(what).args(args).output() {
                s += &format!("--- {what}\n{}", String::from_utf8_lossy(&o.stdout));
            }
        }
        let mut logs: Vec<PathBuf> = [self.dir.join("slurmctld.log"), self.dir.join("slurmd.log")]
            .into_iter()
            .collect();
        if let Ok(rd) = std::fs::read_dir(out_dir.join("slurm")) {
            logs.extend(rd.filter_map(|e| e.ok()).map(|e| e.path()));
        }
        for p in logs {
            if let Ok(t) = std::fs::read_to_string(&p) {
                let tail: Vec<&str> = t.lines().rev().take(15).collect();
                s += &format!("--- {}\n", p.display());
                for l in tail.into_iter().rev() {
                    s += l;
                    s.push('\n');
                }
            }
        }
        s
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new("bash")
            .arg(script())
            .arg("stop")
            .arg(&self.dir)
            .output();
    }
}

fn ok(out: Output) -> String {
    common::ok(&out)
}

/// Submits the study with its `submit.sh` and waits for the merge job; the job ids.
fn submit_and_wait(cluster: &Cluster, out_dir: &Path) -> (String, String) {
    let text = ok(cluster
        .command("sh")
        .arg(out_dir.join("slurm/submit.sh"))
        .output()
        .unwrap());
    let id = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("no {key} in {text}"))
            .to_owned()
    };
    let (array, merge) = (id("ARRAY_JOB="), id("MERGE_JOB="));
    let start = Instant::now();
    loop {
        let q = cluster
            .command("squeue")
            .args(["-h", "-o", "%i %T", "-j", &format!("{array},{merge}")])
            .output()
            .unwrap();
        let queued = String::from_utf8_lossy(&q.stdout).into_owned();
        if q.status.success() && queued.trim().is_empty() {
            break;
        }
        assert!(
            start.elapsed() < TIMEOUT,
            "jobs still queued after {TIMEOUT:?}:\n{queued}\n{}",
            cluster.diagnostics(out_dir)
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    for job in [&array, &merge] {
        let s = cluster
            .command("scontrol")
            .args(["show", "job", job])
            .output()
            .unwrap();
        let s = String::from_utf8_lossy(&s.stdout).into_owned();
        // An array's record lists each task; every one must have completed.
        let states: Vec<&str> = s
            .split_whitespace()
            .filter_map(|w| w.strip_prefix("JobState="))
            .collect();
        assert!(
            !states.is_empty() && states.iter().all(|st| *st == "COMPLETED"),
            "job {job}: {states:?}\n{}",
            cluster.diagnostics(out_dir)
        );
    }
    (array, merge)
}

#[test]
fn a_slurm_job_array_gives_the_local_runs_summary() {
    if let Some(why) = missing() {
        if std::env::var("FAHEX_REQUIRE_SLURM").as_deref() == Ok("1") {
            panic!("FAHEX_REQUIRE_SLURM=1 but Slurm cannot run here: {why}");
        }
        eprintln!("skipping the Slurm test: {why}");
        return;
    }
    let t0 = Instant::now();
    let dir = std::env::temp_dir().join(format!("fahex-sweep-slurm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let spec = dir.join("study.toml");
    std::fs::write(&spec, FOUR_JOB_STUDY).unwrap();
    let spec_s = spec.to_str().unwrap();

    let local = dir.join("local");
    ok(ground(&["sweep", spec_s, "--out", local.to_str().unwrap()]));
    let expected = std::fs::read(local.join("summary.json")).unwrap();

    let cluster = Cluster::start(dir.join("cluster"));
    let out_dir = dir.join("array");
    let out_s = out_dir.to_str().unwrap();
    let emitted = ok(ground(&[
        "sweep",
        spec_s,
        "--out",
        out_s,
        "--emit-slurm",
        "3",
        "--cpus-per-task",
        "1",
        "--time",
        "00:05:00",
        "--json",
    ]));
    let e: serde_json::Value = serde_json::from_str(emitted.trim()).unwrap();
    assert_eq!(
        (e["jobs"].as_u64(), e["shards"].as_u64()),
        (Some(4), Some(3))
    );

    submit_and_wait(&cluster, &out_dir);
    let merged = std::fs::read(out_dir.join("summary.json"))
        .unwrap_or_else(|err| panic!("no summary.json ({err})\n{}", cluster.diagnostics(&out_dir)));
    assert!(
        merged == expected,
        "the array's summary differs from the local run's"
    );
    for k in 0..3 {
        assert!(out_dir.join(format!("slurm/shard-{k}.out")).is_file());
    }

    // Re-submitting resumes: only the deleted result is computed again.
    let jobs = out_dir.join("jobs");
    let mut names: Vec<String> = std::fs::read_dir(&jobs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 4);
    std::fs::remove_file(jobs.join(&names[1]).join("result.json")).unwrap();
    std::fs::remove_file(out_dir.join("summary.json")).unwrap();
    submit_and_wait(&cluster, &out_dir);
    let logs: String = (0..3)
        .map(|k| std::fs::read_to_string(out_dir.join(format!("slurm/shard-{k}.out"))).unwrap())
        .collect();
    let run: usize = logs
        .lines()
        .filter_map(|l| l.split(" jobs: ").nth(1))
        .filter_map(|l| l.split(" run,").next()?.trim().parse::<usize>().ok())
        .sum();
    assert_eq!(run, 1, "shard logs:\n{logs}");
    assert!(std::fs::read(out_dir.join("summary.json")).unwrap() == expected);
    drop(cluster);
    eprintln!("Slurm sweep test: {:.1} s", t0.elapsed().as_secs_f64());
    let _ = std::fs::remove_dir_all(&dir);
}
