//! PNG plots of a run, drawn from its state log: pose, twist, rotor thrusts and the command
//! stream (the low-level setpoints), each against the simulated time; with a trajectory, its
//! tracking over the trajectory's span (`tracking.png`, `tracking_3d.png`).

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

const FONT: &str = "sans-serif";

/// A plotting failure, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("cannot write plot {path}: {message}")]
pub struct PlotError {
    pub path: String,
    pub message: String,
}

/// The state log as columns, by header name.
pub struct Table {
    pub names: Vec<String>,
    pub columns: Vec<Vec<f64>>,
}

impl Table {
    /// Parses the CSV written by [`crate::sim::Sim::set_log`].
    pub fn parse(csv: &str) -> Option<Table> {
        let mut lines = csv.lines();
        let names: Vec<String> = lines.next()?.split(',').map(str::to_string).collect();
        let mut columns = vec![Vec::new(); names.len()];
        for line in lines {
            for (c, v) in columns.iter_mut().zip(line.split(',')) {
                c.push(v.trim().parse::<f64>().unwrap_or(f64::NAN));
            }
        }
        Some(Table { names, columns })
    }

    pub fn column(&self, name: &str) -> Option<&[f64]> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(&self.columns[i])
    }
}

struct Panel<'a> {
    title: &'a str,
    unit: &'a str,
    series: Vec<(&'a str, &'a str)>,
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (-1.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

type Res = Result<(), Box<dyn std::error::Error>>;

/// A legend entry's sample: a short line in `color`.
fn legend_line(color: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
}

/// The legend of a time-series chart, top right on a translucent white box.
fn legend_box<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
) -> Res {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .draw()?;
    Ok(())
}

fn figure(table: &Table, path: &Path, title: &str, panels: &[Panel]) -> Res {
    fonts();
    let t = table.column("t_s").ok_or("log without t_s")?;
    let root = BitMapBackend::new(path, (1200, 420 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT, 26))?;
    let areas = root.split_evenly((panels.len(), 1));
    let (t0, t1) = range(t.iter().copied());
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let cols: Vec<(&str, &[f64])> = panel
            .series
            .iter()
            .filter_map(|(label, name)| table.column(name).map(|c| (*label, c)))
            .collect();
        let (y0, y1) = range(cols.iter().flat_map(|(_, c)| c.iter().copied()));
        let mut chart = ChartBuilder::on(area)
            .caption(panel.title, (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(panel.unit)
            .label_style((FONT, 14))
            .draw()?;
        for (k, (label, c)) in cols.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            let pts: Vec<(f64, f64)> = t
                .iter()
                .zip(c.iter())
                .filter(|(a, b)| a.is_finite() && b.is_finite())
                .map(|(a, b)| (*a, *b))
                .collect();
            let dashed = label.starts_with("ref");
            let style = if dashed {
                color.stroke_width(1)
            } else {
                color.stroke_width(2)
            };
            chart
                .draw_series(LineSeries::new(pts, style))?
                .label(*label)
                .legend(legend_line(color));
        }
        legend_box(&mut chart)?;
    }
    root.present()?;
    Ok(())
}

/// Writes `pose.png`, `twist.png`, `thrusts.png` and `commands.png` into `dir` from the state
/// log `csv`; returns the paths written.
pub fn write_all(csv: &str, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let table = Table::parse(csv).ok_or_else(|| PlotError {
        path: dir.display().to_string(),
        message: "empty state log".into(),
    })?;
    let figs: [(&str, &str, Vec<Panel>); 4] = [
        (
            "pose.png",
            "Pose (world z-up)",
            vec![
                Panel {
                    title: "position",
                    unit: "m",
                    series: vec![
                        ("x", "x_m"),
                        ("y", "y_m"),
                        ("z", "z_m"),
                        ("ref x", "ref_x_m"),
                        ("ref y", "ref_y_m"),
                        ("ref z", "ref_z_m"),
                    ],
                },
                Panel {
                    title: "attitude (roll, pitch, yaw)",
                    unit: "rad",
                    series: vec![
                        ("roll", "roll_rad"),
                        ("pitch", "pitch_rad"),
                        ("yaw", "yaw_rad"),
                    ],
                },
            ],
        ),
        (
            "twist.png",
            "Twist",
            vec![
                Panel {
                    title: "linear velocity (world)",
                    unit: "m/s",
                    series: vec![("vx", "vx_m_s"), ("vy", "vy_m_s"), ("vz", "vz_m_s")],
                },
                Panel {
                    title: "angular velocity (body)",
                    unit: "rad/s",
                    series: vec![("wx", "wx_rad_s"), ("wy", "wy_rad_s"), ("wz", "wz_rad_s")],
                },
            ],
        ),
        (
            "thrusts.png",
            "Rotor thrusts",
            vec![
                Panel {
                    title: "produced",
                    unit: "N",
                    series: vec![
                        ("f1", "f1_n"),
                        ("f2", "f2_n"),
                        ("f3", "f3_n"),
                        ("f4", "f4_n"),
                        ("f5", "f5_n"),
                        ("f6", "f6_n"),
                    ],
                },
                Panel {
                    title: "commanded by the low-level mixer",
                    unit: "N",
                    series: vec![
                        ("c1", "cmd1_n"),
                        ("c2", "cmd2_n"),
                        ("c3", "cmd3_n"),
                        ("c4", "cmd4_n"),
                        ("c5", "cmd5_n"),
                        ("c6", "cmd6_n"),
                    ],
                },
            ],
        ),
        (
            "commands.png",
            "Command stream (SET_ATTITUDE_TARGET, body frame)",
            vec![
                Panel {
                    title: "commanded body force",
                    unit: "N",
                    series: vec![("fx", "sp_fx_n"), ("fy", "sp_fy_n"), ("fz", "sp_fz_n")],
                },
                Panel {
                    title: "commanded body rate",
                    unit: "rad/s",
                    series: vec![
                        ("wx", "sp_wx_rad_s"),
                        ("wy", "sp_wy_rad_s"),
                        ("wz", "sp_wz_rad_s"),
                    ],
                },
            ],
        ),
    ];
    let mut out = Vec::new();
    for (file, title, panels) in figs.iter() {
        let path = dir.join(file);
        figure(&table, &path, title, panels).map_err(|e| PlotError {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        out.push(path);
    }
    Ok(out)
}

/// The rows of `table` with `t_s` in `[t0, t1]`: time, flown and reference columns.
fn span_columns(
    table: &Table,
    t0: f64,
    t1: f64,
    names: &[&str],
) -> Result<Vec<Vec<f64>>, Box<dyn std::error::Error>> {
    let t = table.column("t_s").ok_or("log without t_s")?;
    let keep: Vec<usize> = (0..t.len()).filter(|&i| t[i] >= t0 && t[i] <= t1).collect();
    let mut out = vec![keep.iter().map(|&i| t[i]).collect::<Vec<f64>>()];
    for n in names {
        let c = table.column(n).ok_or_else(|| format!("log without {n}"))?;
        out.push(keep.iter().map(|&i| c[i]).collect());
    }
    Ok(out)
}

fn finite_pairs(a: &[f64], b: &[f64]) -> Vec<(f64, f64)> {
    a.iter()
        .zip(b)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(x, y)| (*x, *y))
        .collect()
}

const FLOWN: [&str; 6] = ["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"];
const REFERENCE: [&str; 6] = [
    "ref_x_m",
    "ref_y_m",
    "ref_z_m",
    "ref_roll_rad",
    "ref_pitch_rad",
    "ref_yaw_rad",
];

/// Six panels (x, y, z, roll, pitch, yaw) over `[t0, t1]`, reference dashed, flown solid.
fn tracking_figure(table: &Table, path: &Path, t0: f64, t1: f64) -> Res {
    fonts();
    let names: Vec<&str> = FLOWN.iter().chain(REFERENCE.iter()).copied().collect();
    let cols = span_columns(table, t0, t1, &names)?;
    let t = &cols[0];
    let root = BitMapBackend::new(path, (1400, 1100)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        "Trajectory tracking (world z-up): reference dashed, flown solid",
        (FONT, 26),
    )?;
    let areas = root.split_evenly((3, 2));
    let titles = ["x", "y", "z", "roll", "pitch", "yaw"];
    for k in 0..6 {
        // Positions in the left column, angles in the right.
        let area = &areas[(k % 3) * 2 + k / 3];
        let (flown, reference) = (&cols[1 + k], &cols[7 + k]);
        let (y0, y1) = range(flown.iter().chain(reference.iter()).copied());
        let unit = if k < 3 { "m" } else { "rad" };
        let (a, b) = range(t.iter().copied());
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{} [{unit}]", titles[k]), (FONT, 20))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(a..b, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(unit)
            .label_style((FONT, 14))
            .draw()?;
        let color = COLORS[k % 3];
        chart
            .draw_series(DashedLineSeries::new(
                finite_pairs(t, reference),
                8,
                5,
                BLACK.stroke_width(2),
            ))?
            .label("reference")
            .legend(legend_line(BLACK));
        chart
            .draw_series(LineSeries::new(
                finite_pairs(t, flown),
                color.stroke_width(2),
            ))?
            .label("flown")
            .legend(legend_line(color));
        legend_box(&mut chart)?;
    }
    root.present()?;
    Ok(())
}

/// The reference and flown paths over `[t0, t1]` in a 3-D view.
fn tracking_3d_figure(table: &Table, path: &Path, t0: f64, t1: f64) -> Res {
    fonts();
    let cols = span_columns(
        table,
        t0,
        t1,
        &["x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m"],
    )?;
    let pts = |o: usize| -> Vec<(f64, f64, f64)> {
        (0..cols[0].len())
            .map(|i| (cols[o][i], cols[o + 1][i], cols[o + 2][i]))
            .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
            .collect()
    };
    let (flown, reference) = (pts(1), pts(4));
    let all = || flown.iter().chain(reference.iter());
    // Equal scales on x and y (the horizontal plane), z on its own.
    let (x0, x1) = range(all().map(|p| p.0));
    let (y0, y1) = range(all().map(|p| p.1));
    let half = 0.5 * (x1 - x0).max(y1 - y0);
    let (xc, yc) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (z0, z1) = range(all().map(|p| p.2));
    let (z0, z1) = if z1 - z0 < 0.2 {
        let zc = 0.5 * (z0 + z1);
        (zc - 0.1, zc + 0.1)
    } else {
        (z0, z1)
    };
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Trajectory (world z-up, m): reference black, flown blue",
            (FONT, 24),
        )
        .margin(20)
        .build_cartesian_3d(xc - half..xc + half, z0..z1, yc - half..yc + half)?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.6;
        p.scale = 0.85;
        p.into_matrix()
    });
    // Tick labels name their axis: plotters' (x, y up, z) carry the world's (x, z, y).
    chart
        .configure_axes()
        .label_style((FONT, 14))
        .max_light_lines(3)
        .x_formatter(&|v| format!("x {v:.1}"))
        .y_formatter(&|v| format!("z {v:.2}"))
        .z_formatter(&|v| format!("y {v:.1}"))
        .draw()?;
    // Plotters' 3-D axes are (x, y up, z): the world (x, y, z) goes in as (x, z, y).
    chart
        .draw_series(LineSeries::new(
            reference.iter().map(|p| (p.0, p.2, p.1)),
            BLACK.stroke_width(2),
        ))?
        .label("reference")
        .legend(legend_line(BLACK));
    let blue = COLORS[0];
    chart
        .draw_series(LineSeries::new(
            flown.iter().map(|p| (p.0, p.2, p.1)),
            blue.stroke_width(2),
        ))?
        .label("flown")
        .legend(legend_line(blue));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT, 16))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Writes `tracking.png` and `tracking_3d.png` into `dir` from the state log `csv` over the
/// trajectory's span `[start_s, end_s]` (flight time); returns the paths written.
pub fn write_tracking(
    csv: &str,
    dir: &Path,
    start_s: f64,
    end_s: f64,
) -> Result<Vec<PathBuf>, PlotError> {
    let table = Table::parse(csv).ok_or_else(|| PlotError {
        path: dir.display().to_string(),
        message: "empty state log".into(),
    })?;
    let mut out = Vec::new();
    type Draw = fn(&Table, &Path, f64, f64) -> Res;
    let figs: [(&str, Draw); 2] = [
        ("tracking.png", tracking_figure),
        ("tracking_3d.png", tracking_3d_figure),
    ];
    for (file, draw) in figs {
        let path = dir.join(file);
        draw(&table, &path, start_s, end_s).map_err(|e| PlotError {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        out.push(path);
    }
    Ok(out)
}
