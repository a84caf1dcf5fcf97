//! The double-geodesic optimal PD law of Theorem 4.1 and its hexarotor form (4.14).
//!
//! Problem (4.4): minimise `J = ½∫(‖q‖²_{M^{-1/3}} + ‖V‖²_{M^{1/3}} + ‖u_c‖²_M) dt` (4.5) for
//! `ġ = gV̂`, `V̇ = u_c − u_ff` (4.2) with the feedforward `u_ff` of (4.6). The solution is
//! `u_c* = −M^{-2/3}q − √3·M^{-1/3}V` (4.11) with value
//! `U = (√3/2)(‖q‖² + ‖V‖²_{M^{2/3}}) + qᵀM^{1/3}V` (4.12).

use core::f64::consts::PI;

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::{coords::ErrorCoords, weight::CubeRootWeight, AnalyticError};

const SQRT_3: f64 = 1.732_050_807_568_877_2;

/// Relative size of an off-diagonal entry of `ΓΓᵀ` (against `√(aᵢᵢaⱼⱼ)`) still read as zero.
pub const DIAGONAL_TOLERANCE: f64 = 1e-9;

/// Everything the optimal law yields at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimalInput {
    /// The optimal input `u_c*` (4.11), the quantity the cost (4.5) weighs (m/s², rad/s²).
    pub u_c: Vector6<f64>,
    /// The feedforward `u_ff` (4.6) (m/s², rad/s²).
    pub u_ff: Vector6<f64>,
    /// The closed-loop body acceleration `V̇ = u_c* − u_ff` of (4.2) (m/s², rad/s²).
    pub accel: Vector6<f64>,
    /// The value `U` (4.12): the optimal cost-to-go from this state.
    pub value: f64,
    /// The running cost `L` of (4.5) under `u_c*`.
    pub stage_cost: f64,
    /// The attitude error angle `‖log(R)∨‖` (rad); `π` means the half turn.
    pub angle: f64,
}

/// The optimal PD law of Theorem 4.1 for a diagonal weight `M`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimalPd {
    weight: CubeRootWeight,
}

impl OptimalPd {
    /// The law for the weight `M`.
    pub fn new(weight: CubeRootWeight) -> Self {
        Self { weight }
    }

    /// The hexarotor form (4.14): `M = μ(ΓΓᵀ)⁻¹` from the diagonal of `ΓΓᵀ` at the special
    /// point `z_q` ((m/s²)² or (rad/s²)² per N²) and the ratio `μ > 0`.
    pub fn for_hexarotor(ggt_diag: &Vector6<f64>, mu: f64) -> Result<Self, AnalyticError> {
        CubeRootWeight::from_gamma_gamma_t(ggt_diag, mu).map(Self::new)
    }

    /// The hexarotor form (4.14) from the full `ΓΓᵀ` at `z_q`, which must be diagonal within
    /// [`DIAGONAL_TOLERANCE`] (it is for SCTR and PCTR structures, Corollary 3.2).
    pub fn from_gamma_gamma_t(ggt: &Matrix6<f64>, mu: f64) -> Result<Self, AnalyticError> {
        if !ggt.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        let d = ggt.diagonal();
        if !d.iter().all(|&x| x > 0.0) {
            return Err(AnalyticError::NotPositive);
        }
        for i in 0..6 {
            for j in 0..6 {
                if i != j && libm::fabs(ggt[(i, j)]) > DIAGONAL_TOLERANCE * libm::sqrt(d[i] * d[j])
                {
                    return Err(AnalyticError::NotDiagonal);
                }
            }
        }
        Self::for_hexarotor(&d, mu)
    }

    /// The weight `M`.
    #[inline]
    pub fn weight(&self) -> &CubeRootWeight {
        &self.weight
    }

    /// The feedforward (4.6):
    /// `u_ff = M^{-1/3}[[ω̂, 0], [0, ½ω̂ + c·(ψ̂ω)^]]M^{1/3}V`, `c = (1 − α(‖ψ‖))/‖ψ‖²`, with
    /// the body twist `V = [v; ω]` (m/s; rad/s).
    pub fn feedforward(&self, coords: &ErrorCoords, twist: &Vector6<f64>) -> Vector6<f64> {
        let k = self.weight.cbrt();
        let ki = self.weight.inv_cbrt();
        let w = twist.fixed_rows::<3>(3).into_owned();
        let kv = Vector3::new(k[0] * twist[0], k[1] * twist[1], k[2] * twist[2]);
        let kw = Vector3::new(k[3] * w.x, k[4] * w.y, k[5] * w.z);
        let pw = coords.rotation_vector().cross(&w);
        let t = w.cross(&kv);
        let r = w.cross(&kw) * 0.5 + pw.cross(&kw) * coords.dlog_coeff();
        Vector6::new(
            ki[0] * t.x,
            ki[1] * t.y,
            ki[2] * t.z,
            ki[3] * r.x,
            ki[4] * r.y,
            ki[5] * r.z,
        )
    }

    /// The optimal input (4.11): `u_c* = −M^{-2/3}q − √3·M^{-1/3}V`.
    pub fn input(&self, coords: &ErrorCoords, twist: &Vector6<f64>) -> Vector6<f64> {
        -(self.weight.inv_cbrt2().component_mul(&coords.q())
            + self.weight.inv_cbrt().component_mul(twist) * SQRT_3)
    }

    /// The value (4.12): `U = (√3/2)(‖q‖² + ‖V‖²_{M^{2/3}}) + qᵀM^{1/3}V`.
    pub fn value(&self, coords: &ErrorCoords, twist: &Vector6<f64>) -> f64 {
        let q = coords.q();
        let vv = twist.component_mul(twist).dot(&self.weight.cbrt2());
        0.5 * SQRT_3 * (q.norm_squared() + vv) + q.component_mul(&self.weight.cbrt()).dot(twist)
    }

    /// The running cost of (4.5):
    /// `L = ½(‖q‖²_{M^{-1/3}} + ‖V‖²_{M^{1/3}} + ‖u_c‖²_M)`.
    pub fn stage_cost(
        &self,
        coords: &ErrorCoords,
        twist: &Vector6<f64>,
        u_c: &Vector6<f64>,
    ) -> f64 {
        let q = coords.q();
        0.5 * (q.component_mul(&q).dot(&self.weight.inv_cbrt())
            + twist.component_mul(twist).dot(&self.weight.cbrt())
            + u_c.component_mul(u_c).dot(&self.weight.diag()))
    }

    /// The law at the pose `(rot, pos)` (body-to-world rotation, world position in m) and
    /// body twist `twist = [v; ω]` (m/s; rad/s), with every by-product.
    ///
    /// Errors: [`AnalyticError::NonFinite`] for a non-finite input or a result that overflows,
    /// [`AnalyticError::NotRotation`] when `rot` is not a rotation. The half turn is not an
    /// error (see [`ErrorCoords`]); `angle` in the result tells how close it is.
    pub fn evaluate(
        &self,
        rot: &Matrix3<f64>,
        pos: &Vector3<f64>,
        twist: &Vector6<f64>,
    ) -> Result<OptimalInput, AnalyticError> {
        if !twist.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        let coords = ErrorCoords::from_pose(rot, pos)?;
        self.evaluate_coords(&coords, twist)
    }

    /// [`OptimalPd::evaluate`] from already computed error coordinates.
    pub fn evaluate_coords(
        &self,
        coords: &ErrorCoords,
        twist: &Vector6<f64>,
    ) -> Result<OptimalInput, AnalyticError> {
        if !twist.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        let u_c = self.input(coords, twist);
        let u_ff = self.feedforward(coords, twist);
        let out = OptimalInput {
            u_c,
            u_ff,
            accel: u_c - u_ff,
            value: self.value(coords, twist),
            stage_cost: self.stage_cost(coords, twist, &u_c),
            angle: coords.angle().min(PI),
        };
        let finite = out
            .accel
            .iter()
            .chain(out.u_c.iter())
            .chain(out.u_ff.iter())
            .all(|x| x.is_finite())
            && out.value.is_finite()
            && out.stage_cost.is_finite();
        if finite {
            Ok(out)
        } else {
            Err(AnalyticError::NonFinite)
        }
    }
}
