//! Robot model from URDF (forward kinematics, Jacobian, inverse kinematics), meshes, the
//! collision model, offline programs (format, import, transformation onto the part, IK along
//! the path), validation and time parameterization of joint paths.

pub mod collision;
pub mod mesh;
pub mod plan;
pub mod program;
pub mod robot;
pub mod timing;
pub mod transform;
pub mod validate;
