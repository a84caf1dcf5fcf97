//! `ground`: command-line design and bench tools for fully actuated hexarotors.

use clap::{Parser, Subcommand};
use fahex_ground::{
    analyze, bench, design, export, log, mav, nmpc, optimize, plot, simulate, sweep,
};

/// fahex ground tools: structure analysis and design, plots, exports, MAVLink bench tools.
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
    /// Structure design: the analytic DMM optimum under the hover constraint (Section 4.3.2).
    Design(design::DesignArgs),
    /// Closed-loop simulations: the analytic optimal law on SE(3) (Section 4.3.3).
    Simulate(simulate::SimulateArgs),
    /// PNG figures: DMM map, structure, DMEs, sampled optimal trajectories, swarm convergence.
    Plot(plot::cmd::PlotArgs),
    /// The Cayley-map NMPC: one open-loop solve, or the seed's closed-loop simulations.
    Nmpc(nmpc::NmpcArgs),
    /// Benchmarks: the seed's Table 5.1 of NMPC solve times.
    Bench(bench::BenchArgs),
    /// Joint optimization of structure and control: the tilt angles that minimise the mean
    /// NMPC optimal cost of a task (section 5.3).
    Optimize(optimize::OptimizeArgs),
    /// Design studies: every combination of a study file's lists optimized, locally in
    /// parallel, as shards, or as a Slurm job array; merged into one summary.
    Sweep(sweep::SweepArgs),
    /// Export a structure for other tools (PX4 control-allocator parameters).
    Export(export::ExportArgs),
    /// A firmware flight log: summary, CSV of the control periods, PNG plots.
    Log(log::LogArgs),
    /// MAVLink bench tools: monitor a serial or UDP link, arm or disarm, send a reference.
    Mav(mav::MavArgs),
}

fn main() {
    let cli = Cli::parse();
    let mut out = std::io::stdout().lock();
    let result = match &cli.command {
        Command::Analyze(args) => analyze::run(args, &mut out),
        Command::Design(args) => design::run(args, &mut out),
        Command::Simulate(args) => simulate::run(args, &mut out),
        Command::Plot(args) => plot::cmd::run(args, &mut out),
        Command::Nmpc(args) => nmpc::run(args, &mut out),
        Command::Bench(args) => bench::run(args, &mut out),
        Command::Optimize(args) => optimize::run(args, &mut out),
        Command::Sweep(args) => sweep::run(args, &mut out).map_err(Into::into),
        Command::Export(args) => export::run(args, &mut out),
        Command::Log(args) => log::run(args, &mut out),
        Command::Mav(args) => mav::run(args, &mut out),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
