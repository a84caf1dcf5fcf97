//! `ground`: command-line design and bench tools for fully actuated hexarotors.

use clap::{Parser, Subcommand};
use fahex_ground::{analyze, export, figures, optimize};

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
}

fn main() {
    let cli = Cli::parse();
    let mut out = std::io::stdout().lock();
    let result = match &cli.command {
        Command::Analyze(args) => analyze::run(args, &mut out),
        Command::Optimize(args) => optimize::run(args, &mut out),
        Command::Plot(args) => figures::run(args, &mut out),
        Command::Export(args) => export::run(args, &mut out),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
