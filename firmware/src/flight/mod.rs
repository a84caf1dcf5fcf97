//! The flight loop: estimator → reference → controller → failsafe → command, as a plain type
//! with no I/O. [`FlightLoop::step`] is called at the estimator rate (100 Hz) with the inputs
//! that arrived since the previous call; the nominal controller runs on a fixed schedule every
//! control period (20 Hz), the fallback every step. Outputs are typed messages for the
//! low-level controller and the ground stations (world/body frames; the MAVLink codec converts
//! to NED/FRD) and log records. The step does not allocate.
//!
//! Time is seconds of a monotonic clock given by the caller (virtual in tests). The only other
//! thing the loop reads is a [`Clock`] to time the solve and stop it at its deadline.

use fahex_core::estimator::{Estimate, Estimator, Rejected};
use fahex_core::failsafe::{Cause, Event, Failsafe, Health, Mode, Request};
use fahex_core::failure::{MonitorConfig, RotorMonitor};
use fahex_core::lie::Se3;
use fahex_core::observer::{ForceObserver, ImuForce, RateObserver, RotorEfficiency};
use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector6};

use crate::config::{ConfigError, FirmwareConfig};
use crate::control::{
    gravity_compensation, shape_setpoint, AnalyticController, ControlOutput, ControlState,
    Controller, Motion, Setpoint, ShapeLimits, SolveInfo,
};
use crate::flightlog::{
    CountersRecord, EventKind, EventRecord, ModeCode, PeriodRecord, Record, SolveRecord,
    TrajectoryStop,
};
use crate::predict::Predictor;
use crate::reference::{
    ReferenceEvent, ReferenceManager, ReferenceReject, ReferenceRequest, TrajectoryState,
};

mod guidance;
mod mocap_clock;
mod msg;
mod observers;
pub mod streams;

pub use guidance::{Guidance, Phase, Progress};
pub use mocap_clock::MocapClock;
pub use msg::*;
use streams::{Stream, Streams};

/// Counters of the loop itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopCounters {
    pub control_periods: u32,
    pub solver_failures: u32,
    pub deadline_stops: u32,
    pub iteration_cap_stops: u32,
    pub saturations: u32,
    /// Commands that were not sent because they were not finite.
    pub blocked_non_finite: u32,
    pub invalid_inputs: u32,
    pub references_rejected: u32,
    pub setpoints_sent: u32,
    pub outputs_dropped: u32,
}

/// Fixed parameters of the loop, from the configuration.
#[derive(Debug, Clone, Copy)]
struct Params {
    period_s: f64,
    step_s: f64,
    deadline_s: f64,
    shape: ShapeLimits,
    heartbeat_s: f64,
    telemetry_s: f64,
    arm_confirm_s: f64,
    descent_accel: f64,
    latency_s: f64,
    rates_timeout_s: f64,
    replay: bool,
    rate_hold_s: f64,
    mocap_timeout_s: f64,
    low_level_timeout_s: f64,
    mocap_hold_s: f64,
    gravity: f64,
    /// The low-level rate loop's time constant, s.
    rate_tau_s: f64,
    /// The model's inertia, kg·m² (body frame).
    inertia: nalgebra::Matrix3<f64>,
}

const ARM_RESEND_S: f64 = 0.2;
/// Time constant of the rotor-efficiency estimate, s.
const ROTOR_EFFICIENCY_TAU_S: f64 = 0.5;

const COUNTERS_S: f64 = 1.0;
const SECURITY_REPORT_S: f64 = 5.0;

/// The flight loop.
pub struct FlightLoop<C: Controller> {
    p: Params,
    estimator: Estimator,
    mocap_clock: MocapClock,
    predictor: Predictor,
    /// The force observer, fed at the mocap samples' capture times.
    observer: ForceObserver,
    /// Capture time of the last sample the observer took, s.
    observer_last_tc: Option<f64>,
    /// Whether the observer's fault has been reported since arming.
    observer_fault_reported: bool,
    /// The unabsorbed angular acceleration, from the gyro rates and the rate commands.
    rate_observer: RateObserver,
    /// The body rate last commanded (in force until the next setpoint), rad/s.
    rate_cmd: Option<Vector3<f64>>,
    /// The accelerometer's part of the force estimate.
    imu_force: ImuForce,
    /// Whether that part is in use (fresh accelerometer, airborne).
    imu_mode: bool,
    /// The rotors' thrust efficiencies that would explain the unmodelled wrench.
    rotor_eff: RotorEfficiency,
    /// Names a rotor that lost thrust (from the same residual as `rotor_eff`).
    rotor_monitor: RotorMonitor,
    use_imu: bool,
    failsafe: Failsafe,
    controller: C,
    fallback: AnalyticController,
    reference: ReferenceManager,
    next_control_s: Option<f64>,
    last_solver_ok: bool,
    ll_last_s: Option<f64>,
    ll_armed: Option<bool>,
    ll_confirmed: bool,
    ll_attitude: Option<(f64, UnitQuaternion<f64>)>,
    ll_rates: Option<(f64, Vector3<f64>)>,
    arm_cmd_s: f64,
    disarm_cmd_s: f64,
    armed_at_s: Option<f64>,
    pending_ack: Option<(Peer, bool)>,
    next_heartbeat_s: f64,
    next_telemetry_s: f64,
    next_counters_s: f64,
    next_security_report_s: f64,
    reported_security: u32,
    last_estimate: Option<Estimate>,
    counters: LoopCounters,
    /// The flight phase ground stations see and command.
    guidance: Guidance,
    /// The ground-station telemetry streams.
    streams: Streams,
}

fn quat_array(r: &nalgebra::Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_matrix(r);
    [q.w, q.i, q.j, q.k]
}

fn finite6(v: &Vector6<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl<C: Controller> FlightLoop<C> {
    /// Builds the loop around the nominal `controller`.
    pub fn new(cfg: &FirmwareConfig, controller: C) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let planned = crate::reference::plan(cfg)?;
        let step_s = 1.0 / cfg.estimator.rate_hz;
        let fallback = AnalyticController::from_config(cfg, step_s)?;
        let p = Params {
            period_s: cfg.controller.period_s,
            step_s,
            deadline_s: cfg.controller.period_s * cfg.controller.deadline_fraction,
            shape: ShapeLimits {
                mass: cfg.vehicle.mass_kg,
                f_max: cfg.vehicle.f_max_n,
                max_rate: cfg.limits.max_rate_rad_s,
            },
            heartbeat_s: 1.0 / cfg.mavlink.heartbeat_hz,
            telemetry_s: 1.0 / cfg.mavlink.telemetry_hz,
            arm_confirm_s: cfg.failsafe.arm_confirm_timeout_s,
            descent_accel: cfg.fallback.descent_accel_mps2,
            latency_s: cfg.estimator.mocap_latency_s,
            rates_timeout_s: cfg.estimator.rates_timeout_s,
            replay: cfg.estimator.replay_prediction,
            rate_hold_s: cfg.controller.rate_hold_s(),
            mocap_timeout_s: cfg.failsafe.mocap_timeout_s,
            low_level_timeout_s: cfg.failsafe.low_level_timeout_s,
            mocap_hold_s: cfg.fallback.mocap_hold_s,
            gravity: cfg.vehicle.gravity_m_s2,
            rate_tau_s: cfg.controller.rate_time_constant_s,
            inertia: cfg.vehicle.inertia_kg_m2.matrix(),
        };
        let alloc = fahex_core::alloc::Allocator::new(&cfg.structure()?)
            .map_err(|e| ConfigError::new("structure", e.to_string()))?;
        let mut est_cfg = cfg.estimator_config();
        // The loop predicts over the latency itself (see `predicted_estimate`).
        est_cfg.mocap_latency_s = 0.0;
        Ok(Self {
            p,
            estimator: Estimator::new(est_cfg),
            mocap_clock: MocapClock::default(),
            predictor: Predictor::new(cfg.vehicle.gravity_m_s2),
            observer: ForceObserver::new(cfg.observer),
            observer_last_tc: None,
            observer_fault_reported: false,
            rate_observer: RateObserver::new(
                cfg.observer,
                cfg.controller.rate_time_constant_s,
                cfg.controller.rate_integral_gain_s2,
                cfg.controller.rate_integral_limit_rad,
            ),
            rate_cmd: None,
            imu_force: ImuForce::new(&cfg.observer),
            imu_mode: false,
            rotor_eff: RotorEfficiency::new(
                &alloc,
                ROTOR_EFFICIENCY_TAU_S,
                0.05 * cfg.vehicle.f_max_n,
            ),
            rotor_monitor: RotorMonitor::new(
                &alloc,
                MonitorConfig {
                    min_thrust_n: 0.05 * cfg.vehicle.f_max_n,
                    ..MonitorConfig::default()
                },
            ),
            use_imu: cfg.observer.imu_enabled && cfg.observer.enabled,
            failsafe: Failsafe::new(cfg.failsafe_config()),
            controller,
            fallback,
            reference: ReferenceManager::with_trajectory(cfg, planned),
            next_control_s: None,
            last_solver_ok: true,
            ll_last_s: None,
            ll_armed: None,
            ll_confirmed: false,
            ll_attitude: None,
            ll_rates: None,
            arm_cmd_s: f64::NEG_INFINITY,
            disarm_cmd_s: f64::NEG_INFINITY,
            armed_at_s: None,
            pending_ack: None,
            next_heartbeat_s: f64::NEG_INFINITY,
            next_telemetry_s: f64::NEG_INFINITY,
            next_counters_s: f64::NEG_INFINITY,
            next_security_report_s: f64::NEG_INFINITY,
            reported_security: 0,
            last_estimate: None,
            counters: LoopCounters::default(),
            guidance: Guidance::new(&cfg.ground_station),
            streams: Streams::new(
                1.0 / cfg.mavlink.telemetry_hz,
                1.0 / cfg.ground_station.status_hz,
            ),
        })
    }

    pub fn mode(&self) -> Mode {
        self.failsafe.mode()
    }

    /// The flight phase (take-off, position, landing).
    pub fn phase(&self) -> Phase {
        self.guidance.phase()
    }

    /// The HEARTBEAT custom mode now.
    pub fn custom_mode(&self) -> CustomMode {
        self.guidance.custom_mode(self.failsafe.mode())
    }

    pub fn counters(&self) -> LoopCounters {
        self.counters
    }

    pub fn failsafe_counters(&self) -> fahex_core::failsafe::FailsafeCounters {
        self.failsafe.counters()
    }

    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }

    pub fn reference(&self) -> Se3 {
        self.reference.pose()
    }

    pub fn controller(&self) -> &C {
        &self.controller
    }

    pub fn controller_mut(&mut self) -> &mut C {
        &mut self.controller
    }

    /// The counters as logged once per second (and by the shell at shutdown), with the link
    /// counters of `shell`.
    pub fn counters_record(&self, now_s: f64, shell: &ShellStatus) -> CountersRecord {
        let f = self.failsafe.counters();
        let c = self.counters;
        CountersRecord {
            t_s: now_s,
            control_periods: c.control_periods,
            solver_failures: c.solver_failures,
            deadline_stops: c.deadline_stops,
            iteration_cap_stops: c.iteration_cap_stops,
            saturations: c.saturations,
            blocked_non_finite: c.blocked_non_finite,
            deadline_overruns: f.deadline_overruns,
            fallbacks: f.fallbacks,
            failsafe_disarms: f.failsafe_disarms,
            refused_arms: f.refused_arms,
            estimator_rejects: self.estimator.rejected().total(),
            autopilot: shell.autopilot,
            mocap: shell.mocap,
            gcs: shell.gcs,
        }
    }

    /// Asks for a disarm at the next [`step`](Self::step), by the same path as a ground
    /// station's disarm command (mode change event and log record, STATUSTEXT, COMMAND_LONG
    /// disarm to the low-level controller) but without a COMMAND_ACK. The shell uses it to
    /// shut down.
    pub fn request_disarm(&mut self) {
        self.failsafe.request(Request::Disarm);
    }

    /// The estimate computed in the last step, if any.
    pub fn last_estimate(&self) -> Option<Estimate> {
        self.last_estimate
    }

    /// Runs one step at `now_s` with the inputs received since the previous step.
    pub fn step(
        &mut self,
        now_s: f64,
        inputs: &[Input],
        shell: &ShellStatus,
        clock: &dyn Clock,
        out: &mut Outputs,
    ) {
        out.clear();
        let mut invalid = !now_s.is_finite();
        let mut arm_requested = false;
        for inp in inputs {
            invalid |= self.ingest(now_s, inp, &mut arm_requested, out);
        }
        if invalid {
            self.counters.invalid_inputs = self.counters.invalid_inputs.saturating_add(1);
        }

        if self.observer.fault() && !self.observer_fault_reported {
            self.observer_fault_reported = true;
            out.status(
                Severity::Critical,
                "force estimate beyond the rotors' limit",
            );
            out.log(Record::Event(EventRecord {
                t_s: now_s,
                kind: EventKind::ObserverFault {
                    disturbance_mps2: self.observer.accel().into(),
                },
            }));
        }

        self.update_imu_mode(now_s);
        self.estimate_rotor_efficiency(now_s, out);

        // Reference schedule, trajectory and stream.
        let since_arm = self.armed_at_s.map(|t| now_s - t);
        let nominal = self.failsafe.mode() == Mode::Nominal;
        if let Some(ev) = self.reference.update(now_s, since_arm, nominal) {
            self.report_reference(now_s, ev, out);
        }

        // Landing: the reference descends.
        if let Some(z) = self.guidance.land_reference_z(now_s) {
            self.set_height(now_s, z, out);
        }

        // Estimate.
        let estimate = match self.predicted_estimate(now_s) {
            Ok(e) if e.pose.is_finite() && finite6(&e.twist) => Some(e),
            Ok(_) => {
                invalid = true;
                None
            }
            Err(_) => None,
        };
        self.last_estimate = estimate;

        // Flight phase: take-off done, touchdown.
        if let (Some(e), true) = (&estimate, self.failsafe.mode() != Mode::Disarmed) {
            let vz = (e.pose.rot * e.twist.fixed_rows::<3>(0)).z;
            let ref_z = self.reference.pose_at(now_s).pos.z;
            match self.guidance.update(now_s, e.pose.pos.z, vz, ref_z) {
                Progress::None => {}
                Progress::TakeoffDone => {
                    out.status_fmt(
                        Severity::Info,
                        format_args!("takeoff done at {:.2} m", e.pose.pos.z),
                    );
                }
                Progress::Touchdown => {
                    self.failsafe.request(Request::Disarm);
                    out.status(Severity::Info, "landed: disarming");
                }
            }
        }

        // Nominal controller on its fixed schedule.
        let next = *self.next_control_s.get_or_insert(now_s);
        let control_due = now_s >= next;
        if control_due {
            let mut n = next + self.p.period_s;
            if n <= now_s {
                // Fell behind by more than a period: re-base the schedule.
                n = now_s + self.p.period_s;
            }
            self.next_control_s = Some(n);
        }
        let flying = self.failsafe.mode() != Mode::Disarmed || arm_requested;
        let mut solved: Option<(ControlOutput, Setpoint, f64)> = None;
        if control_due && flying {
            if let Some(e) = &estimate {
                self.counters.control_periods = self.counters.control_periods.saturating_add(1);
                let state = ControlState {
                    pose: e.pose,
                    twist: e.twist,
                    reference: self.reference.pose_at(now_s),
                    motion: self.reference.motion(now_s),
                    disturbance: self.disturbance(),
                };
                let t0 = clock.now_s();
                let budget = self.p.deadline_s;
                let r = self
                    .controller
                    .compute(&state, &mut || clock.now_s() - t0 > budget);
                let dt = clock.now_s() - t0;
                match r.map(|o| {
                    (
                        o,
                        shape_setpoint(
                            &self.compensated(&o.accel, self.p.rate_hold_s),
                            &e.twist,
                            self.p.rate_hold_s,
                            &self.p.shape,
                        ),
                    )
                }) {
                    Ok((o, Some(sp))) => {
                        match o.info.outcome {
                            crate::control::SolveOutcome::Deadline => {
                                self.counters.deadline_stops += 1
                            }
                            crate::control::SolveOutcome::MaxIterations => {
                                self.counters.iteration_cap_stops += 1
                            }
                            crate::control::SolveOutcome::Converged => {}
                        }
                        self.last_solver_ok = true;
                        solved = Some((o, sp, dt));
                    }
                    Ok((_, None)) => {
                        self.counters.blocked_non_finite += 1;
                        self.counters.solver_failures += 1;
                        self.last_solver_ok = false;
                    }
                    Err(_) => {
                        self.counters.solver_failures += 1;
                        self.last_solver_ok = false;
                    }
                }
            }
        }

        // Failsafe.
        let health = Health {
            now_s,
            mocap_age_s: self.estimator.mocap_age(now_s),
            low_level_age_s: self.ll_last_s.map(|t| now_s - t),
            inputs_valid: !invalid,
            solver_ok: self.last_solver_ok,
            deadline_overrun: shell.overrun,
            tilt_rad: self.tilt(now_s, estimate.as_ref()),
            disturbance_fault: self.observer.fault(),
        };
        let (mode, event) = self.failsafe.update(&health);
        if let Some(ev) = event {
            self.on_event(now_s, &ev, out);
        }
        if let Some((peer, arm)) = self.pending_ack.take() {
            let result = if arm == (mode != Mode::Disarmed) {
                AckResult::Accepted
            } else {
                AckResult::TemporarilyRejected
            };
            out.gcs(GcsMsg::Ack {
                to: peer,
                command: CMD_ARM_DISARM,
                result,
            });
        }
        self.manage_low_level(now_s, mode, out);

        // Command.
        match mode {
            Mode::Nominal => {
                if let Some((o, sp, dt)) = solved {
                    self.send_setpoint(now_s, sp, out);
                    if let Some(e) = &estimate {
                        let solve = SolveRecord {
                            outcome: o.info.outcome.code(),
                            iterations: o.info.iterations,
                            cost: o.info.cost,
                            solve_time_s: dt,
                        };
                        out.log(Record::Period(self.period_record(
                            now_s,
                            mode,
                            e,
                            &o.accel,
                            &sp,
                            Some(solve),
                        )));
                        self.publish_solve(now_s, &o.info, dt, out);
                    }
                }
            }
            Mode::Fallback(cause) => {
                let nominal = solved.map(|(o, _, dt)| (o.info, dt));
                self.run_fallback(now_s, mode, cause, estimate.as_ref(), nominal, out);
            }
            Mode::Disarmed => {}
        }

        self.periodic(now_s, mode, estimate.as_ref(), shell, out);
        self.counters.outputs_dropped = self.counters.outputs_dropped.saturating_add(out.dropped);
    }

    /// The estimate at `now_s`: the newest mocap sample (with the estimator's differenced,
    /// filtered twist, its velocity replaced by the force observer's while airborne) carried from its capture time to now, by replaying the gyro rates and
    /// commanded forces when enabled ([`crate::predict`]), else by the constant-twist model.
    fn predicted_estimate(
        &self,
        now_s: f64,
    ) -> Result<Estimate, fahex_core::estimator::EstimateError> {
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

    /// Handles one input; returns whether it was invalid.
    fn ingest(
        &mut self,
        now_s: f64,
        inp: &Input,
        arm_requested: &mut bool,
        out: &mut Outputs,
    ) -> bool {
        // Non-finite and non-unit samples make the inputs invalid (docs/design.md); out-of-order
        // and absurd ones are dropped and counted, and a stream of them ends in the timeout.
        let bad = |r: Result<(), Rejected>| {
            matches!(r, Err(Rejected::NonFinite | Rejected::NonUnitQuaternion))
        };
        match *inp {
            Input::Mocap {
                t_s,
                capture_s,
                q,
                p,
            } => {
                let t = self.mocap_clock.local_time(t_s, capture_s);
                let r = self.estimator.on_mocap(t, q, p);
                if r.is_ok() {
                    self.observe(t - self.p.latency_s, q, p);
                }
                bad(r)
            }
            Input::LowLevelAttitude { t_s, q, omega } => {
                self.ll_seen(t_s);
                let qq = Quaternion::new(q[0], q[1], q[2], q[3]);
                if q.iter().all(|x| x.is_finite()) && (qq.norm() - 1.0).abs() < 1e-2 {
                    self.ll_attitude = Some((t_s, UnitQuaternion::from_quaternion(qq)));
                }
                let w = Vector3::from(omega);
                if w.iter().all(|x| x.is_finite()) {
                    self.ll_rates = Some((t_s, w));
                    self.predictor.on_rates(t_s, w);
                    // Resting on the floor, the legs hold the attitude: no torque to estimate.
                    // The rule (observer.resting_height_m) is tighter than the force
                    // observer's lift-off height, since a torque tips the vehicle in its first
                    // centimetres off the floor.
                    let resting = self
                        .last_estimate
                        .is_none_or(|e| self.observer.resting(e.pose.pos.z));
                    self.rate_observer
                        .set_frozen(resting || self.failsafe.mode() == Mode::Disarmed);
                    let _ = self.rate_observer.update(t_s, &w, self.rate_cmd.as_ref());
                }
                bad(self.estimator.on_rates(t_s, omega))
            }
            Input::LowLevelImu {
                t_s,
                specific_force,
            } => {
                self.ll_seen(t_s);
                let f = Vector3::from(specific_force);
                // 20 G is beyond any flight: a broken sample, dropped like a non-finite one.
                if !(f.iter().all(|x| x.is_finite()) && f.norm() < 20.0 * self.p.gravity) {
                    return true;
                }
                self.predictor.on_measured(t_s, f);
                if let Some(cmd) = self.predictor.latest_command() {
                    let _ = self.imu_force.update(t_s, &f, &cmd);
                }
                false
            }
            Input::LowLevelHeartbeat { t_s, armed } => {
                self.ll_seen(t_s);
                self.ll_armed = Some(armed);
                false
            }
            Input::LowLevelAlive { t_s } => {
                self.ll_seen(t_s);
                false
            }
            Input::Reference { .. } if self.guidance.landing() => {
                // A landing is left by DO_REPOSITION or DO_SET_MODE, not by a stream of
                // setpoints that were meant for the flight before it.
                self.counters.references_rejected += 1;
                false
            }
            Input::Reference { request, .. } => {
                let before = self.reference.pose();
                let was = self.reference.trajectory_state();
                let result = self.reference.request(now_s, &request);
                if was == TrajectoryState::Running
                    && self.reference.trajectory_state() == TrajectoryState::Stopped
                {
                    self.report_trajectory_stop(now_s, TrajectoryStop::GroundStation, out);
                }
                match result {
                    // A moving stream changes the pose with every message: it is not logged
                    // message by message.
                    Ok(()) if self.reference.pose() != before && !request.moves() => {
                        let p = self.reference.pose().pos;
                        out.log(Record::Event(EventRecord {
                            t_s: now_s,
                            kind: EventKind::ReferenceSet {
                                position_m: [p.x, p.y, p.z],
                            },
                        }));
                    }
                    Ok(()) => {}
                    Err(_) => {
                        self.counters.references_rejected += 1;
                        out.status(Severity::Warning, "reference rejected");
                        out.log(Record::Event(EventRecord {
                            t_s: now_s,
                            kind: EventKind::ReferenceRejected,
                        }));
                    }
                }
                false
            }
            Input::ArmDisarm { from, arm } => {
                self.failsafe
                    .request(if arm { Request::Arm } else { Request::Disarm });
                if arm {
                    *arm_requested = true;
                }
                if let Some((old, old_arm)) = self.pending_ack.replace((from, arm)) {
                    // Superseded in the same step.
                    out.gcs(GcsMsg::Ack {
                        to: old,
                        command: CMD_ARM_DISARM,
                        result: if old_arm == arm {
                            AckResult::Accepted
                        } else {
                            AckResult::TemporarilyRejected
                        },
                    });
                }
                false
            }
            Input::UnsupportedCommand { from, command } => {
                out.gcs(GcsMsg::Ack {
                    to: from,
                    command,
                    result: AckResult::Unsupported,
                });
                false
            }
            Input::Tune { index, tunables } => {
                self.tune(index, &tunables, out);
                false
            }
            Input::Command {
                from,
                command,
                request,
            } => {
                let result = self.command(now_s, &request, out);
                out.gcs(GcsMsg::Ack {
                    to: from,
                    command,
                    result,
                });
                false
            }
        }
    }

    /// Applies a validated parameter set; one that may not change in flight is refused while
    /// armed (the parameter server checked before, this closes the race with an arming).
    fn tune(&mut self, index: usize, t: &crate::params::Tunables, out: &mut Outputs) {
        let Some(p) = crate::params::PARAMS.get(index) else {
            return;
        };
        if p.disarmed_only && self.failsafe.mode() != Mode::Disarmed {
            out.status_fmt(
                Severity::Warning,
                format_args!("{}: refused while armed", p.name),
            );
            return;
        }
        self.guidance.set_config(&t.ground_station);
        self.reference.set_limits(&t.limits);
        self.p.shape.max_rate = t.limits.max_rate_rad_s;
        self.failsafe.set_config(t.failsafe);
        self.p.mocap_timeout_s = t.failsafe.mocap_timeout_s;
        self.p.low_level_timeout_s = t.failsafe.low_level_timeout_s;
        self.p.arm_confirm_s = t.arm_confirm_timeout_s;
        let mut e = *self.estimator.config();
        e.mocap_timeout_s = t.failsafe.mocap_timeout_s;
        self.estimator.set_config(e);
        // The observers' and the controller's own state is kept unless their section changed.
        if p.field.starts_with("observer.") {
            let applied = self
                .observer
                .set_config(t.observer)
                .and_then(|()| self.rate_observer.set_config(t.observer));
            self.imu_force.set_config(&t.observer);
            if let Err(field) = applied {
                out.status_fmt(
                    Severity::Warning,
                    format_args!("{}: not applied (observer.{field})", p.name),
                );
            }
        }
        if p.field.starts_with("controller.") && self.controller.retune(&t.controller).is_err() {
            out.status_fmt(
                Severity::Warning,
                format_args!("{}: not applied (the NMPC refused it)", p.name),
            );
        }
    }

    /// Carries out a ground-station command; a refusal says why in a STATUSTEXT.
    fn command(&mut self, now_s: f64, request: &Command, out: &mut Outputs) -> AckResult {
        let armed = self.failsafe.mode() != Mode::Disarmed;
        let refuse = |out: &mut Outputs, result: AckResult, why: &str| {
            out.status(Severity::Warning, why);
            result
        };
        match *request {
            Command::Takeoff { height_m } => {
                if !armed {
                    return refuse(
                        out,
                        AckResult::TemporarilyRejected,
                        "takeoff refused: not armed",
                    );
                }
                if !self.reference.accepts_gcs() {
                    return refuse(
                        out,
                        AckResult::Denied,
                        "takeoff refused: references from ground stations are off",
                    );
                }
                let z = height_m.unwrap_or(self.guidance.takeoff_height_m());
                let mut p = self.reference.pose_at(now_s).pos;
                p.z = z;
                if !self.reference.allows([p.x, p.y, p.z]) {
                    out.status_fmt(
                        Severity::Warning,
                        format_args!("takeoff refused: {z:.2} m outside limits"),
                    );
                    return AckResult::Denied;
                }
                self.set_height(now_s, z, out);
                self.guidance.takeoff();
                out.status_fmt(Severity::Info, format_args!("takeoff to {z:.2} m"));
                AckResult::Accepted
            }
            Command::Land => {
                if !armed {
                    return refuse(
                        out,
                        AckResult::TemporarilyRejected,
                        "land refused: not armed",
                    );
                }
                self.guidance
                    .land(now_s, self.reference.pose_at(now_s).pos.z);
                out.status(Severity::Info, "landing");
                AckResult::Accepted
            }
            Command::Reposition { p, yaw } => {
                if !armed {
                    return refuse(
                        out,
                        AckResult::TemporarilyRejected,
                        "reposition refused: not armed",
                    );
                }
                let now = self.reference.pose_at(now_s).pos;
                let target = [
                    p[0].unwrap_or(now.x),
                    p[1].unwrap_or(now.y),
                    p[2].unwrap_or(now.z),
                ];
                let was = self.reference.trajectory_state();
                let result = self.reference.request(
                    now_s,
                    &ReferenceRequest::Position {
                        p: target,
                        yaw,
                        velocity: None,
                        accel: None,
                    },
                );
                if was == TrajectoryState::Running
                    && self.reference.trajectory_state() == TrajectoryState::Stopped
                {
                    self.report_trajectory_stop(now_s, TrajectoryStop::GroundStation, out);
                }
                match result {
                    Ok(()) => {
                        self.guidance.position();
                        out.log(Record::Event(EventRecord {
                            t_s: now_s,
                            kind: EventKind::ReferenceSet { position_m: target },
                        }));
                        AckResult::Accepted
                    }
                    Err(ReferenceReject::OutOfBounds) => refuse(
                        out,
                        AckResult::Denied,
                        "reposition refused: outside the reference limits",
                    ),
                    Err(ReferenceReject::NotAccepted) => refuse(
                        out,
                        AckResult::Denied,
                        "reposition refused: references from ground stations are off",
                    ),
                    Err(ReferenceReject::Invalid) => refuse(
                        out,
                        AckResult::Denied,
                        "reposition refused: invalid position",
                    ),
                }
            }
            Command::SetMode { custom_mode } => match custom_mode {
                m if m == CustomMode::Position as u32 => {
                    if self.guidance.landing() {
                        // Hold where the descent has come to.
                        out.status(Severity::Info, "landing stopped: holding");
                    }
                    if armed {
                        self.guidance.position();
                    }
                    AckResult::Accepted
                }
                m if m == CustomMode::Land as u32 => self.command(now_s, &Command::Land, out),
                m if m == CustomMode::Takeoff as u32 => {
                    self.command(now_s, &Command::Takeoff { height_m: None }, out)
                }
                _ => refuse(
                    out,
                    AckResult::Denied,
                    "mode refused: only position, takeoff and land",
                ),
            },
            Command::RequestMessage { id } => match self.streams.request(id) {
                Ok(()) => AckResult::Accepted,
                Err(_) => AckResult::Denied,
            },
            Command::SetMessageInterval { id, interval_us } => {
                match self.streams.set_interval(id, interval_us) {
                    Ok(()) => AckResult::Accepted,
                    Err(_) => AckResult::Denied,
                }
            }
            Command::Malformed => AckResult::Denied,
        }
    }

    fn ll_seen(&mut self, t_s: f64) {
        if t_s.is_finite() {
            self.ll_last_s = Some(self.ll_last_s.map_or(t_s, |l| l.max(t_s)));
        }
    }

    fn on_event(&mut self, now_s: f64, ev: &Event, out: &mut Outputs) {
        let severity = match (ev.refused, ev.to) {
            (true, _) => Severity::Warning,
            (false, Mode::Nominal) => Severity::Info,
            (false, Mode::Disarmed) if ev.cause == Some(Cause::Commanded) => Severity::Info,
            _ => Severity::Critical,
        };
        out.status(severity, ev.text());
        let kind = if ev.refused {
            EventKind::ArmRefused {
                cause: ev.cause.map(Into::into),
            }
        } else {
            EventKind::ModeChange {
                from: ev.from.into(),
                to: ev.to.into(),
                cause: ev.cause.map(Into::into),
            }
        };
        out.log(Record::Event(EventRecord { t_s: now_s, kind }));
        if ev.refused {
            return;
        }
        match (ev.from, ev.to) {
            (Mode::Disarmed, Mode::Nominal) => {
                self.controller.reset();
                self.fallback.reset();
                let ground = self.last_estimate.map(|e| e.pose.pos.z);
                self.observer.reset(ground);
                self.rate_observer.reset();
                self.imu_force.reset();
                self.imu_mode = false;
                self.observer.set_imu_mode(false);
                self.rotor_eff.reset();
                self.rotor_monitor.reset();
                self.rate_cmd = None;
                self.observer_last_tc = None;
                self.observer_fault_reported = false;
                self.last_solver_ok = true;
                self.reference.on_arm(now_s);
                self.guidance.on_arm(ground);
                self.armed_at_s = Some(now_s);
                self.ll_confirmed = self.ll_armed == Some(true);
                self.arm_cmd_s = now_s;
                out.ll(LowLevelMsg::Arm(true));
            }
            (Mode::Fallback(_), Mode::Nominal) => {
                self.controller.reset();
            }
            (Mode::Nominal, Mode::Fallback(_)) => {
                self.fallback.reset();
                if self.reference.stop_trajectory(now_s) {
                    self.report_trajectory_stop(now_s, TrajectoryStop::Fallback, out);
                }
            }
            (_, Mode::Disarmed) => {
                self.armed_at_s = None;
                self.rate_cmd = None;
                self.predictor.clear_commands();
                self.last_solver_ok = true;
                self.disarm_cmd_s = now_s;
                out.ll(LowLevelMsg::Arm(false));
            }
            _ => {}
        }
    }

    /// Keeps the low-level controller's arming state in line with the mode.
    fn manage_low_level(&mut self, now_s: f64, mode: Mode, out: &mut Outputs) {
        if mode == Mode::Disarmed {
            if self.ll_armed == Some(true) && now_s - self.disarm_cmd_s >= ARM_RESEND_S {
                self.disarm_cmd_s = now_s;
                out.ll(LowLevelMsg::Arm(false));
            }
            return;
        }
        match self.ll_armed {
            Some(true) => self.ll_confirmed = true,
            _ if self.ll_confirmed => {
                // The low-level stopped the rotors by itself (its own failsafe).
                self.failsafe.request(Request::Disarm);
                out.status(Severity::Critical, "low-level disarmed itself: disarming");
                out.log(Record::Event(EventRecord {
                    t_s: now_s,
                    kind: EventKind::LowLevelDisarmed,
                }));
                self.ll_confirmed = false;
            }
            _ => {
                let since = now_s - self.armed_at_s.unwrap_or(now_s);
                if since > self.p.arm_confirm_s {
                    self.failsafe.request(Request::Disarm);
                    out.status(Severity::Critical, "low-level did not arm: disarming");
                    out.log(Record::Event(EventRecord {
                        t_s: now_s,
                        kind: EventKind::LowLevelNotArmed,
                    }));
                    self.armed_at_s = Some(f64::INFINITY);
                } else if now_s - self.arm_cmd_s >= ARM_RESEND_S {
                    self.arm_cmd_s = now_s;
                    out.ll(LowLevelMsg::Arm(true));
                }
            }
        }
    }

    fn send_setpoint(&mut self, now_s: f64, sp: Setpoint, out: &mut Outputs) {
        if sp.saturated {
            self.counters.saturations = self.counters.saturations.saturating_add(1);
        }
        self.counters.setpoints_sent = self.counters.setpoints_sent.saturating_add(1);
        self.rate_cmd = Some(sp.rate);
        self.predictor
            .on_command(now_s, sp.force / self.p.shape.mass);
        out.ll(LowLevelMsg::Setpoint(sp));
    }

    /// The last mocap pose carried to `now_s` by replaying the gyro rates and commanded forces
    /// since its capture ([`crate::predict`]), while the pose is at most `mocap_hold_s` past
    /// the mocap timeout. `None` outside that window, without replay, or when the replay span
    /// exceeds the predictor's.
    fn dead_reckoned(&self, now_s: f64) -> Option<(Se3, Vector6<f64>)> {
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

    /// Moves the reference to height `z` (m) for a take-off or landing, ending a trajectory.
    fn set_height(&mut self, now_s: f64, z: f64, out: &mut Outputs) {
        let was = self.reference.trajectory_state();
        self.reference.set_height(now_s, z);
        if was == TrajectoryState::Running
            && self.reference.trajectory_state() == TrajectoryState::Stopped
        {
            self.report_trajectory_stop(now_s, TrajectoryStop::TakeoffOrLanding, out);
        }
    }

    /// Reports a trajectory that ended early.
    fn report_trajectory_stop(&mut self, now_s: f64, reason: TrajectoryStop, out: &mut Outputs) {
        out.status_fmt(
            Severity::Warning,
            format_args!("trajectory stopped by {}", reason.text()),
        );
        out.log(Record::Event(EventRecord {
            t_s: now_s,
            kind: EventKind::TrajectoryStopped { reason },
        }));
    }

    /// Reports what the reference's update changed.
    fn report_reference(&mut self, now_s: f64, ev: ReferenceEvent, out: &mut Outputs) {
        let kind = match ev {
            ReferenceEvent::ScheduleStep => {
                let p = self.reference.pose().pos;
                EventKind::ReferenceSet {
                    position_m: [p.x, p.y, p.z],
                }
            }
            ReferenceEvent::TrajectoryStarted => {
                let (n, d) = self
                    .reference
                    .trajectory()
                    .map_or((0, 0.0), |t| (t.len() as u32, t.duration_s()));
                out.status_fmt(
                    Severity::Info,
                    format_args!("trajectory started: {n} waypoints, {d:.1} s"),
                );
                EventKind::TrajectoryStarted {
                    waypoints: n,
                    duration_s: d,
                }
            }
            ReferenceEvent::TrajectoryDone => {
                out.status(Severity::Info, "trajectory done");
                EventKind::TrajectoryDone
            }
            ReferenceEvent::TrajectorySkipped => {
                out.status(
                    Severity::Warning,
                    "trajectory not started: the fallback is flying",
                );
                EventKind::TrajectoryStopped {
                    reason: TrajectoryStop::NotStarted,
                }
            }
            ReferenceEvent::StreamStopped => {
                out.status(Severity::Warning, "reference stream stopped: holding");
                EventKind::ReferenceStreamStopped
            }
        };
        out.log(Record::Event(EventRecord { t_s: now_s, kind }));
    }

    /// The fallback flies every step. With a usable estimate it regulates to the reference
    /// (after a mocap loss too, from the first fresh pose on, while the failsafe waits to
    /// return to the NMPC). Right after a mocap loss it regulates on the dead-reckoned pose
    /// for `mocap_hold_s`; after that, without a pose, it levels the attitude measured by the
    /// low-level controller and descends at `descent_accel` below hover until the failsafe
    /// disarms.
    fn run_fallback(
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

    fn last_known_rot(&self) -> Option<nalgebra::Matrix3<f64>> {
        self.last_estimate.map(|e| e.pose.rot)
    }

    fn period_record(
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
            mode: ModeCode::from(mode),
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
            disturbance_mps2: self.disturbance().into(),
            angular_disturbance_rad_s2: self.rate_observer.accel().into(),
            rotor_efficiency: self.rotor_eff.efficiency(),
        }
    }

    fn publish_solve(&self, now_s: f64, info: &SolveInfo, dt: f64, out: &mut Outputs) {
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
    fn sensors(&self, now_s: f64, mode: Mode, estimate: Option<&Estimate>) -> Sensors {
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
    fn publish(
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

    fn periodic(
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

#[cfg(test)]
mod tests;
