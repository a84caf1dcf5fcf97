//! PNG plots of a run, drawn from its state log: pose, twist, rotor thrusts and the command
//! stream (the low-level setpoints), each against the simulated time.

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
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .draw()?;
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
                    series: vec![("vx", "vx_mps"), ("vy", "vy_mps"), ("vz", "vz_mps")],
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
