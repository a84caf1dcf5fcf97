//! The diagonal input weight `M` of the cost (4.5) and its cube-root powers.

use nalgebra::Vector6;

use super::AnalyticError;

/// A positive diagonal 6×6 weight `M = diag(m₁, …, m₆)` (units of s⁴ per (m or rad)² so that
/// `uᵀMu` is comparable with `qᵀM^{-1/3}q`), stored with the powers `M^{±1/3}` and `M^{±2/3}`
/// that the optimal law (4.11) and its value (4.12) use. All entries are positive and finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CubeRootWeight {
    m: Vector6<f64>,
    cbrt: Vector6<f64>,
    cbrt2: Vector6<f64>,
    inv_cbrt: Vector6<f64>,
    inv_cbrt2: Vector6<f64>,
}

impl CubeRootWeight {
    /// The weight with diagonal `diag`; every entry must be positive, and every power finite.
    pub fn new(diag: &Vector6<f64>) -> Result<Self, AnalyticError> {
        if !diag.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        if !diag.iter().all(|&x| x > 0.0) {
            return Err(AnalyticError::NotPositive);
        }
        let cbrt = diag.map(libm::cbrt);
        let cbrt2 = cbrt.component_mul(&cbrt);
        let inv_cbrt = cbrt.map(|x| 1.0 / x);
        let inv_cbrt2 = inv_cbrt.component_mul(&inv_cbrt);
        let all = [&cbrt, &cbrt2, &inv_cbrt, &inv_cbrt2];
        if !all
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite() && *x > 0.0))
        {
            return Err(AnalyticError::NonFinite);
        }
        Ok(Self {
            m: *diag,
            cbrt,
            cbrt2,
            inv_cbrt,
            inv_cbrt2,
        })
    }

    /// The hexarotor weight `M = μ(ΓΓᵀ)⁻¹` of Section 4.3.1, from the diagonal of `ΓΓᵀ`
    /// (taken at the special point `z_q`, where it is diagonal) and the ratio `μ > 0`.
    pub fn from_gamma_gamma_t(ggt_diag: &Vector6<f64>, mu: f64) -> Result<Self, AnalyticError> {
        if !mu.is_finite() || !ggt_diag.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        if mu <= 0.0 || !ggt_diag.iter().all(|&x| x > 0.0) {
            return Err(AnalyticError::NotPositive);
        }
        Self::new(&ggt_diag.map(|s| mu / s))
    }

    /// `diag M`.
    #[inline]
    pub fn diag(&self) -> Vector6<f64> {
        self.m
    }

    /// `diag M^{1/3}`.
    #[inline]
    pub fn cbrt(&self) -> Vector6<f64> {
        self.cbrt
    }

    /// `diag M^{2/3}`.
    #[inline]
    pub fn cbrt2(&self) -> Vector6<f64> {
        self.cbrt2
    }

    /// `diag M^{-1/3}`.
    #[inline]
    pub fn inv_cbrt(&self) -> Vector6<f64> {
        self.inv_cbrt
    }

    /// `diag M^{-2/3}`.
    #[inline]
    pub fn inv_cbrt2(&self) -> Vector6<f64> {
        self.inv_cbrt2
    }
}
