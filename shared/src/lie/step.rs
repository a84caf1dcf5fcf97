//! One step of the Cayley-parametrised kinematics (5.5), (5.6) and its Jacobians.
