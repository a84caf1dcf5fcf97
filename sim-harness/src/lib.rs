//! fahex software-in-the-loop harness (library part).
pub use fahex_core as core;
