//! `sil-flight`: the seed experiment (or a scenario file) as a software-in-the-loop flight of
//! the real `fahex-firmware` against the real `sim-harness`, as two processes linked by a
//! pseudo-terminal serial pair (low-level link) and UDP on 127.0.0.1 (mocap, ground station).
//! Flies in real time, stops both cleanly, prints the metrics table and where the plots and
//! logs are.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use fahex_e2e::bins::{build_siblings_under_cargo, Binaries};
use fahex_e2e::flight::{Flight, FlightSpec};
use fahex_e2e::report;

/// Flies a SIL flight with the real firmware and harness binaries and reports its metrics.
#[derive(Debug, Parser)]
#[command(name = "sil-flight", version)]
struct Cli {
    /// Harness scenario (TOML); omitted: the seed experiment (hover at (0, 0, 0.8) m, y
    /// reference −1 m at 15 s and +1 m at 25 s, 40 s).
    scenario: Option<PathBuf>,
    /// Flight duration, s (overrides the scenario's).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Output folder for plots and logs (default: out/sil-<UTC timestamp>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Firmware configuration file (default: the firmware's built-in seed configuration).
    #[arg(long, value_name = "FILE")]
    firmware_config: Option<PathBuf>,
    /// The low-level protocol of the firmware and the harness's low-level stand-in: `fahex`
    /// (body rates, the default) or `px4` (PX4's OFFBOARD rules and attitude setpoints,
    /// docs/px4.md).
    #[arg(long, value_name = "PROTOCOL", value_parser = ["fahex", "px4"])]
    low_level_protocol: Option<String>,
    /// The low-level controller: `standin` (the harness's own, on a pseudo-terminal) or `px4`
    /// (a real PX4 SITL, headless, with the harness as its simulator and the firmware on its
    /// onboard UDP port; the build named by FAHEX_PX4_SITL, or ../shared/px4-sitl/ unpacked
    /// into target/px4-sitl/; PX4's ULog is written beside the other outputs).
    #[arg(long, value_name = "KIND", value_parser = ["standin", "px4"], default_value = "standin",
          conflicts_with = "low_level_protocol")]
    low_level: String,
    /// Firmware binary to fly (default: the one beside this program), e.g. an aarch64 build.
    #[arg(long, value_name = "PATH")]
    firmware: Option<PathBuf>,
    /// Program that runs the firmware binary, with its arguments, e.g.
    /// "qemu-aarch64 -L /usr/aarch64-linux-gnu".
    #[arg(long, value_name = "COMMAND")]
    firmware_runner: Option<String>,
    /// One more ground-station link of the firmware (repeatable), e.g.
    /// `udpout:127.0.0.1:14550` for QGroundControl, MAVSDK or MAVProxy on this machine.
    #[arg(long, value_name = "ENDPOINT")]
    gcs: Vec<String>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// Print one JSON object (the summary) on stdout instead of the table; progress goes to
    /// stderr.
    #[arg(long)]
    json: bool,
    /// Do not bring the firmware and harness binaries up to date first (when run by cargo).
    #[arg(long)]
    no_build: bool,
    /// Show the firmware's and the harness's own messages.
    #[arg(long)]
    verbose: bool,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn install_signal_handlers() {
    let handler = on_signal as extern "C" fn(libc::c_int);
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(sig, handler as libc::sighandler_t);
        }
    }
}

/// `YYYYMMDD-HHMMSS` (UTC) of the current time.
fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (proleptic Gregorian calendar).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match fly(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sil-flight: {e}");
            ExitCode::FAILURE
        }
    }
}

fn fly(cli: &Cli) -> Result<(), Box<dyn std::error::Error>> {
    // Progress lines: stdout for people, stderr when stdout carries JSON.
    let say = |s: String| {
        if cli.json {
            eprintln!("{s}");
        } else {
            println!("{s}");
        }
    };
    if !cli.no_build && build_siblings_under_cargo()? {
        say("sil-flight: firmware and harness binaries are up to date".into());
    }
    // PX4 SITL is found (or unpacked) before anything starts.
    let px4_sitl = match cli.low_level.as_str() {
        "px4" => Some(fahex_e2e::px4::Px4Sitl::locate()?),
        _ => None,
    };
    if let Some(p) = &px4_sitl {
        say(format!("sil-flight: PX4 SITL from {}", p.dir.display()));
    }
    let mut bins = Binaries::next_to_self()?;
    if let Some(f) = &cli.firmware {
        bins.firmware = f.clone();
    }
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(format!("sil-{}", utc_stamp())));
    let spec = FlightSpec {
        scenario: cli.scenario.clone(),
        duration_s: cli.duration,
        firmware_config: cli.firmware_config.clone(),
        out_dir: out,
        plots: !cli.no_plots,
        extra_gcs: cli.gcs.clone(),
        echo_stderr: cli.verbose,
        low_level_protocol: cli.low_level_protocol.clone(),
        px4_sitl,
        firmware_runner: cli
            .firmware_runner
            .as_deref()
            .map(|r| r.split_whitespace().map(str::to_string).collect())
            .unwrap_or_default(),
    };
    install_signal_handlers();
    let mut flight = Flight::start(&bins, &spec)?;
    say(format!(
        "sil-flight: flying {} for {:.1} s in real time with {}{}: harness pid {}, firmware pid {} on {} (Ctrl-C stops early)",
        spec.scenario
            .as_ref()
            .map_or("the seed experiment".to_string(), |p| p.display().to_string()),
        flight.duration_s,
        bins.firmware.display(),
        cli.firmware_runner
            .as_ref()
            .map_or(String::new(), |r| format!(" under {r}")),
        flight.harness_pid(),
        flight.firmware_pid(),
        flight.pty_path
    ));
    let mut next_progress = 2.0;
    let mut stop_sent = false;
    loop {
        if flight.wait_harness(Duration::from_millis(100)) || !flight.harness_running() {
            break;
        }
        if STOP.load(Ordering::Relaxed) && !stop_sent {
            say("sil-flight: stopping early".into());
            flight.request_stop();
            stop_sent = true;
        }
        let t = flight.time_s();
        if t >= next_progress {
            next_progress += 2.0;
            let tm = flight.telemetry();
            let pos = tm.position_m.map_or("(no position yet)".to_string(), |p| {
                format!("({:6.3}, {:6.3}, {:6.3}) m", p[0], p[1], p[2])
            });
            let mode = tm.mode.map_or("-".to_string(), |m| m.label());
            say(format!("t {t:6.1} s  position {pos}  mode {mode}"));
        }
    }
    say("sil-flight: flight over, stopping the firmware and collecting the outputs".into());
    let outcome = flight.finish()?;
    if cli.json {
        println!("{}", report::to_json(&outcome));
    } else {
        println!();
        print!("{}", report::render(&outcome));
    }
    Ok(())
}
