//! A ground-station socket: a UDP port on 127.0.0.1 that the firmware sends its telemetry to
//! (`--gcs udpout:127.0.0.1:PORT`), decoded on a background thread into a [`Telemetry`]
//! snapshot (message counts, flight mode, position, status texts, named values, link errors).

use std::collections::{BTreeMap, BTreeSet};
use std::io;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use fahex_sim::mavio::Decoder;
use mavlink::dialects::common::{MavMessage, MavModeFlag};
use mavlink::Message;
use serde::Serialize;

/// The firmware's flight mode as its HEARTBEAT `custom_mode` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FirmwareMode {
    Disarmed,
    Nmpc,
    Fallback,
    Unknown(u32),
}

impl FirmwareMode {
    /// From HEARTBEAT `custom_mode` (0 standby, 1 position, 2 fallback, 3 take-off, 4 land:
    /// docs/ground-station.md); the NMPC flies position, take-off and land.
    pub fn from_custom_mode(m: u32) -> Self {
        match m {
            0 => Self::Disarmed,
            1 | 3 | 4 => Self::Nmpc,
            2 => Self::Fallback,
            other => Self::Unknown(other),
        }
    }

    /// A short label for progress lines.
    pub fn label(&self) -> String {
        match self {
            Self::Disarmed => "disarmed".into(),
            Self::Nmpc => "NMPC".into(),
            Self::Fallback => "fallback".into(),
            Self::Unknown(m) => format!("mode {m}"),
        }
    }
}

/// What the socket has received so far. Times are seconds since the socket was opened.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Telemetry {
    /// Valid frames.
    pub frames: u64,
    /// Valid frames per message name.
    pub messages: BTreeMap<String, u64>,
    /// (system id, component id) of every sender.
    pub senders: BTreeSet<(u32, u8)>,
    /// HEARTBEAT `type` of the latest heartbeat (MAV_TYPE value).
    pub heartbeat_type: Option<u32>,
    /// Mode of the latest heartbeat.
    pub mode: Option<FirmwareMode>,
    /// Every mode the heartbeats reported, in order of first appearance.
    pub modes_seen: Vec<FirmwareMode>,
    /// Whether any heartbeat had SAFETY_ARMED set.
    pub armed_seen: bool,
    /// Latest LOCAL_POSITION_NED converted to the world frame (z-up: x north, y west), m.
    pub position_m: Option<[f64; 3]>,
    /// When the latest frame arrived, s.
    pub last_frame_s: Option<f64>,
    /// STATUSTEXT messages with their arrival times, s.
    pub texts: Vec<(f64, String)>,
    /// Latest NAMED_VALUE_FLOAT per name.
    pub named: BTreeMap<String, f32>,
    /// Bytes outside any valid frame.
    pub garbage_bytes: u64,
    /// Frame candidates with a bad CRC.
    pub crc_errors: u64,
    /// Frames missing from the sender's sequence numbers.
    pub sequence_gaps: u64,
}

/// The socket and its decoding thread (stopped on drop).
#[derive(Debug)]
pub struct GcsMonitor {
    port: u16,
    state: Arc<Mutex<Telemetry>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl GcsMonitor {
    /// Binds a new socket on 127.0.0.1 (an ephemeral port) and starts decoding.
    pub fn bind() -> io::Result<Self> {
        let sock = UdpSocket::bind("127.0.0.1:0")?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))?;
        let port = sock.local_addr()?.port();
        let state = Arc::new(Mutex::new(Telemetry::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (st, sp) = (state.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("gcs-monitor".into())
            .spawn(move || decode_loop(&sock, &st, &sp))?;
        Ok(Self {
            port,
            state,
            stop,
            thread: Some(thread),
        })
    }

    /// The local port.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The firmware `--gcs` endpoint that sends to this socket.
    pub fn firmware_endpoint(&self) -> String {
        format!("udpout:127.0.0.1:{}", self.port)
    }

    /// A copy of what has been received.
    pub fn snapshot(&self) -> Telemetry {
        self.state.lock().map(|t| t.clone()).unwrap_or_default()
    }
}

impl Drop for GcsMonitor {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn decode_loop(sock: &UdpSocket, state: &Mutex<Telemetry>, stop: &AtomicBool) {
    let start = Instant::now();
    let mut dec = Decoder::new();
    let mut buf = vec![0u8; 65536];
    while !stop.load(Ordering::Relaxed) {
        let n = match sock.recv(&mut buf) {
            Ok(n) => n,
            Err(e)
                if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::TimedOut =>
            {
                continue
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
        };
        dec.push(&buf[..n]);
        let t = start.elapsed().as_secs_f64();
        let Ok(mut s) = state.lock() else { return };
        while let Some((h, m)) = dec.next_message() {
            s.frames += 1;
            s.last_frame_s = Some(t);
            s.senders.insert((h.system_id, h.component_id));
            *s.messages.entry(m.message_name().to_string()).or_default() += 1;
            record(&mut s, t, &m);
        }
        s.garbage_bytes = dec.stats.garbage_bytes;
        s.crc_errors = dec.stats.crc_errors;
        s.sequence_gaps = dec.stats.sequence_gaps;
    }
}

fn record(s: &mut Telemetry, t: f64, m: &MavMessage) {
    match m {
        MavMessage::HEARTBEAT(hb) => {
            let mode = FirmwareMode::from_custom_mode(hb.custom_mode);
            s.heartbeat_type = Some(hb.mavtype as u32);
            s.mode = Some(mode);
            if !s.modes_seen.contains(&mode) {
                s.modes_seen.push(mode);
            }
            s.armed_seen |= hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            // NED → world z-up (x north, y west, z up).
            s.position_m = Some([f64::from(p.x), -f64::from(p.y), -f64::from(p.z)]);
        }
        MavMessage::STATUSTEXT(st) => {
            let text = st.text.to_str().unwrap_or("").trim_end_matches('\0');
            s.texts.push((t, text.to_string()));
        }
        MavMessage::NAMED_VALUE_FLOAT(v) => {
            let name = v.name.to_str().unwrap_or("").trim_end_matches('\0');
            s.named.insert(name.to_string(), v.value);
        }
        _ => {}
    }
}
