//! In flight: a rotor that stopped, from the ESCs' own telemetry (ESC_STATUS, ESC_INFO), where
//! the low level forwards it.
//!
//! The ESCs report each motor's speed, whether the ESC is online, and failure flags. None of it
//! needs a thrust model: rotor thrust grows with the square of the speed, so for rotors of one
//! kind `ρ_i = rpm_i² / f_i` (`f_i` the commanded thrust, from the commanded wrench through the
//! allocation) is the same for all healthy rotors, whatever the load, and `sqrt(ρ_i / ρ̄)`, with
//! `ρ̄` the median of the other rotors', is the share of the speed its command needs that rotor
//! `i` turns at. Below [`EscConfig::stopped_below`] (a tenth) it has stopped under its command.
//! The threshold is low on purpose: a flight controller's simulated ESCs, or ESCs whose speed
//! is not exactly quadratic in thrust, move the ratio of a rotor that is only lightly loaded,
//! never to a tenth. With an ESC offline, or reporting a motor-stuck, generic, over-current or
//! inconsistent-command failure, the rotor is failed as well. The ESCs cannot see a damaged
//! propeller (the motor turns, the thrust is gone); that is left to the dynamics
//! ([`super::RotorMonitor`]). ESC `i` (0-based, the motor order of the low level) is rotor `i + 1`.
//! Nothing allocates; non-finite or out-of-order samples are refused and counted.

use nalgebra::{Matrix6, Vector6};

use crate::alloc::Allocator;

/// ESC failure flags that mean the motor does not deliver its command (MAVLink
/// `ESC_FAILURE_FLAGS`: over-current 1, inconsistent command 16, motor stuck 32, generic 64).
/// Over-voltage (2), over-temperature (4) and over-RPM (8) are warnings: the motor still turns.
pub const FAILING_FLAGS: u16 = 1 | 16 | 32 | 64;

/// Thresholds of the [`EscMonitor`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EscConfig {
    /// Share of the speed its command needs (`sqrt(ρ_i / ρ̄)`) below which a rotor has stopped
    /// (0.1).
    pub stopped_below: f64,
    /// How long a stopped rotor must stay stopped before it is reported, s (0.03).
    pub confirm_s: f64,
    /// Time constant of the low-pass on the commanded thrusts, s (0.03: the motors' lag).
    pub command_time_constant_s: f64,
    /// Rotors commanded below this are not judged, N.
    pub min_thrust_n: f64,
    /// Telemetry older than this is not used, s.
    pub timeout_s: f64,
}

impl Default for EscConfig {
    fn default() -> Self {
        Self {
            stopped_below: 0.1,
            confirm_s: 0.03,
            command_time_constant_s: 0.03,
            min_thrust_n: 0.1,
            timeout_s: 0.2,
        }
    }
}

/// Why the ESC telemetry says a rotor failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "config", derive(serde::Serialize, serde::Deserialize))]
pub enum EscFault {
    /// It turns at `percent_speed` % of the speed its command needs: `sqrt(ρ_i / ρ̄)`.
    Stopped { percent_speed: u8 },
    /// Its ESC went offline.
    Offline,
    /// Its ESC reports these failure flags ([`FAILING_FLAGS`] among them).
    Flags(u16),
}

/// A newly failed rotor, to report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EscFailure {
    /// Rotor number, 1 to 6.
    pub rotor: usize,
    pub fault: EscFault,
}

impl core::fmt::Display for EscFault {
    /// What the ESC says, e.g. "ESC reports 3 % of its speed", "its ESC is offline".
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EscFault::Stopped { percent_speed } => {
                write!(f, "ESC reports {percent_speed} % of its speed")
            }
            EscFault::Offline => f.write_str("its ESC is offline"),
            EscFault::Flags(flags) => write!(f, "ESC failure flags 0x{flags:02x}"),
        }
    }
}

impl EscFault {
    /// The thrust the rotor gives, as a share of its command: the square of its speed share
    /// (thrust grows with the square of the speed); 0 offline or with failure flags.
    pub fn efficiency(&self) -> f64 {
        match self {
            EscFault::Stopped { percent_speed } => {
                let share = f64::from(*percent_speed) / 100.0;
                share * share
            }
            EscFault::Offline | EscFault::Flags(_) => 0.0,
        }
    }
}

/// Refused samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EscCounters {
    pub non_finite: u32,
    pub out_of_order: u32,
    /// ESC indices beyond the six rotors.
    pub unknown_esc: u32,
}

impl EscCounters {
    /// Samples refused: non-finite, out of order, or of an ESC beyond the six rotors.
    pub fn rejected(&self) -> u32 {
        self.non_finite
            .saturating_add(self.out_of_order)
            .saturating_add(self.unknown_esc)
    }
}

/// Detection of stopped rotors from ESC telemetry ([module documentation](self)).
#[derive(Debug, Clone)]
pub struct EscMonitor {
    cfg: EscConfig,
    b_inv: Matrix6<f64>,
    /// Low-passed commanded thrusts, N, and the time of the last command.
    f: Vector6<f64>,
    last_cmd_t: Option<f64>,
    /// Latest speed of each ESC (rpm) and its time.
    rpm: [Option<(f64, f64)>; 6],
    last_status_t: Option<f64>,
    /// Online bits seen so far (an ESC is judged offline only once it has been online).
    seen_online: u8,
    /// Since when each rotor looks stopped.
    stopped_since: [Option<f64>; 6],
    failed: [bool; 6],
    counters: EscCounters,
}

impl EscMonitor {
    /// For the vehicle of `alloc`.
    pub fn new(alloc: &Allocator, cfg: EscConfig) -> Self {
        Self::fresh(cfg, *alloc.inverse(), EscCounters::default())
    }

    fn fresh(cfg: EscConfig, b_inv: Matrix6<f64>, counters: EscCounters) -> Self {
        Self {
            cfg,
            b_inv,
            f: Vector6::zeros(),
            last_cmd_t: None,
            rpm: [None; 6],
            last_status_t: None,
            seen_online: 0,
            stopped_since: [None; 6],
            failed: [false; 6],
            counters,
        }
    }

    /// All rotors healthy, nothing heard (at arming); the counters are kept.
    pub fn reset(&mut self) {
        *self = Self::fresh(self.cfg, self.b_inv, self.counters);
    }

    /// Which rotors the ESC telemetry has found failed, rotors 1 to 6 at indices 0 to 5.
    pub fn failed(&self) -> [bool; 6] {
        self.failed
    }

    pub fn counters(&self) -> EscCounters {
        self.counters
    }

    /// The commanded wrench `commanded` (body `[f; τ]`, N and N·m) at `t_s`, while airborne.
    pub fn command(&mut self, t_s: f64, commanded: &Vector6<f64>) {
        if !t_s.is_finite() || !commanded.iter().all(|x| x.is_finite()) {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return;
        }
        let a = match self.last_cmd_t {
            Some(t0) if t_s < t0 => {
                self.counters.out_of_order = self.counters.out_of_order.saturating_add(1);
                return;
            }
            Some(t0) => 1.0 - libm::exp(-(t_s - t0) / self.cfg.command_time_constant_s.max(1e-6)),
            None => 1.0,
        };
        self.last_cmd_t = Some(t_s);
        self.f += (self.b_inv * commanded - self.f) * a;
    }

    /// No command in force (on the ground, disarmed): nothing is judged until the next one.
    pub fn pause(&mut self) {
        self.last_cmd_t = None;
        self.stopped_since = [None; 6];
    }

    /// ESC_STATUS: the speeds of ESCs `first..first + 4` at `t_s`; a newly failed rotor is
    /// returned (at most one per call, the lowest).
    pub fn status(&mut self, t_s: f64, first: u8, rpm: [i32; 4]) -> Option<EscFailure> {
        if !t_s.is_finite() {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return None;
        }
        if self.last_status_t.is_some_and(|t0| t_s < t0) {
            self.counters.out_of_order = self.counters.out_of_order.saturating_add(1);
            return None;
        }
        self.last_status_t = Some(t_s);
        for (j, r) in rpm.iter().enumerate() {
            let i = usize::from(first) + j;
            if i < 6 {
                self.rpm[i] = Some((t_s, f64::from(r.unsigned_abs())));
            } else if *r != 0 {
                self.counters.unknown_esc = self.counters.unknown_esc.saturating_add(1);
            }
        }
        self.judge_speeds(t_s)
    }

    /// ESC_INFO: the online bits (`info`, bit `j` for ESC `first + j`) and failure flags of
    /// ESCs `first..first + 4`, of `count` ESCs in all; a newly failed rotor is returned.
    pub fn info(
        &mut self,
        first: u8,
        count: u8,
        info: u8,
        failure_flags: [u16; 4],
    ) -> Option<EscFailure> {
        let mut found = None;
        for (j, flags) in failure_flags.iter().enumerate() {
            let i = usize::from(first) + j;
            if i >= usize::from(count).min(6) {
                continue;
            }
            let bit = 1u8 << i;
            let online = info & (1 << j) != 0;
            let fault = if flags & FAILING_FLAGS != 0 {
                Some(EscFault::Flags(*flags))
            } else if !online && self.seen_online & bit != 0 {
                Some(EscFault::Offline)
            } else {
                None
            };
            if online {
                self.seen_online |= bit;
            }
            if let Some(fault) = fault {
                if !self.failed[i] {
                    self.failed[i] = true;
                    found = found.or(Some(EscFailure {
                        rotor: i + 1,
                        fault,
                    }));
                }
            }
        }
        found
    }

    fn judge_speeds(&mut self, t_s: f64) -> Option<EscFailure> {
        self.last_cmd_t?;
        // ρ_i = rpm² / f of every fresh rotor under a real command.
        let mut rho = [f64::NAN; 6];
        for (i, r) in rho.iter_mut().enumerate() {
            if let Some((t, rpm)) = self.rpm[i] {
                if t_s - t <= self.cfg.timeout_s && self.f[i] >= self.cfg.min_thrust_n {
                    *r = rpm * rpm / self.f[i];
                }
            }
        }
        let mut found = None;
        for i in 0..6 {
            if !rho[i].is_finite() || self.failed[i] {
                self.stopped_since[i] = None;
                continue;
            }
            let Some(reference) = median_of_others(&rho, i) else {
                continue;
            };
            // Both finite and the reference positive: the share is finite.
            let speed = libm::sqrt((rho[i] / reference).max(0.0));
            if speed >= self.cfg.stopped_below {
                self.stopped_since[i] = None;
                continue;
            }
            let since = *self.stopped_since[i].get_or_insert(t_s);
            if t_s - since >= self.cfg.confirm_s && found.is_none() {
                self.failed[i] = true;
                let percent_speed = libm::round(speed * 100.0).min(100.0) as u8;
                found = Some(EscFailure {
                    rotor: i + 1,
                    fault: EscFault::Stopped { percent_speed },
                });
            }
        }
        found
    }
}

/// The median of the finite, positive entries of `rho` other than `skip` (the lower middle of
/// an even count), if there are at least two.
fn median_of_others(rho: &[f64; 6], skip: usize) -> Option<f64> {
    let mut v = [0.0; 5];
    let mut n = 0;
    for (i, r) in rho.iter().enumerate() {
        if i != skip && r.is_finite() && *r > 0.0 {
            v[n] = *r;
            n += 1;
        }
    }
    if n < 2 {
        return None;
    }
    let v = &mut v[..n];
    v.sort_unstable_by(f64::total_cmp);
    Some(v[(n - 1) / 2])
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{alloc, hover};
    use super::*;
    use proptest::prelude::*;

    /// The speeds of rotors producing thrusts `f`, rpm (20,000 rpm at 3 N, thrust ∝ speed²),
    /// with rotor `dead` (0-based) at `speed` of what it should turn at.
    fn speeds(f: &Vector6<f64>, dead: Option<(usize, f64)>) -> [[i32; 4]; 2] {
        let mut rpm = [0i32; 8];
        for i in 0..6 {
            let mut s = 20_000.0 * libm::sqrt(f[i].max(0.0) / 3.0);
            if let Some((k, speed)) = dead {
                if k == i {
                    s *= speed;
                }
            }
            rpm[i] = s as i32;
        }
        [
            [rpm[0], rpm[1], rpm[2], rpm[3]],
            [rpm[4], rpm[5], rpm[6], rpm[7]],
        ]
    }

    /// Flies `seconds` of 50 Hz ESC_STATUS pairs under `w` from `t0`; the failures reported.
    fn fly(
        m: &mut EscMonitor,
        t0: f64,
        seconds: f64,
        w: &Vector6<f64>,
        dead: Option<(usize, f64)>,
    ) -> std::vec::Vec<(f64, EscFailure)> {
        let a = alloc();
        let f = a.inverse() * w;
        let [s0, s1] = speeds(&f, dead);
        let mut out = std::vec::Vec::new();
        let mut t = t0;
        while t < t0 + seconds {
            m.command(t, w);
            out.extend(m.status(t, 0, s0).map(|e| (t, e)));
            out.extend(m.status(t, 4, s1).map(|e| (t, e)));
            t += 0.02;
        }
        out
    }

    proptest! {
        /// Any one rotor whose speed drops below a tenth of what its command needs is named,
        /// once, within the confirmation time and two samples; nothing before.
        #[test]
        fn a_stopped_rotor_is_named(k in 0usize..6, speed in 0.0f64..0.09, tilt in -0.3f64..0.3) {
            let mut m = EscMonitor::new(&alloc(), EscConfig::default());
            // A hover with some torque and side force, so that the rotors' loads differ.
            let mut w = hover();
            w[0] = tilt;
            w[4] = tilt * 0.1;
            prop_assert!(fly(&mut m, 0.0, 2.0, &w, None).is_empty());
            let found = fly(&mut m, 2.0, 1.0, &w, Some((k, speed)));
            prop_assert_eq!(found.len(), 1, "{:?}", found);
            let (t, e) = found[0];
            prop_assert_eq!(e.rotor, k + 1);
            prop_assert!(t - 2.0 <= 0.03 + 0.04 + 1e-9, "after {}", t - 2.0);
            match e.fault {
                EscFault::Stopped { percent_speed } => {
                    prop_assert!((f64::from(percent_speed) - speed * 100.0).abs() <= 1.0)
                }
                other => prop_assert!(false, "{:?}", other),
            }
            prop_assert!(m.failed()[k]);
        }

        /// Loads that differ from rotor to rotor, with every rotor turning as its thrust needs,
        /// are never a failure; nor is a sick motor still turning at a fifth of its speed or
        /// more (that is the dynamics' to judge).
        #[test]
        fn healthy_rotors_under_any_load_are_quiet(
            fx in -1.0f64..1.0, fy in -1.0f64..1.0, tz in -0.05f64..0.05, scale in 0.8f64..1.3,
            k in 0usize..6, slow in 0.2f64..1.0
        ) {
            let mut m = EscMonitor::new(&alloc(), EscConfig::default());
            let mut w = hover() * scale;
            w[0] = fx;
            w[1] = fy;
            w[5] = tz;
            prop_assert!(fly(&mut m, 0.0, 3.0, &w, None).is_empty());
            prop_assert!(fly(&mut m, 3.0, 1.0, &w, Some((k, slow))).is_empty());
        }

        /// Garbage never panics nor fails a rotor on its own: non-finite times and commands are
        /// counted and dropped.
        #[test]
        fn garbage_is_counted(rpm in proptest::array::uniform4(any::<i32>()), first in any::<u8>(),
                              t in proptest::num::f64::ANY) {
            let mut m = EscMonitor::new(&alloc(), EscConfig::default());
            m.command(t, &hover());
            let _ = m.status(t, first, rpm);
            m.command(0.0, &Vector6::repeat(f64::NAN));
            prop_assert!(m.counters().non_finite >= 1);
        }
    }

    #[test]
    fn an_esc_going_offline_or_flagging_a_stuck_motor_fails_its_rotor() {
        let mut m = EscMonitor::new(&alloc(), EscConfig::default());
        // Six ESCs online, in two messages.
        assert_eq!(m.info(0, 6, 0b1111, [0; 4]), None);
        assert_eq!(m.info(4, 6, 0b0011, [0; 4]), None);
        // Over-temperature is a warning only.
        assert_eq!(m.info(0, 6, 0b1111, [0, 4, 0, 0]), None);
        // ESC 5 (rotor 6) goes offline.
        assert_eq!(
            m.info(4, 6, 0b0001, [0; 4]),
            Some(EscFailure {
                rotor: 6,
                fault: EscFault::Offline
            })
        );
        // ESC 2 (rotor 3) reports a stuck motor; reported once.
        let stuck = m.info(0, 6, 0b1111, [0, 0, 32, 0]);
        assert_eq!(
            stuck,
            Some(EscFailure {
                rotor: 3,
                fault: EscFault::Flags(32)
            })
        );
        assert_eq!(m.info(0, 6, 0b1111, [0, 0, 32, 0]), None);
        assert_eq!(m.failed(), [false, false, true, false, false, true]);
        // Entries beyond `count` are ignored; an ESC never seen online is not "offline".
        let mut m = EscMonitor::new(&alloc(), EscConfig::default());
        assert_eq!(m.info(4, 5, 0, [0, 64, 64, 64]), None);
        assert_eq!(m.info(0, 6, 0, [0; 4]), None);
        m.reset();
        assert_eq!(m.failed(), [false; 6]);
    }

    #[test]
    fn nothing_is_judged_without_a_command() {
        let mut m = EscMonitor::new(&alloc(), EscConfig::default());
        // Rotors standing still on the ground, disarmed: no command in force.
        for k in 0..10 {
            assert_eq!(m.status(k as f64 * 0.02, 0, [0; 4]), None);
        }
        m.command(1.0, &hover());
        m.pause();
        assert_eq!(m.status(1.1, 0, [0, 5000, 5000, 5000]), None);
    }
}
