//! The seed's Table 5.1 as closed loops (see `fahex_ground::bench`), plus a micro-benchmark of
//! the cost and the two gradients. Run: `cargo bench -p fahex-ground --bench nmpc_table`
//! (`-- --periods K` shortens every run, `-- --newton` times the Newton configuration; `ground bench nmpc` prints the same table).

use fahex_ground::bench::{gradient_micro_bench, run_table, write_table};
use fahex_ground::nmpc::Preset;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // `cargo bench` passes `--bench`; only `--periods K` is ours.
    let periods = args
        .iter()
        .position(|a| a == "--periods")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok());
    let rows = match run_table(
        periods,
        5,
        fahex_ground::bench::RETIME,
        if args.iter().any(|a| a == "--newton") {
            Preset::Newton
        } else {
            Preset::Flight
        },
        &mut std::io::stderr(),
    ) {
        Ok(rows) => rows,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    let mut out = std::io::stdout().lock();
    write_table(&rows, &mut out).expect("stdout");
    println!();
    println!("Cost and gradient per call (Simulation 5B problem, T = 0.1 s):");
    for (n, r) in [
        (10, gradient_micro_bench::<10>()),
        (20, gradient_micro_bench::<20>()),
        (40, gradient_micro_bench::<40>()),
    ] {
        match r {
            Ok([cost, adj, fwd]) => println!(
                "N={n:<3} rollout+cost {cost:>8.2} us | adjoint gradient {adj:>8.2} us | forward sensitivity {fwd:>9.2} us | ratio x{:.1}",
                fwd / adj
            ),
            Err(e) => println!("N={n}: {e}"),
        }
    }
}
