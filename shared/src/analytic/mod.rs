//! Analytic optimal control on SE(3) and the analytic structure design (chapter 4).
//!
//! - [`coords`]: the regulation-error coordinates `q(g) = [Rᵀp; log(R)∨]` and the
//!   log-derivative coefficient `(1 − α(‖ψ‖))/‖ψ‖²` with its small-angle limit.
//! - [`weight`]: the diagonal input weight `M` of (4.5) and its cube-root powers.
//! - [`optimal`]: the optimal PD law of Theorem 4.1 (feedforward (4.6), input (4.11), value
//!   (4.12)) and its hexarotor form (4.14) with `M = μ(ΓΓᵀ)⁻¹`.
//! - [`geodesic`]: the double-geodesic PD law of Proposition 4.2 and its stability
//!   condition (4.3).
//! - [`design`]: maximisation of the dynamic manipulability measure `w_d` over the tilt
//!   angles under the hover constraint (Section 4.3.2).
//! - [`hexarotor`]: the law (4.14) of one hexarotor structure (Γ at the special point, rotor
//!   thrusts `Γ⁻¹u`) and the DMM-optimal tilts of the SCTR and PCTR families.
//! - [`sim`]: a Lie-group Runge–Kutta integrator of the closed loop (4.2), with the running
//!   cost (4.5) integrated alongside.
//!
//! The plant of this chapter has no gravity: `ġ = gV̂`, `V̇ = u_c − u_ff` (4.2). Every law
//! here returns the closed-loop body acceleration `V̇`; a caller flying under gravity adds
//! the compensation `[Rᵀ(0, 0, G); 0]` itself.
//!
//! Everything is `no_std`, allocation-free and total: bad input gives an
//! [`AnalyticError`], never a panic, NaN or infinity.

pub mod coords;
pub mod design;
pub mod geodesic;
pub mod hexarotor;
pub mod optimal;
pub mod sim;
pub mod weight;

pub use coords::{alpha, dlog_coeff, ErrorCoords};
pub use design::{maximize, DesignOptimum, DesignOptions, HoverConstraint};
pub use geodesic::GeodesicPd;
pub use hexarotor::{optimize_dmm, structure_dmm, HexarotorLaw, StructureOptimum, TiltFamily};
pub use optimal::{OptimalInput, OptimalPd};
pub use sim::{ClosedLoopLaw, ClosedLoopState};
pub use weight::CubeRootWeight;

use crate::model::ModelError;

/// Why an analytic-control or design computation was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AnalyticError {
    /// An input (pose, twist, weight, gain or parameter) is NaN or infinite, or a result
    /// would overflow to infinity.
    NonFinite,
    /// The attitude matrix is not a rotation (`‖RᵀR − I‖` or `det R` off by more than 1e-6).
    NotRotation,
    /// A weight or gain is not positive (definite), or a step size / count is not positive.
    NotPositive,
    /// `ΓΓᵀ` is not diagonal, so the hexarotor form (4.14) does not apply.
    NotDiagonal,
    /// The attitude is a half turn (`tr R = −1`): the stability test (4.3) is undefined there.
    HalfTurn,
    /// The hover constraint admits no tilt at all (`mG/(3 f_max) ≥ 1`).
    Infeasible,
    /// The vehicle or structure is invalid (the model's error names the field).
    Structure(ModelError),
    /// Γ is singular: the rotors cannot produce every acceleration.
    NotFullyActuated,
}

impl core::fmt::Display for AnalyticError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            AnalyticError::NonFinite => f.write_str("an input or result is not finite"),
            AnalyticError::NotRotation => f.write_str("the attitude is not a rotation matrix"),
            AnalyticError::NotPositive => f.write_str("a weight, gain or step must be positive"),
            AnalyticError::NotDiagonal => f.write_str("ΓΓᵀ is not diagonal at the special point"),
            AnalyticError::HalfTurn => f.write_str("the attitude is a half turn (tr R = -1)"),
            AnalyticError::Infeasible => f.write_str("no tilt satisfies the hover constraint"),
            AnalyticError::Structure(e) => write!(f, "invalid structure: {e}"),
            AnalyticError::NotFullyActuated => f.write_str("the structure is not fully actuated"),
        }
    }
}
