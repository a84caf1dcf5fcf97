//! The rotors' thrust efficiencies.

use nalgebra::{Matrix6, Vector6};

use super::ObserverReject;
use crate::alloc::Allocator;

/// Per-rotor thrust efficiency: the fraction of its commanded thrust each rotor would have to
/// give for the estimated unmodelled wrench to come from the rotors alone.
///
/// With the commanded body wrench `w` (the force sent to the low level and the torque its rate
/// loop asks for) the rotors are commanded `f = B⁻¹w`; rotors at efficiencies `η` produce
/// `B diag(f) η`, so the unmodelled wrench `Δw` (body, `[m Rᵀ d; 𝓘 d_α]`) gives
/// `η_i = 1 + (B⁻¹Δw)_i / f_i`, low-passed over `time_constant_s`. A weak rotor shows as its
/// own efficiency; a mass error shows on all six alike, and wind or a centre-of-mass offset are
/// read as the efficiencies that would explain them, so the figure is a diagnosis, not a
/// measurement. Rotors commanded below `min_thrust_n` keep their last value. Each estimate is
/// kept within `[0, 2]`.
#[derive(Debug, Clone)]
pub struct RotorEfficiency {
    b_inv: Matrix6<f64>,
    tau_s: f64,
    min_thrust_n: f64,
    last_t: Option<f64>,
    eta: [f64; 6],
}

impl RotorEfficiency {
    /// For the vehicle of `alloc`, low-passed over `time_constant_s` (s, positive; 0.5 when
    /// not), ignoring rotors commanded below `min_thrust_n` (N).
    pub fn new(alloc: &Allocator, time_constant_s: f64, min_thrust_n: f64) -> Self {
        Self {
            b_inv: *alloc.inverse(),
            tau_s: if time_constant_s.is_finite() && time_constant_s > 0.0 {
                time_constant_s
            } else {
                0.5
            },
            min_thrust_n: min_thrust_n.max(0.0),
            last_t: None,
            eta: [1.0; 6],
        }
    }

    /// Back to all rotors healthy.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.eta = [1.0; 6];
    }

    /// The estimated efficiencies (1 healthy, 0 no thrust), rotors 1 to 6.
    pub fn efficiency(&self) -> [f64; 6] {
        self.eta
    }

    /// One estimate at `t_s` from the commanded wrench `commanded` and the unmodelled wrench
    /// `residual` (both body frame `[f; τ]`, N and N·m).
    pub fn update(
        &mut self,
        t_s: f64,
        commanded: &Vector6<f64>,
        residual: &Vector6<f64>,
    ) -> Result<(), ObserverReject> {
        let finite = |v: &Vector6<f64>| v.iter().all(|x| x.is_finite());
        if !t_s.is_finite() || !finite(commanded) || !finite(residual) {
            return Err(ObserverReject::NonFinite);
        }
        let a = match self.last_t {
            Some(t0) if t_s <= t0 => return Err(ObserverReject::OutOfOrder),
            Some(t0) => 1.0 - libm::exp(-(t_s - t0) / self.tau_s),
            None => 1.0,
        };
        self.last_t = Some(t_s);
        let f = self.b_inv * commanded;
        let df = self.b_inv * residual;
        for i in 0..6 {
            if f[i] >= self.min_thrust_n && f[i] > 0.0 {
                let raw = (1.0 + df[i] / f[i]).clamp(0.0, 2.0);
                self.eta[i] += (raw - self.eta[i]) * a;
            }
        }
        Ok(())
    }
}
