//! Cayley twist and Cayley acceleration maps (DESIGN.md) with their inverses and Jacobians.
