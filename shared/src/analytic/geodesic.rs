//! The double-geodesic PD law of Proposition 4.2 (position error in the body frame) and its
//! stability condition (4.3).

use core::f64::consts::PI;

use nalgebra::{Cholesky, Matrix3, Matrix6, SymmetricEigen, Vector3, Vector6};

use super::{coords::ErrorCoords, AnalyticError};

/// Relative asymmetry `‖K − Kᵀ‖ / ‖K‖` tolerated in a gain matrix.
const SYMMETRY_TOLERANCE: f64 = 1e-12;

/// The double-geodesic PD law of Proposition 4.2:
/// `u_c = u_ff − [K_v Rᵀp; K_ω log(R)∨] − K_d V`, so that the closed loop of (4.2) is
/// `V̇ = −[K_v Rᵀp; K_ω ψ] − K_d V` whatever drift `u_ff` the plant model has.
///
/// Gains are symmetric positive definite: `K_v`, `K_ω` in 1/s², `K_d` in 1/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeodesicPd {
    k_v: Matrix3<f64>,
    k_w: Matrix3<f64>,
    k_d: Matrix6<f64>,
    k_w_min: f64,
}

fn check_spd<const N: usize>(k: &nalgebra::SMatrix<f64, N, N>) -> Result<(), AnalyticError> {
    if !k.iter().all(|x| x.is_finite()) {
        return Err(AnalyticError::NonFinite);
    }
    let asym = (k - k.transpose()).amax();
    if asym > SYMMETRY_TOLERANCE * k.amax() {
        return Err(AnalyticError::NotPositive);
    }
    match Cholesky::new(*k) {
        Some(_) => Ok(()),
        None => Err(AnalyticError::NotPositive),
    }
}

impl GeodesicPd {
    /// The law with gains `K_v`, `K_ω` (1/s²) and `K_d` (1/s), each symmetric positive definite.
    pub fn new(
        k_v: Matrix3<f64>,
        k_w: Matrix3<f64>,
        k_d: Matrix6<f64>,
    ) -> Result<Self, AnalyticError> {
        check_spd(&k_v)?;
        check_spd(&k_w)?;
        check_spd(&k_d)?;
        let sym = (k_w + k_w.transpose()) * 0.5;
        let eig = SymmetricEigen::try_new(sym, 1e-15, 200).ok_or(AnalyticError::NotPositive)?;
        let k_w_min = eig.eigenvalues.min();
        if k_w_min.is_nan() || k_w_min <= 0.0 {
            return Err(AnalyticError::NotPositive);
        }
        Ok(Self {
            k_v,
            k_w,
            k_d,
            k_w_min,
        })
    }

    /// The law with diagonal gains `K_v = diag(k_v)`, `K_ω = diag(k_w)`, `K_d = diag(k_d)`.
    pub fn diagonal(
        k_v: &Vector3<f64>,
        k_w: &Vector3<f64>,
        k_d: &Vector6<f64>,
    ) -> Result<Self, AnalyticError> {
        Self::new(
            Matrix3::from_diagonal(k_v),
            Matrix3::from_diagonal(k_w),
            Matrix6::from_diagonal(k_d),
        )
    }

    /// `λ_min(K_ω)` (1/s²).
    #[inline]
    pub fn k_w_min(&self) -> f64 {
        self.k_w_min
    }

    /// The closed-loop body acceleration `V̇ = −[K_v Rᵀp; K_ω ψ] − K_d V` (m/s², rad/s²) at the
    /// error coordinates `coords` and body twist `twist = [v; ω]` (m/s; rad/s). Add the plant's
    /// drift `u_ff` (and gravity compensation) to obtain the input `u_c` of Proposition 4.2.
    pub fn acceleration(&self, coords: &ErrorCoords, twist: &Vector6<f64>) -> Vector6<f64> {
        let t = self.k_v * coords.body_position();
        let r = self.k_w * coords.rotation_vector();
        -(Vector6::new(t.x, t.y, t.z, r.x, r.y, r.z) + self.k_d * twist)
    }

    /// The smallest `λ_min(K_ω)` that (4.3) accepts from this initial state:
    /// `‖ω(0)‖²/(π² − ‖log(R(0))∨‖²)` (1/s²), with `omega` the body angular velocity (rad/s).
    ///
    /// Errors: [`AnalyticError::HalfTurn`] when `tr R(0) = −1` (within 1e-12 rad of it), where
    /// the proposition does not apply; [`AnalyticError::NonFinite`] for a non-finite `omega`.
    pub fn required_k_w_min(
        coords: &ErrorCoords,
        omega: &Vector3<f64>,
    ) -> Result<f64, AnalyticError> {
        if !omega.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        let a = coords.angle();
        let room = (PI - a) * (PI + a);
        if coords.half_turn_distance() <= 1e-12 || room.is_nan() || room <= 0.0 {
            return Err(AnalyticError::HalfTurn);
        }
        let need = omega.norm_squared() / room;
        if need.is_finite() {
            Ok(need)
        } else {
            Err(AnalyticError::NonFinite)
        }
    }

    /// Whether the stability condition (4.3), `λ_min(K_ω) > ‖ω(0)‖²/(π² − ‖ψ(0)‖²)`, holds
    /// for this law from the initial state (`coords`, `omega`). False on the half turn.
    pub fn satisfies_stability_condition(
        &self,
        coords: &ErrorCoords,
        omega: &Vector3<f64>,
    ) -> bool {
        match Self::required_k_w_min(coords, omega) {
            Ok(need) => self.k_w_min > need,
            Err(_) => false,
        }
    }
}
