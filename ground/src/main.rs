use clap::{Parser, Subcommand};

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
    /// The Cayley-map NMPC: one open-loop solve, or the seed's closed-loop simulations.
    Nmpc(nmpc::NmpcArgs),
}

fn main() {
    let cli = Cli::parse();
    let mut out = std::io::stdout().lock();
    let result = match &cli.command {
        Command::Nmpc(args) => nmpc::run(args, &mut out),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
