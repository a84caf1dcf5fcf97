//! Emulation of the motion-capture system: samples the true pose at a fixed rate, adds noise,
//! drops samples inside dropout windows and delivers the rest after a latency (a delay line),
//! as ATT_POS_MOCAP (quaternion NED → FRD, position NED, timestamp = capture time).

use std::collections::VecDeque;

use fahex_core::frames::world_to_ned;
use fahex_core::lie::exp_so3;
use mavlink::dialects::common::ATT_POS_MOCAP_DATA;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::mavio::{attitude_quaternion, Msg};
use crate::plant::RigidState;
use crate::rng::Rng;

/// A time window `[start_s, end_s)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub start_s: f64,
    pub end_s: f64,
}

impl Window {
    pub fn contains(&self, t: f64) -> bool {
        t >= self.start_s && t < self.end_s
    }
}

/// Motion-capture settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MocapConfig {
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Delay from capture to delivery, s (the seed measured about 0.15 s).
    pub latency_s: f64,
    /// Extra delay drawn uniformly from `[0, latency_jitter_s]` per sample (order is kept), s.
    pub latency_jitter_s: f64,
    /// Position noise, standard deviation per axis, m.
    pub position_noise_m: f64,
    /// Attitude noise, standard deviation per axis of a small rotation, rad.
    pub attitude_noise_rad: f64,
    /// Windows in which no sample is captured.
    pub dropouts: Vec<Window>,
    /// MAVLink system id the mocap messages carry.
    pub system_id: u8,
    /// MAVLink component id the mocap messages carry.
    pub component_id: u8,
}

impl Default for MocapConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            latency_s: 0.15,
            latency_jitter_s: 0.0,
            position_noise_m: 0.0,
            attitude_noise_rad: 0.0,
            dropouts: Vec::new(),
            system_id: 1,
            component_id: 197,
        }
    }
}

/// One measured pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapSample {
    /// When the pose was captured, µs of the simulation clock.
    pub capture_us: u64,
    /// When it is delivered, µs.
    pub release_us: u64,
    /// Measured attitude (world z-up).
    pub r: Matrix3<f64>,
    /// Measured position (world z-up), m.
    pub p: Vector3<f64>,
}

impl MocapSample {
    /// The ATT_POS_MOCAP message of this sample. The covariance holds the configured noise
    /// variances on its diagonal (x, y, z, roll, pitch, yaw).
    pub fn message(&self, cfg: &MocapConfig) -> Msg {
        let p = world_to_ned(&self.p);
        let mut cov = [0.0f32; 21];
        let pv = (cfg.position_noise_m * cfg.position_noise_m) as f32;
        let av = (cfg.attitude_noise_rad * cfg.attitude_noise_rad) as f32;
        for (k, idx) in [0usize, 6, 11, 15, 18, 20].iter().enumerate() {
            cov[*idx] = if k < 3 { pv } else { av };
        }
        Msg::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
            time_usec: self.capture_us,
            q: attitude_quaternion(&self.r),
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            covariance: cov,
        })
    }
}

/// The motion-capture emulator.
#[derive(Debug, Clone)]
pub struct Mocap {
    pub config: MocapConfig,
    next_capture_us: u64,
    line: VecDeque<MocapSample>,
    rng: Rng,
    /// Samples captured and put on the delay line.
    pub captured: u64,
    /// Samples suppressed by dropout windows.
    pub dropped: u64,
}

impl Mocap {
    pub fn new(config: MocapConfig, seed: u64) -> Self {
        Self {
            config,
            next_capture_us: 0,
            line: VecDeque::new(),
            rng: Rng::new(seed),
            captured: 0,
            dropped: 0,
        }
    }

    fn period_us(&self) -> u64 {
        if self.config.rate_hz > 0.0 {
            ((1e6 / self.config.rate_hz).round() as u64).max(1)
        } else {
            u64::MAX / 4
        }
    }

    /// Captures the true `state` if a sample is due at `now_us`, then appends to `out` every
    /// sample whose delivery time has come.
    pub fn step(&mut self, now_us: u64, state: &RigidState, out: &mut Vec<MocapSample>) {
        if now_us >= self.next_capture_us {
            let period = self.period_us();
            self.next_capture_us = (now_us / period + 1) * period;
            let t = now_us as f64 * 1e-6;
            if self.config.dropouts.iter().any(|w| w.contains(t)) {
                self.dropped += 1;
            } else {
                let c = &self.config;
                let pn = c.position_noise_m;
                let an = c.attitude_noise_rad;
                let dp = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * pn;
                let da = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * an;
                let jitter = c.latency_jitter_s.max(0.0) * self.rng.uniform();
                let delay_us = ((c.latency_s.max(0.0) + jitter) * 1e6).round() as u64;
                let mut release = now_us + delay_us;
                if let Some(last) = self.line.back() {
                    release = release.max(last.release_us);
                }
                self.line.push_back(MocapSample {
                    capture_us: now_us,
                    release_us: release,
                    r: state.r * exp_so3(&da),
                    p: state.p + dp,
                });
                self.captured += 1;
            }
        }
        while self.line.front().is_some_and(|s| s.release_us <= now_us) {
            if let Some(s) = self.line.pop_front() {
                out.push(s);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_rate_and_dropouts_are_as_configured() {
        let cfg = MocapConfig {
            dropouts: vec![Window {
                start_s: 1.0,
                end_s: 1.5,
            }],
            ..MocapConfig::default()
        };
        let mut m = Mocap::new(cfg, 1);
        let s = RigidState::at_rest(Matrix3::identity(), Vector3::new(1.0, 2.0, 3.0));
        let mut got = Vec::new();
        for t in (0..3_000_000u64).step_by(500) {
            m.step(t, &s, &mut got);
        }
        for x in &got {
            assert_eq!(x.release_us - x.capture_us, 150_000);
        }
        // 3 s at 100 Hz minus 0.5 s of dropout, minus the last 0.15 s still in the delay line.
        assert_eq!(m.dropped, 50);
        assert_eq!(got.len(), 300 - 50 - 15);
        assert!(got
            .iter()
            .all(|x| !(1_000_000..1_500_000).contains(&x.capture_us)));
        let msg = got[0].message(&m.config);
        let Msg::ATT_POS_MOCAP(d) = msg else { panic!() };
        assert_eq!((d.x, d.y, d.z), (1.0, -2.0, -3.0));
        assert_eq!(d.q, [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn noise_has_the_configured_spread() {
        let cfg = MocapConfig {
            latency_s: 0.0,
            position_noise_m: 0.01,
            attitude_noise_rad: 0.02,
            ..MocapConfig::default()
        };
        let mut m = Mocap::new(cfg, 5);
        let s = RigidState::at_rest(Matrix3::identity(), Vector3::zeros());
        let mut got = Vec::new();
        for t in (0..200_000_000u64).step_by(10_000) {
            m.step(t, &s, &mut got);
        }
        let n = got.len() as f64;
        let var_x = got.iter().map(|x| x.p.x * x.p.x).sum::<f64>() / n;
        let var_a = got
            .iter()
            .map(|x| crate::geom::rotation_distance(&x.r, &Matrix3::identity()).powi(2))
            .sum::<f64>()
            / n;
        assert!((var_x.sqrt() - 0.01).abs() < 0.0005, "{}", var_x.sqrt());
        // The angle of a 3-D Gaussian rotation vector has mean square 3σ².
        assert!(((var_a / 3.0).sqrt() - 0.02).abs() < 0.001);
    }
}
