//! `ground sweep`: design studies, the Cartesian product of a study file's lists, each
//! combination one `ground optimize` run (a job).
//!
//! - `ground sweep SPEC.toml --out DIR` runs every job in parallel, then writes
//!   `DIR/summary.json`, `DIR/summary.txt` and the plots.
//! - `--shard K/N` runs the jobs with index `i mod N = K` ([`shard`]) and writes their result
//!   files only; `ground sweep merge DIR...` combines folders into the summary ([`merge`]).
//! - `--emit-slurm N` writes a job array of N shard tasks and a merge job ([`slurm`]).
//!
//! Every run skips jobs whose result file is valid ([`record`]), so an interrupted or
//! re-submitted study resumes. The summary depends on the results alone: a local run, merged
//! shards and a Slurm array give byte-identical `summary.json` files.

pub mod merge;
pub mod record;
pub mod report;
pub mod runner;
pub mod shard;
pub mod slurm;
pub mod spec;

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::config::InputError;
use crate::plot::PlotError;
use merge::Summary;
use runner::{Action, JobReport, Plan};
use shard::Shard;

/// Why a sweep could not run or is not complete.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A bad study file or option; nothing was run (exit status 2).
    #[error("{0}")]
    Input(#[from] InputError),
    /// Results of a different study (exit status 2).
    #[error(
        "{path}: results of another study (spec hash {found}, expected {expected}); \
         use another output folder or merge only this study's folders"
    )]
    OtherStudy {
        /// The refused file.
        path: String,
        /// Its study's hash.
        found: String,
        /// The expected hash.
        expected: String,
    },
    /// A folder without `sweep.json` (exit status 2).
    #[error("{dir}: not a sweep folder (no sweep.json)")]
    NotASweep {
        /// The folder.
        dir: String,
    },
    /// An unreadable `sweep.json` (exit status 2).
    #[error("{path}: {reason}")]
    Corrupt {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// Two valid results of one job that differ (exit status 2).
    #[error("job {name}: {a} and {b} hold different results")]
    Conflict {
        /// The job.
        name: String,
        /// One file.
        a: String,
        /// The other.
        b: String,
    },
    /// Reading or writing a file failed (exit status 1).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// A plot could not be written (exit status 1).
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The summary is written, but jobs failed or have no result (exit status 1).
    #[error("{0}")]
    Incomplete(String),
    /// Ctrl-C: finished jobs are written, the rest is left for a resumed run (exit status 130).
    #[error(
        "interrupted: {done} of {jobs} jobs have results; run the same command again to resume"
    )]
    Interrupted {
        /// Jobs with a result.
        done: usize,
        /// Jobs of the run.
        jobs: usize,
    },
}

impl SweepError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            SweepError::Input(_)
            | SweepError::OtherStudy { .. }
            | SweepError::NotASweep { .. }
            | SweepError::Corrupt { .. }
            | SweepError::Conflict { .. } => 2,
            SweepError::Io { .. } | SweepError::Plot(_) | SweepError::Incomplete(_) => 1,
            SweepError::Interrupted { .. } => 130,
        }
    }
}

/// Arguments of `ground sweep`.
#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    /// `merge`: combine result folders.
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    /// The study file (TOML): lists of vehicles, classes, tasks, horizons, periods, swarm
    /// sizes, iterations, seeds (docs/sweep.md).
    #[arg(value_name = "SPEC.toml", required = true)]
    pub spec: Option<PathBuf>,
    /// Output folder: sweep.json, jobs/NAME/ per job, summary.json, summary.txt, plots.
    #[arg(long, value_name = "DIR", required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Run only shard K of N (0 ≤ K < N): the jobs whose index i has i mod N = K. Writes
    /// their result files, no summary.
    #[arg(long, value_name = "K/N", conflicts_with = "emit_slurm")]
    pub shard: Option<Shard>,
    /// Write a Slurm job array of N shard tasks plus a merge job into DIR/slurm/ (run
    /// nothing).
    #[arg(long, value_name = "N")]
    pub emit_slurm: Option<usize>,
    /// Slurm: time limit per array task (sbatch's --time syntax).
    #[arg(
        long,
        value_name = "TIME",
        default_value = "01:00:00",
        requires = "emit_slurm"
    )]
    pub time: String,
    /// Slurm: CPUs per array task (the optimizer's threads).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "emit_slurm")]
    pub cpus_per_task: usize,
    /// Slurm: memory per array task (sbatch's --mem, e.g. 2G).
    #[arg(long, value_name = "SIZE", requires = "emit_slurm")]
    pub mem: Option<String>,
    /// Slurm: partition.
    #[arg(long, requires = "emit_slurm")]
    pub partition: Option<String>,
    /// Slurm: account.
    #[arg(long, requires = "emit_slurm")]
    pub account: Option<String>,
    /// Slurm: the `ground` binary the scripts run (default: this one, by absolute path).
    #[arg(long, value_name = "PATH", requires = "emit_slurm")]
    pub ground: Option<PathBuf>,
    /// Run jobs again whose recorded result is a failure.
    #[arg(long)]
    pub retry_failed: bool,
    /// List the jobs (of the shard, with --shard) and run nothing.
    #[arg(long, conflicts_with = "emit_slurm")]
    pub list: bool,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Print one JSON object on stdout (and no progress bar).
    #[arg(long)]
    pub json: bool,
}

/// Subcommands of `ground sweep`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum SweepCommand {
    /// Combine result folders (local runs, shards, a Slurm array's) into the summary;
    /// reports missing and failed jobs by name and refuses another study's results.
    Merge(MergeArgs),
}

/// Arguments of `ground sweep merge`.
#[derive(Debug, Clone, clap::Args)]
pub struct MergeArgs {
    /// Result folders of one study.
    #[arg(value_name = "DIR", required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where summary.json, summary.txt and the plots go (default: the first DIR).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Accept only results of this study file.
    #[arg(long, value_name = "SPEC.toml")]
    pub spec: Option<PathBuf>,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Set by the Ctrl-C handler.
static STOP: AtomicBool = AtomicBool::new(false);

/// `ground sweep`.
pub fn run(args: &SweepArgs, out: &mut dyn Write) -> Result<(), SweepError> {
    if let Some(SweepCommand::Merge(m)) = &args.command {
        return merge_cmd(m, out);
    }
    let Some(spec_path) = &args.spec else {
        return Err(InputError::whole("ground sweep", "needs SPEC.toml").into());
    };
    let plan = Plan::new(spec::load(spec_path)?)?;
    let n_jobs = plan.jobs.len();
    let selection: Vec<usize> = match args.shard {
        Some(s) => s.jobs(n_jobs).collect(),
        None => (0..n_jobs).collect(),
    };
    if args.list {
        return list(&plan, &selection, args.json, out);
    }
    let Some(dir) = &args.out else {
        return Err(InputError::whole("ground sweep", "needs --out DIR").into());
    };
    if let Some(n) = args.emit_slurm {
        return emit_slurm(args, &plan, dir, n, out);
    }
    runner::prepare(dir, &plan.spec.study)?;
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    STOP.store(false, Ordering::SeqCst);
    let start = Instant::now();
    let progress = Progress::new(selection.len(), args.json);
    let reports = runner::run(&plan, dir, &selection, args.retry_failed, &STOP, &|r| {
        progress.done(r)
    });
    progress.finish();
    let reports = reports?;
    let wall_s = start.elapsed().as_secs_f64();
    let count = |a: Action| reports.iter().filter(|r| r.action == a).count();
    let interrupted = count(Action::Interrupted);
    let summary = match (args.shard, interrupted) {
        (None, 0) => Some(write_summary(
            std::slice::from_ref(dir),
            dir,
            None,
            args.no_plots,
        )?),
        _ => None,
    };
    let run = RunReport {
        shard: args.shard.map(|s| s.to_string()),
        jobs: reports.len(),
        computed: count(Action::Computed),
        failed: count(Action::Failed),
        skipped: count(Action::Skipped),
        interrupted,
        wall_s,
        reports,
        summary,
    };
    if args.json {
        let line = serde_json::to_string(&run).map_err(std::io::Error::other);
        writeln!(out, "{}", line.map_err(io_error("stdout"))?).map_err(io_error("stdout"))?;
    } else {
        if let Some(s) = &run.summary {
            write!(out, "{}", report::table(s)).map_err(io_error("stdout"))?;
        }
        writeln!(
            out,
            "{}{} jobs: {} run, {} failed, {} skipped (valid results) in {:.1} s; results in {}",
            run.shard
                .as_ref()
                .map_or_else(String::new, |s| format!("shard {s}: ")),
            run.jobs,
            run.computed,
            run.failed,
            run.skipped,
            run.wall_s,
            dir.display()
        )
        .map_err(io_error("stdout"))?;
    }
    if interrupted > 0 {
        return Err(SweepError::Interrupted {
            done: run.jobs - interrupted,
            jobs: run.jobs,
        });
    }
    match &run.summary {
        Some(s) => incomplete(s),
        None => Ok(()),
    }
}

/// The report of one run, printed by `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// `K/N`, or `null` for the whole study.
    pub shard: Option<String>,
    /// Jobs of this run.
    pub jobs: usize,
    /// Jobs optimized now.
    pub computed: usize,
    /// Jobs that failed now (their error is their result).
    pub failed: usize,
    /// Jobs with a valid result already.
    pub skipped: usize,
    /// Jobs stopped by Ctrl-C.
    pub interrupted: usize,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Each job.
    pub reports: Vec<JobReport>,
    /// The study's summary (whole-study runs only).
    pub summary: Option<Summary>,
}

fn io_error(path: &str) -> impl Fn(std::io::Error) -> SweepError + '_ {
    move |source| SweepError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Collects `dirs`, writes the summary, table and plots into `out`.
fn write_summary(
    dirs: &[PathBuf],
    out: &Path,
    expect: Option<&spec::Study>,
    no_plots: bool,
) -> Result<Summary, SweepError> {
    let collected = merge::collect(dirs, expect)?;
    let summary = Summary::new(&collected);
    std::fs::create_dir_all(out).map_err(io_error(&out.display().to_string()))?;
    for (name, text) in [
        ("summary.json", summary.to_json()),
        ("summary.txt", report::table(&summary)),
    ] {
        let path = out.join(name);
        record::write_atomic(&path, &text).map_err(io_error(&path.display().to_string()))?;
    }
    if !no_plots {
        report::plots(&summary, out)?;
    }
    Ok(summary)
}

/// `Err(Incomplete)` naming the missing and failed jobs, if any.
fn incomplete(s: &Summary) -> Result<(), SweepError> {
    if s.complete {
        return Ok(());
    }
    let names = |v: &[String]| {
        if v.len() > 10 {
            format!("{}, … ({} in all)", v[..10].join(", "), v.len())
        } else {
            v.join(", ")
        }
    };
    let mut parts = Vec::new();
    if !s.missing.is_empty() {
        parts.push(format!("missing {}", names(&s.missing)));
    }
    if !s.failed.is_empty() {
        parts.push(format!("failed {}", names(&s.failed)));
    }
    Err(SweepError::Incomplete(format!(
        "{} of {} jobs succeeded: {}",
        s.done - s.failed.len(),
        s.jobs,
        parts.join("; ")
    )))
}

fn merge_cmd(m: &MergeArgs, out: &mut dyn Write) -> Result<(), SweepError> {
    let expect = match &m.spec {
        Some(p) => Some(spec::load(p)?.study),
        None => None,
    };
    let dest = m.out.clone().unwrap_or_else(|| m.dirs[0].clone());
    let summary = write_summary(&m.dirs, &dest, expect.as_ref(), m.no_plots)?;
    if m.json {
        let line = serde_json::to_string(&summary).map_err(std::io::Error::other);
        writeln!(out, "{}", line.map_err(io_error("stdout"))?).map_err(io_error("stdout"))?;
    } else {
        write!(out, "{}", report::table(&summary)).map_err(io_error("stdout"))?;
        writeln!(out, "written {}/summary.json", dest.display()).map_err(io_error("stdout"))?;
    }
    incomplete(&summary)
}

#[derive(Serialize)]
struct ListedJob<'a> {
    index: usize,
    name: &'a str,
    params: &'a spec::JobParams,
}

fn list(
    plan: &Plan,
    selection: &[usize],
    json: bool,
    out: &mut dyn Write,
) -> Result<(), SweepError> {
    let jobs: Vec<ListedJob> = selection
        .iter()
        .map(|&i| ListedJob {
            index: i,
            name: &plan.jobs[i].name,
            params: &plan.jobs[i].params,
        })
        .collect();
    let text = if json {
        #[derive(Serialize)]
        struct Listing<'a> {
            spec_hash: &'a str,
            study_jobs: usize,
            jobs: Vec<ListedJob<'a>>,
        }
        let l = Listing {
            spec_hash: &plan.spec_hash,
            study_jobs: plan.jobs.len(),
            jobs,
        };
        serde_json::to_string(&l)
            .map_err(std::io::Error::other)
            .map_err(io_error("stdout"))?
            + "\n"
    } else {
        jobs.iter().map(|j| format!("{}\n", j.name)).collect()
    };
    write!(out, "{text}").map_err(io_error("stdout"))
}

/// `p` from the root, for scripts that run elsewhere (the folder need not exist yet).
fn absolute(p: &Path) -> Result<PathBuf, SweepError> {
    std::path::absolute(p).map_err(io_error(&p.display().to_string()))
}

fn emit_slurm(
    args: &SweepArgs,
    plan: &Plan,
    dir: &Path,
    shards: usize,
    out: &mut dyn Write,
) -> Result<(), SweepError> {
    if shards == 0 {
        return Err(InputError::whole("--emit-slurm", "needs at least 1 array task").into());
    }
    if args.cpus_per_task == 0 {
        return Err(InputError::whole("--cpus-per-task", "must be at least 1").into());
    }
    for (option, value) in [
        ("--time", Some(&args.time)),
        ("--mem", args.mem.as_ref()),
        ("--partition", args.partition.as_ref()),
        ("--account", args.account.as_ref()),
    ] {
        if let Some(v) = value {
            if !slurm::sbatch_safe(v) {
                return Err(InputError::whole(option, format!("`{v}`: not a Slurm value")).into());
            }
        }
    }
    let out_dir = absolute(dir)?;
    let slurm_dir = out_dir.join("slurm");
    if !slurm::sbatch_safe(&slurm_dir.display().to_string()) {
        return Err(InputError::whole(
            "--out",
            format!(
                "{}: #SBATCH lines cannot hold a path with spaces or quotes",
                slurm_dir.display()
            ),
        )
        .into());
    }
    runner::prepare(dir, &plan.spec.study)?;
    let ground = match &args.ground {
        Some(g) => g.clone(),
        None => std::env::current_exe()
            .and_then(std::fs::canonicalize)
            .map_err(io_error("the ground binary"))?,
    };
    let options = slurm::SlurmOptions {
        shards,
        time: args.time.clone(),
        cpus: args.cpus_per_task,
        mem: args.mem.clone(),
        partition: args.partition.clone(),
        account: args.account.clone(),
        merge_time: "00:30:00".into(),
        ground,
        spec: absolute(&plan.spec.path)?,
        out: out_dir.clone(),
        tag: plan.spec_hash[..8].to_string(),
    };
    let scripts = slurm::scripts(&options, &slurm_dir);
    std::fs::create_dir_all(&slurm_dir).map_err(io_error(&slurm_dir.display().to_string()))?;
    let mut written = Vec::new();
    for (name, text) in [
        ("sweep.sbatch", &scripts.array),
        ("merge.sbatch", &scripts.merge),
        ("submit.sh", &scripts.submit),
    ] {
        let path = slurm_dir.join(name);
        record::write_atomic(&path, text).map_err(io_error(&path.display().to_string()))?;
        written.push(path);
    }
    if args.json {
        #[derive(Serialize)]
        struct Emitted {
            jobs: usize,
            shards: usize,
            array_script: PathBuf,
            merge_script: PathBuf,
            submit_script: PathBuf,
        }
        let e = Emitted {
            jobs: plan.jobs.len(),
            shards,
            array_script: written[0].clone(),
            merge_script: written[1].clone(),
            submit_script: written[2].clone(),
        };
        let line = serde_json::to_string(&e).map_err(std::io::Error::other);
        writeln!(out, "{}", line.map_err(io_error("stdout"))?).map_err(io_error("stdout"))?;
    } else {
        writeln!(
            out,
            "{} jobs in {shards} array tasks: {}, {}\nsubmit with: sh {}",
            plan.jobs.len(),
            written[0].display(),
            written[1].display(),
            written[2].display()
        )
        .map_err(io_error("stdout"))?;
    }
    if shards > plan.jobs.len() {
        eprintln!(
            "note: {shards} array tasks for {} jobs; tasks {}..{} have nothing to do",
            plan.jobs.len(),
            plan.jobs.len(),
            shards - 1
        );
    }
    Ok(())
}

/// Progress on stderr: a bar with an ETA on a terminal, else one line per finished job.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    lines: bool,
    total: usize,
    finished: AtomicUsize,
    skipped: AtomicUsize,
    start: Instant,
}

impl Progress {
    fn new(total: usize, json: bool) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = (terminal && !json).then(|| {
            let b = indicatif::ProgressBar::new(total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "sweep [{bar:30}] {pos}/{len} jobs  {msg}  {elapsed_precise} ETA {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b.enable_steady_tick(Duration::from_millis(500));
            b
        });
        Progress {
            bar,
            lines: !terminal,
            total,
            finished: AtomicUsize::new(0),
            skipped: AtomicUsize::new(0),
            start: Instant::now(),
        }
    }

    fn done(&self, r: &JobReport) {
        let k = self.finished.fetch_add(1, Ordering::SeqCst) + 1;
        if r.action == Action::Skipped {
            self.skipped.fetch_add(1, Ordering::SeqCst);
        }
        let what = match (r.action, r.cost) {
            (Action::Skipped, _) => "kept (valid result)".to_string(),
            (Action::Computed, Some(c)) => format!("cost {c:.6}"),
            (Action::Failed, _) => "failed".to_string(),
            (Action::Interrupted, _) => "interrupted".to_string(),
            (Action::Computed, None) => String::new(),
        };
        if let Some(b) = &self.bar {
            // Kept results take no time: leave them out of the bar's rate (and so its ETA).
            if r.action == Action::Skipped {
                b.set_length(b.length().unwrap_or(1).saturating_sub(1));
            } else {
                b.inc(1);
            }
            b.set_message(format!("{}: {what}", r.name));
        } else if self.lines {
            // The ETA assumes the remaining jobs take the mean time of those run so far.
            let ran = k - self.skipped.load(Ordering::SeqCst);
            let elapsed = self.start.elapsed().as_secs_f64();
            let eta = if ran == 0 {
                String::new()
            } else {
                format!(
                    "  ETA {:.0} s",
                    elapsed / ran as f64 * (self.total - k) as f64
                )
            };
            eprintln!(
                "[{k}/{}] {}: {what} ({:.1} s){eta}",
                self.total, r.name, r.wall_s
            );
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
