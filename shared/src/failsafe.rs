//! The companion computer's failsafe state machine (section 3.4.1 made explicit).
//!
//! Named conditions (mocap lost, invalid input, solver failure, low-level link lost, deadline
//! overrun) map to configured actions (fall back to the analytic controller, or disarm). The
//! machine is evaluated once per control period with a plain [`Health`] snapshot and returns
//! the [`Mode`] that period must run plus, at every transition, an [`Event`] to report as
//! STATUSTEXT. It owns no clock and does no I/O.
//!
//! It also keeps the low-level controller's arming in line with the mode
//! ([`Failsafe::low_level`]): the arm or disarm command is repeated until the low level reports
//! it, an arming it does not confirm in time is disarmed, and so is a low level that stopped
//! its rotors by itself.

/// What the flight loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "config", derive(serde::Serialize, serde::Deserialize))]
pub enum Mode {
    /// Motors off, waiting for an arm request.
    Disarmed,
    /// The NMPC flies the vehicle.
    Nominal,
    /// The analytic fallback controller flies the vehicle, for the given cause.
    Fallback(Cause),
}

/// A named failure condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "config", derive(serde::Serialize, serde::Deserialize))]
pub enum Cause {
    /// The newest mocap pose is older than the timeout, or there is none.
    MocapLost,
    /// An input (pose, rates, reference) was non-finite, non-unit or absurd.
    InvalidInput,
    /// The NMPC returned a failure status or a non-finite command.
    SolverFailure,
    /// No heartbeat from the low-level controller within its timeout.
    LowLevelLost,
    /// The fallback ran longer than allowed.
    FallbackExpired,
    /// A ground station asked for it.
    Commanded,
    /// The tilt stayed beyond its limit for the configured time (flipped or crashed).
    Flip,
    /// The estimated external force is beyond what the rotors can be asked to oppose.
    DisturbanceLimit,
}

/// What to do when a condition occurs (`"fallback"` or `"disarm"` in configuration files).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(
    feature = "config",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema),
    serde(rename_all = "lowercase")
)]
pub enum Action {
    /// Switch to the analytic fallback controller.
    Fallback,
    /// Stop the motors.
    Disarm,
}

/// Timeouts (s) and actions of the failsafe; the `[failsafe]` table of the firmware's
/// configuration file. Field names carry their units.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "config",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema),
    serde(deny_unknown_fields, default)
)]
pub struct FailsafeConfig {
    /// Mocap pose age beyond which the pose is lost, s (default 0.2).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub mocap_timeout_s: f64,
    /// Silence of the low-level link (no valid frame) that counts as lost, s (default 0.5).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub low_level_timeout_s: f64,
    pub on_mocap_lost: Action,
    pub on_invalid_input: Action,
    pub on_solver_failure: Action,
    /// Longest time in fallback before disarming, s (default 3).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub fallback_max_s: f64,
    /// Healthy time needed to return from fallback to the NMPC, s (default 0.5; 0: never),
    /// counted in [`Failsafe::update`] periods.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::non_negative))]
    pub recover_after_s: f64,
    /// How long the low-level controller has to report armed after an arming before the
    /// vehicle is disarmed, s (default 1; the firmware raises it to PX4's proof of life + 2 s
    /// with the PX4 protocol).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub arm_confirm_timeout_s: f64,
    /// Spacing of the repeated arm (or disarm) command until the low-level controller reports
    /// it, s (default 0.2).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub arm_resend_s: f64,
    /// Tilt (angle between body z and world z) beyond which the vehicle is flipping or has
    /// crashed, rad (default 1).
    #[cfg_attr(feature = "config", schemars(extend("exclusiveMinimum" = 0), range(max = core::f64::consts::PI)))]
    pub max_tilt_rad: f64,
    /// How long the tilt may stay beyond `max_tilt_rad` before the motors stop, s (default
    /// 0.2).
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::non_negative))]
    pub tilt_time_s: f64,
    /// What an estimated external force beyond the observer's limit does.
    pub on_disturbance_fault: Action,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            mocap_timeout_s: crate::estimator::MOCAP_TIMEOUT_S,
            low_level_timeout_s: 0.5,
            on_mocap_lost: Action::Fallback,
            on_invalid_input: Action::Fallback,
            on_solver_failure: Action::Fallback,
            fallback_max_s: 3.0,
            recover_after_s: 0.5,
            arm_confirm_timeout_s: 1.0,
            arm_resend_s: 0.2,
            max_tilt_rad: 1.0,
            tilt_time_s: 0.2,
            on_disturbance_fault: Action::Fallback,
        }
    }
}

impl FailsafeConfig {
    /// `recover_after_s` as a number of update periods of `period_s` (0: never).
    fn recover_periods(&self, period_s: f64) -> u32 {
        if self.recover_after_s > 0.0 && period_s > 0.0 && self.recover_after_s.is_finite() {
            // The small margin keeps an exact multiple (0.5 s of 0.01 s) from rounding up.
            libm::ceil(self.recover_after_s / period_s - 1e-9).clamp(1.0, u32::MAX as f64) as u32
        } else {
            0
        }
    }
}

/// The health of everything the loop depends on, sampled once per period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Health {
    /// Current time, s.
    pub now_s: f64,
    /// Age of the newest mocap pose, s (`None`: never received).
    pub mocap_age_s: Option<f64>,
    /// Age of the newest low-level heartbeat, s (`None`: never received).
    pub low_level_age_s: Option<f64>,
    /// Whether this period's inputs passed validation.
    pub inputs_valid: bool,
    /// Whether this period's NMPC solve succeeded with a finite command (true when not run).
    pub solver_ok: bool,
    /// Whether the previous period overran its deadline.
    pub deadline_overrun: bool,
    /// Tilt of the estimated attitude, rad (`None`: no attitude known).
    pub tilt_rad: Option<f64>,
    /// Whether the force observer reports an estimate beyond its limit.
    pub disturbance_fault: bool,
}

impl Health {
    fn mocap_fresh(&self, cfg: &FailsafeConfig) -> bool {
        matches!(self.mocap_age_s, Some(a) if a <= cfg.mocap_timeout_s)
    }

    fn low_level_alive(&self, cfg: &FailsafeConfig) -> bool {
        matches!(self.low_level_age_s, Some(a) if a <= cfg.low_level_timeout_s)
    }
}

/// A request from a ground station, applied at the next evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    Arm,
    Disarm,
}

/// A mode change (or a refused request) to report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    pub from: Mode,
    pub to: Mode,
    pub cause: Option<Cause>,
    /// Set when an arm request was refused (the mode did not change).
    pub refused: bool,
}

impl Event {
    /// A one-line human description for STATUSTEXT (at most 50 characters).
    pub fn text(&self) -> &'static str {
        if self.refused {
            return match self.cause {
                Some(Cause::MocapLost) => "arm refused: no fresh mocap pose",
                Some(Cause::LowLevelLost) => "arm refused: low-level link down",
                Some(Cause::InvalidInput) => "arm refused: invalid input",
                Some(Cause::Flip) => "arm refused: tilted beyond limit",
                _ => "arm refused",
            };
        }
        match (self.to, self.cause) {
            (Mode::Nominal, None) if self.from == Mode::Disarmed => "armed: NMPC active",
            (Mode::Nominal, _) => "recovered: NMPC active",
            (Mode::Fallback(Cause::MocapLost), _) => "failsafe: mocap lost, fallback",
            (Mode::Fallback(Cause::InvalidInput), _) => "failsafe: invalid input, fallback",
            (Mode::Fallback(Cause::SolverFailure), _) => "failsafe: solver failure, fallback",
            (Mode::Fallback(Cause::DisturbanceLimit), _) => {
                "failsafe: force beyond limits, fallback"
            }
            (Mode::Fallback(_), _) => "failsafe: fallback",
            (Mode::Disarmed, Some(Cause::MocapLost)) => "failsafe: mocap lost, disarmed",
            (Mode::Disarmed, Some(Cause::InvalidInput)) => "failsafe: invalid input, disarmed",
            (Mode::Disarmed, Some(Cause::SolverFailure)) => "failsafe: solver failure, disarmed",
            (Mode::Disarmed, Some(Cause::LowLevelLost)) => "failsafe: low-level lost, disarmed",
            (Mode::Disarmed, Some(Cause::FallbackExpired)) => {
                "failsafe: fallback expired, disarmed"
            }
            (Mode::Disarmed, Some(Cause::Flip)) => "failsafe: tilt beyond limit, disarmed",
            (Mode::Disarmed, Some(Cause::DisturbanceLimit)) => {
                "failsafe: force beyond limits, disarmed"
            }
            (Mode::Disarmed, _) => "disarmed",
        }
    }
}

/// What [`Failsafe::low_level`] asks the flight loop to do or report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LowLevelAction {
    /// Send the arm (`true`) or disarm (`false`) command again: the low level has not taken it.
    Resend(bool),
    /// The low level stopped its rotors by itself (its own failsafe); a disarm is queued.
    DisarmedItself,
    /// The low level did not report armed within `arm_confirm_timeout_s`; a disarm is queued.
    NotArmed,
}

/// The low-level controller's arming, as the failsafe keeps it in line with the mode.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LowLevelArming {
    /// Its last reported state (`None`: no report yet).
    reported: Option<bool>,
    /// Whether it has reported armed since this arming.
    confirmed: bool,
    /// When the arming it must confirm began, s (`None`: none to confirm any more).
    arming_since_s: Option<f64>,
    /// When the arm and the disarm command were last sent, s.
    arm_sent_s: f64,
    disarm_sent_s: f64,
}

/// Counters for telemetry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FailsafeCounters {
    pub deadline_overruns: u32,
    pub fallbacks: u32,
    pub failsafe_disarms: u32,
    pub refused_arms: u32,
}

/// The failsafe state machine.
#[derive(Debug, Clone)]
pub struct Failsafe {
    cfg: FailsafeConfig,
    /// The update period, s.
    period_s: f64,
    mode: Mode,
    fallback_since_s: f64,
    healthy_periods: u32,
    pending: Option<Request>,
    /// Since when the tilt has been beyond its limit, s.
    tilted_since_s: Option<f64>,
    /// Since when the tilt has been back within its limit, s.
    level_since_s: Option<f64>,
    low_level: LowLevelArming,
    counters: FailsafeCounters,
}

impl Failsafe {
    /// The machine for `cfg`, updated every `period_s` seconds (the estimator's period).
    pub fn new(cfg: FailsafeConfig, period_s: f64) -> Self {
        Self {
            cfg,
            period_s,
            mode: Mode::Disarmed,
            fallback_since_s: 0.0,
            healthy_periods: 0,
            pending: None,
            tilted_since_s: None,
            level_since_s: None,
            low_level: LowLevelArming {
                reported: None,
                confirmed: false,
                arming_since_s: None,
                arm_sent_s: f64::NEG_INFINITY,
                disarm_sent_s: f64::NEG_INFINITY,
            },
            counters: FailsafeCounters::default(),
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The timeouts and actions in force.
    pub fn config(&self) -> FailsafeConfig {
        self.cfg
    }

    /// New timeouts and actions, from the next [`Failsafe::update`] on.
    pub fn set_config(&mut self, cfg: FailsafeConfig) {
        self.cfg = cfg;
    }

    pub fn counters(&self) -> FailsafeCounters {
        self.counters
    }

    /// Queues an arm or disarm request for the next [`Failsafe::update`].
    pub fn request(&mut self, r: Request) {
        self.pending = Some(r);
    }

    /// The low-level controller reported its arming state (`true`: armed).
    pub fn on_low_level_armed(&mut self, armed: bool) {
        self.low_level.reported = Some(armed);
    }

    /// Keeps the low-level controller's arming in line with the mode at `now_s` (s), after
    /// [`Failsafe::update`]: while disarmed, the disarm command is repeated every
    /// `arm_resend_s` while it reports armed; while armed, the arm command is repeated until it
    /// reports armed, and a disarm is queued (for the next update) when it does not within
    /// `arm_confirm_timeout_s` of the arming or when it reports disarmed after that.
    pub fn low_level(&mut self, now_s: f64) -> Option<LowLevelAction> {
        let ll = &mut self.low_level;
        if self.mode == Mode::Disarmed {
            if ll.reported == Some(true) && now_s - ll.disarm_sent_s >= self.cfg.arm_resend_s {
                ll.disarm_sent_s = now_s;
                return Some(LowLevelAction::Resend(false));
            }
            return None;
        }
        match ll.reported {
            Some(true) => {
                ll.confirmed = true;
                None
            }
            _ if ll.confirmed => {
                ll.confirmed = false;
                self.pending = Some(Request::Disarm);
                Some(LowLevelAction::DisarmedItself)
            }
            _ => {
                let since = ll.arming_since_s.map_or(0.0, |t| now_s - t);
                if since > self.cfg.arm_confirm_timeout_s {
                    ll.arming_since_s = None;
                    self.pending = Some(Request::Disarm);
                    Some(LowLevelAction::NotArmed)
                } else if now_s - ll.arm_sent_s >= self.cfg.arm_resend_s {
                    ll.arm_sent_s = now_s;
                    Some(LowLevelAction::Resend(true))
                } else {
                    None
                }
            }
        }
    }

    fn first_fault(&self, h: &Health) -> Option<(Cause, Action)> {
        if !h.low_level_alive(&self.cfg) {
            return Some((Cause::LowLevelLost, Action::Disarm));
        }
        let beyond_now = self.level_since_s.is_none();
        if beyond_now
            && matches!(self.tilted_since_s, Some(t0) if h.now_s - t0 >= self.cfg.tilt_time_s)
        {
            return Some((Cause::Flip, Action::Disarm));
        }
        if !h.mocap_fresh(&self.cfg) {
            return Some((Cause::MocapLost, self.cfg.on_mocap_lost));
        }
        if !h.inputs_valid {
            return Some((Cause::InvalidInput, self.cfg.on_invalid_input));
        }
        if !h.solver_ok {
            return Some((Cause::SolverFailure, self.cfg.on_solver_failure));
        }
        if h.disturbance_fault {
            return Some((Cause::DisturbanceLimit, self.cfg.on_disturbance_fault));
        }
        None
    }

    fn go(&mut self, to: Mode, cause: Option<Cause>, now_s: f64) -> Option<Event> {
        let from = self.mode;
        if from == to {
            return None;
        }
        match to {
            Mode::Fallback(_) => {
                self.counters.fallbacks = self.counters.fallbacks.saturating_add(1);
                if !matches!(from, Mode::Fallback(_)) {
                    self.fallback_since_s = now_s;
                }
            }
            Mode::Disarmed if cause.is_some() && cause != Some(Cause::Commanded) => {
                self.counters.failsafe_disarms = self.counters.failsafe_disarms.saturating_add(1);
            }
            _ => {}
        }
        match (from, to) {
            (Mode::Disarmed, Mode::Nominal) => {
                // The arm command goes out with this event.
                let ll = &mut self.low_level;
                ll.confirmed = ll.reported == Some(true);
                ll.arming_since_s = Some(now_s);
                ll.arm_sent_s = now_s;
            }
            (_, Mode::Disarmed) => {
                self.low_level.arming_since_s = None;
                self.low_level.disarm_sent_s = now_s;
            }
            _ => {}
        }
        self.mode = to;
        self.healthy_periods = 0;
        Some(Event {
            from,
            to,
            cause,
            refused: false,
        })
    }

    /// Evaluates one control period. Returns the mode to run now and the event to report, if
    /// any. A non-finite `now_s` counts as invalid input.
    pub fn update(&mut self, h: &Health) -> (Mode, Option<Event>) {
        let mut h = *h;
        if !h.now_s.is_finite() {
            h.inputs_valid = false;
        }
        if h.deadline_overrun {
            self.counters.deadline_overruns = self.counters.deadline_overruns.saturating_add(1);
        }
        // A tilt beyond the limit (or a non-finite one) starts the flip timer; only a tilt
        // back within the limit for as long stops it (a tumbling vehicle passes upright now
        // and then); without an attitude the timer keeps its state.
        match h.tilt_rad {
            Some(t) if t.is_nan() || t > self.cfg.max_tilt_rad => {
                self.tilted_since_s.get_or_insert(h.now_s);
                self.level_since_s = None;
            }
            Some(_) => {
                let since = *self.level_since_s.get_or_insert(h.now_s);
                if h.now_s - since >= self.cfg.tilt_time_s {
                    self.tilted_since_s = None;
                }
            }
            None => {}
        }
        if self.mode == Mode::Disarmed {
            self.tilted_since_s = None;
        }
        let mut fault = self.first_fault(&h);
        let tilted = matches!(h.tilt_rad, Some(t) if t.is_nan() || t > self.cfg.max_tilt_rad);
        if self.mode == Mode::Disarmed && tilted && fault.is_none() {
            // Never arm a vehicle lying on its side or upside down.
            fault = Some((Cause::Flip, Action::Disarm));
        }
        let event = match (self.pending.take(), self.mode) {
            (Some(Request::Disarm), m) if m != Mode::Disarmed => {
                self.go(Mode::Disarmed, Some(Cause::Commanded), h.now_s)
            }
            (Some(Request::Arm), Mode::Disarmed) => match fault {
                // Arming needs a fresh pose, a live low-level link, valid inputs and a level
                // vehicle; a solver failure at arming time is handled like any other period's,
                // and arming resets the force observer.
                Some((c, _)) if c != Cause::SolverFailure && c != Cause::DisturbanceLimit => {
                    self.counters.refused_arms = self.counters.refused_arms.saturating_add(1);
                    Some(Event {
                        from: Mode::Disarmed,
                        to: Mode::Disarmed,
                        cause: Some(c),
                        refused: true,
                    })
                }
                _ => self.go(Mode::Nominal, None, h.now_s),
            },
            _ => None,
        };
        if event.is_some() {
            return (self.mode, event);
        }
        let event = match (self.mode, fault) {
            (Mode::Disarmed, _) => None,
            (_, Some((c, Action::Disarm))) => self.go(Mode::Disarmed, Some(c), h.now_s),
            (Mode::Nominal, Some((c, Action::Fallback))) => {
                self.go(Mode::Fallback(c), Some(c), h.now_s)
            }
            (Mode::Nominal, None) => None,
            (Mode::Fallback(cur), f) => {
                if h.now_s - self.fallback_since_s > self.cfg.fallback_max_s {
                    self.go(Mode::Disarmed, Some(Cause::FallbackExpired), h.now_s)
                } else if let Some((c, _)) = f {
                    self.healthy_periods = 0;
                    if c != cur {
                        self.go(Mode::Fallback(c), Some(c), h.now_s)
                    } else {
                        None
                    }
                } else {
                    self.healthy_periods = self.healthy_periods.saturating_add(1);
                    let needed = self.cfg.recover_periods(self.period_s);
                    if needed > 0 && self.healthy_periods >= needed {
                        self.go(Mode::Nominal, None, h.now_s)
                    } else {
                        None
                    }
                }
            }
        };
        (self.mode, event)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The update period of these tests, s: the default 0.5 s recovery is 10 periods.
    const PERIOD_S: f64 = 0.05;

    fn healthy(now: f64) -> Health {
        Health {
            now_s: now,
            mocap_age_s: Some(0.01),
            low_level_age_s: Some(0.01),
            inputs_valid: true,
            solver_ok: true,
            deadline_overrun: false,
            tilt_rad: Some(0.0),
            disturbance_fault: false,
        }
    }

    fn armed() -> Failsafe {
        let mut f = Failsafe::new(FailsafeConfig::default(), PERIOD_S);
        f.request(Request::Arm);
        assert_eq!(f.update(&healthy(0.0)).0, Mode::Nominal);
        f
    }

    #[test]
    fn arms_only_with_fresh_pose_and_live_link() {
        let mut f = Failsafe::new(FailsafeConfig::default(), PERIOD_S);
        f.request(Request::Arm);
        let (m, e) = f.update(&Health {
            mocap_age_s: None,
            ..healthy(0.0)
        });
        assert_eq!(m, Mode::Disarmed);
        let e = e.unwrap();
        assert!(e.refused);
        assert_eq!(e.text(), "arm refused: no fresh mocap pose");
        f.request(Request::Arm);
        let (m, e) = f.update(&Health {
            low_level_age_s: Some(2.0),
            ..healthy(0.1)
        });
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().cause, Some(Cause::LowLevelLost));
        assert_eq!(f.counters().refused_arms, 2);
        f.request(Request::Arm);
        let (m, e) = f.update(&healthy(0.2));
        assert_eq!(m, Mode::Nominal);
        assert_eq!(e.unwrap().text(), "armed: NMPC active");
    }

    #[test]
    fn mocap_loss_falls_back_then_recovers() {
        let mut f = armed();
        let lost = Health {
            mocap_age_s: Some(0.25),
            ..healthy(1.0)
        };
        let (m, e) = f.update(&lost);
        assert_eq!(m, Mode::Fallback(Cause::MocapLost));
        assert_eq!(e.unwrap().text(), "failsafe: mocap lost, fallback");
        // Nine healthy periods are not enough, the tenth recovers.
        for k in 1..10 {
            assert_eq!(
                f.update(&healthy(1.0 + 0.05 * k as f64)).0,
                Mode::Fallback(Cause::MocapLost)
            );
        }
        let (m, e) = f.update(&healthy(1.5));
        assert_eq!(m, Mode::Nominal);
        assert_eq!(e.unwrap().text(), "recovered: NMPC active");
    }

    #[test]
    fn fallback_expires_into_disarm() {
        let mut f = armed();
        let t0 = 1.0;
        let lost = |t| Health {
            mocap_age_s: Some(1.0),
            ..healthy(t)
        };
        assert_eq!(f.update(&lost(t0)).0, Mode::Fallback(Cause::MocapLost));
        assert_eq!(
            f.update(&lost(t0 + 3.0)).0,
            Mode::Fallback(Cause::MocapLost)
        );
        let (m, e) = f.update(&lost(t0 + 3.05));
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().text(), "failsafe: fallback expired, disarmed");
        assert_eq!(f.counters().failsafe_disarms, 1);
    }

    #[test]
    fn configured_disarm_and_low_level_loss_disarm_at_once() {
        let mut f = Failsafe::new(
            FailsafeConfig {
                on_solver_failure: Action::Disarm,
                ..FailsafeConfig::default()
            },
            PERIOD_S,
        );
        f.request(Request::Arm);
        f.update(&healthy(0.0));
        let (m, e) = f.update(&Health {
            solver_ok: false,
            ..healthy(0.05)
        });
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().text(), "failsafe: solver failure, disarmed");

        let mut f = armed();
        let (m, e) = f.update(&Health {
            low_level_age_s: Some(0.6),
            ..healthy(0.05)
        });
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().cause, Some(Cause::LowLevelLost));
    }

    #[test]
    fn a_lasting_tilt_disarms_a_brief_one_does_not() {
        let cfg = FailsafeConfig::default();
        let mut f = armed();
        let tilt = |t: f64, now: f64| Health {
            tilt_rad: Some(t),
            ..healthy(now)
        };
        // Beyond the limit for less than tilt_time_s, then back: nothing happens.
        let mut now = 0.0;
        for _ in 0..15 {
            now += 0.01;
            assert_eq!(
                f.update(&tilt(cfg.max_tilt_rad + 0.1, now)).0,
                Mode::Nominal
            );
        }
        // Back and staying level for tilt_time_s resets the timer.
        for _ in 0..30 {
            now += 0.01;
            assert_eq!(f.update(&tilt(0.1, now)).0, Mode::Nominal);
        }
        // Tumbling (beyond the limit, briefly upright, beyond again) still disarms on time.
        let mut g = armed();
        let mut t = 0.0f64;
        let mut disarm = None;
        while disarm.is_none() && t < 1.0 {
            t += 0.01;
            let angle = if libm::round(t * 100.0) as i64 % 10 == 0 {
                0.2
            } else {
                2.0
            };
            if g.update(&tilt(angle, t)).0 == Mode::Disarmed {
                disarm = Some(t);
            }
        }
        assert!(
            disarm.is_some_and(|d| d <= 0.01 + cfg.tilt_time_s + 0.011),
            "{disarm:?}"
        );
        // A lasting tilt (or a NaN one) disarms once tilt_time_s has passed since it began.
        let start = now + 0.01;
        let mut disarmed_at = None;
        while disarmed_at.is_none() && now < 2.0 {
            now += 0.01;
            let t = if now < start + 0.05 { 2.5 } else { f64::NAN };
            let (m, e) = f.update(&tilt(t, now));
            if m == Mode::Disarmed {
                assert_eq!(e.unwrap().text(), "failsafe: tilt beyond limit, disarmed");
                disarmed_at = Some(now);
            }
        }
        let dt = disarmed_at.unwrap() - start;
        assert!(
            dt >= cfg.tilt_time_s - 1e-9 && dt < cfg.tilt_time_s + 0.011,
            "{dt}"
        );
        // Lying on its side, it does not arm.
        f.request(Request::Arm);
        let (m, e) = f.update(&tilt(1.6, now + 0.01));
        assert_eq!(m, Mode::Disarmed);
        let e = e.unwrap();
        assert!(e.refused && e.cause == Some(Cause::Flip), "{e:?}");
        assert_eq!(e.text(), "arm refused: tilted beyond limit");
    }

    #[test]
    fn a_force_beyond_limits_falls_back() {
        let mut f = armed();
        let (m, e) = f.update(&Health {
            disturbance_fault: true,
            ..healthy(0.05)
        });
        assert_eq!(m, Mode::Fallback(Cause::DisturbanceLimit));
        assert_eq!(e.unwrap().text(), "failsafe: force beyond limits, fallback");
        let mut f = Failsafe::new(
            FailsafeConfig {
                on_disturbance_fault: Action::Disarm,
                ..FailsafeConfig::default()
            },
            PERIOD_S,
        );
        f.request(Request::Arm);
        f.update(&healthy(0.0));
        let (m, e) = f.update(&Health {
            disturbance_fault: true,
            ..healthy(0.05)
        });
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().text(), "failsafe: force beyond limits, disarmed");
    }

    #[test]
    fn commanded_disarm_and_overrun_counting() {
        let mut f = armed();
        f.update(&Health {
            deadline_overrun: true,
            ..healthy(0.05)
        });
        assert_eq!(f.counters().deadline_overruns, 1);
        f.request(Request::Disarm);
        let (m, e) = f.update(&healthy(0.1));
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().text(), "disarmed");
        assert_eq!(f.counters().failsafe_disarms, 0);
    }

    #[test]
    fn the_low_level_arm_is_resent_until_confirmed_and_timed_out() {
        let cfg = FailsafeConfig::default();
        let mut f = armed();
        // The arm command went out with the arming at 0: resent every arm_resend_s.
        assert_eq!(f.low_level(0.0), None);
        assert_eq!(f.low_level(0.1), None);
        assert_eq!(f.low_level(0.2), Some(LowLevelAction::Resend(true)));
        assert_eq!(f.low_level(0.3), None);
        assert_eq!(f.low_level(0.4), Some(LowLevelAction::Resend(true)));
        // Never confirmed: past arm_confirm_timeout_s a disarm is queued, once.
        assert_eq!(
            f.low_level(cfg.arm_confirm_timeout_s + 0.01),
            Some(LowLevelAction::NotArmed)
        );
        let (m, e) = f.update(&healthy(1.02));
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().cause, Some(Cause::Commanded));
        assert_eq!(f.counters().failsafe_disarms, 0);
        // Disarmed and reporting disarmed: nothing to send.
        f.on_low_level_armed(false);
        assert_eq!(f.low_level(2.0), None);
    }

    #[test]
    fn a_low_level_that_disarms_itself_disarms_the_vehicle() {
        let mut f = Failsafe::new(FailsafeConfig::default(), PERIOD_S);
        f.on_low_level_armed(true);
        f.request(Request::Arm);
        assert_eq!(f.update(&healthy(0.0)).0, Mode::Nominal);
        // Armed when the arming came: confirmed, nothing to resend or time out.
        assert_eq!(f.low_level(0.5), None);
        assert_eq!(f.low_level(5.0), None);
        f.on_low_level_armed(false);
        assert_eq!(f.low_level(5.01), Some(LowLevelAction::DisarmedItself));
        // The disarm follows at the next update, commanded.
        let (m, e) = f.update(&healthy(5.02));
        assert_eq!(m, Mode::Disarmed);
        assert_eq!(e.unwrap().cause, Some(Cause::Commanded));
    }

    #[test]
    fn a_low_level_still_armed_after_a_disarm_is_told_again() {
        let mut f = armed();
        f.on_low_level_armed(true);
        assert_eq!(f.low_level(0.05), None);
        f.request(Request::Disarm);
        assert_eq!(f.update(&healthy(1.0)).0, Mode::Disarmed);
        // The disarm command went out with the event at 1.0.
        assert_eq!(f.low_level(1.1), None);
        assert_eq!(f.low_level(1.25), Some(LowLevelAction::Resend(false)));
        assert_eq!(f.low_level(1.35), None);
        f.on_low_level_armed(false);
        assert_eq!(f.low_level(1.5), None);
        // A configured spacing is used.
        let mut g = Failsafe::new(
            FailsafeConfig {
                arm_resend_s: 0.5,
                arm_confirm_timeout_s: 2.0,
                ..FailsafeConfig::default()
            },
            PERIOD_S,
        );
        g.request(Request::Arm);
        g.update(&healthy(0.0));
        assert_eq!(g.low_level(0.4), None);
        assert_eq!(g.low_level(0.5), Some(LowLevelAction::Resend(true)));
        assert_eq!(g.low_level(1.5), Some(LowLevelAction::Resend(true)));
        assert_eq!(g.low_level(2.01), Some(LowLevelAction::NotArmed));
    }

    proptest! {
        /// Whatever the sequence of health snapshots, the machine only runs the NMPC when
        /// every condition is healthy, never flies without a live low-level link or a fresh
        /// pose for longer than one period after it is lost, and every change is reported.
        #[test]
        fn never_flies_nominal_on_a_fault(
            steps in proptest::collection::vec(
                (0.0..0.5f64, 0.0..1.0f64, any::<bool>(), any::<bool>(), 0u8..4,
                 (0.0..3.2f64, any::<bool>())), 1..200)
        ) {
            let mut f = Failsafe::new(FailsafeConfig::default(), PERIOD_S);
            let mut prev = f.mode();
            let cfg = FailsafeConfig::default();
            let mut tilted_since: Option<f64> = None;
            for (k, (mocap_age, ll_age, valid, ok, req, (tilt, dist))) in
                steps.into_iter().enumerate()
            {
                match req {
                    0 => f.request(Request::Arm),
                    1 => f.request(Request::Disarm),
                    _ => {}
                }
                let h = Health {
                    now_s: 0.05 * k as f64,
                    mocap_age_s: Some(mocap_age),
                    low_level_age_s: Some(ll_age),
                    inputs_valid: valid,
                    solver_ok: ok,
                    deadline_overrun: false,
                    tilt_rad: Some(tilt),
                    disturbance_fault: dist,
                };
                let (m, e) = f.update(&h);
                if m == Mode::Nominal {
                    prop_assert!(mocap_age <= 0.2 && ll_age <= 0.5 && valid);
                    // Arming resets the observer, so its fault refuses no arm; after that it
                    // never flies the NMPC.
                    prop_assert!(!dist || prev == Mode::Disarmed);
                }
                // Never armed for longer than tilt_time_s (plus a period) beyond the tilt limit.
                if tilt > cfg.max_tilt_rad && m != Mode::Disarmed {
                    let t0 = *tilted_since.get_or_insert(h.now_s);
                    prop_assert!(h.now_s - t0 < cfg.tilt_time_s + 0.05 + 1e-9);
                } else {
                    tilted_since = None;
                }
                if ll_age > 0.5 {
                    prop_assert_eq!(m, Mode::Disarmed);
                }
                if m != prev {
                    let e = e.unwrap();
                    prop_assert_eq!((e.from, e.to), (prev, m));
                    prop_assert!(!e.text().is_empty() && e.text().len() <= 50);
                }
                prev = m;
            }
        }
    }
}
