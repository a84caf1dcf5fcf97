//! The ground-station telemetry streams: each message's interval (a default from the
//! configuration, changed by SET_MESSAGE_INTERVAL) and the one-shot sends REQUEST_MESSAGE asks
//! for. A fixed table: nothing allocates.

/// A message the firmware streams or sends on request, by MAVLink message id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Stream {
    SysStatus = 1,
    Attitude = 30,
    AttitudeQuaternion = 31,
    LocalPositionNed = 32,
    GlobalPositionInt = 33,
    GpsGlobalOrigin = 49,
    AutopilotVersion = 148,
    HomePosition = 242,
    ExtendedSysState = 245,
    ProtocolVersion = 300,
    Odometry = 331,
}

/// Every entry of the table, in send order.
pub const ALL: [Stream; 11] = [
    Stream::SysStatus,
    Stream::ExtendedSysState,
    Stream::HomePosition,
    Stream::GpsGlobalOrigin,
    Stream::Attitude,
    Stream::AttitudeQuaternion,
    Stream::LocalPositionNed,
    Stream::GlobalPositionInt,
    Stream::Odometry,
    Stream::AutopilotVersion,
    Stream::ProtocolVersion,
];

impl Stream {
    /// The entry for a MAVLink message id.
    pub fn from_id(id: u32) -> Option<Self> {
        ALL.into_iter().find(|s| *s as u32 == id)
    }
}

/// Why a stream request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamError {
    /// Not a message this firmware sends.
    Unknown,
    /// An interval that is not −1, 0 or a positive finite number of µs.
    BadInterval,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    /// The configured interval, s (infinite: sent only on request).
    default_s: f64,
    /// The interval in force, s (infinite: stopped).
    interval_s: f64,
    next_s: f64,
    requested: bool,
}

/// The stream table.
#[derive(Debug, Clone)]
pub struct Streams {
    entries: [Entry; ALL.len()],
}

/// Shortest interval a ground station may ask for, s (the loop runs at 100 Hz).
pub const MIN_INTERVAL_S: f64 = 0.01;

impl Streams {
    /// Pose messages every `pose_s`, SYS_STATUS and EXTENDED_SYS_STATE every `status_s`,
    /// HOME_POSITION and GPS_GLOBAL_ORIGIN every `4 · status_s`; the versions on request only.
    pub fn new(pose_s: f64, status_s: f64) -> Self {
        let mut entries = [Entry {
            default_s: f64::INFINITY,
            interval_s: f64::INFINITY,
            next_s: f64::NEG_INFINITY,
            requested: false,
        }; ALL.len()];
        for (e, s) in entries.iter_mut().zip(ALL) {
            let d = match s {
                Stream::SysStatus | Stream::ExtendedSysState => status_s,
                Stream::HomePosition | Stream::GpsGlobalOrigin => 4.0 * status_s,
                Stream::AutopilotVersion | Stream::ProtocolVersion => f64::INFINITY,
                _ => pose_s,
            };
            e.default_s = d;
            e.interval_s = d;
        }
        Self { entries }
    }

    fn entry(&mut self, id: u32) -> Result<&mut Entry, StreamError> {
        let i = ALL
            .iter()
            .position(|s| *s as u32 == id)
            .ok_or(StreamError::Unknown)?;
        Ok(&mut self.entries[i])
    }

    /// SET_MESSAGE_INTERVAL: `interval_us` −1 stops the message, 0 restores its default, a
    /// positive value (at least [`MIN_INTERVAL_S`]) sets it.
    pub fn set_interval(&mut self, id: u32, interval_us: f64) -> Result<(), StreamError> {
        let e = self.entry(id)?;
        e.interval_s = if interval_us == -1.0 {
            f64::INFINITY
        } else if interval_us == 0.0 {
            e.default_s
        } else if interval_us.is_finite() && interval_us > 0.0 {
            (interval_us * 1e-6).max(MIN_INTERVAL_S)
        } else {
            return Err(StreamError::BadInterval);
        };
        e.next_s = f64::NEG_INFINITY;
        Ok(())
    }

    /// The interval in force, s (infinite: not streamed).
    pub fn interval_s(&self, s: Stream) -> f64 {
        let i = ALL.iter().position(|x| *x == s).unwrap_or(0);
        self.entries[i].interval_s
    }

    /// REQUEST_MESSAGE: send it at the next [`Self::due`].
    pub fn request(&mut self, id: u32) -> Result<(), StreamError> {
        self.entry(id)?.requested = true;
        Ok(())
    }

    /// The messages due at `now_s`, each at most once per call, in [`ALL`]'s order; their
    /// next time is set.
    pub fn due(&mut self, now_s: f64) -> impl Iterator<Item = Stream> + '_ {
        self.entries.iter_mut().zip(ALL).filter_map(move |(e, s)| {
            let periodic = e.interval_s.is_finite() && now_s >= e.next_s;
            if periodic {
                e.next_s = if now_s - e.next_s < e.interval_s {
                    e.next_s + e.interval_s
                } else {
                    now_s + e.interval_s
                };
            }
            let fire = periodic || e.requested;
            e.requested = false;
            fire.then_some(s)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(s: &mut Streams, which: Stream, from_s: f64, to_s: f64, step_s: f64) -> usize {
        let mut n = 0;
        let mut t = from_s;
        while t < to_s - 1e-9 {
            n += s.due(t).filter(|x| *x == which).count();
            t += step_s;
        }
        n
    }

    /// Over 10 s of 100 Hz steps a 20 Hz stream fires 200 times, a 2 Hz one 20 times, a
    /// 0.5 Hz one 5 times, and the versions never unless asked for.
    #[test]
    fn default_rates_over_ten_seconds() {
        let mut s = Streams::new(0.05, 0.5);
        let mut n = [0usize; ALL.len()];
        for k in 0..1000 {
            for x in s.due(k as f64 * 0.01) {
                n[ALL.iter().position(|a| *a == x).unwrap()] += 1;
            }
        }
        let at = |x: Stream| n[ALL.iter().position(|a| *a == x).unwrap()];
        assert_eq!(at(Stream::AttitudeQuaternion), 200);
        assert_eq!(at(Stream::Odometry), 200);
        assert_eq!(at(Stream::SysStatus), 20);
        assert_eq!(at(Stream::HomePosition), 5);
        assert_eq!(at(Stream::AutopilotVersion), 0);
    }

    #[test]
    fn intervals_set_stop_and_restore() {
        let mut s = Streams::new(0.05, 0.5);
        s.set_interval(Stream::SysStatus as u32, 100_000.0).unwrap();
        assert_eq!(count(&mut s, Stream::SysStatus, 0.0, 1.0, 0.01), 10);
        s.set_interval(Stream::SysStatus as u32, -1.0).unwrap();
        assert_eq!(count(&mut s, Stream::SysStatus, 1.0, 3.0, 0.01), 0);
        s.set_interval(Stream::SysStatus as u32, 0.0).unwrap();
        assert_eq!(s.interval_s(Stream::SysStatus), 0.5);
        // Faster than the loop is held to its rate.
        s.set_interval(Stream::Attitude as u32, 1.0).unwrap();
        assert_eq!(s.interval_s(Stream::Attitude), MIN_INTERVAL_S);
        for bad in [f64::NAN, -2.0, f64::INFINITY] {
            assert_eq!(
                s.set_interval(Stream::Attitude as u32, bad),
                Err(StreamError::BadInterval)
            );
        }
        assert_eq!(s.set_interval(0, 1e5), Err(StreamError::Unknown));
        assert_eq!(s.request(12345), Err(StreamError::Unknown));
    }

    #[test]
    fn a_request_is_sent_once() {
        let mut s = Streams::new(0.05, 0.5);
        s.request(Stream::AutopilotVersion as u32).unwrap();
        assert_eq!(count(&mut s, Stream::AutopilotVersion, 0.0, 1.0, 0.01), 1);
        assert_eq!(Stream::from_id(300), Some(Stream::ProtocolVersion));
        assert_eq!(Stream::from_id(0), None);
    }
}
