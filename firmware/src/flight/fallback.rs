//! The fallback controller, flown every step while the failsafe is in the fallback.

use fahex_core::estimator::Estimate;
use fahex_core::failsafe::{Cause, Mode, Request};
use fahex_core::lie::Se3;
use nalgebra::{Vector3, Vector6};

use super::{FlightLoop, Outputs, Severity};
use crate::control::{
    gravity_compensation, shape_setpoint, ControlState, Controller, Motion, SolveInfo,
};
use crate::flightlog::{EventKind, EventRecord, Record, SolveRecord};

impl<C: Controller> FlightLoop<C> {
    /// The fallback flies every step. With a usable estimate it regulates to the reference
    /// (after a mocap loss too, from the first fresh pose on, while the failsafe waits to
    /// return to the NMPC). Right after a mocap loss it regulates on the dead-reckoned pose
    /// for `mocap_hold_s`; after that, without a pose, it levels the attitude measured by the
    /// low-level controller and descends at `descent_accel` below hover until the failsafe
    /// disarms.
    pub(super) fn run_fallback(
        &mut self,
        now_s: f64,
        mode: Mode,
        cause: Cause,
        estimate: Option<&Estimate>,
        nominal: Option<(SolveInfo, f64)>,
        out: &mut Outputs,
    ) {
        let reference = self.reference.pose_at(now_s);
        let known = match estimate {
            Some(e) => Some((e.pose, e.twist)),
            None if cause == Cause::MocapLost => self.dead_reckoned(now_s),
            None => None,
        };
        let (state, blind) = match known {
            Some((pose, twist)) => (
                ControlState {
                    pose,
                    twist,
                    reference,
                    motion: Motion::Still,
                    disturbance: self.disturbance(),
                },
                false,
            ),
            None => {
                // Attitude from the low-level (fresh) or the last estimate; position error and
                // linear velocity unknown, taken as zero.
                let rot = match (self.ll_attitude, self.last_known_rot()) {
                    (Some((t, q)), _) if now_s - t < 0.2 => q.to_rotation_matrix().into_inner(),
                    (_, Some(r)) => r,
                    _ => reference.rot,
                };
                let omega = match self.ll_rates {
                    Some((t, w)) if now_s - t < 0.2 => w,
                    _ => Vector3::zeros(),
                };
                let pose = Se3::new(rot, reference.pos);
                (
                    ControlState {
                        pose,
                        twist: Vector6::new(0.0, 0.0, 0.0, omega.x, omega.y, omega.z),
                        reference: Se3::new(reference.rot, reference.pos),
                        motion: Motion::Still,
                        disturbance: self.disturbance(),
                    },
                    true,
                )
            }
        };
        let r = self.fallback.compute(&state, &mut || false);
        let shaped = r.ok().and_then(|o| {
            let mut accel = o.accel;
            if blind {
                // Hover minus the descent acceleration, along world z.
                let d = gravity_compensation(&state.pose, self.p.descent_accel);
                accel -= d;
            }
            shape_setpoint(
                &self.compensated(&accel, self.p.step_s),
                &state.twist,
                self.p.step_s,
                &self.p.shape,
            )
            .map(|sp| (o, accel, sp))
        });
        match shaped {
            Some((_, accel, sp)) => {
                self.fallback.set_saturated(sp.saturated);
                self.send_setpoint(now_s, sp, out);
                let solve = nominal.map(|(info, dt)| SolveRecord {
                    outcome: info.outcome.code(),
                    iterations: info.iterations,
                    cost: info.cost,
                    solve_time_s: dt,
                });
                let e = match estimate {
                    Some(e) => *e,
                    None => Estimate {
                        pose: state.pose,
                        twist: state.twist,
                        mocap_age_s: self.estimator.mocap_age(now_s).unwrap_or(f64::INFINITY),
                        rates_fresh: false,
                        twist_valid: false,
                    },
                };
                out.log(Record::Period(
                    self.period_record(now_s, mode, &e, &accel, &sp, solve),
                ));
            }
            None => {
                self.counters.blocked_non_finite += 1;
                self.failsafe.request(Request::Disarm);
                out.status(Severity::Critical, "fallback unavailable: disarming");
                out.log(Record::Event(EventRecord {
                    t_s: now_s,
                    kind: EventKind::FallbackUnavailable,
                }));
            }
        }
    }

    pub(super) fn last_known_rot(&self) -> Option<nalgebra::Matrix3<f64>> {
        self.last_estimate.map(|e| e.pose.rot)
    }
}
