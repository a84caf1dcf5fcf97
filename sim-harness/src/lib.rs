//! fahex software-in-the-loop harness.
//!
//! Everything that is not the companion computer, behind the interfaces of the design notes:
//! the airframe and rotors ([`plant`]), the Pixhawk-class low-level controller ([`lowlevel`]),
//! the motion-capture system ([`mocap`]) and the operator at the ground station
//! ([`operator`]). Each is a plain type with a `step`-style API on a virtual clock; [`sim`]
//! ties them together without I/O, and [`runner`] is the thin shell that connects them to real
//! links ([`link`]) in real time or as fast as possible, injecting the scenario's link faults
//! ([`faults`]). [`standin`] is a stand-in companion
//! for in-process runs.
//!
//! Frames: world z-up (x north, y west, z up), body z along the untilted thrust; MAVLink's
//! NED/FRD appears only where messages are built or read (the core's
//! [`fahex_core::frames`]).

pub mod airframe;
pub mod faults;
pub mod geom;
pub mod link;
pub mod lowlevel;
pub mod mavio;
pub mod metrics;
pub mod mocap;
pub mod operator;
pub mod plant;
pub mod plots;
pub mod px4sim;
pub mod rng;
pub mod runner;
pub mod scenario;
pub mod sim;
pub mod standin;

pub use fahex_core as core;
