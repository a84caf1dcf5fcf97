//! MAVLink at the firmware's edges: framing and security checks ([`frame`]) and the
//! transports behind the connection strings ([`endpoint`]), both from the `fahex-link` crate;
//! conversion between messages and the flight loop's typed inputs and outputs ([`codec`]),
//! and the lab's place on the globe ([`geodetic`]).
pub mod codec;
pub mod geodetic;
pub use fahex_link::{endpoint, frame};
