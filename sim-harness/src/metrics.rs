//! Flight metrics from the recorded true state and the reference schedule: per reference step
//! the rise and settling time, overshoot, steady-state error and RMS errors, plus whole-run
//! numbers (peak tilt, time in rotor saturation); with a trajectory, how well it was tracked
//! ([`tracking`]).

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::geom::{rotation_distance, rpy, tilt};
use crate::operator::{HarnessTrajectory, ReferencePose};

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

/// How a trajectory was tracked over its span `[first waypoint, last waypoint]` on the clock
/// of the arm acknowledgement. Numbers that cannot be computed (never acknowledged, no
/// samples) are NaN (`null` in JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackingMetrics {
    /// Whether the operator streamed the trajectory (false: the firmware flew it from its own
    /// configuration).
    pub streamed: bool,
    pub waypoints: usize,
    /// Flight (simulation) time of the arm acknowledgement, s; none if never acknowledged.
    pub arm_ack_s: Option<f64>,
    /// The span in flight time, s.
    pub start_s: f64,
    pub end_s: f64,
    /// Recorded state samples inside the span.
    pub samples: usize,
    /// Share of those samples with the vehicle armed.
    pub armed_fraction: f64,
    /// RMS and largest of `|p − p_ref|`, m.
    pub position_rms_m: f64,
    pub position_worst_m: f64,
    /// RMS of `p − p_ref` per axis (world x, y, z), m.
    pub position_rms_xyz_m: [f64; 3],
    /// Roll, pitch, yaw of `R_refᵀ R`: RMS and largest magnitude per angle, rad.
    pub attitude_rms_rpy_rad: [f64; 3],
    pub attitude_worst_rpy_rad: [f64; 3],
    /// Geodesic attitude error `‖log(R_refᵀ R)‖`: RMS and largest, rad.
    pub attitude_rms_rad: f64,
    pub attitude_worst_rad: f64,
    /// The delay τ in [0, 0.5] s minimising the RMS of `|p(t) − p_ref(t − τ)|`, s.
    pub lag_s: f64,
    /// That RMS at `lag_s`, m.
    pub position_rms_at_lag_m: f64,
}

/// Largest lag searched, s.
pub const MAX_LAG_S: f64 = 0.5;

/// RMS of `|p(t) − p_ref(t − τ)|` over `samples`, `ack_s` the trajectory clock's zero.
fn rms_at_lag(samples: &[&Sample], traj: &HarnessTrajectory, ack_s: f64, tau: f64) -> f64 {
    let sum: f64 = samples
        .iter()
        .map(|s| (s.p - traj.sample(s.t - ack_s - tau).pose.pos).norm_squared())
        .sum();
    (sum / samples.len().max(1) as f64).sqrt()
}

/// The lag in [0, [`MAX_LAG_S`]] with the least [`rms_at_lag`]: a 10 ms grid, a 1 ms grid
/// around its best point, then a golden-section search within ±1 ms of that.
fn best_lag(samples: &[&Sample], traj: &HarnessTrajectory, ack_s: f64) -> (f64, f64) {
    let f = |tau: f64| rms_at_lag(samples, traj, ack_s, tau);
    let grid = |lo: f64, hi: f64, step: f64| {
        let n = ((hi - lo) / step).round() as usize;
        (0..=n)
            .map(|k| (lo + k as f64 * step).clamp(0.0, MAX_LAG_S))
            .map(|t| (t, f(t)))
            .fold((0.0, f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b })
    };
    let (t10, _) = grid(0.0, MAX_LAG_S, 0.01);
    let (t1, r1) = grid((t10 - 0.01).max(0.0), (t10 + 0.01).min(MAX_LAG_S), 0.001);
    let (mut a, mut b) = ((t1 - 0.001).max(0.0), (t1 + 0.001).min(MAX_LAG_S));
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..30 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    let t = 0.5 * (a + b);
    let r = f(t);
    if r <= r1 {
        (t, r)
    } else {
        (t1, r1)
    }
}

/// The tracking of `traj` by `samples` (time-ordered true states, flight time), its clock
/// starting at `ack_s` (flight time of the arm acknowledgement; none: never armed).
pub fn tracking(
    samples: &[Sample],
    traj: &HarnessTrajectory,
    ack_s: Option<f64>,
    streamed: bool,
) -> TrackingMetrics {
    let nan = f64::NAN;
    let mut m = TrackingMetrics {
        streamed,
        waypoints: traj.len(),
        arm_ack_s: ack_s,
        start_s: nan,
        end_s: nan,
        samples: 0,
        armed_fraction: 0.0,
        position_rms_m: nan,
        position_worst_m: nan,
        position_rms_xyz_m: [nan; 3],
        attitude_rms_rpy_rad: [nan; 3],
        attitude_worst_rpy_rad: [nan; 3],
        attitude_rms_rad: nan,
        attitude_worst_rad: nan,
        lag_s: nan,
        position_rms_at_lag_m: nan,
    };
    let Some(ack) = ack_s else {
        return m;
    };
    m.start_s = ack + traj.start_s();
    m.end_s = ack + traj.end_s();
    let span: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.t >= m.start_s && s.t <= m.end_s)
        .collect();
    m.samples = span.len();
    if span.is_empty() {
        return m;
    }
    let n = span.len() as f64;
    m.armed_fraction = span.iter().filter(|s| s.armed).count() as f64 / n;
    let (mut sp, mut worst_p, mut sxyz) = (0.0, 0.0f64, Vector3::zeros());
    let (mut sa, mut worst_a, mut srpy, mut worst_rpy) =
        (0.0, 0.0f64, Vector3::zeros(), Vector3::<f64>::zeros());
    for s in &span {
        let r = traj.sample(s.t - ack);
        let e = s.p - r.pose.pos;
        sp += e.norm_squared();
        worst_p = worst_p.max(e.norm());
        sxyz += e.component_mul(&e);
        let er = r.pose.rot.transpose() * s.r;
        let a = rotation_distance(&r.pose.rot, &s.r);
        sa += a * a;
        worst_a = worst_a.max(a);
        let angles = rpy(&er);
        srpy += angles.component_mul(&angles);
        worst_rpy = worst_rpy.zip_map(&angles, |w, x| w.max(x.abs()));
    }
    m.position_rms_m = (sp / n).sqrt();
    m.position_worst_m = worst_p;
    m.position_rms_xyz_m = (sxyz / n).map(f64::sqrt).into();
    m.attitude_rms_rad = (sa / n).sqrt();
    m.attitude_worst_rad = worst_a;
    m.attitude_rms_rpy_rad = (srpy / n).map(f64::sqrt).into();
    m.attitude_worst_rpy_rad = worst_rpy.into();
    let (lag, at_lag) = best_lag(&span, traj, ack);
    m.lag_s = lag;
    m.position_rms_at_lag_m = at_lag;
    m
}

/// Settling band: the position error a step must stay within, m (the seed experiment's
/// acceptance, 5 cm, whatever the size of the step).
pub const SETTLING_BAND_M: f64 = 0.05;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::from_rpy;
    use fahex_core::trajectory::Waypoint;

    /// A figure-eight-like reference, 0.1 s waypoints from 1 s to 9 s on the ack clock, with a
    /// pitch wave.
    fn reference() -> Box<HarnessTrajectory> {
        let wps: Vec<Waypoint> = (0..=80)
            .map(|k| {
                let tau = k as f64 * 0.1;
                let w = 2.0 * std::f64::consts::PI * tau / 8.0;
                Waypoint::new(
                    1.0 + tau,
                    [0.5 * w.sin(), 0.15 * (2.0 * w).sin(), 0.8],
                    [0.0, 0.2 * (2.0 * w).sin(), 0.0],
                )
            })
            .collect();
        Box::new(HarnessTrajectory::new(&wps).unwrap())
    }

    /// Samples at 100 Hz over flight time [0, 14] s with the ack at 2 s, from `flown(t_ack)`.
    fn fly(flown: impl Fn(f64) -> (Vector3<f64>, Matrix3<f64>)) -> Vec<Sample> {
        (0..=1400)
            .map(|i| {
                let t = i as f64 * 0.01;
                let (p, r) = flown(t - 2.0);
                Sample {
                    t,
                    p,
                    r,
                    armed: t >= 2.0,
                }
            })
            .collect()
    }

    #[test]
    fn a_delayed_copy_of_the_reference_has_that_lag_and_no_error_at_it() {
        let tr = reference();
        let samples = fly(|t| {
            let s = tr.sample(t - 0.12);
            (s.pose.pos, s.pose.rot)
        });
        let m = tracking(&samples, &tr, Some(2.0), true);
        assert!((m.lag_s - 0.12).abs() < 2e-3, "{}", m.lag_s);
        assert!(
            m.position_rms_at_lag_m < 1e-3,
            "{}",
            m.position_rms_at_lag_m
        );
        // Without the shift the error is that of the delay: clearly larger.
        assert!(m.position_rms_m > 20.0 * m.position_rms_at_lag_m);
        assert_eq!((m.start_s, m.end_s), (3.0, 11.0));
        assert_eq!(m.samples, 801);
        assert_eq!(m.armed_fraction, 1.0);
    }

    #[test]
    fn a_constant_offset_is_its_own_rms_and_a_pitch_error_its_angle() {
        let tr = reference();
        let d = Vector3::new(0.0, 0.01, 0.0);
        let samples = fly(|t| {
            let s = tr.sample(t);
            (
                s.pose.pos + d,
                s.pose.rot * from_rpy(&Vector3::new(0.0, 0.05, 0.0)),
            )
        });
        let m = tracking(&samples, &tr, Some(2.0), false);
        assert!(
            (m.position_rms_m - 0.01).abs() < 1e-12,
            "{}",
            m.position_rms_m
        );
        assert!((m.position_worst_m - 0.01).abs() < 1e-12);
        assert!(m.position_rms_xyz_m[0] < 1e-12 && m.position_rms_xyz_m[2] < 1e-12);
        assert!((m.position_rms_xyz_m[1] - 0.01).abs() < 1e-12);
        assert!(m.lag_s < 2e-3, "{}", m.lag_s);
        assert!((m.attitude_rms_rpy_rad[1] - 0.05).abs() < 1e-9);
        assert!(m.attitude_rms_rpy_rad[0] < 1e-9 && m.attitude_rms_rpy_rad[2] < 1e-9);
        assert!((m.attitude_worst_rpy_rad[1] - 0.05).abs() < 1e-9);
        assert!((m.attitude_rms_rad - 0.05).abs() < 1e-9);
        assert!((m.attitude_worst_rad - 0.05).abs() < 1e-9);
    }

    #[test]
    fn never_armed_says_so() {
        let tr = reference();
        let samples = fly(|_| (Vector3::zeros(), Matrix3::identity()));
        let m = tracking(&samples, &tr, None, true);
        assert_eq!((m.samples, m.armed_fraction), (0, 0.0));
        assert!(m.position_rms_m.is_nan() && m.arm_ack_s.is_none());
        let disarmed: Vec<Sample> = samples
            .iter()
            .map(|s| Sample { armed: false, ..*s })
            .collect();
        let m = tracking(&disarmed, &tr, Some(2.0), true);
        assert_eq!(m.armed_fraction, 0.0);
        assert_eq!(m.samples, 801);
    }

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
