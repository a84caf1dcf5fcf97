//! Rendering of [`Figure`]s with plotters' bitmap backend.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::{contour_segments, format_number, Figure, HeatMap, LineChart, Panel, PlotError, Rgb};

/// Line colours taken in turn by series without an explicit colour (Tableau 10).
pub const PALETTE: [Rgb; 10] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
];

/// Control points of the viridis colour map, equally spaced on [0, 1].
pub const VIRIDIS: [Rgb; 9] = [
    Rgb(68, 1, 84),
    Rgb(71, 45, 123),
    Rgb(59, 82, 139),
    Rgb(44, 114, 142),
    Rgb(33, 145, 140),
    Rgb(40, 174, 128),
    Rgb(94, 201, 98),
    Rgb(173, 220, 48),
    Rgb(253, 231, 37),
];

const FONT: &str = "sans-serif";
const NAN_COLOR: RGBColor = RGBColor(200, 200, 200);

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// The colour of `t ∈ [0, 1]` on [`VIRIDIS`] (clamped; NaN is grey).
pub(crate) fn viridis(t: f64) -> RGBColor {
    if t.is_nan() {
        return NAN_COLOR;
    }
    let t = t.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f64;
    let k = (t.floor() as usize).min(VIRIDIS.len() - 2);
    let f = t - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    let mix = |x: u8, y: u8| (x as f64 + f * (y as f64 - x as f64)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is valid; a failure here would only leave text undrawn.
        let _ = register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

fn err<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError::Write {
        path: path.display().to_string(),
        msg: e.to_string(),
    }
}

pub(crate) fn render(fig: &Figure, path: &Path) -> Result<(), PlotError> {
    fonts();
    let root = BitMapBackend::new(path, (fig.width, fig.height)).into_drawing_area();
    root.fill(&WHITE).map_err(err(path))?;
    let body = match &fig.title {
        Some(t) => root.titled(t, (FONT, 24)).map_err(err(path))?,
        None => root.clone(),
    };
    let rows = fig.panels.len().div_ceil(fig.cols);
    let areas = body.split_evenly((rows, fig.cols));
    for (panel, area) in fig.panels.iter().zip(areas.iter()) {
        match panel {
            Panel::Lines(c) => line_chart(c, area).map_err(err(path))?,
            Panel::Heat(h) => heat_map(h, area).map_err(err(path))?,
        }
    }
    root.present().map_err(err(path))?;
    Ok(())
}

/// Tick labels: values within 1e-9 of the axis span from zero print as `0`.
fn tick(span: f64) -> impl Fn(&f64) -> String {
    move |v| {
        if v.abs() <= 1e-9 * span {
            "0".to_string()
        } else {
            format_number(*v)
        }
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error + 'static>>;

fn padded(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (-1.0, 1.0);
    }
    if hi - lo <= 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        let d = 0.5 * (1.0 + lo.abs() * 0.1);
        return (lo - d, hi + d);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

/// Splits a point list at non-finite points.
fn runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            if let Some(r) = out.last_mut() {
                r.push((x, y));
            }
        } else if !out.last().is_some_and(|r| r.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn line_chart(c: &LineChart, area: &Area) -> DrawResult {
    let finite = || {
        c.series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite())
    };
    let fold = |f: fn(&(f64, f64)) -> f64| {
        finite()
            .map(f)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    };
    let xr = c.x_range.unwrap_or_else(|| {
        let (lo, hi) = fold(|p| p.0);
        if lo < hi {
            (lo, hi)
        } else {
            padded(lo, hi)
        }
    });
    let yr = c.y_range.unwrap_or_else(|| {
        let (lo, hi) = fold(|p| p.1);
        padded(lo, hi)
    });
    let mut chart = ChartBuilder::on(area)
        .caption(&c.title, (FONT, 18))
        .margin(8)
        .x_label_area_size(38)
        .y_label_area_size(62)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
    let (fx, fy) = (tick(xr.1 - xr.0), tick(yr.1 - yr.0));
    // A categorical axis labels the whole numbers with their names and nothing else.
    let names = &c.x_categories;
    let fc = |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
            names[i as usize].clone()
        } else {
            String::new()
        }
    };
    let x_format: &dyn Fn(&f64) -> String = if names.is_empty() { &fx } else { &fc };
    chart
        .configure_mesh()
        .x_labels(if names.is_empty() {
            11
        } else {
            2 * names.len() + 1
        })
        .x_desc(c.x_label.as_str())
        .y_desc(c.y_label.as_str())
        .x_label_formatter(&x_format)
        .y_label_formatter(&fy)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let mut labelled = false;
    for (k, s) in c.series.iter().enumerate() {
        let color = rgb(s.color.unwrap_or(PALETTE[k % PALETTE.len()]));
        let style = color.stroke_width(2);
        let mut first = true;
        for run in runs(&s.points) {
            let anno = chart.draw_series(LineSeries::new(run, style))?;
            if first && !s.label.is_empty() {
                anno.label(s.label.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
                labelled = true;
            }
            first = false;
        }
        if s.marker_px > 0 {
            let r = s.marker_px as i32;
            let dots = s
                .points
                .iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .map(|&p| Circle::new(p, r, color.filled()));
            let anno = chart.draw_series(dots)?;
            if first && !s.label.is_empty() {
                anno.label(s.label.as_str())
                    .legend(move |(x, y)| Circle::new((x + 9, y), r, color.filled()));
                labelled = true;
            }
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()?;
    }
    Ok(())
}

fn heat_map(h: &HeatMap, area: &Area) -> DrawResult {
    let g = &h.grid;
    let (vmin, vmax) = g.finite_range().unwrap_or((0.0, 1.0));
    let span = if vmax > vmin { vmax - vmin } else { 1.0 };
    let dx = (g.x_range.1 - g.x_range.0) / (g.nx - 1) as f64;
    let dy = (g.y_range.1 - g.y_range.0) / (g.ny - 1) as f64;
    let xr = (g.x_range.0 - 0.5 * dx, g.x_range.1 + 0.5 * dx);
    let yr = (g.y_range.0 - 0.5 * dy, g.y_range.1 + 0.5 * dy);

    let bar_width = 96.min(area.dim_in_pixel().0 / 4);
    let (main, bar) = area.split_horizontally(area.dim_in_pixel().0 - bar_width);
    let mut chart = ChartBuilder::on(&main)
        .caption(&h.title, (FONT, 18))
        .margin(8)
        .x_label_area_size(38)
        .y_label_area_size(56)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
    let (fx, fy) = (tick(xr.1 - xr.0), tick(yr.1 - yr.0));
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(h.x_label.as_str())
        .y_desc(h.y_label.as_str())
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .draw()?;
    chart.draw_series((0..g.ny).flat_map(|j| {
        (0..g.nx).map(move |i| {
            let (x, y) = g.node(i, j);
            let v = g.at(i, j);
            let c = if v.is_finite() {
                viridis((v - vmin) / span)
            } else {
                NAN_COLOR
            };
            Rectangle::new(
                [(x - 0.5 * dx, y - 0.5 * dy), (x + 0.5 * dx, y + 0.5 * dy)],
                c.filled(),
            )
        })
    }))?;
    let mut labelled = false;
    for c in &h.contours {
        let color = rgb(c.color);
        let segs = contour_segments(&c.field, c.level);
        let anno = chart.draw_series(
            segs.into_iter()
                .map(move |(a, b)| PathElement::new(vec![a, b], color.stroke_width(2))),
        )?;
        if !c.label.is_empty() {
            anno.label(c.label.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
            labelled = true;
        }
    }
    for l in &h.lines {
        let color = rgb(l.color);
        let mut first = true;
        for run in runs(&l.points) {
            let anno = chart.draw_series(LineSeries::new(run, color.stroke_width(2)))?;
            if first && !l.label.is_empty() {
                anno.label(l.label.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
                labelled = true;
            }
            first = false;
        }
    }
    for m in &h.markers {
        let color = rgb(m.color);
        let text = m.label.clone();
        // A light box behind the label keeps it readable on any colour.
        let font = (FONT, 14).into_font();
        let (w, _) = main.estimate_text_size(&text, &TextStyle::from(font.clone()))?;
        let w = w as i32 + 6;
        chart.draw_series(std::iter::once(
            EmptyElement::at((m.x, m.y))
                + Rectangle::new([(8, -22), (8 + w, -4)], WHITE.mix(0.8).filled())
                + Cross::new((0, 0), 7, color.stroke_width(3))
                + Text::new(text, (11, -20), font.color(&color)),
        ))?;
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()?;
    }

    // Colour bar.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(34)
        .margin_bottom(46)
        .margin_right(4)
        .y_label_area_size(58)
        .build_cartesian_2d(0.0f64..1.0, vmin..(vmin + span))?;
    let fv = tick(span);
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(h.value_label.as_str())
        .y_label_formatter(&fv)
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 13))
        .draw()?;
    let steps = 128;
    cb.draw_series((0..steps).map(|k| {
        let a = vmin + span * k as f64 / steps as f64;
        let b = vmin + span * (k + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            viridis((k as f64 + 0.5) / steps as f64).filled(),
        )
    }))?;
    Ok(())
}
