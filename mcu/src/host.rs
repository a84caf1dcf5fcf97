//! The host side: the reference run and the comparison with a board's output.

use std::process::ExitCode;

use fahex_mcu::{
    initial_state, parse_record, period, setup, status_code, write_record, FlightWorkspace, Record,
    PERIODS, VALUES,
};
use serde_json::{json, Value};

/// Budgets of a flight controller the board run must meet.
pub const WORKSPACE_MAX_BYTES: u64 = 64 * 1024;
/// Measured stack high-water mark, bytes.
pub const STACK_MAX_BYTES: u64 = 32 * 1024;
/// Code, read-only data and initialised data, bytes.
pub const FLASH_MAX_BYTES: u64 = 256 * 1024;
/// Largest difference of any value from the host's.
pub const DIFF_MAX: f64 = 1e-9;
/// Fewest control periods.
pub const PERIODS_MIN: u64 = 100;
/// Cycles per instruction assumed for the time estimates (see docs/mcu.md).
pub const CPI: f64 = 1.0;

const HELP: &str = "\
fahex-mcu: the 5B closed loop of the core as run on a flight controller (host twin)

Usage:
  fahex-mcu                         print the host's records (the board's format)
  fahex-mcu --compare BOARD.log     compare a board's output with the host's run, check the
                                    budgets, print a summary; exit 1 when a check fails
  fahex-mcu --compare BOARD.log --json
                                    the same, the summary as one JSON object
  fahex-mcu --help

The board's output is what the bare-metal build prints over semihosting
(scripts/mcu-qemu.sh runs it under qemu-system-arm).";

pub fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut compare = None;
    let mut json_out = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--help" | "-h" => {
                println!("{HELP}");
                return ExitCode::SUCCESS;
            }
            "--json" => json_out = true,
            "--compare" => match it.next() {
                Some(f) => compare = Some(f.clone()),
                None => return usage("--compare needs a file"),
            },
            other => return usage(&format!("unknown argument {other:?}")),
        }
    }
    let host = match host_run() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: the host run failed: {e}");
            return ExitCode::FAILURE;
        }
    };
    let Some(file) = compare else {
        let mut line = String::new();
        for r in &host {
            line.clear();
            let _ = write_record(&mut line, r);
            println!("{line}");
        }
        return ExitCode::SUCCESS;
    };
    let text = match std::fs::read_to_string(&file) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: cannot read {file}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let summary = match compare_output(&host, &text) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {file}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let failures = summary["failures"].as_array().map_or(0, |f| f.len());
    if json_out {
        println!("{summary}");
    } else {
        print_summary(&summary);
    }
    if failures > 0 {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn usage(why: &str) -> ExitCode {
    eprintln!("error: {why}\n\n{HELP}");
    ExitCode::from(2)
}

/// The loop on the host.
pub fn host_run() -> Result<Vec<Record>, String> {
    let s = setup().map_err(|e| format!("{e:?}"))?;
    let mut ws = Box::new(FlightWorkspace::new());
    let mut x = initial_state().map_err(|e| format!("{e:?}"))?;
    (0..PERIODS as u32)
        .map(|k| period(&s, &mut ws, &mut x, k).map_err(|e| format!("period {k}: {e:?}")))
        .collect()
}

/// The comparison of a board's output with the host's records: the figures the board printed,
/// the largest difference of any value, the instruction counts from the SysTick times, and
/// the failed checks (`failures`). An error when the output cannot be read at all.
pub fn compare_output(host: &[Record], text: &str) -> Result<Value, String> {
    let mut figures = serde_json::Map::new();
    let mut ticks: Vec<(u32, u64)> = Vec::new();
    let mut max_diff = 0.0f64;
    let mut records = 0u64;
    let mut mismatches: Vec<String> = Vec::new();
    let mut errors: Vec<String> = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            Some("P") => {
                let (k, status, iterations, values) =
                    parse_record(line).map_err(|e| format!("bad record {line:?}: {e:?}"))?;
                let Some(h) = host.get(k as usize) else {
                    return Err(format!("record of period {k}, beyond the host's run"));
                };
                if h.period != k || status_code(h.status) != status || h.iterations != iterations {
                    mismatches.push(format!(
                        "period {k}: board {status} after {iterations} iterations, host {} after {}",
                        status_code(h.status),
                        h.iterations
                    ));
                }
                let hv = h.values();
                for i in 0..VALUES {
                    let d = (values[i] - hv[i]).abs();
                    max_diff = if d.is_nan() {
                        f64::INFINITY
                    } else {
                        max_diff.max(d)
                    };
                }
                records += 1;
            }
            Some("T") => {
                let k = words.next().and_then(|s| s.parse().ok());
                let t = words.next().and_then(|s| s.parse().ok());
                match k.zip(t) {
                    Some(kt) => ticks.push(kt),
                    None => return Err(format!("bad timing line {line:?}")),
                }
            }
            Some("R") => {
                let (Some(key), Some(value)) = (words.next(), words.next()) else {
                    return Err(format!("bad figure line {line:?}"));
                };
                let v = value
                    .parse::<u64>()
                    .map(Value::from)
                    .unwrap_or_else(|_| Value::from(value));
                figures.insert(key.to_string(), v);
            }
            Some("E") => errors.push(line.to_string()),
            _ => {}
        }
    }
    let fig = |k: &str| figures.get(k).and_then(Value::as_u64);
    let per_tick = match (fig("calibration_instructions"), fig("calibration_ticks")) {
        (Some(i), Some(t)) if t > 0 => i as f64 / t as f64,
        _ => return Err("no SysTick calibration in the output".into()),
    };
    // Periods after the first (the cold start also builds the Riccati gains), as the
    // callgrind counts on the host.
    let warm: Vec<f64> = ticks
        .iter()
        .filter(|(k, _)| *k > 0)
        .map(|(_, t)| *t as f64 * per_tick)
        .collect();
    let mean = if warm.is_empty() {
        f64::NAN
    } else {
        warm.iter().sum::<f64>() / warm.len() as f64
    };
    let max = warm.iter().cloned().fold(0.0f64, f64::max);
    let first = ticks
        .iter()
        .find(|(k, _)| *k == 0)
        .map(|(_, t)| *t as f64 * per_tick);
    let mut failures: Vec<String> = errors;
    failures.extend(mismatches);
    if records < PERIODS_MIN || records != host.len() as u64 {
        failures.push(format!(
            "{records} periods (the host ran {}, at least {PERIODS_MIN} needed)",
            host.len()
        ));
    }
    if max_diff.is_nan() || max_diff > DIFF_MAX {
        failures.push(format!(
            "difference from the host {max_diff:e} > {DIFF_MAX:e}"
        ));
    }
    for (key, limit) in [
        ("workspace_bytes", WORKSPACE_MAX_BYTES),
        ("stack_bytes", STACK_MAX_BYTES),
        ("flash_bytes", FLASH_MAX_BYTES),
    ] {
        match fig(key) {
            Some(v) if v <= limit => {}
            Some(v) => failures.push(format!("{key} {v} > {limit}")),
            None => failures.push(format!("{key} missing")),
        }
    }
    let ms = |f_mhz: f64| mean * CPI / (f_mhz * 1e3);
    Ok(json!({
        "cpu": figures.get("cpu").cloned().unwrap_or(Value::Null),
        "board": figures.get("board").cloned().unwrap_or(Value::Null),
        "periods": records,
        "max_abs_diff_vs_host": max_diff,
        "instructions_per_period_mean": mean.round(),
        "instructions_per_period_max": max.round(),
        "instructions_first_period": first.map(f64::round),
        "instructions_per_tick": per_tick,
        "cpi_assumed": CPI,
        "ms_per_period_mean_216mhz": ms(216.0),
        "ms_per_period_mean_480mhz": ms(480.0),
        "workspace_bytes": fig("workspace_bytes"),
        "stack_bytes": fig("stack_bytes"),
        "flash_bytes": fig("flash_bytes"),
        "static_ram_bytes": fig("static_ram_bytes"),
        "budgets": {
            "workspace_bytes": WORKSPACE_MAX_BYTES,
            "stack_bytes": STACK_MAX_BYTES,
            "flash_bytes": FLASH_MAX_BYTES,
            "max_abs_diff_vs_host": DIFF_MAX,
            "periods": PERIODS_MIN,
        },
        "failures": failures,
    }))
}

fn print_summary(s: &Value) {
    let get = |k: &str| s[k].to_string();
    println!("cpu {} on {}", get("cpu"), get("board"));
    println!(
        "periods {}, largest difference from the host {}",
        get("periods"),
        get("max_abs_diff_vs_host")
    );
    println!(
        "instructions per period: mean {} max {} (first, cold start: {})",
        get("instructions_per_period_mean"),
        get("instructions_per_period_max"),
        get("instructions_first_period")
    );
    println!(
        "estimated time per period at CPI {}: {:.3} ms at 216 MHz, {:.3} ms at 480 MHz",
        get("cpi_assumed"),
        s["ms_per_period_mean_216mhz"].as_f64().unwrap_or(f64::NAN),
        s["ms_per_period_mean_480mhz"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "workspace {} B, stack {} B, flash {} B, static RAM {} B",
        get("workspace_bytes"),
        get("stack_bytes"),
        get("flash_bytes"),
        get("static_ram_bytes")
    );
    match s["failures"].as_array() {
        Some(f) if !f.is_empty() => {
            for x in f {
                println!("FAILED: {}", x.as_str().unwrap_or(""));
            }
        }
        _ => println!("all checks passed"),
    }
}
