//! Robot model from URDF (forward kinematics, Jacobian, inverse kinematics), meshes, the
//! collision model, and time parameterization of joint paths.

pub mod collision;
pub mod mesh;
pub mod robot;
pub mod timing;
