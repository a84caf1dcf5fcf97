//! The closed loop of Simulation 5B with N = 20, T = 50 ms in the flight configuration (by
//! default), for instruction counts: `scripts/callgrind-nmpc.sh` runs it under callgrind, collecting
//! inside `fahex_ground::nmpc::solve_period` with one dump per period.
//!
//! Usage: `nmpc_callgrind [PERIODS]` (default 200); prints the periods, the mean iterations
//! and the input cost.

use fahex_ground::bench::TableSetting;
use fahex_ground::nmpc::{run_closed_loop_n, scenario_problem, LoopOptions, Preset, Scenario};

fn main() {
    // `FAHEX_NMPC_CONFIG=newton` (or another preset's name) counts that preset instead of the
    // flight one.
    let config = match std::env::var("FAHEX_NMPC_CONFIG") {
        Ok(name) => match name.parse::<Preset>() {
            Ok(p) => p,
            Err(e) => {
                eprintln!("error: FAHEX_NMPC_CONFIG={name:?}: {e}");
                std::process::exit(2);
            }
        },
        Err(_) => Preset::Flight,
    };
    let periods: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    // `FAHEX_NMPC_SETTING=5a,40,0.1` counts another setting of the table (scenario, N, T [s]).
    let mut setting = TableSetting {
        scenario: Scenario::B,
        n: 20,
        t: 0.05,
        seed_s: [0.0; 3],
    };
    if let Ok(spec) = std::env::var("FAHEX_NMPC_SETTING") {
        let parts: Vec<&str> = spec.split(',').collect();
        let parsed = match parts.as_slice() {
            [sc, n, t] => {
                let scenario = match *sc {
                    "5a" => Some(Scenario::A),
                    "5b" => Some(Scenario::B),
                    _ => None,
                };
                scenario.zip(n.parse().ok()).zip(t.parse().ok())
            }
            _ => None,
        };
        let Some(((scenario, n), t)) = parsed else {
            eprintln!(
                "error: FAHEX_NMPC_SETTING must read SCENARIO,N,T (e.g. 5a,40,0.1), got {spec:?}"
            );
            std::process::exit(2);
        };
        setting.scenario = scenario;
        setting.n = n;
        setting.t = t;
    }
    // `FAHEX_NMPC_DISTURBANCE=AX,AY,AZ` puts a constant external acceleration (world frame,
    // m/s², e.g. a force observer's estimate of a wind and a payload) into the prediction and
    // the plant, as the firmware does with its estimate.
    let disturbance = match std::env::var("FAHEX_NMPC_DISTURBANCE") {
        Ok(spec) => {
            let v: Vec<f64> = spec
                .split(',')
                .filter_map(|x| x.trim().parse().ok())
                .collect();
            if v.len() != 3 {
                eprintln!("error: FAHEX_NMPC_DISTURBANCE must read AX,AY,AZ, got {spec:?}");
                std::process::exit(2);
            }
            Some(fahex_core::Vector3::new(v[0], v[1], v[2]))
        }
        Err(_) => None,
    };
    let run = scenario_problem(setting.scenario, setting.t).and_then(|(p, x0)| {
        let p = match disturbance {
            Some(d) => p
                .with_external_acceleration(&d)
                .map_err(|e| fahex_ground::CliError::Invalid(e.to_string()))?,
            None => p,
        };
        run_closed_loop_n(setting.n, &p, x0, periods, &LoopOptions::of(config, 1))
    });
    match run {
        Ok(res) => {
            let its: u32 = res.periods.iter().skip(1).map(|q| q.iterations).sum();
            println!(
                "periods {periods}, mean iterations after the first {:.3}, not converged {}, input cost {:.8}",
                f64::from(its) / periods.saturating_sub(1).max(1) as f64,
                res.not_converged,
                res.input_cost
            );
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
}
