//! `ground log` run as a binary on logs written by the firmware's own [`LogWriter`]: the CSV
//! parses back to the records written, the JSON summary counts them, the plots are PNGs, and
//! a log with garbage spliced in or cut off mid-record still yields its good records with the
//! skipped frames reported.

mod common;

use std::path::{Path, PathBuf};

use fahex_firmware::flightlog::{
    CauseCode, CountersRecord, EventKind, EventRecord, LogHeader, LogWriter, ModeCode,
    PeriodRecord, Record, SolveRecord, LOG_FORMAT_VERSION,
};

use common::{ground_text, json_of_run};

fn dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("log_cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A deterministic, irregular value (so a swapped column cannot pass).
fn v(k: usize, j: usize) -> f64 {
    ((k * 31 + j * 7) as f64 * 0.618_033_988_75).sin() * (1.0 + j as f64 / 3.0)
}

fn period(k: usize) -> PeriodRecord {
    let mode = match k % 10 {
        7 => ModeCode::Fallback(CauseCode::MocapLost),
        8 => ModeCode::Fallback(CauseCode::SolverFailure),
        _ => ModeCode::Nominal,
    };
    let a = 0.1 * v(k, 99);
    let (c, s) = (a.cos(), a.sin());
    PeriodRecord {
        t_s: 1.0 + 0.05 * k as f64,
        mode,
        position_m: [v(k, 0), v(k, 1), 0.8 + 0.1 * v(k, 2)],
        attitude: [c, 0.0, 0.0, s],
        twist: std::array::from_fn(|j| v(k, 10 + j)),
        mocap_age_s: 0.01 * (k % 3) as f64,
        ref_position_m: [0.0, if k > 20 { 2.0 } else { 0.0 }, 0.8],
        ref_attitude: [1.0, 0.0, 0.0, 0.0],
        accel: std::array::from_fn(|j| v(k, 20 + j)),
        rate_cmd: std::array::from_fn(|j| v(k, 30 + j)),
        force_cmd_n: std::array::from_fn(|j| 6.0 + v(k, 40 + j)),
        saturated: k % 5 == 0,
        solve: (k % 10 != 8).then(|| SolveRecord {
            outcome: if k % 13 == 0 { 1 } else { 0 },
            iterations: (k % 9) as u32 + 2,
            cost: 10.0 + v(k, 50),
            solve_time_s: 1e-4 * (1.0 + (k % 17) as f64),
        }),
        disturbance_m_s2: std::array::from_fn(|j| 0.5 * v(k, 60 + j)),
        angular_disturbance_rad_s2: std::array::from_fn(|j| 3.0 * v(k, 70 + j)),
        rotor_efficiency: std::array::from_fn(|j| 1.0 + 0.1 * v(k, 80 + j)),
    }
}

fn counters(t: f64, n: u32) -> CountersRecord {
    CountersRecord {
        t_s: t,
        control_periods: n,
        solver_failures: 1,
        deadline_stops: 0,
        iteration_cap_stops: 2,
        saturations: 3,
        blocked_non_finite: 0,
        deadline_overruns: 4,
        fallbacks: 5,
        failsafe_disarms: 0,
        refused_arms: 6,
        estimator_rejects: 7,
        observer_rejects: 3,
        autopilot: Default::default(),
        mocap: Default::default(),
        gcs: Default::default(),
    }
}

const N: usize = 40;

/// The records of the test log: 40 periods with two events and a counters record among them.
fn records() -> Vec<Record> {
    let mut r = Vec::new();
    r.push(Record::Event(EventRecord {
        t_s: 0.95,
        kind: EventKind::ModeChange {
            from: ModeCode::Disarmed,
            to: ModeCode::Nominal,
            cause: None,
        },
    }));
    for k in 0..N {
        r.push(Record::Period(period(k)));
        if k == 21 {
            r.push(Record::Event(EventRecord {
                t_s: 2.05,
                kind: EventKind::ReferenceSet {
                    position_m: [0.0, 2.0, 0.8],
                },
            }));
        }
        if k == 30 {
            r.push(Record::Counters(counters(2.5, 31)));
        }
    }
    r
}

fn encode(records: &[Record]) -> Vec<u8> {
    let h = LogHeader::new(0x0123_4567_89ab_cdef, 0.05, 100.0, 20);
    let mut w = LogWriter::new(Vec::new(), &h).unwrap();
    for r in records {
        w.write(r).unwrap();
    }
    w.into_inner()
}

/// Where the frames of an encoded log end: the positions of its zero bytes.
fn frame_ends(bytes: &[u8]) -> Vec<usize> {
    bytes
        .iter()
        .enumerate()
        .filter(|(_, b)| **b == 0)
        .map(|(i, _)| i)
        .collect()
}

/// The period record `r` is, if it is one.
fn period_of(r: &Record) -> Option<PeriodRecord> {
    match r {
        Record::Period(p) => Some(*p),
        _ => None,
    }
}

fn write_log(d: &Path, bytes: &[u8]) -> PathBuf {
    let p = d.join("flight.log");
    std::fs::write(&p, bytes).unwrap();
    p
}

fn parse_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (head, rows)
}

fn num(s: &str) -> f64 {
    s.parse().unwrap_or_else(|_| panic!("not a number: {s:?}"))
}

/// Checks one CSV row against the record it came from, value by value.
fn check_row(head: &[String], row: &[String], p: &PeriodRecord) {
    assert_eq!(row.len(), head.len());
    let col = |name: &str| &row[head.iter().position(|h| h == name).unwrap()];
    assert_eq!(num(col("t_s")), p.t_s);
    let mode = match p.mode {
        ModeCode::Nominal => "nominal",
        ModeCode::Fallback(CauseCode::MocapLost) => "fallback:mocap_lost",
        ModeCode::Fallback(CauseCode::SolverFailure) => "fallback:solver_failure",
        m => panic!("unexpected mode {m:?}"),
    };
    assert_eq!(col("mode"), mode);
    let groups: [(&[&str], &[f64]); 13] = [
        (&["px_m", "py_m", "pz_m"], &p.position_m),
        (&["qw", "qx", "qy", "qz"], &p.attitude),
        (
            &[
                "vx_m_s", "vy_m_s", "vz_m_s", "wx_rad_s", "wy_rad_s", "wz_rad_s",
            ],
            &p.twist,
        ),
        (&["mocap_age_s"], std::slice::from_ref(&p.mocap_age_s)),
        (&["ref_px_m", "ref_py_m", "ref_pz_m"], &p.ref_position_m),
        (&["ref_qw", "ref_qx", "ref_qy", "ref_qz"], &p.ref_attitude),
        (
            &["u_tr_x_m_s2", "u_tr_y_m_s2", "u_tr_z_m_s2"],
            &p.accel[..3],
        ),
        (
            &["u_rot_x_rad_s2", "u_rot_y_rad_s2", "u_rot_z_rad_s2"],
            &p.accel[3..],
        ),
        (
            &["rate_cmd_x_rad_s", "rate_cmd_y_rad_s", "rate_cmd_z_rad_s"],
            &p.rate_cmd,
        ),
        (
            &["force_cmd_x_n", "force_cmd_y_n", "force_cmd_z_n"],
            &p.force_cmd_n,
        ),
        (
            &["ext_accel_x_m_s2", "ext_accel_y_m_s2", "ext_accel_z_m_s2"],
            &p.disturbance_m_s2,
        ),
        (
            &[
                "ext_ang_accel_x_rad_s2",
                "ext_ang_accel_y_rad_s2",
                "ext_ang_accel_z_rad_s2",
            ],
            &p.angular_disturbance_rad_s2,
        ),
        (
            &["eff_1", "eff_2", "eff_3", "eff_4", "eff_5", "eff_6"],
            &p.rotor_efficiency,
        ),
    ];
    for (names, values) in groups {
        for (n, x) in names.iter().zip(values) {
            assert_eq!(num(col(n)), *x, "column {n}");
        }
    }
    assert_eq!(col("saturated"), if p.saturated { "1" } else { "0" });
    match &p.solve {
        Some(s) => {
            assert_eq!(col("has_solve"), "1");
            assert_eq!(num(col("solver_status_code")), f64::from(s.outcome));
            assert_eq!(
                col("solver_status"),
                if s.outcome == 0 {
                    "converged"
                } else {
                    "iteration_cap"
                }
            );
            assert_eq!(num(col("iterations")), f64::from(s.iterations));
            assert_eq!(num(col("cost")), s.cost);
            assert_eq!(num(col("solve_time_s")), s.solve_time_s);
        }
        None => {
            assert_eq!(col("has_solve"), "0");
            assert_eq!(col("iterations"), "");
            assert_eq!(col("solve_time_s"), "");
        }
    }
}

fn png_ok(path: &Path) {
    let b = std::fs::read(path).unwrap();
    assert!(b.len() > 1000, "{} is {} bytes", path.display(), b.len());
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} signature",
        path.display()
    );
    assert_eq!(&b[12..16], b"IHDR");
    let w = u32::from_be_bytes(b[16..20].try_into().unwrap());
    assert_eq!(w, 1200);
    assert_eq!(&b[b.len() - 8..b.len() - 4], b"IEND");
}

#[test]
fn csv_json_and_plots_round_trip_the_records_written() {
    let d = dir("round_trip");
    let recs = records();
    let log = write_log(&d, &encode(&recs));
    let csv = d.join("periods.csv");
    let plots = d.join("plots");
    let j = json_of_run(&[
        "log",
        log.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--out",
        plots.to_str().unwrap(),
        "--json",
    ]);

    // CSV: one row per period record, every value as written.
    let periods: Vec<PeriodRecord> = recs.iter().filter_map(period_of).collect();
    let (head, rows) = parse_csv(&csv);
    assert_eq!(head.len(), 54);
    assert_eq!(rows.len(), periods.len());
    for (row, p) in rows.iter().zip(&periods) {
        check_row(&head, row, p);
    }

    // JSON: header and counts.
    assert_eq!(j["header"]["format_version"], LOG_FORMAT_VERSION);
    assert_eq!(j["header"]["config_hash"], "0123456789abcdef");
    assert_eq!(j["header"]["period_s"], 0.05);
    assert_eq!(j["header"]["horizon"], 20);
    assert_eq!(j["records"], recs.len());
    assert_eq!(j["periods"], N);
    let by_mode = &j["periods_by_mode"];
    let count = |f: fn(&PeriodRecord) -> bool| periods.iter().filter(|p| f(p)).count();
    assert_eq!(by_mode["nominal"], count(|p| p.mode == ModeCode::Nominal));
    assert_eq!(by_mode["fallback:mocap_lost"], 4);
    assert_eq!(by_mode["fallback:solver_failure"], 4);
    let solves: Vec<SolveRecord> = periods.iter().filter_map(|p| p.solve).collect();
    assert_eq!(j["solve"]["count"], solves.len());
    let mut ms: Vec<f64> = solves.iter().map(|s| s.solve_time_s * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let t = &j["solve"]["solve_time_ms"];
    assert_eq!(t["min"].as_f64().unwrap(), ms[0]);
    assert_eq!(t["max"].as_f64().unwrap(), ms[ms.len() - 1]);
    // Nearest rank: ceil(0.95 n)-th smallest.
    let rank = (0.95 * ms.len() as f64).ceil() as usize;
    assert_eq!(t["p95"].as_f64().unwrap(), ms[rank - 1]);
    let iters_max = solves.iter().map(|s| s.iterations).max().unwrap();
    assert_eq!(j["solve"]["iterations"]["max"], f64::from(iters_max));
    let caps = solves.iter().filter(|s| s.outcome == 1).count();
    assert_eq!(j["solve"]["by_status"]["iteration_cap"], caps);
    assert_eq!(j["solve"]["by_status"]["converged"], solves.len() - caps);
    let ev = j["events"].as_array().unwrap();
    assert_eq!(ev.len(), 2);
    assert_eq!(ev[0]["t_s"], 0.95);
    assert_eq!(ev[0]["text"], "disarmed -> nominal");
    assert_eq!(ev[1]["text"], "reference set to (0.000, 2.000, 0.800) m");
    assert_eq!(j["last_counters"]["control_periods"], 31);
    assert_eq!(j["last_counters"]["estimator_rejects"], 7);
    assert_eq!(j["last_counters"]["observer_rejects"], 3);
    assert_eq!(j["skipped_corrupt"], 0);
    assert_eq!(j["skipped_truncated"], 0);

    // Plots.
    let listed: Vec<&str> = j["plots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(listed.len(), 5);
    for name in [
        "position.png",
        "attitude.png",
        "commands.png",
        "observer.png",
        "solver.png",
    ] {
        let p = plots.join(name);
        assert!(listed.contains(&p.to_str().unwrap()), "{name} listed");
        png_ok(&p);
    }

    // The text summary carries the same numbers.
    let (code, text, err) = ground_text(&["log", log.to_str().unwrap()]);
    assert_eq!(code, 0, "stderr: {err}");
    assert!(text.contains(&format!(
        "format version {LOG_FORMAT_VERSION}, config hash 0123456789abcdef"
    )));
    assert!(text.contains(&format!("{} control periods", N)));
    assert!(text.contains("skipped frames: 0 corrupt, 0 truncated"));
    assert!(text.contains("disarmed -> nominal"));
}

#[test]
fn garbage_and_truncation_are_skipped_and_reported() {
    let d = dir("damaged");
    let recs = records();
    let mut bytes = encode(&recs);
    let ends = frame_ends(&bytes);
    // ends[0] closes the header, ends[i] closes recs[i - 1]. Garbage (no zero bytes) spliced
    // into the middle of recs[10] (a period) spoils that one record.
    let (a, b) = (ends[10], ends[11]);
    let mid = (a + b) / 2;
    let garbage: Vec<u8> = (0..37u8)
        .map(|i| i.wrapping_mul(73).wrapping_add(5) | 1)
        .collect();
    bytes.splice(mid..mid, garbage.iter().copied());
    // A whole garbage frame between two records: one more corrupt frame.
    let ends = frame_ends(&bytes);
    let at = ends[20] + 1;
    bytes.splice(at..at, b"\x07not a record\x00".iter().copied());
    // Cut off in the middle of the last record.
    let n = bytes.len();
    bytes.truncate(n - 40);
    let log = write_log(&d, &bytes);
    let csv = d.join("periods.csv");
    let j = json_of_run(&[
        "log",
        log.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(j["skipped_corrupt"], 2);
    assert_eq!(j["skipped_truncated"], 1);
    // Lost: recs[10] (spliced into) and the last record (cut off), both periods.
    let lost = [10usize, recs.len() - 1];
    let kept: Vec<PeriodRecord> = recs
        .iter()
        .enumerate()
        .filter(|(i, _)| !lost.contains(i))
        .filter_map(|(_, r)| period_of(r))
        .collect();
    assert!(lost.iter().all(|&i| matches!(recs[i], Record::Period(_))));
    assert_eq!(j["periods"], N - 2);
    assert_eq!(j["records"], recs.len() - 2);
    let (head, rows) = parse_csv(&csv);
    assert_eq!(rows.len(), kept.len());
    for (row, p) in rows.iter().zip(&kept) {
        check_row(&head, row, p);
    }
    let (code, text, _) = ground_text(&["log", log.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(
        text.contains("skipped frames: 2 corrupt, 1 truncated"),
        "{text}"
    );
}

#[test]
fn missing_and_foreign_files_exit_2_naming_the_file() {
    let d = dir("bad");
    let missing = d.join("nope.log");
    let (code, out, err) = ground_text(&["log", missing.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(out.is_empty());
    assert!(err.contains("nope.log"), "{err}");
    let foreign = d.join("foreign.log");
    std::fs::write(&foreign, b"time,x,y\n0,1,2\n").unwrap();
    let (code, _, err) = ground_text(&["log", foreign.to_str().unwrap(), "--json"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("foreign.log") && err.contains("not a fahex flight log"),
        "{err}"
    );
    // A header only: a valid, empty log; plotting it is refused.
    let empty = write_log(&d, &encode(&[]));
    let (code, out, err) = ground_text(&["log", empty.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j["periods"], 0);
    assert!(j["solve"].is_null());
    let (code, _, err) = ground_text(&[
        "log",
        empty.to_str().unwrap(),
        "--out",
        d.join("p").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("no control periods"), "{err}");
}
