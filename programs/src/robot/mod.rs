//! The robot model read from URDF: kinematic tree, forward kinematics, Jacobian, IK.

mod error;
pub mod kinematics;
pub mod model;
pub mod numeric_ik;
pub mod ur_ik;
pub mod urdf;

pub use error::RobotError;
pub use kinematics::{Chain, ChainMotion};
pub use model::{
    Geometry, GeometrySpec, Joint, JointId, JointKind, JointLimits, Link, LinkId, Mimic, Robot,
};
pub use numeric_ik::{IkSolution, NumericIk, NumericIkOptions};
pub use ur_ik::{Turns, UrIk, UrParams};
pub use urdf::UrdfOptions;
