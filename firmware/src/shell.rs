//! The real-time shell: opens the links, runs one reader and one writer thread per link, and
//! drives the [`FlightLoop`] at the estimator rate on the monotonic clock.
//!
//! The control thread never blocks on I/O: inputs arrive through a bounded channel it drains
//! with `try_recv`, outputs leave through bounded channels it fills with `try_send` (a full
//! queue drops the message and counts it). A dead or slow link therefore only loses its own
//! messages. Readers check each frame (CRC, signature, sender, datagram source) before it is
//! decoded, and count everything they drop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use crate::config::{read_signing_key, ConfigError, FirmwareConfig};
use crate::control::Controller;
use crate::flight::{Clock, FlightLoop, Input, Outputs, ShellStatus};
use crate::flightlog::{LogHeader, LogWriter, Record};
use crate::mav::codec::{Codec, Decoded, LinkRole, ParamRequest};
use crate::mav::endpoint::{self, Endpoint, Received, SourceFilter};
use crate::mav::frame::{Drop, Encoder, FrameCheck, FrameParser, RxCounters, SenderFilter};

const INBOUND_CAPACITY: usize = 1024;
const OUTBOUND_CAPACITY: usize = 64;
const LOG_CAPACITY: usize = 256;
const TIMING_SAMPLES: usize = 8192;

/// Endpoints and options of one run (the configuration's links, overridden on the command line).
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub autopilot: String,
    pub mocap: String,
    pub gcs: Vec<String>,
    pub log: Option<std::path::PathBuf>,
    /// Stop after this long (None: run until killed).
    pub duration_s: Option<f64>,
    /// Hash of the configuration file (for the log header).
    pub config_hash: u64,
    /// Where accepted parameter sets are saved (its values already applied to the
    /// configuration `run` is given).
    pub params: Option<crate::params::ParamStore>,
}

/// Timing of the control steps that ran the nominal controller.
#[derive(Debug, Clone, Default)]
pub struct StepTiming {
    /// CPU (wall) time of each control step that ran a solve, s (last 8192).
    pub solve_steps_s: Vec<f64>,
    /// Worst step of any kind, s.
    pub max_step_s: f64,
    pub steps: u64,
    pub overruns: u64,
}

impl StepTiming {
    /// (min, median, max) of the solve steps, s.
    pub fn summary(&self) -> Option<(f64, f64, f64)> {
        if self.solve_steps_s.is_empty() {
            return None;
        }
        let mut v = self.solve_steps_s.clone();
        v.sort_by(f64::total_cmp);
        Some((v[0], v[v.len() / 2], v[v.len() - 1]))
    }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub timing: StepTiming,
    pub counters: crate::flight::LoopCounters,
    pub failsafe: fahex_core::failsafe::FailsafeCounters,
    pub status: ShellStatus,
}

struct MonotonicClock(Instant);

impl Clock for MonotonicClock {
    fn now_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

struct Link {
    counters: Arc<RxCounters>,
    tx: SyncSender<MavMessage>,
    threads: Vec<JoinHandle<()>>,
}

struct LinkSpec<'a> {
    name: &'static str,
    endpoint: &'a str,
    role: LinkRole,
    senders: SenderFilter,
    source: Option<SourceFilter>,
    signing_key: Option<[u8; 32]>,
    link_id: u8,
    /// Our component id on this link.
    component_id: u8,
}

/// Errors that stop the program before or while opening the links.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    #[error("{0}")]
    Config(#[from] ConfigError),
    #[error("cannot open the {name} link `{endpoint}`: {source}")]
    Open {
        name: &'static str,
        endpoint: String,
        source: std::io::Error,
    },
    #[error("cannot create the log {path}: {source}")]
    Log {
        path: String,
        source: std::io::Error,
    },
}

/// Parameter requests from the ground-station readers to the parameter server.
const PARAM_CAPACITY: usize = 64;

#[allow(clippy::too_many_arguments)]
fn open_link(
    spec: &LinkSpec,
    start: Instant,
    codec: Codec,
    system_id: u8,
    inbound: &SyncSender<(Input, ())>,
    params: Option<&SyncSender<ParamRequest>>,
    stop: &Arc<AtomicBool>,
) -> Result<Link, ShellError> {
    let ep = Endpoint::parse(spec.endpoint).map_err(|e| ShellError::Open {
        name: spec.name,
        endpoint: spec.endpoint.to_string(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()),
    })?;
    let (mut rx, mut txh) = endpoint::open(&ep).map_err(|source| ShellError::Open {
        name: spec.name,
        endpoint: spec.endpoint.to_string(),
        source,
    })?;
    let counters = Arc::new(RxCounters::default());
    let datagram = ep.is_datagram();
    let check = FrameCheck::new(spec.senders.clone(), spec.signing_key, spec.link_id);
    let source = spec.source;
    let role = spec.role;
    let rc = counters.clone();
    let inbound = inbound.clone();
    let params = params.cloned();
    let stop_r = stop.clone();
    let reader = std::thread::Builder::new()
        .name(format!("rx-{}", spec.name))
        .spawn(move || {
            let mut parser = FrameParser::new();
            let mut buf = vec![0u8; 65536];
            while !stop_r.load(Ordering::Relaxed) {
                let got = match rx.recv(&mut buf) {
                    Ok(g) => g,
                    Err(_) => {
                        std::thread::sleep(Duration::from_millis(100));
                        continue;
                    }
                };
                let t = start.elapsed().as_secs_f64();
                let mut accepted = false;
                let mut on_frame = |d: crate::mav::frame::Decoded| {
                    accepted = true;
                    match codec.decode(role, t, &d.header, &d.message) {
                        Decoded::Input(i) => {
                            if let Err(TrySendError::Full(_)) = inbound.try_send((i, ())) {
                                rc.count(Drop::QueueFull, 1);
                            }
                        }
                        Decoded::Param(r) => match &params {
                            Some(p) => {
                                if let Err(TrySendError::Full(_)) = p.try_send(r) {
                                    rc.count(Drop::QueueFull, 1);
                                }
                            }
                            None => rc.count(Drop::Unexpected, 1),
                        },
                        Decoded::Ignored => {}
                        Decoded::Unexpected => rc.count(Drop::Unexpected, 1),
                    }
                };
                match got {
                    Received::Nothing => {}
                    Received::Stream(n) => {
                        parser.push_stream(&buf[..n], &check, &rc, &mut on_frame)
                    }
                    Received::Datagram(n, from) => {
                        if source.is_some_and(|s| !s.allows(&from)) {
                            rc.count(Drop::WrongSource, 1);
                            continue;
                        }
                        if datagram {
                            parser.push_datagram(&buf[..n], &check, &rc, &mut on_frame);
                        } else {
                            parser.push_stream(&buf[..n], &check, &rc, &mut on_frame);
                        }
                        if accepted {
                            rx.accept_peer(from);
                        }
                    }
                }
            }
        })
        .expect("spawn reader thread");
    let (tx, out_rx): (SyncSender<MavMessage>, Receiver<MavMessage>) =
        mpsc::sync_channel(OUTBOUND_CAPACITY);
    let wc = counters.clone();
    let key = spec.signing_key;
    let link_id = spec.link_id;
    let component_id = spec.component_id;
    let writer = std::thread::Builder::new()
        .name(format!("tx-{}", spec.name))
        .spawn(move || {
            let mut enc = Encoder::new(system_id, component_id, key, link_id);
            // Runs until the control loop drops its sender, after sending everything queued
            // (the shutdown's disarm command included).
            while let Ok(m) = out_rx.recv() {
                let raw = enc.encode(&m);
                if txh.send(raw.raw_bytes()).is_err() {
                    wc.count_tx_dropped();
                }
            }
        })
        .expect("spawn writer thread");
    Ok(Link {
        counters,
        tx,
        threads: vec![reader, writer],
    })
}

/// PARAM_VALUE for parameter `index` of `cfg`.
fn param_value(cfg: &FirmwareConfig, index: usize) -> Option<MavMessage> {
    use mavlink::dialects::common::{MavParamType, PARAM_VALUE_DATA};
    let p = crate::params::PARAMS.get(index)?;
    Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: crate::mav::codec::wire_f32((p.get)(cfg)),
        param_count: crate::params::PARAMS.len() as u16,
        param_index: index as u16,
        param_id: p.name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
}

/// The parameter server (its own thread, so that validation may allocate): answers
/// PARAM_REQUEST_LIST and PARAM_REQUEST_READ, and checks each PARAM_SET like the TOML file
/// before the flight loop applies it. Every answer goes to all ground-station links; a refusal
/// echoes the value in force and says why in a STATUSTEXT.
fn serve_params(
    mut cfg: FirmwareConfig,
    mut store: Option<crate::params::ParamStore>,
    requests: Receiver<ParamRequest>,
    links: Vec<SyncSender<MavMessage>>,
    inbound: SyncSender<(Input, ())>,
    armed: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) {
    use crate::params::{index_of, set, SetError, PARAMS};
    use mavlink::dialects::common::{MavSeverity, STATUSTEXT_DATA};
    let send = |m: MavMessage| {
        for l in &links {
            let _ = l.send(m.clone());
        }
    };
    let text = |t: &str| {
        let t: String = t.chars().take(50).collect();
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: t.as_str().into(),
            ..STATUSTEXT_DATA::default()
        })
    };
    let name_of = |n: &[u8; 16]| {
        let end = n.iter().position(|b| *b == 0).unwrap_or(16);
        String::from_utf8_lossy(&n[..end]).into_owned()
    };
    while !stop.load(Ordering::Relaxed) {
        let r = match requests.recv_timeout(endpoint::READ_TIMEOUT) {
            Ok(r) => r,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match r {
            ParamRequest::List => {
                for i in 0..PARAMS.len() {
                    send(param_value(&cfg, i).expect("index in range"));
                    // Paced, so that the telemetry queues keep room.
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
            ParamRequest::Read { index, name } => {
                let i = if index >= 0 {
                    Some(index as usize)
                } else {
                    index_of(&name_of(&name))
                };
                if let Some(m) = i.and_then(|i| param_value(&cfg, i)) {
                    send(m);
                }
            }
            ParamRequest::Set { name, value } => {
                let name = name_of(&name);
                let Some(i) = index_of(&name) else {
                    send(text(&format!("param {name}: unknown")));
                    continue;
                };
                match set(&mut cfg, i, f64::from(value), armed.load(Ordering::Relaxed)) {
                    Ok(()) => {
                        let tunables = crate::params::Tunables::of(&cfg);
                        let _ = inbound.send((Input::Tune { index: i, tunables }, ()));
                        if let Some(store) = store.as_mut() {
                            if let Err(e) = store.record(&name, (PARAMS[i].get)(&cfg)) {
                                send(text(&format!("{name}: not saved: {e}")));
                            }
                        }
                    }
                    Err(SetError::Armed) => send(text(&format!("{name}: refused while armed"))),
                    Err(SetError::Invalid(why)) => send(text(&format!("{name}: {why}"))),
                    Err(SetError::Unknown) => {}
                }
                send(param_value(&cfg, i).expect("index in range"));
            }
        }
    }
}

fn offer(link: &Link, m: MavMessage) {
    if link.tx.try_send(m).is_err() {
        link.counters.count_tx_dropped();
    }
}

/// Runs the firmware until `duration_s` or until `stop` is set (the binary sets it on SIGTERM
/// and SIGINT) with the given nominal controller. Configuration and link errors are returned
/// before anything is armed.
///
/// Shutdown: if armed, one more step disarms by the normal path (the low-level controller gets
/// COMMAND_LONG disarm, the log the mode change); then the outbound queues are sent, the log is
/// flushed and closed, and the link threads end (within their read timeout).
pub fn run<C: Controller>(
    cfg: &FirmwareConfig,
    controller: C,
    opts: &RunOptions,
    stop: Arc<AtomicBool>,
) -> Result<RunReport, ShellError> {
    cfg.validate()?;
    let signing_key = match &cfg.security.signing_key_file {
        Some(p) => Some(read_signing_key(p)?),
        None => None,
    };
    let mocap_source = match &cfg.security.mocap_source {
        Some(s) => {
            Some(SourceFilter::parse(s).map_err(|e| ConfigError::new("security.mocap_source", e))?)
        }
        None => None,
    };
    let mut fl = FlightLoop::new(cfg, controller)?;
    let m = cfg.mavlink;
    let codec = Codec::from_config(cfg);
    let start = Instant::now();
    // The link threads have their own flag: they keep running through the shutdown step.
    let links_stop = Arc::new(AtomicBool::new(false));
    let (in_tx, in_rx) = mpsc::sync_channel::<(Input, ())>(INBOUND_CAPACITY);
    let (param_tx, param_rx) = mpsc::sync_channel::<ParamRequest>(PARAM_CAPACITY);
    let open = |spec: LinkSpec| {
        let params = (spec.role == LinkRole::Gcs).then_some(&param_tx);
        open_link(
            &spec,
            start,
            codec,
            m.system_id,
            &in_tx,
            params,
            &links_stop,
        )
    };
    let autopilot = open(LinkSpec {
        name: "autopilot",
        endpoint: &opts.autopilot,
        role: LinkRole::Autopilot,
        senders: SenderFilter::Exact {
            system_id: m.system_id,
            component_id: m.low_level_component_id,
        },
        source: None,
        signing_key: None,
        link_id: 0,
        component_id: m.component_id,
    })?;
    let mocap = open(LinkSpec {
        name: "mocap",
        endpoint: &opts.mocap,
        role: LinkRole::Mocap,
        senders: SenderFilter::Any,
        source: mocap_source,
        signing_key: None,
        link_id: 0,
        component_id: m.component_id,
    })?;
    let mut gcs = Vec::new();
    for ep in &opts.gcs {
        gcs.push(open(LinkSpec {
            name: "gcs",
            endpoint: ep,
            role: LinkRole::Gcs,
            senders: SenderFilter::Systems(cfg.security.gcs_system_ids.clone()),
            source: None,
            signing_key,
            link_id: cfg.security.signing_link_id,
            component_id: cfg.ground_station.component_id,
        })?);
    }
    let armed = Arc::new(AtomicBool::new(false));
    let param_thread = {
        let cfg = cfg.clone();
        let store = opts.params.clone();
        let links = gcs.iter().map(|l| l.tx.clone()).collect();
        let inbound = in_tx.clone();
        let armed = armed.clone();
        let stop = links_stop.clone();
        std::thread::Builder::new()
            .name("params".into())
            .spawn(move || serve_params(cfg, store, param_rx, links, inbound, armed, stop))
            .expect("spawn parameter thread")
    };
    drop(param_tx);
    drop(in_tx);

    // The log writer thread.
    let (log_tx, log_thread) = match &opts.log {
        Some(path) => {
            // A directory: one new file per run, named by the start time.
            let path = if path.is_dir() {
                let t = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                path.join(format!("flight-{t}.log"))
            } else {
                path.clone()
            };
            let path = &path;
            let f = std::fs::File::create(path).map_err(|source| ShellError::Log {
                path: path.display().to_string(),
                source,
            })?;
            let header = LogHeader::new(
                opts.config_hash,
                cfg.controller.period_s,
                cfg.estimator.rate_hz,
                cfg.controller.horizon as u32,
            );
            let mut w = LogWriter::new(std::io::BufWriter::new(f), &header).map_err(|source| {
                ShellError::Log {
                    path: path.display().to_string(),
                    source,
                }
            })?;
            let (tx, rx) = mpsc::sync_channel::<Record>(LOG_CAPACITY);
            let h = std::thread::Builder::new()
                .name("log".into())
                .spawn(move || {
                    let mut last_flush = Instant::now();
                    loop {
                        match rx.recv_timeout(Duration::from_millis(200)) {
                            Ok(r) => {
                                let _ = w.write(&r);
                            }
                            Err(mpsc::RecvTimeoutError::Timeout) => {}
                            Err(mpsc::RecvTimeoutError::Disconnected) => break,
                        }
                        if last_flush.elapsed() > Duration::from_secs(1) {
                            let _ = w.flush();
                            last_flush = Instant::now();
                        }
                    }
                    let _ = w.flush();
                })
                .expect("spawn log thread");
            (Some(tx), Some(h))
        }
        None => (None, None),
    };

    let clock = MonotonicClock(start);
    let step = Duration::from_secs_f64(1.0 / cfg.estimator.rate_hz);
    let mut next = start + step;
    let mut inputs: Vec<Input> = Vec::with_capacity(INBOUND_CAPACITY);
    let mut out = Outputs::default();
    let mut timing = StepTiming {
        solve_steps_s: Vec::with_capacity(TIMING_SAMPLES),
        ..StepTiming::default()
    };
    let mut overrun = false;
    let mut log_dropped = 0u64;
    let f_max = cfg.vehicle.f_max_n;
    let gcs_status = |gcs: &[Link]| {
        gcs.iter()
            .map(|l| l.counters.snapshot())
            .fold(Default::default(), |a: crate::mav::frame::RxSnapshot, b| {
                a.add(&b)
            })
    };
    let mut status = ShellStatus::default();
    let dispatch = |out: &Outputs, now: f64, log_dropped: &mut u64| {
        for msg in out.low_level.iter() {
            offer(&autopilot, codec.encode_low_level(msg, f_max, now));
        }
        for msg in out.gcs.iter() {
            let mm = codec.encode_gcs(msg);
            for l in &gcs {
                offer(l, mm.clone());
            }
        }
        if let Some(tx) = &log_tx {
            for r in out.log.iter() {
                if tx.try_send(*r).is_err() {
                    *log_dropped += 1;
                }
            }
        }
    };
    loop {
        let now_i = Instant::now();
        if next > now_i {
            std::thread::sleep(next - now_i);
        }
        let t0 = Instant::now();
        let now = (t0 - start).as_secs_f64();
        if stop.load(Ordering::Relaxed) || opts.duration_s.is_some_and(|d| now >= d) {
            break;
        }
        inputs.clear();
        while inputs.len() < INBOUND_CAPACITY {
            match in_rx.try_recv() {
                Ok((i, ())) => inputs.push(i),
                Err(_) => break,
            }
        }
        status = ShellStatus {
            overrun,
            autopilot: autopilot.counters.snapshot(),
            mocap: mocap.counters.snapshot(),
            gcs: gcs_status(&gcs),
        };
        let periods_before = fl.counters().control_periods;
        fl.step(now, &inputs, &status, &clock, &mut out);
        armed.store(
            fl.mode() != fahex_core::failsafe::Mode::Disarmed,
            Ordering::Relaxed,
        );
        dispatch(&out, now, &mut log_dropped);
        let dt = t0.elapsed().as_secs_f64();
        timing.steps += 1;
        timing.max_step_s = timing.max_step_s.max(dt);
        if fl.counters().control_periods != periods_before {
            let n = fl.counters().control_periods as usize;
            if timing.solve_steps_s.len() < TIMING_SAMPLES {
                timing.solve_steps_s.push(dt);
            } else {
                timing.solve_steps_s[n % TIMING_SAMPLES] = dt;
            }
        }
        next += step;
        overrun = Instant::now() > next;
        if overrun {
            timing.overruns += 1;
            // Keep the fixed schedule, but never try to catch up more than one step.
            let now_i = Instant::now();
            if now_i > next + step {
                next = now_i;
            }
        }
    }
    if fl.mode() != fahex_core::failsafe::Mode::Disarmed {
        // Leaving while armed: disarm by the normal path now, rather than leaving the rotors
        // to the low-level controller's setpoint timeout.
        fl.request_disarm();
        inputs.clear();
        while let Ok((i, ())) = in_rx.try_recv() {
            if inputs.len() == INBOUND_CAPACITY {
                break;
            }
            inputs.push(i);
        }
        let now = start.elapsed().as_secs_f64();
        fl.step(now, &inputs, &status, &clock, &mut out);
        dispatch(&out, now, &mut log_dropped);
        if fl.mode() != fahex_core::failsafe::Mode::Disarmed {
            offer(
                &autopilot,
                codec.encode_low_level(&crate::flight::LowLevelMsg::Arm(false), f_max, now),
            );
        }
    }
    // The final counters, so that the log's last record has the whole run.
    if let Some(tx) = &log_tx {
        let status = ShellStatus {
            overrun,
            autopilot: autopilot.counters.snapshot(),
            mocap: mocap.counters.snapshot(),
            gcs: gcs_status(&gcs),
        };
        let _ = tx.try_send(Record::Counters(
            fl.counters_record(start.elapsed().as_secs_f64(), &status),
        ));
    }
    let _ = log_dropped;
    drop(log_tx);
    if let Some(h) = log_thread {
        let _ = h.join();
    }
    // Dropping the senders lets each writer send what is queued and end; the flag ends the
    // readers.
    let mut links = vec![autopilot, mocap];
    links.extend(gcs);
    let mut threads = Vec::new();
    for l in links {
        drop(l.tx);
        threads.extend(l.threads);
    }
    links_stop.store(true, Ordering::Relaxed);
    // The parameter server holds senders of the ground-station writers: it ends first.
    let _ = param_thread.join();
    for t in threads {
        let _ = t.join();
    }
    Ok(RunReport {
        timing,
        counters: fl.counters(),
        failsafe: fl.failsafe_counters(),
        status,
    })
}
