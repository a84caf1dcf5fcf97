//! The flight loop's typed messages: its inputs, what it sends to the low level and the ground
//! stations, and the clock it times the solve with.

use crate::control::Setpoint;
use crate::flightlog::Record;
use crate::mav::frame::RxSnapshot;
use crate::reference::ReferenceRequest;
use fahex_core::failsafe::Mode;

/// A MAVLink sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    pub system_id: u8,
    pub component_id: u8,
}

/// One input, already checked for its link and converted to fahex frames.
///
/// `Tune` carries a copy of the tunable sections (about 600 bytes, the other variants under
/// 100). Inputs move by value through a bounded queue, so that costs 600 bytes a slot (0.6 MB
/// for the shell's 1024 slots) and keeps the parameter path free of the heap: a boxed copy
/// would be freed on the flight loop's thread.
#[allow(clippy::large_enum_variant)]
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
    /// The low-level controller's heartbeat: its arming and its `custom_mode` (PX4: main
    /// mode in bits 16–23).
    LowLevelHeartbeat {
        t_s: f64,
        armed: bool,
        custom_mode: u32,
    },
    /// The low-level controller's answer to one of our commands.
    LowLevelAck {
        t_s: f64,
        command: LowLevelCommand,
        /// MAV_RESULT_ACCEPTED.
        accepted: bool,
        /// The MAV_RESULT value.
        result: u8,
    },
    /// The low level's ESC_STATUS: the motor speeds (rpm) of ESCs `first..first + 4` (ESC `i`
    /// drives rotor `i + 1`).
    LowLevelEscStatus { t_s: f64, first: u8, rpm: [i32; 4] },
    /// The low level's ESC_INFO: the online bits (`online`, bit `j` for ESC `first + j`) and
    /// failure flags (MAVLink ESC_FAILURE_FLAGS) of ESCs `first..first + 4`, of `count`.
    LowLevelEscInfo {
        t_s: f64,
        first: u8,
        count: u8,
        online: u8,
        failure_flags: [u16; 4],
    },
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
    /// A parameter set, validated off the control thread: parameter `index`
    /// ([`crate::params::PARAMS`]) changed, `tunables` all the values now in force.
    Tune {
        index: usize,
        tunables: crate::params::Tunables,
    },
    /// A ground station's command (COMMAND_LONG or COMMAND_INT) other than arm/disarm,
    /// `command` its MAV_CMD id for the COMMAND_ACK.
    Command {
        from: Peer,
        command: u32,
        request: Command,
    },
}

/// What a ground-station command asks for (world frame, z up, SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// NAV_TAKEOFF: climb to this height (world z, m), or the configured one.
    Takeoff { height_m: Option<f64> },
    /// NAV_LAND: descend, detect touchdown, disarm.
    Land,
    /// DO_REPOSITION (and DO_SET_MODE to position): fly to this position, each axis given or
    /// kept (m), yaw about world z given or kept (rad).
    Reposition {
        p: [Option<f64>; 3],
        yaw: Option<f64>,
    },
    /// DO_SET_MODE with this custom mode ([`CustomMode`]).
    SetMode { custom_mode: u32 },
    /// REQUEST_MESSAGE (and the older REQUEST_AUTOPILOT_CAPABILITIES and
    /// REQUEST_PROTOCOL_VERSION): send this message once.
    RequestMessage { id: u32 },
    /// SET_MESSAGE_INTERVAL: stream message `id` every `interval_us` µs (−1: stop, 0: the
    /// default rate).
    SetMessageInterval { id: u32, interval_us: f64 },
    /// A known command with parameters out of their range (answered as denied).
    Malformed,
}

/// The vehicle's custom modes (HEARTBEAT `custom_mode`, docs/ground-station.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CustomMode {
    /// Disarmed, on the ground.
    Standby = 0,
    /// The NMPC holds or flies to the reference.
    Position = 1,
    /// The failsafe's analytic fallback flies.
    Fallback = 2,
    /// Climbing to the take-off height after arming or NAV_TAKEOFF.
    Takeoff = 3,
    /// Descending to touchdown (NAV_LAND); disarms on the ground.
    Land = 4,
}

/// The landed state of EXTENDED_SYS_STATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Landed {
    OnGround,
    Takeoff,
    InAir,
    Landing,
}

/// Sensor and subsystem bits of SYS_STATUS (MAV_SYS_STATUS_SENSOR values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sensors {
    pub present: u32,
    pub enabled: u32,
    pub health: u32,
}

/// A command the companion sends the low-level controller (what a COMMAND_ACK answers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LowLevelCommand {
    /// MAV_CMD_COMPONENT_ARM_DISARM.
    ArmDisarm,
    /// MAV_CMD_DO_SET_MODE (PX4: to OFFBOARD).
    SetMode,
    /// Anything else.
    Other,
}

/// A setpoint for PX4's attitude controller ([`LowLevelMsg::Attitude`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    /// The body rate and force it stands for (what the rate protocol would send).
    pub setpoint: Setpoint,
    /// Attitude target `(w, x, y, z)`, body → world (z up).
    pub q: [f64; 4],
    /// Yaw-rate feed-forward about world z, rad/s.
    pub yaw_rate: f64,
}

/// A message for the low-level controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LowLevelMsg {
    Heartbeat {
        active: bool,
    },
    /// Body rate and body force (body frame).
    Setpoint(Setpoint),
    /// PX4 protocol: attitude target, yaw-rate feed-forward and body force.
    Attitude(AttitudeSetpoint),
    /// Arm (`true`) or disarm.
    Arm(bool),
    /// PX4 protocol: switch to OFFBOARD mode (DO_SET_MODE, custom main mode 6).
    RequestOffboard,
    /// PX4 protocol: a mocap pose for PX4's estimator, captured at `t_s` (s, this clock),
    /// with the estimate's body velocity (m/s) and rate (rad/s). World/body frames (z up).
    Odometry {
        t_s: f64,
        q: [f64; 4],
        p: [f64; 3],
        v_body: [f64; 3],
        omega: [f64; 3],
    },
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
    /// The command is understood but refused (a value out of range, a message not available).
    Denied,
    Unsupported,
}

/// The command id of MAV_CMD_COMPONENT_ARM_DISARM.
pub const CMD_ARM_DISARM: u32 = 400;

/// A message for the ground stations.
#[derive(Debug, Clone, PartialEq)]
pub enum GcsMsg {
    Heartbeat {
        mode: Mode,
        custom_mode: CustomMode,
    },
    /// Attitude `(w, x, y, z)` body → world and body rates (ATTITUDE_QUATERNION).
    Attitude {
        t_s: f64,
        q: [f64; 4],
        omega: [f64; 3],
    },
    /// The same as Euler angles (ATTITUDE).
    AttitudeEuler {
        t_s: f64,
        q: [f64; 4],
        omega: [f64; 3],
    },
    /// World position and velocity (z up; LOCAL_POSITION_NED).
    Position {
        t_s: f64,
        p: [f64; 3],
        v: [f64; 3],
    },
    /// The same on the globe, from the lab origin (GLOBAL_POSITION_INT); yaw about world z.
    GlobalPosition {
        t_s: f64,
        p: [f64; 3],
        v: [f64; 3],
        yaw: f64,
    },
    /// World pose, body velocity and rates (ODOMETRY).
    Odometry {
        t_s: f64,
        p: [f64; 3],
        q: [f64; 4],
        v_body: [f64; 3],
        omega: [f64; 3],
    },
    /// SYS_STATUS; `errors` counts the malformed frames on the ground-station links.
    SysStatus {
        sensors: Sensors,
        errors: u32,
    },
    /// EXTENDED_SYS_STATE.
    ExtendedState {
        landed: Landed,
    },
    /// HOME_POSITION (the world origin).
    Home {
        t_s: f64,
    },
    /// GPS_GLOBAL_ORIGIN (the world origin).
    Origin {
        t_s: f64,
    },
    AutopilotVersion,
    ProtocolVersion,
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
    pub gcs: heapless::Vec<GcsMsg, 64>,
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
    pub(super) fn ll(&mut self, m: LowLevelMsg) {
        if self.low_level.push(m).is_err() {
            self.dropped += 1;
        }
    }
    pub(super) fn gcs(&mut self, m: GcsMsg) {
        if self.gcs.push(m).is_err() {
            self.dropped += 1;
        }
    }
    pub(super) fn log(&mut self, r: Record) {
        if self.log.push(r).is_err() {
            self.dropped += 1;
        }
    }
    pub(super) fn status(&mut self, severity: Severity, text: &str) {
        let mut s = heapless::String::new();
        for c in text.chars() {
            if s.push(c).is_err() {
                break;
            }
        }
        self.gcs(GcsMsg::Status { severity, text: s });
    }
    /// A STATUSTEXT formatted without allocating (cut at 50 characters).
    pub(super) fn status_fmt(&mut self, severity: Severity, args: core::fmt::Arguments) {
        let mut text: heapless::String<50> = heapless::String::new();
        let _ = core::fmt::write(&mut text, args);
        self.gcs(GcsMsg::Status { severity, text });
    }
    /// The setpoint sent to the low-level controller this step, if any.
    pub fn setpoint(&self) -> Option<Setpoint> {
        self.low_level.iter().find_map(|m| match m {
            LowLevelMsg::Setpoint(s) => Some(*s),
            LowLevelMsg::Attitude(a) => Some(a.setpoint),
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
