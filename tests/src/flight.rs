//! One software-in-the-loop flight with the real binaries: the harness on a new
//! pseudo-terminal (the low-level link), the firmware on that serial device at 921600 baud, and
//! motion capture and the ground station over UDP on 127.0.0.1.
//!
//! Start-up: the harness opens its links and prints the pseudo-terminal's path, then starts its
//! clock (the flight's time zero) and the firmware is started on that path. The harness ends at
//! the scenario's duration (or when its standard input closes: [`Flight::request_stop`]); the
//! firmware is given a slightly longer duration so that it ends by itself, after the harness,
//! and prints its timing; it is sent SIGTERM and then SIGKILL if it does not. Both children are
//! killed if the [`Flight`] is dropped early.

use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use fahex_sim::scenario::Scenario;

use crate::bins::Binaries;
use crate::fwlog::{read_timeline, FirmwareLog, Timeline};
use crate::ports::free_udp_port;
use crate::procs::{lines_of, ChildGuard, Collector};
use crate::px4::{Px4Sitl, ONBOARD_REMOTE_PORT, SIMULATOR_PORT};
use crate::summary::{read_events, read_summary, Event, HarnessSummary};
use crate::telemetry::{GcsMonitor, Telemetry};

/// Baud rate of the low-level serial link (the Pixhawk's TELEM/USB rate).
pub const SERIAL_BAUD: u32 = 921_600;
/// How much longer than the harness the firmware is told to run, s.
pub const FIRMWARE_EXTRA_S: f64 = 1.0;
/// File name of the firmware's flight log in the output folder.
pub const FIRMWARE_LOG: &str = "firmware.log";
/// With PX4 SITL: its working folder, console and ULog in the output folder.
pub const PX4_WORK: &str = "px4";
pub const PX4_CONSOLE: &str = "px4-console.txt";
pub const PX4_ULOG: &str = "px4.ulg";

/// What to fly.
#[derive(Debug, Clone)]
pub struct FlightSpec {
    /// Harness scenario file; `None`: the built-in default (the seed experiment).
    pub scenario: Option<PathBuf>,
    /// Overrides the scenario's duration, s.
    pub duration_s: Option<f64>,
    /// Firmware configuration file; `None`: the firmware's defaults (the seed experiment).
    pub firmware_config: Option<PathBuf>,
    /// Folder for the harness's outputs, the firmware's log and the children's stderr.
    pub out_dir: PathBuf,
    /// Whether the harness draws its PNG plots.
    pub plots: bool,
    /// More firmware `--gcs` endpoints (e.g. a test's socket).
    pub extra_gcs: Vec<String>,
    /// Copy the children's stderr to ours as it arrives.
    pub echo_stderr: bool,
    /// The low-level protocol of both (`--low-level-protocol` of the firmware and the
    /// harness): `"fahex"` or `"px4"`; `None`: each one's own configuration.
    pub low_level_protocol: Option<String>,
    /// A program (and its arguments) that runs the firmware binary, e.g.
    /// `["qemu-aarch64", "-L", "/usr/aarch64-linux-gnu"]` for an aarch64 build; empty: run it
    /// directly.
    pub firmware_runner: Vec<String>,
    /// PX4 SITL as the low level (the harness its simulator, the firmware on PX4's onboard
    /// UDP port, the PX4 protocol); `None`: the harness's stand-in on a pseudo-terminal.
    pub px4_sitl: Option<Px4Sitl>,
}

impl FlightSpec {
    /// The built-in default scenario, outputs in `out_dir`.
    pub fn new(out_dir: impl Into<PathBuf>) -> Self {
        Self {
            scenario: None,
            duration_s: None,
            firmware_config: None,
            out_dir: out_dir.into(),
            plots: true,
            extra_gcs: Vec::new(),
            echo_stderr: false,
            low_level_protocol: None,
            firmware_runner: Vec::new(),
            px4_sitl: None,
        }
    }
}

/// Errors of a flight.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("scenario: {0}")]
    Scenario(String),
    #[error("the harness did not start: {0}")]
    HarnessStart(String),
    #[error("the harness ended without a summary ({status}): {stderr}")]
    HarnessFailed { status: String, stderr: String },
    #[error("PX4 SITL: {0}")]
    Px4(#[from] crate::px4::Px4Error),
    #[error("the firmware did not start: {0}")]
    FirmwareStart(String),
    #[error("cannot read the outputs in {dir}: {reason}")]
    Outputs { dir: String, reason: String },
}

/// Everything a finished flight produced.
#[derive(Debug, Clone)]
pub struct FlightOutcome {
    pub out_dir: PathBuf,
    /// The harness's summary (`summary.json`).
    pub summary: HarnessSummary,
    /// The harness's events (`events.jsonl`).
    pub events: Vec<Event>,
    /// The firmware's flight log, whole (firmware clock).
    pub timeline: Option<Timeline>,
    /// The log up to the end of the harness's run.
    pub firmware: Option<FirmwareLog>,
    /// The firmware's closing line on stderr (its step timing), when it ended by itself.
    pub firmware_report: Option<String>,
    /// What the flight's own ground-station socket received.
    pub telemetry: Telemetry,
    /// With PX4 SITL: PX4's ULog of the flight (copied into the output folder).
    pub px4_ulog: Option<PathBuf>,
    /// Firmware clock = flight time − this offset, s (the firmware started this much later).
    pub firmware_offset_s: f64,
    pub harness_status: Option<ExitStatus>,
    /// `None` when the firmware had to be killed.
    pub firmware_status: Option<ExitStatus>,
    /// The firmware was killed during the flight ([`Flight::kill_firmware`]).
    pub firmware_killed: bool,
    pub pty_path: String,
    /// How the firmware was started: its runner, if any, and its binary.
    pub firmware_program: String,
    pub firmware_stderr: String,
    pub harness_stderr: String,
}

/// A flight in progress.
#[derive(Debug)]
pub struct Flight {
    // Fields drop in declaration order: the firmware goes first.
    firmware: ChildGuard,
    px4: Option<ChildGuard>,
    harness: ChildGuard,
    harness_stdin: Option<ChildStdin>,
    harness_lines: Receiver<String>,
    harness_stderr: Collector,
    firmware_stderr: Collector,
    monitor: GcsMonitor,
    summary_line: Option<String>,
    /// The harness's time zero.
    pub started_at: Instant,
    /// The same, on the wall clock (s since 1970).
    started_at_unix_s: f64,
    firmware_started_at: Instant,
    /// Flight duration, s.
    pub duration_s: f64,
    pub out_dir: PathBuf,
    pub pty_path: String,
    /// The firmware's motion-capture port on 127.0.0.1.
    pub mocap_port: u16,
    /// The firmware's ground-station port on 127.0.0.1 (the harness's operator sends there).
    pub gcs_port: u16,
    firmware_program: String,
    firmware_killed: bool,
    stopped_early: bool,
}

fn scenario_duration(spec: &FlightSpec) -> Result<f64, FlightError> {
    if let Some(d) = spec.duration_s {
        if !(d > 0.0 && d.is_finite()) {
            return Err(FlightError::Scenario(format!(
                "duration must be positive, got {d}"
            )));
        }
        return Ok(d);
    }
    match &spec.scenario {
        Some(p) => Scenario::load(p)
            .map(|s| s.duration_s)
            .map_err(|e| FlightError::Scenario(e.to_string())),
        None => Ok(Scenario::default().duration_s),
    }
}

impl Flight {
    /// Starts the harness, waits for its pseudo-terminal and clock, then starts the firmware.
    pub fn start(bins: &Binaries, spec: &FlightSpec) -> Result<Self, FlightError> {
        let duration_s = scenario_duration(spec)?;
        // Another PX4 instance 0 would take the simulator port and fly this flight.
        if spec.px4_sitl.is_some() && crate::px4::instance_running(0) {
            return Err(crate::px4::Px4Error::AlreadyRunning(0).into());
        }
        std::fs::create_dir_all(&spec.out_dir)?;
        let out_dir = spec.out_dir.canonicalize()?;
        let mocap_port = free_udp_port()?;
        let gcs_port = free_udp_port()?;
        let monitor = GcsMonitor::bind()?;

        let mut cmd = Command::new(&bins.harness);
        cmd.arg("run");
        if let Some(s) = &spec.scenario {
            cmd.arg(s);
        }
        let px4_work = out_dir.join(PX4_WORK);
        if let Some(px4) = &spec.px4_sitl {
            let cfg = match &spec.firmware_config {
                Some(p) => fahex_firmware::config::FirmwareConfig::load(p)
                    .map(|(c, _)| c)
                    .map_err(|e| FlightError::FirmwareStart(e.to_string()))?,
                None => fahex_firmware::config::FirmwareConfig::default(),
            };
            let latency_ms = match &spec.scenario {
                Some(p) => Scenario::load(p).map(|s| s.mocap.latency_s),
                None => Ok(Scenario::default().mocap.latency_s),
            }
            .map_err(|e| FlightError::Scenario(e.to_string()))?
                * 1e3;
            px4.prepare(&px4_work, &cfg, latency_ms)?;
            cmd.arg("--px4-sitl")
                .arg(format!("tcpin:127.0.0.1:{SIMULATOR_PORT}"));
        } else {
            cmd.args(["--autopilot", "pty"]);
        }
        cmd.arg("--mocap")
            .arg(format!("udpout:127.0.0.1:{mocap_port}"))
            .arg("--gcs")
            .arg(format!("udpout:127.0.0.1:{gcs_port}"))
            .arg("--duration")
            .arg(duration_s.to_string())
            .arg("--out")
            .arg(&out_dir)
            .args(["--json", "--stop-on-stdin-eof"]);
        if let Some(p) = &spec.low_level_protocol {
            cmd.arg("--low-level-protocol").arg(p);
        }
        if !spec.plots {
            cmd.arg("--no-plots");
        }
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut harness = ChildGuard::spawn("sim-harness", &mut cmd)?;
        let harness_stdin = harness.child_mut().stdin.take();
        let stdout = harness
            .child_mut()
            .stdout
            .take()
            .ok_or_else(|| FlightError::HarnessStart("no stdout".into()))?;
        let stderr = harness
            .child_mut()
            .stderr
            .take()
            .ok_or_else(|| FlightError::HarnessStart("no stderr".into()))?;
        let harness_stderr = Collector::start(stderr, spec.echo_stderr.then_some("sim-harness: "));
        let harness_lines = lines_of(stdout);

        // The pty line (or, with PX4, the simulator port: PX4 starts then), then `started`
        // (the clock's zero; with PX4 once PX4 has connected).
        let mut pty_path = None;
        let mut px4_child: Option<ChildGuard> = None;
        let deadline =
            Instant::now() + Duration::from_secs(if spec.px4_sitl.is_some() { 90 } else { 20 });
        let (started_at, started_at_unix_s) = loop {
            let left = deadline.saturating_duration_since(Instant::now());
            // PX4 ending during start-up (e.g. another instance 0 is running) fails at once.
            let px4_ended = match px4_child.as_mut() {
                Some(p) => p.try_status()?,
                None => None,
            };
            let got = match px4_ended {
                Some(status) => Err(format!("PX4 ended during start-up ({status})")),
                None => match harness_lines.recv_timeout(left.min(Duration::from_millis(200))) {
                    Ok(l) => Ok(l),
                    Err(RecvTimeoutError::Timeout) if !left.is_zero() => continue,
                    Err(_) => Err(String::new()),
                },
            };
            let line = match got {
                Ok(l) => l,
                Err(mut why) => {
                    let _ = harness.kill();
                    let mut stderr = harness_stderr;
                    if !why.is_empty() {
                        why.push('\n');
                    }
                    why += &stderr.finish(Duration::from_secs(1));
                    if spec.px4_sitl.is_some() {
                        let console =
                            std::fs::read_to_string(out_dir.join(PX4_CONSOLE)).unwrap_or_default();
                        let tail: Vec<&str> = console.lines().rev().take(8).collect();
                        why += &format!(
                            "\nPX4's console ({}), last lines:\n{}",
                            out_dir.join(PX4_CONSOLE).display(),
                            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                        );
                    }
                    return Err(FlightError::HarnessStart(why));
                }
            };
            let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_default();
            match v["event"].as_str() {
                Some("pty") if v["link"] == "autopilot" => {
                    pty_path = v["path"].as_str().map(str::to_string);
                }
                Some("bound") if v["link"] == "autopilot" => {
                    if let Some(px4) = &spec.px4_sitl {
                        px4_child = Some(px4.spawn(&px4_work, &out_dir.join(PX4_CONSOLE))?);
                        pty_path = Some(format!("udpin:127.0.0.1:{ONBOARD_REMOTE_PORT}"));
                    }
                }
                Some("started") => break (Instant::now(), unix_now_s()),
                _ => {}
            }
        };
        let pty_path = pty_path
            .ok_or_else(|| FlightError::HarnessStart("no pseudo-terminal path printed".into()))?;

        let mut cmd = match spec.firmware_runner.split_first() {
            Some((runner, args)) => {
                let mut c = Command::new(runner);
                c.args(args).arg(&bins.firmware);
                c
            }
            None => Command::new(&bins.firmware),
        };
        if let Some(c) = &spec.firmware_config {
            cmd.arg("--config").arg(c);
        }
        let autopilot = if spec.px4_sitl.is_some() {
            cmd.args(["--low-level-protocol", "px4"]);
            pty_path.clone()
        } else {
            if let Some(p) = &spec.low_level_protocol {
                cmd.arg("--low-level-protocol").arg(p);
            }
            format!("serial:{pty_path}:{SERIAL_BAUD}")
        };
        cmd.arg("--autopilot")
            .arg(autopilot)
            .arg("--mocap")
            .arg(format!("udpin:127.0.0.1:{mocap_port}"))
            .arg("--gcs")
            .arg(format!("udpin:127.0.0.1:{gcs_port}"))
            .arg("--gcs")
            .arg(monitor.firmware_endpoint());
        for g in &spec.extra_gcs {
            cmd.arg("--gcs").arg(g);
        }
        cmd.arg("--log")
            .arg(out_dir.join(FIRMWARE_LOG))
            .arg("--duration-s")
            .arg((duration_s + FIRMWARE_EXTRA_S).to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let firmware_program = spec
            .firmware_runner
            .iter()
            .cloned()
            .chain([bins.firmware.display().to_string()])
            .collect::<Vec<_>>()
            .join(" ");
        let firmware_started_at = Instant::now();
        let mut firmware = ChildGuard::spawn("fahex-firmware", &mut cmd)?;
        let stderr = firmware
            .child_mut()
            .stderr
            .take()
            .ok_or_else(|| FlightError::FirmwareStart("no stderr".into()))?;
        let firmware_stderr =
            Collector::start(stderr, spec.echo_stderr.then_some("fahex-firmware: "));
        Ok(Self {
            firmware,
            px4: px4_child,
            harness,
            harness_stdin,
            harness_lines,
            harness_stderr,
            firmware_stderr,
            monitor,
            summary_line: None,
            started_at,
            started_at_unix_s,
            firmware_started_at,
            duration_s,
            out_dir,
            pty_path,
            mocap_port,
            gcs_port,
            firmware_program,
            firmware_killed: false,
            stopped_early: false,
        })
    }

    /// The flight's time zero on the wall clock, s since 1970 (for peers that stamp their
    /// samples with the wall clock).
    pub fn started_at_unix_s(&self) -> f64 {
        self.started_at_unix_s
    }

    /// Flight time now, s (the harness's clock, to within the start-up line's latency).
    pub fn time_s(&self) -> f64 {
        self.started_at.elapsed().as_secs_f64()
    }

    /// Flight time of an instant, s.
    pub fn time_of(&self, t: Instant) -> f64 {
        t.saturating_duration_since(self.started_at).as_secs_f64()
    }

    /// What the flight's ground-station socket has received so far.
    pub fn telemetry(&self) -> Telemetry {
        self.monitor.snapshot()
    }

    /// Process id of the harness.
    pub fn harness_pid(&self) -> u32 {
        self.harness.pid()
    }

    /// Process id of the firmware.
    pub fn firmware_pid(&self) -> u32 {
        self.firmware.pid()
    }

    /// Whether the harness process is still running.
    pub fn harness_running(&mut self) -> bool {
        matches!(self.harness.try_status(), Ok(None))
    }

    /// Whether the firmware process has ended.
    pub fn firmware_exited(&mut self) -> bool {
        matches!(self.firmware.try_status(), Ok(Some(_)))
    }

    /// Kills the firmware at once (SIGKILL), as a crash would; returns the flight time of the
    /// kill.
    pub fn kill_firmware(&mut self) -> Result<f64, FlightError> {
        let t = self.time_s();
        self.firmware.kill()?;
        self.firmware_killed = true;
        Ok(t)
    }

    /// Asks the harness to end now (its standard input closes; it still writes its outputs).
    pub fn request_stop(&mut self) {
        self.stopped_early = true;
        self.harness_stdin = None;
    }

    /// Waits up to `timeout` for the harness's summary; true once it has arrived.
    pub fn wait_harness(&mut self, timeout: Duration) -> bool {
        if self.summary_line.is_some() {
            return true;
        }
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.harness_lines.recv_timeout(left) {
                Ok(l) if l.contains("\"summary\"") => {
                    self.summary_line = Some(l);
                    return true;
                }
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => return false,
                // End of output without a summary: the harness failed or was killed.
                Err(RecvTimeoutError::Disconnected) => {
                    std::thread::sleep(left.min(Duration::from_millis(50)));
                    return false;
                }
            }
            if Instant::now() >= end {
                return false;
            }
        }
    }

    /// Lets the flight run to its end (or to the end requested by [`Flight::request_stop`]),
    /// stops both programs and collects the outputs.
    pub fn finish(mut self) -> Result<FlightOutcome, FlightError> {
        // The harness ends at its duration; allow for a slow start-up and its plots.
        let budget = Duration::from_secs_f64((self.duration_s - self.time_s()).max(0.0) + 60.0);
        let got_summary = self.wait_harness(budget);
        let harness_status = match self.harness.wait_timeout(Duration::from_secs(10))? {
            Some(s) => Some(s),
            None => Some(self.harness.stop(Duration::from_secs(2))?),
        };
        // The firmware ends on its own FIRMWARE_EXTRA_S after the harness; after an early stop
        // (or if it hangs) it is stopped.
        let firmware_status = if self.firmware_killed {
            None
        } else {
            let wait = if self.stopped_early {
                Duration::ZERO
            } else {
                Duration::from_secs_f64(
                    (self.duration_s + FIRMWARE_EXTRA_S
                        - self.firmware_started_at.elapsed().as_secs_f64())
                    .max(0.0)
                        + 3.0,
                )
            };
            match self.firmware.wait_timeout(wait)? {
                Some(s) => Some(s),
                None => {
                    self.firmware.stop(Duration::from_secs(2))?;
                    None
                }
            }
        };
        // PX4 last: SIGTERM shuts it down (its ULog closed), SIGKILL after a grace period.
        let mut px4_ulog = None;
        if let Some(mut px4) = self.px4.take() {
            px4.stop(Duration::from_secs(5))?;
            let work = self.out_dir.join(PX4_WORK);
            if let Some(log) = crate::px4::ulogs(&work).pop() {
                let dest = self.out_dir.join(PX4_ULOG);
                std::fs::copy(&log, &dest)?;
                px4_ulog = Some(dest);
            }
        }
        let firmware_stderr = self.firmware_stderr.finish(Duration::from_secs(2));
        let harness_stderr = self.harness_stderr.finish(Duration::from_secs(2));
        if !got_summary {
            return Err(FlightError::HarnessFailed {
                status: harness_status.map_or("killed".into(), |s| s.to_string()),
                stderr: harness_stderr,
            });
        }
        let outputs = |reason: String| FlightError::Outputs {
            dir: self.out_dir.display().to_string(),
            reason,
        };
        let summary = read_summary(&self.out_dir.join("summary.json"))
            .map_err(|e| outputs(format!("summary.json: {e}")))?;
        let events = read_events(&self.out_dir.join("events.jsonl"))
            .map_err(|e| outputs(format!("events.jsonl: {e}")))?;
        let timeline = read_timeline(&self.out_dir.join(FIRMWARE_LOG)).ok();
        // The firmware's clock starts when it opens its log (its header's wall-clock time);
        // without a log, when it was started.
        let offset = match &timeline {
            Some(t) if t.unix_time_s > 0.0 => t.unix_time_s - self.started_at_unix_s,
            _ => self
                .firmware_started_at
                .saturating_duration_since(self.started_at)
                .as_secs_f64(),
        };
        let firmware = timeline
            .as_ref()
            .map(|t| t.summarize(summary.sim_time_s - offset));
        std::fs::write(self.out_dir.join("firmware-stderr.txt"), &firmware_stderr)?;
        let firmware_report = firmware_stderr
            .lines()
            .rev()
            .find(|l| l.starts_with("fahex-firmware:"))
            .map(str::to_string);
        Ok(FlightOutcome {
            out_dir: self.out_dir.clone(),
            summary,
            events,
            timeline,
            firmware,
            firmware_report,
            telemetry: self.monitor.snapshot(),
            px4_ulog,
            firmware_offset_s: offset,
            harness_status,
            firmware_status,
            firmware_killed: self.firmware_killed,
            pty_path: self.pty_path.clone(),
            firmware_program: self.firmware_program.clone(),
            firmware_stderr,
            harness_stderr,
        })
    }
}

fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Writes `scenario` as TOML to `dir/name` and returns the path.
pub fn write_scenario(dir: &Path, name: &str, scenario: &Scenario) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let path = dir.join(name);
    let text = toml::to_string_pretty(scenario).map_err(std::io::Error::other)?;
    std::fs::write(&path, text)?;
    Ok(path)
}
