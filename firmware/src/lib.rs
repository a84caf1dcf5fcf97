//! fahex companion-computer firmware (library part): the flight loop stages live here so that
//! the binary and the in-process tests run the same code.
pub use fahex_core as core;
