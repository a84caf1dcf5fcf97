//! The estimate the controllers fly on: the newest mocap pose carried over its latency to
//! now, or dead-reckoned for a while after a mocap loss.

use fahex_core::estimator::{Estimate, EstimateError};
use fahex_core::lie::Se3;
use nalgebra::Vector6;

use super::{finite6, FlightLoop};
use crate::control::Controller;

impl<C: Controller> FlightLoop<C> {
    /// The estimate at `now_s`: the newest mocap sample (with the estimator's differenced,
    /// filtered twist, its velocity replaced by the force observer's while airborne) carried from its capture time to now, by replaying the gyro rates and
    /// commanded forces when enabled ([`crate::predict`]), else by the constant-twist model.
    pub(super) fn predicted_estimate(&self, now_s: f64) -> Result<Estimate, EstimateError> {
        // Freshness first (the estimator owns the timeout).
        let e_now = self.estimator.estimate(now_s)?;
        let age = e_now.mocap_age_s;
        let mut at_rx = self.estimator.estimate(now_s - age)?;
        if let Some((t, w)) = self.ll_rates {
            if now_s - t <= self.p.rates_timeout_s {
                at_rx.twist.fixed_rows_mut::<3>(3).copy_from(&w);
            }
        }
        if let Some(v) = self.observed_velocity(&at_rx.pose.rot) {
            at_rx.twist.fixed_rows_mut::<3>(0).copy_from(&v);
        }
        let t_c = now_s - age - self.p.latency_s;
        let replay = if self.p.replay {
            self.predictor
                .predict(&at_rx.pose, &at_rx.twist, t_c, now_s, &self.disturbance())
        } else {
            None
        };
        let (pose, twist) = replay.unwrap_or_else(|| {
            (
                at_rx
                    .pose
                    .compose(&Se3::exp(&(e_now.twist * (now_s - t_c).max(0.0)))),
                e_now.twist,
            )
        });
        Ok(Estimate {
            pose,
            twist,
            mocap_age_s: age,
            rates_fresh: e_now.rates_fresh,
            twist_valid: e_now.twist_valid,
        })
    }

    /// The last mocap pose carried to `now_s` by replaying the gyro rates and commanded forces
    /// since its capture ([`crate::predict`]), while the pose is at most `mocap_hold_s` past
    /// the mocap timeout. `None` outside that window, without replay, or when the replay span
    /// exceeds the predictor's.
    pub(super) fn dead_reckoned(&self, now_s: f64) -> Option<(Se3, Vector6<f64>)> {
        if !self.p.replay || self.p.mocap_hold_s <= 0.0 {
            return None;
        }
        let age = self.estimator.mocap_age(now_s)?;
        if age.is_nan() || age > self.p.mocap_timeout_s + self.p.mocap_hold_s {
            return None;
        }
        let mut at_rx = self.estimator.estimate(now_s - age).ok()?;
        if let Some((t, w)) = self.ll_rates {
            if now_s - t <= self.p.rates_timeout_s {
                at_rx.twist.fixed_rows_mut::<3>(3).copy_from(&w);
            }
        }
        let t_c = now_s - age - self.p.latency_s;
        self.predictor
            .predict(&at_rx.pose, &at_rx.twist, t_c, now_s, &self.disturbance())
            .filter(|(g, v)| g.is_finite() && finite6(v))
    }
}
