//! The flight log: postcard records, each COBS-framed (terminated by a zero byte) so a reader
//! can resynchronise after a torn write. The first frame is a [`LogHeader`] (magic, format
//! version, configuration hash); every later frame is a [`Record`].
//!
//! [`LogReader`] reads it back (the ground tools convert it to CSV and plots).

use std::io::{self, BufRead, BufReader, Read, Write};

use serde::{Deserialize, Serialize};

use crate::mav::frame::RxSnapshot;

/// Identifies a fahex flight log.
pub const LOG_MAGIC: [u8; 8] = *b"FAHEXLOG";
/// Bumped on any incompatible change of [`Record`].
pub const LOG_FORMAT_VERSION: u16 = 3;
/// Largest encoded frame (a period record is about 400 bytes).
pub const MAX_RECORD_BYTES: usize = 1024;

/// The first frame of every log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LogHeader {
    pub magic: [u8; 8],
    pub version: u16,
    /// FNV-1a hash of the configuration file's bytes.
    pub config_hash: u64,
    /// Control period T, s.
    pub period_s: f64,
    /// Estimator rate, Hz.
    pub rate_hz: f64,
    /// Prediction horizon N.
    pub horizon: u32,
    /// Seconds since the Unix epoch when the log was opened (0 when unknown).
    pub unix_time_s: f64,
}

impl LogHeader {
    pub fn new(config_hash: u64, period_s: f64, rate_hz: f64, horizon: u32) -> Self {
        let unix_time_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        Self {
            magic: LOG_MAGIC,
            version: LOG_FORMAT_VERSION,
            config_hash,
            period_s,
            rate_hz,
            horizon,
            unix_time_s,
        }
    }
}

/// Failsafe cause and flight mode as logged: the core's own types (serialized by variant
/// index, in their declaration order).
pub use fahex_core::failsafe::{Cause as CauseCode, Mode as ModeCode};

/// Solver by-products of one period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveRecord {
    /// 0 converged, 1 iteration cap, 2 deadline, 255 failed.
    pub outcome: u8,
    pub iterations: u32,
    pub cost: f64,
    /// CPU time of the solve as measured by the loop's clock, s.
    pub solve_time_s: f64,
}

/// One commanded period: estimate, reference, command, solver status and timing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeriodRecord {
    pub t_s: f64,
    pub mode: ModeCode,
    /// Estimated world position, m (z up).
    pub position_m: [f64; 3],
    /// Estimated attitude quaternion `(w, x, y, z)`, body → world.
    pub attitude: [f64; 4],
    /// Estimated body twist `[v; ω]`.
    pub twist: [f64; 6],
    pub mocap_age_s: f64,
    pub ref_position_m: [f64; 3],
    pub ref_attitude: [f64; 4],
    /// Control acceleration `[u_tr; u_rot]`, body frame.
    pub accel: [f64; 6],
    /// Commanded body rate, rad/s.
    pub rate_cmd: [f64; 3],
    /// Commanded body force, N.
    pub force_cmd_n: [f64; 3],
    pub saturated: bool,
    /// The nominal solve of this period (absent in fallback steps without a solve).
    pub solve: Option<SolveRecord>,
    /// The force observer's estimate of the unmodelled acceleration, world frame, m/s² (the
    /// external force over the model's mass).
    pub disturbance_m_s2: [f64; 3],
    /// The rate observer's estimate of the angular acceleration the low level does not absorb,
    /// body frame, rad/s² (the unmodelled torque over the model's inertia).
    pub angular_disturbance_rad_s2: [f64; 3],
    /// The rotors' estimated thrust efficiencies (1 healthy), rotors 1 to 6
    /// ([`fahex_core::observer::RotorEfficiency`]).
    pub rotor_efficiency: [f64; 6],
}

/// Something that happened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum EventKind {
    ModeChange {
        from: ModeCode,
        to: ModeCode,
        cause: Option<CauseCode>,
    },
    ArmRefused {
        cause: Option<CauseCode>,
    },
    ReferenceSet {
        position_m: [f64; 3],
    },
    ReferenceRejected,
    LowLevelNotArmed,
    LowLevelDisarmed,
    FallbackUnavailable,
    SecurityRejects {
        total: u32,
    },
    /// The force observer's estimate went beyond its limit (m/s², world frame, clamped).
    ObserverFault {
        disturbance_m_s2: [f64; 3],
    },
    /// A rotor's new state: number 1 to 6, its estimated efficiency (0 no thrust, 1 healthy),
    /// failed or degraded; named by the rotor monitor from the dynamics
    /// ([`fahex_core::failure::RotorMonitor`], `esc` None) or by the ESC telemetry
    /// ([`fahex_core::failure::EscMonitor`], `esc` what the ESC reported).
    RotorFault {
        rotor: u8,
        efficiency: f64,
        failed: bool,
        esc: Option<fahex_core::failure::EscFault>,
    },
    /// The configured trajectory began: its waypoint count and duration (s, after any time
    /// stretch).
    TrajectoryStarted {
        waypoints: u32,
        duration_s: f64,
    },
    /// The trajectory reached its last waypoint; the reference holds it.
    TrajectoryDone,
    /// The trajectory ended before its last waypoint, or was not started.
    TrajectoryStopped {
        reason: TrajectoryStop,
    },
    /// A ground station's moving reference stopped coming; the reference holds the last one.
    ReferenceStreamStopped,
    /// PX4 (the low level) is armed in OFFBOARD: the companion flies.
    Px4Offboard,
    /// PX4 left OFFBOARD for this custom main mode while armed, and flies by itself.
    Px4LeftOffboard {
        main_mode: u8,
    },
    /// PX4 refused the arming (`arm`) or the switch to OFFBOARD, with this MAV_RESULT.
    Px4Refused {
        arm: bool,
        result: u8,
    },
}

/// Why a trajectory ended early, as logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrajectoryStop {
    /// A ground-station reference or reposition took over.
    GroundStation,
    /// A take-off or landing moved the reference.
    TakeoffOrLanding,
    /// The fallback took over.
    Fallback,
    /// Its start came while the fallback was flying: not flown.
    NotStarted,
}

impl TrajectoryStop {
    /// A few words for messages.
    pub fn text(self) -> &'static str {
        match self {
            TrajectoryStop::GroundStation => "a ground-station reference",
            TrajectoryStop::TakeoffOrLanding => "a take-off or landing",
            TrajectoryStop::Fallback => "the fallback",
            TrajectoryStop::NotStarted => "the fallback flying at its start",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EventRecord {
    pub t_s: f64,
    pub kind: EventKind,
}

/// Periodic counters (once per second).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CountersRecord {
    pub t_s: f64,
    pub control_periods: u32,
    pub solver_failures: u32,
    pub deadline_stops: u32,
    pub iteration_cap_stops: u32,
    pub saturations: u32,
    pub blocked_non_finite: u32,
    pub deadline_overruns: u32,
    pub fallbacks: u32,
    pub failsafe_disarms: u32,
    pub refused_arms: u32,
    pub estimator_rejects: u32,
    /// Samples the observers and the rotor monitors refused (non-finite, out of order, an ESC
    /// beyond the six rotors).
    pub observer_rejects: u32,
    pub autopilot: RxSnapshot,
    pub mocap: RxSnapshot,
    pub gcs: RxSnapshot,
}

/// A log record after the header.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Record {
    Period(PeriodRecord),
    Event(EventRecord),
    Counters(CountersRecord),
}

/// Encodes a record (or header) as one COBS frame into `buf`; returns the used prefix.
pub fn encode_frame<'a, T: Serialize>(
    value: &T,
    buf: &'a mut [u8; MAX_RECORD_BYTES],
) -> Result<&'a [u8], postcard::Error> {
    let n = postcard::to_slice_cobs(value, &mut buf[..])?.len();
    Ok(&buf[..n])
}

/// Writes a log: the header, then records.
pub struct LogWriter<W: Write> {
    out: W,
    buf: Box<[u8; MAX_RECORD_BYTES]>,
}

impl<W: Write> LogWriter<W> {
    pub fn new(mut out: W, header: &LogHeader) -> io::Result<Self> {
        let mut buf = Box::new([0u8; MAX_RECORD_BYTES]);
        let f = encode_frame(header, &mut buf).map_err(io::Error::other)?;
        out.write_all(f)?;
        Ok(Self { out, buf })
    }

    pub fn write(&mut self, r: &Record) -> io::Result<()> {
        let f = encode_frame(r, &mut self.buf).map_err(io::Error::other)?;
        self.out.write_all(f)
    }

    /// Writes an already encoded frame.
    pub fn write_frame(&mut self, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(frame)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

/// Errors reading a log.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("reading the log: {0}")]
    Io(#[from] io::Error),
    #[error("not a fahex flight log (bad header)")]
    NotALog,
    #[error("log format version {0} is not supported (this reader knows {LOG_FORMAT_VERSION})")]
    Version(u16),
}

/// Reads a log written by [`LogWriter`]. Corrupt frames are skipped and counted.
pub struct LogReader<R: Read> {
    input: BufReader<R>,
    header: LogHeader,
    frame: Vec<u8>,
    /// Complete frames that did not decode to exactly one record (corrupt, or garbage between
    /// records).
    pub corrupt: u64,
    /// An unterminated final frame (the log was cut off mid-write): 0 or 1.
    pub truncated: u64,
}

impl<R: Read> LogReader<R> {
    pub fn new(input: R) -> Result<Self, LogError> {
        let mut input = BufReader::new(input);
        let mut frame = Vec::new();
        input.read_until(0, &mut frame)?;
        if frame.last() != Some(&0) {
            return Err(LogError::NotALog);
        }
        let header: LogHeader =
            postcard::from_bytes_cobs(&mut frame).map_err(|_| LogError::NotALog)?;
        if header.magic != LOG_MAGIC {
            return Err(LogError::NotALog);
        }
        if header.version != LOG_FORMAT_VERSION {
            return Err(LogError::Version(header.version));
        }
        Ok(Self {
            input,
            header,
            frame,
            corrupt: 0,
            truncated: 0,
        })
    }

    pub fn header(&self) -> &LogHeader {
        &self.header
    }

    /// The next record, `None` at the end (a torn final frame is counted in
    /// [`truncated`](Self::truncated)). A frame counts as a record only when it decodes and
    /// re-encodes to the same length (no trailing garbage); anything else is counted in
    /// [`corrupt`](Self::corrupt) and skipped.
    pub fn next_record(&mut self) -> Result<Option<Record>, LogError> {
        let mut check = [0u8; MAX_RECORD_BYTES];
        loop {
            self.frame.clear();
            let n = self.input.read_until(0, &mut self.frame)?;
            if n == 0 {
                return Ok(None);
            }
            if self.frame.last() != Some(&0) {
                self.truncated += 1;
                return Ok(None);
            }
            if n == 1 {
                // A lone terminator (e.g. zero padding after a crash) carries nothing.
                self.corrupt += 1;
                continue;
            }
            match postcard::from_bytes_cobs::<Record>(&mut self.frame) {
                Ok(r) if postcard::to_slice_cobs(&r, &mut check).map(|f| f.len()) == Ok(n) => {
                    return Ok(Some(r))
                }
                _ => self.corrupt += 1,
            }
        }
    }

    /// Frames skipped so far, corrupt or truncated.
    pub fn skipped(&self) -> u64 {
        self.corrupt + self.truncated
    }
}

impl<R: Read> Iterator for LogReader<R> {
    type Item = Result<Record, LogError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record().transpose()
    }
}

/// Order statistics of a sample taken from a log (e.g. the solve times, ms, or iterations of
/// the periods that ran the NMPC), as the log summaries report them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Finite values in the sample.
    pub count: usize,
    pub min: f64,
    /// The middle value (the mean of the two middle values for an even count).
    pub median: f64,
    /// Nearest-rank 95th percentile: the `⌈0.95·count⌉`-th smallest value.
    pub p95: f64,
    pub max: f64,
    pub mean: f64,
}

impl Stats {
    /// Of the finite values in `values` (non-finite ones are left out); `None` when there are
    /// none.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Self> {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let rank = |p: f64| v[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        Some(Self {
            count: n,
            min: v[0],
            median: if n % 2 == 1 {
                v[n / 2]
            } else {
                0.5 * (v[n / 2 - 1] + v[n / 2])
            },
            p95: rank(0.95),
            max: v[n - 1],
            mean: v.iter().sum::<f64>() / n as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_nearest_rank_and_median() {
        let s = Stats::of((1..=20).map(f64::from)).unwrap();
        assert_eq!(
            (s.count, s.min, s.median, s.p95, s.max),
            (20, 1.0, 10.5, 19.0, 20.0)
        );
        assert_eq!(s.mean, 10.5);
        let s = Stats::of([3.0, f64::NAN, 1.0, 2.0]).unwrap();
        assert_eq!(
            (s.count, s.min, s.median, s.p95, s.max),
            (3, 1.0, 2.0, 3.0, 3.0)
        );
        let s = Stats::of([3.0, 1.0, f64::NAN, 2.0, 5.0, 4.0]).unwrap();
        assert_eq!(
            (s.count, s.min, s.median, s.p95, s.max),
            (5, 1.0, 3.0, 5.0, 5.0)
        );
        assert!((s.mean - 3.0).abs() < 1e-12);
        assert!(Stats::of([f64::INFINITY]).is_none());
        assert!(Stats::of([]).is_none());
    }

    fn period(t: f64) -> Record {
        Record::Period(PeriodRecord {
            t_s: t,
            mode: ModeCode::Fallback(CauseCode::MocapLost),
            position_m: [1.0, -2.0, 0.8],
            attitude: [1.0, 0.0, 0.0, 0.0],
            twist: [0.1; 6],
            mocap_age_s: 0.01,
            ref_position_m: [0.0, 0.0, 0.8],
            ref_attitude: [1.0, 0.0, 0.0, 0.0],
            accel: [0.0, 0.0, 9.8, 0.0, 0.0, 0.0],
            rate_cmd: [0.0; 3],
            force_cmd_n: [0.0, 0.0, 6.174],
            saturated: false,
            solve: Some(SolveRecord {
                outcome: 0,
                iterations: 7,
                cost: 1.5,
                solve_time_s: 1e-4,
            }),
            disturbance_m_s2: [0.1, -0.2, -0.9],
            angular_disturbance_rad_s2: [2.0, -1.0, 0.5],
            rotor_efficiency: [1.0, 0.9, 1.0, 1.0, 0.7, 1.0],
        })
    }

    #[test]
    fn round_trip_and_resync_after_corruption() {
        let h = LogHeader::new(0xDEAD_BEEF, 0.05, 100.0, 20);
        let mut w = LogWriter::new(Vec::new(), &h).unwrap();
        let recs = [
            period(0.0),
            Record::Event(EventRecord {
                t_s: 0.5,
                kind: EventKind::ModeChange {
                    from: ModeCode::Disarmed,
                    to: ModeCode::Nominal,
                    cause: None,
                },
            }),
            period(1.0),
        ];
        for r in &recs {
            w.write(r).unwrap();
        }
        let mut bytes = w.into_inner();
        let rd = LogReader::new(&bytes[..]).unwrap();
        assert_eq!(rd.header().config_hash, 0xDEAD_BEEF);
        let back: Vec<Record> = rd.map(|r| r.unwrap()).collect();
        assert_eq!(back, recs);
        // Corrupt the middle record's bytes (not its terminator): it is skipped, the rest read.
        let zeros: Vec<usize> = bytes
            .iter()
            .enumerate()
            .filter(|(_, b)| **b == 0)
            .map(|(i, _)| i)
            .collect();
        let mid = (zeros[1] + zeros[2]) / 2;
        bytes[mid] = bytes[mid].wrapping_add(1).max(1);
        bytes[mid + 1] = 0xFF;
        // Torn final frame.
        bytes.extend_from_slice(&[5, 1, 2]);
        let mut rd = LogReader::new(&bytes[..]).unwrap();
        let back: Vec<Record> = (&mut rd).map(|r| r.unwrap()).collect();
        assert_eq!(back, [recs[0], recs[2]]);
        assert_eq!((rd.corrupt, rd.truncated), (1, 1));
        assert_eq!(rd.skipped(), 2);
    }

    #[test]
    fn rejects_foreign_files_and_versions() {
        assert!(matches!(
            LogReader::new(&b"hello world\0"[..]),
            Err(LogError::NotALog)
        ));
        let mut h = LogHeader::new(1, 0.05, 100.0, 20);
        h.version = 99;
        let w = LogWriter::new(Vec::new(), &h).unwrap();
        assert!(matches!(
            LogReader::new(&w.into_inner()[..]),
            Err(LogError::Version(99))
        ));
    }
}
