//! `ground`: command-line design and bench tools for fully actuated hexarotors.

use clap::{Parser, Subcommand};
use fahex_ground::{analyze, export, figures, optimize};

mod nmpc;

/// fahex ground tools: structure analysis and design.
#[derive(Parser)]
#[command(name = "ground", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Allocation matrix, manipulability, DME, special point, class and hover margin of a
    /// vehicle and rotor layout.
    Analyze(analyze::AnalyzeArgs),
    /// Joint optimization of structure and control: the tilt angles that minimise the mean
    /// NMPC optimal cost of a task (section 5.3).
    Optimize(optimize::OptimizeArgs),
    /// PNG figures: structure, DMEs, sampled optimal trajectories, swarm convergence.
    Plot(figures::PlotArgs),
    /// Export a structure for other tools (PX4 control-allocator parameters).
    Export(export::ExportArgs),
    /// The Cayley-map NMPC: one open-loop solve, or the seed's closed-loop simulations.
    Nmpc(nmpc::NmpcArgs),
}

/// A failed subcommand: its message and exit status.
fn failed<E: std::fmt::Display>(e: E, code: i32) -> (String, i32) {
    (e.to_string(), code)
}

fn main() {
    let cli = Cli::parse();
    let mut out = std::io::stdout().lock();
    let result = match &cli.command {
        Command::Analyze(args) => analyze::run(args, &mut out).map_err(|e| {
            let c = e.exit_code();
            failed(e, c)
        }),
        Command::Optimize(args) => optimize::run(args, &mut out).map_err(|e| {
            let c = e.exit_code();
            failed(e, c)
        }),
        Command::Plot(args) => figures::run(args, &mut out).map_err(|e| {
            let c = e.exit_code();
            failed(e, c)
        }),
        Command::Export(args) => export::run(args, &mut out).map_err(|e| {
            let c = e.exit_code();
            failed(e, c)
        }),
        Command::Nmpc(args) => nmpc::run(args, &mut out).map_err(|e| {
            let c = e.exit_code();
            failed(e, c)
        }),
    };
    if let Err((message, code)) = result {
        eprintln!("error: {message}");
        std::process::exit(code);
    }
}
