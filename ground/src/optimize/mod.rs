//! `ground optimize`: numerical joint optimization of structure and control (section 5.3).
//!
//! The value of a design is the mean over a task's initial states of the NMPC's converged
//! open-loop optimal cost ([`value`]); the tilt angles are searched by a particle swarm
//! ([`pso`]) whose best point is then polished by Nelder–Mead ([`polish`]). Designs whose
//! level-hover thrusts leave the limits (or that are not fully actuated) are rejected: their
//! value is `+∞`, so they never become a best point.
//!
//! A run writes, into `--out DIR`, after every swarm iteration and at the end:
//! `optimum.json` (the best design so far), `structure.toml` (loadable by `ground analyze`
//! and everything else that reads structure files) and `history.json` (the swarm's
//! convergence, for `ground plot convergence`). Ctrl-C stops the run after the current
//! iteration's designs and leaves the best-so-far files written (a second Ctrl-C exits at once).

pub mod design;
pub mod ocp;
pub mod polish;
pub mod pso;
pub mod rng;
pub mod value;

use std::cell::RefCell;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use fahex_core::manipulability::{dmm, gamma};
use fahex_core::model::{Structure, Vehicle};
use fahex_core::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{vehicle_from_spec, InputError, RotorFile, StructureFile};
use crate::task::Task;
use crate::CliError;
use design::DesignClass;
use polish::PolishSettings;
use pso::{IterationRecord, PsoSettings, PsoStop};
use value::{DesignValue, Evaluator, Rejection, ValueSettings, SUPPORTED_HORIZONS};

/// Arguments of `ground optimize`.
#[derive(Debug, Clone, clap::Args)]
pub struct OptimizeArgs {
    /// Structure class: PCTR and SCTR search (β, γ); GTR searches all 12 angles.
    #[arg(long, value_enum, default_value = "pctr")]
    pub class: DesignClass,
    /// Task: `lift`, `transport`, `manipulation` or a TOML file of initial states.
    #[arg(
        long,
        value_name = "lift|transport|manipulation|FILE",
        default_value = "lift"
    )]
    pub task: String,
    /// Horizon N (one of 1, 5, 10, 15, 20, 25, 30, 40, 50).
    #[arg(long, default_value_t = 10)]
    pub n: usize,
    /// Sampling period T, s.
    #[arg(long, default_value_t = 1.0)]
    pub t: f64,
    /// Input-weight scale μ of M = μ(ΓΓᵀ)⁻¹.
    #[arg(long, default_value_t = 1.0)]
    pub mu: f64,
    /// Vehicle constants: `table-3.2`, `unit` or a TOML file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Swarm size.
    #[arg(long, default_value_t = 30)]
    pub particles: usize,
    /// Swarm iterations (after the initial evaluation).
    #[arg(long, default_value_t = 100)]
    pub iterations: usize,
    /// Stop the swarm early when its best improved by less than 1e-9 (relative) for this
    /// many iterations.
    #[arg(long, value_name = "ITERATIONS")]
    pub stall: Option<usize>,
    /// Random seed of the swarm.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Range of every β, rad.
    #[arg(long, value_name = "LO,HI", default_value = "-1.0,1.0", value_parser = parse_range, allow_hyphen_values = true)]
    pub beta_range: (f64, f64),
    /// Range of every γ, rad.
    #[arg(long, value_name = "LO,HI", default_value = "-1.0,1.0", value_parser = parse_range, allow_hyphen_values = true)]
    pub gamma_range: (f64, f64),
    /// Start a particle at this design (`sctr:B,G`, `pctr:B,G`, or `gtr:` with 12 angles;
    /// repeatable). Any symmetric start suits a GTR search.
    #[arg(long, value_name = "CLASS:ANGLES")]
    pub start: Vec<String>,
    /// Skip the Nelder–Mead polish of the swarm's best design.
    #[arg(long)]
    pub no_polish: bool,
    /// Evaluation cap of the polish (default 100 per parameter).
    #[arg(long)]
    pub polish_evaluations: Option<usize>,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "optimize-out")]
    pub out: PathBuf,
    /// Print the optimum as one JSON object (and hide the progress bar).
    #[arg(long)]
    pub json: bool,
    /// The fail-safe constraint: reject designs where losing any one rotor leaves less than
    /// `--fail-safe-margin` times the weight of zero-torque thrust (no static hover).
    #[arg(long)]
    pub fail_safe: bool,
    /// The margin of `--fail-safe` (zero-torque thrust of the other five rotors over the
    /// weight).
    #[arg(long, value_name = "RATIO", default_value_t = 1.1)]
    pub fail_safe_margin: f64,
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("`{s}`: expected LO,HI in radians"))?;
    let lo: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("`{a}` is not a number"))?;
    let hi: f64 = b
        .trim()
        .parse()
        .map_err(|_| format!("`{b}` is not a number"))?;
    let half = std::f64::consts::FRAC_PI_2;
    if !(lo.is_finite() && hi.is_finite() && lo < hi && lo > -half && hi < half) {
        return Err(format!("`{s}`: need -π/2 < LO < HI < π/2"));
    }
    Ok((lo, hi))
}

/// Everything one optimization needs (the parsed command line).
#[derive(Debug, Clone)]
pub struct Config {
    /// Structure class.
    pub class: DesignClass,
    /// The task.
    pub task: Task,
    /// How the task was given.
    pub task_spec: String,
    /// Vehicle constants.
    pub vehicle: Vehicle,
    /// How the vehicle was given (for the record).
    pub vehicle_spec: String,
    /// Inner problem settings.
    pub value: ValueSettings,
    /// Swarm settings.
    pub pso: PsoSettings,
    /// β range, rad.
    pub beta_range: (f64, f64),
    /// γ range, rad.
    pub gamma_range: (f64, f64),
    /// Start points (parameters of `class`).
    pub starts: Vec<Vec<f64>>,
    /// Polish settings, `None` to skip.
    pub polish: Option<PolishSettings>,
}

impl Config {
    /// The configuration of a command line.
    pub fn from_args(a: &OptimizeArgs) -> Result<Self, InputError> {
        let vehicle = vehicle_from_spec(&a.vehicle)?;
        let task = Task::from_spec(&a.task)?;
        if !SUPPORTED_HORIZONS.contains(&a.n) {
            return Err(InputError::whole(
                "--n",
                format!("horizon {} is not one of {SUPPORTED_HORIZONS:?}", a.n),
            ));
        }
        if !(a.t > 0.0 && a.t.is_finite()) {
            return Err(InputError::whole(
                "--t",
                "must be a positive number of seconds",
            ));
        }
        if !(a.mu > 0.0 && a.mu.is_finite()) {
            return Err(InputError::whole("--mu", "must be positive"));
        }
        if a.particles == 0 {
            return Err(InputError::whole("--particles", "must be at least 1"));
        }
        if !(a.fail_safe_margin > 0.0 && a.fail_safe_margin.is_finite()) {
            return Err(InputError::whole(
                "--fail-safe-margin",
                "must be a positive ratio",
            ));
        }
        let starts = a
            .start
            .iter()
            .map(|s| design::parse_start(s, a.class))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| InputError::whole("--start", e))?;
        let dim = a.class.dim();
        Ok(Config {
            class: a.class,
            task,
            task_spec: a.task.clone(),
            vehicle,
            vehicle_spec: a.vehicle.clone(),
            value: ValueSettings {
                fail_safe_margin: a.fail_safe.then_some(a.fail_safe_margin),
                ..ValueSettings::new(a.n, a.t, a.mu)
            },
            pso: PsoSettings {
                particles: a.particles,
                iterations: a.iterations,
                stall_iterations: a.stall,
                seed: a.seed,
                ..PsoSettings::default()
            },
            beta_range: a.beta_range,
            gamma_range: a.gamma_range,
            starts,
            polish: (!a.no_polish).then(|| PolishSettings {
                max_evaluations: a.polish_evaluations.unwrap_or(100 * dim),
                ..PolishSettings::default()
            }),
        })
    }
}

/// The optimum as written to `optimum.json` (and printed by `--json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Optimum {
    /// `pctr`, `sctr` or `gtr`.
    pub class: String,
    /// β, rad (PCTR / SCTR).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub beta: Option<f64>,
    /// γ, rad (PCTR / SCTR).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub gamma: Option<f64>,
    /// β_i per rotor, rad (GTR).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub betas: Option<[f64; 6]>,
    /// γ_i per rotor, rad (GTR).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub gammas: Option<[f64; 6]>,
    /// Design value: mean optimal cost over the initial states.
    pub cost: f64,
    /// Optimal cost per initial state.
    pub per_state_costs: Vec<f64>,
    /// Total DMM |det Γ| of the optimum.
    pub w_d: f64,
    /// Hover thrust margin of the optimum, N.
    pub hover_margin_n: f64,
    /// Smallest single-rotor-loss margin of the optimum (zero-torque thrust of the other five
    /// over the weight).
    pub rotor_loss_margin: f64,
    /// The fail-safe constraint's margin, when it was on.
    pub fail_safe_margin: Option<f64>,
    /// Designs evaluated (swarm and polish, rejected ones included).
    pub evaluations: usize,
    /// Designs rejected (hover infeasible, not fully actuated, failed solve).
    pub rejected: usize,
    /// NMPC solves run.
    pub solves: u64,
    /// Wall time, s.
    pub wall_s: f64,
    /// NMPC solves per second of wall time.
    pub solves_per_s: f64,
    /// Best value the swarm found before the polish.
    pub swarm_cost: f64,
    /// Designs evaluated by the polish.
    pub polish_evaluations: usize,
    /// Whether the polish met its tolerances.
    pub polish_converged: bool,
    /// Inner solves at the optimum that hit the iteration cap.
    pub not_converged_solves: usize,
    /// Largest final projected-gradient norm at the optimum.
    pub max_projected_gradient: f64,
    /// `running` (a checkpoint), `complete`, `stalled` or `interrupted`.
    pub status: String,
    /// Task name.
    pub task: String,
    /// Task as given (`lift`, `transport`, `manipulation` or a file path).
    #[serde(default)]
    pub task_spec: String,
    /// Number of initial states.
    pub states: usize,
    /// Horizon N.
    pub n: usize,
    /// Period T, s.
    pub t: f64,
    /// μ.
    pub mu: f64,
    /// Vehicle as given.
    pub vehicle: String,
    /// Swarm size.
    pub particles: usize,
    /// Swarm iterations completed.
    pub iterations: usize,
    /// Seed.
    pub seed: u64,
    /// β range, rad.
    pub beta_range: [f64; 2],
    /// γ range, rad.
    pub gamma_range: [f64; 2],
}

/// One polish step for the convergence record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolishRecord {
    /// Polish evaluations so far.
    pub evaluation: usize,
    /// Best value so far.
    pub best: f64,
}

/// One swarm iteration as written to `history.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryIteration {
    /// 0 for the initial swarm.
    pub iteration: usize,
    /// Global best so far (`null` while none is feasible).
    pub best: Option<f64>,
    /// Mean of this iteration's feasible values.
    pub mean: Option<f64>,
    /// Rejected particles.
    pub rejected: usize,
    /// Best parameters so far.
    pub best_x: Vec<f64>,
    /// Particle parameters.
    pub positions: Vec<Vec<f64>>,
    /// Particle values (`null` when rejected).
    pub values: Vec<Option<f64>>,
}

/// The convergence record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct History {
    /// Class name.
    pub class: String,
    /// Task name.
    pub task: String,
    /// Lower bounds of the parameters.
    pub lo: Vec<f64>,
    /// Upper bounds of the parameters.
    pub hi: Vec<f64>,
    /// The swarm iterations.
    pub iterations: Vec<HistoryIteration>,
    /// The polish.
    pub polish: Vec<PolishRecord>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The best design seen so far.
#[derive(Debug, Clone)]
struct Best {
    x: Vec<f64>,
    value: DesignValue,
}

/// Progress of a run, reported after each swarm iteration and each polish evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// A swarm iteration finished (0 is the initial swarm).
    Iteration {
        /// Iteration index.
        iteration: usize,
        /// Best value so far.
        best: f64,
    },
    /// A polish evaluation finished.
    Polish {
        /// Polish evaluations so far.
        evaluation: usize,
        /// Best value so far.
        best: f64,
    },
}

/// The outcome of [`optimize`].
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The optimum (also written to `out/optimum.json`).
    pub optimum: Optimum,
    /// The optimum's structure.
    pub structure: Structure,
    /// The convergence record.
    pub history: History,
}

struct Counters {
    solves: AtomicU64,
    evaluations: AtomicU64,
    rejected: AtomicU64,
}

impl Counters {
    fn evaluate(
        &self,
        evaluator: &Evaluator,
        config: &Config,
        x: &[f64],
        stop: &AtomicBool,
    ) -> Result<DesignValue, Rejection> {
        let r = config
            .class
            .structure(&config.vehicle, x)
            .map_err(Rejection::Invalid)
            .and_then(|s| evaluator.evaluate(&s, stop));
        match &r {
            Err(Rejection::Interrupted) => {}
            Err(Rejection::SolveFailed { .. }) => {
                self.evaluations.fetch_add(1, Ordering::Relaxed);
                self.rejected.fetch_add(1, Ordering::Relaxed);
                self.solves
                    .fetch_add(evaluator.states().len() as u64, Ordering::Relaxed);
            }
            Err(_) => {
                self.evaluations.fetch_add(1, Ordering::Relaxed);
                self.rejected.fetch_add(1, Ordering::Relaxed);
            }
            Ok(v) => {
                self.evaluations.fetch_add(1, Ordering::Relaxed);
                self.solves
                    .fetch_add(v.per_state.len() as u64, Ordering::Relaxed);
            }
        }
        r
    }
}

/// Runs the optimization: swarm, then polish, writing the output files into `out` after
/// every swarm iteration and at the end (when `out` is given). `stop` interrupts it between
/// designs; the result is then the best so far with status `interrupted`.
pub fn optimize(
    config: &Config,
    out: Option<&Path>,
    stop: &AtomicBool,
    mut progress: impl FnMut(Progress),
) -> Result<Outcome, CliError> {
    let start = Instant::now();
    let states = config
        .task
        .nmpc_states(config.value.period_s)
        .map_err(|(i, e)| {
            InputError::field(&config.task.name, format!("states[{i}]"), e.to_string())
        })?;
    let evaluator = Evaluator::new(config.value, states)
        .ok_or_else(|| InputError::whole("--n", "unsupported horizon"))?;
    let (lo, hi) = design::bounds(config.class, config.beta_range, config.gamma_range);
    let counters = Counters {
        solves: AtomicU64::new(0),
        evaluations: AtomicU64::new(0),
        rejected: AtomicU64::new(0),
    };
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)?;
    }
    let best: RefCell<Option<Best>> = RefCell::new(None);
    let history = RefCell::new(History {
        class: config.class.name().into(),
        task: config.task.name.clone(),
        lo: lo.clone(),
        hi: hi.clone(),
        iterations: Vec::new(),
        polish: Vec::new(),
    });
    let write_error: RefCell<Option<std::io::Error>> = RefCell::new(None);
    let snapshot = |status: &str, swarm_cost: f64, iterations: usize, polish: (usize, bool)| {
        let b = best.borrow();
        b.as_ref().map(|b| {
            let elapsed = start.elapsed().as_secs_f64();
            let solves = counters.solves.load(Ordering::Relaxed);
            build_optimum(
                config,
                b,
                OptimumStats {
                    evaluations: counters.evaluations.load(Ordering::Relaxed) as usize,
                    rejected: counters.rejected.load(Ordering::Relaxed) as usize,
                    solves,
                    wall_s: elapsed,
                    swarm_cost,
                    polish_evaluations: polish.0,
                    polish_converged: polish.1,
                    status: status.into(),
                    iterations,
                },
            )
        })
    };
    let save = |status: &str, swarm_cost: f64, iterations: usize, polish: (usize, bool)| {
        let (Some(dir), Some((opt, s))) = (out, snapshot(status, swarm_cost, iterations, polish))
        else {
            return;
        };
        if let Err(e) = write_outputs(dir, &opt, &s, config, &history.borrow()) {
            write_error.borrow_mut().get_or_insert(e);
        }
    };

    let objective = |xs: &[Vec<f64>]| -> Option<Vec<f64>> {
        let results: Vec<Result<DesignValue, Rejection>> = xs
            .par_iter()
            .map(|x| counters.evaluate(&evaluator, config, x, stop))
            .collect();
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        let mut b = best.borrow_mut();
        let values = results
            .into_iter()
            .zip(xs)
            .map(|(r, x)| match r {
                Ok(v) => {
                    let m = v.mean;
                    if b.as_ref().is_none_or(|cur| m < cur.value.mean) {
                        *b = Some(Best {
                            x: x.clone(),
                            value: v,
                        });
                    }
                    m
                }
                Err(_) => f64::INFINITY,
            })
            .collect();
        Some(values)
    };
    let record = |r: &IterationRecord| {
        history.borrow_mut().iterations.push(HistoryIteration {
            iteration: r.iteration,
            best: finite(r.best_value),
            mean: finite(r.mean_value),
            rejected: r.rejected,
            best_x: r.best_x.clone(),
            positions: r.positions.clone(),
            values: r.values.iter().map(|v| finite(*v)).collect(),
        });
        progress(Progress::Iteration {
            iteration: r.iteration,
            best: r.best_value,
        });
        save("running", r.best_value, r.iteration, (0, false));
    };
    let swarm = pso::run(&lo, &hi, &config.pso, &config.starts, objective, record);
    let mut status = match swarm.stop {
        PsoStop::Iterations => "complete",
        PsoStop::Stalled => "stalled",
        PsoStop::Interrupted => "interrupted",
    };
    let mut polish_stats = (0, false);
    if let (Some(ps), "complete" | "stalled") = (&config.polish, status) {
        let x0 = best.borrow().as_ref().map(|b| (b.x.clone(), b.value.mean));
        if let Some((x0, f0)) = x0 {
            let mut n = 0;
            let r = polish::nelder_mead(&x0, f0, &lo, &hi, ps, |x| {
                let r = counters.evaluate(&evaluator, config, x, stop);
                if stop.load(Ordering::Relaxed) {
                    return None;
                }
                n += 1;
                let v = match r {
                    Ok(v) => {
                        let m = v.mean;
                        let mut b = best.borrow_mut();
                        if b.as_ref().is_none_or(|cur| m < cur.value.mean) {
                            *b = Some(Best {
                                x: x.to_vec(),
                                value: v,
                            });
                        }
                        m
                    }
                    Err(_) => f64::INFINITY,
                };
                let cur = best
                    .borrow()
                    .as_ref()
                    .map_or(f64::INFINITY, |b| b.value.mean);
                history.borrow_mut().polish.push(PolishRecord {
                    evaluation: n,
                    best: cur,
                });
                progress(Progress::Polish {
                    evaluation: n,
                    best: cur,
                });
                Some(v)
            });
            polish_stats = (r.evaluations, r.converged);
            if r.interrupted {
                status = "interrupted";
            }
        }
    }
    save(status, swarm.best_value, swarm.iterations, polish_stats);
    if let Some(e) = write_error.borrow_mut().take() {
        return Err(CliError::Io(e));
    }
    let Some((optimum, structure)) =
        snapshot(status, swarm.best_value, swarm.iterations, polish_stats)
    else {
        return Err(CliError::Input(InputError::whole(
            "--beta-range/--gamma-range",
            if status == "interrupted" {
                "interrupted before any design was evaluated".to_string()
            } else {
                "every design in the search box was rejected (hover infeasible or not fully \
                 actuated)"
                    .to_string()
            },
        )));
    };
    Ok(Outcome {
        optimum,
        structure,
        history: history.into_inner(),
    })
}

struct OptimumStats {
    evaluations: usize,
    rejected: usize,
    solves: u64,
    wall_s: f64,
    swarm_cost: f64,
    polish_evaluations: usize,
    polish_converged: bool,
    status: String,
    iterations: usize,
}

fn build_optimum(config: &Config, b: &Best, st: OptimumStats) -> (Optimum, Structure) {
    // The best point was evaluated, so its structure exists.
    let s = config
        .class
        .structure(&config.vehicle, &b.x)
        .expect("evaluated design has a structure");
    let w_d = gamma(&s, &Vector3::zeros())
        .ok()
        .and_then(|g| dmm(&g))
        .map_or(f64::NAN, |d| d.w_d);
    let (betas, gammas) = config.class.rotor_angles(&b.x);
    let gtr = config.class == DesignClass::Gtr;
    let opt = Optimum {
        class: config.class.name().into(),
        beta: (!gtr).then(|| b.x[0]),
        gamma: (!gtr).then(|| b.x[1]),
        betas: gtr.then_some(betas),
        gammas: gtr.then_some(gammas),
        cost: b.value.mean,
        per_state_costs: b.value.per_state.clone(),
        w_d,
        hover_margin_n: b.value.hover_margin,
        rotor_loss_margin: b.value.rotor_loss_margin,
        fail_safe_margin: config.value.fail_safe_margin,
        evaluations: st.evaluations,
        rejected: st.rejected,
        solves: st.solves,
        wall_s: st.wall_s,
        solves_per_s: if st.wall_s > 0.0 {
            st.solves as f64 / st.wall_s
        } else {
            0.0
        },
        swarm_cost: st.swarm_cost,
        polish_evaluations: st.polish_evaluations,
        polish_converged: st.polish_converged,
        not_converged_solves: b.value.not_converged,
        max_projected_gradient: b.value.max_projected_gradient,
        status: st.status,
        task: config.task.name.clone(),
        task_spec: config.task_spec.clone(),
        states: config.task.states.len(),
        n: config.value.horizon,
        t: config.value.period_s,
        mu: config.value.mu,
        vehicle: config.vehicle_spec.clone(),
        particles: config.pso.particles,
        iterations: st.iterations,
        seed: config.pso.seed,
        beta_range: [config.beta_range.0, config.beta_range.1],
        gamma_range: [config.gamma_range.0, config.gamma_range.1],
    };
    (opt, s)
}

/// The structure file of an optimum: `class`/`beta`/`gamma` for PCTR and SCTR, six explicit
/// rotors for GTR, after a comment header recording how it was found.
pub fn structure_toml(opt: &Optimum, s: &Structure) -> String {
    let file = match (opt.beta, opt.gamma) {
        (Some(beta), Some(gamma)) => StructureFile {
            class: Some(opt.class.clone()),
            beta: Some(beta),
            gamma: Some(gamma),
            rotors: None,
        },
        _ => StructureFile {
            class: None,
            beta: None,
            gamma: None,
            rotors: Some(
                s.rotors
                    .iter()
                    .map(|r| RotorFile {
                        pos: r.pos.into(),
                        axis: None,
                        rot: Some(core::array::from_fn(|i| {
                            core::array::from_fn(|j| r.rot[(i, j)])
                        })),
                        spin: r.spin,
                        f_min_n: None,
                        f_max_n: None,
                    })
                    .collect(),
            ),
        },
    };
    let mut text = format!(
        "# fahex structure from `ground optimize`: class {}, task {} ({} states), N = {}, \
         T = {} s, mu = {}\n# design value {:.6} ({}), vehicle {}\n",
        opt.class, opt.task, opt.states, opt.n, opt.t, opt.mu, opt.cost, opt.status, opt.vehicle
    );
    if let (Some(b), Some(g)) = (&opt.betas, &opt.gammas) {
        text.push_str(&format!("# betas  = {b:?}\n# gammas = {g:?}\n"));
    }
    // Serialising plain data into TOML cannot fail.
    text.push_str(&toml::to_string(&file).unwrap_or_default());
    text
}

fn write_atomic(path: &Path, contents: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents)?;
    std::fs::rename(&tmp, path)
}

fn write_outputs(
    dir: &Path,
    opt: &Optimum,
    s: &Structure,
    _config: &Config,
    history: &History,
) -> std::io::Result<()> {
    let json = serde_json::to_string_pretty(opt).map_err(std::io::Error::other)?;
    write_atomic(&dir.join("optimum.json"), &(json + "\n"))?;
    write_atomic(&dir.join("structure.toml"), &structure_toml(opt, s))?;
    let h = serde_json::to_string(history).map_err(std::io::Error::other)?;
    write_atomic(&dir.join("history.json"), &(h + "\n"))
}

/// Set by the Ctrl-C handler.
static STOP: AtomicBool = AtomicBool::new(false);

/// `ground optimize`.
pub fn run(args: &OptimizeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = Config::from_args(args)?;
    // A second Ctrl-C while the first is being honoured exits at once. Installing fails only if
    // a handler exists already (a second run in the same process), which then serves.
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    STOP.store(false, Ordering::SeqCst);
    let bar = if args.json || !std::io::stderr().is_terminal() {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(config.pso.iterations as u64 + 1);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} it  best {msg}  {elapsed_precise} ETA {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b.set_prefix(format!("{} {}", config.class.name(), config.task.name));
        b
    };
    let outcome = optimize(&config, Some(&args.out), &STOP, |p| match p {
        Progress::Iteration { best, .. } => {
            bar.inc(1);
            bar.set_message(format!("{best:.6}"));
        }
        Progress::Polish { evaluation, best } => {
            if evaluation == 1 {
                bar.set_prefix("polish");
            }
            bar.set_message(format!("{best:.6} ({evaluation} polish designs)"));
            bar.tick();
        }
    });
    bar.finish_and_clear();
    let outcome = outcome?;
    let o = &outcome.optimum;
    if args.json {
        let line = serde_json::to_string(o).map_err(std::io::Error::other)?;
        writeln!(out, "{line}")?;
    } else {
        write!(out, "{}", summary(o, &args.out))?;
    }
    if o.status == "interrupted" {
        eprintln!(
            "interrupted: the best design so far is written to {}",
            args.out.display()
        );
    }
    Ok(())
}

/// The human-readable summary of an optimum.
pub fn summary(o: &Optimum, dir: &Path) -> String {
    let mut s = String::new();
    s += &format!(
        "class    {}   task {} ({} states)   N = {}, T = {} s, mu = {}\n",
        o.class, o.task, o.states, o.n, o.t, o.mu
    );
    match (o.beta, o.gamma, &o.betas, &o.gammas) {
        (Some(b), Some(g), _, _) => {
            s += &format!("optimum  beta = {b:.6} rad, gamma = {g:.6} rad\n");
        }
        (_, _, Some(b), Some(g)) => {
            let f = |a: &[f64; 6]| {
                a.iter()
                    .map(|v| format!("{v:.5}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            s += &format!("optimum  betas  = [{}] rad\n", f(b));
            s += &format!("         gammas = [{}] rad\n", f(g));
        }
        _ => {}
    }
    s += &format!(
        "cost     {:.6} (mean optimal cost; swarm best {:.6})\n",
        o.cost, o.swarm_cost
    );
    s += &format!(
        "design   w_d = {:.4e}, hover margin {:.3} N, one rotor lost: {:.3} x the weight{}\n",
        o.w_d,
        o.hover_margin_n,
        o.rotor_loss_margin,
        o.fail_safe_margin
            .map_or(String::new(), |m| format!(" (fail-safe constraint >= {m})"))
    );
    s +=
        &format!(
        "search   {} particles x {} iterations, {} designs ({} rejected), polish {} designs{}\n",
        o.particles,
        o.iterations,
        o.evaluations,
        o.rejected,
        o.polish_evaluations,
        if o.polish_converged { " (converged)" } else { "" }
    );
    s += &format!(
        "time     {:.2} s wall, {} NMPC solves, {:.0} solves/s\n",
        o.wall_s, o.solves, o.solves_per_s
    );
    s += &format!("status   {}\n", o.status);
    s += &format!(
        "written  {}/{{optimum.json, structure.toml, history.json}}\n",
        dir.display()
    );
    s
}
