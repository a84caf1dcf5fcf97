//! `ground`: command-line design and bench tools for fully actuated hexarotors.

use clap::{Parser, Subcommand};
use fahex_ground::analyze;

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
}

fn main() {
    let cli = Cli::parse();
    let mut out = std::io::stdout().lock();
    let result = match &cli.command {
        Command::Analyze(args) => analyze::run(args, &mut out),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
