//! Table 5.1 of the seed as closed loops (model as plant): per-control-period solve time
//! min / median / max of the product configuration (adjoint gradient, Riccati-preconditioned
//! projected L-BFGS, tolerance 1e-6) and of the seed-faithful configuration
//! (forward-sensitivity gradient (5.16), plain projected L-BFGS, tolerance 1e-7), the ratio of
//! their medians, and the relative difference of their closed-loop input costs
//! Σ‖u⊙₀ − u_term⊙‖² (solution quality); plus a gradient micro-benchmark. Run: `cargo bench -p fahex-core --bench nmpc_table`.
//!
//! `nmpc_table callgrind N_PERIODS` runs only Simulation 5B with N = 20, T = 50 ms for
//! `N_PERIODS` periods (for instruction counts under valgrind's callgrind).

use std::hint::black_box;
use std::time::Instant;

use fahex_core::lie::{rot_x, rot_z};
use fahex_core::nmpc::{
    model_step, state_from_pose, Problem, Rollout, SensitivityScratch, Settings, ShiftFill, State,
    Workspace,
};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};

const M: usize = 8;
/// Timed repetitions of each period's solve (the minimum is reported).
const REPEATS: usize = 5;

#[derive(Clone, Copy, PartialEq)]
enum Scenario {
    A,
    B,
}

fn setup(s: Scenario, t: f64) -> (Problem, State) {
    let i = Matrix6::identity();
    match s {
        Scenario::A => {
            let ub = Vector6::new(0.3, 0.3, 0.3, 0.2, 0.2, 0.2);
            let p = Problem::new(t, 0.0, &i, &i, &i)
                .unwrap()
                .with_bounds(&-ub, &ub)
                .unwrap();
            let r0: Matrix3<f64> =
                rot_x(core::f64::consts::FRAC_PI_4) * rot_z(core::f64::consts::FRAC_PI_6);
            let x0 =
                state_from_pose(&r0, &Vector3::new(10.0, 0.0, 0.0), &Vector6::zeros(), t).unwrap();
            (p, x0)
        }
        Scenario::B => {
            let p = Problem::new(t, 9.8, &i, &i, &i).unwrap();
            let x0 = state_from_pose(
                &Matrix3::identity(),
                &Vector3::new(10.0, 6.0, 0.0),
                &Vector6::zeros(),
                t,
            )
            .unwrap();
            (p, x0)
        }
    }
}

struct Stats {
    first_ms: f64,
    min_ms: f64,
    median_ms: f64,
    max_ms: f64,
    mean_iterations: f64,
    max_iterations: u32,
    not_converged: usize,
    input_cost: f64,
}

fn closed_loop<const N: usize>(
    s: Scenario,
    t: f64,
    periods: usize,
    reference: bool,
    repeats: usize,
) -> Stats {
    let (p, mut x) = setup(s, t);
    // The product configuration, and the seed-faithful one: forward-sensitivity gradient and a
    // plain (unpreconditioned) L-BFGS-B-class iteration run to a tighter tolerance.
    let settings = if reference {
        Settings {
            tolerance: 1e-7,
            max_iterations: 2000,
            lq_preconditioner: false,
            ..Settings::default()
        }
    } else {
        Settings::default()
    };
    let mut ws = Box::new(Workspace::<N, M>::new());
    let mut scratch = Box::new(SensitivityScratch::<N>::default());
    let mut times = Vec::with_capacity(periods);
    let mut iterations = 0u64;
    let mut max_iterations = 0u32;
    let mut not_converged = 0usize;
    let mut input_cost = 0.0;
    for _ in 0..periods {
        ws.shift(&p, ShiftFill::RepeatLast);
        // The solve is deterministic: repeat it from the same warm start and keep the fastest
        // run, so that preemption on a shared machine does not masquerade as solve time.
        let start = ws.clone();
        let mut best = f64::INFINITY;
        let mut report = None;
        for _ in 0..repeats {
            *ws = *start;
            let t0 = Instant::now();
            let r = if reference {
                ws.solve_reference(&p, &x, &settings, &mut scratch, None)
            } else {
                ws.solve(&p, &x, &settings, None)
            }
            .unwrap();
            best = best.min(t0.elapsed().as_secs_f64() * 1e3);
            report = Some(r);
        }
        let r = report.unwrap();
        times.push(best);
        iterations += u64::from(r.iterations);
        max_iterations = max_iterations.max(r.iterations);
        if r.status != fahex_core::nmpc::SolveStatus::Converged {
            not_converged += 1;
        }
        let u0 = ws.first_input();
        input_cost += (u0 - p.hover_input()).norm_squared();
        x = model_step(&p, &x, &u0).unwrap();
    }
    let first_ms = times[0];
    let mut rest = times[1..].to_vec();
    rest.sort_by(|a, b| a.partial_cmp(b).unwrap());
    Stats {
        first_ms,
        min_ms: rest[0],
        median_ms: rest[rest.len() / 2],
        max_ms: rest[rest.len() - 1],
        mean_iterations: iterations as f64 / periods as f64,
        max_iterations,
        not_converged,
        input_cost,
    }
}

fn row<const N: usize>(s: Scenario, t: f64, seed: (f64, f64, f64)) {
    let periods = if s == Scenario::A {
        (20.0 / t) as usize
    } else {
        (30.0 / t) as usize
    };
    // Best of three runs per period statistic is not used: one run, as the seed's table.
    let a = closed_loop::<N>(s, t, periods, false, REPEATS);
    let r = closed_loop::<N>(s, t, periods, true, REPEATS);
    let name = if s == Scenario::A { "5A" } else { "5B" };
    println!(
        "{name}  N={N:<3} T={:>3.0}ms | {:>7.4} {:>7.4} {:>7.4} ({:>6.3}) {:>5.1} {:>4} {:>3} | {:>7.4} {:>7.4} {:>7.4} {:>5.1} | {:>5.2} {:>6.2} {:>6.2} | x{:>6.1} | {:.4e}",
        t * 1e3,
        a.min_ms, a.median_ms, a.max_ms, a.first_ms, a.mean_iterations, a.max_iterations, a.not_converged,
        r.min_ms, r.median_ms, r.max_ms, r.mean_iterations,
        seed.0, seed.1, seed.2,
        r.median_ms / a.median_ms,
        (a.input_cost - r.input_cost).abs() / r.input_cost.max(1e-300),
    );
}

fn gradient_bench<const N: usize>() {
    let (p, x0) = setup(Scenario::B, 0.1);
    let mut u = [p.hover_input(); N];
    for (k, uk) in u.iter_mut().enumerate() {
        uk[0] += 0.01 * k as f64;
        uk[4] += 0.02;
    }
    let mut ro = Box::new(Rollout::<N>::default());
    let mut sc = Box::new(SensitivityScratch::<N>::default());
    let mut g = [Vector6::zeros(); N];
    let reps = 20_000 / N;
    // Fastest of several batches (robust to preemption on a shared machine).
    let time = |f: &mut dyn FnMut()| -> f64 {
        let mut best = f64::INFINITY;
        for _ in 0..7 {
            let t0 = Instant::now();
            for _ in 0..reps {
                f();
            }
            best = best.min(t0.elapsed().as_secs_f64() * 1e6 / reps as f64);
        }
        best
    };
    let cost_us = time(&mut || {
        black_box(ro.run(&p, black_box(&x0), black_box(&u)));
    });
    ro.run(&p, &x0, &u);
    let adj_us = time(&mut || {
        black_box(ro.adjoint_gradient(&p, black_box(&u), &mut g));
    });
    let fwd_us = time(&mut || {
        black_box(sc.gradient(&p, &ro, black_box(&u), &mut g));
    });
    println!(
        "N={N:<3} rollout+cost {cost_us:>8.2} us | adjoint gradient {adj_us:>8.2} us | forward sensitivity {fwd_us:>9.2} us | ratio x{:.1}",
        fwd_us / adj_us
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("callgrind") {
        let periods = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
        let s = closed_loop::<20>(Scenario::B, 0.05, periods, false, 1);
        println!(
            "periods {periods}, mean iterations {:.2}",
            s.mean_iterations
        );
        return;
    }
    println!(
        "size_of Workspace<20, {M}> = {} bytes, Workspace<40, {M}> = {} bytes",
        core::mem::size_of::<Workspace<20, M>>(),
        core::mem::size_of::<Workspace<40, M>>()
    );
    println!("Per control period solve time [ms] (first period excluded; its time in parentheses), mean iterations.");
    println!("setting             | adjoint: min median max (first) iter max-iter not-converged | forward-sensitivity: min median max iter | seed RPi3B+ min median max | fwd/adj median | input-cost rel. diff");
    row::<10>(Scenario::A, 0.1, (0.28, 0.29, 2.05));
    row::<20>(Scenario::A, 0.05, (0.84, 1.04, 11.81));
    row::<20>(Scenario::A, 0.1, (0.16, 1.52, 14.77));
    row::<40>(Scenario::A, 0.1, (1.11, 8.87, 130.63));
    row::<20>(Scenario::B, 0.05, (7.22, 9.35, 16.98));
    row::<20>(Scenario::B, 0.1, (4.79, 13.12, 49.89));
    row::<40>(Scenario::B, 0.1, (17.24, 101.77, 460.26));
    println!();
    println!("Gradient micro-benchmark (Simulation 5B problem, T = 0.1):");
    gradient_bench::<10>();
    gradient_bench::<20>();
    gradient_bench::<40>();
}
