//! Flight metrics from the recorded true state and the reference schedule: per reference step
//! the rise and settling time, overshoot, steady-state error and RMS errors, plus whole-run
//! numbers (peak tilt, time in rotor saturation).

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::geom::{rotation_distance, tilt};
use crate::operator::ReferencePose;

/// One recorded instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub p: Vector3<f64>,
    pub r: Matrix3<f64>,
    pub armed: bool,
}

/// Metrics of one reference segment `[start_s, end_s)`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepMetrics {
    pub index: usize,
    pub start_s: f64,
    pub end_s: f64,
    /// Reference position of the segment, m.
    pub target_m: [f64; 3],
    /// Size of the step from the previous reference (or the start position), m.
    pub step_m: f64,
    /// 10 % → 90 % rise time along the step, s.
    pub rise_time_s: Option<f64>,
    /// Time after the step until the position stays within the band, s.
    pub settling_time_s: Option<f64>,
    /// Settling band used, m.
    pub settling_band_m: f64,
    /// Largest travel past the target along the step, % of the step.
    pub overshoot_pct: Option<f64>,
    /// Mean position error over the segment's last second, m.
    pub steady_state_error_m: f64,
    pub rms_position_error_m: f64,
    pub rms_attitude_error_rad: f64,
    pub max_position_error_m: f64,
}

/// Whole-run metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightMetrics {
    pub steps: Vec<StepMetrics>,
    /// RMS position error while armed, m.
    pub rms_position_error_m: f64,
    /// RMS attitude error while armed, rad.
    pub rms_attitude_error_rad: f64,
    /// Largest tilt of the body z axis from vertical, rad.
    pub peak_tilt_rad: f64,
    /// Time armed, s.
    pub armed_time_s: f64,
}

/// Computes the metrics of `samples` (time-ordered, uniform spacing `dt`) against `reference`
/// starting from `start_position`.
pub fn compute(
    samples: &[Sample],
    dt: f64,
    reference: &[ReferencePose],
    start_position: Vector3<f64>,
    end_s: f64,
) -> FlightMetrics {
    let mut refs: Vec<ReferencePose> = reference.to_vec();
    refs.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut steps = Vec::new();
    let mut prev = start_position;
    for (k, r) in refs.iter().enumerate() {
        let seg_end = refs.get(k + 1).map_or(end_s, |n| n.at_s).min(end_s);
        let target = Vector3::from(r.position_m);
        let rr = r.rotation();
        let seg: Vec<&Sample> = samples
            .iter()
            .filter(|s| s.t >= r.at_s && s.t < seg_end)
            .collect();
        let d = target - prev;
        let step = d.norm();
        prev = target;
        if seg.is_empty() {
            continue;
        }
        let err = |s: &Sample| (s.p - target).norm();
        let n = seg.len() as f64;
        let rms_p = (seg.iter().map(|s| err(s).powi(2)).sum::<f64>() / n).sqrt();
        let rms_a = (seg
            .iter()
            .map(|s| rotation_distance(&s.r, &rr).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let max_p = seg.iter().map(|s| err(s)).fold(0.0, f64::max);
        let tail: Vec<&&Sample> = seg.iter().filter(|s| s.t >= seg_end - 1.0).collect();
        let sse = if tail.is_empty() {
            0.0
        } else {
            tail.iter().map(|s| err(s)).sum::<f64>() / tail.len() as f64
        };
        let band = SETTLING_BAND_M;
        let (mut rise, mut overshoot) = (None, None);
        if step > 1e-6 {
            let progress = |s: &Sample| (s.p - (target - d)).dot(&d) / (step * step);
            let t10 = seg.iter().find(|s| progress(s) >= 0.1).map(|s| s.t);
            let t90 = seg.iter().find(|s| progress(s) >= 0.9).map(|s| s.t);
            if let (Some(a), Some(b)) = (t10, t90) {
                rise = Some(b - a);
            }
            let peak = seg.iter().map(|s| progress(s)).fold(f64::MIN, f64::max);
            overshoot = Some(((peak - 1.0) * 100.0).max(0.0));
        }
        // Settled from just after the last sample outside the band, if the end is inside it.
        let settling = match seg.iter().rposition(|s| err(s) > band) {
            None => Some(0.0),
            Some(i) if i + 1 < seg.len() => Some(seg[i + 1].t - r.at_s),
            Some(_) => None,
        };
        steps.push(StepMetrics {
            index: k,
            start_s: r.at_s,
            end_s: seg_end,
            target_m: r.position_m,
            step_m: step,
            rise_time_s: rise,
            settling_time_s: settling,
            settling_band_m: band,
            overshoot_pct: overshoot,
            steady_state_error_m: sse,
            rms_position_error_m: rms_p,
            rms_attitude_error_rad: rms_a,
            max_position_error_m: max_p,
        });
    }
    let mut sum_p = 0.0;
    let mut sum_a = 0.0;
    let mut n = 0usize;
    let mut peak_tilt: f64 = 0.0;
    for s in samples {
        peak_tilt = peak_tilt.max(tilt(&s.r));
        if !s.armed {
            continue;
        }
        let r = refs.iter().rfind(|r| r.at_s <= s.t);
        if let Some(r) = r {
            sum_p += (s.p - Vector3::from(r.position_m)).norm_squared();
            sum_a += rotation_distance(&s.r, &r.rotation()).powi(2);
            n += 1;
        }
    }
    let nf = (n.max(1)) as f64;
    FlightMetrics {
        steps,
        rms_position_error_m: (sum_p / nf).sqrt(),
        rms_attitude_error_rad: (sum_a / nf).sqrt(),
        peak_tilt_rad: peak_tilt,
        armed_time_s: samples.iter().filter(|s| s.armed).count() as f64 * dt,
    }
}

/// Settling band: the position error a step must stay within, m (the seed experiment's
/// acceptance, 5 cm, whatever the size of the step).
pub const SETTLING_BAND_M: f64 = 0.05;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_order_step_has_textbook_metrics() {
        // y(t) = 1 - e^{-t/τ}: rise 10→90 % = τ ln 9, 5 % settling = τ ln 20, no overshoot.
        let tau = 0.5;
        let dt = 1e-3;
        let refs = [ReferencePose::level(0.0, [0.0, 1.0, 0.0])];
        let samples: Vec<Sample> = (0..10_000)
            .map(|i| {
                let t = i as f64 * dt;
                Sample {
                    t,
                    p: Vector3::new(0.0, 1.0 - (-t / tau).exp(), 0.0),
                    r: Matrix3::identity(),
                    armed: true,
                }
            })
            .collect();
        let m = compute(&samples, dt, &refs, Vector3::zeros(), 10.0);
        let s = &m.steps[0];
        assert!((s.rise_time_s.unwrap() - tau * 9f64.ln()).abs() < 2e-3);
        assert!((s.settling_time_s.unwrap() - tau * 20f64.ln()).abs() < 2e-3);
        assert_eq!(s.overshoot_pct, Some(0.0));
        assert!(s.steady_state_error_m < 1e-6);
        assert_eq!(m.peak_tilt_rad, 0.0);
    }

    #[test]
    fn settling_band_is_five_centimetres_whatever_the_step() {
        // A 2 m first-order step enters the 5 cm band at τ ln(2 / 0.05) = τ ln 40.
        let tau = 0.4;
        let dt = 1e-3;
        let refs = [ReferencePose::level(0.0, [0.0, 2.0, 0.0])];
        let samples: Vec<Sample> = (0..10_000)
            .map(|i| {
                let t = i as f64 * dt;
                Sample {
                    t,
                    p: Vector3::new(0.0, 2.0 * (1.0 - (-t / tau).exp()), 0.0),
                    r: Matrix3::identity(),
                    armed: true,
                }
            })
            .collect();
        let m = compute(&samples, dt, &refs, Vector3::zeros(), 10.0);
        let s = &m.steps[0];
        assert_eq!(s.settling_band_m, 0.05);
        assert!((s.settling_time_s.unwrap() - tau * 40f64.ln()).abs() < 2e-3);
    }
}
