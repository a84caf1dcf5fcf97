//! The analytic law and design for a hexarotor structure: the optimal law (4.14) with
//! `M = μ(ΓΓᵀ)⁻¹` at the special point `p_cq`, rotor thrusts `Γ⁻¹u`, and the DMM-maximising
//! tilt angles of Section 4.3.2 for the SCTR and PCTR families.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::design::{maximize, DesignOptions, HoverConstraint};
use super::optimal::OptimalPd;
use super::AnalyticError;
use crate::lie::hat3;
use crate::manipulability::{gamma, special_point, ManipError};
use crate::model::{Structure, Vehicle};

impl From<ManipError> for AnalyticError {
    fn from(e: ManipError) -> Self {
        match e {
            ManipError::InvalidStructure(m) => AnalyticError::Structure(m),
            ManipError::NonFinitePoint => AnalyticError::NonFinite,
            ManipError::RotationDeficient => AnalyticError::NotFullyActuated,
        }
    }
}

/// The two tilted-rotor families of Definitions 3.2 and 3.3.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TiltFamily {
    /// Symmetric-coplanar-tilted-rotor, `R_i = R_z(θ_i) R_y(β) R_x(±γ)`.
    Sctr,
    /// Parallel-coplanar-tilted-rotor, `R_i = R_z(θ_i) R_y(±β) R_x(±γ)`.
    Pctr,
}

impl TiltFamily {
    /// `"sctr"` or `"pctr"`.
    pub fn name(&self) -> &'static str {
        match self {
            TiltFamily::Sctr => "sctr",
            TiltFamily::Pctr => "pctr",
        }
    }

    /// The structure of this family with tilts `β`, `γ` (rad) on `vehicle`.
    pub fn structure(
        &self,
        vehicle: &Vehicle,
        beta: f64,
        gamma: f64,
    ) -> Result<Structure, AnalyticError> {
        match self {
            TiltFamily::Sctr => Structure::sctr(vehicle, beta, gamma),
            TiltFamily::Pctr => Structure::pctr(vehicle, beta, gamma),
        }
        .map_err(AnalyticError::Structure)
    }
}

/// The DMM `w_d = |det Γ|` of a structure (invariant under the output point, Theorem 3.2).
pub fn structure_dmm(s: &Structure) -> Result<f64, AnalyticError> {
    let g = gamma(s, &Vector3::zeros())?;
    let w = g.lu().determinant().abs();
    if w.is_finite() {
        Ok(w)
    } else {
        Err(AnalyticError::NonFinite)
    }
}

/// The optimal law (4.14) of one hexarotor structure, with the geometry it needs.
///
/// The law regulates the frame at the special point `p_cq` (body axes, origin moved to
/// `p_cq`), where `ΓΓᵀ` is diagonal; for PCTR and for SCTR with `β = 0` that point is the
/// centre of mass. Use [`HexarotorLaw::to_special_point`] to express a centre-of-mass state
/// there and [`HexarotorLaw::accel_to_com`] to bring the commanded acceleration back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HexarotorLaw {
    law: OptimalPd,
    gamma: Matrix6<f64>,
    gamma_inv: Matrix6<f64>,
    point: Vector3<f64>,
}

impl HexarotorLaw {
    /// The law for `structure` with the ratio `μ > 0` of (4.14).
    ///
    /// Errors: [`AnalyticError::Structure`] for an invalid structure,
    /// [`AnalyticError::NotFullyActuated`] when Γ is singular (`|det Γ|` below 1e-12 of
    /// Hadamard's bound, the product of its row norms), [`AnalyticError::NotDiagonal`]
    /// when `ΓΓᵀ` at the special point is not diagonal (not an SCTR/PCTR structure in its
    /// canonical frame), [`AnalyticError::NotPositive`] / [`AnalyticError::NonFinite`] for a
    /// bad `μ`.
    pub fn new(structure: &Structure, mu: f64) -> Result<Self, AnalyticError> {
        let point = special_point(structure)?.point;
        let g = gamma(structure, &point)?;
        // |det Γ| against Hadamard's bound ∏‖row‖: a scale-free test of full actuation.
        let hadamard: f64 = (0..6).map(|i| g.row(i).norm()).product();
        let det = g.lu().determinant().abs();
        if det.is_nan() || det <= 1e-12 * hadamard {
            return Err(AnalyticError::NotFullyActuated);
        }
        let gamma_inv = g.try_inverse().ok_or(AnalyticError::NotFullyActuated)?;
        if !gamma_inv.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NotFullyActuated);
        }
        let law = OptimalPd::from_gamma_gamma_t(&(g * g.transpose()), mu)?;
        Ok(Self {
            law,
            gamma: g,
            gamma_inv,
            point,
        })
    }

    /// The optimal law with `M = μ(ΓΓᵀ)⁻¹`.
    #[inline]
    pub fn law(&self) -> &OptimalPd {
        &self.law
    }

    /// Γ at the special point ((m/s², rad/s²) per N).
    #[inline]
    pub fn gamma(&self) -> &Matrix6<f64> {
        &self.gamma
    }

    /// `ΓΓᵀ` at the special point (diagonal).
    pub fn gamma_gamma_t(&self) -> Matrix6<f64> {
        self.gamma * self.gamma.transpose()
    }

    /// The special point `p_cq` in the body frame (m).
    #[inline]
    pub fn special_point(&self) -> Vector3<f64> {
        self.point
    }

    /// Rotor thrusts `f = Γ⁻¹u` (N) that produce the body acceleration `u` at the special point
    /// (without gravity compensation, as in Remark 4.4).
    pub fn thrusts(&self, u: &Vector6<f64>) -> Vector6<f64> {
        self.gamma_inv * u
    }

    /// The special-point frame's world position `p + R p_cq` and body twist
    /// `[v + ω × p_cq; ω]` from the centre of mass's pose `(rot, pos)` and twist.
    pub fn to_special_point(
        &self,
        rot: &Matrix3<f64>,
        pos: &Vector3<f64>,
        twist: &Vector6<f64>,
    ) -> (Vector3<f64>, Vector6<f64>) {
        let w = twist.fixed_rows::<3>(3).into_owned();
        let v = twist.fixed_rows::<3>(0) + w.cross(&self.point);
        (
            pos + rot * self.point,
            Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z),
        )
    }

    /// The centre of mass's body acceleration for a body acceleration `accel` of the special
    /// point: `[v̇_q + p̂_cq ω̇; ω̇]` (the offset is constant in the body frame).
    pub fn accel_to_com(&self, accel: &Vector6<f64>) -> Vector6<f64> {
        let dw = accel.fixed_rows::<3>(3).into_owned();
        let dv = accel.fixed_rows::<3>(0) + hat3(&self.point) * dw;
        Vector6::new(dv.x, dv.y, dv.z, dw.x, dw.y, dw.z)
    }
}

/// The DMM-maximising structure of one family (Section 4.3.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StructureOptimum {
    /// The family searched.
    pub family: TiltFamily,
    /// Optimal `β` (rad).
    pub beta: f64,
    /// Optimal `γ` (rad).
    pub gamma: f64,
    /// `w_d` there.
    pub w_d: f64,
    /// Whether the hover constraint is active there.
    pub on_boundary: bool,
    /// `ΓΓᵀ` at the special point of the optimum (diagonal).
    pub gamma_gamma_t: Matrix6<f64>,
    /// The special point of the optimum (body frame, m).
    pub special_point: Vector3<f64>,
}

/// Maximises `w_d` over `(β, γ)` for `family` on `vehicle` subject to the hover constraint
/// `mG/(3 cos β cos γ) ≤ f_max` (see [`maximize`] for the method).
///
/// Errors: [`AnalyticError::Structure`] for an invalid vehicle, [`AnalyticError::Infeasible`]
/// when the vehicle cannot hover at all.
pub fn optimize_dmm(
    vehicle: &Vehicle,
    family: TiltFamily,
    options: &DesignOptions,
) -> Result<StructureOptimum, AnalyticError> {
    vehicle.validate().map_err(AnalyticError::Structure)?;
    let hover = HoverConstraint::new(vehicle.mass, vehicle.gravity, vehicle.f_max)?;
    let objective = |b: f64, g: f64| {
        family
            .structure(vehicle, b, g)
            .and_then(|s| structure_dmm(&s))
            .unwrap_or(f64::NAN)
    };
    let o = maximize(objective, &hover, options)?;
    let s = family.structure(vehicle, o.beta, o.gamma)?;
    let point = special_point(&s)?.point;
    let g = gamma(&s, &point)?;
    Ok(StructureOptimum {
        family,
        beta: o.beta,
        gamma: o.gamma,
        w_d: o.value,
        on_boundary: o.on_boundary,
        gamma_gamma_t: g * g.transpose(),
        special_point: point,
    })
}
