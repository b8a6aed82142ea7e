//! The robot model read from URDF: kinematic tree, forward kinematics, Jacobian, IK.

pub mod model;
