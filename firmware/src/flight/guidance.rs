//! The flight phases a ground station sees and commands: take-off, position, landing. The
//! phase decides the HEARTBEAT custom mode and the landed state, and landing moves the
//! reference down at a fixed speed and detects the touchdown that ends in a disarm. Heights are
//! world z (up), m.

use fahex_core::failsafe::Mode;

use super::msg::{CustomMode, Landed};
use crate::config::GroundStationConfig;

/// How far below the arming height the landing reference ends, m: the vehicle is pressed onto
/// its legs rather than hovering just above the floor.
pub const LAND_BELOW_M: f64 = 0.05;
/// Take-off ends in the position phase within this height of the reference, m.
pub const TAKEOFF_DONE_M: f64 = 0.1;

/// The phase while armed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    Takeoff,
    Position,
    /// Descending from `from_z` since `since_s`.
    Land {
        since_s: f64,
        from_z: f64,
    },
}

/// What [`Guidance::update`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    None,
    /// Take-off reached its height.
    TakeoffDone,
    /// Landed: disarm now.
    Touchdown,
}

/// The phase and the landing state.
#[derive(Debug, Clone)]
pub struct Guidance {
    cfg: GroundStationConfig,
    phase: Phase,
    /// Height of the vehicle when it armed (standing on its legs), m.
    ground_z: f64,
    touchdown_since_s: Option<f64>,
}

impl Guidance {
    pub fn new(cfg: &GroundStationConfig) -> Self {
        Self {
            cfg: *cfg,
            phase: Phase::Takeoff,
            ground_z: 0.0,
            touchdown_since_s: None,
        }
    }

    /// New take-off and landing settings (a parameter set), from the next step on.
    pub fn set_config(&mut self, cfg: &GroundStationConfig) {
        self.cfg = *cfg;
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The configured take-off height, m.
    pub fn takeoff_height_m(&self) -> f64 {
        self.cfg.takeoff_height_m
    }

    /// Arming: the vehicle stands at `ground_z` (if known) and climbs to its reference.
    pub fn on_arm(&mut self, ground_z: Option<f64>) {
        self.ground_z = ground_z.filter(|z| z.is_finite()).unwrap_or(0.0);
        self.phase = Phase::Takeoff;
        self.touchdown_since_s = None;
    }

    pub fn takeoff(&mut self) {
        self.phase = Phase::Takeoff;
    }

    pub fn position(&mut self) {
        self.phase = Phase::Position;
    }

    /// Starts a landing at `now_s` from the reference height `from_z` (kept if landing already).
    pub fn land(&mut self, now_s: f64, from_z: f64) {
        if !matches!(self.phase, Phase::Land { .. }) {
            self.phase = Phase::Land {
                since_s: now_s,
                from_z,
            };
            self.touchdown_since_s = None;
        }
    }

    pub fn landing(&self) -> bool {
        matches!(self.phase, Phase::Land { .. })
    }

    /// The landing's reference height at `now_s`: down from its start at the landing speed,
    /// to [`LAND_BELOW_M`] under the arming height. `None` when not landing.
    pub fn land_reference_z(&self, now_s: f64) -> Option<f64> {
        match self.phase {
            Phase::Land { since_s, from_z } => {
                let floor = self.ground_z - LAND_BELOW_M;
                let z = from_z - self.cfg.land_speed_m_s * (now_s - since_s).max(0.0);
                Some(if z.is_finite() { z.max(floor) } else { floor })
            }
            _ => None,
        }
    }

    /// Advances the phase with the estimated height `z` and vertical speed `vz` (m, m/s) and
    /// the reference height `ref_z`.
    pub fn update(&mut self, now_s: f64, z: f64, vz: f64, ref_z: f64) -> Progress {
        match self.phase {
            Phase::Takeoff if (z - ref_z).abs() < TAKEOFF_DONE_M => {
                self.phase = Phase::Position;
                Progress::TakeoffDone
            }
            Phase::Land { .. } => {
                let down = z < self.ground_z + self.cfg.touchdown_height_m
                    && vz.abs() < self.cfg.touchdown_speed_m_s;
                if !down {
                    self.touchdown_since_s = None;
                    return Progress::None;
                }
                let since = *self.touchdown_since_s.get_or_insert(now_s);
                if now_s - since >= self.cfg.touchdown_time_s {
                    self.touchdown_since_s = None;
                    Progress::Touchdown
                } else {
                    Progress::None
                }
            }
            _ => Progress::None,
        }
    }

    /// The HEARTBEAT custom mode in failsafe mode `mode`.
    pub fn custom_mode(&self, mode: Mode) -> CustomMode {
        match (mode, self.phase) {
            (Mode::Disarmed, _) => CustomMode::Standby,
            (Mode::Fallback(_), _) => CustomMode::Fallback,
            (Mode::Nominal, Phase::Takeoff) => CustomMode::Takeoff,
            (Mode::Nominal, Phase::Position) => CustomMode::Position,
            (Mode::Nominal, Phase::Land { .. }) => CustomMode::Land,
        }
    }

    /// The landed state of EXTENDED_SYS_STATE in failsafe mode `mode`.
    pub fn landed(&self, mode: Mode) -> Landed {
        match (mode, self.phase) {
            (Mode::Disarmed, _) => Landed::OnGround,
            (_, Phase::Takeoff) => Landed::Takeoff,
            (_, Phase::Land { .. }) => Landed::Landing,
            (_, Phase::Position) => Landed::InAir,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> GroundStationConfig {
        GroundStationConfig::default()
    }

    /// The landing reference falls at the configured speed from where it started and stops
    /// `LAND_BELOW_M` under the arming height.
    #[test]
    fn landing_reference_descends_at_the_speed_to_below_the_floor() {
        let mut g = Guidance::new(&cfg());
        g.on_arm(Some(0.04));
        assert_eq!(g.land_reference_z(1.0), None);
        g.land(10.0, 1.0);
        let v = cfg().land_speed_m_s;
        assert!((g.land_reference_z(10.0).unwrap() - 1.0).abs() < 1e-12);
        assert!((g.land_reference_z(11.0).unwrap() - (1.0 - v)).abs() < 1e-12);
        assert!((g.land_reference_z(100.0).unwrap() - (0.04 - LAND_BELOW_M)).abs() < 1e-12);
        // A second NAV_LAND does not restart the descent.
        g.land(11.0, 0.7);
        assert!((g.land_reference_z(11.0).unwrap() - (1.0 - v)).abs() < 1e-12);
    }

    /// Touchdown needs the height and the stillness for the whole touchdown time.
    #[test]
    fn touchdown_after_the_dwell_only() {
        let c = cfg();
        let mut g = Guidance::new(&c);
        g.on_arm(Some(0.0));
        g.land(0.0, 1.0);
        assert_eq!(g.update(1.0, 0.5, -0.3, 0.7), Progress::None);
        assert_eq!(g.update(4.0, 0.01, 0.0, -0.05), Progress::None);
        // A bounce restarts the dwell.
        assert_eq!(g.update(4.2, 0.01, 0.5, -0.05), Progress::None);
        assert_eq!(g.update(4.3, 0.01, 0.0, -0.05), Progress::None);
        let t = 4.3 + c.touchdown_time_s;
        assert_eq!(g.update(t - 0.01, 0.01, 0.0, -0.05), Progress::None);
        assert_eq!(g.update(t, 0.01, 0.0, -0.05), Progress::Touchdown);
    }

    #[test]
    fn modes_and_landed_states_follow_the_phase() {
        let mut g = Guidance::new(&cfg());
        assert_eq!(g.custom_mode(Mode::Disarmed), CustomMode::Standby);
        assert_eq!(g.landed(Mode::Disarmed), Landed::OnGround);
        g.on_arm(Some(0.0));
        assert_eq!(g.custom_mode(Mode::Nominal), CustomMode::Takeoff);
        assert_eq!(g.landed(Mode::Nominal), Landed::Takeoff);
        assert_eq!(g.update(1.0, 0.75, 0.0, 0.8), Progress::TakeoffDone);
        assert_eq!(g.custom_mode(Mode::Nominal), CustomMode::Position);
        assert_eq!(g.landed(Mode::Nominal), Landed::InAir);
        g.land(2.0, 0.8);
        assert_eq!(g.custom_mode(Mode::Nominal), CustomMode::Land);
        assert_eq!(g.landed(Mode::Nominal), Landed::Landing);
        assert_eq!(
            g.custom_mode(Mode::Fallback(fahex_core::failsafe::Cause::MocapLost)),
            CustomMode::Fallback
        );
    }
}
