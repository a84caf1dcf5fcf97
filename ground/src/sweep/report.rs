//! What a study's result is shown as: the text table (`summary.txt`) and the plots
//! (`cost-by-class.png`, `cost-by-vehicle.png`), both drawn from a [`Summary`] alone.

use std::path::{Path, PathBuf};

use super::merge::Summary;
use super::record::JobOutcome;
use super::spec::label;
use crate::plot::{Figure, LineChart, Panel, PlotError, Series};

/// The table of a summary: one row per job, then the best job of each vehicle and task.
pub fn table(s: &Summary) -> String {
    let mut out = format!(
        "study {}  {} jobs: {} done, {} failed, {} missing{}\n\n",
        &s.spec_hash[..12.min(s.spec_hash.len())],
        s.jobs,
        s.done - s.failed.len(),
        s.failed.len(),
        s.missing.len(),
        if s.invalid.is_empty() {
            String::new()
        } else {
            format!(" ({} unusable result files)", s.invalid.len())
        }
    );
    let width = s
        .results
        .iter()
        .map(|r| r.name.len())
        .chain(s.missing.iter().map(String::len))
        .max()
        .unwrap_or(3)
        .max(3);
    out += &format!(
        "{:width$}  {:>12}  {:>10}  {:>10}  {:>11}  {:>7}  status\n",
        "job", "cost", "beta", "gamma", "w_d", "designs"
    );
    let angle = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.6}"));
    for r in &s.results {
        match &r.outcome {
            JobOutcome::Ok(o) => {
                out += &format!(
                    "{:width$}  {:>12.6}  {:>10}  {:>10}  {:>11.4e}  {:>7}  {}\n",
                    r.name,
                    o.cost,
                    angle(o.beta),
                    angle(o.gamma),
                    o.w_d,
                    o.evaluations,
                    o.status
                );
            }
            JobOutcome::Failed { error } => {
                out += &format!("{:width$}  failed: {error}\n", r.name);
            }
        }
    }
    for m in &s.missing {
        out += &format!("{m:width$}  missing\n");
    }
    let best = best_by(s, |p| (p.vehicle.clone(), p.task.clone()));
    if !best.is_empty() {
        out += "\nbest design of each vehicle and task\n";
        out += &format!(
            "{:14}  {:14}  {:5}  {:>12}  job\n",
            "vehicle", "task", "class", "cost"
        );
        for ((vehicle, task), (cost, name, class)) in best {
            out += &format!(
                "{:14}  {:14}  {:5}  {cost:>12.6}  {name}\n",
                label(&vehicle),
                label(&task),
                class
            );
        }
    }
    for i in &s.invalid {
        out += &format!("\nunusable result of {}: {}", i.path, i.reason);
    }
    if !s.invalid.is_empty() {
        out.push('\n');
    }
    out
}

/// The lowest cost of each group `key` (in order of first appearance): cost, job, class.
fn best_by<K: PartialEq>(
    s: &Summary,
    key: impl Fn(&super::spec::JobParams) -> K,
) -> Vec<(K, (f64, String, String))> {
    let mut best: Vec<(K, (f64, String, String))> = Vec::new();
    for r in &s.results {
        let Some(cost) = r.outcome.cost() else {
            continue;
        };
        let k = key(&r.params);
        let entry = (cost, r.name.clone(), r.params.class.clone());
        match best.iter_mut().find(|(b, _)| *b == k) {
            Some((_, cur)) if cost < cur.0 => *cur = entry,
            Some(_) => {}
            None => best.push((k, entry)),
        }
    }
    best
}

/// Draws the plots into `dir`: the lowest cost over seeds (and every other list) against the
/// class, one line per vehicle, and against the vehicle, one line per class; one panel per
/// task. Nothing is drawn when no job succeeded. Returns the files written.
pub fn plots(s: &Summary, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    if !s.results.iter().any(|r| r.outcome.cost().is_some()) {
        return Ok(Vec::new());
    }
    let vehicles: Vec<&str> = s.study.vehicle.iter().map(|v| v.spec.as_str()).collect();
    let classes: Vec<&str> = s.study.class.iter().map(String::as_str).collect();
    let tasks: Vec<&str> = s.study.task.iter().map(|t| t.spec.as_str()).collect();
    let best = best_by(s, |p| (p.vehicle.clone(), p.class.clone(), p.task.clone()));
    let cost = |v: &str, c: &str, t: &str| {
        best.iter()
            .find(|((bv, bc, bt), _)| bv == v && bc == c && bt == t)
            .map_or(f64::NAN, |(_, (cost, _, _))| *cost)
    };
    let figure = |x_names: &[&str], lines: &[&str], at: &dyn Fn(&str, &str, &str) -> f64, what| {
        let cols = tasks.len().min(2);
        let rows = tasks.len().div_ceil(cols);
        let mut fig = Figure::new(640 * cols as u32, 440 * rows as u32)
            .cols(cols)
            .title(format!("lowest design cost against {what}"));
        for t in &tasks {
            let mut chart = LineChart::new(format!("task {}", label(t)))
                .x_label(what)
                .y_label("mean optimal cost")
                .x_categories(x_names.iter().map(|x| label(x)).collect());
            for l in lines {
                let points = x_names
                    .iter()
                    .enumerate()
                    .map(|(i, x)| (i as f64, at(x, l, t)))
                    .collect();
                chart = chart.series(Series::new(label(l), points).markers(5));
            }
            fig = fig.panel(Panel::Lines(chart));
        }
        fig
    };
    let by_class = figure(&classes, &vehicles, &|x, l, t| cost(l, x, t), "class");
    let by_vehicle = figure(&vehicles, &classes, &|x, l, t| cost(x, l, t), "vehicle");
    let mut written = Vec::new();
    for (fig, name) in [
        (by_class, "cost-by-class.png"),
        (by_vehicle, "cost-by-vehicle.png"),
    ] {
        let path = dir.join(name);
        fig.save_png(&path)?;
        written.push(path);
    }
    Ok(written)
}
