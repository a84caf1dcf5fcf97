//! Regulation-error coordinates `q(g) = [Rᵀp; log(R)∨]` (Section 4.2.2) and the
//! coefficients of the derivative of the SO(3) logarithm (A.3).

use core::f64::consts::PI;

use nalgebra::{Matrix3, Vector3, Vector6};

use super::AnalyticError;
use crate::lie::{is_rotation, log_so3};

/// Below this angle (rad) the log-derivative coefficients use their Taylor series.
const SERIES_ANGLE: f64 = 0.1;

/// Tolerance on `‖RᵀR − I‖` (Frobenius) and `|det R − 1|` for an attitude to count as a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Reads an angle for the coefficient functions: `|y|` clamped into `[0, π]`, NaN read as 0.
#[inline]
fn angle_in_range(y: f64) -> f64 {
    let y = libm::fabs(y);
    if y > PI {
        PI
    } else if y > 0.0 {
        y
    } else {
        0.0
    }
}

/// `α(y) = (y/2)·cot(y/2)` (Section 4.2.2), for a rotation angle `y` in rad.
///
/// `y` is read as `|y|` clamped into `[0, π]` (a NaN is read as 0), so the result is always
/// finite and lies in `[0, 1]`: `α(0) = 1` (limit), `α(π) = 0`.
pub fn alpha(y: f64) -> f64 {
    let y = angle_in_range(y);
    if y < SERIES_ANGLE {
        let y2 = y * y;
        // 1 − y²/12 − y⁴/720 − y⁶/30240 − y⁸/1209600
        1.0 - y2 * (1.0 / 12.0 + y2 * (1.0 / 720.0 + y2 * (1.0 / 30240.0 + y2 / 1_209_600.0)))
    } else {
        let (s, c) = libm::sincos(0.5 * y);
        0.5 * y * c / s
    }
}

/// `(1 − α(y))/y²`, the coefficient of `ψ̂²` in the derivative of `log(R)∨` (A.3), for a
/// rotation angle `y` in rad (same reading of `y` as [`alpha`]).
///
/// Finite everywhere on `[0, π]`: `1/12` at `y = 0` (limit) and `1/π²` at `y = π`.
pub fn dlog_coeff(y: f64) -> f64 {
    let y = angle_in_range(y);
    if y < SERIES_ANGLE {
        let y2 = y * y;
        1.0 / 12.0 + y2 * (1.0 / 720.0 + y2 * (1.0 / 30240.0 + y2 / 1_209_600.0))
    } else {
        (1.0 - alpha(y)) / (y * y)
    }
}

/// Checks that `rot` is a finite rotation matrix (within [`ROTATION_TOLERANCE`]).
pub(crate) fn check_rotation(rot: &Matrix3<f64>) -> Result<(), AnalyticError> {
    if !rot.iter().all(|x| x.is_finite()) {
        return Err(AnalyticError::NonFinite);
    }
    if is_rotation(rot, ROTATION_TOLERANCE) {
        Ok(())
    } else {
        Err(AnalyticError::NotRotation)
    }
}

/// The error coordinates `q(g) = [Rᵀp; ψ]`, `ψ = log(R)∨`, of a pose `g = (R, p)` relative to
/// the origin (Section 4.2.2), with the angle `‖ψ‖` and the coefficient `(1 − α)/‖ψ‖²`.
///
/// **Half turn.** On `tr R = −1` the logarithm has two values `±πa`; the coordinates then use
/// the representative of [`log_so3`] (largest-magnitude axis component positive, also within
/// about 1e-12 rad of the half turn, where the skew part's sign is rounding noise). All quantities stay finite there (`dlog_coeff(π) = 1/π²`), the laws drive the attitude
/// back along that geodesic, but the value function is discontinuous across that set and the
/// stability results do not cover it: [`ErrorCoords::half_turn_distance`] tells how close it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorCoords {
    q: Vector6<f64>,
    angle: f64,
    dlog: f64,
}

impl ErrorCoords {
    /// Error coordinates of the pose `(rot, pos)`: world-to-body rotation `R` (body axes in the
    /// world frame) and world position `p` in m.
    pub fn from_pose(rot: &Matrix3<f64>, pos: &Vector3<f64>) -> Result<Self, AnalyticError> {
        check_rotation(rot)?;
        if !pos.iter().all(|x| x.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        let psi = log_so3(rot);
        let body_pos = rot.transpose() * pos;
        let angle = psi.norm().min(PI);
        let q = Vector6::new(body_pos.x, body_pos.y, body_pos.z, psi.x, psi.y, psi.z);
        Ok(Self {
            q,
            angle,
            dlog: dlog_coeff(angle),
        })
    }

    /// `q = [Rᵀp; ψ]` (m; rad).
    #[inline]
    pub fn q(&self) -> Vector6<f64> {
        self.q
    }

    /// The position error in the body frame, `Rᵀp` (m).
    #[inline]
    pub fn body_position(&self) -> Vector3<f64> {
        self.q.fixed_rows::<3>(0).into_owned()
    }

    /// The attitude error `ψ = log(R)∨` (rad).
    #[inline]
    pub fn rotation_vector(&self) -> Vector3<f64> {
        self.q.fixed_rows::<3>(3).into_owned()
    }

    /// The attitude error angle `‖ψ‖ ∈ [0, π]` (rad).
    #[inline]
    pub fn angle(&self) -> f64 {
        self.angle
    }

    /// `π − ‖ψ‖` (rad): 0 on the half turn `tr R = −1`.
    #[inline]
    pub fn half_turn_distance(&self) -> f64 {
        PI - self.angle
    }

    /// The coefficient `(1 − α(‖ψ‖))/‖ψ‖²` of (4.6) and (A.3).
    #[inline]
    pub fn dlog_coeff(&self) -> f64 {
        self.dlog
    }

    /// The drift `V_d` of the error coordinates, `q̇ = V + V_d` (proof of Theorem 4.1):
    /// `V_d = [−ω × Rᵀp; ½ψ × ω + c·ψ × (ψ × ω)]`, `c = (1 − α)/‖ψ‖²`; `twist = [v; ω]` is the
    /// body twist (m/s; rad/s).
    pub fn drift(&self, twist: &Vector6<f64>) -> Vector6<f64> {
        let w = twist.fixed_rows::<3>(3).into_owned();
        let x = self.body_position();
        let psi = self.rotation_vector();
        let pw = psi.cross(&w);
        let dt = -w.cross(&x);
        let dr = pw * 0.5 + psi.cross(&pw) * self.dlog;
        Vector6::new(dt.x, dt.y, dt.z, dr.x, dr.y, dr.z)
    }

    /// The rate of the error coordinates along the body twist, `q̇ = V + V_d`.
    #[inline]
    pub fn rate(&self, twist: &Vector6<f64>) -> Vector6<f64> {
        twist + self.drift(twist)
    }
}
