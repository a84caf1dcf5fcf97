//! `ground log FILE`: a firmware flight log (`fahex-firmware --log`) as a summary, a CSV of the
//! control periods, and PNG plots.
//!
//! The log is read with [`fahex_firmware::flightlog::LogReader`]; frames that do not decode
//! (corrupt, or a final frame cut off mid-write) are skipped and always reported. The summary
//! gives the header (format version, configuration hash, control period, horizon), the control
//! periods by flight mode, the solve time (min / median / p95 / max) and iterations of the
//! periods that ran the NMPC, every event with its time, and the last counters record.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use fahex_firmware::flightlog::{
    CauseCode, CountersRecord, EventKind, EventRecord, LogHeader, LogReader, ModeCode,
    PeriodRecord, Record,
};
use serde::Serialize;

/// Order statistics of the solve times and iterations: the log reader's own.
pub use fahex_firmware::flightlog::Stats;

use crate::plot::{Figure, LineChart, Panel, PlotError, Rgb, Series, PALETTE};
use crate::CliError;

/// Arguments of `ground log`.
#[derive(Debug, Clone, clap::Args)]
pub struct LogArgs {
    /// The flight log (written by `fahex-firmware --log`).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Write one CSV row per control period to this file.
    #[arg(long, value_name = "OUT.csv")]
    pub csv: Option<PathBuf>,
    /// Write PNG plots (position, attitude, commands, solver) into this directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// A flight log read into memory.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightLog {
    pub header: LogHeader,
    pub periods: Vec<PeriodRecord>,
    pub events: Vec<EventRecord>,
    pub counters: Vec<CountersRecord>,
    /// Complete frames that did not decode (skipped).
    pub corrupt: u64,
    /// A final frame cut off mid-write (skipped): 0 or 1.
    pub truncated: u64,
}

/// Reads a whole log. A missing file, a file that is not a fahex log or a format version this
/// reader does not know is an input error (exit status 2) naming the file.
pub fn read_log(path: &Path) -> Result<FlightLog, CliError> {
    let bad = |e: &dyn std::fmt::Display| CliError::Invalid(format!("{}: {e}", path.display()));
    let f = std::fs::File::open(path).map_err(|e| bad(&e))?;
    let mut rd = LogReader::new(f).map_err(|e| bad(&e))?;
    let header = *rd.header();
    let mut log = FlightLog {
        header,
        periods: Vec::new(),
        events: Vec::new(),
        counters: Vec::new(),
        corrupt: 0,
        truncated: 0,
    };
    while let Some(r) = rd.next_record().map_err(|e| bad(&e))? {
        match r {
            Record::Period(p) => log.periods.push(p),
            Record::Event(e) => log.events.push(e),
            Record::Counters(c) => log.counters.push(c),
        }
    }
    log.corrupt = rd.corrupt;
    log.truncated = rd.truncated;
    Ok(log)
}

/// The header as summarised.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeaderSummary {
    pub format_version: u16,
    /// FNV-1a hash of the configuration file, 16 hex digits.
    pub config_hash: String,
    pub period_s: f64,
    pub rate_hz: f64,
    pub horizon: u32,
    /// Seconds since the Unix epoch when the log was opened (0 when unknown).
    pub unix_time_s: f64,
}

/// The solves of the periods that carry one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolveSummary {
    pub count: u64,
    /// Solve time, ms.
    pub solve_time_ms: Stats,
    pub iterations: Stats,
    /// Solves by status (`converged`, `iteration_cap`, `deadline`, `failed`).
    pub by_status: BTreeMap<String, u64>,
}

/// One event, with its time and a readable description.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EventLine {
    pub t_s: f64,
    pub text: String,
    pub kind: EventKind,
}

/// Everything `ground log` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogSummary {
    pub file: String,
    pub header: HeaderSummary,
    /// Records read (periods + events + counters).
    pub records: u64,
    /// Control-period records.
    pub periods: u64,
    /// Control periods by flight mode (`nominal`, `fallback:mocap_lost`, ...).
    pub periods_by_mode: BTreeMap<String, u64>,
    /// Time of the first and last control period, s (firmware clock).
    pub first_period_s: Option<f64>,
    pub last_period_s: Option<f64>,
    pub solve: Option<SolveSummary>,
    pub events: Vec<EventLine>,
    /// The last periodic counters record.
    pub last_counters: Option<CountersRecord>,
    pub counters_records: u64,
    /// Frames skipped because they did not decode.
    pub skipped_corrupt: u64,
    /// A final frame skipped because the log was cut off mid-write (0 or 1).
    pub skipped_truncated: u64,
}

fn cause_name(c: CauseCode) -> &'static str {
    match c {
        CauseCode::MocapLost => "mocap_lost",
        CauseCode::InvalidInput => "invalid_input",
        CauseCode::SolverFailure => "solver_failure",
        CauseCode::LowLevelLost => "low_level_lost",
        CauseCode::FallbackExpired => "fallback_expired",
        CauseCode::Commanded => "commanded",
        CauseCode::Flip => "flip",
        CauseCode::DisturbanceLimit => "disturbance_limit",
    }
}

/// `disarmed`, `nominal` or `fallback:CAUSE`.
pub fn mode_name(m: ModeCode) -> String {
    match m {
        ModeCode::Disarmed => "disarmed".into(),
        ModeCode::Nominal => "nominal".into(),
        ModeCode::Fallback(c) => format!("fallback:{}", cause_name(c)),
    }
}

/// `converged`, `iteration_cap`, `deadline`, `failed` (or the code).
pub fn status_name(code: u8) -> String {
    match code {
        0 => "converged".into(),
        1 => "iteration_cap".into(),
        2 => "deadline".into(),
        255 => "failed".into(),
        c => format!("code_{c}"),
    }
}

fn cause_text(c: Option<CauseCode>) -> String {
    c.map_or(String::new(), |c| format!(" ({})", cause_name(c)))
}

/// A one-line description of an event.
pub fn event_text(k: &EventKind) -> String {
    match *k {
        EventKind::ModeChange { from, to, cause } => {
            format!(
                "{} -> {}{}",
                mode_name(from),
                mode_name(to),
                cause_text(cause)
            )
        }
        EventKind::ArmRefused { cause } => format!("arm refused{}", cause_text(cause)),
        EventKind::ReferenceSet { position_m: p } => {
            format!("reference set to ({:.3}, {:.3}, {:.3}) m", p[0], p[1], p[2])
        }
        EventKind::ReferenceRejected => "reference rejected".into(),
        EventKind::LowLevelNotArmed => "low-level did not arm".into(),
        EventKind::LowLevelDisarmed => "low-level disarmed itself".into(),
        EventKind::FallbackUnavailable => "fallback unavailable".into(),
        EventKind::Px4Offboard => "PX4 armed in OFFBOARD".into(),
        EventKind::Px4LeftOffboard { main_mode } => {
            format!("PX4 left OFFBOARD for main mode {main_mode}")
        }
        EventKind::Px4Refused { arm, result } => format!(
            "PX4 refused {} (MAV_RESULT {result})",
            if arm { "to arm" } else { "OFFBOARD" }
        ),
        EventKind::SecurityRejects { total } => format!("{total} frames rejected for security"),
        EventKind::ObserverFault {
            disturbance_m_s2: d,
        } => format!(
            "force estimate beyond limit: ({:.2}, {:.2}, {:.2}) m/s²",
            d[0], d[1], d[2]
        ),
        EventKind::RotorFault {
            rotor,
            esc: Some(fault),
            ..
        } => format!("rotor {rotor} failed: {fault}"),
        EventKind::RotorFault {
            rotor,
            efficiency,
            failed,
            esc: None,
        } => format!(
            "rotor {rotor} {}: {:.0} % thrust",
            if failed { "failed" } else { "degraded" },
            efficiency * 100.0
        ),
        EventKind::TrajectoryStarted {
            waypoints,
            duration_s,
        } => format!("trajectory started: {waypoints} waypoints, {duration_s:.2} s"),
        EventKind::TrajectoryDone => "trajectory done".into(),
        EventKind::TrajectoryStopped { reason } => {
            format!("trajectory stopped by {}", reason.text())
        }
        EventKind::ReferenceStreamStopped => "reference stream stopped: holding".into(),
    }
}

/// Summarises a log read by [`read_log`].
pub fn summarize(file: &Path, log: &FlightLog) -> LogSummary {
    let h = &log.header;
    let mut periods_by_mode = BTreeMap::new();
    for p in &log.periods {
        *periods_by_mode.entry(mode_name(p.mode)).or_insert(0) += 1;
    }
    let solves: Vec<_> = log.periods.iter().filter_map(|p| p.solve).collect();
    let solve = Stats::of(solves.iter().map(|s| s.solve_time_s * 1e3)).map(|t| {
        let mut by_status = BTreeMap::new();
        for s in &solves {
            *by_status.entry(status_name(s.outcome)).or_insert(0) += 1;
        }
        SolveSummary {
            count: solves.len() as u64,
            solve_time_ms: t,
            iterations: Stats::of(solves.iter().map(|s| f64::from(s.iterations))).unwrap_or(t),
            by_status,
        }
    });
    LogSummary {
        file: file.display().to_string(),
        header: HeaderSummary {
            format_version: h.version,
            config_hash: format!("{:016x}", h.config_hash),
            period_s: h.period_s,
            rate_hz: h.rate_hz,
            horizon: h.horizon,
            unix_time_s: h.unix_time_s,
        },
        records: (log.periods.len() + log.events.len() + log.counters.len()) as u64,
        periods: log.periods.len() as u64,
        periods_by_mode,
        first_period_s: log.periods.first().map(|p| p.t_s),
        last_period_s: log.periods.last().map(|p| p.t_s),
        solve,
        events: log
            .events
            .iter()
            .map(|e| EventLine {
                t_s: e.t_s,
                text: event_text(&e.kind),
                kind: e.kind,
            })
            .collect(),
        last_counters: log.counters.last().copied(),
        counters_records: log.counters.len() as u64,
        skipped_corrupt: log.corrupt,
        skipped_truncated: log.truncated,
    }
}

fn write_text(s: &LogSummary, out: &mut dyn Write) -> std::io::Result<()> {
    let h = &s.header;
    writeln!(out, "flight log {}", s.file)?;
    writeln!(
        out,
        "  format version {}, config hash {}, period {} s, estimator {} Hz, horizon N = {}",
        h.format_version, h.config_hash, h.period_s, h.rate_hz, h.horizon
    )?;
    match (s.first_period_s, s.last_period_s) {
        (Some(a), Some(b)) => writeln!(
            out,
            "  {} records: {} control periods from t = {a:.3} s to {b:.3} s, {} events, {} \
             counters records",
            s.records,
            s.periods,
            s.events.len(),
            s.counters_records
        )?,
        _ => writeln!(
            out,
            "  {} records: no control periods, {} events, {} counters records",
            s.records,
            s.events.len(),
            s.counters_records
        )?,
    }
    writeln!(out, "control periods by mode:")?;
    for (m, n) in &s.periods_by_mode {
        writeln!(out, "  {m:<28} {n}")?;
    }
    match &s.solve {
        Some(v) => {
            let (t, i) = (&v.solve_time_ms, &v.iterations);
            writeln!(out, "NMPC solves: {}", v.count)?;
            writeln!(
                out,
                "  solve time ms  min {:.4}  median {:.4}  p95 {:.4}  max {:.4}",
                t.min, t.median, t.p95, t.max
            )?;
            writeln!(
                out,
                "  iterations     min {}  median {}  p95 {}  max {}  mean {:.2}",
                i.min, i.median, i.p95, i.max, i.mean
            )?;
            let st: Vec<String> = v
                .by_status
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            writeln!(out, "  status         {}", st.join(", "))?;
        }
        None => writeln!(out, "NMPC solves: none")?,
    }
    writeln!(out, "events: {}", s.events.len())?;
    for e in &s.events {
        writeln!(out, "  t = {:>9.3} s  {}", e.t_s, e.text)?;
    }
    match &s.last_counters {
        Some(c) => {
            writeln!(out, "last counters (t = {:.3} s):", c.t_s)?;
            writeln!(
                out,
                "  control periods {}, solver failures {}, deadline stops {}, iteration-cap \
                 stops {}, saturations {}, blocked non-finite {}",
                c.control_periods,
                c.solver_failures,
                c.deadline_stops,
                c.iteration_cap_stops,
                c.saturations,
                c.blocked_non_finite
            )?;
            writeln!(
                out,
                "  deadline overruns {}, fallbacks {}, failsafe disarms {}, refused arms {}, \
                 estimator rejects {}, observer rejects {}",
                c.deadline_overruns,
                c.fallbacks,
                c.failsafe_disarms,
                c.refused_arms,
                c.estimator_rejects,
                c.observer_rejects
            )?;
            for (name, l) in [
                ("autopilot", &c.autopilot),
                ("mocap", &c.mocap),
                ("gcs", &c.gcs),
            ] {
                writeln!(
                    out,
                    "  {name:<9} accepted {}, security rejects {}, malformed {}, tx dropped {}",
                    l.accepted,
                    l.security_rejects(),
                    l.malformed(),
                    l.tx_dropped
                )?;
            }
        }
        None => writeln!(out, "last counters: none")?,
    }
    writeln!(
        out,
        "skipped frames: {} corrupt, {} truncated",
        s.skipped_corrupt, s.skipped_truncated
    )
}

/// The CSV columns, in order.
pub const CSV_COLUMNS: [&str; 54] = [
    "t_s",
    "mode",
    "px_m",
    "py_m",
    "pz_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "vx_m_s",
    "vy_m_s",
    "vz_m_s",
    "wx_rad_s",
    "wy_rad_s",
    "wz_rad_s",
    "mocap_age_s",
    "ref_px_m",
    "ref_py_m",
    "ref_pz_m",
    "ref_qw",
    "ref_qx",
    "ref_qy",
    "ref_qz",
    "u_tr_x_m_s2",
    "u_tr_y_m_s2",
    "u_tr_z_m_s2",
    "u_rot_x_rad_s2",
    "u_rot_y_rad_s2",
    "u_rot_z_rad_s2",
    "rate_cmd_x_rad_s",
    "rate_cmd_y_rad_s",
    "rate_cmd_z_rad_s",
    "force_cmd_x_n",
    "force_cmd_y_n",
    "force_cmd_z_n",
    "saturated",
    "solver_status",
    "solver_status_code",
    "iterations",
    "cost",
    "solve_time_s",
    "has_solve",
    "ext_accel_x_m_s2",
    "ext_accel_y_m_s2",
    "ext_accel_z_m_s2",
    "ext_ang_accel_x_rad_s2",
    "ext_ang_accel_y_rad_s2",
    "ext_ang_accel_z_rad_s2",
    "eff_1",
    "eff_2",
    "eff_3",
    "eff_4",
    "eff_5",
    "eff_6",
];

/// Writes one row per control period (frames as logged: world z up, body x forward, z up; numbers in
/// Rust's shortest round-trip form, so a row parses back to the logged values). Periods
/// without a solve leave the solver columns empty.
pub fn write_csv(periods: &[PeriodRecord], out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(out, "{}", CSV_COLUMNS.join(","))?;
    for p in periods {
        let mut row: Vec<String> = vec![p.t_s.to_string(), mode_name(p.mode)];
        let nums = p
            .position_m
            .iter()
            .chain(&p.attitude)
            .chain(&p.twist)
            .chain([&p.mocap_age_s])
            .chain(&p.ref_position_m)
            .chain(&p.ref_attitude)
            .chain(&p.accel)
            .chain(&p.rate_cmd)
            .chain(&p.force_cmd_n);
        row.extend(nums.map(|x| x.to_string()));
        row.push(u8::from(p.saturated).to_string());
        match &p.solve {
            Some(s) => row.extend([
                status_name(s.outcome),
                s.outcome.to_string(),
                s.iterations.to_string(),
                s.cost.to_string(),
                s.solve_time_s.to_string(),
                "1".into(),
            ]),
            None => row.extend(["", "", "", "", "", "0"].map(String::from)),
        }
        row.extend(
            p.disturbance_m_s2
                .iter()
                .chain(&p.angular_disturbance_rad_s2)
                .chain(&p.rotor_efficiency)
                .map(|x| x.to_string()),
        );
        writeln!(out, "{}", row.join(","))?;
    }
    Ok(())
}

/// Roll, pitch, yaw (ZYX Euler angles, rad) of a unit quaternion `(w, x, y, z)`.
pub fn roll_pitch_yaw(q: &[f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = *q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

const GREY: Rgb = Rgb(120, 120, 120);

/// Three components of a period record (a position, angles, a command).
type Component3<'a> = &'a dyn Fn(&PeriodRecord) -> [f64; 3];

fn chart3(
    title: &str,
    y_label: &str,
    t: &[f64],
    names: [&str; 3],
    value: impl Fn(&PeriodRecord) -> [f64; 3],
    reference: Option<Component3>,
    periods: &[PeriodRecord],
) -> Vec<Panel> {
    (0..3)
        .map(|i| {
            let y: Vec<f64> = periods.iter().map(|p| value(p)[i]).collect();
            let mut c = LineChart::new(format!("{title}: {}", names[i]))
                .x_label("t [s]")
                .y_label(y_label);
            // The reference first, so that an estimate on top of it stays visible.
            if let Some(r) = reference {
                let yr: Vec<f64> = periods.iter().map(|p| r(p)[i]).collect();
                c = c.series(Series::from_xy("reference", t, &yr).color(GREY));
            }
            Panel::Lines(c.series(Series::from_xy(names[i], t, &y).color(PALETTE[i])))
        })
        .collect()
}

fn figure(title: &str, cols: usize, height: u32, panels: Vec<Panel>) -> Figure {
    panels
        .into_iter()
        .fold(Figure::new(1200, height).title(title).cols(cols), |f, p| {
            f.panel(p)
        })
}

/// Writes `position.png`, `attitude.png`, `commands.png`, `observer.png` and `solver.png` into `dir`
/// (created if needed); returns the paths. A log without control periods is an error.
pub fn write_plots(log: &FlightLog, dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let ps = &log.periods;
    if ps.is_empty() {
        return Err(CliError::Invalid(
            "the log has no control periods to plot".into(),
        ));
    }
    std::fs::create_dir_all(dir)?;
    let t: Vec<f64> = ps.iter().map(|p| p.t_s).collect();
    let mut figs = Vec::new();
    figs.push((
        "position.png",
        figure(
            "estimated position and reference (world, z up)",
            1,
            900,
            chart3(
                "position",
                "m",
                &t,
                ["x", "y", "z"],
                |p| p.position_m,
                Some(&|p: &PeriodRecord| p.ref_position_m),
                ps,
            ),
        ),
    ));
    figs.push((
        "attitude.png",
        figure(
            "estimated attitude and reference (roll, pitch, yaw)",
            1,
            900,
            chart3(
                "attitude",
                "rad",
                &t,
                ["roll", "pitch", "yaw"],
                |p| roll_pitch_yaw(&p.attitude),
                Some(&|p: &PeriodRecord| roll_pitch_yaw(&p.ref_attitude)),
                ps,
            ),
        ),
    ));
    let mut cmd = chart3(
        "u_tr",
        "m/s²",
        &t,
        ["x", "y", "z"],
        |p| [p.accel[0], p.accel[1], p.accel[2]],
        None,
        ps,
    );
    cmd.extend(chart3(
        "u_rot",
        "rad/s²",
        &t,
        ["x", "y", "z"],
        |p| [p.accel[3], p.accel[4], p.accel[5]],
        None,
        ps,
    ));
    cmd.extend(chart3(
        "body rate setpoint",
        "rad/s",
        &t,
        ["x", "y", "z"],
        |p| p.rate_cmd,
        None,
        ps,
    ));
    cmd.extend(chart3(
        "body force setpoint",
        "N",
        &t,
        ["x", "y", "z"],
        |p| p.force_cmd_n,
        None,
        ps,
    ));
    // Columns: x, y, z; rows: u_tr, u_rot, rate, force.
    figs.push((
        "commands.png",
        figure("commanded acceleration and setpoints (body)", 3, 1200, cmd),
    ));
    figs.push((
        "observer.png",
        figure(
            "estimated disturbances: acceleration (world, z up) and angular acceleration (body)",
            3,
            800,
            chart3(
                "external accel",
                "m/s²",
                &t,
                ["x", "y", "z"],
                |p| p.disturbance_m_s2,
                None,
                ps,
            )
            .into_iter()
            .chain(chart3(
                "unabsorbed angular accel",
                "rad/s²",
                &t,
                ["x", "y", "z"],
                |p| p.angular_disturbance_rad_s2,
                None,
                ps,
            ))
            .collect(),
        ),
    ));
    let solved: Vec<&PeriodRecord> = ps.iter().filter(|p| p.solve.is_some()).collect();
    let ts: Vec<f64> = solved.iter().map(|p| p.t_s).collect();
    let ms: Vec<f64> = solved
        .iter()
        .filter_map(|p| p.solve.map(|s| s.solve_time_s * 1e3))
        .collect();
    let its: Vec<f64> = solved
        .iter()
        .filter_map(|p| p.solve.map(|s| f64::from(s.iterations)))
        .collect();
    let (ts, ms, its) = if ts.is_empty() {
        (vec![t[0]], vec![0.0], vec![0.0])
    } else {
        (ts, ms, its)
    };
    figs.push((
        "solver.png",
        figure(
            "NMPC effort per control period",
            1,
            700,
            vec![
                Panel::Lines(
                    LineChart::new("solve time")
                        .x_label("t [s]")
                        .y_label("ms")
                        .series(Series::from_xy("solve", &ts, &ms).color(PALETTE[0])),
                ),
                Panel::Lines(
                    LineChart::new("iterations")
                        .x_label("t [s]")
                        .y_label("iterations")
                        .series(Series::from_xy("iterations", &ts, &its).color(PALETTE[1])),
                ),
            ],
        ),
    ));
    let mut paths = Vec::new();
    for (name, f) in figs {
        let path = dir.join(name);
        f.save_png(&path).map_err(|e| match e {
            PlotError::Invalid(m) => CliError::Invalid(m),
            e => CliError::Io(std::io::Error::other(e.to_string())),
        })?;
        paths.push(path);
    }
    Ok(paths)
}

/// Runs `ground log`.
pub fn run(args: &LogArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let log = read_log(&args.file)?;
    let summary = summarize(&args.file, &log);
    if let Some(p) = &args.csv {
        let f = std::fs::File::create(p).map_err(|e| {
            CliError::Io(std::io::Error::new(
                e.kind(),
                format!("cannot create {}: {e}", p.display()),
            ))
        })?;
        let mut w = std::io::BufWriter::new(f);
        write_csv(&log.periods, &mut w)?;
        w.flush()?;
    }
    let plots = match &args.out {
        Some(d) => write_plots(&log, d)?,
        None => Vec::new(),
    };
    if args.json {
        let mut v = serde_json::to_value(&summary).map_err(std::io::Error::other)?;
        v["csv"] = args
            .csv
            .as_ref()
            .map_or(serde_json::Value::Null, |p| p.display().to_string().into());
        v["plots"] = plots
            .iter()
            .map(|p| serde_json::Value::from(p.display().to_string()))
            .collect();
        writeln!(out, "{v}")?;
    } else {
        write_text(&summary, out)?;
        if let Some(p) = &args.csv {
            writeln!(out, "wrote {} ({} rows)", p.display(), log.periods.len())?;
        }
        for p in &plots {
            writeln!(out, "wrote {}", p.display())?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roll_pitch_yaw_of_elementary_rotations() {
        for a in [-1.2, -0.3, 0.4, 1.1] {
            let (c, s) = ((a / 2.0f64).cos(), (a / 2.0f64).sin());
            let r = roll_pitch_yaw(&[c, s, 0.0, 0.0]);
            assert!((r[0] - a).abs() < 1e-12 && r[1].abs() < 1e-12 && r[2].abs() < 1e-12);
            let r = roll_pitch_yaw(&[c, 0.0, s, 0.0]);
            assert!((r[1] - a).abs() < 1e-12 && r[0].abs() < 1e-12 && r[2].abs() < 1e-12);
            let r = roll_pitch_yaw(&[c, 0.0, 0.0, s]);
            assert!((r[2] - a).abs() < 1e-12 && r[0].abs() < 1e-12 && r[1].abs() < 1e-12);
        }
    }

    /// A rotor's state reads as the firmware's STATUSTEXT read: the ESC's words when its
    /// telemetry found the rotor, the estimated thrust when the dynamics did.
    #[test]
    fn rotor_events_read_as_their_reports() {
        use fahex_core::failure::EscFault;
        let text = |efficiency, failed, esc| {
            event_text(&EventKind::RotorFault {
                rotor: 2,
                efficiency,
                failed,
                esc,
            })
        };
        assert_eq!(text(0.5, false, None), "rotor 2 degraded: 50 % thrust");
        assert_eq!(text(0.08, true, None), "rotor 2 failed: 8 % thrust");
        let stopped = EscFault::Stopped { percent_speed: 3 };
        assert_eq!(
            text(stopped.efficiency(), true, Some(stopped)),
            "rotor 2 failed: ESC reports 3 % of its speed"
        );
        assert_eq!(
            text(0.0, true, Some(EscFault::Offline)),
            "rotor 2 failed: its ESC is offline"
        );
        assert_eq!(
            text(0.0, true, Some(EscFault::Flags(0x20))),
            "rotor 2 failed: ESC failure flags 0x20"
        );
    }
}
