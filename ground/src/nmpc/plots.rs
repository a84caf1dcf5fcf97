//! The figures of a closed-loop run (Figs. 5.3-5.7) as PNG files.

use fahex_core::lie::log_so3;
use fahex_core::nmpc::{pose_from_psi, Problem, State};
use fahex_core::Vector6;

use super::LoopResult;
use crate::plot::{Figure, LineChart, Panel, Rgb, Series, PALETTE};
use crate::CliError;

/// Six-component time series as two panels (components 1-3 and 4-6), with optional constant
/// bound lines.
fn six_panels(
    times: &[f64],
    values: &[Vector6<f64>],
    titles: [&str; 2],
    labels: [&str; 6],
    y_labels: [&str; 2],
    bounds: Option<(&Vector6<f64>, &Vector6<f64>)>,
) -> [Panel; 2] {
    let grey = Rgb(170, 170, 170);
    let mut charts = [0, 1].map(|half| {
        let mut c = LineChart::new(titles[half])
            .x_label("t [s]")
            .y_label(y_labels[half]);
        for (i, color) in PALETTE.iter().take(3).enumerate() {
            let j = 3 * half + i;
            let y: Vec<f64> = values.iter().map(|v| v[j]).collect();
            c = c.series(Series::from_xy(labels[j], times, &y).color(*color));
        }
        c
    });
    if let (Some((lo, hi)), Some(&t0), Some(&t1)) = (bounds, times.first(), times.last()) {
        for (half, chart) in charts.iter_mut().enumerate() {
            // One line per distinct finite bound value of the panel's axes.
            let mut levels: Vec<f64> = Vec::new();
            for i in 3 * half..3 * half + 3 {
                for b in [lo[i], hi[i]] {
                    if b.is_finite() && !levels.iter().any(|l| (l - b).abs() < 1e-12) {
                        levels.push(b);
                    }
                }
            }
            // Drawn first, so that inputs riding on a bound stay visible on top.
            for (m, b) in levels.into_iter().enumerate() {
                let label = if m == 0 { "bound" } else { "" };
                chart
                    .series
                    .insert(m, Series::new(label, vec![(t0, b), (t1, b)]).color(grey));
            }
        }
    }
    charts.map(Panel::Lines)
}

fn save(fig: Figure, dir: &std::path::Path, name: &str) -> Result<std::path::PathBuf, CliError> {
    let path = dir.join(name);
    fig.save_png(&path)
        .map_err(|e| CliError::Invalid(format!("--out: {e}")))?;
    Ok(path)
}

/// The figures of a closed-loop run (Figs. 5.3-5.5, and the solve time of Figs. 5.6-5.7) as
/// PNG files in `dir`, named `<scenario>_<kind>.png`; returns `(kind, path)` pairs.
pub(super) fn write_plots(
    dir: &std::path::Path,
    scenario: &str,
    n: usize,
    p: &Problem,
    res: &LoopResult,
) -> Result<Vec<(&'static str, std::path::PathBuf)>, CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Invalid(format!("--out {}: {e}", dir.display())))?;
    let t = p.period();
    let heading = format!(
        "Simulation {} (N = {n}, T = {t} s)",
        scenario.to_uppercase()
    );
    // States at the period starts and after the last period.
    let mut states: Vec<State> = res.periods.iter().map(|q| q.state).collect();
    states.push(res.final_state);
    let state_times: Vec<f64> = (0..states.len()).map(|k| k as f64 * t).collect();
    let input_times: Vec<f64> = (0..res.periods.len()).map(|k| k as f64 * t).collect();
    let pose: Vec<Vector6<f64>> = states
        .iter()
        .map(|x| {
            let (r, pos) = pose_from_psi(&x.psi);
            let rv = log_so3(&r);
            Vector6::new(pos.x, pos.y, pos.z, rv.x, rv.y, rv.z)
        })
        .collect();
    let psi: Vec<Vector6<f64>> = states.iter().map(|x| x.psi).collect();
    let uc: Vec<Vector6<f64>> = res.periods.iter().map(|q| q.u).collect();
    let ua: Vec<Vector6<f64>> = res.periods.iter().map(|q| q.u_phys).collect();
    let (lo, hi) = (p.lower(), p.upper());
    let approx = |b: &Vector6<f64>| b.map(|x| 2.0 * x);
    let (alo, ahi) = (approx(&lo), approx(&hi));
    let figure = |title: String, panels: [Panel; 2]| {
        let [a, b] = panels;
        Figure::new(1000, 760).title(title).panel(a).panel(b)
    };
    let mut out = Vec::new();
    out.push((
        "pose",
        save(
            figure(
                format!("{heading}: pose g = (R, p)"),
                six_panels(
                    &state_times,
                    &pose,
                    ["position p", "attitude R as a rotation vector"],
                    ["x", "y", "z", "r1", "r2", "r3"],
                    ["p [m]", "log(R) [rad]"],
                    None,
                ),
            ),
            dir,
            &format!("{scenario}_pose.png"),
        )?,
    ));
    out.push((
        "cayley",
        save(
            figure(
                format!("{heading}: Cayley parameters ψ⊙ = Cay⁻¹(g)"),
                six_panels(
                    &state_times,
                    &psi,
                    ["translational part ξ⊙", "rotational part η⊙"],
                    ["ξ1", "ξ2", "ξ3", "η1", "η2", "η3"],
                    ["ξ⊙", "η⊙"],
                    None,
                ),
            ),
            dir,
            &format!("{scenario}_cayley.png"),
        )?,
    ));
    out.push((
        "input",
        save(
            figure(
                format!("{heading}: applied Cayley input u⊙₀"),
                six_panels(
                    &input_times,
                    &uc,
                    ["translational u⊙_tr", "rotational u⊙_rot"],
                    ["u1", "u2", "u3", "u4", "u5", "u6"],
                    ["u⊙_tr [m/s²]", "u⊙_rot [rad/s²]"],
                    Some((&lo, &hi)),
                ),
            ),
            dir,
            &format!("{scenario}_input.png"),
        )?,
    ));
    out.push((
        "accel",
        save(
            figure(
                format!("{heading}: physical acceleration u (bounds ≈ 2·u⊙ bounds)"),
                six_panels(
                    &input_times,
                    &ua,
                    ["translational u_tr", "rotational u_rot"],
                    ["u1", "u2", "u3", "u4", "u5", "u6"],
                    ["u_tr [m/s²]", "u_rot [rad/s²]"],
                    Some((&alo, &ahi)),
                ),
            ),
            dir,
            &format!("{scenario}_accel.png"),
        )?,
    ));
    let ms: Vec<f64> = res.periods.iter().map(|q| q.solve_s * 1e3).collect();
    let its: Vec<f64> = res
        .periods
        .iter()
        .map(|q| f64::from(q.iterations))
        .collect();
    let timing = Figure::new(1000, 620)
        .title(format!("{heading}: solver effort per control period"))
        .panel(Panel::Lines(
            LineChart::new("solve time")
                .x_label("t [s]")
                .y_label("ms")
                .series(Series::from_xy("solve", &input_times, &ms).color(PALETTE[0])),
        ))
        .panel(Panel::Lines(
            LineChart::new("iterations")
                .x_label("t [s]")
                .y_label("iterations")
                .series(Series::from_xy("iterations", &input_times, &its).color(PALETTE[1])),
        ));
    out.push((
        "solve_time",
        save(timing, dir, &format!("{scenario}_solve_time.png"))?,
    ));
    Ok(out)
}
