//! Lie-group geometry of SO(3) and SE(3): hat/vee, exp/log, adjoint, Cayley map.
