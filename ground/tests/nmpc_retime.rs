//! The benchmark's second timing of the slowest periods replays the run exactly: the periods
//! it re-times come out of the replay with the same solve, and only their times can change.

use fahex_ground::nmpc::{run_closed_loop_n, scenario_problem, LoopOptions, Preset, Scenario};

#[test]
fn retiming_the_slowest_periods_changes_nothing_but_their_times() {
    for (scenario, n, t, config) in [
        (Scenario::A, 20, 0.05, Preset::Newton),
        (Scenario::A, 10, 0.1, Preset::Flight),
        // Unbounded: the model is built in the background, which the replay must reproduce.
        (Scenario::B, 20, 0.05, Preset::NewtonSpread),
        (Scenario::B, 10, 0.1, Preset::SeedFaithful),
    ] {
        let (p, x0) = scenario_problem(scenario, t).unwrap();
        let once = run_closed_loop_n(n, &p, x0, 60, &LoopOptions::of(config, 2)).unwrap();
        let opts = LoopOptions {
            retime: 8,
            ..LoopOptions::of(config, 2)
        };
        let again = run_closed_loop_n(n, &p, x0, 60, &opts).unwrap();
        assert_eq!(once.periods.len(), again.periods.len());
        for (k, (a, b)) in once.periods.iter().zip(&again.periods).enumerate() {
            // Bit for bit: the solve is deterministic and the replay starts from scratch.
            assert_eq!(a.state, b.state, "{config:?} period {k}");
            assert_eq!(a.u, b.u, "{config:?} period {k}");
            assert_eq!(
                (a.iterations, a.evaluations, a.status, a.cost.to_bits()),
                (b.iterations, b.evaluations, b.status, b.cost.to_bits()),
                "{config:?} period {k}"
            );
            assert!(b.solve_s.is_finite() && b.solve_s > 0.0);
        }
        assert_eq!(once.input_cost.to_bits(), again.input_cost.to_bits());
        assert_eq!(once.final_state, again.final_state);
    }
}
