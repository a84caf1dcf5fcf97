//! Combining result folders into one study result.
//!
//! Every folder must hold the same study (`sweep.json` with the same hash); a result file of
//! another study is refused. Each job's result is taken from whichever folder has a valid one
//! (two valid results of one job must agree exactly); jobs without one are missing. The
//! [`Summary`] depends only on the results, never on which folder or shard ran a job, so a
//! local run, merged shards and a Slurm array give the same bytes.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::record::{jobs_dir, JobOutcome, JobRecord, SweepFile};
use super::spec::{Job, JobParams, Study};
use super::SweepError;

/// Format tag of `summary.json`.
pub const SUMMARY_FORMAT: &str = "fahex-sweep-summary/1";

/// The results found in a set of folders.
#[derive(Debug, Clone)]
pub struct Collected {
    /// The study.
    pub study: Study,
    /// Its hash.
    pub spec_hash: String,
    /// The jobs, in order.
    pub jobs: Vec<Job>,
    /// The valid result of each job, if any, and where it was found.
    pub records: Vec<Option<(JobRecord, PathBuf)>>,
    /// Result files that could not be used, with the reason.
    pub invalid: Vec<Invalid>,
}

/// A result file that could not be used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Invalid {
    /// The file.
    pub path: String,
    /// Why.
    pub reason: String,
}

/// Reads the results in `dirs`, all of the study `expect` if given (else of the first
/// folder's study). Refuses folders or files of another study and conflicting results.
pub fn collect(dirs: &[PathBuf], expect: Option<&Study>) -> Result<Collected, SweepError> {
    let mut reference: Option<(SweepFile, PathBuf)> =
        expect.map(|s| (SweepFile::new(s), "".into()));
    for dir in dirs {
        let file = SweepFile::read(dir)
            .map_err(|reason| SweepError::Corrupt {
                path: super::record::sweep_file(dir).display().to_string(),
                reason,
            })?
            .ok_or_else(|| SweepError::NotASweep {
                dir: dir.display().to_string(),
            })?;
        match &reference {
            None => reference = Some((file, dir.clone())),
            Some((r, _)) if r.spec_hash != file.spec_hash => {
                return Err(SweepError::OtherStudy {
                    path: super::record::sweep_file(dir).display().to_string(),
                    found: file.spec_hash,
                    expected: r.spec_hash.clone(),
                })
            }
            Some(_) => {}
        }
    }
    let Some((reference, _)) = reference else {
        return Err(SweepError::NotASweep {
            dir: "(no folder given)".into(),
        });
    };
    let jobs = reference.study.jobs();
    let mut records: Vec<Option<(JobRecord, PathBuf)>> = vec![None; jobs.len()];
    let mut invalid = Vec::new();
    for dir in dirs {
        let mut entries: Vec<PathBuf> = match std::fs::read_dir(jobs_dir(dir)) {
            Ok(rd) => rd
                .filter_map(|e| e.ok())
                .map(|e| e.path().join("result.json"))
                .filter(|p| p.is_file())
                .collect(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => {
                return Err(SweepError::Io {
                    path: jobs_dir(dir).display().to_string(),
                    source: e,
                })
            }
        };
        entries.sort();
        for path in entries {
            let shown = path.display().to_string();
            let record = match JobRecord::read(&path) {
                Ok(r) => r,
                Err(reason) => {
                    invalid.push(Invalid {
                        path: shown,
                        reason,
                    });
                    continue;
                }
            };
            if record.spec_hash != reference.spec_hash {
                return Err(SweepError::OtherStudy {
                    path: shown,
                    found: record.spec_hash,
                    expected: reference.spec_hash.clone(),
                });
            }
            let Some(job) = jobs.get(record.index) else {
                invalid.push(Invalid {
                    path: shown,
                    reason: format!(
                        "job index {} is beyond the study's {}",
                        record.index,
                        jobs.len()
                    ),
                });
                continue;
            };
            if let Err(reason) = record.check(job) {
                invalid.push(Invalid {
                    path: shown,
                    reason,
                });
                continue;
            }
            match &records[job.index] {
                Some((first, at)) if first.outcome != record.outcome => {
                    return Err(SweepError::Conflict {
                        name: job.name.clone(),
                        a: at.display().to_string(),
                        b: shown,
                    })
                }
                Some(_) => {}
                None => records[job.index] = Some((record, path)),
            }
        }
    }
    Ok(Collected {
        spec_hash: reference.spec_hash,
        study: reference.study,
        jobs,
        records,
        invalid,
    })
}

/// One job in a summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SummaryJob {
    /// Index in the study's order.
    pub index: usize,
    /// Name.
    pub name: String,
    /// Values.
    pub params: JobParams,
    /// Outcome.
    pub outcome: JobOutcome,
}

/// The study's result: `summary.json`, also printed by `--json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Summary {
    /// [`SUMMARY_FORMAT`].
    pub format: String,
    /// The study's hash.
    pub spec_hash: String,
    /// Jobs in the study.
    pub jobs: usize,
    /// Jobs with a result (succeeded or failed).
    pub done: usize,
    /// Whether every job has succeeded.
    pub complete: bool,
    /// Names of the jobs without a result.
    pub missing: Vec<String>,
    /// Names of the jobs that failed.
    pub failed: Vec<String>,
    /// Result files that could not be used (their jobs count as missing).
    pub invalid: Vec<Invalid>,
    /// The jobs with a result, in the study's order.
    pub results: Vec<SummaryJob>,
    /// The canonical study.
    pub study: Study,
}

impl Summary {
    /// The summary of collected results.
    pub fn new(c: &Collected) -> Self {
        let mut missing = Vec::new();
        let mut failed = Vec::new();
        let mut results = Vec::new();
        for (job, rec) in c.jobs.iter().zip(&c.records) {
            match rec {
                None => missing.push(job.name.clone()),
                Some((r, _)) => {
                    if matches!(r.outcome, JobOutcome::Failed { .. }) {
                        failed.push(job.name.clone());
                    }
                    results.push(SummaryJob {
                        index: job.index,
                        name: job.name.clone(),
                        params: job.params.clone(),
                        outcome: r.outcome.clone(),
                    });
                }
            }
        }
        let mut invalid = c.invalid.clone();
        // Paths differ between runs of the same study; only the file's folder name is kept
        // (the job's name), so the summary depends on the results alone.
        for i in &mut invalid {
            i.path = Path::new(&i.path)
                .parent()
                .and_then(|p| p.file_name())
                .map_or_else(|| i.path.clone(), |n| n.to_string_lossy().into_owned());
        }
        Summary {
            format: SUMMARY_FORMAT.into(),
            spec_hash: c.spec_hash.clone(),
            jobs: c.jobs.len(),
            done: results.len(),
            complete: missing.is_empty() && failed.is_empty(),
            missing,
            failed,
            invalid,
            results,
            study: c.study.clone(),
        }
    }

    /// The JSON text of `summary.json`.
    pub fn to_json(&self) -> String {
        // Serialising plain data into JSON cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}
