//! Running jobs: each one is `ground optimize` (its [`Config::from_args`] and
//! [`optimize`](crate::optimize::optimize)) with the job's values, writing into
//! `DIR/jobs/NAME/`; all of a run's jobs go in parallel on rayon's pool.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::record::{job_dir, result_file, JobOptimum, JobOutcome, JobRecord, SweepFile};
use super::spec::{Job, LoadedSpec, Study};
use super::SweepError;
use crate::config::InputError;
use crate::optimize::design::DesignClass;
use crate::optimize::{optimize, Config, OptimizeArgs};

/// A checked study: its jobs and the `ground optimize` arguments of each.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The study file.
    pub spec: LoadedSpec,
    /// The study's hash.
    pub spec_hash: String,
    /// The jobs, in order.
    pub jobs: Vec<Job>,
    /// The optimizer's arguments of each job.
    pub args: Vec<OptimizeArgs>,
}

impl Plan {
    /// Builds every job's optimizer configuration, so that nothing a job needs can fail
    /// after the first job started; the error names the job.
    pub fn new(spec: LoadedSpec) -> Result<Self, InputError> {
        let jobs = spec.study.jobs();
        let args: Vec<OptimizeArgs> = jobs.iter().map(|j| optimize_args(&spec, j)).collect();
        for (job, a) in jobs.iter().zip(&args) {
            Config::from_args(a).map_err(|e| {
                InputError::whole(
                    &spec.path.display().to_string(),
                    format!("job {}: {e}", job.name),
                )
            })?;
        }
        Ok(Plan {
            spec_hash: spec.study.hash(),
            spec,
            jobs,
            args,
        })
    }
}

/// The `ground optimize` arguments of `job`.
pub fn optimize_args(spec: &LoadedSpec, job: &Job) -> OptimizeArgs {
    let s = &spec.study;
    let p = &job.params;
    let class =
        <DesignClass as clap::ValueEnum>::from_str(&p.class, false).unwrap_or(DesignClass::Pctr);
    OptimizeArgs {
        class,
        task: spec.resolve(&p.task),
        n: p.n,
        t: p.t,
        mu: p.mu,
        vehicle: spec.resolve(&p.vehicle),
        particles: p.particles,
        iterations: p.iterations,
        stall: s.stall,
        seed: p.seed,
        beta_range: (s.beta_range[0], s.beta_range[1]),
        gamma_range: (s.gamma_range[0], s.gamma_range[1]),
        start: Vec::new(),
        no_polish: !s.polish,
        polish_evaluations: s.polish_evaluations,
        out: PathBuf::new(),
        json: true,
        fail_safe: p.fail_safe,
        fail_safe_margin: 1.1,
    }
}

/// Makes `out` a folder of `study`: creates it and writes `sweep.json`, or checks that the
/// one there is of the same study.
pub fn prepare(out: &Path, study: &Study) -> Result<(), SweepError> {
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| SweepError::Io { path, source }
    };
    let file = SweepFile::new(study);
    match SweepFile::read(out) {
        Ok(Some(existing)) if existing.spec_hash == file.spec_hash => return Ok(()),
        Ok(Some(existing)) => {
            return Err(SweepError::OtherStudy {
                path: super::record::sweep_file(out).display().to_string(),
                found: existing.spec_hash,
                expected: file.spec_hash,
            })
        }
        Ok(None) => {}
        Err(reason) => {
            return Err(SweepError::Corrupt {
                path: super::record::sweep_file(out).display().to_string(),
                reason,
            })
        }
    }
    std::fs::create_dir_all(super::record::jobs_dir(out)).map_err(io(out))?;
    let text = serde_json::to_string_pretty(&file).map_err(std::io::Error::other);
    let path = super::record::sweep_file(out);
    text.and_then(|t| super::record::write_atomic(&path, &(t + "\n")))
        .map_err(io(&path))
}

/// What a run did with a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Optimized, and the result written.
    Computed,
    /// Optimized; it failed, and the error is written as its result.
    Failed,
    /// A valid result was there already.
    Skipped,
    /// Stopped by Ctrl-C; nothing written.
    Interrupted,
}

/// One job of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobReport {
    /// Index in the study's order.
    pub index: usize,
    /// Name.
    pub name: String,
    /// What was done.
    pub action: Action,
    /// Design value, if there is one.
    pub cost: Option<f64>,
    /// Wall time of the optimization (0 when skipped), s.
    pub wall_s: f64,
    /// Why an existing result file was not used, if one was there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replaced: Option<String>,
}

/// The existing result of `job` in `out`, if valid: `Ok(Some)`, `Ok(None)` when absent,
/// `Err(reason)` when unusable.
pub fn existing(out: &Path, spec_hash: &str, job: &Job) -> Result<Option<JobRecord>, String> {
    let path = result_file(out, &job.name);
    if !path.exists() {
        return Ok(None);
    }
    let r = JobRecord::read(&path)?;
    if r.spec_hash != spec_hash {
        return Err(format!("of another study (spec hash {})", r.spec_hash));
    }
    r.check(job)?;
    Ok(Some(r))
}

/// Runs the jobs `selection` (indices) of `plan` into `out`, in parallel, skipping those with
/// a valid result (and, unless `retry_failed`, those with a recorded failure). `done` is
/// called as each job finishes or is skipped. Returns the reports in index order.
pub fn run(
    plan: &Plan,
    out: &Path,
    selection: &[usize],
    retry_failed: bool,
    stop: &AtomicBool,
    done: &(dyn Fn(&JobReport) + Sync),
) -> Result<Vec<JobReport>, SweepError> {
    let mut reports = Vec::new();
    let mut pending = Vec::new();
    for &i in selection {
        let job = &plan.jobs[i];
        match existing(out, &plan.spec_hash, job) {
            Ok(Some(r)) if !(retry_failed && matches!(r.outcome, JobOutcome::Failed { .. })) => {
                let report = JobReport {
                    index: i,
                    name: job.name.clone(),
                    action: Action::Skipped,
                    cost: r.outcome.cost(),
                    wall_s: 0.0,
                    replaced: None,
                };
                done(&report);
                reports.push(report);
            }
            Ok(Some(_)) => pending.push((i, Some("a recorded failure, retried".to_string()))),
            Ok(None) => pending.push((i, None)),
            Err(reason) => pending.push((i, Some(reason))),
        }
    }
    let write_error: Mutex<Option<SweepError>> = Mutex::new(None);
    let computed: Vec<JobReport> = pending
        .into_par_iter()
        .map(|(i, replaced)| {
            let job = &plan.jobs[i];
            let report = |action, cost, wall_s| JobReport {
                index: i,
                name: job.name.clone(),
                action,
                cost,
                wall_s,
                replaced: replaced.clone(),
            };
            if stop.load(Ordering::Relaxed) {
                return report(Action::Interrupted, None, 0.0);
            }
            let start = Instant::now();
            let dir = job_dir(out, &job.name);
            let outcome = match Config::from_args(&plan.args[i]) {
                Err(e) => Some(JobOutcome::Failed {
                    error: e.to_string(),
                }),
                Ok(config) => match optimize(&config, Some(&dir), stop, |_| {}) {
                    Ok(o) if o.optimum.status == "interrupted" => None,
                    Ok(o) => Some(JobOutcome::Ok(Box::new(JobOptimum::from(&o.optimum)))),
                    Err(_) if stop.load(Ordering::Relaxed) => None,
                    Err(e) => Some(JobOutcome::Failed {
                        error: e.to_string(),
                    }),
                },
            };
            let wall_s = start.elapsed().as_secs_f64();
            let r = match outcome {
                None => report(Action::Interrupted, None, wall_s),
                Some(outcome) => {
                    let action = match outcome {
                        JobOutcome::Ok(_) => Action::Computed,
                        JobOutcome::Failed { .. } => Action::Failed,
                    };
                    let cost = outcome.cost();
                    let record = JobRecord::new(&plan.spec_hash, job, outcome, wall_s);
                    let path = result_file(out, &job.name);
                    let written = std::fs::create_dir_all(&dir).and_then(|_| record.write(&path));
                    if let Err(source) = written {
                        let mut slot = write_error.lock().unwrap_or_else(|p| p.into_inner());
                        slot.get_or_insert(SweepError::Io {
                            path: path.display().to_string(),
                            source,
                        });
                    }
                    report(action, cost, wall_s)
                }
            };
            done(&r);
            r
        })
        .collect();
    if let Some(e) = write_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    reports.extend(computed);
    reports.sort_by_key(|r| r.index);
    Ok(reports)
}
