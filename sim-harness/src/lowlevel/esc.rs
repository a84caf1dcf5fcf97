//! The low level's ESC telemetry: ESC_STATUS (the motors' speeds) at
//! `lowlevel.esc_telemetry_hz` and ESC_INFO (online bits, failure flags) once a second, for
//! six ESCs in two messages each (ESC `i` drives rotor `i + 1`), as a flight controller with
//! telemetry-capable ESCs forwards them.

use mavlink::dialects::common::{EscConnectionType, ESC_INFO_DATA, ESC_STATUS_DATA};

use crate::mavio::Msg;

/// A motor's speed at full thrust, rpm; thrust grows with the square of the speed.
pub const RPM_AT_F_MAX: f64 = 20_000.0;

/// When the next messages are due and what the motors do.
#[derive(Debug, Clone)]
pub struct EscTelemetry {
    period_us: Option<u64>,
    next_status_us: u64,
    next_info_us: u64,
    f_max_n: [f64; 6],
    /// The thrust each rotor produces now, N.
    thrusts: [f64; 6],
}

impl EscTelemetry {
    /// Telemetry at `hz` (none when `hz` is 0) for rotors with these thrust limits.
    pub fn new(hz: f64, f_max_n: [f64; 6]) -> Self {
        let period_us = (hz > 0.0 && hz.is_finite()).then(|| ((1e6 / hz).round() as u64).max(1));
        Self {
            period_us,
            next_status_us: 0,
            next_info_us: 0,
            f_max_n,
            thrusts: [0.0; 6],
        }
    }

    /// The rotors' thrusts now, N (the plant's).
    pub fn observe(&mut self, thrusts: [f64; 6]) {
        self.thrusts = thrusts;
    }

    /// A motor's speed for its thrust, rpm.
    pub fn rpm(&self, i: usize) -> i32 {
        let f = self.thrusts[i].max(0.0);
        let fm = self.f_max_n[i].max(1e-9);
        (RPM_AT_F_MAX * (f / fm).sqrt()).round() as i32
    }

    /// Appends the messages due at `now_us`.
    pub fn emit(&mut self, now_us: u64, out: &mut Vec<Msg>) {
        let Some(period) = self.period_us else {
            return;
        };
        if now_us >= self.next_status_us {
            self.next_status_us = (now_us / period + 1) * period;
            for first in [0usize, 4] {
                let mut rpm = [0i32; 4];
                for (j, r) in rpm.iter_mut().enumerate() {
                    if first + j < 6 {
                        *r = self.rpm(first + j);
                    }
                }
                out.push(Msg::ESC_STATUS(ESC_STATUS_DATA {
                    time_usec: now_us,
                    rpm,
                    index: first as u8,
                    ..ESC_STATUS_DATA::default()
                }));
            }
        }
        if now_us >= self.next_info_us {
            self.next_info_us = (now_us / 1_000_000 + 1) * 1_000_000;
            for (first, info) in [(0u8, 0b1111u8), (4, 0b0011)] {
                out.push(Msg::ESC_INFO(ESC_INFO_DATA {
                    time_usec: now_us,
                    index: first,
                    count: 6,
                    connection_type: EscConnectionType::ESC_CONNECTION_TYPE_DSHOT,
                    info,
                    temperature: [i16::MAX; 4],
                    ..ESC_INFO_DATA::default()
                }));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speeds_follow_the_square_root_of_thrust_and_messages_their_rates() {
        let mut e = EscTelemetry::new(50.0, [3.0; 6]);
        e.observe([3.0, 0.75, 0.0, 3.0, 1.5, -1.0]);
        assert_eq!(e.rpm(0), 20_000);
        assert_eq!(e.rpm(1), 10_000);
        assert_eq!(e.rpm(2), 0);
        assert_eq!(e.rpm(4), (20_000.0 * 0.5f64.sqrt()).round() as i32);
        assert_eq!(e.rpm(5), 0);
        let mut out = Vec::new();
        // Two seconds at 1 kHz steps: 100 status pairs, 2 info pairs.
        for us in (0..2_000_000).step_by(1000) {
            e.emit(us, &mut out);
        }
        let status: Vec<_> = out
            .iter()
            .filter_map(|m| match m {
                Msg::ESC_STATUS(d) => Some(d),
                _ => None,
            })
            .collect();
        assert_eq!(status.len(), 200);
        assert_eq!(status[0].index, 0);
        assert_eq!(status[1].index, 4);
        assert_eq!(status[1].rpm[2..], [0, 0]);
        let info = out
            .iter()
            .filter(|m| matches!(m, Msg::ESC_INFO(d) if d.count == 6))
            .count();
        assert_eq!(info, 4);
        let mut none = EscTelemetry::new(0.0, [3.0; 6]);
        let mut out = Vec::new();
        none.emit(0, &mut out);
        assert!(out.is_empty());
    }
}
