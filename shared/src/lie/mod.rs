//! Lie-group geometry of SO(3) and SE(3): hat/vee, exp/log, adjoint, the Cayley map and the
//! Cayley-parametrised kinematics used by the NMPC (chapters 2 and 5).
//!
//! Vectors of se(3) are ordered `[linear; angular]`: `ψ = [ξ; η]`, `V = [v; ω]`.

pub mod cayley;
pub mod se3;
pub mod so3;
pub mod step;
pub mod twist;

pub use cayley::{cay_so3, cay_so3_transpose_act, LieError};
pub use so3::{hat3, rot_x, rot_y, rot_z, vee3};
