//! `sim-harness`: the software-in-the-loop vehicle, low-level controller, motion capture and
//! operator, over real MAVLink links.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use fahex_sim::link::{Endpoint, Opened};
use fahex_sim::runner::{run, Notice, RunOptions};
use fahex_sim::scenario::Scenario;

#[derive(Parser)]
#[command(
    name = "sim-harness",
    version,
    about = "fahex software-in-the-loop harness"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario (the built-in default is the seed's NMPC experiment).
    Run {
        /// Scenario TOML; omitted: the built-in default.
        scenario: Option<PathBuf>,
        /// Low-level link to the companion, served by the harness's low-level stand-in
        /// (udpin:HOST:PORT, udpout:HOST:PORT, tcpin:, tcpout:, serial:PATH:BAUD, pty).
        #[arg(
            long,
            required_unless_present = "px4_sitl",
            conflicts_with = "px4_sitl"
        )]
        autopilot: Option<Endpoint>,
        /// PX4 SITL is the low level instead of the stand-in: the harness serves PX4's
        /// simulator interface here (PX4 connects to tcpin:127.0.0.1:4560 + its instance) and
        /// steps in lockstep with it; the companion talks to PX4 itself (docs/px4.md).
        #[arg(long, value_name = "ENDPOINT")]
        px4_sitl: Option<Endpoint>,
        /// Motion-capture link (ATT_POS_MOCAP out).
        #[arg(long)]
        mocap: Endpoint,
        /// Ground-station link to the companion (arming and the reference schedule).
        #[arg(long)]
        gcs: Option<Endpoint>,
        /// Simulated duration, s (overrides the scenario).
        #[arg(long)]
        duration: Option<f64>,
        /// The low level's companion protocol (overrides the scenario's `lowlevel.protocol`):
        /// `fahex` or `px4` (PX4's OFFBOARD rules and attitude setpoints).
        #[arg(long, value_enum)]
        low_level_protocol: Option<fahex_sim::lowlevel::Protocol>,
        /// Do not pace with the wall clock.
        #[arg(long)]
        as_fast_as_possible: bool,
        /// Directory for state.csv, events.jsonl, summary.json and the PNG plots.
        #[arg(long)]
        out: Option<PathBuf>,
        /// With --out: skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// Machine-readable output: one JSON object per line.
        #[arg(long)]
        json: bool,
        /// End the run (with its summary and outputs) when standard input closes, so a parent
        /// process can stop it early.
        #[arg(long)]
        stop_on_stdin_eof: bool,
    },
    /// Print the built-in default scenario as TOML.
    DefaultScenario,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::DefaultScenario => {
            print!("{}", Scenario::default_toml());
            ExitCode::SUCCESS
        }
        Command::Run {
            scenario,
            autopilot,
            px4_sitl,
            mocap,
            gcs,
            duration,
            low_level_protocol,
            as_fast_as_possible,
            out,
            no_plots,
            json,
            stop_on_stdin_eof,
        } => {
            let sc = match &scenario {
                Some(p) => match Scenario::load(p) {
                    Ok(s) => s,
                    Err(e) => {
                        eprintln!("sim-harness: {e}");
                        return ExitCode::from(2);
                    }
                },
                None => Scenario::default(),
            };
            let mut sc = sc;
            if let Some(p) = low_level_protocol {
                sc.lowlevel.protocol = p;
            }
            let px4 = px4_sitl.is_some();
            let Some(autopilot) = px4_sitl.or(autopilot) else {
                eprintln!("sim-harness: --autopilot or --px4-sitl is required");
                return ExitCode::from(2);
            };
            let mut opts = RunOptions {
                autopilot,
                px4_sitl: px4,
                mocap,
                gcs,
                duration_s: duration,
                as_fast_as_possible,
                out_dir: out,
                plots: !no_plots,
                stop: None,
            };
            if stop_on_stdin_eof {
                let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
                let f = flag.clone();
                std::thread::spawn(move || {
                    let mut buf = [0u8; 256];
                    let mut stdin = std::io::stdin();
                    while let Ok(n) = std::io::Read::read(&mut stdin, &mut buf) {
                        if n == 0 {
                            break;
                        }
                    }
                    f.store(true, std::sync::atomic::Ordering::Relaxed);
                });
                opts.stop = Some(flag);
            }
            let mut notify = |n: &Notice| {
                let line = match (n, json) {
                    (Notice::Opened { link, endpoint, opened }, true) => match opened {
                        Some(Opened::Pty(p)) => serde_json::json!({"event": "pty", "link": link, "path": p}),
                        Some(Opened::Bound(a)) => {
                            serde_json::json!({"event": "bound", "link": link, "endpoint": endpoint, "addr": a.to_string()})
                        }
                        None => serde_json::json!({"event": "opened", "link": link, "endpoint": endpoint}),
                    }
                    .to_string(),
                    (Notice::Opened { link, endpoint, opened }, false) => match opened {
                        Some(Opened::Pty(p)) => format!("{link} pty {p}"),
                        Some(Opened::Bound(a)) => format!("{link} {endpoint} bound {a}"),
                        None => format!("{link} {endpoint} open"),
                    },
                    (Notice::Started { real_time }, true) => {
                        serde_json::json!({"event": "started", "real_time": real_time}).to_string()
                    }
                    (Notice::Started { real_time }, false) => {
                        format!("started ({})", if *real_time { "real time" } else { "as fast as possible" })
                    }
                };
                let mut out = std::io::stdout().lock();
                let _ = writeln!(out, "{line}");
                let _ = out.flush();
            };
            match run(sc, &opts, &mut notify) {
                Ok(summary) => {
                    if json {
                        println!(
                            "{}",
                            serde_json::json!({"event": "summary", "summary": summary})
                        );
                    } else {
                        print_summary(&summary);
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("sim-harness: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

fn opt(x: Option<f64>) -> String {
    x.map_or("-".to_string(), |v| format!("{v:.2}"))
}

fn print_summary(s: &fahex_sim::sim::Summary) {
    println!("simulated {:.2} s", s.sim_time_s);
    println!("step  start_s  target_m              rise_s  settle_s  overshoot_%  sse_m   rms_m   rms_att_rad");
    for st in &s.metrics.steps {
        println!(
            "{:<5} {:<8.2} [{:5.2} {:5.2} {:5.2}]  {:<7} {:<9} {:<12} {:<7.3} {:<7.3} {:.4}",
            st.index,
            st.start_s,
            st.target_m[0],
            st.target_m[1],
            st.target_m[2],
            opt(st.rise_time_s),
            opt(st.settling_time_s),
            opt(st.overshoot_pct),
            st.steady_state_error_m,
            st.rms_position_error_m,
            st.rms_attitude_error_rad
        );
    }
    println!(
        "rms position error {:.3} m, rms attitude error {:.4} rad, peak tilt {:.4} rad, armed {:.2} s",
        s.metrics.rms_position_error_m, s.metrics.rms_attitude_error_rad, s.metrics.peak_tilt_rad, s.metrics.armed_time_s
    );
    println!(
        "rotor saturation {:.2} s, failsafe events {}, setpoints accepted {} rejected {}, mocap dropouts {}",
        s.saturation_time_s, s.failsafe_events, s.setpoints_accepted, s.setpoints_rejected, s.mocap_dropouts
    );
    if let Some(t) = &s.tracking {
        print!("{}", tracking_text(t));
    }
    for (name, l) in &s.links {
        println!(
            "link {name}: in {} frames, out {} frames, garbage {} B, crc errors {}, unknown {}, parse errors {}, sequence gaps {}, send drops {}",
            l.frames_in, l.frames_out, l.garbage_bytes, l.crc_errors, l.unknown_messages, l.parse_errors, l.sequence_gaps, l.tx_dropped
        );
    }
}

/// The tracking block of the text summary.
fn tracking_text(t: &fahex_sim::metrics::TrackingMetrics) -> String {
    let v3 = |a: [f64; 3], d: usize| format!("[{:.d$} {:.d$} {:.d$}]", a[0], a[1], a[2]);
    let mut s = format!(
        "trajectory ({} waypoints, {}): ",
        t.waypoints,
        if t.streamed {
            "streamed"
        } else {
            "flown by the firmware"
        }
    );
    let Some(ack) = t.arm_ack_s else {
        s.push_str("never armed (no arm acknowledgement), not scored\n");
        return s;
    };
    s.push_str(&format!(
        "arm ack {ack:.3} s, span {:.2}..{:.2} s, {} samples, armed {:.0} %\n",
        t.start_s,
        t.end_s,
        t.samples,
        100.0 * t.armed_fraction
    ));
    s.push_str(&format!(
        "  position rms {:.4} m (x y z {} m), worst {:.4} m; lag {:.3} s, rms at lag {:.4} m\n",
        t.position_rms_m,
        v3(t.position_rms_xyz_m, 4),
        t.position_worst_m,
        t.lag_s,
        t.position_rms_at_lag_m
    ));
    s.push_str(&format!(
        "  attitude rms {:.4} rad (roll pitch yaw {} rad), worst {:.4} rad ({} rad)\n",
        t.attitude_rms_rad,
        v3(t.attitude_rms_rpy_rad, 4),
        t.attitude_worst_rad,
        v3(t.attitude_worst_rpy_rad, 4)
    ));
    s
}
