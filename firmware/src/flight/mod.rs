//! The flight loop: estimator → reference → controller → failsafe → command, as a plain type
//! with no I/O. [`FlightLoop::step`] is called at the estimator rate (100 Hz) with the inputs
//! that arrived since the previous call; the nominal controller runs on a fixed schedule every
//! control period (20 Hz), the fallback every step. Outputs are typed messages for the
//! low-level controller and the ground stations (world/body frames; the MAVLink codec converts
//! to NED/FRD) and log records. The step does not allocate.
//!
//! Time is seconds of a monotonic clock given by the caller (virtual in tests). The only other
//! thing the loop reads is a [`Clock`] to time the solve and stop it at its deadline.
//!
//! The step's stages, each in its own module: `inputs` (messages and parameter sets),
//! `estimate` (the pose carried over the mocap latency), `commands` (ground-station commands
//! and reference reports), the controllers (here and in `fallback`), `modes` (mode changes and
//! the low-level arming) and `outputs` (setpoints, log records and telemetry).

use fahex_core::estimator::{Estimate, Estimator};
use fahex_core::failsafe::{Failsafe, Health, Mode, Request};
use fahex_core::failure::{EscConfig, EscMonitor, MonitorConfig, RotorMonitor};
use fahex_core::lie::Se3;
use fahex_core::observer::{ForceObserver, ImuForce, RateObserver, RotorEfficiency};
use nalgebra::{UnitQuaternion, Vector3, Vector6};

use crate::config::{ConfigError, FirmwareConfig};
use crate::control::{
    shape_setpoint, AnalyticController, ControlOutput, ControlState, Controller, Setpoint,
    ShapeLimits,
};
use crate::flightlog::{CountersRecord, EventKind, EventRecord, Record, SolveRecord};
use crate::predict::Predictor;
use crate::reference::ReferenceManager;

mod commands;
mod estimate;
mod fallback;
mod guidance;
mod inputs;
mod mocap_clock;
mod modes;
mod msg;
mod observers;
pub mod offboard;
mod outputs;
pub mod streams;

pub use guidance::{Guidance, Phase, Progress};
pub use mocap_clock::MocapClock;
pub use msg::*;
use offboard::{Offboard, OffboardConfig};
use streams::Streams;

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
    /// Shortest interval between feed-forward refreshes of the rate setpoint, s (∞: none).
    rate_refresh_s: f64,
    /// The model's inertia, kg·m² (body frame).
    inertia: nalgebra::Matrix3<f64>,
    /// The PX4 protocol's settings when the low level is PX4.
    px4: Option<crate::config::Px4Config>,
}

/// The control period's rate setpoint as it went to the low level.
#[derive(Debug, Clone, Copy)]
struct SentRate {
    setpoint: Setpoint,
    /// The angular feed-forward when it went (`RateObserver::feedforward_accel`), rad/s², body
    /// frame: what its rates carry whenever a refresh can follow (feed-forward on, `τ > 0`).
    feedforward: Vector3<f64>,
    /// When it or its last refresh went, s (firmware clock).
    sent_s: f64,
}

/// Smallest rate change worth a refresh, rad/s: below it the gyro noise on the angular
/// estimate would only add traffic.
const REFRESH_MIN_RAD_S: f64 = 0.02;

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
    /// The period's setpoint as sent and the angular feed-forward it carries, for the
    /// refreshes between periods.
    sent_rate: Option<SentRate>,
    /// The accelerometer's part of the force estimate.
    imu_force: ImuForce,
    /// Whether that part is in use (fresh accelerometer, airborne).
    imu_mode: bool,
    /// Accelerometer samples in a row above the lift-off threshold while resting.
    liftoff_samples: u32,
    /// The rotors' thrust efficiencies that would explain the unmodelled wrench.
    rotor_eff: RotorEfficiency,
    /// Names a rotor that lost thrust (from the same residual as `rotor_eff`).
    rotor_monitor: RotorMonitor,
    /// Stopped rotors from the ESCs' telemetry, where the low level forwards it.
    esc_monitor: EscMonitor,
    use_imu: bool,
    failsafe: Failsafe,
    controller: C,
    fallback: AnalyticController,
    reference: ReferenceManager,
    next_control_s: Option<f64>,
    last_solver_ok: bool,
    ll_last_s: Option<f64>,
    ll_attitude: Option<(f64, UnitQuaternion<f64>)>,
    ll_rates: Option<(f64, Vector3<f64>)>,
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
    /// PX4's OFFBOARD and arming sequence (PX4 protocol only).
    offboard: Option<Offboard>,
    /// Capture time of the last pose forwarded to PX4, s.
    last_odometry_s: f64,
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
            descent_accel: cfg.fallback.descent_accel_m_s2,
            latency_s: cfg.estimator.mocap_latency_s,
            rates_timeout_s: cfg.estimator.rates_timeout_s,
            replay: cfg.estimator.replay_prediction,
            rate_hold_s: cfg.controller.rate_hold_s(),
            mocap_timeout_s: cfg.failsafe.mocap_timeout_s,
            low_level_timeout_s: cfg.failsafe.low_level_timeout_s,
            mocap_hold_s: cfg.fallback.mocap_hold_s,
            gravity: cfg.vehicle.gravity_m_s2,
            rate_tau_s: cfg.controller.rate_time_constant_s,
            rate_refresh_s: if cfg.controller.rate_refresh_hz > 0.0 {
                1.0 / cfg.controller.rate_refresh_hz
            } else {
                f64::INFINITY
            },
            inertia: cfg.vehicle.inertia_kg_m2.matrix(),
            px4: (cfg.mavlink.low_level_protocol == crate::config::LowLevelProtocol::Px4)
                .then_some(cfg.px4),
        };
        let alloc = fahex_core::alloc::Allocator::new(&cfg.structure()?)
            .map_err(|e| ConfigError::new("structure", e.to_string()))?;
        let mut est_cfg = cfg.estimator_config();
        // The loop predicts over the latency itself (see `predicted_estimate`).
        est_cfg.mocap_latency_s = 0.0;
        Ok(Self {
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
            sent_rate: None,
            imu_force: ImuForce::new(&cfg.observer),
            imu_mode: false,
            liftoff_samples: 0,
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
            esc_monitor: EscMonitor::new(
                &alloc,
                EscConfig {
                    min_thrust_n: 0.05 * cfg.vehicle.f_max_n,
                    ..EscConfig::default()
                },
            ),
            use_imu: cfg.observer.imu_enabled && cfg.observer.enabled,
            failsafe: Failsafe::new(cfg.failsafe_config(), 1.0 / cfg.estimator.rate_hz),
            controller,
            fallback,
            reference: ReferenceManager::with_trajectory(cfg, planned),
            next_control_s: None,
            last_solver_ok: true,
            ll_last_s: None,
            ll_attitude: None,
            ll_rates: None,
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
            offboard: p.px4.map(|x| {
                Offboard::new(OffboardConfig {
                    proof_of_life_s: x.proof_of_life_s,
                    resend_s: x.resend_s,
                })
            }),
            last_odometry_s: f64::NEG_INFINITY,
            p,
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
            observer_rejects: self.observer_rejects(),
            autopilot: shell.autopilot,
            mocap: shell.mocap,
            gcs: shell.gcs,
        }
    }

    /// Samples the force and angular observers, the rotor monitor and the ESC monitor refused.
    pub fn observer_rejects(&self) -> u32 {
        [
            self.observer.counters().rejected(),
            self.rate_observer.counters().rejected(),
            self.rotor_monitor.counters().rejected(),
            self.esc_monitor.counters().rejected(),
        ]
        .into_iter()
        .fold(0, u32::saturating_add)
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
                    disturbance_m_s2: self.observer.accel().into(),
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
        self.manage_low_level(now_s, out);
        self.offboard_tick(now_s, out);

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
            Mode::Disarmed => {
                if control_due {
                    self.proof_of_life(now_s, out);
                }
            }
        }

        self.periodic(now_s, mode, estimate.as_ref(), shell, out);
        self.counters.outputs_dropped = self.counters.outputs_dropped.saturating_add(out.dropped);
    }
}

#[cfg(test)]
mod tests;
