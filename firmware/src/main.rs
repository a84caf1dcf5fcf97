//! `fahex-firmware`: the companion-computer program. Parses the command line, loads and checks
//! the configuration (errors name the file and field and exit with status 2 before any link is
//! opened or anything armed), then runs the real-time shell until `--duration-s` or a SIGTERM,
//! SIGINT or SIGHUP (a clean stop: disarm, flushed log, exit status 0).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::Parser;
use fahex_firmware::config::{fnv1a64, read_signing_key, FirmwareConfig, LowLevelProtocol};
use fahex_firmware::nmpc::build_controller;
use fahex_firmware::params::{ParamStore, PARAMS};
use fahex_firmware::shell::{run, RunOptions};

/// Flies a fully actuated hexarotor: mocap + gyro estimator at 100 Hz, Cayley NMPC at 20 Hz,
/// MAVLink to the low-level controller and the ground stations.
#[derive(Debug, Parser)]
#[command(name = "fahex-firmware", version)]
struct Cli {
    /// Configuration file (TOML); without it the seed experiment's defaults are used.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Low-level controller endpoint, e.g. serial:/dev/ttyACM0:921600 or udpout:HOST:PORT.
    #[arg(long, value_name = "ENDPOINT")]
    autopilot: Option<String>,
    /// The low-level controller's protocol, overriding `mavlink.low_level_protocol`: `fahex`
    /// (body rates and force) or `px4` (an upstream PX4 in OFFBOARD mode, docs/px4.md).
    #[arg(long, value_name = "PROTOCOL", value_parser = ["fahex", "px4"])]
    low_level_protocol: Option<String>,
    /// Motion-capture endpoint, e.g. udpin:0.0.0.0:14551.
    #[arg(long, value_name = "ENDPOINT")]
    mocap: Option<String>,
    /// Ground-station endpoint (repeatable): telemetry to all, commands from authorised ids.
    #[arg(long, value_name = "ENDPOINT")]
    gcs: Vec<String>,
    /// Flight log file (postcard records; `ground log` converts it).
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
    /// Keep ground stations' parameter sets in this file across restarts (TOML, `NAME = value`;
    /// read at start on top of the configuration, rewritten after each accepted set).
    #[arg(long, value_name = "FILE")]
    param_file: Option<PathBuf>,
    /// List the ground-station parameters (name, field, unit, when settable, default) and
    /// exit.
    #[arg(long)]
    list_params: bool,
    /// With --list-params: one JSON array instead of the table.
    #[arg(long)]
    json: bool,
    /// Stop after this many seconds (for tests and bench runs).
    #[arg(long, value_name = "SECONDS")]
    duration_s: Option<f64>,
    /// Check the configuration and exit.
    #[arg(long)]
    check_config: bool,
    /// Print the full default configuration and exit.
    #[arg(long)]
    print_default_config: bool,
    /// Print the configuration's declaration as a JSON Schema (draft 2020-12: each key's
    /// type, default, range, unit and description) and exit.
    #[arg(long)]
    print_config_schema: bool,
    /// Print the configuration reference (Markdown, docs/configuration.md) and exit.
    #[arg(long)]
    print_config_reference: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let printed = if cli.print_default_config {
        Some(toml::to_string_pretty(&FirmwareConfig::default()).map_err(|e| e.to_string()))
    } else if cli.print_config_schema {
        Some(
            serde_json::to_string_pretty(fahex_firmware::config::schema())
                .map(|s| s + "\n")
                .map_err(|e| e.to_string()),
        )
    } else if cli.print_config_reference {
        Some(Ok(fahex_firmware::config::reference::markdown()))
    } else {
        None
    };
    match printed {
        Some(Ok(text)) => {
            print!("{text}");
            return ExitCode::SUCCESS;
        }
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
        None => {}
    }
    if cli.list_params {
        list_params(cli.json);
        return ExitCode::SUCCESS;
    }
    let (mut cfg, hash) = match &cli.config {
        Some(p) => match FirmwareConfig::load(p) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        },
        None => (FirmwareConfig::default(), fnv1a64(b"")),
    };
    if let Some(a) = cli.autopilot {
        cfg.links.autopilot = a;
    }
    match cli.low_level_protocol.as_deref() {
        Some("px4") => cfg.mavlink.low_level_protocol = LowLevelProtocol::Px4,
        Some(_) => cfg.mavlink.low_level_protocol = LowLevelProtocol::Fahex,
        None => {}
    }
    if let Some(m) = cli.mocap {
        cfg.links.mocap = m;
    }
    if !cli.gcs.is_empty() {
        cfg.links.gcs = cli.gcs;
    }
    if cli.log.is_some() {
        cfg.links.log = cli.log;
    }
    if cli.param_file.is_some() {
        cfg.links.param_file = cli.param_file;
    }
    let params = match &cfg.links.param_file {
        Some(p) => match ParamStore::open(p).and_then(|s| s.apply(&mut cfg).map(|()| s)) {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        },
        None => None,
    };
    if let Err(e) = cfg.validate() {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let planned = match fahex_firmware::reference::plan(&cfg) {
        Ok(p) => p,
        Err(mut e) => {
            e.file = e.file.or_else(|| cli.config.clone());
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(d) = cli.duration_s {
        if !(d > 0.0 && d.is_finite()) {
            eprintln!("error: --duration-s must be positive");
            return ExitCode::from(2);
        }
    }
    if let Some(p) = &cfg.security.signing_key_file {
        if let Err(mut e) = read_signing_key(p) {
            e.file = cli.config.clone();
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    }
    let controller = match build_controller(&cfg) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if cli.check_config {
        println!("configuration ok");
        if let Some(p) = &planned {
            let (t, e) = (&p.trajectory, &p.thrusts);
            println!(
                "trajectory: {} waypoints from {:.2} s to {:.2} s after arming (time stretched \
                 x{:.3}); rotor thrust {:.3} N (rotor {}, t = {:.2} s) to {:.3} N (rotor {}, \
                 t = {:.2} s)",
                t.len(),
                t.start_s(),
                t.end_s(),
                p.stretch,
                e.min_n,
                e.min_rotor,
                e.min_t_s,
                e.max_n,
                e.max_rotor,
                e.max_t_s
            );
        }
        if cfg.mavlink.low_level_protocol == LowLevelProtocol::Px4 {
            let scale = fahex_firmware::mav::codec::Codec::from_config(&cfg).px4_thrust_scale_n;
            println!(
                "PX4 protocol: thrust_body 1 = {:.3} / {:.3} / {:.3} N on body x / y / z ({})",
                scale[0],
                scale[1],
                scale[2],
                if cfg.px4.thrust_scale_n > 0.0 {
                    "px4.thrust_scale_n"
                } else {
                    "PX4's allocation for the structure"
                }
            );
        }
        return ExitCode::SUCCESS;
    }
    let opts = RunOptions {
        autopilot: cfg.links.autopilot.clone(),
        mocap: cfg.links.mocap.clone(),
        gcs: cfg.links.gcs.clone(),
        log: cfg.links.log.clone(),
        duration_s: cli.duration_s,
        config_hash: hash,
        params,
    };
    // SIGTERM, SIGINT and SIGHUP end the run cleanly: the loop sees the flag within one step,
    // disarms by the normal path, flushes the log and returns.
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("error: cannot install the SIGTERM/SIGINT handler: {e}");
        return ExitCode::FAILURE;
    }
    match run(&cfg, controller, &opts, stop) {
        Ok(r) => {
            let t = &r.timing;
            let (min, med, max) = t.summary().unwrap_or((0.0, 0.0, 0.0));
            eprintln!(
                "fahex-firmware: {} steps, {} control periods, control-step time min/median/max \
                 {:.3}/{:.3}/{:.3} ms, worst step {:.3} ms, {} overruns, {} solver failures, \
                 {} fallbacks, rejected frames: autopilot {}, mocap {}, gcs {}",
                t.steps,
                r.counters.control_periods,
                min * 1e3,
                med * 1e3,
                max * 1e3,
                t.max_step_s * 1e3,
                t.overruns,
                r.counters.solver_failures,
                r.failsafe.fallbacks,
                r.status.autopilot.security_rejects() + r.status.autopilot.malformed(),
                r.status.mocap.security_rejects() + r.status.mocap.malformed(),
                r.status.gcs.security_rejects() + r.status.gcs.malformed(),
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `--list-params`: every ground-station parameter with its default (a closed pipe, as with
/// `| head`, ends the listing quietly).
fn list_params(json: bool) {
    use std::fmt::Write as _;
    use std::io::Write as _;
    let cfg = FirmwareConfig::default();
    let when = |d: bool| if d { "disarmed" } else { "flight" };
    let mut out = String::new();
    if json {
        let rows: Vec<_> = PARAMS
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let v = (p.get)(&cfg);
                // JSON has no infinity: an unbounded default is the string "inf".
                let default = if v.is_finite() {
                    serde_json::json!(v)
                } else {
                    serde_json::json!(v.to_string())
                };
                serde_json::json!({
                    "index": i,
                    "name": p.name,
                    "field": p.field,
                    "unit": p.unit(),
                    "settable": when(p.disarmed_only),
                    "default": default,
                })
            })
            .collect();
        let _ = writeln!(out, "{}", serde_json::Value::Array(rows));
    } else {
        let _ = writeln!(
            out,
            "{:<16} {:<40} {:<7} {:<9} default",
            "name", "field", "unit", "settable"
        );
        for p in PARAMS.iter() {
            let _ = writeln!(
                out,
                "{:<16} {:<40} {:<7} {:<9} {}",
                p.name,
                p.field,
                p.unit(),
                when(p.disarmed_only),
                (p.get)(&cfg)
            );
        }
    }
    let _ = std::io::stdout().write_all(out.as_bytes());
}
