//! The program's loop on the host: its allocation against closed forms, its record format as a
//! round trip, and the comparison tool as a real process on crafted board outputs.

use std::process::Command;

use fahex_core::nmpc::{command, state_from_pose, State};
use fahex_core::{Matrix3, Vector3, Vector6};
use fahex_mcu::{
    initial_state, parse_record, period, setup, wrench, write_record, FlightWorkspace, Record,
    PERIODS, PERIOD_S,
};
use proptest::prelude::*;

/// At the reference at rest, the NMPC holds the hover input and the fallback compensates
/// gravity: both allocate to the structure's hover thrusts (the closed form of `hover()`).
#[test]
fn at_the_reference_both_laws_allocate_the_hover_thrusts() {
    let s = setup().unwrap();
    let mut ws = Box::new(FlightWorkspace::new());
    let mut x = state_from_pose(
        &Matrix3::identity(),
        &Vector3::zeros(),
        &Vector6::zeros(),
        PERIOD_S,
    )
    .unwrap();
    let hover = s.allocator.hover();
    assert!(hover.feasible());
    let r = period(&s, &mut ws, &mut x, 0).unwrap();
    for i in 0..6 {
        assert!((r.thrusts[i] - hover.thrusts[i]).abs() < 1e-9, "{r:?}");
        assert!(
            (r.fallback_thrusts[i] - hover.thrusts[i]).abs() < 1e-9,
            "{r:?}"
        );
    }
    assert!(x.psi.norm() < 1e-12 && x.twist.norm() < 1e-9);
}

/// Over the whole run every thrust is within the rotor limits; where the exact allocation
/// fits, it is what was applied, and the thrusts give back the wrench asked for.
#[test]
fn thrusts_are_feasible_and_exact_where_the_wrench_fits() {
    let s = setup().unwrap();
    let mut ws = Box::new(FlightWorkspace::new());
    let mut x = initial_state().unwrap();
    let (lo, hi) = (*s.allocator.f_min(), *s.allocator.f_max());
    let mut exact = 0;
    let start = x.psi.norm();
    for k in 0..PERIODS as u32 {
        let before: State = x;
        let r = period(&s, &mut ws, &mut x, k).unwrap();
        for (i, t) in r.thrusts.iter().chain(&r.fallback_thrusts).enumerate() {
            assert!(
                *t >= lo[i % 6] - 1e-9 && *t <= hi[i % 6] + 1e-9,
                "period {k}: {t}"
            );
        }
        let u0 = Vector6::from(r.input);
        let cmd = command(&before.twist, PERIOD_S, &u0).unwrap();
        let twist = fahex_core::lie::twist::physical_twist(&before.twist, PERIOD_S);
        let w = wrench(&s.vehicle, &cmd.accel, &twist);
        if let Ok(t) = s.allocator.allocate(&w) {
            exact += 1;
            for (a, b) in t.iter().zip(&r.thrusts) {
                assert!((a - b).abs() < 1e-9, "period {k}");
            }
            assert!((s.allocator.wrench(&r.thrusts) - w).norm() < 1e-9 * (1.0 + w.norm()));
        }
    }
    // The far start saturates the rotors at first; most of the run is within the limits.
    assert!(exact > PERIODS / 2, "{exact} exact allocations");
    // Simulation 5B is converging: the error has more than halved after 6 s.
    assert!(x.psi.norm() < 0.5 * start, "{} from {start}", x.psi.norm());
}

proptest! {
    /// A record line gives back every value's bits.
    #[test]
    fn record_lines_round_trip(bits in proptest::collection::vec(any::<u64>(), 24),
                               k in any::<u32>(), it in any::<u32>()) {
        let v: Vec<f64> = bits.iter().map(|b| f64::from_bits(*b)).collect();
        let six = |i: usize| -> [f64; 6] { core::array::from_fn(|j| v[6 * i + j]) };
        let r = Record {
            period: k,
            status: fahex_core::nmpc::SolveStatus::MaxIterations,
            iterations: it,
            input: six(0),
            thrusts: six(1),
            fallback: six(2),
            fallback_thrusts: six(3),
        };
        let mut line = String::new();
        write_record(&mut line, &r).unwrap();
        let (pk, status, pit, values) = parse_record(&line).unwrap();
        prop_assert_eq!((pk, status, pit), (k, "max-iterations", it));
        for (a, b) in values.iter().zip(r.values().iter()) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
    }
}

/// The host's records, as the board prints them, with timing and figure lines.
fn board_output(stack_bytes: u64) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_fahex-mcu"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let mut text = String::new();
    for (k, line) in String::from_utf8(out.stdout).unwrap().lines().enumerate() {
        text.push_str(line);
        text.push('\n');
        text.push_str(&format!("T {k} 1000\n"));
    }
    text.push_str(&format!(
        "R cpu cortex-m7\nR board test\nR periods {PERIODS}\nR workspace_bytes 60000\n\
         R stack_bytes {stack_bytes}\nR flash_bytes 200000\nR calibration_instructions 2000\n\
         R calibration_ticks 50\n"
    ));
    text
}

fn compare(text: &str) -> (bool, serde_json::Value) {
    let dir = std::env::temp_dir().join(format!("fahex-mcu-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(format!("board-{}.log", text.len()));
    std::fs::write(&file, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_fahex-mcu"))
        .arg("--compare")
        .arg(&file)
        .arg("--json")
        .output()
        .unwrap();
    let json = serde_json::from_slice(&out.stdout).unwrap();
    (out.status.success(), json)
}

/// The comparison accepts the host's own output, turns ticks into instructions with the
/// calibration, and fails on a changed bit, a missing period or a budget exceeded.
#[test]
fn the_comparison_catches_differences_and_budgets() {
    let good = board_output(20_000);
    let (ok, v) = compare(&good);
    assert!(ok, "{v}");
    assert_eq!(v["max_abs_diff_vs_host"], 0.0);
    assert_eq!(v["periods"], PERIODS as u64);
    assert_eq!(v["instructions_per_period_mean"], 40_000.0);

    // One value's last hex digit changed: a difference of one unit in the last place.
    let line = good.lines().find(|l| l.starts_with("P 7 ")).unwrap();
    let mut changed = line.to_string();
    let last = changed.pop().unwrap();
    changed.push(if last == '0' { '1' } else { '0' });
    let (ok, v) = compare(&good.replace(line, &changed));
    let d = v["max_abs_diff_vs_host"].as_f64().unwrap();
    assert!(d > 0.0 && d < 1e-9, "{v}");
    assert!(ok, "a difference below the tolerance passes: {v}");
    // A sign flipped on a value: far beyond the tolerance.
    let parts: Vec<&str> = line.split(' ').collect();
    let flipped_word = format!(
        "{:016x}",
        u64::from_str_radix(parts[4], 16).unwrap() ^ (1 << 63)
    );
    let flipped = line.replacen(parts[4], &flipped_word, 1);
    let (ok, v) = compare(&good.replace(line, &flipped));
    assert!(!ok, "{v}");

    let (ok, v) = compare(&good.replace(line, ""));
    assert!(!ok, "a missing period fails: {v}");

    let (ok, v) = compare(&board_output(40_000));
    assert!(!ok);
    assert!(v["failures"].to_string().contains("stack_bytes"), "{v}");
}
