//! The low level's gyro low-pass: a second-order Butterworth filter per body axis, the kind
//! PX4 runs on its angular velocity (`IMU_GYRO_CUTOFF`, 40 Hz by default) before its rate
//! controller and its ATTITUDE rates see it.

use nalgebra::Vector3;

/// A discrete second-order Butterworth low-pass (bilinear transform with the cut-off
/// pre-warped), direct form II, on three axes.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroFilter {
    b: [f64; 3],
    a: [f64; 2],
    /// The two delay states of each axis.
    w: [Vector3<f64>; 2],
    primed: bool,
}

impl GyroFilter {
    /// A filter with cut-off `cutoff_hz` for samples at `sample_hz`; `None` (no filtering)
    /// unless `0 < cutoff_hz < sample_hz / 2`.
    pub fn new(cutoff_hz: f64, sample_hz: f64) -> Option<Self> {
        if !(cutoff_hz > 0.0 && sample_hz.is_finite() && cutoff_hz < 0.5 * sample_hz) {
            return None;
        }
        let k = (core::f64::consts::PI * cutoff_hz / sample_hz).tan();
        let q = core::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + q * k + k * k);
        let b0 = k * k * norm;
        Some(Self {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm],
            w: [Vector3::zeros(); 2],
            primed: false,
        })
    }

    /// Filters one sample. The first sample sets the filter's steady state to itself, so a
    /// vehicle already turning does not see a start-up transient.
    pub fn apply(&mut self, x: &Vector3<f64>) -> Vector3<f64> {
        if !self.primed {
            // The delay states of a constant input x: w = x / (1 + a1 + a2).
            let w = x / (1.0 + self.a[0] + self.a[1]);
            self.w = [w, w];
            self.primed = true;
        }
        let w0 = x - self.w[0] * self.a[0] - self.w[1] * self.a[1];
        let y = w0 * self.b[0] + self.w[0] * self.b[1] + self.w[1] * self.b[2];
        self.w = [w0, self.w[0]];
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The steady-state gain of a sinusoid at `f_hz` through the filter.
    fn gain(f: &GyroFilter, f_hz: f64, fs: f64) -> f64 {
        let mut f = f.clone();
        let n = (fs * 4.0) as usize;
        let mut peak: f64 = 0.0;
        for i in 0..n {
            let t = i as f64 / fs;
            let y = f.apply(&Vector3::new(
                (2.0 * core::f64::consts::PI * f_hz * t).sin(),
                0.0,
                0.0,
            ));
            if i > n / 2 {
                peak = peak.max(y.x.abs());
            }
        }
        peak
    }

    #[test]
    fn butterworth_response() {
        let f = GyroFilter::new(40.0, 400.0).unwrap();
        // Unit DC gain, −3 dB at the cut-off, −40 dB/decade above it: at 160 Hz the analogue
        // prototype gives 1/sqrt(1 + 4⁴) = 0.0624, the bilinear map pulls it lower.
        let mut g = f.clone();
        for _ in 0..200 {
            g.apply(&Vector3::new(0.3, -0.2, 1.0));
        }
        let y = g.apply(&Vector3::new(0.3, -0.2, 1.0));
        assert!((y - Vector3::new(0.3, -0.2, 1.0)).norm() < 1e-12, "{y}");
        assert!((gain(&f, 40.0, 400.0) - core::f64::consts::FRAC_1_SQRT_2).abs() < 0.01);
        assert!(gain(&f, 4.0, 400.0) > 0.999);
        assert!(gain(&f, 160.0, 400.0) < 0.0624);
    }

    #[test]
    fn a_constant_passes_from_the_first_sample() {
        let mut f = GyroFilter::new(40.0, 400.0).unwrap();
        for _ in 0..5 {
            let y = f.apply(&Vector3::new(2.0, 0.0, -1.0));
            assert!((y - Vector3::new(2.0, 0.0, -1.0)).norm() < 1e-12);
        }
    }

    #[test]
    fn white_noise_is_reduced_by_the_bandwidth_ratio() {
        // An ideal low-pass of bandwidth B passes sqrt(2 B / fs) of white noise's standard
        // deviation; a second-order Butterworth's noise bandwidth is π/(2√2) of its cut-off.
        let fs = 400.0;
        let mut f = GyroFilter::new(40.0, fs).unwrap();
        let mut rng = crate::rng::Rng::new(3);
        let n = 200_000;
        let mut sum2 = 0.0;
        for _ in 0..n {
            let y = f.apply(&Vector3::new(rng.normal(), 0.0, 0.0));
            sum2 += y.x * y.x;
        }
        let sigma = (sum2 / n as f64).sqrt();
        let b = 40.0 * core::f64::consts::PI / (2.0 * core::f64::consts::SQRT_2);
        let expect = (2.0 * b / fs).sqrt();
        assert!((sigma / expect - 1.0).abs() < 0.05, "{sigma} vs {expect}");
    }

    #[test]
    fn cut_offs_outside_the_band_filter_nothing() {
        assert!(GyroFilter::new(0.0, 400.0).is_none());
        assert!(GyroFilter::new(200.0, 400.0).is_none());
        assert!(GyroFilter::new(f64::NAN, 400.0).is_none());
        assert!(GyroFilter::new(40.0, f64::INFINITY).is_none());
    }
}
