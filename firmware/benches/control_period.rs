//! CPU cost of one 50 ms control period of the firmware: the five 100 Hz flight-loop steps of
//! a period (estimator updates from the mocap and gyro inputs, the warm-started NMPC solve in
//! the first, failsafe and telemetry) plus the MAVLink encoding of everything they send
//! (SET_ATTITUDE_TARGET, heartbeats, telemetry), as the control thread and its writers do it.
//!
//! The inputs are recorded first from an in-process SIL flight of the seed experiment (the
//! harness's plant, low-level controller and mocap with 0.15 s latency and noise; take-off to
//! 0.8 m, y steps to −1 m at 15 s and +1 m at 25 s), then replayed into a fresh flight loop on
//! the real monotonic clock, so only firmware code is timed. The replay reproduces the
//! recorded commands (checked and printed).
//!
//! `cargo bench -p fahex-firmware --bench control_period [-- SECONDS [PASSES]]` prints
//! min / median / p95 / max per period. `-- --callgrind` runs one pass for
//! `scripts/callgrind-firmware.sh`, which counts instructions inside [`run_period`].

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::Instant;

use common::{seed_scenario, Sil};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::Controller;
use fahex_firmware::flight::{Clock, FlightLoop, Input, Outputs, ShellStatus};
use fahex_firmware::flightlog::Record;
use fahex_firmware::mav::codec::Codec;
use fahex_firmware::mav::frame::Encoder;
use fahex_firmware::nmpc::build_controller;

type Step = (f64, Vec<Input>, ShellStatus);

struct WallClock(Instant);

impl Clock for WallClock {
    fn now_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

struct Replay {
    fl: FlightLoop<Box<dyn Controller + Send>>,
    codec: Codec,
    enc: Encoder,
    out: Outputs,
    clock: WallClock,
    f_max: f64,
    /// Log records of the replay (capacity reserved up front: no allocation while timed).
    log: Vec<Record>,
}

impl Replay {
    fn new(cfg: &FirmwareConfig, steps: usize) -> Self {
        let m = cfg.mavlink;
        Self {
            fl: FlightLoop::new(cfg, build_controller(cfg).unwrap()).unwrap(),
            codec: Codec::from_config(cfg),
            enc: Encoder::new(m.system_id, m.component_id, None, 0),
            out: Outputs::default(),
            clock: WallClock(Instant::now()),
            f_max: cfg.vehicle.f_max_n,
            log: Vec::with_capacity(steps * 8),
        }
    }
}

/// The steps of one period and the encoding of their outputs; returns the bytes encoded.
#[inline(always)]
fn steps_and_encoding(r: &mut Replay, steps: &[Step]) -> usize {
    let mut bytes = 0;
    for (t, inputs, shell) in steps {
        r.fl.step(*t, inputs, shell, &r.clock, &mut r.out);
        for m in r.out.low_level.iter() {
            let msg = r.codec.encode_low_level(m, r.f_max, *t);
            bytes += r.enc.encode(&msg).raw_bytes().len();
        }
        for m in r.out.gcs.iter() {
            let msg = r.codec.encode_gcs(m);
            bytes += r.enc.encode(&msg).raw_bytes().len();
        }
        r.log.extend(r.out.log.iter().copied());
    }
    bytes
}

/// One measured control period (the symbol callgrind counts).
#[inline(never)]
fn run_period(r: &mut Replay, steps: &[Step]) -> usize {
    steps_and_encoding(r, steps)
}

/// A period before arming (not measured; a body of its own, so that the linker cannot fold
/// it into [`run_period`]).
#[inline(never)]
fn run_unmeasured(r: &mut Replay, steps: &[Step]) -> usize {
    steps_and_encoding(r, steps) + black_box(0)
}

fn stats(v: &[f64]) -> (f64, f64, f64, f64) {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let p95 = v[((0.95 * n as f64).ceil() as usize).clamp(1, n) - 1];
    (v[0], v[n / 2], p95, v[n - 1])
}

/// Replays all steps period by period; returns the wall time of each flying period (s) and
/// the replay.
fn replay(cfg: &FirmwareConfig, steps: &[Step], per_period: usize) -> (Vec<f64>, Replay) {
    let mut r = Replay::new(cfg, steps.len());
    let mut times = Vec::with_capacity(steps.len() / per_period + 1);
    let mut bytes = 0;
    for chunk in steps.chunks(per_period) {
        let flying = r.fl.mode() != fahex_core::failsafe::Mode::Disarmed;
        if flying {
            let t0 = Instant::now();
            bytes += run_period(&mut r, chunk);
            times.push(t0.elapsed().as_secs_f64());
        } else {
            bytes += run_unmeasured(&mut r, chunk);
        }
    }
    black_box(bytes);
    (times, r)
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let callgrind = args.iter().any(|a| a == "--callgrind");
    let nums: Vec<f64> = args.iter().filter_map(|a| a.parse().ok()).collect();
    let seconds = nums.first().copied().unwrap_or(40.0);
    let passes = if callgrind {
        1
    } else {
        nums.get(1).copied().unwrap_or(3.0) as usize
    };

    // `FAHEX_FIRMWARE_SOLVER=newton` (or `newton-spread`, `lbfgs`) flies that NMPC solver: the
    // value of `controller.solver`, read by the configuration parser.
    let cfg = match std::env::var("FAHEX_FIRMWARE_SOLVER") {
        Ok(name) => {
            FirmwareConfig::from_toml_str(&format!("[controller]\nsolver = {name:?}\n"), None)
                .unwrap_or_else(|e| {
                    eprintln!("error: FAHEX_FIRMWARE_SOLVER: {e}");
                    std::process::exit(2);
                })
        }
        Err(_) => FirmwareConfig::default(),
    };
    let mut sil = Sil::new(
        seed_scenario(),
        cfg.clone(),
        build_controller(&cfg).unwrap(),
    );
    sil.recorded_steps = Some(Vec::new());
    sil.run_for(seconds);
    let steps = sil.recorded_steps.take().unwrap();
    let recorded: Vec<Record> = sil
        .log
        .iter()
        .filter(|r| matches!(r, Record::Period(_)))
        .copied()
        .collect();
    let per_period = (cfg.controller.period_s * cfg.estimator.rate_hz).round() as usize;
    println!(
        "recorded {} steps ({seconds} s of the seed experiment, N = {}, T = {} s, solver {:?}); \
         {} steps per period",
        steps.len(),
        cfg.controller.horizon,
        cfg.controller.period_s,
        cfg.controller.solver,
        per_period
    );

    for pass in 1..=passes {
        let (times, r) = replay(&cfg, &steps, per_period);
        let periods: Vec<_> = r
            .log
            .iter()
            .filter_map(|x| match x {
                Record::Period(p) => Some(*p),
                _ => None,
            })
            .collect();
        let same = periods.len() == recorded.len()
            && periods
                .iter()
                .zip(&recorded)
                .all(|(a, b)| matches!(b, Record::Period(q) if q.force_cmd_n == a.force_cmd_n && q.rate_cmd == a.rate_cmd));
        let solves: Vec<_> = periods.iter().filter_map(|p| p.solve).collect();
        let (a, b, c, d) = stats(&times);
        println!(
            "pass {pass}: {} flying periods, replay reproduces the recorded commands: {}",
            times.len(),
            if same { "yes" } else { "NO" }
        );
        if callgrind {
            // Times under valgrind mean nothing; the script prints instruction counts.
            continue;
        }
        println!(
            "  per 50 ms period (5 steps + encoding): min {:.1} us, median {:.1} us, p95 \
             {:.1} us, max {:.1} us",
            a * 1e6,
            b * 1e6,
            c * 1e6,
            d * 1e6
        );
        if !solves.is_empty() {
            let ms: Vec<f64> = solves.iter().map(|s| s.solve_time_s).collect();
            let its: Vec<f64> = solves.iter().map(|s| f64::from(s.iterations)).collect();
            let (a, b, c, d) = stats(&ms);
            let (_, im, ip, ix) = stats(&its);
            println!(
                "  of which the NMPC solve: min {:.1} us, median {:.1} us, p95 {:.1} us, max \
                 {:.1} us; iterations median {im}, p95 {ip}, max {ix}",
                a * 1e6,
                b * 1e6,
                c * 1e6,
                d * 1e6
            );
        }
        let cnt = r.fl.counters();
        println!(
            "  {} control periods, {} deadline stops, {} iteration-cap stops, {} solver failures",
            cnt.control_periods, cnt.deadline_stops, cnt.iteration_cap_stops, cnt.solver_failures
        );
    }
}
