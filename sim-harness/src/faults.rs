//! Link faults of a scenario's `[[faults]]` tables, for the I/O shell to inject: what to write
//! and when. [`SerialGarbage`] makes bursts of a noisy serial line, each one of
//!
//! - random bytes (1 to 64),
//! - a MAVLink 2 frame cut short (a real low-level or companion message, 1 byte to all but its
//!   checksum), as when a frame is lost mid-way,
//! - a MAVLink 1 start marker followed by noise,
//!
//! at `rate_hz` bursts per second and direction during `[start_s, end_s)` on the simulation
//! clock. None of them is a valid frame, so a parser that resynchronises drops every byte and
//! loses none of the real frames around them.

use mavlink::dialects::common::{
    AttitudeTargetTypemask, ATTITUDE_QUATERNION_DATA, HIGHRES_IMU_DATA, SET_ATTITUDE_TARGET_DATA,
};

use crate::mavio::{Encoder, Msg};
use crate::rng::Rng;
use crate::scenario::{Fault, FaultDirection, FaultKind};

/// One burst and where it goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Burst {
    /// Toward the companion (written into the link) or else into the harness's own parser.
    pub to_companion: bool,
    pub bytes: Vec<u8>,
}

/// The schedule and contents of one `serial_garbage` fault.
#[derive(Debug, Clone)]
pub struct SerialGarbage {
    fault: Fault,
    rng: Rng,
    next_s: f64,
    period_s: f64,
}

impl SerialGarbage {
    /// The injector of `fault` (`None` for other kinds), seeded from the scenario.
    pub fn new(fault: &Fault, seed: u64) -> Option<Self> {
        match fault.kind {
            FaultKind::SerialGarbage => Some(Self {
                fault: *fault,
                rng: Rng::new(seed),
                next_s: fault.start_s,
                period_s: 1.0 / fault.rate_hz,
            }),
        }
    }

    /// The bursts due by simulation time `t_s` (in order).
    pub fn due(&mut self, t_s: f64) -> Vec<Burst> {
        let mut out = Vec::new();
        while self.next_s <= t_s && self.next_s < self.fault.end_s {
            self.next_s += self.period_s;
            let (to, from) = match self.fault.direction {
                FaultDirection::ToCompanion => (true, false),
                FaultDirection::FromCompanion => (false, true),
                FaultDirection::Both => (true, true),
            };
            if to {
                let bytes = self.burst(true);
                out.push(Burst {
                    to_companion: true,
                    bytes,
                });
            }
            if from {
                let bytes = self.burst(false);
                out.push(Burst {
                    to_companion: false,
                    bytes,
                });
            }
        }
        out
    }

    fn below(&mut self, n: usize) -> usize {
        (self.rng.next_u64() % n as u64) as usize
    }

    /// One burst of garbage; `to_companion` picks the messages a truncated frame is cut from
    /// (what the low-level controller sends, or what the companion sends).
    pub fn burst(&mut self, to_companion: bool) -> Vec<u8> {
        match self.below(3) {
            0 => {
                let n = 1 + self.below(64);
                (0..n).map(|_| self.rng.next_u64() as u8).collect()
            }
            1 => {
                let msg = if to_companion {
                    if self.below(2) == 0 {
                        Msg::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                            time_boot_ms: self.rng.next_u64() as u32,
                            q1: 1.0,
                            rollspeed: 0.01,
                            ..ATTITUDE_QUATERNION_DATA::default()
                        })
                    } else {
                        Msg::HIGHRES_IMU(HIGHRES_IMU_DATA {
                            time_usec: self.rng.next_u64() >> 20,
                            zacc: -9.8,
                            ..HIGHRES_IMU_DATA::default()
                        })
                    }
                } else {
                    Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                        target_system: 1,
                        target_component: 1,
                        q: [1.0, 0.0, 0.0, 0.0],
                        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
                        thrust_body: [0.0, 0.0, -0.3],
                        ..SET_ATTITUDE_TARGET_DATA::default()
                    })
                };
                let (sys, comp) = if to_companion { (1, 1) } else { (1, 191) };
                let mut enc = Encoder::new(sys, comp);
                let mut frame = Vec::new();
                enc.encode(&msg, &mut frame);
                // Keep at least the start marker, lose at least the checksum.
                let keep = 1 + self.below(frame.len() - 2);
                frame.truncate(keep);
                frame
            }
            _ => {
                let n = 1 + self.below(40);
                let mut v: Vec<u8> = (0..n).map(|_| self.rng.next_u64() as u8).collect();
                v[0] = 0xFE;
                v
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavio::Decoder;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    fn fault(direction: FaultDirection) -> Fault {
        Fault {
            kind: FaultKind::SerialGarbage,
            start_s: 1.0,
            end_s: 2.0,
            rate_hz: 50.0,
            direction,
        }
    }

    #[test]
    fn bursts_follow_the_window_rate_and_direction() {
        let mut g = SerialGarbage::new(&fault(FaultDirection::Both), 3).unwrap();
        assert!(g.due(0.99).is_empty());
        let first = g.due(1.0);
        assert_eq!(first.len(), 2);
        assert!(first[0].to_companion && !first[1].to_companion);
        let rest = g.due(10.0);
        // 50 per second for 1 s, both ways.
        assert_eq!(first.len() + rest.len(), 2 * 50);
        assert!(g.due(20.0).is_empty());
        let mut one = SerialGarbage::new(&fault(FaultDirection::ToCompanion), 3).unwrap();
        assert!(one
            .due(1.5)
            .iter()
            .all(|b| b.to_companion && !b.bytes.is_empty()));
    }

    /// Between real frames, every burst is dropped byte for byte and no real frame is lost:
    /// the harness's decoder counts exactly the garbage it was given.
    #[test]
    fn garbage_between_frames_costs_no_frame_and_is_counted_whole() {
        for to_companion in [true, false] {
            let mut g = SerialGarbage::new(&fault(FaultDirection::Both), 11).unwrap();
            let mut enc = Encoder::new(1, 1);
            let hb = Msg::HEARTBEAT(HEARTBEAT_DATA::default());
            let mut dec = Decoder::new();
            let mut injected = 0u64;
            let mut got = 0;
            // 500 bursts, each followed by a frame, then 20 frames more (a cut frame near
            // the end may hold the next frames back until its claimed length has arrived).
            for k in 0..520 {
                if k < 500 {
                    let b = g.burst(to_companion);
                    injected += b.len() as u64;
                    dec.push(&b);
                }
                let mut f = Vec::new();
                enc.encode(&hb, &mut f);
                dec.push(&f);
                while let Some((_, m)) = dec.next_message() {
                    assert_eq!(m, hb);
                    got += 1;
                }
            }
            assert_eq!(got, 520);
            assert_eq!(dec.stats.garbage_bytes, injected);
            assert_eq!(dec.stats.sequence_gaps, 0);
        }
    }
}
