//! MAVLink bench tools: watch a link (`ground mav monitor`), arm or disarm a vehicle
//! (`ground mav arm`), send it a position reference (`ground mav goto`) or stream it a
//! trajectory file with its feed-forward (`ground mav trajectory`).
//!
//! The transports and the framing are the firmware's own (the `fahex-link` crate): the same
//! connection strings, the same CRC, signature and sender checks and the same drop counters,
//! so what the monitor reports about a link is what the firmware would see on it.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Args, Subcommand};
use fahex_core::frames::world_to_ned;
use fahex_core::Vector3;
use fahex_firmware::flight::Peer;
use fahex_firmware::mav::codec::setpoint_messages;
use fahex_link::endpoint::{self, Endpoint, Received, RxHalf, TxHalf};
use fahex_link::frame::{
    Decoded, Encoder, FrameCheck, FrameParser, RxCounters, RxSnapshot, SenderFilter,
};
use fahex_link::key::read_signing_key;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
    STATUSTEXT_DATA,
};
use mavlink::Message;
use serde::Serialize;

use crate::CliError;

/// `ground mav`.
#[derive(Args, Debug)]
pub struct MavArgs {
    #[command(subcommand)]
    pub command: MavCommand,
}

/// The bench tools.
#[derive(Subcommand, Debug)]
pub enum MavCommand {
    /// Decode a link for a while: message counts and rates per sender, sequence gaps, and
    /// every dropped byte or frame (garbage, CRC, truncated, unknown, unsigned, bad signature).
    Monitor(MonitorArgs),
    /// Arm (or with --disarm, disarm) a vehicle: COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM,
    /// repeated until a COMMAND_ACK arrives. Exit status 0 accepted, 1 refused, 3 no answer.
    Arm(ArmArgs),
    /// Send a position reference (SET_POSITION_TARGET_LOCAL_NED) given in the world frame
    /// (x north, y west, z up, m; yaw about z up, rad).
    Goto(GotoArgs),
    /// Stream a trajectory file (`[[trajectory]]` tables, docs/trajectory.md) to a flying
    /// vehicle: from its first waypoint on, in real time, SET_POSITION_TARGET_LOCAL_NED with
    /// velocity and acceleration and SET_ATTITUDE_TARGET with body rates at `--rate`, then the
    /// last pose at rest for `--hold` s.
    Trajectory(TrajectoryArgs),
}

/// `ground mav trajectory`.
#[derive(Args, Debug)]
pub struct TrajectoryArgs {
    #[command(flatten)]
    pub link: LinkArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// The trajectory file.
    pub file: PathBuf,
    /// Stream rate, Hz.
    #[arg(long, default_value_t = 20.0)]
    pub rate: f64,
    /// How long to keep sending the last pose at rest after the last waypoint, s.
    #[arg(long, default_value_t = 1.0)]
    pub hold: f64,
    /// Stretch the trajectory's time by this factor (> 1 is slower).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Check the file and print what would be streamed, without opening the link.
    #[arg(long)]
    pub dry_run: bool,
    /// No progress lines on standard error.
    #[arg(long)]
    pub quiet: bool,
    /// Print the result as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The link and our identity on it.
#[derive(Args, Debug, Clone)]
pub struct LinkArgs {
    /// Endpoint: udpin:ADDR:PORT, udpout:HOST:PORT, udpbcast:ADDR:PORT, tcpin:ADDR:PORT,
    /// tcpout:HOST:PORT or serial:PATH:BAUD.
    pub endpoint: String,
    /// MAVLink 2 signing key file (32 raw bytes or 64 hex digits): everything sent is signed
    /// and only correctly signed frames are accepted.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Our MAVLink system id (255: a ground station).
    #[arg(long, default_value_t = 255)]
    pub system_id: u8,
    /// Our MAVLink component id (190: MAV_COMP_ID_MISSIONPLANNER).
    #[arg(long, default_value_t = 190)]
    pub component_id: u8,
}

/// `ground mav monitor`.
#[derive(Args, Debug)]
pub struct MonitorArgs {
    #[command(flatten)]
    pub link: LinkArgs,
    /// How long to listen, s.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Send a ground-station HEARTBEAT at 1 Hz (a `udpin` peer learns our address from it).
    #[arg(long)]
    pub heartbeat: bool,
    /// No progress lines on standard error.
    #[arg(long)]
    pub quiet: bool,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The vehicle a command is for.
#[derive(Args, Debug, Clone)]
pub struct TargetArgs {
    /// Target system id.
    #[arg(long, default_value_t = 1)]
    pub target_system: u8,
    /// Target component id (0: every component; the fahex firmware is 191, a Pixhawk 1).
    #[arg(long, default_value_t = 0)]
    pub target_component: u8,
}

/// `ground mav arm`.
#[derive(Args, Debug)]
pub struct ArmArgs {
    #[command(flatten)]
    pub link: LinkArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// Disarm instead of arm.
    #[arg(long)]
    pub disarm: bool,
    /// Give up after this long without an answer, s.
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    /// Interval between repeated commands, s.
    #[arg(long, default_value_t = 0.5)]
    pub interval: f64,
    /// Print the result as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `ground mav goto`.
#[derive(Args, Debug)]
pub struct GotoArgs {
    #[command(flatten)]
    pub link: LinkArgs,
    #[command(flatten)]
    pub target: TargetArgs,
    /// Position x (north), m.
    #[arg(long, allow_hyphen_values = true)]
    pub x: f64,
    /// Position y (west), m.
    #[arg(long, allow_hyphen_values = true)]
    pub y: f64,
    /// Position z (up), m.
    #[arg(long, allow_hyphen_values = true)]
    pub z: f64,
    /// Yaw about z up, rad; without it the vehicle keeps its yaw reference.
    #[arg(long, allow_hyphen_values = true)]
    pub yaw: Option<f64>,
    /// How many times to send it (10 Hz); a datagram can be lost.
    #[arg(long, default_value_t = 3)]
    pub repeat: u32,
    /// Print what was sent as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `ground mav …`.
pub fn run(args: &MavArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.command {
        MavCommand::Monitor(a) => monitor(a, out),
        MavCommand::Arm(a) => arm(a, out),
        MavCommand::Goto(a) => goto(a, out),
        MavCommand::Trajectory(a) => trajectory(a, out),
    }
}

/// One open link: the firmware's transport halves, parser, checks and counters.
pub struct Link {
    rx: RxHalf,
    tx: TxHalf,
    parser: FrameParser,
    check: FrameCheck,
    counters: RxCounters,
    encoder: Encoder,
    bytes: u64,
    buf: Vec<u8>,
}

impl Link {
    /// Opens the endpoint (a bad string, key file or an unopenable device is an input error).
    pub fn open(args: &LinkArgs) -> Result<Self, CliError> {
        let ep = Endpoint::parse(&args.endpoint).map_err(|e| CliError::Invalid(e.to_string()))?;
        let key = match &args.signing_key {
            Some(p) => Some(read_signing_key(p).map_err(|e| {
                CliError::Invalid(format!("field `security.signing_key_file`: {e}"))
            })?),
            None => None,
        };
        let (rx, tx) = endpoint::open(&ep)
            .map_err(|e| CliError::Invalid(format!("cannot open `{}`: {e}", args.endpoint)))?;
        Ok(Link {
            rx,
            tx,
            parser: FrameParser::new(),
            check: FrameCheck::new(SenderFilter::Any, key, 0),
            counters: RxCounters::default(),
            encoder: Encoder::new(args.system_id, args.component_id, key, 0),
            bytes: 0,
            buf: vec![0u8; 65_536],
        })
    }

    /// Sends one message (MAVLink 2, signed when a key is set).
    pub fn send(&mut self, m: &MavMessage) -> Result<(), CliError> {
        let raw = self.encoder.encode(m);
        self.tx
            .send(raw.raw_bytes())
            .map_err(|e| CliError::Link(format!("send failed: {e}")))
    }

    /// Waits up to the transport's read timeout (20 ms) for input and hands every accepted
    /// frame to `on_frame`.
    pub fn poll(&mut self, on_frame: &mut dyn FnMut(Decoded)) -> Result<(), CliError> {
        let got = self
            .rx
            .recv(&mut self.buf)
            .map_err(|e| CliError::Link(format!("receive failed: {e}")))?;
        match got {
            Received::Nothing => {}
            Received::Stream(n) => {
                self.bytes += n as u64;
                self.parser
                    .push_stream(&self.buf[..n], &self.check, &self.counters, on_frame);
            }
            Received::Datagram(n, from) => {
                self.bytes += n as u64;
                let before = self.counters.snapshot().accepted;
                self.parser
                    .push_datagram(&self.buf[..n], &self.check, &self.counters, on_frame);
                if self.counters.snapshot().accepted > before {
                    self.rx.accept_peer(from);
                }
            }
        }
        Ok(())
    }

    /// Every dropped byte and frame so far.
    pub fn counters(&self) -> RxSnapshot {
        self.counters.snapshot()
    }

    /// Bytes received so far.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Counts of one message type from one sender.
#[derive(Debug, Clone, Serialize)]
pub struct MessageStats {
    pub name: &'static str,
    pub id: u32,
    pub count: u64,
    /// Mean arrival rate between the first and the last of them, Hz (`null` below two).
    pub rate_hz: Option<f64>,
    #[serde(skip)]
    first_s: f64,
    #[serde(skip)]
    last_s: f64,
}

/// Everything heard from one (system, component).
#[derive(Debug, Clone, Serialize)]
pub struct SenderStats {
    pub system_id: u32,
    pub component_id: u8,
    pub frames: u64,
    /// Frames missing by the sequence numbers (gaps between consecutive accepted frames).
    pub lost: u64,
    /// Frames whose sequence number repeats the previous one.
    pub duplicates: u64,
    pub signed: u64,
    pub mavlink1: u64,
    pub messages: Vec<MessageStats>,
    #[serde(skip)]
    last_seq: Option<u8>,
    #[serde(skip)]
    by_id: BTreeMap<u32, usize>,
}

/// The monitor's report.
#[derive(Debug, Clone, Serialize)]
pub struct MonitorReport {
    pub endpoint: String,
    pub duration_s: f64,
    pub bytes: u64,
    /// The firmware's drop counters for this link (`accepted` is the frames decoded).
    pub counters: RxSnapshot,
    pub senders: Vec<SenderStats>,
}

/// Accumulates per-sender statistics from decoded frames.
#[derive(Debug, Default)]
pub struct Tally {
    senders: BTreeMap<(u32, u8), SenderStats>,
}

impl Tally {
    /// Adds one frame received `t_s` after the start.
    pub fn add(&mut self, d: &Decoded, t_s: f64) {
        let key = (d.header.system_id, d.header.component_id);
        let s = self.senders.entry(key).or_insert_with(|| SenderStats {
            system_id: key.0,
            component_id: key.1,
            frames: 0,
            lost: 0,
            duplicates: 0,
            signed: 0,
            mavlink1: 0,
            messages: Vec::new(),
            last_seq: None,
            by_id: BTreeMap::new(),
        });
        s.frames += 1;
        s.signed += u64::from(d.signed);
        s.mavlink1 += u64::from(d.version == mavlink::MavlinkVersion::V1);
        let seq = d.header.sequence;
        match s.last_seq {
            Some(prev) if seq == prev => s.duplicates += 1,
            Some(prev) => s.lost += u64::from(seq.wrapping_sub(prev).wrapping_sub(1)),
            None => {}
        }
        s.last_seq = Some(seq);
        let id = d.message.message_id();
        let idx = *s.by_id.entry(id).or_insert_with(|| {
            s.messages.push(MessageStats {
                name: d.message.message_name(),
                id,
                count: 0,
                rate_hz: None,
                first_s: t_s,
                last_s: t_s,
            });
            s.messages.len() - 1
        });
        let m = &mut s.messages[idx];
        m.count += 1;
        m.last_s = t_s;
        let span = m.last_s - m.first_s;
        m.rate_hz = (m.count >= 2 && span > 0.0).then(|| (m.count - 1) as f64 / span);
    }

    /// The senders, by (system, component), their messages by id.
    pub fn senders(&self) -> Vec<SenderStats> {
        self.senders
            .values()
            .map(|s| {
                let mut s = s.clone();
                s.messages.sort_by_key(|m| m.id);
                s
            })
            .collect()
    }
}

fn positive(name: &str, v: f64) -> Result<f64, CliError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(CliError::Invalid(format!(
            "--{name} must be a positive number of seconds, got {v}"
        )))
    }
}

fn monitor(a: &MonitorArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let duration = positive("duration", a.duration)?;
    let mut link = Link::open(&a.link)?;
    if !a.quiet {
        eprintln!("listening on {} for {duration} s", a.link.endpoint);
    }
    let start = Instant::now();
    let mut tally = Tally::default();
    let mut next_heartbeat = 0.0;
    let mut next_progress = 1.0;
    loop {
        let t = start.elapsed().as_secs_f64();
        if t >= duration {
            break;
        }
        if a.heartbeat && t >= next_heartbeat {
            link.send(&gcs_heartbeat())?;
            next_heartbeat += 1.0;
        }
        if !a.quiet && t >= next_progress {
            let c = link.counters();
            eprintln!(
                "{t:5.1} s  {} bytes  {} frames  {} dropped (malformed {}, security {})",
                link.bytes(),
                c.accepted,
                c.malformed() + c.security_rejects() + c.unexpected,
                c.malformed(),
                c.security_rejects()
            );
            next_progress += 1.0;
        }
        link.poll(&mut |d| tally.add(&d, start.elapsed().as_secs_f64()))?;
    }
    let report = MonitorReport {
        endpoint: a.link.endpoint.clone(),
        duration_s: start.elapsed().as_secs_f64(),
        bytes: link.bytes(),
        counters: link.counters(),
        senders: tally.senders(),
    };
    if a.json {
        serde_json::to_writer(&mut *out, &report).map_err(std::io::Error::from)?;
        writeln!(out)?;
    } else {
        write_report(&report, out)?;
    }
    Ok(())
}

fn write_report(r: &MonitorReport, out: &mut dyn Write) -> std::io::Result<()> {
    let c = &r.counters;
    writeln!(
        out,
        "{}: {:.1} s, {} bytes, {} frames accepted",
        r.endpoint, r.duration_s, r.bytes, c.accepted
    )?;
    writeln!(
        out,
        "dropped: garbage {} B, crc {}, truncated {}, unknown message {}, parse {}, flags {}, unsigned {}, bad signature {}",
        c.garbage_bytes, c.crc, c.truncated, c.unknown_message, c.parse, c.unsupported_flags,
        c.unsigned, c.bad_signature
    )?;
    if r.senders.is_empty() {
        writeln!(out, "no frames")?;
    }
    for s in &r.senders {
        writeln!(
            out,
            "sender {}:{}  frames {}  lost {}  duplicates {}  signed {}  mavlink1 {}",
            s.system_id, s.component_id, s.frames, s.lost, s.duplicates, s.signed, s.mavlink1
        )?;
        for m in &s.messages {
            match m.rate_hz {
                Some(hz) => writeln!(out, "  {:<32} {:>7}  {:8.2} Hz", m.name, m.count, hz)?,
                None => writeln!(out, "  {:<32} {:>7}", m.name, m.count)?,
            }
        }
    }
    Ok(())
}

/// The text of a STATUSTEXT (up to its first NUL).
fn status_text(st: &STATUSTEXT_DATA) -> String {
    let raw: &[u8] = &st.text[..];
    let end = raw.iter().position(|b| *b == 0).unwrap_or(raw.len());
    String::from_utf8_lossy(&raw[..end]).into_owned()
}

/// The answer to an arm or disarm command.
#[derive(Debug, Clone, Serialize)]
pub struct ArmReport {
    pub command: &'static str,
    /// `MAV_RESULT_…`, or `null` when nothing answered.
    pub result: Option<String>,
    pub from_system: Option<u32>,
    pub from_component: Option<u8>,
    pub attempts: u32,
    pub elapsed_s: f64,
    /// STATUSTEXTs the target sent meanwhile (why it refused, usually).
    pub status_texts: Vec<String>,
}

fn arm(a: &ArmArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let timeout = positive("timeout", a.timeout)?;
    let interval = positive("interval", a.interval)?;
    let mut link = Link::open(&a.link)?;
    let what = if a.disarm { "disarm" } else { "arm" };
    let start = Instant::now();
    let mut attempts = 0u32;
    let mut next_send = 0.0;
    let mut answer: Option<(MavResult, u32, u8)> = None;
    let mut texts: Vec<String> = Vec::new();
    let (ts, tc) = (a.target.target_system, a.target.target_component);
    while answer.is_none() {
        let t = start.elapsed().as_secs_f64();
        if t >= timeout {
            break;
        }
        if t >= next_send {
            link.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                target_system: ts,
                target_component: tc,
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                confirmation: attempts.min(255) as u8,
                param1: if a.disarm { 0.0 } else { 1.0 },
                ..COMMAND_LONG_DATA::default()
            }))?;
            attempts += 1;
            next_send += interval;
        }
        link.poll(&mut |d| {
            let from_target =
                d.header.system_id == u32::from(ts) && (tc == 0 || d.header.component_id == tc);
            match &d.message {
                MavMessage::COMMAND_ACK(ack)
                    if from_target && ack.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM =>
                {
                    answer.get_or_insert((ack.result, d.header.system_id, d.header.component_id));
                }
                MavMessage::STATUSTEXT(st) if from_target && texts.len() < 32 => {
                    texts.push(status_text(st));
                }
                _ => {}
            }
        })?;
    }
    // Give the reason a moment to arrive after a refusal (it may follow the ACK).
    if answer.is_some_and(|(r, _, _)| r != MavResult::MAV_RESULT_ACCEPTED) && texts.is_empty() {
        let until = Instant::now() + Duration::from_millis(200);
        while Instant::now() < until && texts.is_empty() {
            link.poll(&mut |d| {
                if let MavMessage::STATUSTEXT(st) = &d.message {
                    if d.header.system_id == u32::from(ts) {
                        texts.push(status_text(st));
                    }
                }
            })?;
        }
    }
    let report = ArmReport {
        command: what,
        result: answer.map(|(r, _, _)| format!("{r:?}")),
        from_system: answer.map(|(_, s, _)| s),
        from_component: answer.map(|(_, _, c)| c),
        attempts,
        elapsed_s: start.elapsed().as_secs_f64(),
        status_texts: texts.clone(),
    };
    if !a.json {
        for t in &texts {
            writeln!(out, "status: {t}")?;
        }
    }
    if a.json {
        serde_json::to_writer(&mut *out, &report).map_err(std::io::Error::from)?;
        writeln!(out)?;
    }
    match answer {
        Some((MavResult::MAV_RESULT_ACCEPTED, s, c)) => {
            if !a.json {
                writeln!(
                    out,
                    "{what}: accepted by {s}:{c} after {attempts} command(s)"
                )?;
            }
            Ok(())
        }
        Some((r, s, c)) => Err(CliError::Refused(format!("{what}: {r:?} from {s}:{c}"))),
        None => Err(CliError::Link(format!(
            "{what}: no COMMAND_ACK from {ts}:{tc} within {timeout} s ({attempts} command(s) sent)"
        ))),
    }
}

/// The SET_POSITION_TARGET_LOCAL_NED for a world-frame (z-up) position and optional yaw.
pub fn position_target(target: &TargetArgs, p: [f64; 3], yaw: Option<f64>) -> MavMessage {
    let ned = world_to_ned(&Vector3::new(p[0], p[1], p[2]));
    let mut mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    if yaw.is_none() {
        mask |= PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
    }
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        target_system: target.target_system,
        target_component: target.target_component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: mask,
        x: ned.x as f32,
        y: ned.y as f32,
        z: ned.z as f32,
        // Yaw about z up is minus the yaw about NED's z down.
        yaw: yaw.map_or(0.0, |y| -y as f32),
        ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
    })
}

fn goto(a: &GotoArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let p = [a.x, a.y, a.z];
    if p.iter().any(|v| !v.is_finite()) || a.yaw.is_some_and(|y| !y.is_finite()) {
        return Err(CliError::Invalid(
            "--x, --y, --z and --yaw must be finite".into(),
        ));
    }
    if a.repeat == 0 {
        return Err(CliError::Invalid("--repeat must be at least 1".into()));
    }
    let mut link = Link::open(&a.link)?;
    let msg = position_target(&a.target, p, a.yaw);
    for i in 0..a.repeat {
        if i > 0 {
            std::thread::sleep(Duration::from_millis(100));
        }
        link.send(&msg)?;
    }
    if a.json {
        let j = serde_json::json!({
            "target_system": a.target.target_system,
            "target_component": a.target.target_component,
            "position_m": p,
            "yaw_rad": a.yaw,
            "sent": a.repeat,
        });
        writeln!(out, "{j}")?;
    } else {
        writeln!(
            out,
            "sent SET_POSITION_TARGET_LOCAL_NED ×{} to {}:{}: world ({}, {}, {}) m{}",
            a.repeat,
            a.target.target_system,
            a.target.target_component,
            a.x,
            a.y,
            a.z,
            a.yaw.map_or(String::new(), |y| format!(", yaw {y} rad"))
        )?;
    }
    Ok(())
}

/// The most waypoints `ground mav trajectory` streams (as the firmware's configured ones).
pub const TRAJECTORY_CAPACITY: usize = 512;

fn trajectory(a: &TrajectoryArgs, out: &mut dyn Write) -> Result<(), CliError> {
    use fahex_core::trajectory::{Trajectory, Waypoint};
    let rate = positive("--rate", a.rate)?;
    let scale = positive("--time-scale", a.time_scale)?;
    if !(a.hold >= 0.0 && a.hold.is_finite()) {
        return Err(CliError::Invalid(
            "--hold must be non-negative and finite".into(),
        ));
    }
    let wps = fahex_core::config::load_trajectory(&a.file)?;
    let t0 = wps[0].t_s;
    let scaled: Vec<Waypoint> = wps
        .iter()
        .map(|w| Waypoint::new(t0 + (w.t_s - t0) * scale, w.position_m, w.rpy_rad))
        .collect();
    let traj = Box::new(
        Trajectory::<TRAJECTORY_CAPACITY>::new(&scaled)
            .map_err(|e| CliError::Invalid(format!("{}: {e}", a.file.display())))?,
    );
    let duration = traj.duration_s();
    let period = 1.0 / rate;
    let total = duration + a.hold;
    let mut sent = 0u64;
    if !a.dry_run {
        let mut link = Link::open(&a.link)?;
        let start = Instant::now();
        let mut next_progress = 1.0;
        // One sample at time zero and one every period up to the end of the hold.
        let count = (total * rate + 1e-9).floor() as u64 + 1;
        for k in 0..count {
            let due = k as f64 * period;
            let wait = due - start.elapsed().as_secs_f64();
            if wait > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
            let el = start.elapsed().as_secs_f64();
            let sample = traj.sample(t0 + el);
            let to = Peer {
                system_id: a.target.target_system,
                component_id: a.target.target_component,
            };
            for m in setpoint_messages(&sample, to, (el * 1e3) as u32, true) {
                link.send(&m)?;
                sent += 1;
            }
            // Keep the receive side drained (a udpin peer learns our address from it).
            link.poll(&mut |_| {})?;
            if !a.quiet && el >= next_progress {
                next_progress += 1.0;
                let p = sample.pose.pos;
                eprintln!(
                    "t {el:6.1} / {total:.1} s  reference ({:.3}, {:.3}, {:.3}) m",
                    p.x, p.y, p.z
                );
            }
        }
    }
    let first = traj.sample(t0).pose.pos;
    let last = traj.sample(traj.end_s()).pose.pos;
    if a.json {
        let j = serde_json::json!({
            "file": a.file.display().to_string(),
            "waypoints": traj.len(),
            "duration_s": duration,
            "time_scale": scale,
            "rate_hz": rate,
            "hold_s": a.hold,
            "messages_sent": sent,
            "dry_run": a.dry_run,
            "first_position_m": [first.x, first.y, first.z],
            "last_position_m": [last.x, last.y, last.z],
        });
        writeln!(out, "{j}")?;
    } else {
        writeln!(
            out,
            "{} {} waypoints over {:.2} s at {} Hz to {}:{} ({} messages), then held {:.1} s at \
             ({:.3}, {:.3}, {:.3}) m",
            if a.dry_run {
                "would stream"
            } else {
                "streamed"
            },
            traj.len(),
            duration,
            rate,
            a.target.target_system,
            a.target.target_component,
            sent,
            a.hold,
            last.x,
            last.y,
            last.z
        )?;
    }
    Ok(())
}
