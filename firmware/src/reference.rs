//! The pose reference: from the configuration, a timed schedule after arming, or a ground
//! station (SET_POSITION_TARGET_LOCAL_NED for position and yaw, SET_ATTITUDE_TARGET for the
//! full attitude). A ground-station reference stops the schedule until the next arming.

use fahex_core::lie::{rot_z, Se3};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::config::FirmwareConfig;

/// A reference asked for by a ground station (world frame, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceRequest {
    /// Position (m) and, if given, yaw about world z (rad); the attitude otherwise stays.
    Position { p: [f64; 3], yaw: Option<f64> },
    /// Full attitude `(w, x, y, z)`, body → world; the position stays.
    Attitude { q: [f64; 4] },
}

/// Why a reference was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceReject {
    /// Ground-station references are disabled in the configuration.
    NotAccepted,
    /// A value was not finite, or the quaternion not unit.
    Invalid,
    /// The position is outside the configured box.
    OutOfBounds,
}

/// The reference state.
#[derive(Debug, Clone)]
pub struct ReferenceManager {
    initial: Se3,
    pose: Se3,
    schedule: Vec<(f64, Se3)>,
    next: usize,
    gcs_override: bool,
    accept_gcs: bool,
    min: Vector3<f64>,
    max: Vector3<f64>,
}

fn pose_of(p: &[f64; 3], yaw: f64) -> Se3 {
    Se3::new(rot_z(yaw), Vector3::new(p[0], p[1], p[2]))
}

impl ReferenceManager {
    pub fn new(cfg: &FirmwareConfig) -> Self {
        let r = &cfg.reference;
        let initial = pose_of(&r.position_m, r.yaw_rad);
        Self {
            initial,
            pose: initial,
            schedule: r
                .schedule
                .iter()
                .map(|s| (s.at_s, pose_of(&s.position_m, s.yaw_rad)))
                .collect(),
            next: 0,
            gcs_override: false,
            accept_gcs: r.accept_gcs,
            min: Vector3::from(cfg.limits.reference_min_m),
            max: Vector3::from(cfg.limits.reference_max_m),
        }
    }

    /// The current reference pose.
    pub fn pose(&self) -> Se3 {
        self.pose
    }

    /// Restarts from the configured reference and schedule (on arming).
    pub fn on_arm(&mut self) {
        self.pose = self.initial;
        self.next = 0;
        self.gcs_override = false;
    }

    /// Applies schedule entries that are due `since_arm_s` after arming; true if it changed.
    pub fn update(&mut self, since_arm_s: Option<f64>) -> bool {
        let Some(t) = since_arm_s else { return false };
        if self.gcs_override {
            return false;
        }
        let mut changed = false;
        while self.next < self.schedule.len() && self.schedule[self.next].0 <= t {
            self.pose = self.schedule[self.next].1;
            self.next += 1;
            changed = true;
        }
        changed
    }

    /// A new reference box (world, m): for the next requests.
    pub fn set_limits(&mut self, min: [f64; 3], max: [f64; 3]) {
        self.min = Vector3::from(min);
        self.max = Vector3::from(max);
    }

    /// Whether ground stations may set the reference.
    pub fn accepts_gcs(&self) -> bool {
        self.accept_gcs
    }

    /// Whether a position (world, m) is inside the reference box.
    pub fn allows(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i].is_finite() && p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// Moves the reference to height `z` (world, m), keeping x, y and the attitude, for
    /// take-off and landing (which choose their heights themselves; landing goes below the
    /// box's floor to press the legs down). A non-finite height is ignored. Stops the schedule.
    pub fn set_height(&mut self, z: f64) {
        if z.is_finite() {
            self.pose = Se3::new(
                self.pose.rot,
                Vector3::new(self.pose.pos.x, self.pose.pos.y, z),
            );
            self.gcs_override = true;
        }
    }

    /// A ground station's request.
    pub fn request(&mut self, req: &ReferenceRequest) -> Result<(), ReferenceReject> {
        if !self.accept_gcs {
            return Err(ReferenceReject::NotAccepted);
        }
        match *req {
            ReferenceRequest::Position { p, yaw } => {
                let v = Vector3::from(p);
                if !v.iter().all(|x| x.is_finite()) || yaw.is_some_and(|y| !y.is_finite()) {
                    return Err(ReferenceReject::Invalid);
                }
                if (0..3).any(|i| v[i] < self.min[i] || v[i] > self.max[i]) {
                    return Err(ReferenceReject::OutOfBounds);
                }
                let rot = yaw.map(rot_z).unwrap_or(self.pose.rot);
                self.pose = Se3::new(rot, v);
            }
            ReferenceRequest::Attitude { q } => {
                let qq = Quaternion::new(q[0], q[1], q[2], q[3]);
                if !q.iter().all(|x| x.is_finite()) || (qq.norm() - 1.0).abs() > 1e-2 {
                    return Err(ReferenceReject::Invalid);
                }
                let rot = UnitQuaternion::from_quaternion(qq)
                    .to_rotation_matrix()
                    .into_inner();
                self.pose = Se3::new(rot, self.pose.pos);
            }
        }
        self.gcs_override = true;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ScheduleEntry;

    fn cfg() -> FirmwareConfig {
        let mut c = FirmwareConfig::default();
        c.reference.schedule = vec![
            ScheduleEntry {
                at_s: 15.0,
                position_m: [0.0, -1.0, 0.8],
                yaw_rad: 0.0,
            },
            ScheduleEntry {
                at_s: 25.0,
                position_m: [0.0, 1.0, 0.8],
                yaw_rad: 0.5,
            },
        ];
        c
    }

    #[test]
    fn schedule_steps_after_arming_and_gcs_overrides() {
        let mut r = ReferenceManager::new(&cfg());
        assert!(!r.update(None));
        assert!(!r.update(Some(14.9)));
        assert_eq!(r.pose().pos, Vector3::new(0.0, 0.0, 0.8));
        assert!(r.update(Some(15.0)));
        assert_eq!(r.pose().pos.y, -1.0);
        assert!(r.update(Some(30.0)));
        assert_eq!(r.pose().rot, rot_z(0.5));
        r.on_arm();
        assert_eq!(r.pose().pos.y, 0.0);
        r.request(&ReferenceRequest::Position {
            p: [1.0, 2.0, 1.0],
            yaw: None,
        })
        .unwrap();
        assert!(
            !r.update(Some(20.0)),
            "a ground-station reference stops the schedule"
        );
        assert_eq!(r.pose().pos, Vector3::new(1.0, 2.0, 1.0));
        let q = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        r.request(&ReferenceRequest::Attitude {
            q: [q.w, q.i, q.j, q.k],
        })
        .unwrap();
        assert!((r.pose().rot - q.to_rotation_matrix().into_inner()).norm() < 1e-12);
        assert_eq!(r.pose().pos, Vector3::new(1.0, 2.0, 1.0));
    }

    #[test]
    fn bad_requests_are_refused_and_change_nothing() {
        let mut r = ReferenceManager::new(&cfg());
        let before = r.pose();
        for (req, why) in [
            (
                ReferenceRequest::Position {
                    p: [f64::NAN, 0.0, 1.0],
                    yaw: None,
                },
                ReferenceReject::Invalid,
            ),
            (
                ReferenceRequest::Position {
                    p: [0.0, 0.0, 100.0],
                    yaw: Some(0.0),
                },
                ReferenceReject::OutOfBounds,
            ),
            (
                ReferenceRequest::Attitude {
                    q: [0.5, 0.0, 0.0, 0.0],
                },
                ReferenceReject::Invalid,
            ),
        ] {
            assert_eq!(r.request(&req), Err(why));
        }
        assert_eq!(r.pose(), before);
        let mut c = cfg();
        c.reference.accept_gcs = false;
        let mut r = ReferenceManager::new(&c);
        assert_eq!(
            r.request(&ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: None
            }),
            Err(ReferenceReject::NotAccepted)
        );
    }
}
