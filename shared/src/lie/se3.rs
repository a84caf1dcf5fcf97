//! SE(3), its Lie algebra se(3), exp/log (2.7)-(2.9) and the adjoint.
