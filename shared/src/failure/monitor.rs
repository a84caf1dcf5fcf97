//! In flight: which rotor lost thrust, and how much, from the dynamics alone.
//!
//! The offset-free observers estimate the wrench the model misses, `Δw` (body frame `[f; τ]`).
//! Seen through the allocation, `Δf = B⁻¹Δw` is the change of each rotor's thrust that would
//! explain it. A rotor that gives only `η` of its commanded thrust `f_k` makes
//! `Δf = −(1 − η) f_k e_k`: one entry, negative, the others zero. A mass error moves all six
//! alike, wind or a centre-of-mass offset move several with mixed signs, so neither looks like
//! one rotor. The monitor low-passes `f = B⁻¹w` and `Δf`, and names rotor `k` when
//!
//! - `η_k = 1 + Δf_k / f_k` is below [`MonitorConfig::degraded_below`],
//! - the other entries are small beside it: `‖Δf_{i≠k}‖ ≤ isolation · |Δf_k|`,
//!
//! continuously for [`MonitorConfig::confirm_s`]. Mass, wind and a centre-of-mass offset
//! together have six parameters, as many as the wrench, so some mix of them can always mimic
//! one rotor: alone, none of them does (tested), and the mixes a lab vehicle meets (the SIL
//! tests of the firmware) do not. A rotor below
//! [`MonitorConfig::failed_below`] is failed, otherwise degraded with its estimated efficiency.
//! Each rotor is reported once per state (healthy → degraded → failed); a degraded rotor that
//! weakens further to failed is reported again (while it stays the most negative entry, without
//! the isolation test: it was isolated when named). Nothing allocates; non-finite or out-of-order
//! samples are refused and counted.

use nalgebra::{Matrix6, Vector6};

use crate::alloc::Allocator;

/// Thresholds of the [`RotorMonitor`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorConfig {
    /// Efficiency below which a rotor is degraded (0.75: a quarter of its thrust lost).
    pub degraded_below: f64,
    /// Efficiency below which it is failed (0.25).
    pub failed_below: f64,
    /// Largest norm of the other rotors' share over the named one's (0.5).
    pub isolation: f64,
    /// How long the signature must hold, s (0.1).
    pub confirm_s: f64,
    /// Time constant of the low-pass on `Δf`, s (0.02).
    pub time_constant_s: f64,
    /// Time constant of the low-pass on `f`, s (0.06): longer, as the observers' estimate
    /// of `Δw` lags the commands by about that much, so that `η` compares thrusts of the same
    /// moment when the commands move fast (a rotor that just died, the controller pushing it).
    pub command_time_constant_s: f64,
    /// Rotors commanded below this are not judged, N.
    pub min_thrust_n: f64,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            degraded_below: 0.75,
            failed_below: 0.25,
            isolation: 0.5,
            confirm_s: 0.05,
            time_constant_s: 0.02,
            command_time_constant_s: 0.06,
            min_thrust_n: 0.1,
        }
    }
}

/// What the monitor thinks of one rotor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RotorHealth {
    Healthy,
    /// Gives the fraction `efficiency` of its commanded thrust.
    Degraded {
        efficiency: f64,
    },
    /// Gives (almost) nothing.
    Failed {
        efficiency: f64,
    },
}

/// A change of one rotor's state, to report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorFault {
    /// Rotor number, 1 to 6.
    pub rotor: usize,
    /// Its estimated efficiency (0: no thrust, 1: healthy).
    pub efficiency: f64,
    /// Failed (true) or degraded.
    pub failed: bool,
    /// Time of the sample that confirmed it, s.
    pub t_s: f64,
}

/// Refused samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MonitorCounters {
    pub non_finite: u32,
    pub out_of_order: u32,
}

impl MonitorCounters {
    /// Samples refused (non-finite or out of order).
    pub fn rejected(&self) -> u32 {
        self.non_finite.saturating_add(self.out_of_order)
    }
}

/// Detection and isolation of a rotor's thrust loss ([module documentation](self)).
#[derive(Debug, Clone)]
pub struct RotorMonitor {
    cfg: MonitorConfig,
    b_inv: Matrix6<f64>,
    last_t: Option<f64>,
    f: Vector6<f64>,
    df: Vector6<f64>,
    /// The rotor whose signature holds, whether as failed, and since when.
    candidate: Option<(usize, bool, f64)>,
    health: [RotorHealth; 6],
    counters: MonitorCounters,
}

impl RotorMonitor {
    /// For the vehicle of `alloc`.
    pub fn new(alloc: &Allocator, cfg: MonitorConfig) -> Self {
        Self {
            cfg,
            b_inv: *alloc.inverse(),
            last_t: None,
            f: Vector6::zeros(),
            df: Vector6::zeros(),
            candidate: None,
            health: [RotorHealth::Healthy; 6],
            counters: MonitorCounters::default(),
        }
    }

    /// All rotors healthy again, filters empty (at arming).
    pub fn reset(&mut self) {
        self.last_t = None;
        self.f = Vector6::zeros();
        self.df = Vector6::zeros();
        self.candidate = None;
        self.health = [RotorHealth::Healthy; 6];
    }

    /// Restarts the filters without forgetting the rotors' states (after a gap in the samples,
    /// e.g. while the estimate is held on the ground).
    pub fn pause(&mut self) {
        self.last_t = None;
        self.candidate = None;
    }

    /// Rotor `rotor` (1 to 6) is known to have failed from another source (its ESC): it is
    /// not reported again.
    pub fn set_failed(&mut self, rotor: usize, efficiency: f64) {
        if let Some(h) = rotor.checked_sub(1).and_then(|k| self.health.get_mut(k)) {
            *h = RotorHealth::Failed {
                efficiency: if efficiency.is_finite() {
                    efficiency.clamp(0.0, 1.0)
                } else {
                    0.0
                },
            };
        }
    }

    pub fn health(&self) -> [RotorHealth; 6] {
        self.health
    }

    pub fn counters(&self) -> MonitorCounters {
        self.counters
    }

    /// The rotor whose signature stands out now and its efficiency, if one does (before
    /// confirmation): rotor number 1 to 6.
    pub fn suspect(&self) -> Option<(usize, f64)> {
        self.signature().map(|(k, eta)| (k + 1, eta))
    }

    fn signature(&self) -> Option<(usize, f64)> {
        let mut k = 0;
        for i in 1..6 {
            if self.df[i] < self.df[k] {
                k = i;
            }
        }
        if self.f[k] < self.cfg.min_thrust_n || self.df[k] >= 0.0 {
            return None;
        }
        let eta = (1.0 + self.df[k] / self.f[k]).clamp(0.0, 1.0);
        if eta >= self.cfg.degraded_below {
            return None;
        }
        // A rotor already named degraded needs no isolation to be judged failed: which rotor it
        // is was settled then; what the controller does next (pushing the others to save the
        // attitude) spreads the residual over them and would hide the rest of its loss.
        if matches!(self.health[k], RotorHealth::Degraded { .. }) {
            return Some((k, eta));
        }
        let mut others = 0.0;
        for i in 0..6 {
            if i != k {
                others += self.df[i] * self.df[i];
            }
        }
        (libm::sqrt(others) <= self.cfg.isolation * -self.df[k]).then_some((k, eta))
    }

    /// One sample at `t_s` of the commanded wrench `commanded` and the unmodelled one
    /// `residual` (both body `[f; τ]`, N and N·m); a newly confirmed fault is returned.
    pub fn update(
        &mut self,
        t_s: f64,
        commanded: &Vector6<f64>,
        residual: &Vector6<f64>,
    ) -> Option<RotorFault> {
        let finite = |v: &Vector6<f64>| v.iter().all(|x| x.is_finite());
        if !t_s.is_finite() || !finite(commanded) || !finite(residual) {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return None;
        }
        let gain = |tau: f64| match self.last_t {
            Some(t0) => 1.0 - libm::exp(-(t_s - t0) / tau.max(1e-6)),
            None => 1.0,
        };
        if self.last_t.is_some_and(|t0| t_s <= t0) {
            self.counters.out_of_order = self.counters.out_of_order.saturating_add(1);
            return None;
        }
        let (a, a_f) = (
            gain(self.cfg.time_constant_s),
            gain(self.cfg.command_time_constant_s),
        );
        self.last_t = Some(t_s);
        self.f += (self.b_inv * commanded - self.f) * a_f;
        self.df += (self.b_inv * residual - self.df) * a;
        let Some((k, eta)) = self.signature() else {
            self.candidate = None;
            return None;
        };
        let failed = eta < self.cfg.failed_below;
        let since = match self.candidate {
            Some((c, f, since)) if c == k && f == failed => since,
            _ => {
                self.candidate = Some((k, failed, t_s));
                t_s
            }
        };
        if t_s - since < self.cfg.confirm_s {
            return None;
        }
        let new = match self.health[k] {
            RotorHealth::Healthy => true,
            RotorHealth::Degraded { .. } => failed,
            RotorHealth::Failed { .. } => false,
        };
        if failed {
            self.health[k] = RotorHealth::Failed { efficiency: eta };
        } else if let RotorHealth::Degraded { efficiency } = &mut self.health[k] {
            *efficiency = eta;
        } else if new {
            self.health[k] = RotorHealth::Degraded { efficiency: eta };
        }
        new.then_some(RotorFault {
            rotor: k + 1,
            efficiency: eta,
            failed,
            t_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{alloc, hover};
    use super::*;
    use crate::model::Vehicle;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    /// What the observers see when rotor `k` (0-based) gives `eta` of its thrust under `w`:
    /// `B (η − 1) f_k e_k`.
    fn residual_of_loss(a: &Allocator, w: &Vector6<f64>, k: usize, eta: f64) -> Vector6<f64> {
        let f = a.inverse() * w;
        let mut d = Vector6::zeros();
        d[k] = (eta - 1.0) * f[k];
        a.matrix() * d
    }

    fn run(
        m: &mut RotorMonitor,
        from: f64,
        to: f64,
        w: &Vector6<f64>,
        dw: &Vector6<f64>,
    ) -> std::vec::Vec<RotorFault> {
        let mut out = std::vec::Vec::new();
        let mut t = from;
        while t < to {
            out.extend(m.update(t, w, dw));
            t += 0.01;
        }
        out
    }

    proptest! {
        /// Any one rotor losing any share beyond a quarter is named with its efficiency, once,
        /// within the filter's settling and the confirmation time.
        #[test]
        fn one_rotor_loss_is_named_with_its_efficiency(k in 0usize..6, eta in 0.0f64..0.7) {
            let a = alloc();
            let mut m = RotorMonitor::new(&a, MonitorConfig::default());
            let w = hover();
            prop_assert!(run(&mut m, 0.0, 1.0, &w, &Vector6::zeros()).is_empty());
            let faults = run(&mut m, 1.0, 3.0, &w, &residual_of_loss(&a, &w, k, eta));
            // A loss near the failed threshold may be seen degraded first, on the way down.
            prop_assert!(!faults.is_empty() && faults.len() <= 2, "{:?}", faults);
            let last = faults[faults.len() - 1];
            prop_assert!(faults.iter().all(|f| f.rotor == k + 1), "{:?}", faults);
            prop_assert!((last.efficiency - eta).abs() < 0.1, "{} vs {}", last.efficiency, eta);
            prop_assert_eq!(last.failed, eta < 0.25);
            // Settling of the low-pass to the threshold plus the confirmation time.
            prop_assert!(faults[0].t_s - 1.0 <= 0.25, "{} s", faults[0].t_s - 1.0);
        }

        /// No single-rotor signature from any one of: a mass error of up to ±30 % (all rotors
        /// alike), a steady wind of up to 1 N, a centre of mass up to 2 cm off.
        #[test]
        fn mass_wind_or_offset_alone_is_not_a_rotor(
            which in 0usize..3,
            dm in -0.3f64..0.3,
            wind in proptest::array::uniform3(-1.0f64..1.0),
            com in proptest::array::uniform2(-0.02f64..0.02),
        ) {
            let (dm, wind, com) = match which {
                0 => (dm, [0.0; 3], [0.0; 2]),
                1 => (0.0, wind, [0.0; 2]),
                _ => (0.0, [0.0; 3], com),
            };
            prop_assert!(faults_for(dm, wind, com).is_empty());
        }
    }

    /// The monitor's reports for a static mass error `dm` (share of the mass), wind (N, body)
    /// and centre-of-mass offset (m, body x and y) under the hover wrench, over 3 s.
    fn faults_for(dm: f64, wind: [f64; 3], com: [f64; 2]) -> std::vec::Vec<RotorFault> {
        let a = alloc();
        let v = Vehicle::table_3_2();
        let mut m = RotorMonitor::new(&a, MonitorConfig::default());
        let w = hover();
        let weight = v.mass * v.gravity;
        let force = Vector3::new(wind[0], wind[1], -dm * weight + wind[2]);
        let torque = Vector3::new(com[0], com[1], 0.0).cross(&Vector3::new(0.0, 0.0, -weight));
        let dw = Vector6::new(force.x, force.y, force.z, torque.x, torque.y, torque.z);
        run(&mut m, 0.0, 3.0, &w, &dw)
    }

    /// A degraded rotor that then dies is reported twice, degraded then failed; a brief
    /// signature shorter than the confirmation time is not reported.
    #[test]
    fn degraded_then_failed_and_brief_signatures() {
        let a = alloc();
        let w = hover();
        let mut m = RotorMonitor::new(&a, MonitorConfig::default());
        let f = run(&mut m, 0.0, 2.0, &w, &residual_of_loss(&a, &w, 2, 0.5));
        assert_eq!(f.len(), 1);
        assert!(!f[0].failed && f[0].rotor == 3);
        assert!(matches!(m.health()[2], RotorHealth::Degraded { .. }));
        let f = run(&mut m, 2.0, 4.0, &w, &residual_of_loss(&a, &w, 2, 0.0));
        assert_eq!(f.len(), 1);
        assert!(
            f[0].failed && f[0].rotor == 3 && f[0].efficiency < 0.1,
            "{f:?}"
        );
        assert!(run(&mut m, 4.0, 5.0, &w, &residual_of_loss(&a, &w, 2, 0.0)).is_empty());

        let mut m = RotorMonitor::new(&a, MonitorConfig::default());
        let dead = residual_of_loss(&a, &w, 4, 0.0);
        for i in 0..100 {
            // 30 ms of a dead rotor 5 every second (the confirmation takes 50 ms).
            let t = f64::from(i) * 0.01;
            let dw = if i % 100 < 3 { dead } else { Vector6::zeros() };
            assert_eq!(m.update(t, &w, &dw), None);
        }
        assert_eq!(m.health(), [RotorHealth::Healthy; 6]);
    }

    /// Bad samples are refused and counted and change nothing.
    #[test]
    fn bad_samples_are_counted() {
        let a = alloc();
        let w = hover();
        let mut m = RotorMonitor::new(&a, MonitorConfig::default());
        let mut nan = w;
        nan[3] = f64::NAN;
        assert_eq!(m.update(0.0, &nan, &Vector6::zeros()), None);
        assert_eq!(m.update(f64::INFINITY, &w, &Vector6::zeros()), None);
        assert_eq!(m.update(1.0, &w, &Vector6::zeros()), None);
        assert_eq!(m.update(0.5, &w, &Vector6::zeros()), None);
        let c = m.counters();
        assert_eq!((c.non_finite, c.out_of_order), (2, 1));
    }

    /// A rotor named degraded is judged failed on its own efficiency once its loss deepens,
    /// even when the residual has spread over the others by then (the controller pushing them);
    /// the same spread residual names no rotor that was not isolated first.
    #[test]
    fn a_degraded_rotor_that_dies_is_failed_without_isolation() {
        let a = alloc();
        let w = hover();
        let f = a.inverse() * w;
        // Rotor 2 (index 1) at 10 % of its thrust, and each other rotor's share 0.3 of that
        // loss: ‖others‖ = 0.3·√5 ≈ 0.67 of |Δf₂|, past the 0.5 isolation.
        let mut df = Vector6::from_element(-0.3 * (0.9 * f[1]));
        df[1] = -0.9 * f[1];
        let spread = a.matrix() * df;
        let mut m = RotorMonitor::new(&a, MonitorConfig::default());
        assert!(run(&mut m, 0.0, 1.0, &w, &spread).is_empty());
        assert_eq!(m.health(), [RotorHealth::Healthy; 6]);

        let mut m = RotorMonitor::new(&a, MonitorConfig::default());
        let first = run(&mut m, 0.0, 1.0, &w, &residual_of_loss(&a, &w, 1, 0.5));
        assert_eq!(first.len(), 1);
        assert!(!first[0].failed && first[0].rotor == 2, "{first:?}");
        let then = run(&mut m, 1.0, 2.0, &w, &spread);
        assert_eq!(then.len(), 1, "{then:?}");
        assert!(then[0].failed && then[0].rotor == 2, "{then:?}");
        assert!((then[0].efficiency - 0.1).abs() < 0.02, "{then:?}");
    }
}
