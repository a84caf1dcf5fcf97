//! A small plotting toolkit for ground's figures, written as PNG.
//!
//! A [`Figure`] is a grid of panels; each panel is either a [`LineChart`] (several
//! [`Series`] sharing axes, with a legend) or a [`HeatMap`] (a scalar [`Grid`] drawn in
//! colour with a colour bar, plus [`Contour`] levels of any grid, [`Polyline`]s and
//! [`Marker`]s on top). Text is rendered from the DejaVu Sans font embedded in the binary, so
//! no system fonts are needed.
//!
//! ```no_run
//! use fahex_ground::plot::{Figure, LineChart, Panel, Series};
//! let chart = LineChart::new("position")
//!     .x_label("t [s]")
//!     .series(Series::new("x", vec![(0.0, 1.0), (1.0, 0.5), (2.0, 0.1)]));
//! Figure::new(800, 400).panel(Panel::Lines(chart)).save_png("out.png".as_ref())?;
//! # Ok::<(), fahex_ground::plot::PlotError>(())
//! ```

pub mod cmd;
mod draw;

use std::path::Path;

pub use draw::{PALETTE, VIRIDIS};

/// Why a figure could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The figure description is unusable (no panels, an empty grid, a zero size...).
    #[error("invalid figure: {0}")]
    Invalid(String),
    /// Drawing or encoding failed, or the file could not be written.
    #[error("cannot write {path}: {msg}")]
    Write {
        /// The output path.
        path: String,
        /// The backend's message.
        msg: String,
    },
}

/// An RGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

/// One line of a [`LineChart`]: `(x, y)` points joined in order. Non-finite points are skipped
/// (they break the line).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
    /// Colour; `None` takes the next colour of [`PALETTE`].
    pub color: Option<Rgb>,
    /// Radius of a dot drawn at every point, px (0: none).
    pub marker_px: u32,
}

impl Series {
    /// A series with the palette's colour.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            points,
            color: None,
            marker_px: 0,
        }
    }

    /// A series from parallel `x` and `y` slices (the shorter length wins).
    pub fn from_xy(label: impl Into<String>, x: &[f64], y: &[f64]) -> Self {
        Self::new(label, x.iter().copied().zip(y.iter().copied()).collect())
    }

    /// Sets the colour.
    pub fn color(mut self, c: Rgb) -> Self {
        self.color = Some(c);
        self
    }

    /// Draws a dot of radius `px` pixels at every point.
    pub fn markers(mut self, px: u32) -> Self {
        self.marker_px = px;
        self
    }
}

/// A panel of line series sharing axes. Axis ranges default to the data's extent.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LineChart {
    /// Panel title.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Fixed x range, else the data's.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range, else the data's (padded by 5 %).
    pub y_range: Option<(f64, f64)>,
    /// Names of the x positions 0, 1, 2, …: a categorical x axis (empty: numeric).
    pub x_categories: Vec<String>,
}

impl LineChart {
    /// An empty chart with a title.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            ..Self::default()
        }
    }

    /// Sets the x-axis label.
    pub fn x_label(mut self, s: impl Into<String>) -> Self {
        self.x_label = s.into();
        self
    }

    /// Sets the y-axis label.
    pub fn y_label(mut self, s: impl Into<String>) -> Self {
        self.y_label = s.into();
        self
    }

    /// Adds a series.
    pub fn series(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    /// Fixes the x range.
    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some((lo, hi));
        self
    }

    /// Fixes the y range.
    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    /// A categorical x axis: x = 0, 1, 2, … are labelled with `names`, and the x range is
    /// `−0.5 … len − 0.5`.
    pub fn x_categories(mut self, names: Vec<String>) -> Self {
        self.x_range = Some((-0.5, names.len() as f64 - 0.5));
        self.x_categories = names;
        self
    }
}

/// Samples of a scalar field on a regular `nx × ny` grid of nodes spanning `x_range × y_range`
/// (node `(i, j)` at `x₀ + i·Δx`, `y₀ + j·Δy`). NaN marks a missing value.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Nodes along x (≥ 2).
    pub nx: usize,
    /// Nodes along y (≥ 2).
    pub ny: usize,
    /// `(x₀, x₁)`.
    pub x_range: (f64, f64),
    /// `(y₀, y₁)`.
    pub y_range: (f64, f64),
    /// Values, `values[j * nx + i]` at node `(i, j)`.
    pub values: Vec<f64>,
}

impl Grid {
    /// Samples `f(x, y)` at the nodes.
    pub fn from_fn(
        nx: usize,
        ny: usize,
        x_range: (f64, f64),
        y_range: (f64, f64),
        mut f: impl FnMut(f64, f64) -> f64,
    ) -> Self {
        let mut values = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = Self::node_of(nx, ny, x_range, y_range, i, j);
                values.push(f(x, y));
            }
        }
        Self {
            nx,
            ny,
            x_range,
            y_range,
            values,
        }
    }

    fn node_of(
        nx: usize,
        ny: usize,
        xr: (f64, f64),
        yr: (f64, f64),
        i: usize,
        j: usize,
    ) -> (f64, f64) {
        let fx = if nx > 1 {
            i as f64 / (nx - 1) as f64
        } else {
            0.5
        };
        let fy = if ny > 1 {
            j as f64 / (ny - 1) as f64
        } else {
            0.5
        };
        (xr.0 + fx * (xr.1 - xr.0), yr.0 + fy * (yr.1 - yr.0))
    }

    /// The coordinates of node `(i, j)`.
    pub fn node(&self, i: usize, j: usize) -> (f64, f64) {
        Self::node_of(self.nx, self.ny, self.x_range, self.y_range, i, j)
    }

    /// The value at node `(i, j)`.
    pub fn at(&self, i: usize, j: usize) -> f64 {
        self.values[j * self.nx + i]
    }

    /// The smallest and largest finite values, if any.
    pub fn finite_range(&self) -> Option<(f64, f64)> {
        let mut it = self.values.iter().copied().filter(|v| v.is_finite());
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
    }

    fn check(&self) -> Result<(), PlotError> {
        if self.nx < 2 || self.ny < 2 || self.values.len() != self.nx * self.ny {
            return Err(PlotError::Invalid(format!(
                "grid needs at least 2×2 nodes and nx·ny values (have {}×{}, {} values)",
                self.nx,
                self.ny,
                self.values.len()
            )));
        }
        let ok = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.1 > r.0;
        if !ok(self.x_range) || !ok(self.y_range) {
            return Err(PlotError::Invalid(
                "grid ranges must be finite and increasing".into(),
            ));
        }
        Ok(())
    }
}

/// The level set `field = level`, traced by marching squares and drawn as a line.
#[derive(Debug, Clone, PartialEq)]
pub struct Contour {
    /// The field (any grid; it need not match the heat map's).
    pub field: Grid,
    /// The level.
    pub level: f64,
    /// Legend label.
    pub label: String,
    /// Line colour.
    pub color: Rgb,
}

/// A polyline drawn over a heat map.
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    /// The vertices.
    pub points: Vec<(f64, f64)>,
    /// Legend label.
    pub label: String,
    /// Line colour.
    pub color: Rgb,
}

/// A cross marker with a label drawn beside it.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Position.
    pub x: f64,
    /// Position.
    pub y: f64,
    /// Text shown next to the marker (and in the legend).
    pub label: String,
    /// Colour.
    pub color: Rgb,
}

/// A scalar field drawn in colour ([`VIRIDIS`]) with a colour bar, and overlays.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatMap {
    /// Panel title.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Colour-bar label.
    pub value_label: String,
    /// The field; NaN cells are drawn grey.
    pub grid: Grid,
    /// Level lines.
    pub contours: Vec<Contour>,
    /// Lines.
    pub lines: Vec<Polyline>,
    /// Markers.
    pub markers: Vec<Marker>,
}

impl HeatMap {
    /// A heat map of `grid` with a title and no overlays.
    pub fn new(title: impl Into<String>, grid: Grid) -> Self {
        Self {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            value_label: String::new(),
            grid,
            contours: Vec::new(),
            lines: Vec::new(),
            markers: Vec::new(),
        }
    }

    /// Sets the axis labels.
    pub fn labels(mut self, x: impl Into<String>, y: impl Into<String>) -> Self {
        self.x_label = x.into();
        self.y_label = y.into();
        self
    }

    /// Sets the colour-bar label.
    pub fn value_label(mut self, s: impl Into<String>) -> Self {
        self.value_label = s.into();
        self
    }

    /// Adds a level line.
    pub fn contour(mut self, c: Contour) -> Self {
        self.contours.push(c);
        self
    }

    /// Adds a polyline.
    pub fn line(mut self, l: Polyline) -> Self {
        self.lines.push(l);
        self
    }

    /// Adds a marker.
    pub fn marker(mut self, m: Marker) -> Self {
        self.markers.push(m);
        self
    }
}

/// One panel of a [`Figure`].
#[derive(Debug, Clone, PartialEq)]
pub enum Panel {
    /// Line series.
    Lines(LineChart),
    /// A heat map.
    Heat(HeatMap),
}

/// A figure: panels laid out row by row in `cols` columns, with an optional title.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Title across the top.
    pub title: Option<String>,
    /// Columns of the panel grid (≥ 1).
    pub cols: usize,
    /// The panels, row by row.
    pub panels: Vec<Panel>,
}

impl Figure {
    /// An empty one-column figure of `width × height` pixels.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            title: None,
            cols: 1,
            panels: Vec::new(),
        }
    }

    /// Sets the title.
    pub fn title(mut self, t: impl Into<String>) -> Self {
        self.title = Some(t.into());
        self
    }

    /// Sets the number of columns.
    pub fn cols(mut self, cols: usize) -> Self {
        self.cols = cols;
        self
    }

    /// Adds a panel.
    pub fn panel(mut self, p: Panel) -> Self {
        self.panels.push(p);
        self
    }

    /// Draws the figure and writes it to `path` as PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), PlotError> {
        self.check()?;
        draw::render(self, path)
    }

    fn check(&self) -> Result<(), PlotError> {
        if self.width < 100 || self.height < 100 || self.width > 10_000 || self.height > 10_000 {
            return Err(PlotError::Invalid(format!(
                "size {}×{} px is outside 100..=10000",
                self.width, self.height
            )));
        }
        if self.panels.is_empty() || self.cols == 0 {
            return Err(PlotError::Invalid(
                "a figure needs a panel and a column".into(),
            ));
        }
        for p in &self.panels {
            if let Panel::Heat(h) = p {
                h.grid.check()?;
                for c in &h.contours {
                    c.field.check()?;
                }
            }
        }
        Ok(())
    }
}

/// The segments of the level set `field = level` by marching squares (linear interpolation on
/// cell edges; saddle cells resolved by the cell-centre average). Cells with a NaN corner are
/// skipped.
pub fn contour_segments(field: &Grid, level: f64) -> Vec<((f64, f64), (f64, f64))> {
    let mut out = Vec::new();
    if field.nx < 2 || field.ny < 2 || field.values.len() != field.nx * field.ny {
        return out;
    }
    for j in 0..field.ny - 1 {
        for i in 0..field.nx - 1 {
            // Corners counter-clockwise from (i, j).
            let c = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)];
            let v: Vec<f64> = c.iter().map(|&(a, b)| field.at(a, b) - level).collect();
            if v.iter().any(|x| !x.is_finite()) {
                continue;
            }
            let p: Vec<(f64, f64)> = c.iter().map(|&(a, b)| field.node(a, b)).collect();
            // Crossing points on the four edges k: corner k → corner k+1.
            let mut cross: [Option<(f64, f64)>; 4] = [None; 4];
            for k in 0..4 {
                let (a, b) = (v[k], v[(k + 1) % 4]);
                if (a < 0.0) != (b < 0.0) {
                    let t = a / (a - b);
                    let (pa, pb) = (p[k], p[(k + 1) % 4]);
                    cross[k] = Some((pa.0 + t * (pb.0 - pa.0), pa.1 + t * (pb.1 - pa.1)));
                }
            }
            let hits: Vec<(usize, (f64, f64))> = cross
                .iter()
                .enumerate()
                .filter_map(|(k, x)| x.map(|x| (k, x)))
                .collect();
            match hits.len() {
                2 => out.push((hits[0].1, hits[1].1)),
                4 => {
                    let centre = v.iter().sum::<f64>() / 4.0;
                    let pts: Vec<(f64, f64)> = hits.iter().map(|h| h.1).collect();
                    // Pair edges so that the centre's side stays connected.
                    if (centre < 0.0) == (v[0] < 0.0) {
                        out.push((pts[0], pts[1]));
                        out.push((pts[2], pts[3]));
                    } else {
                        out.push((pts[3], pts[0]));
                        out.push((pts[1], pts[2]));
                    }
                }
                _ => {}
            }
        }
    }
    out
}

/// Compact number format for tick labels and legends: scientific notation for very large or
/// small magnitudes, otherwise up to four significant digits.
pub fn format_number(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e4).contains(&a) {
        let s = format!("{v:.2e}");
        // 1.43e6 rather than 1.43e6 with trailing zeros in the mantissa.
        return s.replace(".00e", "e").replace("0e", "e");
    }
    let digits = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}
