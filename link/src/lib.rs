//! The MAVLink link shared by the firmware and the ground tools: framing, signing and the
//! security checks ([`frame`]), the transports behind the connection strings ([`endpoint`])
//! and the signing-key files ([`key`]).
//!
//! The software-in-the-loop harness keeps MAVLink code of its own, so that the tests' peer
//! does not share this crate's mistakes.
pub mod endpoint;
pub mod frame;
pub mod key;
