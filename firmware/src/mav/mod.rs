//! MAVLink at the firmware's edges: framing and security checks ([`frame`]), conversion
//! between messages and the flight loop's typed inputs and outputs ([`codec`]), and the
//! transports behind the connection strings ([`endpoint`]), and the lab's place on the globe
//! ([`geodetic`]).
pub mod codec;
pub mod endpoint;
pub mod frame;
pub mod geodetic;
