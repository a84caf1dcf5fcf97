//! Control tasks of the joint optimization (section 5.3): a named set of initial states, each a
//! pose and body twist to be regulated to the origin (identity pose, zero twist).
//!
//! The three built-in tasks are the seed's, exactly:
//! - `lift` (vertical lift-up): `p = (0, 0, z)` for `z = −10, −9, .., 10` m, `R = I`, `V = 0`;
//! - `transport` (short-distance transportation): `p = 4(sinθ cosφ, sinθ sinφ, cosθ)` m for
//!   `θ = iπ/12` (`i = 0..12`) and `φ = 2πj/14` (`j = 0..13`), 182 points, `R = I`, `V = 0`;
//! - `manipulation` (aerial manipulation): `p = 0`, `R = I`, body twist
//!   `V = (6cosφ, 6sinφ, 0, 0, 0, 0)` (m/s) for `φ = 2πj/21` (`j = 0..20`).
//!
//! A task file lists its own states (SI units in the key names; all keys but `position_m`
//! optional):
//! ```toml
//! name = "dock"
//! [[states]]
//! position_m = [1.0, 0.0, -0.5]            # world frame (x north, y west, z up)
//! attitude_rotvec_rad = [0.0, 0.0, 0.3]    # rotation vector of R (world from body)
//! velocity_m_s = [0.0, 0.0, 0.0]           # body frame
//! angular_velocity_rad_s = [0.0, 0.0, 0.0] # body frame
//! ```

use std::f64::consts::PI;
use std::path::Path;

use fahex_core::lie::exp_so3;
use fahex_core::nmpc::{state_from_pose, NmpcError, State};
use fahex_core::{Matrix3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::config::InputError;

/// One initial state: physical pose and body twist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialState {
    /// Position in the world frame, m.
    pub position: Vector3<f64>,
    /// Attitude `R` (world from body).
    pub attitude: Matrix3<f64>,
    /// Body twist `V = [v; ω]` (m/s, rad/s).
    pub twist: Vector6<f64>,
}

impl InitialState {
    /// At rest at `position` with level attitude.
    pub fn at_rest(position: Vector3<f64>) -> Self {
        InitialState {
            position,
            attitude: Matrix3::identity(),
            twist: Vector6::zeros(),
        }
    }

    /// The NMPC state `(ψ⊙, V⊙)` for sampling period `period_s` (docs/design.md: `ψ⊙ = Cay⁻¹(g)∨`,
    /// `V⊙ = Cay⁻¹(exp(V̂T))∨/T`).
    pub fn nmpc_state(&self, period_s: f64) -> Result<State, NmpcError> {
        state_from_pose(&self.attitude, &self.position, &self.twist, period_s)
    }
}

/// A control task: a name and its initial states.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// `lift`, `transport`, `manipulation` or the file's name.
    pub name: String,
    /// The initial states (never empty).
    pub states: Vec<InitialState>,
}

impl Task {
    /// Vertical lift-up: 21 states on the z axis.
    pub fn lift() -> Self {
        let states = (-10..=10)
            .map(|z| InitialState::at_rest(Vector3::new(0.0, 0.0, f64::from(z))))
            .collect();
        Task {
            name: "lift".into(),
            states,
        }
    }

    /// Short-distance transportation: 182 states on the sphere of radius 4 m.
    pub fn transport() -> Self {
        let mut states = Vec::with_capacity(13 * 14);
        for i in 0..=12 {
            let theta = f64::from(i) * PI / 12.0;
            for j in 0..14 {
                let phi = 2.0 * PI * f64::from(j) / 14.0;
                let p = Vector3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                ) * 4.0;
                states.push(InitialState::at_rest(p));
            }
        }
        Task {
            name: "transport".into(),
            states,
        }
    }

    /// Aerial manipulation: 21 states at the origin with horizontal body velocity 6 m/s.
    pub fn manipulation() -> Self {
        let states = (0..21)
            .map(|j| {
                let phi = 2.0 * PI * f64::from(j) / 21.0;
                InitialState {
                    position: Vector3::zeros(),
                    attitude: Matrix3::identity(),
                    twist: Vector6::new(6.0 * phi.cos(), 6.0 * phi.sin(), 0.0, 0.0, 0.0, 0.0),
                }
            })
            .collect();
        Task {
            name: "manipulation".into(),
            states,
        }
    }

    /// `lift`, `transport`, `manipulation` or a task file.
    pub fn from_spec(spec: &str) -> Result<Self, InputError> {
        match spec {
            "lift" => Ok(Self::lift()),
            "transport" => Ok(Self::transport()),
            "manipulation" => Ok(Self::manipulation()),
            path => load_task(Path::new(path)),
        }
    }

    /// The NMPC states for period `period_s`; the error names the (0-based) state.
    pub fn nmpc_states(&self, period_s: f64) -> Result<Vec<State>, (usize, NmpcError)> {
        self.states
            .iter()
            .enumerate()
            .map(|(i, s)| s.nmpc_state(period_s).map_err(|e| (i, e)))
            .collect()
    }
}

/// One state as written in a task file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateFile {
    /// World position, m.
    pub position_m: [f64; 3],
    /// Rotation vector of the attitude (world from body), rad; default zero.
    #[serde(default)]
    pub attitude_rotvec_rad: [f64; 3],
    /// Body linear velocity, m/s; default zero.
    #[serde(default)]
    pub velocity_m_s: [f64; 3],
    /// Body angular velocity, rad/s; default zero.
    #[serde(default)]
    pub angular_velocity_rad_s: [f64; 3],
}

/// A task file (see the module notes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskFile {
    /// Task name (default: the file name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The initial states.
    pub states: Vec<StateFile>,
}

impl TaskFile {
    /// A file listing `task`'s states.
    pub fn from_task(task: &Task) -> Self {
        TaskFile {
            name: Some(task.name.clone()),
            states: task
                .states
                .iter()
                .map(|s| {
                    let w = fahex_core::lie::log_so3(&s.attitude);
                    StateFile {
                        position_m: s.position.into(),
                        attitude_rotvec_rad: w.into(),
                        velocity_m_s: [s.twist[0], s.twist[1], s.twist[2]],
                        angular_velocity_rad_s: [s.twist[3], s.twist[4], s.twist[5]],
                    }
                })
                .collect(),
        }
    }
}

/// Parses a task file; `origin` names it in errors.
pub fn parse_task(src: &str, origin: &str) -> Result<Task, InputError> {
    let file: TaskFile = fahex_core::config::from_toml(src, origin)?;
    if file.states.is_empty() {
        return Err(InputError::field(origin, "states", "no initial states"));
    }
    let mut states = Vec::with_capacity(file.states.len());
    for (i, s) in file.states.iter().enumerate() {
        let check = |key: &str, v: &[f64; 3]| -> Result<(), InputError> {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(InputError::field(
                    origin,
                    format!("states[{i}].{key}"),
                    "must be finite",
                ))
            }
        };
        check("position_m", &s.position_m)?;
        check("attitude_rotvec_rad", &s.attitude_rotvec_rad)?;
        check("velocity_m_s", &s.velocity_m_s)?;
        check("angular_velocity_rad_s", &s.angular_velocity_rad_s)?;
        let w = Vector3::from(s.attitude_rotvec_rad);
        if w.norm() >= PI - 1e-6 {
            return Err(InputError::field(
                origin,
                format!("states[{i}].attitude_rotvec_rad"),
                "a half turn (|rotation| ≥ π) has no Cayley parameter",
            ));
        }
        let (v, o) = (s.velocity_m_s, s.angular_velocity_rad_s);
        states.push(InitialState {
            position: Vector3::from(s.position_m),
            attitude: exp_so3(&w),
            twist: Vector6::new(v[0], v[1], v[2], o[0], o[1], o[2]),
        });
    }
    let name = file.name.unwrap_or_else(|| {
        Path::new(origin)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| origin.to_owned())
    });
    Ok(Task { name, states })
}

/// Loads a task file.
pub fn load_task(path: &Path) -> Result<Task, InputError> {
    let origin = path.display().to_string();
    let src = std::fs::read_to_string(path)
        .map_err(|e| InputError::whole(&origin, format!("cannot read: {e}")))?;
    parse_task(&src, &origin)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_sets_have_the_seed_sizes_and_radii() {
        let lift = Task::lift();
        assert_eq!(lift.states.len(), 21);
        assert_eq!(lift.states[0].position, Vector3::new(0.0, 0.0, -10.0));
        assert_eq!(lift.states[20].position, Vector3::new(0.0, 0.0, 10.0));
        let tr = Task::transport();
        assert_eq!(tr.states.len(), 182);
        for s in &tr.states {
            assert!((s.position.norm() - 4.0).abs() < 1e-12);
            assert_eq!(s.twist, Vector6::zeros());
        }
        // θ = 0 and θ = π rows collapse onto the poles (14 copies each, as in the seed).
        assert!((tr.states[0].position - Vector3::new(0.0, 0.0, 4.0)).norm() < 1e-12);
        assert!((tr.states[181].position - Vector3::new(0.0, 0.0, -4.0)).norm() < 1e-12);
        let m = Task::manipulation();
        assert_eq!(m.states.len(), 21);
        for s in &m.states {
            let v = Vector3::new(s.twist[0], s.twist[1], s.twist[2]);
            assert!((v.norm() - 6.0).abs() < 1e-12);
            assert_eq!(v.z, 0.0);
            assert_eq!(s.position, Vector3::zeros());
        }
    }

    #[test]
    fn nmpc_state_of_a_level_pose_halves_position_and_velocity() {
        // Cay⁻¹ of a pure translation p is ξ = p/2, and of a pure velocity over T is v/2.
        let s = InitialState {
            position: Vector3::new(1.0, -2.0, 3.0),
            attitude: Matrix3::identity(),
            twist: Vector6::new(6.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        };
        let x = s.nmpc_state(1.0).unwrap();
        assert!((x.psi - Vector6::new(0.5, -1.0, 1.5, 0.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((x.twist - Vector6::new(3.0, 0.0, 0.0, 0.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn task_file_round_trip() {
        let mut task = Task::manipulation();
        task.states.truncate(3);
        task.states[1].attitude = exp_so3(&Vector3::new(0.1, -0.2, 0.3));
        task.states[2].twist[4] = 0.7;
        let text = toml::to_string(&TaskFile::from_task(&task)).unwrap();
        let back = parse_task(&text, "t.toml").unwrap();
        assert_eq!(back.name, "manipulation");
        assert_eq!(back.states.len(), 3);
        for (a, b) in task.states.iter().zip(&back.states) {
            assert!((a.attitude - b.attitude).norm() < 1e-12);
            assert!((a.position - b.position).norm() < 1e-12);
            assert!((a.twist - b.twist).norm() < 1e-12);
        }
    }

    #[test]
    fn task_file_errors_name_the_field() {
        let e =
            parse_task("[[states]]\nposition_m = [0, 0, 1]\nspeed = 3\n", "t.toml").unwrap_err();
        assert_eq!(e.field.as_deref(), Some("states[0].speed"), "{e}");
        let e = parse_task(
            "[[states]]\nposition_m = [0, 0, 1]\n[[states]]\nposition_m = [0, \"up\", 1]\n",
            "t.toml",
        )
        .unwrap_err();
        assert_eq!(e.field.as_deref(), Some("states[1].position_m[1]"), "{e}");
        let e = parse_task("states = []\n", "t.toml").unwrap_err();
        assert_eq!(e.field.as_deref(), Some("states"));
        let e = parse_task(
            "[[states]]\nposition_m = [0, 0, 1]\nattitude_rotvec_rad = [3.2, 0, 0]\n",
            "t.toml",
        )
        .unwrap_err();
        assert_eq!(e.field.as_deref(), Some("states[0].attitude_rotvec_rad"));
        let t = parse_task("[[states]]\nposition_m = [0, 0, 1]\n", "dir/dock.toml").unwrap();
        assert_eq!(t.name, "dock");
        assert!(!e.to_string().contains('\n'));
    }
}
