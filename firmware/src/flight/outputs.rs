//! Outputs: setpoints to the low-level controller, the period log record and the
//! ground-station telemetry.

use fahex_core::estimator::Estimate;
use fahex_core::failsafe::{Cause, Mode};
use nalgebra::{UnitQuaternion, Vector3, Vector6};

use super::streams::{self, Stream};
use super::{
    quat_array, AttitudeSetpoint, FlightLoop, GcsMsg, LowLevelMsg, Outputs, Sensors, SentRate,
    Severity, ShellStatus, COUNTERS_S, SECURITY_REPORT_S,
};
use crate::control::{Controller, Setpoint, SolveInfo};
use crate::flightlog::{EventKind, EventRecord, PeriodRecord, Record, SolveRecord};

impl<C: Controller> FlightLoop<C> {
    pub(super) fn send_setpoint(&mut self, now_s: f64, sp: Setpoint, out: &mut Outputs) {
        if sp.saturated {
            self.counters.saturations = self.counters.saturations.saturating_add(1);
        }
        self.counters.setpoints_sent = self.counters.setpoints_sent.saturating_add(1);
        self.rate_cmd = Some(sp.rate);
        self.predictor
            .on_command(now_s, sp.force / self.p.shape.mass);
        match self.p.px4 {
            None => {
                self.sent_rate = Some(SentRate {
                    setpoint: sp,
                    feedforward: self.rate_observer.feedforward_accel(),
                    sent_s: now_s,
                });
                out.ll(LowLevelMsg::Setpoint(sp))
            }
            Some(px4) => self.send_attitude(now_s, sp, &px4.attitude_gain_per_s, out),
        }
    }

    /// PX4 protocol: the setpoint as an attitude target for PX4's attitude loop. The target
    /// leads the estimated attitude by `ω_cmd,i / k_i` about body x and y, so that PX4's
    /// proportional loop (gain `k_i`) asks its rate loop for the commanded roll and pitch
    /// rates; yaw goes as PX4's yaw-rate feed-forward (world z). Without an attitude (neither
    /// the estimate nor PX4's), nothing is sent.
    fn send_attitude(&mut self, now_s: f64, sp: Setpoint, gain: &[f64; 3], out: &mut Outputs) {
        let attitude = match (&self.last_estimate, &self.ll_attitude) {
            (Some(e), _) => UnitQuaternion::from_matrix(&e.pose.rot),
            (None, Some((_, q))) => *q,
            (None, None) => {
                self.counters.blocked_non_finite =
                    self.counters.blocked_non_finite.saturating_add(1);
                return;
            }
        };
        let lead = Vector3::new(sp.rate.x / gain[0], sp.rate.y / gain[1], 0.0);
        let q = attitude * UnitQuaternion::from_scaled_axis(lead);
        let yaw_rate = (attitude * sp.rate).z;
        let a = AttitudeSetpoint {
            setpoint: sp,
            q: [q.w, q.i, q.j, q.k],
            yaw_rate,
        };
        if !(a.q.iter().all(|x| x.is_finite()) && yaw_rate.is_finite()) {
            self.counters.blocked_non_finite = self.counters.blocked_non_finite.saturating_add(1);
            return;
        }
        if let Some(o) = self.offboard.as_mut() {
            o.on_setpoint(now_s);
        }
        out.ll(LowLevelMsg::Attitude(a));
    }

    /// PX4 protocol, disarmed: the proof-of-life stream PX4 needs before OFFBOARD, a zero
    /// thrust at the present attitude every control period.
    pub(super) fn proof_of_life(&mut self, now_s: f64, out: &mut Outputs) {
        if let Some(px4) = self.p.px4 {
            let idle = Setpoint {
                rate: Vector3::zeros(),
                force: Vector3::zeros(),
                saturated: false,
            };
            self.send_attitude(now_s, idle, &px4.attitude_gain_per_s, out);
        }
    }

    pub(super) fn period_record(
        &self,
        now_s: f64,
        mode: Mode,
        e: &Estimate,
        accel: &Vector6<f64>,
        sp: &Setpoint,
        solve: Option<SolveRecord>,
    ) -> PeriodRecord {
        let r = self.reference.pose_at(now_s);
        PeriodRecord {
            t_s: now_s,
            mode,
            position_m: [e.pose.pos.x, e.pose.pos.y, e.pose.pos.z],
            attitude: quat_array(&e.pose.rot),
            twist: [
                e.twist[0], e.twist[1], e.twist[2], e.twist[3], e.twist[4], e.twist[5],
            ],
            mocap_age_s: e.mocap_age_s,
            ref_position_m: [r.pos.x, r.pos.y, r.pos.z],
            ref_attitude: quat_array(&r.rot),
            accel: [accel[0], accel[1], accel[2], accel[3], accel[4], accel[5]],
            rate_cmd: [sp.rate.x, sp.rate.y, sp.rate.z],
            force_cmd_n: [sp.force.x, sp.force.y, sp.force.z],
            saturated: sp.saturated,
            solve,
            disturbance_m_s2: self.disturbance().into(),
            angular_disturbance_rad_s2: self.rate_observer.accel().into(),
            rotor_efficiency: self.rotor_eff.efficiency(),
        }
    }

    pub(super) fn publish_solve(&self, now_s: f64, info: &SolveInfo, dt: f64, out: &mut Outputs) {
        out.gcs(GcsMsg::Named {
            t_s: now_s,
            name: "solve_ms",
            value: crate::mav::codec::wire_f32(dt * 1e3),
        });
        out.gcs(GcsMsg::Named {
            t_s: now_s,
            name: "cost",
            value: crate::mav::codec::wire_f32(info.cost),
        });
        out.gcs(GcsMsg::Named {
            t_s: now_s,
            name: "iters",
            value: info.iterations as f32,
        });
        out.gcs(GcsMsg::Named {
            t_s: now_s,
            name: "status",
            value: f32::from(info.outcome.code()),
        });
    }

    /// The sensor bits of SYS_STATUS: mocap (vision position), the low-level link (its gyro,
    /// rate loop and motors; the motors unhealthy once the rotor monitor named one), the
    /// estimator (AHRS), the NMPC (position, altitude, attitude control, enabled while armed)
    /// and the pre-arm check.
    pub(super) fn sensors(&self, now_s: f64, mode: Mode, estimate: Option<&Estimate>) -> Sensors {
        const VISION: u32 = 128;
        const GYRO: u32 = 1;
        const RATE_CONTROL: u32 = 1024;
        const MOTORS: u32 = 32768;
        const AHRS: u32 = 2_097_152;
        const ATTITUDE: u32 = 2048;
        const ALTITUDE: u32 = 8192;
        const POSITION: u32 = 16384;
        const PREARM: u32 = 268_435_456;
        let low_level = GYRO | RATE_CONTROL | MOTORS;
        let control = ATTITUDE | ALTITUDE | POSITION;
        let present = VISION | low_level | AHRS | control | PREARM;
        let mocap_ok = self
            .estimator
            .mocap_age(now_s)
            .is_some_and(|a| a <= self.p.mocap_timeout_s);
        let ll_ok = self
            .ll_last_s
            .is_some_and(|t| now_s - t <= self.p.low_level_timeout_s);
        let est_ok = estimate.is_some();
        let mut health = 0;
        if mocap_ok {
            health |= VISION;
        }
        if ll_ok {
            health |= low_level;
        }
        if est_ok {
            health |= AHRS;
        }
        if mode != Mode::Fallback(Cause::SolverFailure) && self.last_solver_ok {
            health |= control;
        }
        if mocap_ok && ll_ok && est_ok {
            health |= PREARM;
        }
        if self
            .rotor_monitor
            .health()
            .iter()
            .any(|h| *h != fahex_core::failure::RotorHealth::Healthy)
        {
            health &= !MOTORS;
        }
        let mut enabled = present;
        if mode == Mode::Disarmed {
            enabled &= !(control | MOTORS);
        }
        Sensors {
            present,
            enabled,
            health,
        }
    }

    /// Sends stream `s` (the pose messages only with an estimate).
    pub(super) fn publish(
        &self,
        now_s: f64,
        s: Stream,
        mode: Mode,
        estimate: Option<&Estimate>,
        shell: &ShellStatus,
        out: &mut Outputs,
    ) {
        match s {
            Stream::SysStatus => out.gcs(GcsMsg::SysStatus {
                sensors: self.sensors(now_s, mode, estimate),
                errors: shell.gcs.malformed(),
            }),
            Stream::ExtendedSysState => out.gcs(GcsMsg::ExtendedState {
                landed: self.guidance.landed(mode),
            }),
            Stream::HomePosition => out.gcs(GcsMsg::Home { t_s: now_s }),
            Stream::GpsGlobalOrigin => out.gcs(GcsMsg::Origin { t_s: now_s }),
            Stream::AutopilotVersion => out.gcs(GcsMsg::AutopilotVersion),
            Stream::ProtocolVersion => out.gcs(GcsMsg::ProtocolVersion),
            pose => {
                let Some(e) = estimate else { return };
                let q = quat_array(&e.pose.rot);
                let p = [e.pose.pos.x, e.pose.pos.y, e.pose.pos.z];
                let vb = e.twist.fixed_rows::<3>(0).into_owned();
                let w = e.twist.fixed_rows::<3>(3).into_owned();
                let v = e.pose.rot * vb;
                let omega = [w.x, w.y, w.z];
                out.gcs(match pose {
                    Stream::Attitude => GcsMsg::AttitudeEuler {
                        t_s: now_s,
                        q,
                        omega,
                    },
                    Stream::AttitudeQuaternion => GcsMsg::Attitude {
                        t_s: now_s,
                        q,
                        omega,
                    },
                    Stream::LocalPositionNed => GcsMsg::Position {
                        t_s: now_s,
                        p,
                        v: [v.x, v.y, v.z],
                    },
                    Stream::GlobalPositionInt => GcsMsg::GlobalPosition {
                        t_s: now_s,
                        p,
                        v: [v.x, v.y, v.z],
                        yaw: e.pose.rot[(1, 0)].atan2(e.pose.rot[(0, 0)]),
                    },
                    _ => GcsMsg::Odometry {
                        t_s: now_s,
                        p,
                        q,
                        v_body: [vb.x, vb.y, vb.z],
                        omega,
                    },
                });
            }
        }
    }

    pub(super) fn periodic(
        &mut self,
        now_s: f64,
        mode: Mode,
        estimate: Option<&Estimate>,
        shell: &ShellStatus,
        out: &mut Outputs,
    ) {
        if now_s >= self.next_heartbeat_s {
            self.next_heartbeat_s = now_s + self.p.heartbeat_s;
            out.ll(LowLevelMsg::Heartbeat {
                active: mode != Mode::Disarmed,
            });
            out.gcs(GcsMsg::Heartbeat {
                mode,
                custom_mode: self.guidance.custom_mode(mode),
            });
        }
        if now_s >= self.next_telemetry_s {
            self.next_telemetry_s = now_s + self.p.telemetry_s;
            if mode != Mode::Disarmed {
                self.publish_observer(now_s, out);
            }
        }
        let mut due = [None; streams::ALL.len()];
        for (slot, s) in due.iter_mut().zip(self.streams.due(now_s)) {
            *slot = Some(s);
        }
        for s in due.into_iter().flatten() {
            self.publish(now_s, s, mode, estimate, shell, out);
        }
        let security = shell
            .mocap
            .security_rejects()
            .saturating_add(shell.gcs.security_rejects())
            .saturating_add(shell.autopilot.security_rejects());
        if security > self.reported_security && now_s >= self.next_security_report_s {
            self.next_security_report_s = now_s + SECURITY_REPORT_S;
            self.reported_security = security;
            let mut text: heapless::String<50> = heapless::String::new();
            let _ = core::fmt::write(
                &mut text,
                format_args!("security: {security} frames rejected"),
            );
            out.gcs(GcsMsg::Status {
                severity: Severity::Warning,
                text,
            });
            out.log(Record::Event(EventRecord {
                t_s: now_s,
                kind: EventKind::SecurityRejects { total: security },
            }));
        }
        if now_s >= self.next_counters_s {
            self.next_counters_s = now_s + COUNTERS_S;
            let f = self.failsafe.counters();
            let c = self.counters;
            let rej = self.estimator.rejected().total();
            for (name, value) in [
                ("overruns", f.deadline_overruns),
                ("fallbacks", f.fallbacks),
                ("rej_input", rej),
                ("rej_mocap", shell.mocap.security_rejects()),
                ("rej_gcs", shell.gcs.security_rejects()),
                (
                    "bad_frames",
                    shell
                        .autopilot
                        .malformed()
                        .saturating_add(shell.mocap.malformed())
                        .saturating_add(shell.gcs.malformed()),
                ),
                ("solve_fail", c.solver_failures),
            ] {
                out.gcs(GcsMsg::Named {
                    t_s: now_s,
                    name,
                    value: value as f32,
                });
            }
            if mode != Mode::Disarmed {
                const NAMES: [&str; 6] = ["eff_1", "eff_2", "eff_3", "eff_4", "eff_5", "eff_6"];
                for (name, eta) in NAMES.into_iter().zip(self.rotor_eff.efficiency()) {
                    out.gcs(GcsMsg::Named {
                        t_s: now_s,
                        name,
                        value: crate::mav::codec::wire_f32(eta),
                    });
                }
            }
            out.log(Record::Counters(self.counters_record(now_s, shell)));
        }
    }
}
