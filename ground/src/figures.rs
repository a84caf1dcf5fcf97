//! `ground plot`: the figures of the design workflow, as PNG.
//!
//! - `structure`: the rotor layout seen from above (x–y) and from the side (x–z), with each
//!   rotor's disc and thrust axis (colour by spin).
//! - `dme`: the translational and rotational dynamic manipulability ellipsoids (Definition
//!   3.5, Figs. 3.11-3.13) at the centre of mass, as their shadows on the coordinate planes
//!   (the shadow of `{Γ_t f : ‖f‖ ≤ 1}` on the plane of axes `i, j` is the ellipse of the
//!   2×2 block `(Γ_tΓ_tᵀ)_{ij}`), for one or more structures.
//! - `trajectories`: open-loop optimal trajectories of sampled initial states of a task
//!   (Fig. 5.15): paths from the side and from above with the body's thrust axis drawn along
//!   them, and the body tilt over time.
//! - `convergence`: the swarm's best and mean value per iteration, the particles' paths in
//!   parameter space (PCTR/SCTR) or the best parameters per iteration (GTR), and the polish.
//! - `all`: the four figures of an `ground optimize` output directory, written into it.

use std::path::{Path, PathBuf};

use fahex_core::manipulability::gamma;
use fahex_core::model::Structure;
use fahex_core::nmpc::pose_from_psi;
use fahex_core::{Matrix3, Vector3};

use crate::config::{structure_from_spec, vehicle_from_spec, InputError};
use crate::optimize::value::{optimal_trajectory, problem, ValueSettings, SUPPORTED_HORIZONS};
use crate::optimize::{History, Optimum};
use crate::plot::{Figure, LineChart, Panel, PlotError, Rgb, Series, PALETTE};
use crate::task::Task;
use crate::CliError;

/// Arguments of `ground plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// Which figure.
    #[command(subcommand)]
    pub figure: FigureKind,
}

/// Common structure options.
#[derive(Debug, Clone, clap::Args)]
pub struct StructureOpts {
    /// Vehicle constants: `table-3.2`, `unit` or a TOML file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Rotor layout: `sctr:B,G`, `pctr:B,G`, `kaufman`, `okuma` or a structure TOML file.
    #[arg(long, value_name = "SPEC|FILE", default_value = "sctr:0,0.8148")]
    pub structure: String,
}

/// The figures.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum FigureKind {
    /// Rotor layout from above and from the side with rotor axes.
    Structure {
        #[command(flatten)]
        s: StructureOpts,
        /// Output PNG.
        #[arg(long, default_value = "structure.png")]
        out: PathBuf,
    },
    /// Translational and rotational DMEs (shadows on the coordinate planes).
    Dme {
        /// Vehicle constants: `table-3.2`, `unit` or a TOML file.
        #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
        vehicle: String,
        /// Rotor layouts to compare (repeatable).
        #[arg(long, value_name = "SPEC|FILE", default_value = "sctr:0,0.8148")]
        structure: Vec<String>,
        /// Output PNG.
        #[arg(long, default_value = "dme.png")]
        out: PathBuf,
    },
    /// Sampled open-loop optimal trajectories of a task (section 5.3 cost).
    Trajectories {
        #[command(flatten)]
        s: StructureOpts,
        /// Task: `lift`, `transport`, `manipulation` or a TOML file.
        #[arg(long, default_value = "transport")]
        task: String,
        /// Horizon N.
        #[arg(long, default_value_t = 20)]
        n: usize,
        /// Period T, s.
        #[arg(long, default_value_t = 0.2)]
        t: f64,
        /// μ of M = μ(ΓΓᵀ)⁻¹.
        #[arg(long, default_value_t = 1.0)]
        mu: f64,
        /// Number of initial states drawn (evenly spaced through the task's list).
        #[arg(long, default_value_t = 8)]
        samples: usize,
        /// Output PNG.
        #[arg(long, default_value = "trajectories.png")]
        out: PathBuf,
    },
    /// Swarm convergence from a `history.json` of `ground optimize`.
    Convergence {
        /// The history file.
        history: PathBuf,
        /// Output PNG.
        #[arg(long, default_value = "convergence.png")]
        out: PathBuf,
    },
    /// All four figures of an optimization output directory, written into it.
    All {
        /// The `--out` directory of `ground optimize`.
        dir: PathBuf,
        /// Number of sampled trajectories.
        #[arg(long, default_value_t = 8)]
        samples: usize,
    },
}

fn plot_err(e: PlotError) -> CliError {
    CliError::Io(std::io::Error::other(e.to_string()))
}

const SPIN_PLUS: Rgb = Rgb(214, 39, 40);
const SPIN_MINUS: Rgb = Rgb(31, 119, 180);
const FRAME: Rgb = Rgb(90, 90, 90);

/// Breaks between polyline pieces inside one series.
const GAP: (f64, f64) = (f64::NAN, f64::NAN);

/// A path as separate two-point pieces: the bitmap backend joins thick polylines with mitres,
/// which spike far out where a path turns back on itself (as an overshooting trajectory does).
fn pieces(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(3 * points.len());
    for w in points.windows(2) {
        out.extend([w[0], w[1], GAP]);
    }
    out
}

/// The structure figure: top view (x–y) and side view (x–z).
pub fn structure_figure(s: &Structure, title: &str) -> Figure {
    let arm = s
        .rotors
        .iter()
        .map(|r| r.pos.norm())
        .fold(0.0, f64::max)
        .max(1e-3);
    let disc = 0.35 * arm;
    let axis_len = 0.6 * arm;
    let lim = arm + disc + 0.05 * arm;
    let view = |a: usize, b: usize, name: &str, xl: &str, yl: &str| {
        let mut frame = Vec::new();
        let mut plus = Vec::new();
        let mut minus = Vec::new();
        let mut axes_p = Vec::new();
        let mut axes_m = Vec::new();
        for r in &s.rotors {
            frame.extend([(0.0, 0.0), (r.pos[a], r.pos[b]), GAP]);
            let (e1, e2) = (r.rot.column(0), r.rot.column(1));
            let ring: Vec<(f64, f64)> = (0..=48)
                .map(|k| {
                    let phi = k as f64 / 48.0 * std::f64::consts::TAU;
                    let p = r.pos + (e1 * phi.cos() + e2 * phi.sin()) * disc;
                    (p[a], p[b])
                })
                .collect();
            let tip = r.pos + r.axis() * axis_len;
            let (ring_to, axis_to) = if r.spin > 0 {
                (&mut plus, &mut axes_p)
            } else {
                (&mut minus, &mut axes_m)
            };
            ring_to.extend(ring);
            ring_to.push(GAP);
            axis_to.extend([(r.pos[a], r.pos[b]), (tip[a], tip[b]), GAP]);
        }
        LineChart::new(name)
            .x_label(xl)
            .y_label(yl)
            .x_range(-lim, lim)
            .y_range(-lim, lim)
            .series(Series::new("", frame).color(FRAME))
            .series(Series::new("disc, spin +1", plus).color(SPIN_PLUS))
            .series(Series::new("disc, spin -1", minus).color(SPIN_MINUS))
            .series(Series::new("thrust axis, spin +1", axes_p).color(Rgb(120, 0, 0)))
            .series(Series::new("thrust axis, spin -1", axes_m).color(Rgb(0, 40, 120)))
    };
    Figure::new(1300, 640)
        .title(title)
        .cols(2)
        .panel(Panel::Lines(view(0, 1, "from above", "x [m]", "y [m]")))
        .panel(Panel::Lines(view(0, 2, "from the side", "x [m]", "z [m]")))
}

/// Boundary of the ellipse `{x : xᵀ A⁻¹ x ≤ 1}` of a 2×2 SPD block `A`.
fn ellipse(a: [[f64; 2]; 2]) -> Vec<(f64, f64)> {
    // x = L (cos φ, sin φ) with A = L Lᵀ.
    let l11 = a[0][0].max(0.0).sqrt();
    let l21 = if l11 > 0.0 { a[1][0] / l11 } else { 0.0 };
    let l22 = (a[1][1] - l21 * l21).max(0.0).sqrt();
    (0..=96)
        .map(|k| {
            let phi = k as f64 / 96.0 * std::f64::consts::TAU;
            let (c, s) = (phi.cos(), phi.sin());
            (l11 * c, l21 * c + l22 * s)
        })
        .collect()
}

/// The DME figure for `structures` (label, structure).
pub fn dme_figure(structures: &[(String, Structure)]) -> Result<Figure, CliError> {
    let mut grams: Vec<(String, Matrix3<f64>, Matrix3<f64>)> = Vec::new();
    for (label, s) in structures {
        let g = gamma(s, &Vector3::zeros()).map_err(|e| InputError::whole(label, e.to_string()))?;
        let gt = g.fixed_view::<3, 6>(0, 0).into_owned();
        let gr = g.fixed_view::<3, 6>(3, 0).into_owned();
        grams.push((label.clone(), gt * gt.transpose(), gr * gr.transpose()));
    }
    let planes = [(0, 1, "x", "y"), (0, 2, "x", "z"), (1, 2, "y", "z")];
    let mut fig = Figure::new(1500, 960)
        .title("dynamic manipulability ellipsoids at the centre of mass (unit thrust norm)")
        .cols(3);
    for (part, unit) in [("translational", "m/s²/N"), ("rotational", "rad/s²/N")] {
        let lim = grams
            .iter()
            .map(|(_, t, r)| {
                let m = if part == "translational" { t } else { r };
                (0..3).map(|i| m[(i, i)].sqrt()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
            * 1.1;
        for &(i, j, a, b) in &planes {
            let mut chart = LineChart::new(format!("{part}: {a}-{b}"))
                .x_label(format!("{a} [{unit}]"))
                .y_label(format!("{b} [{unit}]"))
                .x_range(-lim, lim)
                .y_range(-lim, lim);
            for (k, (label, t, r)) in grams.iter().enumerate() {
                let m = if part == "translational" { t } else { r };
                let block = [[m[(i, i)], m[(i, j)]], [m[(j, i)], m[(j, j)]]];
                chart = chart.series(
                    Series::new(label.clone(), ellipse(block)).color(PALETTE[k % PALETTE.len()]),
                );
            }
            fig = fig.panel(Panel::Lines(chart));
        }
    }
    Ok(fig)
}

/// Evenly spaced indices `0..len`, at most `k` of them.
fn sample_indices(len: usize, k: usize) -> Vec<usize> {
    let k = k.clamp(1, len.max(1));
    (0..k).map(|i| i * len / k).collect()
}

/// The trajectory figure.
pub fn trajectories_figure(
    s: &Structure,
    task: &Task,
    settings: &ValueSettings,
    samples: usize,
    title: &str,
) -> Result<Figure, CliError> {
    if !SUPPORTED_HORIZONS.contains(&settings.horizon) {
        return Err(
            InputError::whole("--n", format!("horizon not one of {SUPPORTED_HORIZONS:?}")).into(),
        );
    }
    let p = problem(s, settings).map_err(|e| InputError::whole("--structure", e.to_string()))?;
    let t = settings.period_s;
    let tick = 0.06
        * task
            .states
            .iter()
            .map(|x| x.position.norm())
            .fold(1.0, f64::max);
    let mut side = LineChart::new("from the side (thrust axis every step)")
        .x_label("x [m]")
        .y_label("z [m]");
    let mut top = LineChart::new("from above")
        .x_label("x [m]")
        .y_label("y [m]");
    let mut tilt = LineChart::new("body tilt")
        .x_label("t [s]")
        .y_label("tilt [deg]");
    let mut dist = LineChart::new("distance to the origin")
        .x_label("t [s]")
        .y_label("|p| [m]");
    let mut total = 0.0;
    let mut lim: f64 = 0.0;
    let idx = sample_indices(task.states.len(), samples);
    for (k, &i) in idx.iter().enumerate() {
        let x0 = task.states[i]
            .nmpc_state(t)
            .map_err(|e| InputError::field(&task.name, format!("states[{i}]"), e.to_string()))?;
        let (out, traj) = optimal_trajectory(&p, &x0, settings).ok_or_else(|| {
            InputError::field(
                &task.name,
                format!("states[{i}]"),
                "optimal-control solve failed",
            )
        })?;
        total += out.cost;
        let color = PALETTE[k % PALETTE.len()];
        let poses: Vec<(Matrix3<f64>, Vector3<f64>)> =
            traj.iter().map(|(x, _)| pose_from_psi(&x.psi)).collect();
        let path = |a: usize, b: usize| -> Vec<(f64, f64)> {
            let pts: Vec<(f64, f64)> = poses.iter().map(|(_, p)| (p[a], p[b])).collect();
            pieces(&pts)
        };
        lim = poses.iter().fold(lim, |m, (_, p)| m.max(p.amax()));
        let mut ticks = Vec::new();
        for (r, pos) in &poses {
            let tip = pos + r.column(2) * tick;
            ticks.extend([(pos.x, pos.z), (tip.x, tip.z), GAP]);
        }
        let label = format!("state {i}");
        side = side
            .series(Series::new(label.clone(), path(0, 2)).color(color))
            .series(Series::new("", ticks).color(color));
        top = top.series(Series::new(label.clone(), path(0, 1)).color(color));
        let tl: Vec<(f64, f64)> = poses
            .iter()
            .enumerate()
            .map(|(k, (r, _))| (k as f64 * t, r[(2, 2)].clamp(-1.0, 1.0).acos().to_degrees()))
            .collect();
        tilt = tilt.series(Series::new("", tl).color(color));
        let dl: Vec<(f64, f64)> = poses
            .iter()
            .enumerate()
            .map(|(k, (_, p))| (k as f64 * t, p.norm()))
            .collect();
        dist = dist.series(Series::new("", dl).color(color));
    }
    // Same scale on both axes of the path views.
    let lim = (lim + tick) * 1.08;
    side = side.x_range(-lim, lim).y_range(-lim, lim);
    top = top.x_range(-lim, lim).y_range(-lim, lim);
    let title = format!(
        "{title}: {} of {} states, N = {}, T = {} s, mean cost of the samples {:.4}",
        idx.len(),
        task.states.len(),
        settings.horizon,
        settings.period_s,
        total / idx.len() as f64
    );
    Ok(Figure::new(1400, 1000)
        .title(title)
        .cols(2)
        .panel(Panel::Lines(side))
        .panel(Panel::Lines(top))
        .panel(Panel::Lines(tilt))
        .panel(Panel::Lines(dist)))
}

/// The convergence figure of a history.
pub fn convergence_figure(h: &History) -> Figure {
    let its = &h.iterations;
    let best: Vec<(f64, f64)> = its
        .iter()
        .filter_map(|r| r.best.map(|b| (r.iteration as f64, b)))
        .collect();
    let mean: Vec<(f64, f64)> = its
        .iter()
        .filter_map(|r| r.mean.map(|m| (r.iteration as f64, m)))
        .collect();
    let values = LineChart::new("design value per iteration")
        .x_label("iteration")
        .y_label("mean optimal cost")
        .series(Series::new("swarm mean", mean))
        .series(Series::new("best so far", best.clone()));
    let last = best.last().map_or(0.0, |b| b.1);
    let gap: Vec<(f64, f64)> = best
        .iter()
        .map(|&(i, b)| (i, ((b - last).max(0.0) + 1e-12).log10()))
        .collect();
    let gap_chart = LineChart::new("best so far minus final best")
        .x_label("iteration")
        .y_label("log10(best - final)")
        .series(Series::new("swarm", gap));
    let dim = h.lo.len();
    let params = if dim == 2 {
        let n = its.first().map_or(0, |r| r.positions.len());
        let mut chart = LineChart::new("particle paths")
            .x_label("beta [rad]")
            .y_label("gamma [rad]")
            .x_range(h.lo[0], h.hi[0])
            .y_range(h.lo[1], h.hi[1]);
        for k in 0..n {
            let pts: Vec<(f64, f64)> = its
                .iter()
                .filter_map(|r| r.positions.get(k).map(|x| (x[0], x[1])))
                .collect();
            chart = chart.series(Series::new("", pieces(&pts)).color(Rgb(170, 170, 200)));
        }
        let bp: Vec<(f64, f64)> = its
            .iter()
            .filter(|r| r.best_x.len() == 2)
            .map(|r| (r.best_x[0], r.best_x[1]))
            .collect();
        chart.series(Series::new("best", pieces(&bp)).color(Rgb(214, 39, 40)))
    } else {
        let mut chart = LineChart::new("best parameters")
            .x_label("iteration")
            .y_label("angle [rad]");
        for j in 0..dim {
            let pts: Vec<(f64, f64)> = its
                .iter()
                .filter(|r| r.best_x.len() == dim)
                .map(|r| (r.iteration as f64, r.best_x[j]))
                .collect();
            let name = if j < 6 {
                format!("beta{}", j + 1)
            } else {
                format!("gamma{}", j - 5)
            };
            chart = chart.series(Series::new(name, pts));
        }
        chart
    };
    let polish: Vec<(f64, f64)> = h
        .polish
        .iter()
        .map(|p| (p.evaluation as f64, p.best))
        .collect();
    let polish_chart = LineChart::new("polish (Nelder-Mead)")
        .x_label("evaluation")
        .y_label("best value")
        .series(Series::new("best so far", polish));
    Figure::new(1400, 1000)
        .title(format!("swarm convergence: {} on {}", h.class, h.task))
        .cols(2)
        .panel(Panel::Lines(values))
        .panel(Panel::Lines(gap_chart))
        .panel(Panel::Lines(params))
        .panel(Panel::Lines(polish_chart))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CliError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| InputError::whole(&origin, format!("cannot read: {e}")))?;
    serde_json::from_str(&text).map_err(|e| InputError::whole(&origin, e.to_string()).into())
}

/// `ground plot`; prints the files written.
pub fn run(args: &PlotArgs, out: &mut dyn std::io::Write) -> Result<(), CliError> {
    let mut written = Vec::new();
    match &args.figure {
        FigureKind::Structure { s, out } => {
            let v = vehicle_from_spec(&s.vehicle)?;
            let st = structure_from_spec(&s.structure, &v)?;
            structure_figure(&st, &format!("structure {}", s.structure))
                .save_png(out)
                .map_err(plot_err)?;
            written.push(out.clone());
        }
        FigureKind::Dme {
            vehicle,
            structure,
            out,
        } => {
            let v = vehicle_from_spec(vehicle)?;
            let list = structure
                .iter()
                .map(|spec| Ok((spec.clone(), structure_from_spec(spec, &v)?)))
                .collect::<Result<Vec<_>, CliError>>()?;
            dme_figure(&list)?.save_png(out).map_err(plot_err)?;
            written.push(out.clone());
        }
        FigureKind::Trajectories {
            s,
            task,
            n,
            t,
            mu,
            samples,
            out,
        } => {
            let v = vehicle_from_spec(&s.vehicle)?;
            let st = structure_from_spec(&s.structure, &v)?;
            let task = Task::from_spec(task)?;
            let settings = ValueSettings::new(*n, *t, *mu);
            trajectories_figure(&st, &task, &settings, *samples, &s.structure)?
                .save_png(out)
                .map_err(plot_err)?;
            written.push(out.clone());
        }
        FigureKind::Convergence { history, out } => {
            let h: History = read_json(history)?;
            convergence_figure(&h).save_png(out).map_err(plot_err)?;
            written.push(out.clone());
        }
        FigureKind::All { dir, samples } => {
            let opt: Optimum = read_json(&dir.join("optimum.json"))?;
            let h: History = read_json(&dir.join("history.json"))?;
            let v = vehicle_from_spec(&opt.vehicle)?;
            let spath = dir.join("structure.toml");
            let st = structure_from_spec(&spath.display().to_string(), &v)?;
            let name = format!("{} optimum for {}", opt.class, opt.task);
            let f = dir.join("structure.png");
            structure_figure(&st, &name)
                .save_png(&f)
                .map_err(plot_err)?;
            written.push(f);
            let f = dir.join("dme.png");
            dme_figure(&[(name.clone(), st)])?
                .save_png(&f)
                .map_err(plot_err)?;
            written.push(f);
            let task = Task::from_spec(&opt.task_spec)?;
            let settings = ValueSettings::new(opt.n, opt.t, opt.mu);
            let f = dir.join("trajectories.png");
            trajectories_figure(&st, &task, &settings, *samples, &name)?
                .save_png(&f)
                .map_err(plot_err)?;
            written.push(f);
            let f = dir.join("convergence.png");
            convergence_figure(&h).save_png(&f).map_err(plot_err)?;
            written.push(f);
        }
    }
    for w in written {
        writeln!(out, "wrote {}", w.display())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_boundary_satisfies_its_quadratic_form() {
        let a = [[2.0, 0.6], [0.6, 0.5]];
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        let inv = [
            [a[1][1] / det, -a[0][1] / det],
            [-a[1][0] / det, a[0][0] / det],
        ];
        for (x, y) in ellipse(a) {
            let q = x * (inv[0][0] * x + inv[0][1] * y) + y * (inv[1][0] * x + inv[1][1] * y);
            assert!((q - 1.0).abs() < 1e-12, "{q}");
        }
    }

    #[test]
    fn samples_are_spread_and_in_range() {
        assert_eq!(sample_indices(182, 4), vec![0, 45, 91, 136]);
        assert_eq!(sample_indices(3, 10), vec![0, 1, 2]);
    }
}
