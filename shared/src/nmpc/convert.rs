//! Conversions between the NMPC's Cayley quantities and what the vehicle measures and commands
//! (sections 5.1.4 and 5.2).

use nalgebra::{Matrix3, Vector3, Vector6};

use super::problem::State;
use super::NmpcError;
use crate::lie::twist::{cayley_twist, TwistMap};
use crate::lie::{hat3, vee3, LieError};

/// Smallest accepted `1 + tr R` when converting an attitude to its Cayley parameter: closer to
/// a half turn the parameter exceeds about `2/√CAYLEY_TRACE_MIN` and the pose is rejected.
pub const CAYLEY_TRACE_MIN: f64 = 1e-10;

/// The NMPC state of a pose error `(R, p)` (rotation and position of `g_ref⁻¹g`) with the
/// physical body twist `twist = [v; ω]` (m/s, rad/s) for period `period_s`:
/// `ψ⊙ = Cay⁻¹(g)∨` ((2.10) with `η⊙ = vee(R − Rᵀ)/(1 + tr R)`, `ξ⊙ = ½(I − η̂⊙)p`) and
/// `V⊙ = Cay⁻¹(exp(V̂T))∨/T`. Errors on non-finite input, a non-rotation, or an attitude
/// within [`CAYLEY_TRACE_MIN`] of a half turn.
pub fn state_from_pose(
    rot: &Matrix3<f64>,
    pos: &Vector3<f64>,
    twist: &Vector6<f64>,
    period_s: f64,
) -> Result<State, NmpcError> {
    if !(rot.iter().all(|c| c.is_finite()) && pos.iter().all(|c| c.is_finite())) {
        return Err(NmpcError::NonFiniteState);
    }
    if (rot.transpose() * rot - Matrix3::identity()).amax() > 1e-6 || rot.determinant() < 0.0 {
        return Err(NmpcError::InvalidReference);
    }
    let denom = 1.0 + rot.trace();
    if denom < CAYLEY_TRACE_MIN {
        return Err(NmpcError::Geometry(LieError::Singular));
    }
    let eta = vee3(&(rot - rot.transpose())) / denom;
    let xi = (pos - hat3(&eta) * pos) * 0.5;
    let twist_c = cayley_twist(twist, period_s).map_err(NmpcError::Geometry)?;
    let s = State {
        psi: Vector6::new(xi.x, xi.y, xi.z, eta.x, eta.y, eta.z),
        twist: twist_c,
    };
    if s.is_finite() {
        Ok(s)
    } else {
        Err(NmpcError::NonFiniteState)
    }
}

/// The pose `(R, p) = Cay(ψ̂⊙)` of a Cayley parameter (2.10):
/// `R = I + 2(η̂ + η̂²)/(1 + ‖η‖²)` and `p = 2(I − η̂)⁻¹ξ = (I + R)ξ`
/// (since `(I − η̂)⁻¹ = (I + R)/2`).
pub fn pose_from_psi(psi: &Vector6<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    let xi = Vector3::new(psi[0], psi[1], psi[2]);
    let eta = Vector3::new(psi[3], psi[4], psi[5]);
    let r = crate::lie::cay_so3(&eta);
    (r, xi + r * xi)
}

/// What the low-level controller is commanded from one NMPC input (section 5.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The physical control acceleration `u = J(V)⁻¹u⊙ = [u_tr; u_rot]` (m/s², rad/s²), body
    /// frame; `u_tr` is the thrust acceleration (gravity is not included).
    pub accel: Vector6<f64>,
    /// The commanded body angular velocity `ω + u_rot·T` (rad/s).
    pub angular_velocity: Vector3<f64>,
    /// The current physical body twist `V = [v; ω]` the command was computed at.
    pub twist: Vector6<f64>,
}

/// The physical acceleration and commanded angular velocity for the Cayley input `u_c` applied
/// at the Cayley twist `twist_c`, period `period_s`. Errors on non-finite input.
pub fn command(
    twist_c: &Vector6<f64>,
    period_s: f64,
    u_c: &Vector6<f64>,
) -> Result<Command, NmpcError> {
    if !u_c.iter().all(|c| c.is_finite()) {
        return Err(NmpcError::NonFiniteInput);
    }
    let map = TwistMap::from_cayley(twist_c, period_s).map_err(NmpcError::Geometry)?;
    let accel = map.physical_accel(u_c);
    let twist = map.physical();
    let w = Vector3::new(twist[3], twist[4], twist[5]);
    let angular_velocity = w + Vector3::new(accel[3], accel[4], accel[5]) * period_s;
    let c = Command {
        accel,
        angular_velocity,
        twist,
    };
    if accel
        .iter()
        .chain(angular_velocity.iter())
        .all(|x| x.is_finite())
    {
        Ok(c)
    } else {
        Err(NmpcError::Geometry(LieError::NonFinite))
    }
}
