//! Hexarotor model: vehicle constants, rotors and the hexarotor structure of Definition 3.1,
//! with constructors for the SCTR (Definition 3.2), PCTR (Definition 3.3) and general tilted
//! (GTR) classes and for arbitrary nonplanar layouts.
//!
//! All quantities are SI (m, kg, kg·m², N, rad) and expressed in the body frame Σ_c, whose
//! origin is the centre of mass.
//!
//! Submodules: [`planar`] (Theorem 3.1 / Lemma 3.1: sliding rotors onto a plane) and
//! [`classify`](mod@classify) (recognising SCTR / PCTR and recovering their tilt angles).

pub mod classify;
pub mod planar;

pub use classify::{classify, classify_with_tolerance, Class, Classification, Fit};
pub use planar::{best_plane_normal, planarize, planarize_onto, PlanarizeError, Planarized};

use core::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2, FRAC_PI_3};
use core::fmt;

use nalgebra::{Matrix3, Vector3};

use crate::lie::{rot_x, rot_y, rot_z};

/// Default gravitational acceleration G in m/s² (the value the reference uses).
pub const GRAVITY_DEFAULT: f64 = 9.8;

/// Relative tolerance used when checking that a matrix is a rotation or symmetric.
const MATRIX_TOL: f64 = 1e-9;

/// Names a field of a [`Vehicle`] or [`Structure`] (rotor indices are 0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// Vehicle mass m.
    Mass,
    /// Inertia matrix 𝓘_c.
    Inertia,
    /// Arm radius r.
    Arm,
    /// Counter-torque constant κ.
    Kappa,
    /// Lower thrust limit of the vehicle.
    FMin,
    /// Upper thrust limit of the vehicle.
    FMax,
    /// Gravitational acceleration G.
    Gravity,
    /// Tilt angle β.
    Beta,
    /// Tilt angle γ.
    Gamma,
    /// Position p_cri of a rotor.
    RotorPos(usize),
    /// Orientation R_cri of a rotor.
    RotorRot(usize),
    /// Spin direction ς_i of a rotor.
    RotorSpin(usize),
    /// Lower thrust limit of a rotor.
    RotorFMin(usize),
    /// Upper thrust limit of a rotor.
    RotorFMax(usize),
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Field::Mass => f.write_str("mass"),
            Field::Inertia => f.write_str("inertia"),
            Field::Arm => f.write_str("arm"),
            Field::Kappa => f.write_str("kappa"),
            Field::FMin => f.write_str("f_min"),
            Field::FMax => f.write_str("f_max"),
            Field::Gravity => f.write_str("gravity"),
            Field::Beta => f.write_str("beta"),
            Field::Gamma => f.write_str("gamma"),
            Field::RotorPos(i) => write!(f, "rotor {} position", i + 1),
            Field::RotorRot(i) => write!(f, "rotor {} orientation", i + 1),
            Field::RotorSpin(i) => write!(f, "rotor {} spin", i + 1),
            Field::RotorFMin(i) => write!(f, "rotor {} f_min", i + 1),
            Field::RotorFMax(i) => write!(f, "rotor {} f_max", i + 1),
        }
    }
}

/// Why a vehicle or structure is rejected; each variant names the offending field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ModelError {
    /// The field holds NaN or an infinity.
    NonFinite(Field),
    /// The field must be strictly positive.
    NotPositive(Field),
    /// The field must be non-negative.
    Negative(Field),
    /// The matrix is not symmetric positive definite.
    NotSpd(Field),
    /// The matrix is not a rotation (orthonormal with determinant +1).
    NotRotation(Field),
    /// The spin is not ±1.
    BadSpin(Field),
    /// The upper thrust limit is below the lower one.
    EmptyRange(Field),
    /// The angle lies outside (−π/2, π/2).
    AngleOutOfRange(Field),
}

impl ModelError {
    /// The field the error is about.
    pub fn field(&self) -> Field {
        match *self {
            ModelError::NonFinite(f)
            | ModelError::NotPositive(f)
            | ModelError::Negative(f)
            | ModelError::NotSpd(f)
            | ModelError::NotRotation(f)
            | ModelError::BadSpin(f)
            | ModelError::EmptyRange(f)
            | ModelError::AngleOutOfRange(f) => f,
        }
    }

    /// A short reason, without the field name.
    pub fn reason(&self) -> &'static str {
        match self {
            ModelError::NonFinite(_) => "must be finite",
            ModelError::NotPositive(_) => "must be positive",
            ModelError::Negative(_) => "must not be negative",
            ModelError::NotSpd(_) => "must be symmetric positive definite",
            ModelError::NotRotation(_) => "must be a rotation matrix",
            ModelError::BadSpin(_) => "must be 1 or -1",
            ModelError::EmptyRange(_) => "must not be below the lower thrust limit",
            ModelError::AngleOutOfRange(_) => "must lie strictly between -pi/2 and pi/2",
        }
    }
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.field(), self.reason())
    }
}

/// Vehicle constants independent of the rotor layout (Table 3.2 lists the experimental ones).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// Mass m, kg.
    pub mass: f64,
    /// Inertia 𝓘_c about the centre of mass in the body frame, kg·m²
    /// (`diag(I_h, I_h, I_v)` for the symmetric classes).
    pub inertia: Matrix3<f64>,
    /// Distance r from the centre of mass to each rotor, m.
    pub arm: f64,
    /// Counter-torque constant κ = k_τ / k_f, m (torque per unit thrust).
    pub kappa: f64,
    /// Lower thrust limit of each rotor, N.
    pub f_min: f64,
    /// Upper thrust limit of each rotor, N.
    pub f_max: f64,
    /// Gravitational acceleration G, m/s².
    pub gravity: f64,
}

impl Vehicle {
    /// A vehicle with axially symmetric inertia `diag(i_h, i_h, i_v)`, `f_min = 0` and
    /// `G = 9.8`. Not validated; call [`Vehicle::validate`].
    pub fn symmetric(mass: f64, i_h: f64, i_v: f64, arm: f64, kappa: f64, f_max: f64) -> Self {
        Vehicle {
            mass,
            inertia: Matrix3::from_diagonal(&Vector3::new(i_h, i_h, i_v)),
            arm,
            kappa,
            f_min: 0.0,
            f_max,
            gravity: GRAVITY_DEFAULT,
        }
    }

    /// The experimental vehicle of Table 3.2: m = 0.63 kg, I_h = 2.5e-3 kg·m²,
    /// I_v = 4.6e-3 kg·m², r = 0.11 m, κ = 0.016 m, f_max = 3 N.
    pub fn table_3_2() -> Self {
        Self::symmetric(0.63, 2.5e-3, 4.6e-3, 0.11, 0.016, 3.0)
    }

    /// The normalised vehicle of section 3.3.4: r = m = 1, 𝓘 = I₃, κ = 0.01, and a thrust
    /// limit (1e6 N) large enough never to matter.
    pub fn unit() -> Self {
        Self::symmetric(1.0, 1.0, 1.0, 1.0, 0.01, 1.0e6)
    }

    /// The horizontal principal moment I_h = 𝓘[(0, 0)].
    pub fn i_h(&self) -> f64 {
        self.inertia[(0, 0)]
    }

    /// The vertical principal moment I_v = 𝓘[(2, 2)].
    pub fn i_v(&self) -> f64 {
        self.inertia[(2, 2)]
    }

    /// Checks every field: finite, m > 0, r > 0, κ ≥ 0, 0 ≤ f_min ≤ f_max, f_max > 0,
    /// G ≥ 0, 𝓘 symmetric positive definite.
    pub fn validate(&self) -> Result<(), ModelError> {
        positive(self.mass, Field::Mass)?;
        inertia_ok(&self.inertia)?;
        positive(self.arm, Field::Arm)?;
        non_negative(self.kappa, Field::Kappa)?;
        non_negative(self.f_min, Field::FMin)?;
        positive(self.f_max, Field::FMax)?;
        if self.f_max < self.f_min {
            return Err(ModelError::EmptyRange(Field::FMax));
        }
        non_negative(self.gravity, Field::Gravity)
    }
}

impl Default for Vehicle {
    /// The default vehicle is the experimental one, [`Vehicle::table_3_2`].
    fn default() -> Self {
        Self::table_3_2()
    }
}

/// One rotor: where it sits, how it is oriented, which way it spins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotor {
    /// Position p_cri of the rotor centre in the body frame, m.
    pub pos: Vector3<f64>,
    /// Orientation R_cri of the rotor frame; its third column is the thrust direction.
    pub rot: Matrix3<f64>,
    /// Spin direction ς_i ∈ {−1, 1}: the counter torque is ς_i κ f_i about the thrust axis.
    pub spin: i8,
}

impl Rotor {
    /// A rotor at `pos` whose thrust points along `axis` (normalised here), with the rotor
    /// frame from [`rotation_to_axis`]. `None` when `axis` is zero or not finite.
    pub fn from_axis(pos: Vector3<f64>, axis: &Vector3<f64>, spin: i8) -> Option<Self> {
        Some(Rotor {
            pos,
            rot: rotation_to_axis(axis)?,
            spin,
        })
    }

    /// Unit thrust direction `R_cri e3` in the body frame.
    pub fn axis(&self) -> Vector3<f64> {
        self.rot.column(2).into_owned()
    }
}

/// The rotation of least angle taking e3 to `axis / ‖axis‖` (a half turn about x for −e3).
/// `None` when `axis` is zero or not finite.
pub fn rotation_to_axis(axis: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let n = axis.norm();
    if !n.is_finite() || n <= f64::MIN_POSITIVE {
        return None;
    }
    let t = axis / n;
    // Rodrigues for the rotation e3 → t: R = c I + [k]× + (1/(1+c)) k kᵀ with k = e3 × t.
    let c = t.z;
    if c < -1.0 + 1e-12 {
        return Some(rot_x(core::f64::consts::PI));
    }
    let k = Vector3::new(-t.y, t.x, 0.0);
    let r = Matrix3::identity() * c + crate::lie::hat3(&k) + k * k.transpose() / (1.0 + c);
    Some(r)
}

/// A hexarotor structure (Definition 3.1) together with its thrust limits and gravity: plain
/// data, everything needed for allocation and manipulability analysis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Structure {
    /// The six rotors, in the order of the thrust vector (f₁..f₆).
    pub rotors: [Rotor; 6],
    /// Mass m, kg.
    pub mass: f64,
    /// Inertia 𝓘_c about the centre of mass in the body frame, kg·m².
    pub inertia: Matrix3<f64>,
    /// Counter-torque constant κ, m.
    pub kappa: f64,
    /// Lower thrust limit of each rotor, N.
    pub f_min: [f64; 6],
    /// Upper thrust limit of each rotor, N.
    pub f_max: [f64; 6],
    /// Gravitational acceleration G, m/s².
    pub gravity: f64,
}

/// Angle θ_i = (i−1)π/3 of rotor `i` (0-based here) around the hexagon.
pub fn hexagon_angle(i: usize) -> f64 {
    i as f64 * FRAC_PI_3
}

/// (−1)^(i−1) for the 1-based rotor number, i.e. `+1` for even 0-based `i`.
pub fn alternating(i: usize) -> f64 {
    if i % 2 == 0 {
        1.0
    } else {
        -1.0
    }
}

impl Structure {
    /// A structure with arbitrary (possibly nonplanar) rotors and the vehicle's mass, inertia,
    /// κ, limits and gravity (`vehicle.arm` is unused). Validates everything.
    pub fn from_rotors(vehicle: &Vehicle, rotors: [Rotor; 6]) -> Result<Self, ModelError> {
        vehicle.validate()?;
        let s = Structure {
            rotors,
            mass: vehicle.mass,
            inertia: vehicle.inertia,
            kappa: vehicle.kappa,
            f_min: [vehicle.f_min; 6],
            f_max: [vehicle.f_max; 6],
            gravity: vehicle.gravity,
        };
        s.validate()?;
        Ok(s)
    }

    /// General tilted-rotor structure: rotors on the regular hexagon of radius r,
    /// `p_i = R_z(θ_i)[r, 0, 0]ᵀ`, `R_cri = R_z(θ_i) R_y(β_i) R_x(γ_i)`, `ς_i = (−1)^(i−1)`,
    /// with independent tilt angles in (−π/2, π/2).
    pub fn gtr(vehicle: &Vehicle, betas: [f64; 6], gammas: [f64; 6]) -> Result<Self, ModelError> {
        for i in 0..6 {
            angle_ok(betas[i], Field::Beta)?;
            angle_ok(gammas[i], Field::Gamma)?;
        }
        vehicle.validate()?;
        let rotors = core::array::from_fn(|i| {
            let rz = rot_z(hexagon_angle(i));
            Rotor {
                pos: rz * Vector3::new(vehicle.arm, 0.0, 0.0),
                rot: rz * rot_y(betas[i]) * rot_x(gammas[i]),
                spin: alternating(i) as i8,
            }
        });
        Self::from_rotors(vehicle, rotors)
    }

    /// Symmetric-coplanar-tilted-rotor structure (Definition 3.2):
    /// `R_cri = R_z(θ_i) R_y(β) R_x((−1)^(i−1) γ)`.
    pub fn sctr(vehicle: &Vehicle, beta: f64, gamma: f64) -> Result<Self, ModelError> {
        Self::gtr(
            vehicle,
            [beta; 6],
            core::array::from_fn(|i| alternating(i) * gamma),
        )
    }

    /// Parallel-coplanar-tilted-rotor structure (Definition 3.3):
    /// `R_cri = R_z(θ_i) R_y((−1)^(i−1) β) R_x((−1)^(i−1) γ)`.
    pub fn pctr(vehicle: &Vehicle, beta: f64, gamma: f64) -> Result<Self, ModelError> {
        Self::gtr(
            vehicle,
            core::array::from_fn(|i| alternating(i) * beta),
            core::array::from_fn(|i| alternating(i) * gamma),
        )
    }

    /// Kaufman et al.'s nonparallel hexarotor: SCTR (and PCTR) with β = 0, γ = atan √2, each
    /// rotor axis perpendicular to its neighbours'.
    pub fn kaufman(vehicle: &Vehicle) -> Result<Self, ModelError> {
        Self::sctr(vehicle, 0.0, libm::atan(core::f64::consts::SQRT_2))
    }

    /// Okuma et al.'s nonplanar hexarotor (section 3.2.3): positions
    /// `p1 = −p4 = a e3, p2 = −p5 = −a e2, p3 = −p6 = a e1`, thrust directions
    /// `t1 = t4 = e2, t2 = t5 = e1, t3 = t6 = e3`, alternating spins `ς = (+, −, +, −, +, −)`.
    ///
    /// The scale is `a = r/√2`, so that the equivalent planar structure (the rotors slid by
    /// ±a along their axes) is the regular hexagon of radius r = `vehicle.arm`; with
    /// [`Vehicle::unit`] this gives the reference's w_d = 2.8284.
    pub fn okuma(vehicle: &Vehicle) -> Result<Self, ModelError> {
        let a = vehicle.arm * FRAC_1_SQRT_2;
        let (e1, e2, e3) = (Vector3::x(), Vector3::y(), Vector3::z());
        let pos = [e3 * a, -e2 * a, e1 * a, -e3 * a, e2 * a, -e1 * a];
        let axes = [e2, e1, e3, e2, e1, e3];
        let rotors = core::array::from_fn(|i| Rotor {
            pos: pos[i],
            // Unit basis vectors are never zero, so the rotation always exists.
            rot: rotation_to_axis(&axes[i]).unwrap_or_else(Matrix3::identity),
            spin: alternating(i) as i8,
        });
        Self::from_rotors(vehicle, rotors)
    }

    /// Checks every field: finite values, m > 0, κ ≥ 0, G ≥ 0, 𝓘 SPD, each rotor
    /// orientation a rotation, each spin ±1, `0 ≤ f_min_i ≤ f_max_i`, `f_max_i > 0`.
    pub fn validate(&self) -> Result<(), ModelError> {
        positive(self.mass, Field::Mass)?;
        inertia_ok(&self.inertia)?;
        non_negative(self.kappa, Field::Kappa)?;
        non_negative(self.gravity, Field::Gravity)?;
        for (i, r) in self.rotors.iter().enumerate() {
            if !r.pos.iter().all(|x| x.is_finite()) {
                return Err(ModelError::NonFinite(Field::RotorPos(i)));
            }
            rotation_ok(&r.rot, Field::RotorRot(i))?;
            if r.spin != 1 && r.spin != -1 {
                return Err(ModelError::BadSpin(Field::RotorSpin(i)));
            }
            non_negative(self.f_min[i], Field::RotorFMin(i))?;
            positive(self.f_max[i], Field::RotorFMax(i))?;
            if self.f_max[i] < self.f_min[i] {
                return Err(ModelError::EmptyRange(Field::RotorFMax(i)));
            }
        }
        Ok(())
    }

    /// The same vehicle described in a rotated body frame: `r_new_old` maps old body
    /// coordinates to new ones (`p' = R p`, `R_cr' = R R_cr`, `𝓘' = R 𝓘 Rᵀ`). `r_new_old`
    /// must be a rotation; the result is not re-validated.
    pub fn rotated(&self, r_new_old: &Matrix3<f64>) -> Self {
        let mut s = *self;
        for r in s.rotors.iter_mut() {
            r.pos = r_new_old * r.pos;
            r.rot = r_new_old * r.rot;
        }
        s.inertia = r_new_old * self.inertia * r_new_old.transpose();
        s
    }

    /// The rotors renumbered: rotor `k` of the result is rotor `order[k]` of `self` (limits
    /// follow their rotor). `None` unless `order` is a permutation of 0..6.
    pub fn permuted(&self, order: &[usize; 6]) -> Option<Self> {
        let mut seen = [false; 6];
        for &o in order {
            if o >= 6 || seen[o] {
                return None;
            }
            seen[o] = true;
        }
        let mut s = *self;
        for (k, &o) in order.iter().enumerate() {
            s.rotors[k] = self.rotors[o];
            s.f_min[k] = self.f_min[o];
            s.f_max[k] = self.f_max[o];
        }
        Some(s)
    }

    /// Each rotor moved along its own thrust axis by `offsets[i]` m: `p_i + c_i R_cri e3`.
    /// By Theorem 3.1 the allocation matrix does not change.
    pub fn slid(&self, offsets: &[f64; 6]) -> Self {
        let mut s = *self;
        for (r, c) in s.rotors.iter_mut().zip(offsets) {
            r.pos += r.axis() * *c;
        }
        s
    }
}

fn finite(x: f64, f: Field) -> Result<(), ModelError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(ModelError::NonFinite(f))
    }
}

fn positive(x: f64, f: Field) -> Result<(), ModelError> {
    finite(x, f)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(ModelError::NotPositive(f))
    }
}

fn non_negative(x: f64, f: Field) -> Result<(), ModelError> {
    finite(x, f)?;
    if x >= 0.0 {
        Ok(())
    } else {
        Err(ModelError::Negative(f))
    }
}

fn angle_ok(a: f64, f: Field) -> Result<(), ModelError> {
    finite(a, f)?;
    if a.abs() < FRAC_PI_2 {
        Ok(())
    } else {
        Err(ModelError::AngleOutOfRange(f))
    }
}

fn inertia_ok(i: &Matrix3<f64>) -> Result<(), ModelError> {
    if !i.iter().all(|x| x.is_finite()) {
        return Err(ModelError::NonFinite(Field::Inertia));
    }
    let scale = i.abs().max();
    if scale <= 0.0 || (i - i.transpose()).abs().max() > MATRIX_TOL * scale {
        return Err(ModelError::NotSpd(Field::Inertia));
    }
    let sym = (i + i.transpose()) * 0.5;
    match nalgebra::Cholesky::new(sym) {
        Some(_) => Ok(()),
        None => Err(ModelError::NotSpd(Field::Inertia)),
    }
}

fn rotation_ok(r: &Matrix3<f64>, f: Field) -> Result<(), ModelError> {
    if !r.iter().all(|x| x.is_finite()) {
        return Err(ModelError::NonFinite(f));
    }
    let orth = (r.transpose() * r - Matrix3::identity()).abs().max();
    if orth > MATRIX_TOL || r.determinant() <= 0.0 {
        return Err(ModelError::NotRotation(f));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate() {
        assert_eq!(Vehicle::table_3_2().validate(), Ok(()));
        assert_eq!(Vehicle::unit().validate(), Ok(()));
    }

    #[test]
    fn validation_names_the_field() {
        let mut v = Vehicle::table_3_2();
        v.mass = -1.0;
        assert_eq!(v.validate(), Err(ModelError::NotPositive(Field::Mass)));
        let mut v = Vehicle::table_3_2();
        v.kappa = f64::NAN;
        assert_eq!(v.validate(), Err(ModelError::NonFinite(Field::Kappa)));
        let mut v = Vehicle::table_3_2();
        v.inertia[(0, 1)] = 1.0;
        assert_eq!(v.validate(), Err(ModelError::NotSpd(Field::Inertia)));
        let mut v = Vehicle::table_3_2();
        v.inertia[(2, 2)] = -1.0;
        assert_eq!(v.validate(), Err(ModelError::NotSpd(Field::Inertia)));
        let mut v = Vehicle::table_3_2();
        v.f_min = 4.0;
        assert_eq!(v.validate(), Err(ModelError::EmptyRange(Field::FMax)));
        assert_eq!(
            Structure::sctr(&Vehicle::table_3_2(), 2.0, 0.0),
            Err(ModelError::AngleOutOfRange(Field::Beta))
        );
        let mut s = Structure::sctr(&Vehicle::table_3_2(), 0.1, 0.2).unwrap();
        s.rotors[3].spin = 0;
        assert_eq!(s.validate(), Err(ModelError::BadSpin(Field::RotorSpin(3))));
        s.rotors[3].spin = 1;
        s.rotors[4].rot[(0, 0)] = 2.0;
        assert_eq!(
            s.validate(),
            Err(ModelError::NotRotation(Field::RotorRot(4)))
        );
    }

    #[test]
    fn rotation_to_axis_maps_e3() {
        for axis in [
            Vector3::new(0.3, -0.2, 0.9),
            Vector3::new(0.0, 0.0, -2.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
        ] {
            let r = rotation_to_axis(&axis).unwrap();
            assert!((r.column(2) - axis.normalize()).norm() < 1e-14);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-14);
            assert!((r.determinant() - 1.0).abs() < 1e-14);
        }
        assert!(rotation_to_axis(&Vector3::zeros()).is_none());
        assert!(rotation_to_axis(&Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
    }

    #[test]
    fn sctr_matches_definition_3_2() {
        let v = Vehicle::table_3_2();
        let (b, g) = (0.3, -0.4);
        let s = Structure::sctr(&v, b, g).unwrap();
        for (i, r) in s.rotors.iter().enumerate() {
            let th = i as f64 * core::f64::consts::PI / 3.0;
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            let want = rot_z(th) * rot_y(b) * rot_x(sign * g);
            assert!((r.rot - want).norm() < 1e-14);
            let p = Vector3::new(v.arm * libm::cos(th), v.arm * libm::sin(th), 0.0);
            assert!((r.pos - p).norm() < 1e-14);
            assert_eq!(r.spin as f64, sign);
        }
    }

    #[test]
    fn okuma_matches_section_3_2_3() {
        let s = Structure::okuma(&Vehicle::unit()).unwrap();
        let a = FRAC_1_SQRT_2;
        assert!((s.rotors[0].pos - Vector3::new(0.0, 0.0, a)).norm() < 1e-15);
        assert!((s.rotors[1].pos - Vector3::new(0.0, -a, 0.0)).norm() < 1e-15);
        assert!((s.rotors[2].axis() - Vector3::z()).norm() < 1e-15);
        assert!((s.rotors[3].axis() - Vector3::y()).norm() < 1e-15);
        assert!((s.rotors[4].axis() - Vector3::x()).norm() < 1e-15);
    }

    #[test]
    fn permuted_rejects_non_permutations() {
        let s = Structure::kaufman(&Vehicle::unit()).unwrap();
        assert!(s.permuted(&[0, 1, 2, 3, 4, 4]).is_none());
        assert!(s.permuted(&[0, 1, 2, 3, 4, 6]).is_none());
        let p = s.permuted(&[5, 4, 3, 2, 1, 0]).unwrap();
        assert_eq!(p.rotors[0], s.rotors[5]);
    }
}
