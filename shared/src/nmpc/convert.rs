//! Conversions between the NMPC's Cayley quantities and what the vehicle measures and commands
//! (sections 5.1.4 and 5.2).

use nalgebra::{Matrix3, Vector3, Vector6};

use super::problem::State;
use super::NmpcError;
use crate::lie::twist::{cayley_twist, TwistMap};
use crate::lie::{cay, cay_inv, LieError, Se3};

/// The NMPC state of a pose error `(R, p)` (rotation and position of `g_ref⁻¹g`) with the
/// physical body twist `twist = [v; ω]` (m/s, rad/s) for period `period_s`:
/// `ψ⊙ = Cay⁻¹(g)∨` (2.10) and `V⊙ = Cay⁻¹(exp(V̂T))∨/T`. Errors on non-finite input, a
/// non-rotation (orthonormality off by more than 1e-6), or an attitude at or near a half turn
/// ([`crate::lie::CAY_SINGULAR_TOL`]).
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
    let psi = cay_inv(&Se3::new(*rot, *pos)).map_err(NmpcError::Geometry)?;
    let twist_c = cayley_twist(twist, period_s).map_err(NmpcError::Geometry)?;
    let s = State {
        psi,
        twist: twist_c,
    };
    if s.is_finite() {
        Ok(s)
    } else {
        Err(NmpcError::NonFiniteState)
    }
}

/// The pose `(R, p) = Cay(ψ̂⊙)` of a Cayley parameter (2.10).
pub fn pose_from_psi(psi: &Vector6<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    let g = cay(psi);
    (g.rot, g.pos)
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
