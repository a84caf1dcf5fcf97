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
use fahex_core::lie::Se3;
use fahex_core::observer::{
    ForceObserver, ImuForce, ObserverStatus, RateObserver, RotorEfficiency,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector6};

use crate::config::{ConfigError, FirmwareConfig};
use crate::control::{
    gravity_compensation, shape_setpoint, AnalyticController, ControlOutput, ControlState,
    Controller, Setpoint, ShapeLimits, SolveInfo,
};
use crate::flightlog::{
    CountersRecord, EventKind, EventRecord, ModeCode, PeriodRecord, Record, SolveRecord,
};
use crate::mav::frame::RxSnapshot;
use crate::predict::Predictor;
use crate::reference::{ReferenceManager, ReferenceRequest};

/// A MAVLink sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    pub system_id: u8,
    pub component_id: u8,
}

/// One input, already checked for its link and converted to fahex frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// A mocap pose received at `t_s`: attitude `(w, x, y, z)` body → world, position (m),
    /// and the capture time stamped by the mocap system on its own clock (s), if any.
    Mocap {
        t_s: f64,
        capture_s: Option<f64>,
        q: [f64; 4],
        p: [f64; 3],
    },
    /// The low-level controller's attitude estimate and gyro rates (body, rad/s).
    LowLevelAttitude {
        t_s: f64,
        q: [f64; 4],
        omega: [f64; 3],
    },
    /// The low-level controller's accelerometer: specific force (body, m/s²; reads `+G` up
    /// at rest).
    LowLevelImu { t_s: f64, specific_force: [f64; 3] },
    /// The low-level controller's heartbeat.
    LowLevelHeartbeat { t_s: f64, armed: bool },
    /// Any other valid frame from the low-level controller (proves the link).
    LowLevelAlive { t_s: f64 },
    /// A ground station's reference.
    Reference {
        from: Peer,
        request: ReferenceRequest,
    },
    /// A ground station's arm (`true`) or disarm request.
    ArmDisarm { from: Peer, arm: bool },
    /// A command this firmware does not implement (answered as unsupported).
    UnsupportedCommand { from: Peer, command: u32 },
}

/// A message for the low-level controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LowLevelMsg {
    Heartbeat {
        active: bool,
    },
    /// Body rate and body force (body frame).
    Setpoint(Setpoint),
    /// Arm (`true`) or disarm.
    Arm(bool),
}

/// STATUSTEXT severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Critical,
    Warning,
    Info,
}

/// Result of a command, for COMMAND_ACK.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AckResult {
    Accepted,
    TemporarilyRejected,
    Unsupported,
}

/// The command id of MAV_CMD_COMPONENT_ARM_DISARM.
pub const CMD_ARM_DISARM: u32 = 400;

/// A message for the ground stations.
#[derive(Debug, Clone, PartialEq)]
pub enum GcsMsg {
    Heartbeat {
        mode: Mode,
    },
    /// Attitude `(w, x, y, z)` body → world and body rates.
    Attitude {
        t_s: f64,
        q: [f64; 4],
        omega: [f64; 3],
    },
    /// World position and velocity (z up).
    Position {
        t_s: f64,
        p: [f64; 3],
        v: [f64; 3],
    },
    Named {
        t_s: f64,
        name: &'static str,
        value: f32,
    },
    Status {
        severity: Severity,
        text: heapless::String<50>,
    },
    Ack {
        to: Peer,
        command: u32,
        result: AckResult,
    },
}

/// Everything one step produced. Reused across steps (cleared by `step`).
#[derive(Debug, Default)]
pub struct Outputs {
    pub low_level: heapless::Vec<LowLevelMsg, 8>,
    pub gcs: heapless::Vec<GcsMsg, 48>,
    pub log: heapless::Vec<Record, 8>,
    /// Messages that did not fit (never expected; counted).
    pub dropped: u32,
}

impl Outputs {
    pub fn clear(&mut self) {
        self.low_level.clear();
        self.gcs.clear();
        self.log.clear();
        self.dropped = 0;
    }
    fn ll(&mut self, m: LowLevelMsg) {
        if self.low_level.push(m).is_err() {
            self.dropped += 1;
        }
    }
    fn gcs(&mut self, m: GcsMsg) {
        if self.gcs.push(m).is_err() {
            self.dropped += 1;
        }
    }
    fn log(&mut self, r: Record) {
        if self.log.push(r).is_err() {
            self.dropped += 1;
        }
    }
    fn status(&mut self, severity: Severity, text: &str) {
        let mut s = heapless::String::new();
        for c in text.chars() {
            if s.push(c).is_err() {
                break;
            }
        }
        self.gcs(GcsMsg::Status { severity, text: s });
    }
    /// The setpoint sent to the low-level controller this step, if any.
    pub fn setpoint(&self) -> Option<Setpoint> {
        self.low_level.iter().find_map(|m| match m {
            LowLevelMsg::Setpoint(s) => Some(*s),
            _ => None,
        })
    }
}

/// What the real-time shell reports to the loop each step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ShellStatus {
    /// The previous step ran past its deadline.
    pub overrun: bool,
    pub autopilot: RxSnapshot,
    pub mocap: RxSnapshot,
    pub gcs: RxSnapshot,
}

/// A clock for timing the solve (monotonic seconds).
pub trait Clock {
    fn now_s(&self) -> f64;
}

/// A clock that always reads the same time (solves take no time): for virtual-time tests.
#[derive(Debug, Clone, Copy)]
pub struct FrozenClock(pub f64);

impl Clock for FrozenClock {
    fn now_s(&self) -> f64 {
        self.0
    }
}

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

/// Maps the mocap system's capture stamps to the local clock, so that delivery jitter and
/// bursts (a stalled network or scheduler) do not distort the differenced twist.
///
/// The offset is the smallest `t_rx − t_capture` seen (the fastest delivery), allowed to
/// creep up (a mocap clock slower than ours) and re-based on a jump (a restarted mocap
/// system). The mapped time `t_capture + offset` is the reception time the sample would have
/// had with the fastest delivery, never later than its reception and never more than
/// [`MocapClock::MAX_EXCESS_S`] earlier (so the age seen by the timeout stays honest; a
/// persistently late stream re-anchors the offset). The configured latency is counted from
/// there.
#[derive(Debug, Clone, Copy, Default)]
pub struct MocapClock {
    offset: Option<f64>,
    last_rx: f64,
    last_capture: f64,
}

impl MocapClock {
    /// Creep of the offset, s per s of reception time.
    pub const DRIFT: f64 = 0.002;
    /// A change of the apparent delay beyond this re-bases the offset, s.
    pub const JUMP_S: f64 = 0.5;
    /// Largest correction of a reception time, s.
    pub const MAX_EXCESS_S: f64 = 0.05;

    /// The local time of a sample received at `t_rx` with capture stamp `capture` (s).
    pub fn local_time(&mut self, t_rx: f64, capture: Option<f64>) -> f64 {
        let Some(c) = capture.filter(|c| c.is_finite() && *c > 0.0) else {
            return t_rx;
        };
        if !t_rx.is_finite() {
            return t_rx;
        }
        let d = t_rx - c;
        let offset = match self.offset {
            Some(o) if c > self.last_capture && (d - o).abs() < Self::JUMP_S => {
                let o = (o + Self::DRIFT * (t_rx - self.last_rx).max(0.0)).min(d);
                if d - o > Self::MAX_EXCESS_S {
                    // Persistently late (a slow mocap clock): re-anchor once rather than
                    // clamping every sample, which would pass the jitter through.
                    d - 0.5 * Self::MAX_EXCESS_S
                } else {
                    o
                }
            }
            // Out of order or repeated: leave the offset, the estimator rejects the sample.
            Some(o) if c <= self.last_capture && self.last_capture - c < Self::JUMP_S => {
                return (c + o).clamp(t_rx - Self::MAX_EXCESS_S, t_rx);
            }
            _ => d,
        };
        self.offset = Some(offset);
        self.last_rx = t_rx;
        self.last_capture = c;
        (c + offset).clamp(t_rx - Self::MAX_EXCESS_S, t_rx)
    }
}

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
    /// Altitude at arming (the floor), m.
    ground_z: Option<f64>,
    /// The accelerometer's part of the force estimate.
    imu_force: ImuForce,
    /// Whether that part is in use (fresh accelerometer, airborne).
    imu_mode: bool,
    /// The rotors' thrust efficiencies that would explain the unmodelled wrench.
    rotor_eff: RotorEfficiency,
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
            mocap_hold_s: cfg.fallback.mocap_hold_s,
            gravity: cfg.vehicle.gravity_m_s2,
            rate_tau_s: cfg.controller.rate_time_constant_s,
            inertia: cfg.vehicle.inertia_kg_m2.matrix(),
        };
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
            ground_z: None,
            imu_force: ImuForce::new(&cfg.observer),
            imu_mode: false,
            rotor_eff: {
                let s = cfg.structure()?;
                let alloc = fahex_core::alloc::Allocator::new(&s)
                    .map_err(|e| ConfigError::new("structure", e.to_string()))?;
                RotorEfficiency::new(&alloc, ROTOR_EFFICIENCY_TAU_S, 0.05 * cfg.vehicle.f_max_n)
            },
            use_imu: cfg.observer.imu_enabled && cfg.observer.enabled,
            failsafe: Failsafe::new(cfg.failsafe_config()),
            controller,
            fallback,
            reference: ReferenceManager::new(cfg),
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
        })
    }

    pub fn mode(&self) -> Mode {
        self.failsafe.mode()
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

    /// The force observer.
    pub fn observer(&self) -> &ForceObserver {
        &self.observer
    }

    /// The rate observer.
    pub fn rate_observer(&self) -> &RateObserver {
        &self.rate_observer
    }

    /// The rotors' estimated thrust efficiencies (1 healthy), rotors 1 to 6.
    pub fn rotor_efficiency(&self) -> [f64; 6] {
        self.rotor_eff.efficiency()
    }

    /// Feeds the rotor-efficiency estimate while airborne with a setpoint in force and fresh
    /// gyro rates: the commanded wrench (the body force sent, the torque the low level's rate
    /// loop asks for) against the unmodelled one (`[m Rᵀ d; 𝓘 d_α]`).
    fn estimate_rotor_efficiency(&mut self, now_s: f64) {
        if self.observer.status() != ObserverStatus::Tracking {
            return;
        }
        let (Some(sp_rate), Some(force), Some((t_w, w)), Some(r)) = (
            self.rate_cmd,
            self.predictor.latest_command(),
            self.ll_rates,
            self.attitude_now(),
        ) else {
            return;
        };
        if now_s - t_w > self.p.rates_timeout_s {
            return;
        }
        let j = &self.p.inertia;
        let (integral, ki) = self.rate_observer.integrator();
        let tau_s = self.p.rate_tau_s.max(1e-3);
        let alpha = integral * ki + (sp_rate - w) / tau_s;
        let tau = j * alpha + w.cross(&(j * w));
        let m = self.p.shape.mass;
        let fc = force * m;
        let commanded = Vector6::new(fc.x, fc.y, fc.z, tau.x, tau.y, tau.z);
        let df = r.transpose() * self.disturbance() * m;
        let dt = j * self.rate_observer.accel();
        let residual = Vector6::new(df.x, df.y, df.z, dt.x, dt.y, dt.z);
        let _ = self.rotor_eff.update(now_s, &commanded, &residual);
    }

    /// The control acceleration `accel` (net, as the controllers plan it) with the angular
    /// feed-forward `f` ([`RateObserver::feedforward_accel`]) taken off, for a setpoint shaped
    /// over `t_hold_s`: the rate loop (time constant `τ`) holds `−f` with a steady rate offset
    /// `−f τ`, so `u_rot` loses `f τ / t_hold` (not `f`, which the shaping would scale by
    /// `t_hold / τ`).
    fn compensated(&self, accel: &Vector6<f64>, t_hold_s: f64) -> Vector6<f64> {
        if !self.rate_observer.feedforward() || t_hold_s.is_nan() || t_hold_s <= 0.0 {
            return *accel;
        }
        let scale = if self.p.rate_tau_s > 0.0 {
            self.p.rate_tau_s / t_hold_s
        } else {
            1.0
        };
        let d = self.rate_observer.feedforward_accel() * scale;
        accel - Vector6::new(0.0, 0.0, 0.0, d.x, d.y, d.z)
    }

    /// The external acceleration the controllers are given now (world, m/s²): the observer's
    /// estimate plus, while airborne with a fresh accelerometer, the accelerometer's term
    /// ([`ImuForce`]), bounded by `observer.max_accel_mps2`; zero after the observer's fault.
    pub fn disturbance(&self) -> Vector3<f64> {
        if self.observer.fault() {
            return Vector3::zeros();
        }
        let mut d = self.observer.accel();
        if self.imu_mode {
            if let Some(r) = self.attitude_now() {
                d += r * self.imu_force.value();
            }
        }
        let lim = self.observer.config().max_accel_mps2;
        let n = d.norm();
        if n > lim {
            d * (lim / n)
        } else {
            d
        }
    }

    /// The attitude now: the low level's while fresh, else the last estimate's.
    fn attitude_now(&self) -> Option<nalgebra::Matrix3<f64>> {
        match (self.ll_attitude, self.last_estimate) {
            (Some((_, q)), _) => Some(q.to_rotation_matrix().into_inner()),
            (None, Some(e)) => Some(e.pose.rot),
            _ => None,
        }
    }

    /// Switches the accelerometer term on while airborne with a fresh accelerometer, and off
    /// otherwise, moving its value into or out of the mocap observer's estimate so that the
    /// sum does not jump.
    fn update_imu_mode(&mut self, now_s: f64) {
        let fresh = self
            .imu_force
            .last_time()
            .is_some_and(|t| now_s - t <= self.p.rates_timeout_s);
        let want = self.use_imu && fresh && self.observer.status() == ObserverStatus::Tracking;
        if want == self.imu_mode {
            return;
        }
        if let Some(r) = self.attitude_now() {
            let part = r * self.imu_force.value();
            self.observer.shift(&if want { -part } else { part });
        }
        self.observer.set_imu_mode(want);
        self.imu_mode = want;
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
        self.estimate_rotor_efficiency(now_s);

        // Reference schedule.
        let since_arm = self.armed_at_s.map(|t| now_s - t);
        if self.reference.update(since_arm) {
            let p = self.reference.pose().pos;
            out.log(Record::Event(EventRecord {
                t_s: now_s,
                kind: EventKind::ReferenceSet {
                    position_m: [p.x, p.y, p.z],
                },
            }));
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
                    reference: self.reference.pose(),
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
    /// filtered twist) carried from its capture time to now, by replaying the gyro rates and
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
            Input::Reference { request, .. } => {
                let before = self.reference.pose();
                match self.reference.request(&request) {
                    Ok(()) if self.reference.pose() != before => {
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
        }
    }

    /// Feeds the force observer one accepted mocap sample, captured at `t_c` (local time),
    /// with the mean commanded world acceleration since the previous one. Disarmed, the
    /// estimate is held; the observer's own lift-off rule holds it on the ground after arming.
    fn observe(&mut self, t_c: f64, q: [f64; 4], p: [f64; 3]) {
        self.observer
            .set_frozen(self.failsafe.mode() == Mode::Disarmed);
        let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
            .to_rotation_matrix()
            .into_inner();
        // In accelerometer mode the input is the measured acceleration (the observer then
        // estimates what the accelerometer misses, e.g. its bias), else the commanded one.
        let measured = self
            .observer_last_tc
            .filter(|_| self.imu_mode)
            .and_then(|t0| {
                self.predictor
                    .mean_measured(t0, t_c, self.p.rates_timeout_s)
            });
        let f = measured
            .or_else(|| {
                self.observer_last_tc
                    .and_then(|t0| self.predictor.mean_command(t0, t_c))
            })
            .unwrap_or_else(Vector3::zeros);
        let a_cmd = rot * f - Vector3::new(0.0, 0.0, self.p.gravity);
        if self.observer.update(t_c, &Vector3::from(p), &a_cmd).is_ok() {
            self.observer_last_tc = Some(t_c);
        }
    }

    /// Tilt of the body (angle between body z and world z), rad: from the low-level's attitude
    /// while it is fresh (it has no mocap latency), else from the estimate; `None` when
    /// neither is known.
    fn tilt(&self, now_s: f64, estimate: Option<&Estimate>) -> Option<f64> {
        let rot = match (self.ll_attitude, estimate) {
            (Some((t, q)), _) if now_s - t <= self.p.rates_timeout_s => {
                q.to_rotation_matrix().into_inner()
            }
            (_, Some(e)) => e.pose.rot,
            _ => return None,
        };
        Some(rot[(2, 2)].clamp(-1.0, 1.0).acos())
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
                self.ground_z = ground;
                self.observer.reset(ground);
                self.rate_observer.reset();
                self.imu_force.reset();
                self.imu_mode = false;
                self.observer.set_imu_mode(false);
                self.rotor_eff.reset();
                self.rate_cmd = None;
                self.observer_last_tc = None;
                self.observer_fault_reported = false;
                self.last_solver_ok = true;
                self.reference.on_arm();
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
        let reference = self.reference.pose();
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
        let r = self.reference.pose();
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

    /// The observers' estimates as NAMED_VALUE_FLOAT: `ext_f_n`, `ext_f_e`, `ext_f_d`, the
    /// external force in N (the model's mass times the estimate, NED like the rest of the
    /// link); `ext_t_x`, `ext_t_y`, `ext_t_z`, the torque the low level does not absorb in
    /// N·m (the model's inertia times the angular estimate, FRD); and `mass_est`, the mass in
    /// kg that would explain the vertical force at hover.
    fn publish_observer(&self, now_s: f64, out: &mut Outputs) {
        let d = self.disturbance();
        let m = self.p.shape.mass;
        let g = self.p.gravity;
        let mass = fahex_core::observer::equivalent_mass(m, g, d.z).unwrap_or(f64::NAN);
        let tau = self.p.inertia * self.rate_observer.accel();
        for (name, value) in [
            ("ext_f_n", m * d.x),
            ("ext_f_e", -m * d.y),
            ("ext_f_d", -m * d.z),
            ("ext_t_x", tau.x),
            ("ext_t_y", -tau.y),
            ("ext_t_z", -tau.z),
            ("mass_est", mass),
        ] {
            if value.is_finite() {
                out.gcs(GcsMsg::Named {
                    t_s: now_s,
                    name,
                    value: crate::mav::codec::wire_f32(value),
                });
            }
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
            out.gcs(GcsMsg::Heartbeat { mode });
        }
        if now_s >= self.next_telemetry_s {
            self.next_telemetry_s = now_s + self.p.telemetry_s;
            if let Some(e) = estimate {
                let w = e.twist.fixed_rows::<3>(3).into_owned();
                let v = e.pose.rot * e.twist.fixed_rows::<3>(0).into_owned();
                out.gcs(GcsMsg::Attitude {
                    t_s: now_s,
                    q: quat_array(&e.pose.rot),
                    omega: [w.x, w.y, w.z],
                });
                out.gcs(GcsMsg::Position {
                    t_s: now_s,
                    p: [e.pose.pos.x, e.pose.pos.y, e.pose.pos.z],
                    v: [v.x, v.y, v.z],
                });
            }
            if mode != Mode::Disarmed {
                self.publish_observer(now_s, out);
            }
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
mod tests {
    use super::*;

    fn fl() -> FlightLoop<AnalyticController> {
        let cfg = FirmwareConfig::default();
        FlightLoop::new(
            &cfg,
            AnalyticController::from_config(&cfg, cfg.controller.period_s).unwrap(),
        )
        .unwrap()
    }

    const GCS: Peer = Peer {
        system_id: 255,
        component_id: 190,
    };

    fn acks(out: &Outputs) -> Vec<AckResult> {
        out.gcs
            .iter()
            .filter_map(|m| match m {
                GcsMsg::Ack { result, .. } => Some(*result),
                _ => None,
            })
            .collect()
    }

    fn texts(out: &Outputs) -> Vec<String> {
        out.gcs
            .iter()
            .filter_map(|m| match m {
                GcsMsg::Status { text, .. } => Some(text.to_string()),
                _ => None,
            })
            .collect()
    }

    fn healthy_inputs(t: f64, ll_armed: bool) -> [Input; 2] {
        [
            Input::Mocap {
                t_s: t,
                capture_s: None,
                q: [1.0, 0.0, 0.0, 0.0],
                p: [0.0, 0.0, 0.8],
            },
            Input::LowLevelHeartbeat {
                t_s: t,
                armed: ll_armed,
            },
        ]
    }

    /// While armed the observers' figures go to the ground station at the telemetry rate: the
    /// external force and torque (zero on the ground, where they are held) and the mass they
    /// imply (the model's), all finite.
    #[test]
    fn the_observers_figures_are_published_while_armed() {
        let mut f = fl();
        let mut out = Outputs::default();
        let sh = ShellStatus::default();
        let mut seen = std::collections::BTreeMap::new();
        for k in 0..100 {
            let t = 0.01 * k as f64;
            let mut ins = healthy_inputs(t, k > 5).to_vec();
            if k == 2 {
                ins.push(Input::ArmDisarm {
                    from: GCS,
                    arm: true,
                });
            }
            f.step(t, &ins, &sh, &FrozenClock(t), &mut out);
            assert_eq!(out.dropped, 0);
            for m in &out.gcs {
                if let GcsMsg::Named { name, value, .. } = m {
                    seen.insert(*name, *value);
                }
            }
        }
        assert_eq!(f.mode(), Mode::Nominal);
        for name in [
            "ext_f_n", "ext_f_e", "ext_f_d", "ext_t_x", "ext_t_y", "ext_t_z",
        ] {
            let v = seen
                .get(name)
                .unwrap_or_else(|| panic!("{name} not published"));
            assert_eq!(*v, 0.0, "{name}");
        }
        let mass = seen["mass_est"];
        assert!((f64::from(mass) - 0.63).abs() < 1e-6, "{mass}");
    }

    #[test]
    fn arming_needs_a_pose_and_a_link_and_is_acknowledged() {
        let mut f = fl();
        let mut out = Outputs::default();
        let sh = ShellStatus::default();
        let arm = Input::ArmDisarm {
            from: GCS,
            arm: true,
        };
        f.step(0.0, &[arm], &sh, &FrozenClock(0.0), &mut out);
        assert_eq!(acks(&out), [AckResult::TemporarilyRejected]);
        assert_eq!(texts(&out), ["arm refused: low-level link down"]);
        assert!(!out
            .low_level
            .iter()
            .any(|m| matches!(m, LowLevelMsg::Arm(true))));
        // Heartbeats go out on both links from the first step.
        assert!(out
            .low_level
            .iter()
            .any(|m| matches!(m, LowLevelMsg::Heartbeat { active: false })));
        assert!(out
            .gcs
            .iter()
            .any(|m| matches!(m, GcsMsg::Heartbeat { .. })));

        let unsupported = Input::UnsupportedCommand {
            from: GCS,
            command: 511,
        };
        let hb = Input::LowLevelHeartbeat {
            t_s: 0.01,
            armed: false,
        };
        f.step(
            0.01,
            &[unsupported, hb, arm],
            &sh,
            &FrozenClock(0.01),
            &mut out,
        );
        assert_eq!(
            acks(&out),
            [AckResult::Unsupported, AckResult::TemporarilyRejected]
        );
        assert_eq!(texts(&out), ["arm refused: no fresh mocap pose"]);

        let mut t = 0.02;
        let mut ins = healthy_inputs(t, false).to_vec();
        ins.push(arm);
        f.step(t, &ins, &sh, &FrozenClock(t), &mut out);
        assert_eq!(acks(&out), [AckResult::Accepted]);
        assert_eq!(f.mode(), Mode::Nominal);
        assert!(out
            .low_level
            .iter()
            .any(|m| matches!(m, LowLevelMsg::Arm(true))));
        let armed_at = t;
        let mut first_setpoint = out.setpoint().map(|_| t);
        // The low-level never reports armed: the firmware re-sends, then gives up.
        let mut resent = 0;
        while t < 1.5 && f.mode() != Mode::Disarmed {
            t += 0.01;
            f.step(t, &healthy_inputs(t, false), &sh, &FrozenClock(t), &mut out);
            if first_setpoint.is_none() && out.setpoint().is_some() {
                first_setpoint = Some(t);
            }
            resent += out
                .low_level
                .iter()
                .filter(|m| matches!(m, LowLevelMsg::Arm(true)))
                .count();
            if texts(&out)
                .iter()
                .any(|s| s == "low-level did not arm: disarming")
            {
                t += 0.01;
                f.step(t, &healthy_inputs(t, false), &sh, &FrozenClock(t), &mut out);
                break;
            }
        }
        assert!(resent >= 3, "{resent}");
        let first = first_setpoint.expect("setpoints while armed");
        assert!(first - armed_at <= 0.05 + 1e-9, "first setpoint {first}");
        assert_eq!(f.mode(), Mode::Disarmed);
        assert!(t < 1.2, "{t}");
        assert!(out
            .low_level
            .iter()
            .any(|m| matches!(m, LowLevelMsg::Arm(false))));
    }

    #[test]
    fn a_low_level_that_disarms_itself_disarms_the_loop() {
        let mut f = fl();
        let mut out = Outputs::default();
        let sh = ShellStatus::default();
        let mut ins = healthy_inputs(0.0, true).to_vec();
        ins.push(Input::ArmDisarm {
            from: GCS,
            arm: true,
        });
        f.step(0.0, &ins, &sh, &FrozenClock(0.0), &mut out);
        assert_eq!(f.mode(), Mode::Nominal);
        for k in 1..20 {
            let t = k as f64 * 0.01;
            f.step(t, &healthy_inputs(t, true), &sh, &FrozenClock(t), &mut out);
        }
        assert_eq!(f.mode(), Mode::Nominal);
        f.step(
            0.2,
            &healthy_inputs(0.2, false),
            &sh,
            &FrozenClock(0.2),
            &mut out,
        );
        assert!(texts(&out).contains(&"low-level disarmed itself: disarming".to_string()));
        f.step(
            0.21,
            &healthy_inputs(0.21, false),
            &sh,
            &FrozenClock(0.21),
            &mut out,
        );
        assert_eq!(f.mode(), Mode::Disarmed);
    }

    #[test]
    fn mocap_clock_removes_delivery_jitter() {
        let mut c = MocapClock::default();
        // Captured every 10 ms, delivered 150 ms later with up to 40 ms of extra delay,
        // sometimes in bursts.
        let jitter = [0.0, 0.03, 0.04, 0.01, 0.0, 0.02, 0.04, 0.035, 0.0, 0.0];
        let mut prev = None;
        for (k, j) in jitter.iter().enumerate() {
            let cap = 100.0 + 0.01 * k as f64;
            let t = c.local_time(1.0 + 0.01 * k as f64 + 0.15 + j, Some(cap));
            if let Some(p) = prev {
                let dt: f64 = t - p;
                assert!((dt - 0.01).abs() < 2e-4, "{k}: {dt}");
            }
            prev = Some(t);
        }
        // A mocap clock running 10 % slow: the mapped time never lags reception by more
        // than the allowed excess.
        let mut c2 = MocapClock::default();
        for k in 0..500 {
            let t_rx = 0.01 * k as f64;
            let t = c2.local_time(t_rx, Some(1.0 + 0.009 * k as f64));
            assert!(t <= t_rx && t >= t_rx - MocapClock::MAX_EXCESS_S - 1e-12);
        }
        // Without stamps: the reception time.
        assert_eq!(c.local_time(5.0, None), 5.0);
        // A restarted mocap clock re-bases.
        let t = c.local_time(2.0, Some(3.0));
        assert_eq!(t, 2.0);
    }

    #[test]
    fn security_rejections_are_reported_once_per_interval() {
        let mut f = fl();
        let mut out = Outputs::default();
        let mut sh = ShellStatus::default();
        sh.gcs.unsigned = 3;
        f.step(0.0, &[], &sh, &FrozenClock(0.0), &mut out);
        assert_eq!(texts(&out), ["security: 3 frames rejected"]);
        sh.mocap.wrong_source = 2;
        f.step(1.0, &[], &sh, &FrozenClock(1.0), &mut out);
        assert!(texts(&out).is_empty(), "rate-limited");
        f.step(5.5, &[], &sh, &FrozenClock(5.5), &mut out);
        assert_eq!(texts(&out), ["security: 5 frames rejected"]);
        let named: Vec<_> = out
            .gcs
            .iter()
            .filter_map(|m| match m {
                GcsMsg::Named { name, value, .. } => Some((*name, *value)),
                _ => None,
            })
            .collect();
        assert!(named.contains(&("rej_gcs", 3.0)) && named.contains(&("rej_mocap", 2.0)));
    }
}
