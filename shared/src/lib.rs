//! fahex-core: the `no_std`, heap-free core of fahex.
//!
//! Conventions (docs/design.md in the repository):
//! - world frame z-up (x north, y west, z up), body frame at the centre of mass with z along
//!   the thrust of an untilted rotor;
//! - six-vectors are ordered `[linear; angular]`: twist `V = [v; ω]`, wrench `[f; τ]`,
//!   se(3) element `ψ = [ξ; η]`;
//! - SI units, radians.
//!
//! Equation numbers refer to the reference dissertation (chapters 2-5).
#![no_std]
#![forbid(unsafe_code)]

#[cfg(any(test, feature = "config"))]
extern crate std;

pub mod alloc;
pub mod analytic;
/// Vehicle and structure files (TOML). Needs the `config` feature, which brings in `std`.
#[cfg(feature = "config")]
pub mod config;
pub mod estimator;
pub mod failsafe;
pub mod failure;
pub mod frames;
pub mod lie;
pub mod manipulability;
pub mod model;
pub mod nmpc;
pub mod observer;
pub mod trajectory;

/// Re-exported linear-algebra types used across the public API.
pub use nalgebra::{Matrix3, Matrix4, Matrix6, Vector3, Vector6};
