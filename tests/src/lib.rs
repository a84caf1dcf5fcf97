//! End-to-end support for fahex: runs the real `fahex-firmware` and `sim-harness` binaries as
//! two processes, the low-level link on a pseudo-terminal serial pair and motion capture and the
//! ground station over UDP on the loopback interface.
//!
//! - [`bench`] opens a pseudo-terminal serial pair and frames MAVLink for scripted peers.
//! - [`bins`] finds (and, under cargo, builds) the two binaries.
//! - [`procs`] owns child processes: they are killed when their guard drops, so a failing test
//!   leaves nothing running.
//! - [`ports`] hands out free loopback UDP ports.
//! - [`telemetry`] is a ground-station socket that decodes what the firmware sends.
//! - [`flight`] starts, watches and stops one flight and collects its outputs.
//! - [`fwlog`] summarises the firmware's flight log (solve times, modes, counters).
//! - [`report`] prints the metrics table.
//! - [`fuzzing`] holds the bodies and seeds of the fuzz targets in `fuzz/`.
//!
//! The `sil-flight` binary (the README's main command) is a thin shell over [`flight`].

pub mod bench;
pub mod bins;
pub mod flight;
pub mod fuzzing;
pub mod fwlog;
pub mod ports;
pub mod procs;
pub mod px4;
pub mod report;
pub mod summary;
pub mod telemetry;
