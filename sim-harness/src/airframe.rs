//! The simulated airframe: the core's hexarotor [`Structure`] and [`Allocator`] (the wrench
//! map (3.1)/(3.12) the plant integrates and the low-level mixer inverts).
//!
//! A scenario describes it with the core's file types ([`VehicleFile`], [`StructureFile`]), the
//! same schema as the vehicle and structure files of the ground tools: `[vehicle]` `mass_kg`,
//! `inertia_kg_m2` (diagonal or 3×3 rows), `arm_m`, `kappa_m`, `f_max_n`, optional `f_min_n`
//! and `gravity_m_s2`; `[structure]` either `class = "sctr" | "pctr"` with `beta`, `gamma`
//! (rad), or six `[[structure.rotors]]` with `pos`, `axis` or `rot`, `spin` and optional
//! per-rotor `f_min_n`, `f_max_n`.

use fahex_core::alloc::{AllocError, Allocator, SaturationReport};
use fahex_core::config::{InertiaFile, InputError, StructureFile, VehicleFile};
use fahex_core::model::{Structure, Vehicle};
use nalgebra::{Matrix3, Vector3, Vector6};

/// Sideward tilt γ of the seed's experimental vehicle (Section 3.4.2, SCTR with β = 0), rad.
pub const EXPERIMENTAL_GAMMA: f64 = 0.4234;

/// The file form of the vehicle `v` (diagonal inertia when `v`'s is diagonal).
pub fn vehicle_file(v: &Vehicle) -> VehicleFile {
    let i = v.inertia;
    let diagonal = (0..3).all(|r| (0..3).all(|c| r == c || i[(r, c)] == 0.0));
    VehicleFile {
        mass_kg: v.mass,
        inertia_kg_m2: if diagonal {
            InertiaFile::Diagonal([i[(0, 0)], i[(1, 1)], i[(2, 2)]])
        } else {
            InertiaFile::Full(core::array::from_fn(|r| {
                core::array::from_fn(|c| i[(r, c)])
            }))
        },
        arm_m: v.arm,
        kappa_m: v.kappa,
        f_max_n: v.f_max,
        f_min_n: v.f_min,
        gravity_m_s2: v.gravity,
    }
}

/// A structure file giving the class (`"sctr"` or `"pctr"`) and its tilt angles (rad).
pub fn class_file(class: &str, beta: f64, gamma: f64) -> StructureFile {
    StructureFile {
        class: Some(class.to_string()),
        beta: Some(beta),
        gamma: Some(gamma),
        rotors: None,
    }
}

/// Puts `table.` in front of the field an input error names (the whole table when none).
pub(crate) fn in_table(mut e: InputError, table: &str) -> InputError {
    e.field = Some(match e.field.take() {
        Some(f) => format!("{table}.{f}"),
        None => table.to_string(),
    });
    e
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
    /// The airframe of `vehicle` with the rotors of `structure`. Fails when the rotors do not
    /// span all six wrench directions.
    pub fn new(vehicle: &Vehicle, structure: Structure) -> Result<Self, AllocError> {
        let allocator = Allocator::new(&structure)?;
        Ok(Self {
            structure,
            allocator,
            mass: vehicle.mass,
            inertia: vehicle.inertia,
            f_max: vehicle.f_max,
            gravity: vehicle.gravity,
        })
    }

    /// The seed's experimental vehicle: `vehicle` with the SCTR rotors β = 0,
    /// γ = [`EXPERIMENTAL_GAMMA`].
    pub fn experimental(vehicle: &Vehicle) -> Result<Self, AllocError> {
        let s = Structure::sctr(vehicle, 0.0, EXPERIMENTAL_GAMMA)
            .map_err(AllocError::InvalidStructure)?;
        Self::new(vehicle, s)
    }

    /// The airframe of a scenario's `[vehicle]` and `[structure]` tables. Errors name
    /// `origin` and the key (`vehicle.mass_kg`, `structure.rotors[2].spin`, or `structure`
    /// when the rotors are not fully actuated).
    pub fn from_files(
        vehicle: &VehicleFile,
        structure: &StructureFile,
        origin: &str,
    ) -> Result<Self, InputError> {
        let v = vehicle
            .to_vehicle(origin)
            .map_err(|e| in_table(e, "vehicle"))?;
        let s = structure
            .to_structure(&v, origin)
            .map_err(|e| in_table(e, "structure"))?;
        Self::new(&v, s).map_err(|e| InputError::field(origin, "structure", e.to_string()))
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

    /// The body force, N, that PX4's normalised `thrust_body` of 1 stands for on each body
    /// axis (x, y, z): PX4's pseudo-inverse allocation divides each thrust column of the
    /// pseudo-inverse effectiveness (rotor output u in [0, 1], thrust f_max·u) by the mean
    /// magnitude of its non-zero entries; an axis no rotor serves takes the z scale. The
    /// effectiveness here is built from this airframe's wrench of each rotor at full output.
    pub fn px4_thrust_scale_n(&self) -> [f64; 3] {
        let fallback = [6.0 * self.f_max; 3];
        let mut b = nalgebra::Matrix6::zeros();
        for i in 0..6 {
            let mut u = [0.0; 6];
            u[i] = self.rotor_f_max(i);
            b.set_column(i, &self.wrench(&u));
        }
        let Ok(pinv) = b.pseudo_inverse(1e-9) else {
            return fallback;
        };
        let column = |j: usize| {
            let col = pinv.column(j);
            let entries = col.iter().map(|x| x.abs()).filter(|&m| m > 1.2e-7);
            let (n, sum) = entries.fold((0.0, 0.0), |(n, s), m| (n + 1.0, s + m));
            (n > 0.0).then(|| n / sum)
        };
        let Some(z) = column(2) else {
            return fallback;
        };
        [column(0).unwrap_or(z), column(1).unwrap_or(z), z]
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
    use fahex_core::alloc::allocation_matrix;
    use fahex_core::config::RotorFile;

    #[test]
    fn explicit_rotors_equal_the_preset() {
        let g = EXPERIMENTAL_GAMMA;
        let rotors = (0..6)
            .map(|i| {
                let s = if i % 2 == 0 { 1.0 } else { -1.0 };
                let a = i as f64 * core::f64::consts::PI / 3.0;
                // R_z(a) R_x(s γ) e3.
                let axis = [s * g.sin() * a.sin(), -s * g.sin() * a.cos(), g.cos()];
                RotorFile {
                    pos: [0.11 * a.cos(), 0.11 * a.sin(), 0.0],
                    axis: Some(axis),
                    rot: None,
                    spin: s as i8,
                    f_min_n: None,
                    f_max_n: None,
                }
            })
            .collect();
        let spec = StructureFile {
            class: None,
            beta: None,
            gamma: None,
            rotors: Some(rotors),
        };
        let v = vehicle_file(&Vehicle::table_3_2());
        let a = Airframe::from_files(&v, &spec, "s.toml").unwrap();
        let b = Airframe::experimental(&Vehicle::table_3_2()).unwrap();
        assert!((a.allocator.matrix() - b.allocator.matrix()).norm() < 1e-12);
        assert_eq!(a.mass, b.mass);
        assert_eq!(a.inertia, b.inertia);
    }

    #[test]
    fn vehicle_file_round_trips() {
        let mut v = Vehicle::table_3_2();
        assert_eq!(vehicle_file(&v).to_vehicle("x").unwrap(), v);
        assert!(matches!(
            vehicle_file(&v).inertia_kg_m2,
            InertiaFile::Diagonal(_)
        ));
        v.inertia[(0, 1)] = 1e-4;
        v.inertia[(1, 0)] = 1e-4;
        assert!(matches!(
            vehicle_file(&v).inertia_kg_m2,
            InertiaFile::Full(_)
        ));
        assert_eq!(vehicle_file(&v).to_vehicle("x").unwrap(), v);
        let s = class_file("pctr", 0.3, 0.1).to_structure(&v, "x").unwrap();
        assert_eq!(
            allocation_matrix(&s),
            allocation_matrix(&Structure::pctr(&v, 0.3, 0.1).unwrap())
        );
    }

    #[test]
    fn bad_tables_are_rejected_naming_the_key() {
        let v = vehicle_file(&Vehicle::table_3_2());
        let err = |v: &VehicleFile, s: &StructureFile| {
            let e = Airframe::from_files(v, s, "sc.toml").unwrap_err();
            (e.field.clone().unwrap_or_default(), e.to_string())
        };
        let (f, msg) = err(&v, &class_file("sctr", 0.0, 0.0));
        assert_eq!(f, "structure", "{msg}");
        assert!(msg.contains("not fully actuated"), "{msg}");
        let (f, msg) = err(&v, &class_file("hex", 0.0, 0.4));
        assert_eq!(f, "structure.class", "{msg}");
        let bad = VehicleFile { mass_kg: -1.0, ..v };
        let (f, msg) = err(&bad, &class_file("sctr", 0.0, 0.4));
        assert_eq!(f, "vehicle.mass_kg", "{msg}");
        assert!(
            msg.starts_with("sc.toml: field `vehicle.mass_kg`: "),
            "{msg}"
        );
        let none = StructureFile {
            class: None,
            beta: None,
            gamma: None,
            rotors: None,
        };
        let (f, msg) = err(&v, &none);
        assert_eq!(f, "structure", "{msg}");
    }

    #[test]
    fn saturating_allocation_stays_within_limits() {
        let af = Airframe::experimental(&Vehicle::table_3_2()).unwrap();
        let (f, r) = af.allocate_saturating(&Vector6::new(0.0, 0.0, 100.0, 0.0, 0.0, 0.01));
        assert!(f.iter().all(|x| (0.0..=3.0).contains(x)));
        assert!(!r.unwrap().is_exact());
        let (f, r) = af.allocate_saturating(&Vector6::new(f64::NAN, 0.0, 1.0, 0.0, 0.0, 0.0));
        assert_eq!((f, r), ([0.0; 6], None));
    }
}
