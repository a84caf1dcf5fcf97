//! fahex companion-computer firmware (library part): the flight loop stages live here so that
//! the binary and the in-process tests run the same code.
//!
//! - [`config`]: the TOML configuration and its validation.
//! - [`control`]: the [`control::Controller`] trait, the analytic controller, setpoint shaping.
//! - [`reference`]: the pose reference (configuration, schedule, ground station).
//! - [`nmpc`]: the core NMPC as a controller, and the controller chosen by the configuration.
//! - [`flight`]: the I/O-free [`flight::FlightLoop`].
//! - [`mav`]: MAVLink framing, security checks, codec and transports.
//! - [`flightlog`]: the postcard flight log and its reader.
//! - [`params`]: the parameters ground stations read and set.
//! - [`shell`]: the real-time shell that runs the loop against real links.
pub use fahex_core as core;

pub mod config;
pub mod control;
pub mod flight;
pub mod flightlog;
pub mod mav;
pub mod nmpc;
pub mod params;
pub mod predict;
pub mod reference;
pub mod shell;
