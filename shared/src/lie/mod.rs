//! Lie-group geometry of SO(3) and SE(3): hat/vee, exp/log, adjoint, the Cayley map and the
//! Cayley-parametrised kinematics used by the NMPC (chapters 2 and 5).
//!
//! Vectors of se(3) are ordered `[linear; angular]`: `ψ = [ξ; η]`, `V = [v; ω]`.

pub mod cayley;
pub mod se3;
pub mod sixvec;
pub mod so3;
pub mod step;
pub mod twist;

pub use cayley::{
    cay, cay_a_matrix, cay_a_matrix_inv, cay_inv, cay_inv_so3, cay_so3, cay_so3_transpose_act,
    cay_to_exp, exp_to_cay, LieError, CAY_SINGULAR_TOL,
};
pub use se3::{hat6, vee6, Se3};
pub use so3::{
    exp_so3, hat3, is_rotation, log_so3, orthonormality_error, project_to_so3, rot_x, rot_y, rot_z,
    vee3,
};
