//! Shared value types of the cell: rigid poses and their file form, point clouds, camera models.
//!
//! Every crate of the workspace may depend on this one. It holds types and the little logic that
//! belongs to them (parsing, validation, projection), nothing else.

pub mod camera;
pub mod cell;
pub mod cloud;
pub mod pose;

pub use camera::Intrinsics;
pub use cloud::PointCloud;
pub use pose::{Pose, PoseError};
