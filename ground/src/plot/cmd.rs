//! `ground plot`: figures drawn from the library, written as PNG.

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, Subcommand};
use fahex_core::analytic::{optimize_dmm, structure_dmm, DesignOptions, TiltFamily};
use fahex_core::model::Vehicle;

use super::{Contour, Figure, Grid, HeatMap, Marker, Panel, Rgb};
use crate::config::{vehicle_from_spec, InputError};
use crate::CliError;

/// Arguments of `ground plot`.
#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// The figure to draw.
    #[command(subcommand)]
    pub figure: PlotFigure,
}

/// Figures.
#[derive(Debug, Clone, Subcommand)]
pub enum PlotFigure {
    /// The DMM w_d over the tilt angles (β, γ) for SCTR and PCTR side by side, with the hover
    /// boundary mG/(3 cos β cos γ) = f_max and the constrained optimum marked (Fig. 4.2).
    Dmm(DmmArgs),
    /// The design figures of the optimization workflow.
    #[command(flatten)]
    Design(crate::figures::FigureKind),
}

/// Arguments of `ground plot dmm`.
#[derive(Debug, Clone, Args)]
pub struct DmmArgs {
    /// Vehicle constants: `table-3.2`, `unit` or a TOML file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Output PNG file.
    #[arg(long, value_name = "FILE.png", default_value = "dmm.png")]
    pub out: PathBuf,
    /// Grid cells per axis over (−π/2, π/2) (10..=1000).
    #[arg(long, value_name = "N", default_value_t = 161)]
    pub resolution: usize,
}

/// The DMM figure of `vehicle` at `n × n` cells.
pub fn dmm_figure(vehicle: &Vehicle, vehicle_spec: &str, n: usize) -> Result<Figure, InputError> {
    let h = std::f64::consts::PI / n as f64;
    let lim = std::f64::consts::FRAC_PI_2 - 0.5 * h;
    let range = (-lim, lim);
    let cos_min = vehicle.mass * vehicle.gravity / (3.0 * vehicle.f_max);
    let hover = Grid::from_fn(n, n, range, range, |b, g| b.cos() * g.cos());
    let mut fig = Figure::new(1500, 640)
        .cols(2)
        .title(format!(
            "DMM w_d of the hexarotor ({vehicle_spec}); hover limit cos β cos γ = mG/(3 f_max) = {cos_min:.4}"
        ));
    for family in [TiltFamily::Sctr, TiltFamily::Pctr] {
        let grid = Grid::from_fn(n, n, range, range, |b, g| {
            family
                .structure(vehicle, b, g)
                .and_then(|s| structure_dmm(&s))
                .unwrap_or(f64::NAN)
        });
        let opt = optimize_dmm(vehicle, family, &DesignOptions::default()).map_err(|e| {
            InputError::whole(
                "--vehicle",
                format!("cannot optimise the {}: {e}", family.name()),
            )
        })?;
        let mut map = HeatMap::new(family.name().to_uppercase(), grid)
            .labels("β [rad]", "γ [rad]")
            .value_label("w_d");
        if cos_min < 1.0 {
            map = map.contour(Contour {
                field: hover.clone(),
                level: cos_min,
                label: "hover limit".into(),
                color: Rgb(255, 255, 255),
            });
        }
        map = map.marker(Marker {
            x: opt.beta,
            y: opt.gamma,
            label: format!(
                "max ({:.3}, {:.4}): {:.3e}",
                if opt.beta.abs() < 5e-4 { 0.0 } else { opt.beta },
                opt.gamma,
                opt.w_d
            ),
            color: Rgb(0, 0, 0),
        });
        fig = fig.panel(Panel::Heat(map));
    }
    Ok(fig)
}

/// Runs `ground plot`.
pub fn run(args: &PlotArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.figure {
        PlotFigure::Design(kind) => crate::figures::run(
            &crate::figures::PlotArgs {
                figure: kind.clone(),
            },
            out,
        ),
        PlotFigure::Dmm(a) => {
            if !(10..=1000).contains(&a.resolution) {
                return Err(InputError::whole("--resolution", "must lie in 10..=1000").into());
            }
            let vehicle = vehicle_from_spec(&a.vehicle)?;
            let fig = dmm_figure(&vehicle, &a.vehicle, a.resolution)?;
            if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            fig.save_png(&a.out)
                .map_err(|e| CliError::Io(std::io::Error::other(e.to_string())))?;
            writeln!(out, "wrote {}", a.out.display())?;
            Ok(())
        }
    }
}
