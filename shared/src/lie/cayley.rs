//! The Cayley map of SE(3) and SO(3) (2.10) and its closed-form relation to exp/log (2.11), (2.12).
