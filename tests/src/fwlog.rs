//! A summary of the firmware's flight log (`--log`): control periods by mode, NMPC solve-time
//! and iteration statistics, the events and the last counters.

use std::path::Path;

use fahex_firmware::flightlog::{CountersRecord, EventKind, LogError, LogReader, ModeCode, Record};
use serde::Serialize;

/// Order statistics of the solve times and iterations: the log reader's own.
pub use fahex_firmware::flightlog::Stats;

/// A logged event in the words of `ground log`, at firmware time `t_s`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoggedEvent {
    pub t_s: f64,
    pub text: String,
}

/// What the log says about a run (up to a cut-off time).
#[derive(Debug, Clone, Default, Serialize)]
pub struct FirmwareLog {
    /// Commanded periods.
    pub periods: usize,
    /// Periods flown by the NMPC.
    pub nmpc_periods: usize,
    /// Periods flown by the fallback controller.
    pub fallback_periods: usize,
    /// NMPC solve time, ms.
    pub solve_ms: Option<Stats>,
    /// NMPC iterations.
    pub iterations: Option<Stats>,
    /// Solves that stopped at the iteration cap or the deadline, or failed.
    pub solves_not_converged: usize,
    pub events: Vec<LoggedEvent>,
    /// The last once-per-second counters.
    pub counters: Option<CountersRecord>,
    /// Frames of the log that did not decode, or a final frame cut off mid-write.
    pub corrupt_frames: u64,
}

/// A logged period and event stream, for tests that look at the timeline.
#[derive(Debug, Clone, Default)]
pub struct Timeline {
    pub periods: Vec<fahex_firmware::flightlog::PeriodRecord>,
    pub events: Vec<fahex_firmware::flightlog::EventRecord>,
    pub counters: Vec<CountersRecord>,
    pub corrupt_frames: u64,
    /// Wall-clock time the log was created (about the firmware clock's zero), s since 1970.
    pub unix_time_s: f64,
}

/// Reads every record of the log at `path`.
pub fn read_timeline(path: &Path) -> Result<Timeline, LogError> {
    let f = std::fs::File::open(path)?;
    let mut r = LogReader::new(f)?;
    let mut tl = Timeline {
        unix_time_s: r.header().unix_time_s,
        ..Timeline::default()
    };
    while let Some(rec) = r.next_record()? {
        match rec {
            Record::Period(p) => tl.periods.push(p),
            Record::Event(e) => tl.events.push(e),
            Record::Counters(c) => tl.counters.push(c),
        }
    }
    tl.corrupt_frames = r.skipped();
    Ok(tl)
}

impl Timeline {
    /// The summary of the records up to firmware time `until_s`.
    pub fn summarize(&self, until_s: f64) -> FirmwareLog {
        let mut out = FirmwareLog {
            corrupt_frames: self.corrupt_frames,
            ..FirmwareLog::default()
        };
        let mut solve_ms = Vec::new();
        let mut iters = Vec::new();
        for p in self.periods.iter().filter(|p| p.t_s <= until_s) {
            out.periods += 1;
            match p.mode {
                ModeCode::Nominal => out.nmpc_periods += 1,
                ModeCode::Fallback(_) => out.fallback_periods += 1,
                ModeCode::Disarmed => {}
            }
            if let (ModeCode::Nominal, Some(s)) = (p.mode, p.solve) {
                solve_ms.push(s.solve_time_s * 1e3);
                iters.push(f64::from(s.iterations));
                if s.outcome != 0 {
                    out.solves_not_converged += 1;
                }
            }
        }
        out.solve_ms = Stats::of(solve_ms);
        out.iterations = Stats::of(iters);
        // References are repeated by the ground station; keep only the changes.
        let mut last_ref = None;
        for e in self.events.iter().filter(|e| e.t_s <= until_s) {
            if let EventKind::ReferenceSet { position_m } = e.kind {
                if last_ref == Some(position_m) {
                    continue;
                }
                last_ref = Some(position_m);
            }
            out.events.push(LoggedEvent {
                t_s: e.t_s,
                text: fahex_ground::log::event_text(&e.kind),
            });
        }
        out.counters = self
            .counters
            .iter()
            .rev()
            .find(|c| c.t_s <= until_s)
            .copied();
        out
    }
}
