//! The files of a sweep folder: `sweep.json` (the study) and one `jobs/NAME/result.json` per
//! finished job.
//!
//! A result file holds the study's hash, the job's index, name and values, its outcome (the
//! optimum's numbers, or the error that stopped it) and a digest over all of these, plus the
//! wall time, which is left out of the digest and of every summary. A result file is *valid*
//! for a study when it parses, carries the study's hash, matches the job at its index, and its
//! digest checks; anything else is recomputed by a run and reported by a merge.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::spec::{hex, Job, JobParams, Study};
use crate::optimize::Optimum;

/// Format tag of `sweep.json`.
pub const SWEEP_FORMAT: &str = "fahex-sweep/1";
/// Format tag of a job result file.
pub const JOB_FORMAT: &str = "fahex-sweep-job/1";

/// `DIR/sweep.json`: the study a folder's results belong to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// [`SWEEP_FORMAT`].
    pub format: String,
    /// [`Study::hash`] of `study`.
    pub spec_hash: String,
    /// Number of jobs.
    pub jobs: usize,
    /// The canonical study.
    pub study: Study,
}

impl SweepFile {
    /// The file of `study`.
    pub fn new(study: &Study) -> Self {
        SweepFile {
            format: SWEEP_FORMAT.into(),
            spec_hash: study.hash(),
            jobs: study.job_count(),
            study: study.clone(),
        }
    }

    /// Reads `DIR/sweep.json` and checks that its hash is its study's.
    pub fn read(dir: &Path) -> Result<Option<Self>, String> {
        let path = sweep_file(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(format!("cannot read: {e}")),
        };
        let f: SweepFile = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        if f.format != SWEEP_FORMAT {
            return Err(format!("format `{}`, expected `{SWEEP_FORMAT}`", f.format));
        }
        if f.study.hash() != f.spec_hash {
            return Err("its spec_hash is not the hash of its study (edited?)".into());
        }
        Ok(Some(f))
    }
}

/// `DIR/sweep.json`.
pub fn sweep_file(dir: &Path) -> PathBuf {
    dir.join("sweep.json")
}

/// `DIR/jobs`.
pub fn jobs_dir(dir: &Path) -> PathBuf {
    dir.join("jobs")
}

/// `DIR/jobs/NAME`: the job's result file and its `ground optimize` output.
pub fn job_dir(dir: &Path, name: &str) -> PathBuf {
    jobs_dir(dir).join(name)
}

/// `DIR/jobs/NAME/result.json`.
pub fn result_file(dir: &Path, name: &str) -> PathBuf {
    job_dir(dir, name).join("result.json")
}

/// The numbers of a job's optimum (those of `ground optimize`'s `optimum.json` that do not
/// depend on timing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobOptimum {
    /// β, rad (PCTR / SCTR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// γ, rad (PCTR / SCTR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// β_i per rotor, rad (GTR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub betas: Option<[f64; 6]>,
    /// γ_i per rotor, rad (GTR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gammas: Option<[f64; 6]>,
    /// Design value: mean optimal cost over the task's states.
    #[serde(with = "real")]
    pub cost: f64,
    /// Optimal cost per initial state.
    #[serde(with = "reals")]
    pub per_state_costs: Vec<f64>,
    /// Total DMM |det Γ|.
    #[serde(with = "real")]
    pub w_d: f64,
    /// Hover thrust margin, N.
    #[serde(with = "real")]
    pub hover_margin_n: f64,
    /// Best value of the swarm before the polish.
    #[serde(with = "real")]
    pub swarm_cost: f64,
    /// Designs evaluated.
    pub evaluations: usize,
    /// Designs rejected.
    pub rejected: usize,
    /// NMPC solves.
    pub solves: u64,
    /// Swarm iterations completed.
    pub iterations: usize,
    /// Designs evaluated by the polish.
    pub polish_evaluations: usize,
    /// Whether the polish met its tolerances.
    pub polish_converged: bool,
    /// Inner solves at the optimum that hit the iteration cap.
    pub not_converged_solves: usize,
    /// Largest final projected-gradient norm at the optimum.
    #[serde(with = "real")]
    pub max_projected_gradient: f64,
    /// `complete` or `stalled`.
    pub status: String,
}

impl From<&Optimum> for JobOptimum {
    fn from(o: &Optimum) -> Self {
        JobOptimum {
            beta: o.beta,
            gamma: o.gamma,
            betas: o.betas,
            gammas: o.gammas,
            cost: o.cost,
            per_state_costs: o.per_state_costs.clone(),
            w_d: o.w_d,
            hover_margin_n: o.hover_margin_n,
            swarm_cost: o.swarm_cost,
            evaluations: o.evaluations,
            rejected: o.rejected,
            solves: o.solves,
            iterations: o.iterations,
            polish_evaluations: o.polish_evaluations,
            polish_converged: o.polish_converged,
            not_converged_solves: o.not_converged_solves,
            max_projected_gradient: o.max_projected_gradient,
            status: o.status.clone(),
        }
    }
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum JobOutcome {
    /// The optimization finished.
    Ok(Box<JobOptimum>),
    /// The optimization failed; the rest of the study went on.
    Failed {
        /// The error, as `ground optimize` reports it.
        error: String,
    },
}

impl JobOutcome {
    /// The design value, if the job succeeded.
    pub fn cost(&self) -> Option<f64> {
        match self {
            JobOutcome::Ok(o) => Some(o.cost),
            JobOutcome::Failed { .. } => None,
        }
    }
}

/// A job result file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobRecord {
    /// [`JOB_FORMAT`].
    pub format: String,
    /// The study's hash.
    pub spec_hash: String,
    /// The job's index in the study's order.
    pub index: usize,
    /// The job's name.
    pub name: String,
    /// The job's values.
    pub params: JobParams,
    /// The outcome.
    pub outcome: JobOutcome,
    /// SHA-256 (hex) of the above.
    pub digest: String,
    /// Wall time of the job, s (not part of the digest).
    pub wall_s: f64,
}

fn digest(spec_hash: &str, index: usize, name: &str, p: &JobParams, o: &JobOutcome) -> String {
    // Serialising plain data into JSON cannot fail.
    let text = serde_json::to_string(&(spec_hash, index, name, p, o)).unwrap_or_default();
    hex(&Sha256::digest(text.as_bytes()))
}

impl JobRecord {
    /// The record of `job` of the study `spec_hash`.
    pub fn new(spec_hash: &str, job: &Job, outcome: JobOutcome, wall_s: f64) -> Self {
        JobRecord {
            format: JOB_FORMAT.into(),
            spec_hash: spec_hash.into(),
            index: job.index,
            name: job.name.clone(),
            digest: digest(spec_hash, job.index, &job.name, &job.params, &outcome),
            params: job.params.clone(),
            outcome,
            wall_s,
        }
    }

    /// Reads a result file; the error says why it is unusable.
    pub fn read(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read: {e}"))?;
        serde_json::from_str(&text).map_err(|e| format!("not a result file: {e}"))
    }

    /// Writes the file atomically (a temporary file renamed), so a killed job leaves either
    /// the whole file or none.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)? + "\n";
        write_atomic(path, &text)
    }

    /// Whether this is a valid result of `job`; the error says why not. The caller compares
    /// [`JobRecord::spec_hash`] with its study's.
    pub fn check(&self, job: &Job) -> Result<(), String> {
        if self.format != JOB_FORMAT {
            return Err(format!("format `{}`, expected `{JOB_FORMAT}`", self.format));
        }
        if self.index != job.index || self.name != job.name || self.params != job.params {
            return Err(format!(
                "holds job {} `{}`, not job {} `{}`",
                self.index, self.name, job.index, job.name
            ));
        }
        let d = digest(
            &self.spec_hash,
            self.index,
            &self.name,
            &self.params,
            &self.outcome,
        );
        if d != self.digest {
            return Err("its digest does not match its contents (corrupt or edited)".into());
        }
        Ok(())
    }
}

/// Writes `contents` to `path` through a temporary file in the same folder.
pub fn write_atomic(path: &Path, contents: &str) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".tmp{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, contents)?;
    std::fs::rename(&tmp, path)
}

/// A finite f64 as a JSON number, a non-finite one as `"NaN"`, `"inf"` or `"-inf"` (JSON has
/// no number for them), so every value reads back to the same bits.
pub mod real {
    use serde::{Deserialize, Deserializer, Serializer};

    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Number(f64),
        Text(String),
    }

    /// Serializes `v`.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else if v.is_nan() {
            s.serialize_str("NaN")
        } else if *v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    /// Deserializes a value written by [`serialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Number(v) => Ok(v),
            Repr::Text(t) => match t.as_str() {
                "NaN" => Ok(f64::NAN),
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                _ => Err(serde::de::Error::custom(format!("`{t}` is not a number"))),
            },
        }
    }
}

/// A list of f64 written as [`real`] does.
pub mod reals {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    struct Real(#[serde(with = "super::real")] f64);

    /// Serializes `v`.
    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|&x| Real(x)))
    }

    /// Deserializes a list written by [`serialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Real>::deserialize(d)?
            .into_iter()
            .map(|r| r.0)
            .collect())
    }
}
