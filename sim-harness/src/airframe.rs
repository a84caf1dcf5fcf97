//! The simulated airframe: mass properties and the six rotors (position, orientation, spin),
//! plus the wrench map of (3.1)/(3.12) that turns rotor thrusts into the body wrench.
//!
//! This is the harness's view of a hexarotor structure (Definition 3.1). The presets follow
//! Definitions 3.2 (SCTR) and 3.3 (PCTR).

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::geom::{from_rpy, rot_x, rot_y, rot_z};

/// Table 3.2: mechanical constants of the experimental vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSpec {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Inertia about the body x and y axes, kg·m².
    pub inertia_h_kgm2: f64,
    /// Inertia about the body z axis, kg·m².
    pub inertia_v_kgm2: f64,
    /// Distance from the centre of mass to each rotor, m.
    pub arm_m: f64,
    /// Counter-torque coefficient κ = k_τ/k_f, m.
    pub kappa_m: f64,
    /// Maximum thrust of one rotor, N.
    pub f_max_n: f64,
    /// Gravitational acceleration G, m/s².
    pub gravity_mps2: f64,
}

impl Default for VehicleSpec {
    fn default() -> Self {
        Self {
            mass_kg: 0.63,
            inertia_h_kgm2: 2.5e-3,
            inertia_v_kgm2: 4.6e-3,
            arm_m: 0.11,
            kappa_m: 0.016,
            f_max_n: 3.0,
            gravity_mps2: 9.8,
        }
    }
}

/// One rotor given explicitly in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorSpec {
    /// Position of the rotor hub in the body frame, m.
    pub position_m: [f64; 3],
    /// Orientation `R_cr = R_z(yaw) R_y(pitch) R_x(roll)` as `[roll, pitch, yaw]`, rad.
    pub rpy_rad: [f64; 3],
    /// Spin direction ς ∈ {−1, +1} (sign of the counter torque about the thrust axis).
    pub spin: i8,
}

/// How the rotors are laid out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum StructureSpec {
    /// Symmetric coplanar tilted rotors (Definition 3.2) with tilt angles β, γ (rad).
    Sctr { beta_rad: f64, gamma_rad: f64 },
    /// Parallel coplanar tilted rotors (Definition 3.3) with tilt angles β, γ (rad).
    Pctr { beta_rad: f64, gamma_rad: f64 },
    /// Six explicit rotors.
    Rotors { rotors: Vec<RotorSpec> },
}

impl Default for StructureSpec {
    /// The experimental vehicle of Section 3.4.2: sideward tilt only, γ = 0.4234 rad.
    fn default() -> Self {
        StructureSpec::Sctr {
            beta_rad: 0.0,
            gamma_rad: 0.4234,
        }
    }
}

/// Errors building an airframe.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AirframeError {
    #[error("a structure needs exactly 6 rotors, got {0}")]
    RotorCount(usize),
    #[error("rotor {0}: spin must be +1 or -1")]
    Spin(usize),
    #[error("the structure is not fully actuated: its wrench map is singular")]
    Singular,
    #[error("vehicle constants must be positive and finite ({0})")]
    Constant(&'static str),
}

/// A rigid hexarotor: mass properties, rotor geometry and its wrench map.
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    pub mass: f64,
    pub inertia: Matrix3<f64>,
    pub kappa: f64,
    pub f_max: f64,
    pub gravity: f64,
    /// Rotor positions in the body frame, m.
    pub rotor_pos: [Vector3<f64>; 6],
    /// Unit thrust axes `R_cr e₃` in the body frame.
    pub rotor_axis: [Vector3<f64>; 6],
    /// Spin directions ς_i.
    pub spin: [f64; 6],
    /// Wrench map `A`: body wrench `[f; τ] = A · thrusts` (3.12, the matrix being inverted).
    pub wrench_map: Matrix6<f64>,
    /// `A⁻¹`.
    pub mixer: Matrix6<f64>,
}

impl Airframe {
    /// Builds the airframe from the vehicle constants and a structure.
    pub fn new(v: &VehicleSpec, s: &StructureSpec) -> Result<Self, AirframeError> {
        for (name, x) in [
            ("mass_kg", v.mass_kg),
            ("inertia_h_kgm2", v.inertia_h_kgm2),
            ("inertia_v_kgm2", v.inertia_v_kgm2),
            ("f_max_n", v.f_max_n),
        ] {
            if !(x.is_finite() && x > 0.0) {
                return Err(AirframeError::Constant(name));
            }
        }
        if !(v.gravity_mps2.is_finite() && v.gravity_mps2 >= 0.0) {
            return Err(AirframeError::Constant("gravity_mps2"));
        }
        if !(v.kappa_m.is_finite() && v.arm_m.is_finite()) {
            return Err(AirframeError::Constant("kappa_m/arm_m"));
        }
        let mut pos = [Vector3::zeros(); 6];
        let mut rot = [Matrix3::identity(); 6];
        let mut spin = [0.0; 6];
        match s {
            StructureSpec::Sctr {
                beta_rad,
                gamma_rad,
            }
            | StructureSpec::Pctr {
                beta_rad,
                gamma_rad,
            } => {
                let parallel = matches!(s, StructureSpec::Pctr { .. });
                for i in 0..6 {
                    let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                    let rz = rot_z(i as f64 * core::f64::consts::PI / 3.0);
                    let beta = if parallel { sign * beta_rad } else { *beta_rad };
                    rot[i] = rz * rot_y(beta) * rot_x(sign * gamma_rad);
                    pos[i] = rz * Vector3::new(v.arm_m, 0.0, 0.0);
                    spin[i] = sign;
                }
            }
            StructureSpec::Rotors { rotors } => {
                if rotors.len() != 6 {
                    return Err(AirframeError::RotorCount(rotors.len()));
                }
                for (i, r) in rotors.iter().enumerate() {
                    if r.spin != 1 && r.spin != -1 {
                        return Err(AirframeError::Spin(i));
                    }
                    pos[i] = Vector3::from(r.position_m);
                    rot[i] = from_rpy(&Vector3::from(r.rpy_rad));
                    spin[i] = f64::from(r.spin);
                }
            }
        }
        let axis = rot.map(|r| r * Vector3::z());
        let mut a = Matrix6::zeros();
        for i in 0..6 {
            let t = pos[i].cross(&axis[i]) + axis[i] * (spin[i] * v.kappa_m);
            a.fixed_view_mut::<3, 1>(0, i).copy_from(&axis[i]);
            a.fixed_view_mut::<3, 1>(3, i).copy_from(&t);
        }
        let mixer = a.try_inverse().ok_or(AirframeError::Singular)?;
        if a.determinant().abs() < 1e-9 {
            return Err(AirframeError::Singular);
        }
        Ok(Self {
            mass: v.mass_kg,
            inertia: Matrix3::from_diagonal(&Vector3::new(
                v.inertia_h_kgm2,
                v.inertia_h_kgm2,
                v.inertia_v_kgm2,
            )),
            kappa: v.kappa_m,
            f_max: v.f_max_n,
            gravity: v.gravity_mps2,
            rotor_pos: pos,
            rotor_axis: axis,
            spin,
            wrench_map: a,
            mixer,
        })
    }

    /// The body wrench `[f; τ]` (N, N·m) produced by rotor thrusts `f` (N), (3.1).
    pub fn wrench(&self, thrusts: &[f64; 6]) -> Vector6<f64> {
        self.wrench_map * Vector6::from_column_slice(thrusts)
    }

    /// Rotor thrusts (N) realising body wrench `w` exactly, unclamped (3.12).
    pub fn allocate(&self, w: &Vector6<f64>) -> [f64; 6] {
        let f = self.mixer * w;
        [f[0], f[1], f[2], f[3], f[4], f[5]]
    }

    /// Rotor thrusts for `w` clamped to `[0, f_max]`; the flag tells whether any was clipped.
    pub fn allocate_saturating(&self, w: &Vector6<f64>) -> ([f64; 6], bool) {
        let mut f = self.allocate(w);
        let mut sat = false;
        for x in &mut f {
            let c = if x.is_finite() {
                x.clamp(0.0, self.f_max)
            } else {
                0.0
            };
            if (c - *x).abs() > 1e-9 || !x.is_finite() {
                sat = true;
            }
            *x = c;
        }
        (f, sat)
    }

    /// Body wrench holding the vehicle still at attitude `r` against gravity.
    pub fn hover_wrench(&self, r: &Matrix3<f64>) -> Vector6<f64> {
        let f = r.transpose() * Vector3::new(0.0, 0.0, self.mass * self.gravity);
        Vector6::new(f.x, f.y, f.z, 0.0, 0.0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrench_map_columns_match_rotor_wrench_transform() {
        // Each column is Ad_{g_rc}ᵀ [0 0 1 0 0 ςκ]ᵀ written out: [R e3; p × R e3 + ςκ R e3].
        let af = Airframe::new(
            &VehicleSpec::default(),
            &StructureSpec::Sctr {
                beta_rad: 0.2,
                gamma_rad: 0.5,
            },
        )
        .unwrap();
        for i in 0..6 {
            let mut f = [0.0; 6];
            f[i] = 2.0;
            let w = af.wrench(&f);
            let axis = af.rotor_axis[i];
            assert!((axis.norm() - 1.0).abs() < 1e-12);
            assert!((w.fixed_rows::<3>(0) - axis * 2.0).norm() < 1e-12);
            let torque =
                af.rotor_pos[i].cross(&(axis * 2.0)) + axis * (2.0 * af.spin[i] * af.kappa);
            assert!((w.fixed_rows::<3>(3) - torque).norm() < 1e-12);
        }
    }

    #[test]
    fn allocation_inverts_the_wrench_map() {
        let af = Airframe::new(&VehicleSpec::default(), &StructureSpec::default()).unwrap();
        let w = Vector6::new(0.3, -0.2, 6.0, 0.01, -0.02, 0.005);
        let f = af.allocate(&w);
        assert!((af.wrench(&f) - w).norm() < 1e-12);
    }

    #[test]
    fn untilted_structure_is_rejected() {
        let e = Airframe::new(
            &VehicleSpec::default(),
            &StructureSpec::Sctr {
                beta_rad: 0.0,
                gamma_rad: 0.0,
            },
        );
        assert_eq!(e.unwrap_err(), AirframeError::Singular);
    }

    #[test]
    fn explicit_rotors_equal_the_preset() {
        let g = 0.4234;
        let rotors = (0..6)
            .map(|i| {
                let s = if i % 2 == 0 { 1.0 } else { -1.0 };
                let a = i as f64 * core::f64::consts::PI / 3.0;
                RotorSpec {
                    position_m: [0.11 * a.cos(), 0.11 * a.sin(), 0.0],
                    rpy_rad: [s * g, 0.0, a],
                    spin: s as i8,
                }
            })
            .collect();
        let a = Airframe::new(&VehicleSpec::default(), &StructureSpec::Rotors { rotors }).unwrap();
        let b = Airframe::new(&VehicleSpec::default(), &StructureSpec::default()).unwrap();
        assert!((a.wrench_map - b.wrench_map).norm() < 1e-12);
    }
}
