//! Emulation of the Pixhawk-class low-level controller (Section 3.4, 5.2).
//!
//! It speaks the companion link of the design notes: arms and disarms on COMMAND_LONG
//! MAV_CMD_COMPONENT_ARM_DISARM (answering COMMAND_ACK), takes SET_ATTITUDE_TARGET as
//! "body rates (FRD) = commanded ω, `thrust_body` (FRD) = commanded body force / (6·f_max),
//! attitude ignored", runs an angular-velocity PID with force feed-forward at 400 Hz, and maps
//! the wrench to rotor thrusts with the airframe's allocation. It streams HEARTBEAT (armed flag),
//! ATTITUDE_QUATERNION and HIGHRES_IMU, and stops the rotors when the companion falls silent.
//!
//! Failsafe (one timeout, `companion_timeout_s`, default 0.3 s): every companion HEARTBEAT or
//! SET_ATTITUDE_TARGET refreshes the link timer, and the companion is silent when that timer
//! is older than the timeout. While armed, a silent companion, or one that keeps sending
//! heartbeats but no setpoint for the timeout, stops the rotors (disarm, thrust commands zero)
//! and is reported as STATUSTEXT. Both timers restart at arming, so a companion that
//! heartbeats at 2 Hz while disarmed can arm and then has one timeout to send its first
//! setpoint. Disarmed, silence changes nothing (the rotors are already off).
//!
//! With `protocol = "px4"` it keeps PX4's offboard rules instead (docs/px4.md): the
//! heartbeat's custom mode carries PX4's main mode (POSCTL at boot), MAV_CMD_DO_SET_MODE to
//! OFFBOARD is accepted only after a second of setpoints with no gap over 0.5 s, arming only in
//! OFFBOARD, and SET_ATTITUDE_TARGET must be an attitude with THRUST_BODY_SET: PX4's
//! proportional attitude law (`px4_attitude_gain`, as MC_ROLL_P / MC_PITCH_P / MC_YAW_P) with
//! the yaw-rate feed-forward about world z turns it into the body-rate setpoint of the same
//! rate loop. The same silence timeout stops the rotors and leaves OFFBOARD. ODOMETRY is
//! counted, not used (the stand-in's attitude is the true one).
//!
//! No I/O: messages in, messages out, time given as microseconds of a (virtual) clock.

use fahex_core::frames::{body_to_frd, frd_to_body, quat_from_ned_frd};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, HighresImuUpdatedFlags, MavAutopilot, MavCmd, MavModeFlag, MavResult,
    MavSeverity, MavState, MavType, ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA,
    HIGHRES_IMU_DATA, STATUSTEXT_DATA,
};
use mavlink::MavHeader;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::airframe::Airframe;
use crate::mavio::{attitude_quaternion, Msg};
use crate::plant::RigidState;
use crate::rng::Rng;

mod esc;
mod gyro_filter;
use esc::EscTelemetry;
pub use esc::RPM_AT_F_MAX as ESC_RPM_AT_F_MAX;
use gyro_filter::GyroFilter;

/// The companion protocol the low level speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Body rates and body force, arming on command (the firmware's default).
    #[default]
    Fahex,
    /// PX4's OFFBOARD rules and attitude setpoints (docs/px4.md).
    Px4,
}

/// PX4's custom main modes used here (`px4_custom_mode.h`).
const PX4_POSCTL: u8 = 3;
const PX4_OFFBOARD: u8 = 6;

/// Low-level controller settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LowLevelConfig {
    /// MAVLink system id of the vehicle (shared with the companion).
    pub system_id: u8,
    /// MAVLink component id of the low-level controller (1 = autopilot).
    pub component_id: u8,
    /// Rate-loop frequency, Hz.
    pub control_hz: f64,
    /// Proportional gain of the rate loop per body axis, 1/s (angular acceleration per rad/s).
    pub kp: [f64; 3],
    /// Integral gain per body axis, 1/s².
    pub ki: [f64; 3],
    /// Derivative gain per body axis (on the measured rate), dimensionless.
    pub kd: [f64; 3],
    /// Bound on each integrator state, rad. The default, 2 rad, lets the integrators hold
    /// `ki · 2 = 80` rad/s² of angular acceleration, as a flight controller's rate integrators
    /// hold a good share of the full torque (PX4's `MC_*RATE_INT_LIM` defaults to 30 %); on the
    /// default vehicle a 1 cm centre-of-mass offset needs 27 rad/s².
    pub integral_limit_rad: f64,
    /// Companion timeout, s: while armed, no HEARTBEAT or SET_ATTITUDE_TARGET (companion
    /// silent), or no SET_ATTITUDE_TARGET, for longer than this stops the rotors.
    pub companion_timeout_s: f64,
    /// ATTITUDE_QUATERNION and HIGHRES_IMU rate, Hz.
    pub telemetry_hz: f64,
    /// HEARTBEAT rate, Hz.
    pub heartbeat_hz: f64,
    /// Largest accepted commanded body rate, rad/s; larger setpoints are dropped.
    pub max_rate_rad_s: f64,
    /// Gyro noise standard deviation, rad/s.
    pub gyro_noise_rad_s: f64,
    /// Accelerometer noise standard deviation, m/s².
    pub accel_noise_m_s2: f64,
    /// Cut-off of the gyro low-pass, Hz (second-order Butterworth at `control_hz`, as PX4's
    /// `IMU_GYRO_CUTOFF`); the rate loop and the ATTITUDE_QUATERNION / HIGHRES_IMU rates see
    /// the filtered rate. 0 (the default, an ideal gyro path) filters nothing.
    pub gyro_cutoff_hz: f64,
    /// ESC_STATUS rate, Hz (ESC_INFO once a second with it); 0, the default, sends none.
    pub esc_telemetry_hz: f64,
    /// The companion protocol.
    pub protocol: Protocol,
    /// PX4 protocol: attitude gains per body axis (MC_ROLL_P, MC_PITCH_P, MC_YAW_P), 1/s.
    pub px4_attitude_gain: [f64; 3],
}

impl Default for LowLevelConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 1,
            control_hz: 400.0,
            kp: [20.0; 3],
            ki: [40.0; 3],
            kd: [0.0; 3],
            integral_limit_rad: 2.0,
            companion_timeout_s: 0.3,
            telemetry_hz: 200.0,
            heartbeat_hz: 2.0,
            max_rate_rad_s: 20.0,
            gyro_noise_rad_s: 0.0,
            accel_noise_m_s2: 0.0,
            gyro_cutoff_hz: 0.0,
            esc_telemetry_hz: 0.0,
            protocol: Protocol::Fahex,
            px4_attitude_gain: [12.0, 12.0, 4.0],
        }
    }
}

/// Why the failsafe fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeReason {
    /// Neither a HEARTBEAT nor a SET_ATTITUDE_TARGET for the timeout.
    CompanionTimeout,
    /// Heartbeats, but no SET_ATTITUDE_TARGET for the timeout.
    SetpointTimeout,
}

impl FailsafeReason {
    /// The STATUSTEXT reporting it (at most the message's 50 characters).
    pub fn text(self) -> &'static str {
        match self {
            FailsafeReason::CompanionTimeout => "low-level failsafe: companion silent, motors off",
            FailsafeReason::SetpointTimeout => "low-level failsafe: setpoint timeout, motors off",
        }
    }
}

/// Something the low-level controller did that the log should show.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum LowLevelEvent {
    Armed,
    Disarmed,
    Failsafe {
        reason: FailsafeReason,
    },
    /// A SET_ATTITUDE_TARGET with non-finite or out-of-range values was dropped.
    SetpointRejected,
    /// The first setpoint after arming arrived.
    FirstSetpoint,
}

/// The commanded body force and rate (body z-up frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    /// Body force, N.
    pub force: Vector3<f64>,
    /// Body angular velocity, rad/s (PX4 protocol: the attitude law's latest output).
    pub rate: Vector3<f64>,
    /// PX4 protocol: the attitude target (body → world) and the yaw-rate feed-forward about
    /// world z (z up), rad/s.
    pub attitude: Option<(UnitQuaternion<f64>, f64)>,
}

/// The low-level controller.
#[derive(Debug, Clone)]
pub struct LowLevel {
    pub config: LowLevelConfig,
    airframe: Airframe,
    armed: bool,
    setpoint: Setpoint,
    got_setpoint: bool,
    /// Last accepted setpoint while armed (or the arming time), µs.
    last_setpoint_us: u64,
    /// Last companion HEARTBEAT or SET_ATTITUDE_TARGET (or the arming time; boot before the
    /// first), µs.
    last_companion_us: u64,
    integral: Vector3<f64>,
    prev_rate: Option<Vector3<f64>>,
    next_control_us: u64,
    last_control_us: Option<u64>,
    last_gyro: Option<Vector3<f64>>,
    gyro_filter: Option<GyroFilter>,
    esc: EscTelemetry,
    next_telemetry_us: u64,
    next_heartbeat_us: u64,
    output: [f64; 6],
    saturated: bool,
    rng: Rng,
    /// Events since the last `take_events`.
    events: Vec<(u64, LowLevelEvent)>,
    /// Setpoints accepted / rejected so far.
    pub setpoints_accepted: u64,
    pub setpoints_rejected: u64,
    /// PX4 protocol: the main mode, the start of the unbroken setpoint stream and its latest
    /// setpoint (µs), the ODOMETRY messages received and the attitude the law acts on.
    main_mode: u8,
    stream_since_us: Option<u64>,
    last_stream_us: Option<u64>,
    pub odometry_received: u64,
    attitude: Matrix3<f64>,
    px4_thrust_scale_n: [f64; 3],
}

fn period_us(hz: f64) -> u64 {
    if hz > 0.0 && hz.is_finite() {
        ((1e6 / hz).round() as u64).max(1)
    } else {
        u64::MAX / 4
    }
}

fn status(severity: MavSeverity, text: &str) -> Msg {
    Msg::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text.into(),
        ..STATUSTEXT_DATA::default()
    })
}

/// The answer to a command from `to`.
fn ack(command: MavCmd, result: MavResult, to: &MavHeader) -> Msg {
    Msg::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        target_system: to.system_id as u8,
        target_component: to.component_id,
        ..COMMAND_ACK_DATA::default()
    })
}

impl LowLevel {
    pub fn new(config: LowLevelConfig, airframe: Airframe, seed: u64) -> Self {
        let px4_thrust_scale_n = airframe.px4_thrust_scale_n();
        let gyro_filter = GyroFilter::new(config.gyro_cutoff_hz, config.control_hz);
        let esc = EscTelemetry::new(config.esc_telemetry_hz, airframe.structure.f_max);
        Self {
            config,
            airframe,
            armed: false,
            setpoint: Setpoint::default(),
            got_setpoint: false,
            last_setpoint_us: 0,
            last_companion_us: 0,
            integral: Vector3::zeros(),
            prev_rate: None,
            next_control_us: 0,
            last_control_us: None,
            last_gyro: None,
            gyro_filter,
            esc,
            next_telemetry_us: 0,
            next_heartbeat_us: 0,
            output: [0.0; 6],
            saturated: false,
            rng: Rng::new(seed),
            events: Vec::new(),
            setpoints_accepted: 0,
            setpoints_rejected: 0,
            main_mode: PX4_POSCTL,
            stream_since_us: None,
            last_stream_us: None,
            odometry_received: 0,
            attitude: Matrix3::identity(),
            px4_thrust_scale_n,
        }
    }

    fn px4(&self) -> bool {
        self.config.protocol == Protocol::Px4
    }

    /// PX4 protocol: the main mode of the heartbeat's custom mode.
    pub fn main_mode(&self) -> u8 {
        self.main_mode
    }

    /// The attitude the PX4 protocol's attitude law acts on (body → world), before each
    /// [`LowLevel::step`]: the stand-in's estimate is the true attitude.
    pub fn observe_attitude(&mut self, r: &Matrix3<f64>) {
        self.attitude = *r;
    }

    /// Whether the setpoint stream has run a second with no gap over 0.5 s at `now_us`.
    fn stream_proven(&self, now_us: u64) -> bool {
        match (self.stream_since_us, self.last_stream_us) {
            (Some(since), Some(last)) => {
                now_us.saturating_sub(since) >= 1_000_000 && now_us.saturating_sub(last) <= 500_000
            }
            _ => false,
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Rotor thrust commands of the last control step, N.
    pub fn output(&self) -> [f64; 6] {
        self.output
    }

    /// Whether the last allocation clipped a rotor to `[0, f_max]`.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    pub fn setpoint(&self) -> Setpoint {
        self.setpoint
    }

    pub fn take_events(&mut self) -> Vec<(u64, LowLevelEvent)> {
        std::mem::take(&mut self.events)
    }

    fn disarm(&mut self) {
        self.armed = false;
        if self.main_mode == PX4_OFFBOARD {
            self.main_mode = PX4_POSCTL;
        }
        self.output = [0.0; 6];
        self.integral = Vector3::zeros();
        self.got_setpoint = false;
        self.setpoint = Setpoint::default();
    }

    /// Handles one message from the companion link; replies go to `out`.
    pub fn handle(&mut self, now_us: u64, header: &MavHeader, msg: &Msg, out: &mut Vec<Msg>) {
        let own = header.system_id == u32::from(self.config.system_id)
            && header.component_id == self.config.component_id;
        if own {
            return;
        }
        match msg {
            Msg::HEARTBEAT(_) => self.last_companion_us = now_us,
            Msg::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.target_system != 0 && c.target_system != self.config.system_id {
                    return;
                }
                if c.target_component != 0 && c.target_component != self.config.component_id {
                    return;
                }
                let result = if c.param1 == 1.0 && self.px4() && self.main_mode != PX4_OFFBOARD {
                    out.push(status(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Arming denied: switch to OFFBOARD first",
                    ));
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                } else if c.param1 == 1.0 {
                    if !self.armed {
                        self.armed = true;
                        self.integral = Vector3::zeros();
                        self.prev_rate = None;
                        self.got_setpoint = false;
                        // Both silence timers start at arming.
                        self.last_setpoint_us = now_us;
                        self.last_companion_us = now_us;
                        self.events.push((now_us, LowLevelEvent::Armed));
                        self.next_heartbeat_us = now_us;
                        out.push(status(MavSeverity::MAV_SEVERITY_INFO, "low-level: armed"));
                    }
                    MavResult::MAV_RESULT_ACCEPTED
                } else if c.param1 == 0.0 {
                    if self.armed {
                        self.disarm();
                        self.events.push((now_us, LowLevelEvent::Disarmed));
                        self.next_heartbeat_us = now_us;
                        out.push(status(
                            MavSeverity::MAV_SEVERITY_INFO,
                            "low-level: disarmed",
                        ));
                    }
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                };
                out.push(ack(c.command, result, header));
            }
            Msg::COMMAND_LONG(c) => {
                let addressed = (c.target_system == 0 || c.target_system == self.config.system_id)
                    && (c.target_component == 0 || c.target_component == self.config.component_id);
                if addressed {
                    let result = if self.px4() && c.command == MavCmd::MAV_CMD_DO_SET_MODE {
                        if c.param1 == 1.0
                            && c.param2 == f32::from(PX4_OFFBOARD)
                            && self.stream_proven(now_us)
                        {
                            self.main_mode = PX4_OFFBOARD;
                            self.next_heartbeat_us = now_us;
                            MavResult::MAV_RESULT_ACCEPTED
                        } else {
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        }
                    } else {
                        MavResult::MAV_RESULT_UNSUPPORTED
                    };
                    out.push(ack(c.command, result, header));
                }
            }
            Msg::ODOMETRY(o) => {
                let finite = [o.x, o.y, o.z].iter().chain(&o.q).all(|x| x.is_finite());
                if self.px4() && finite {
                    self.odometry_received += 1;
                }
            }
            Msg::SET_ATTITUDE_TARGET(s) => {
                if s.target_system != 0 && s.target_system != self.config.system_id {
                    return;
                }
                // Any setpoint, even one dropped below, shows the companion is alive.
                self.last_companion_us = now_us;
                let rate = frd_to_body(&Vector3::new(
                    f64::from(s.body_roll_rate),
                    f64::from(s.body_pitch_rate),
                    f64::from(s.body_yaw_rate),
                ));
                let tb = s.thrust_body.map(f64::from);
                // The normalisation of the protocol: 6 f_max, or PX4's allocation's.
                let scale = if self.px4() {
                    Vector3::from(self.px4_thrust_scale_n)
                } else {
                    Vector3::repeat(6.0 * self.airframe.f_max)
                };
                let force = frd_to_body(&Vector3::new(tb[0], tb[1], tb[2])).component_mul(&scale);
                // PX4 takes thrust_body as it comes (its scale can put a hover above 1).
                let tb_max = if self.px4() {
                    f64::from(f32::MAX)
                } else {
                    1.0 + 1e-6
                };
                let mut ok = rate.iter().chain(tb.iter()).all(|x| x.is_finite())
                    && rate.amax() <= self.config.max_rate_rad_s
                    && tb.iter().all(|x| x.abs() <= tb_max);
                // PX4 protocol: an attitude (a unit quaternion, not ignored) with 3-D thrust.
                let mut attitude = None;
                if self.px4() {
                    let m = s.type_mask;
                    let q = s.q.map(f64::from);
                    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                    ok &= m
                        .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET)
                        && !m.contains(
                            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                        )
                        && (norm - 1.0).abs() < 1e-3;
                    if ok {
                        let q = quat_from_ned_frd(q);
                        let q = UnitQuaternion::from_quaternion(Quaternion::new(
                            q[0], q[1], q[2], q[3],
                        ));
                        // FRD/NED yaw rate (about down) → about world z (up).
                        attitude = Some((q, -f64::from(s.body_yaw_rate)));
                    }
                }
                if !ok {
                    self.setpoints_rejected += 1;
                    self.events.push((now_us, LowLevelEvent::SetpointRejected));
                    return;
                }
                self.setpoints_accepted += 1;
                if self.px4() {
                    let gap = self
                        .last_stream_us
                        .is_none_or(|l| now_us.saturating_sub(l) > 500_000);
                    if gap {
                        self.stream_since_us = Some(now_us);
                    }
                    self.last_stream_us = Some(now_us);
                }
                if self.armed {
                    if !self.got_setpoint {
                        self.events.push((now_us, LowLevelEvent::FirstSetpoint));
                    }
                    self.got_setpoint = true;
                    self.setpoint = Setpoint {
                        force,
                        rate,
                        attitude,
                    };
                    self.last_setpoint_us = now_us;
                }
            }
            _ => {}
        }
    }

    /// Whether the companion is silent at `now_us`: no HEARTBEAT or SET_ATTITUDE_TARGET for
    /// longer than the timeout (measured from boot before the first, from arming while armed).
    pub fn companion_silent(&self, now_us: u64) -> bool {
        now_us.saturating_sub(self.last_companion_us) > self.timeout_us()
    }

    /// The companion timeout in whole microseconds.
    fn timeout_us(&self) -> u64 {
        let t = self.config.companion_timeout_s * 1e6;
        if t.is_finite() && t >= 0.0 {
            t.round() as u64
        } else {
            0
        }
    }

    /// The failsafe that must fire at `now_us`, if any: armed, and the companion silent or no
    /// setpoint for longer than the timeout.
    fn failsafe_due(&self, now_us: u64) -> Option<FailsafeReason> {
        if !self.armed {
            None
        } else if self.companion_silent(now_us) {
            Some(FailsafeReason::CompanionTimeout)
        } else if now_us.saturating_sub(self.last_setpoint_us) > self.timeout_us() {
            Some(FailsafeReason::SetpointTimeout)
        } else {
            None
        }
    }

    /// Runs the failsafe check and, when due, one rate-loop step on a gyro sample of the true
    /// body rate `true_rate` (rad/s, body frame; the gyro adds its noise). Returns true when a
    /// control step ran.
    pub fn step(&mut self, now_us: u64, true_rate: &Vector3<f64>, out: &mut Vec<Msg>) -> bool {
        if let Some(reason) = self.failsafe_due(now_us) {
            self.disarm();
            self.events
                .push((now_us, LowLevelEvent::Failsafe { reason }));
            // Report the state change in the next heartbeat, now.
            self.next_heartbeat_us = now_us;
            out.push(status(MavSeverity::MAV_SEVERITY_CRITICAL, reason.text()));
        }
        if now_us < self.next_control_us {
            return false;
        }
        let gn = self.config.gyro_noise_rad_s;
        let raw = true_rate + Vector3::from_fn(|_, _| gn * self.rng.normal());
        let sample = match &mut self.gyro_filter {
            Some(f) => f.apply(&raw),
            None => raw,
        };
        self.last_gyro = Some(sample);
        let gyro = &sample;
        let period = period_us(self.config.control_hz);
        self.next_control_us = (now_us / period + 1) * period;
        // The time since the previous step (one period when the plant step divides it).
        let dt = match self.last_control_us.replace(now_us) {
            Some(prev) if now_us > prev => (now_us - prev) as f64 * 1e-6,
            _ => period as f64 * 1e-6,
        };
        if !self.armed || !self.got_setpoint {
            self.output = [0.0; 6];
            self.saturated = false;
            self.prev_rate = Some(*gyro);
            return true;
        }
        if let Some((q_sp, yaw_rate)) = self.setpoint.attitude {
            // PX4's attitude law: the rate setpoint is the gain times the attitude error (the
            // vector part of 2·q_e, q_e = q⁻¹ q_sp, shortest way) plus the yaw-rate
            // feed-forward about world z, seen in the body frame.
            let q = UnitQuaternion::from_matrix(&self.attitude);
            let qe = q.inverse() * q_sp;
            let sign = if qe.w < 0.0 { -1.0 } else { 1.0 };
            let e = qe.imag() * (2.0 * sign);
            let k = self.config.px4_attitude_gain;
            let z_body = self.attitude.transpose() * Vector3::z();
            self.setpoint.rate =
                Vector3::new(k[0] * e.x, k[1] * e.y, k[2] * e.z) + z_body * yaw_rate;
        }
        let c = &self.config;
        let e = self.setpoint.rate - gyro;
        let lim = c.integral_limit_rad;
        self.integral = (self.integral + e * dt).map(|x| x.clamp(-lim, lim));
        let d = match self.prev_rate {
            Some(p) => -(gyro - p) / dt,
            None => Vector3::zeros(),
        };
        self.prev_rate = Some(*gyro);
        let alpha =
            Vector3::from_fn(|i, _| c.kp[i] * e[i] + c.ki[i] * self.integral[i] + c.kd[i] * d[i]);
        let inertia = self.airframe.inertia;
        let tau = inertia * alpha + gyro.cross(&(inertia * gyro));
        let f = self.setpoint.force;
        let w = Vector6::new(f.x, f.y, f.z, tau.x, tau.y, tau.z);
        let (thrusts, report) = self.airframe.allocate_saturating(&w);
        self.output = thrusts;
        self.saturated = !report.is_some_and(|r| r.is_exact());
        true
    }

    /// The thrust each rotor produces now, N (for the ESC telemetry's motor speeds).
    pub fn observe_rotors(&mut self, thrusts: [f64; 6]) {
        self.esc.observe(thrusts);
    }

    /// Appends the telemetry that is due at `now_us` for the true `state` and accelerometer
    /// `specific_force` (body frame, m/s²).
    pub fn telemetry(
        &mut self,
        now_us: u64,
        state: &RigidState,
        specific_force: &Vector3<f64>,
        out: &mut Vec<Msg>,
    ) {
        if now_us >= self.next_heartbeat_us {
            let p = period_us(self.config.heartbeat_hz);
            self.next_heartbeat_us = (now_us / p + 1) * p;
            let mut mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            let (custom_mode, autopilot) = if self.px4() {
                (
                    u32::from(self.main_mode) << 16,
                    MavAutopilot::MAV_AUTOPILOT_PX4,
                )
            } else {
                (0, MavAutopilot::MAV_AUTOPILOT_GENERIC)
            };
            out.push(Msg::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype: MavType::MAV_TYPE_HEXAROTOR,
                autopilot,
                base_mode: mode,
                system_status: if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            }));
        }
        self.esc.emit(now_us, out);
        if now_us >= self.next_telemetry_us {
            let p = period_us(self.config.telemetry_hz);
            self.next_telemetry_us = (now_us / p + 1) * p;
            let an = self.config.accel_noise_m_s2;
            // The rate loop's latest gyro sample (the same sensor), or a fresh one before the
            // first control step.
            let gn = self.config.gyro_noise_rad_s;
            let gyro = match self.last_gyro {
                Some(g) => g,
                None => state.w + Vector3::from_fn(|_, _| gn * self.rng.normal()),
            };
            let acc = specific_force + Vector3::from_fn(|_, _| an * self.rng.normal());
            let rates = body_to_frd(&gyro);
            let acc = body_to_frd(&acc);
            let q = attitude_quaternion(&state.r);
            out.push(Msg::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: (now_us / 1000) as u32,
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
                repr_offset_q: [0.0; 4],
            }));
            out.push(Msg::HIGHRES_IMU(HIGHRES_IMU_DATA {
                time_usec: now_us,
                xacc: acc.x as f32,
                yacc: acc.y as f32,
                zacc: acc.z as f32,
                xgyro: rates.x as f32,
                ygyro: rates.y as f32,
                zgyro: rates.z as f32,
                fields_updated: HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZGYRO,
                ..HIGHRES_IMU_DATA::default()
            }));
        }
    }
}

#[cfg(test)]
mod tests;
