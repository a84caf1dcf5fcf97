//! fahex ground tools (library part): everything the `ground` binary does, callable from
//! tests. One module per subcommand; shared input handling in [`config`].
//!
//! `ground mav` speaks MAVLink through the `fahex-link` crate (the firmware's framing and
//! transports); `fahex-firmware` is a dependency only for the flight-log reader of
//! `ground log` and the setpoint encoder of `ground mav trajectory` (beside the decoder it
//! is checked against).

pub mod analyze;
pub mod bench;
pub use fahex_core::config;
pub mod design;
pub mod export;
pub mod figures;
pub mod log;
pub mod mav;
pub mod nmpc;
pub mod optimize;
pub mod plot;
pub mod simulate;
pub mod sweep;
pub mod task;

use config::InputError;

/// Why a subcommand failed.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// A bad file or option value (exit status 2).
    #[error("{0}")]
    Input(#[from] InputError),
    /// A bad option value or a problem the solver rejects (exit status 2).
    #[error("{0}")]
    Invalid(String),
    /// Writing the output failed (exit status 1).
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The peer answered and refused (exit status 1).
    #[error("{0}")]
    Refused(String),
    /// A link failed or its peer did not answer in time (exit status 3).
    #[error("{0}")]
    Link(String),
    /// A design study failed or is incomplete (its own exit status).
    #[error("{0}")]
    Sweep(#[from] sweep::SweepError),
}

impl CliError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Input(_) | CliError::Invalid(_) => 2,
            CliError::Io(_) | CliError::Refused(_) => 1,
            CliError::Link(_) => 3,
            CliError::Sweep(e) => e.exit_code(),
        }
    }
}
