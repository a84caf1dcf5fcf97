//! fahex ground tools (library part): everything the `ground` binary does, callable from tests.

pub mod plot;
