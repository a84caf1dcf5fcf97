//! PX4 as the low-level controller: its OFFBOARD mode and arming, by PX4's rules
//! (docs/px4.md).
//!
//! PX4 takes external setpoints only in OFFBOARD mode, enters it only after a stream of them
//! (proof of life: at least 1 s at 2 Hz or more) and a MAV_CMD_DO_SET_MODE, and leaves it by
//! itself (lost setpoints, its own failsafes, a pilot's switch). [`Offboard`] turns the flight
//! loop's "arm" and "disarm" into that sequence and tells the failsafe what it needs to know:
//! the low level is *armed for us* only while PX4 is armed **and** in OFFBOARD. So PX4 leaving
//! OFFBOARD or disarming reads as "the low level disarmed itself", and the failsafe disarms
//! the loop without sending PX4 anything: once PX4 has taken over, the companion never fights
//! it (no disarm, no new OFFBOARD request, until the next arming asked for by a ground
//! station).
//!
//! Pure state: the flight loop feeds it PX4's heartbeats and acknowledgements and the
//! setpoints it sent, and forwards what [`Offboard::tick`] and [`Offboard::arm`] return.

/// PX4's custom main mode of OFFBOARD (`PX4_CUSTOM_MAIN_MODE_OFFBOARD`).
pub const PX4_MAIN_MODE_OFFBOARD: u8 = 6;

/// The main mode in a PX4 HEARTBEAT's `custom_mode` (bits 16–23).
pub fn px4_main_mode(custom_mode: u32) -> u8 {
    ((custom_mode >> 16) & 0xff) as u8
}

/// Setpoints further apart than this break the proof-of-life stream, s (PX4 wants ≥ 2 Hz).
const STREAM_GAP_S: f64 = 0.5;

/// What the sequencer asks to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Request {
    /// DO_SET_MODE to OFFBOARD.
    Offboard,
    /// COMPONENT_ARM_DISARM.
    Arm(bool),
}

/// Something to report to the ground stations and the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Notice {
    /// PX4 is armed in OFFBOARD: the companion flies.
    InControl,
    /// PX4 left OFFBOARD for this main mode while armed: it flies by itself now.
    LeftOffboard { main_mode: u8 },
    /// PX4 disarmed while we flew.
    Disarmed,
    /// PX4 refused the switch to OFFBOARD (MAV_RESULT).
    ModeRejected { result: u8 },
    /// PX4 refused to arm (MAV_RESULT).
    ArmRejected { result: u8 },
}

/// The sequencer's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffboardConfig {
    /// Setpoints stream at least this long before OFFBOARD is requested, s.
    pub proof_of_life_s: f64,
    /// Period of a request PX4 has not yet carried out, s.
    pub resend_s: f64,
}

/// PX4's OFFBOARD and arming sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offboard {
    cfg: OffboardConfig,
    /// PX4's arming and OFFBOARD as last reported (heartbeat or accepted command).
    armed: Option<bool>,
    offboard: Option<bool>,
    /// Start of the unbroken setpoint stream and its last setpoint, s.
    stream_since_s: Option<f64>,
    last_setpoint_s: Option<f64>,
    /// A ground station asked to arm and the loop has not disarmed since.
    want_armed: bool,
    /// PX4 was armed in OFFBOARD since that arming.
    in_control: bool,
    mode_sent_s: f64,
    arm_sent_s: f64,
    /// Rejections already reported since the arming (each is reported once).
    mode_rejection_reported: bool,
    arm_rejection_reported: bool,
}

impl Offboard {
    pub fn new(cfg: OffboardConfig) -> Self {
        Self {
            cfg,
            armed: None,
            offboard: None,
            stream_since_s: None,
            last_setpoint_s: None,
            want_armed: false,
            in_control: false,
            mode_sent_s: f64::NEG_INFINITY,
            arm_sent_s: f64::NEG_INFINITY,
            mode_rejection_reported: false,
            arm_rejection_reported: false,
        }
    }

    /// Whether PX4 is armed in OFFBOARD: the arming state the failsafe sees.
    pub fn armed_for_us(&self) -> bool {
        self.armed == Some(true) && self.offboard == Some(true)
    }

    /// Whether PX4 reported OFFBOARD.
    pub fn in_offboard(&self) -> bool {
        self.offboard == Some(true)
    }

    /// A setpoint went to PX4 at `now_s`.
    pub fn on_setpoint(&mut self, now_s: f64) {
        if !now_s.is_finite() {
            return;
        }
        match self.last_setpoint_s {
            Some(last) if now_s - last <= STREAM_GAP_S && now_s >= last => {}
            _ => self.stream_since_s = Some(now_s),
        }
        self.last_setpoint_s = Some(now_s);
    }

    /// Whether the setpoint stream has proved itself at `now_s`.
    pub fn proof_of_life(&self, now_s: f64) -> bool {
        match (self.stream_since_s, self.last_setpoint_s) {
            (Some(since), Some(last)) => {
                now_s - since >= self.cfg.proof_of_life_s && now_s - last <= STREAM_GAP_S
            }
            _ => false,
        }
    }

    /// A PX4 HEARTBEAT.
    pub fn on_heartbeat(&mut self, armed: bool, custom_mode: u32) -> Option<Px4Notice> {
        let main_mode = px4_main_mode(custom_mode);
        self.armed = Some(armed);
        self.offboard = Some(main_mode == PX4_MAIN_MODE_OFFBOARD);
        self.check_control(main_mode)
    }

    /// PX4's COMMAND_ACK of a mode switch (`mode == true`) or an arming.
    pub fn on_ack(&mut self, mode: bool, accepted: bool, result: u8) -> Option<Px4Notice> {
        if mode {
            if accepted {
                self.offboard = Some(true);
                // The arming may go out at once.
                self.arm_sent_s = f64::NEG_INFINITY;
            } else if self.want_armed && !self.mode_rejection_reported {
                // Given up: PX4 said why (its own STATUSTEXT); asking again is fighting it.
                self.mode_rejection_reported = true;
                self.want_armed = false;
                return Some(Px4Notice::ModeRejected { result });
            }
        } else if accepted {
            // Only an arming while we want one is taken as armed (a disarm's ack is left to
            // the heartbeat).
            if self.want_armed {
                self.armed = Some(true);
            }
        } else if self.want_armed && !self.arm_rejection_reported {
            self.arm_rejection_reported = true;
            self.want_armed = false;
            return Some(Px4Notice::ArmRejected { result });
        }
        if self.want_armed && self.armed_for_us() && !self.in_control {
            self.in_control = true;
            return Some(Px4Notice::InControl);
        }
        None
    }

    fn check_control(&mut self, main_mode: u8) -> Option<Px4Notice> {
        if self.in_control && !self.armed_for_us() {
            self.in_control = false;
            self.want_armed = false;
            return Some(if self.armed == Some(true) {
                Px4Notice::LeftOffboard { main_mode }
            } else {
                Px4Notice::Disarmed
            });
        }
        if self.want_armed && self.armed_for_us() && !self.in_control {
            self.in_control = true;
            return Some(Px4Notice::InControl);
        }
        None
    }

    /// The flight loop arms (`true`) or disarms at `now_s`. An arming is carried out by
    /// [`Offboard::tick`] and given up at PX4's first refusal (of the mode or of the arming);
    /// a disarm goes to PX4 only while PX4 may be armed in OFFBOARD (or has not said): in any
    /// other mode PX4 flies by itself and is left alone.
    pub fn arm(&mut self, now_s: f64, arm: bool) -> Option<Px4Request> {
        if arm {
            if !self.want_armed {
                self.want_armed = true;
                self.mode_rejection_reported = false;
                self.arm_rejection_reported = false;
                self.mode_sent_s = f64::NEG_INFINITY;
                self.arm_sent_s = f64::NEG_INFINITY;
            }
            return self.tick(now_s);
        }
        self.want_armed = false;
        self.in_control = false;
        (self.offboard != Some(false) && self.armed != Some(false))
            .then_some(Px4Request::Arm(false))
    }

    /// The next step of an arming at `now_s`: OFFBOARD once the stream has proved itself,
    /// then the arm command, each sent again every `resend_s` until PX4 reports it done.
    pub fn tick(&mut self, now_s: f64) -> Option<Px4Request> {
        if !self.want_armed || self.in_control {
            return None;
        }
        if self.offboard != Some(true) {
            if self.proof_of_life(now_s) && now_s - self.mode_sent_s >= self.cfg.resend_s {
                self.mode_sent_s = now_s;
                return Some(Px4Request::Offboard);
            }
            return None;
        }
        if self.armed != Some(true) && now_s - self.arm_sent_s >= self.cfg.resend_s {
            self.arm_sent_s = now_s;
            return Some(Px4Request::Arm(true));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OFFBOARD: u32 = (PX4_MAIN_MODE_OFFBOARD as u32) << 16;
    /// PX4's POSCTL main mode (3).
    const POSCTL: u32 = 3 << 16;

    fn seq() -> Offboard {
        Offboard::new(OffboardConfig {
            proof_of_life_s: 1.0,
            resend_s: 0.25,
        })
    }

    /// Streams setpoints at `hz` from `t0` to `t1` and returns the first request of an arming
    /// asked for at `t_arm`, with its time.
    fn stream_and_arm(o: &mut Offboard, hz: f64, t1: f64, t_arm: f64) -> Option<(f64, Px4Request)> {
        let mut first = None;
        let mut armed = false;
        let mut t = 0.0;
        while t <= t1 {
            o.on_setpoint(t);
            let r = if !armed && t >= t_arm {
                armed = true;
                o.arm(t, true)
            } else {
                o.tick(t)
            };
            if first.is_none() {
                first = r.map(|r| (t, r));
            }
            t += 1.0 / hz;
        }
        first
    }

    #[test]
    fn offboard_is_requested_only_after_one_second_of_setpoints() {
        // Arming asked for 0.2 s into the stream: the request waits for the full second.
        let mut o = seq();
        let (t, r) = stream_and_arm(&mut o, 20.0, 2.0, 0.2).unwrap();
        assert_eq!(r, Px4Request::Offboard);
        assert!((1.0..1.06).contains(&t), "requested at {t}");
        // At 1 Hz the stream never proves itself.
        let mut slow = seq();
        assert_eq!(stream_and_arm(&mut slow, 1.0, 5.0, 0.0), None);
        // A gap restarts the second.
        let mut o = seq();
        for k in 0..20 {
            o.on_setpoint(k as f64 * 0.05);
        }
        o.on_setpoint(1.6);
        assert!(!o.proof_of_life(1.6));
        o.on_setpoint(2.6 - 0.45);
        o.on_setpoint(2.6);
        assert!(!o.proof_of_life(2.6), "the stream broke at 0.95..1.6");
    }

    #[test]
    fn the_arm_follows_the_accepted_mode_switch_and_control_is_reported_once() {
        let mut o = seq();
        for k in 0..=30 {
            o.on_setpoint(k as f64 * 0.05);
        }
        assert_eq!(o.arm(1.5, true), Some(Px4Request::Offboard));
        // Not repeated before resend_s.
        assert_eq!(o.tick(1.6), None);
        assert_eq!(o.tick(1.75), Some(Px4Request::Offboard));
        assert_eq!(o.on_ack(true, true, 0), None);
        assert!(o.in_offboard() && !o.armed_for_us());
        assert_eq!(o.tick(1.76), Some(Px4Request::Arm(true)));
        assert_eq!(o.tick(1.8), None);
        assert_eq!(o.on_ack(false, true, 0), Some(Px4Notice::InControl));
        assert!(o.armed_for_us());
        assert_eq!(o.on_heartbeat(true, OFFBOARD), None);
        assert_eq!(o.tick(3.0), None);
    }

    #[test]
    fn px4_leaving_offboard_or_disarming_is_reported_and_not_fought() {
        let mut o = seq();
        for k in 0..=30 {
            o.on_setpoint(k as f64 * 0.05);
        }
        o.arm(1.5, true);
        o.on_heartbeat(false, OFFBOARD);
        o.tick(1.6);
        assert_eq!(o.on_heartbeat(true, OFFBOARD), Some(Px4Notice::InControl));
        // A pilot (or PX4's failsafe) switches to POSCTL.
        assert_eq!(
            o.on_heartbeat(true, POSCTL),
            Some(Px4Notice::LeftOffboard { main_mode: 3 })
        );
        assert!(!o.armed_for_us());
        // The loop disarms in turn: nothing goes to PX4, and nothing is requested after.
        assert_eq!(o.arm(2.0, false), None);
        for k in 0..40 {
            o.on_setpoint(2.0 + k as f64 * 0.05);
            assert_eq!(o.tick(2.0 + k as f64 * 0.05), None);
        }
        // PX4 disarming by itself.
        let mut o = seq();
        for k in 0..=30 {
            o.on_setpoint(k as f64 * 0.05);
        }
        o.arm(1.5, true);
        o.on_heartbeat(true, OFFBOARD);
        assert_eq!(o.on_heartbeat(false, OFFBOARD), Some(Px4Notice::Disarmed));
        // PX4 is disarmed already: the loop's disarm has nothing to send.
        assert_eq!(o.arm(2.0, false), None);
    }

    #[test]
    fn a_rejected_arm_is_reported_once_and_given_up() {
        let mut o = seq();
        for k in 0..=30 {
            o.on_setpoint(k as f64 * 0.05);
        }
        o.arm(1.5, true);
        o.on_ack(true, true, 0);
        assert_eq!(o.tick(1.5), Some(Px4Request::Arm(true)));
        // MAV_RESULT_DENIED = 2.
        assert_eq!(
            o.on_ack(false, false, 2),
            Some(Px4Notice::ArmRejected { result: 2 })
        );
        assert_eq!(o.on_ack(false, false, 2), None);
        assert_eq!(o.tick(1.75), None, "no retry");
        assert!(!o.armed_for_us());
        // The loop disarms in turn: PX4 is not armed, nothing to send. The next arming of a
        // ground station starts over (PX4 is in OFFBOARD already: the arm goes out at once).
        o.on_heartbeat(false, OFFBOARD);
        assert_eq!(o.arm(2.0, false), None);
        assert_eq!(o.arm(3.0, true), Some(Px4Request::Arm(true)));
        // A rejected mode switch is reported in the same way.
        let mut o = seq();
        for k in 0..=30 {
            o.on_setpoint(k as f64 * 0.05);
        }
        o.arm(1.5, true);
        assert_eq!(
            o.on_ack(true, false, 1),
            Some(Px4Notice::ModeRejected { result: 1 })
        );
        assert_eq!(o.tick(2.0), None, "no retry");
    }

    #[test]
    fn a_disarm_goes_out_while_px4_is_in_offboard_or_silent() {
        let mut o = seq();
        assert_eq!(o.arm(0.0, false), Some(Px4Request::Arm(false)));
        o.on_heartbeat(true, OFFBOARD);
        assert_eq!(o.arm(0.0, false), Some(Px4Request::Arm(false)));
        o.on_heartbeat(true, POSCTL);
        assert_eq!(o.arm(0.0, false), None);
    }
}
