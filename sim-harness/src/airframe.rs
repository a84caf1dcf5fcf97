//! The simulated airframe: the core's hexarotor [`Structure`] and [`Allocator`] (the wrench
//! map (3.1)/(3.12) the plant integrates and the low-level mixer inverts) built from the
//! scenario's `[vehicle]` and `[structure]` tables.
//!
//! The tables use the same keys as the ground tools' vehicle and structure files:
//! `[vehicle]` `mass_kg`, `inertia_kg_m2` (diagonal or 3×3 rows), `arm_m`, `kappa_m`,
//! `f_max_n`, `f_min_n`, `gravity_m_s2`; `[structure]` either `class = "sctr" | "pctr"` with
//! `beta`, `gamma` (rad), or six `[[structure.rotors]]` with `pos`, `axis` or `rot`, `spin`.

use fahex_core::alloc::{AllocError, Allocator, SaturationReport};
use fahex_core::model::{rotation_to_axis, ModelError, Rotor, Structure, Vehicle};
use nalgebra::{Matrix3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Inertia as written in a scenario: the diagonal or the full matrix (rows), kg·m².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Inertia {
    Diagonal([f64; 3]),
    Full([[f64; 3]; 3]),
}

impl Inertia {
    pub fn matrix(&self) -> Matrix3<f64> {
        match self {
            Inertia::Diagonal(d) => Matrix3::from_diagonal(&Vector3::from(*d)),
            Inertia::Full(m) => Matrix3::from_fn(|i, j| m[i][j]),
        }
    }
}

/// Vehicle constants (defaults: Table 3.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSpec {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Inertia about the centre of mass, body frame, kg·m².
    pub inertia_kg_m2: Inertia,
    /// Distance from the centre of mass to each rotor, m.
    pub arm_m: f64,
    /// Counter-torque coefficient κ = k_τ/k_f, m.
    pub kappa_m: f64,
    /// Upper thrust limit of each rotor, N.
    pub f_max_n: f64,
    /// Lower thrust limit of each rotor while armed, N.
    pub f_min_n: f64,
    /// Gravitational acceleration G, m/s².
    pub gravity_m_s2: f64,
}

impl Default for VehicleSpec {
    fn default() -> Self {
        let v = Vehicle::table_3_2();
        Self {
            mass_kg: v.mass,
            inertia_kg_m2: Inertia::Diagonal([v.i_h(), v.i_h(), v.i_v()]),
            arm_m: v.arm,
            kappa_m: v.kappa,
            f_max_n: v.f_max,
            f_min_n: v.f_min,
            gravity_m_s2: v.gravity,
        }
    }
}

impl VehicleSpec {
    pub fn vehicle(&self) -> Vehicle {
        Vehicle {
            mass: self.mass_kg,
            inertia: self.inertia_kg_m2.matrix(),
            arm: self.arm_m,
            kappa: self.kappa_m,
            f_min: self.f_min_n,
            f_max: self.f_max_n,
            gravity: self.gravity_m_s2,
        }
    }
}

/// One rotor given explicitly in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorSpec {
    /// Position of the rotor centre, body frame, m.
    pub pos: [f64; 3],
    /// Thrust direction, body frame (normalised). Give this or `rot`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<[f64; 3]>,
    /// Rotor orientation `R_cr`, rows. Give this or `axis`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rot: Option<[[f64; 3]; 3]>,
    /// Spin direction ς ∈ {−1, +1}.
    pub spin: i8,
}

/// The rotor layout: a class with its tilt angles, or six explicit rotors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StructureSpec {
    /// `"sctr"` (Definition 3.2) or `"pctr"` (Definition 3.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
    /// Tilt angle β, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// Tilt angle γ, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// Six explicit rotors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotors: Option<Vec<RotorSpec>>,
}

impl Default for StructureSpec {
    /// The experimental vehicle of Section 3.4.2: sideward tilt only, γ = 0.4234 rad.
    fn default() -> Self {
        Self::class("sctr", 0.0, 0.4234)
    }
}

impl StructureSpec {
    pub fn class(class: &str, beta: f64, gamma: f64) -> Self {
        Self {
            class: Some(class.to_string()),
            beta: Some(beta),
            gamma: Some(gamma),
            rotors: None,
        }
    }
}

/// Errors building an airframe.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AirframeError {
    #[error("structure: {0}")]
    Spec(String),
    #[error("{0}")]
    Model(ModelError),
    #[error("{0}")]
    Alloc(AllocError),
}

/// A rigid hexarotor: its structure, mass properties and allocation.
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    pub structure: Structure,
    pub allocator: Allocator,
    /// Mass, kg.
    pub mass: f64,
    /// Inertia about the centre of mass, body frame, kg·m².
    pub inertia: Matrix3<f64>,
    /// The vehicle's per-rotor thrust limit (the `thrust_body` scale is `6 f_max`), N.
    pub f_max: f64,
    /// G, m/s².
    pub gravity: f64,
}

impl Airframe {
    /// Builds the airframe from the vehicle constants and a structure.
    pub fn new(v: &VehicleSpec, s: &StructureSpec) -> Result<Self, AirframeError> {
        let vehicle = v.vehicle();
        vehicle.validate().map_err(AirframeError::Model)?;
        let spec = |m: &str| AirframeError::Spec(m.to_string());
        let structure = match (&s.class, &s.rotors) {
            (Some(class), None) => {
                let beta = s.beta.ok_or_else(|| spec("`beta` missing (rad)"))?;
                let gamma = s.gamma.ok_or_else(|| spec("`gamma` missing (rad)"))?;
                match class.as_str() {
                    "sctr" => Structure::sctr(&vehicle, beta, gamma),
                    "pctr" => Structure::pctr(&vehicle, beta, gamma),
                    _ => return Err(spec("`class` must be \"sctr\" or \"pctr\"")),
                }
                .map_err(AirframeError::Model)?
            }
            (None, Some(rotors)) => {
                if rotors.len() != 6 {
                    return Err(spec("`rotors` needs exactly 6 entries"));
                }
                let mut out = [Rotor {
                    pos: Vector3::zeros(),
                    rot: Matrix3::identity(),
                    spin: 1,
                }; 6];
                for (i, r) in rotors.iter().enumerate() {
                    let rot = match (r.axis, r.rot) {
                        (Some(a), None) => {
                            rotation_to_axis(&Vector3::from(a)).ok_or_else(|| {
                                AirframeError::Spec(format!(
                                    "rotors[{i}].axis must be finite and nonzero"
                                ))
                            })?
                        }
                        (None, Some(m)) => Matrix3::from_fn(|a, b| m[a][b]),
                        _ => {
                            return Err(AirframeError::Spec(format!(
                                "rotors[{i}]: give exactly one of `axis` and `rot`"
                            )))
                        }
                    };
                    out[i] = Rotor {
                        pos: Vector3::from(r.pos),
                        rot,
                        spin: r.spin,
                    };
                }
                Structure::from_rotors(&vehicle, out).map_err(AirframeError::Model)?
            }
            _ => {
                return Err(spec(
                    "give either `class` (with `beta`, `gamma`) or `rotors`",
                ))
            }
        };
        let allocator = Allocator::new(&structure).map_err(AirframeError::Alloc)?;
        Ok(Self {
            structure,
            allocator,
            mass: vehicle.mass,
            inertia: vehicle.inertia,
            f_max: vehicle.f_max,
            gravity: vehicle.gravity,
        })
    }

    /// Upper thrust limit of rotor `i`, N.
    pub fn rotor_f_max(&self, i: usize) -> f64 {
        self.structure.f_max[i]
    }

    /// The body wrench `[f; τ]` (N, N·m) produced by rotor thrusts `f` (N), (3.1).
    pub fn wrench(&self, thrusts: &[f64; 6]) -> Vector6<f64> {
        self.allocator.wrench(thrusts)
    }

    /// Rotor thrusts (N) realising body wrench `w` exactly, without limits (3.12); zeros for a
    /// non-finite request.
    pub fn allocate(&self, w: &Vector6<f64>) -> [f64; 6] {
        self.allocator.unconstrained(w).unwrap_or([0.0; 6])
    }

    /// Rotor thrusts within the limits for `w`, keeping the torque first (the core's
    /// saturating allocation); zeros and `None` for a non-finite request.
    pub fn allocate_saturating(&self, w: &Vector6<f64>) -> ([f64; 6], Option<SaturationReport>) {
        match self.allocator.allocate_saturating(w) {
            Ok((f, r)) => (f, Some(r)),
            Err(_) => ([0.0; 6], None),
        }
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
    fn explicit_rotors_equal_the_preset() {
        let g: f64 = 0.4234;
        let rotors = (0..6)
            .map(|i| {
                let s = if i % 2 == 0 { 1.0 } else { -1.0 };
                let a = i as f64 * core::f64::consts::PI / 3.0;
                // R_z(a) R_x(s γ) e3.
                let axis = [s * g.sin() * a.sin(), -s * g.sin() * a.cos(), g.cos()];
                RotorSpec {
                    pos: [0.11 * a.cos(), 0.11 * a.sin(), 0.0],
                    axis: Some(axis),
                    rot: None,
                    spin: s as i8,
                }
            })
            .collect();
        let spec = StructureSpec {
            class: None,
            beta: None,
            gamma: None,
            rotors: Some(rotors),
        };
        let a = Airframe::new(&VehicleSpec::default(), &spec).unwrap();
        let b = Airframe::new(&VehicleSpec::default(), &StructureSpec::default()).unwrap();
        assert!((a.allocator.matrix() - b.allocator.matrix()).norm() < 1e-12);
    }

    #[test]
    fn untilted_structure_and_bad_specs_are_rejected() {
        let v = VehicleSpec::default();
        assert!(matches!(
            Airframe::new(&v, &StructureSpec::class("sctr", 0.0, 0.0)),
            Err(AirframeError::Alloc(AllocError::NotFullyActuated { .. }))
        ));
        assert!(Airframe::new(&v, &StructureSpec::class("hex", 0.0, 0.4)).is_err());
        let bad = VehicleSpec { mass_kg: -1.0, ..v };
        assert!(Airframe::new(&bad, &StructureSpec::default()).is_err());
    }

    #[test]
    fn saturating_allocation_stays_within_limits() {
        let af = Airframe::new(&VehicleSpec::default(), &StructureSpec::default()).unwrap();
        let (f, r) = af.allocate_saturating(&Vector6::new(0.0, 0.0, 100.0, 0.0, 0.0, 0.01));
        assert!(f.iter().all(|x| (0.0..=3.0).contains(x)));
        assert!(!r.unwrap().is_exact());
        let (f, r) = af.allocate_saturating(&Vector6::new(f64::NAN, 0.0, 1.0, 0.0, 0.0, 0.0));
        assert_eq!((f, r), ([0.0; 6], None));
    }
}
