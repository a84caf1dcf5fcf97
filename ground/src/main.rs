use clap::Parser;

/// fahex ground tools: structure analysis and design.
#[derive(Parser)]
#[command(name = "ground", version, about)]
struct Cli {}

fn main() {
    let _ = Cli::parse();
}
