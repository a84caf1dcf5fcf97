//! Mapping the motion capture's capture stamps to the local clock.

/// Maps the mocap system's capture stamps to the local clock, so that delivery jitter and
/// bursts (a stalled network or scheduler) do not distort the differenced twist.
///
/// The offset is the smallest `t_rx − t_capture` seen (the fastest delivery), allowed to
/// creep up (a mocap clock slower than ours) and re-based on a jump (a restarted mocap
/// system). The mapped time `t_capture + offset` is the reception time the sample would have
/// had with the fastest delivery, never later than its reception and never more than
/// [`MocapClock::MAX_EXCESS_S`] earlier (so the age seen by the timeout stays honest; a
/// persistently late stream re-anchors the offset). The configured latency is counted from
/// there.
#[derive(Debug, Clone, Copy, Default)]
pub struct MocapClock {
    offset: Option<f64>,
    last_rx: f64,
    last_capture: f64,
}

impl MocapClock {
    /// Creep of the offset, s per s of reception time.
    pub const DRIFT: f64 = 0.002;
    /// A change of the apparent delay beyond this re-bases the offset, s.
    pub const JUMP_S: f64 = 0.5;
    /// Largest correction of a reception time, s.
    pub const MAX_EXCESS_S: f64 = 0.05;

    /// The local time of a sample received at `t_rx` with capture stamp `capture` (s).
    pub fn local_time(&mut self, t_rx: f64, capture: Option<f64>) -> f64 {
        let Some(c) = capture.filter(|c| c.is_finite() && *c > 0.0) else {
            return t_rx;
        };
        if !t_rx.is_finite() {
            return t_rx;
        }
        let d = t_rx - c;
        let offset = match self.offset {
            Some(o) if c > self.last_capture && (d - o).abs() < Self::JUMP_S => {
                let o = (o + Self::DRIFT * (t_rx - self.last_rx).max(0.0)).min(d);
                if d - o > Self::MAX_EXCESS_S {
                    // Persistently late (a slow mocap clock): re-anchor once rather than
                    // clamping every sample, which would pass the jitter through.
                    d - 0.5 * Self::MAX_EXCESS_S
                } else {
                    o
                }
            }
            // Out of order or repeated: leave the offset, the estimator rejects the sample.
            Some(o) if c <= self.last_capture && self.last_capture - c < Self::JUMP_S => {
                return (c + o).clamp(t_rx - Self::MAX_EXCESS_S, t_rx);
            }
            _ => d,
        };
        self.offset = Some(offset);
        self.last_rx = t_rx;
        self.last_capture = c;
        (c + offset).clamp(t_rx - Self::MAX_EXCESS_S, t_rx)
    }
}
