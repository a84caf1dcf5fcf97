//! Latency compensation by replaying what happened since the mocap sample was captured.
//!
//! The mocap pose is `L` seconds old when it arrives (about 0.15 s in the seed's setup,
//! section 3.4.2); the core's estimator extrapolates it with a constant body twist. During a
//! manoeuvre the twist is not constant, and the firmware knows better: the gyro rates arrive
//! without that latency, and the commanded body force is its own output. This predictor
//! integrates the attitude with the recorded gyro rates and the velocity with the recorded
//! commanded specific force (a Smith-predictor-style replay), from the capture time to now:
//! `Ṙ = R ω̂`, `v̇ = R f/m − (0, 0, G)`, `ṗ = v` (world frame, z up), in fixed sub-steps.
//! Fixed-size ring buffers, no heap.

use fahex_core::lie::{exp_so3, Se3};
use nalgebra::{Vector3, Vector6};

const CAP: usize = 256;
/// Integration sub-step, s.
pub const SUBSTEP_S: f64 = 0.005;
/// Longest replay, s (older gaps fall back to the constant-twist prediction). It covers the
/// mocap latency, the mocap timeout and the fallback's dead-reckoned hold
/// (`fallback.mocap_hold_s`); the histories hold 2.5 s at 100 Hz.
pub const MAX_REPLAY_S: f64 = 1.0;

/// A time-stamped vector history (chronological ring buffer).
#[derive(Debug, Clone)]
struct History {
    t: [f64; CAP],
    v: [Vector3<f64>; CAP],
    head: usize,
    len: usize,
}

impl History {
    fn new() -> Self {
        Self {
            t: [0.0; CAP],
            v: [Vector3::zeros(); CAP],
            head: 0,
            len: 0,
        }
    }

    fn push(&mut self, t: f64, v: Vector3<f64>) {
        if self.len > 0 && t < self.t[(self.head + CAP - 1) % CAP] {
            return; // out of order
        }
        self.t[self.head] = t;
        self.v[self.head] = v;
        self.head = (self.head + 1) % CAP;
        self.len = (self.len + 1).min(CAP);
    }

    fn clear(&mut self) {
        self.len = 0;
    }

    /// The time average over `[t0, t1]` of the piecewise-constant history (each value in force
    /// until the next), zero where none was in force.
    fn mean(&self, t0: f64, t1: f64) -> Option<Vector3<f64>> {
        let span = t1 - t0;
        if !(span.is_finite() && span > 0.0) {
            return None;
        }
        let mut sum = Vector3::zeros();
        // From the entry in force at t0 to the last one that starts before t1.
        for i in self.count_not_after(t0).saturating_sub(1)..self.len {
            let (t, f) = self.at(i);
            if t >= t1 {
                break;
            }
            let end = if i + 1 < self.len {
                self.at(i + 1).0
            } else {
                f64::INFINITY
            };
            let overlap = end.min(t1) - t.max(t0);
            if overlap > 0.0 {
                sum += f * overlap;
            }
        }
        Some(sum / span)
    }

    /// The latest value, if any.
    fn latest(&self) -> Option<(f64, Vector3<f64>)> {
        (self.len > 0).then(|| self.at(self.len - 1))
    }

    fn at(&self, i: usize) -> (f64, Vector3<f64>) {
        let k = (self.head + CAP - self.len + i) % CAP;
        (self.t[k], self.v[k])
    }

    /// The number of entries not after `t` (binary search: the history is chronological).
    fn count_not_after(&self, t: f64) -> usize {
        let (mut lo, mut hi) = (0, self.len);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if self.at(mid).0 <= t {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// A cursor positioned at the last entry not after `t0`.
    fn cursor(&self, t0: f64) -> Cursor {
        Cursor {
            i: self.count_not_after(t0).saturating_sub(1),
        }
    }

    /// Value in force at `t` (the latest entry not after `t`), advancing `c`.
    fn value(&self, c: &mut Cursor, t: f64) -> Option<Vector3<f64>> {
        if self.len == 0 {
            return None;
        }
        while c.i + 1 < self.len && self.at(c.i + 1).0 <= t {
            c.i += 1;
        }
        let (ti, v) = self.at(c.i);
        (ti <= t).then_some(v)
    }
}

struct Cursor {
    i: usize,
}

/// The replaying predictor.
#[derive(Debug, Clone)]
pub struct Predictor {
    rates: History,
    specific_force: History,
    measured: History,
    gravity: f64,
}

impl Predictor {
    pub fn new(gravity: f64) -> Self {
        Self {
            rates: History::new(),
            specific_force: History::new(),
            measured: History::new(),
            gravity,
        }
    }

    /// Records gyro rates (body, rad/s) measured at `t_s`.
    pub fn on_rates(&mut self, t_s: f64, omega: Vector3<f64>) {
        if t_s.is_finite() && omega.iter().all(|x| x.is_finite()) {
            self.rates.push(t_s, omega);
        }
    }

    /// Records the commanded specific force `F/m` (body, m/s²) in force from `t_s`.
    pub fn on_command(&mut self, t_s: f64, specific_force: Vector3<f64>) {
        if t_s.is_finite() && specific_force.iter().all(|x| x.is_finite()) {
            self.specific_force.push(t_s, specific_force);
        }
    }

    /// Forgets the commands (on disarm: the vehicle is no longer driven by them).
    pub fn clear_commands(&mut self) {
        self.specific_force.clear();
    }

    /// The time average of the commanded specific force (body, m/s²) over `[t0_s, t1_s]`,
    /// zero where no command was in force. `None` for an empty or non-finite interval.
    pub fn mean_command(&self, t0_s: f64, t1_s: f64) -> Option<Vector3<f64>> {
        self.specific_force.mean(t0_s, t1_s)
    }

    /// The commanded specific force in force now (body, m/s²), if any.
    pub fn latest_command(&self) -> Option<Vector3<f64>> {
        self.specific_force.latest().map(|(_, f)| f)
    }

    /// Records a measured specific force (accelerometer, body, m/s²) at `t_s`.
    pub fn on_measured(&mut self, t_s: f64, specific_force: Vector3<f64>) {
        if t_s.is_finite() && specific_force.iter().all(|x| x.is_finite()) {
            self.measured.push(t_s, specific_force);
        }
    }

    /// The time average of the measured specific force over `[t0_s, t1_s]` (body, m/s²), when
    /// the samples cover the interval (the first at or before `t0_s`, the last within
    /// `max_gap_s` of `t1_s`).
    pub fn mean_measured(&self, t0_s: f64, t1_s: f64, max_gap_s: f64) -> Option<Vector3<f64>> {
        let h = &self.measured;
        let first = (h.len > 0).then(|| h.at(0).0)?;
        let (last, _) = h.latest()?;
        (first <= t0_s && t1_s - last <= max_gap_s)
            .then(|| h.mean(t0_s, t1_s))
            .flatten()
    }

    /// Predicts the pose and body twist at `now_s` from the pose `g_c` and body twist
    /// `twist_c` at the capture time `t_c_s`, with the estimated unmodelled acceleration
    /// `disturbance` (world, m/s²) added to the commanded one. Without recorded commands the
    /// vehicle is assumed unforced beyond its velocity (resting or coasting); without recorded
    /// rates the angular rate of `twist_c` is held. `None` if the interval is not usable.
    pub fn predict(
        &self,
        g_c: &Se3,
        twist_c: &Vector6<f64>,
        t_c_s: f64,
        now_s: f64,
        disturbance: &Vector3<f64>,
    ) -> Option<(Se3, Vector6<f64>)> {
        let span = now_s - t_c_s;
        if !(span.is_finite() && (0.0..=MAX_REPLAY_S).contains(&span)) {
            return None;
        }
        let mut r = g_c.rot;
        let mut p = g_c.pos;
        let w0 = twist_c.fixed_rows::<3>(3).into_owned();
        let mut v = r * twist_c.fixed_rows::<3>(0).into_owned();
        let mut rc = self.rates.cursor(t_c_s);
        let mut fc = self.specific_force.cursor(t_c_s);
        let g = Vector3::new(0.0, 0.0, self.gravity);
        let n = (span / SUBSTEP_S).ceil().max(1.0) as usize;
        let h = span / n as f64;
        let mut w = w0;
        for k in 0..n {
            let t = t_c_s + (k as f64 + 0.5) * h;
            w = self.rates.value(&mut rc, t).unwrap_or(w0);
            let r_mid = r * exp_so3(&(w * (0.5 * h)));
            let a = match self.specific_force.value(&mut fc, t) {
                Some(f) => r_mid * f - g + disturbance,
                None => Vector3::zeros(),
            };
            p += v * h + a * (0.5 * h * h);
            v += a * h;
            r *= exp_so3(&(w * h));
        }
        if let Some(latest) = self.rates.value(&mut rc, now_s) {
            w = latest;
        }
        let vb = r.transpose() * v;
        let twist = Vector6::new(vb.x, vb.y, vb.z, w.x, w.y, w.z);
        let pose = Se3::new(r, p);
        (pose.is_finite() && twist.iter().all(|x| x.is_finite())).then_some((pose, twist))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::lie::rot_x;

    #[test]
    fn constant_rate_and_force_match_closed_forms() {
        let mut pr = Predictor::new(9.8);
        let w = Vector3::new(0.0, 0.0, 0.8);
        // Specific force (0, 1, G) in a body yawing about z: world accel (R(t)·(0,1,0)) and the
        // vertical part cancels gravity.
        for k in 0..200 {
            pr.on_rates(k as f64 * 0.005, w);
        }
        pr.on_command(0.0, Vector3::new(0.0, 1.0, 9.8));
        let g0 = Se3::new(nalgebra::Matrix3::identity(), Vector3::new(1.0, 2.0, 3.0));
        let (g, tw) = pr
            .predict(
                &g0,
                &Vector6::new(0.5, 0.0, 0.0, 0.0, 0.0, 0.8),
                0.1,
                0.4,
                &Vector3::zeros(),
            )
            .unwrap();
        let t = 0.3;
        let th = 0.8 * t;
        assert!((g.rot - fahex_core::lie::rot_z(th)).norm() < 1e-9);
        // World velocity starts at (0.5, 0, 0); the acceleration is (−sin θ, cos θ, 0).
        let vx = 0.5 + ((th).cos() - 1.0) / 0.8;
        let vy = (th).sin() / 0.8;
        let v_world = g.rot * tw.fixed_rows::<3>(0).into_owned();
        assert!(
            (v_world - Vector3::new(vx, vy, 0.0)).norm() < 2e-3,
            "{v_world}"
        );
        let px = 1.0 + 0.5 * t + ((th).sin() / 0.8 - t) / 0.8;
        let py = 2.0 + (1.0 - (th).cos()) / 0.64;
        assert!(
            (g.pos - Vector3::new(px, py, 3.0)).norm() < 2e-3,
            "{}",
            g.pos
        );
        assert!((tw[5] - 0.8).abs() < 1e-12);
    }

    #[test]
    fn without_history_it_extrapolates_the_twist() {
        let pr = Predictor::new(9.8);
        let g0 = Se3::new(rot_x(0.1), Vector3::zeros());
        let tw = Vector6::new(0.0, 0.0, 0.0, 0.2, 0.0, 0.0);
        let z = Vector3::zeros();
        let (g, t) = pr.predict(&g0, &tw, 0.0, 0.15, &z).unwrap();
        assert!((g.rot - rot_x(0.13)).norm() < 1e-9);
        assert_eq!(t, tw);
        assert!(pr.predict(&g0, &tw, 0.0, MAX_REPLAY_S + 0.1, &z).is_none());
        assert!(pr.predict(&g0, &tw, 0.2, 0.1, &z).is_none());
    }

    #[test]
    fn mean_command_weights_by_time_and_disturbance_adds_to_the_command() {
        let mut pr = Predictor::new(9.8);
        assert_eq!(pr.mean_command(0.0, 1.0), Some(Vector3::zeros()));
        pr.on_command(0.0, Vector3::new(0.0, 0.0, 9.8));
        pr.on_command(0.05, Vector3::new(1.0, 0.0, 9.8));
        // [0.03, 0.08]: 0.02 s of the first, 0.03 s of the second.
        let m = pr.mean_command(0.03, 0.08).unwrap();
        assert!((m - Vector3::new(0.6, 0.0, 9.8)).norm() < 1e-12, "{m}");
        // Before the first command nothing was in force.
        let m = pr.mean_command(-0.05, 0.05).unwrap();
        assert!((m - Vector3::new(0.0, 0.0, 4.9)).norm() < 1e-12, "{m}");
        assert!(pr.mean_command(0.1, 0.1).is_none());
        // A hover command with a downward disturbance d: the replay falls as d t²/2.
        let mut pr = Predictor::new(9.8);
        pr.on_command(0.0, Vector3::new(0.0, 0.0, 9.8));
        let g0 = Se3::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
        let d = Vector3::new(0.2, 0.0, -0.9);
        let (g, tw) = pr.predict(&g0, &Vector6::zeros(), 0.0, 0.2, &d).unwrap();
        assert!((g.pos - (g0.pos + d * 0.02)).norm() < 1e-12, "{}", g.pos);
        assert!((tw.fixed_rows::<3>(0) - d * 0.2).norm() < 1e-12);
    }

    /// The searched average equals the plain sum over every entry, for intervals anywhere in a
    /// history that has wrapped around its ring.
    #[test]
    fn the_interval_average_equals_the_plain_sum() {
        let mut h = History::new();
        let mut t = 0.0;
        for k in 0..(CAP + 40) {
            t += 0.003 + 0.004 * ((k * 7 % 11) as f64 / 11.0);
            h.push(
                t,
                Vector3::new((k as f64).sin(), (k % 5) as f64, -(k as f64) * 0.01),
            );
        }
        let plain = |t0: f64, t1: f64| {
            let mut sum = Vector3::zeros();
            for i in 0..h.len {
                let (ti, f) = h.at(i);
                let end = if i + 1 < h.len {
                    h.at(i + 1).0
                } else {
                    f64::INFINITY
                };
                let overlap = end.min(t1) - ti.max(t0);
                if overlap > 0.0 {
                    sum += f * overlap;
                }
            }
            sum / (t1 - t0)
        };
        let first = h.at(0).0;
        for j in 0..200 {
            let t0 = first - 0.05 + (t - first + 0.1) * (j as f64 / 200.0);
            for span in [0.001, 0.01, 0.137, 0.9] {
                let got = h.mean(t0, t0 + span).unwrap();
                assert!((got - plain(t0, t0 + span)).norm() < 1e-12, "{t0} {span}");
            }
        }
    }
}
