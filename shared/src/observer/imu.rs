//! The accelerometer's part of the force estimate.

use nalgebra::Vector3;

use super::{ObserverConfig, ObserverReject};

/// The fast part of the force estimate, from the low level's accelerometer.
///
/// The accelerometer measures the specific force of the real vehicle, `f = (F + F_ext)/m_true`
/// (body, m/s²), without the motion capture's latency; the commanded specific force is
/// `F_cmd/m`. Their difference, rotated to the world frame, is the unmodelled acceleration
/// itself: `d = R(f − F_cmd/m)`. It is low-passed here (time constant
/// [`ObserverConfig::imu_time_constant_s`], which also smooths the rotors' lag behind each
/// new command), in the body frame. An accelerometer bias would pass into it unchecked, so the
/// flight loop lets the [`ForceObserver`] estimate what remains from the mocap positions, with
/// the measured acceleration as its input.
#[derive(Debug, Clone)]
pub struct ImuForce {
    tau_s: f64,
    last_t: Option<f64>,
    value: Vector3<f64>,
}

impl ImuForce {
    pub fn new(cfg: &ObserverConfig) -> Self {
        let mut f = Self {
            tau_s: 0.05,
            last_t: None,
            value: Vector3::zeros(),
        };
        f.set_config(cfg);
        f
    }

    /// Takes the low-pass time constant of `cfg` (0.05 s when it is not positive and finite),
    /// keeping the filter state.
    pub fn set_config(&mut self, cfg: &ObserverConfig) {
        self.tau_s = if cfg.imu_time_constant_s > 0.0 && cfg.imu_time_constant_s.is_finite() {
            cfg.imu_time_constant_s
        } else {
            0.05
        };
    }

    /// Forgets the filter state.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.value = Vector3::zeros();
    }

    /// The filtered `f − F_cmd/m`, body frame, m/s².
    pub fn value(&self) -> Vector3<f64> {
        self.value
    }

    /// Time of the last sample taken, s.
    pub fn last_time(&self) -> Option<f64> {
        self.last_t
    }

    /// An accelerometer sample `measured` (body specific force, m/s²) at `t_s` with the
    /// commanded specific force `commanded` in force then.
    pub fn update(
        &mut self,
        t_s: f64,
        measured: &Vector3<f64>,
        commanded: &Vector3<f64>,
    ) -> Result<(), ObserverReject> {
        let x = measured - commanded;
        if !t_s.is_finite() || !x.iter().all(|c| c.is_finite()) {
            return Err(ObserverReject::NonFinite);
        }
        match self.last_t {
            None => self.value = x,
            Some(t0) if t_s <= t0 => return Err(ObserverReject::OutOfOrder),
            Some(t0) => {
                let a = 1.0 - libm::exp(-(t_s - t0) / self.tau_s);
                self.value += (x - self.value) * a;
            }
        }
        self.last_t = Some(t_s);
        Ok(())
    }
}
