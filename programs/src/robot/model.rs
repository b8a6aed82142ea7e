//! The robot model: links, joints and their geometry, as read from a URDF.
//!
//! Frames: every link pose is `T_root_link`, the pose of the link frame in the URDF root link's
//! frame. Geometry origins are `T_link_geometry`.

use nalgebra::{Isometry3, Unit, Vector3};

/// Index of a link in [`Robot::links`].
pub type LinkId = usize;
/// Index of a joint in [`Robot::joints`].
pub type JointId = usize;

/// A shape as the URDF describes it, before any collision representation is built.
#[derive(Clone, Debug, PartialEq)]
pub enum GeometrySpec {
    /// Full side lengths (m).
    Box { size: [f64; 3] },
    /// Along the geometry frame's z axis, centred on its origin.
    Cylinder { radius: f64, length: f64 },
    Sphere { radius: f64 },
    /// A mesh file, already resolved to a path on disk, with its per-axis scale.
    Mesh { path: std::path::PathBuf, scale: [f64; 3] },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Geometry {
    /// `T_link_geometry`.
    pub origin: Isometry3<f64>,
    pub spec: GeometrySpec,
}

#[derive(Clone, Debug)]
pub struct Link {
    pub name: String,
    pub collisions: Vec<Geometry>,
    pub visuals: Vec<Geometry>,
    /// The joint that connects this link to its parent; `None` for the root.
    pub parent_joint: Option<JointId>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointKind {
    Fixed,
    Revolute,
    Continuous,
    Prismatic,
    /// Free-floating and planar joints are parsed but not actuated by this model.
    Floating,
    Planar,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
    pub effort: f64,
}

/// `value = multiplier · value(joint) + offset`, as URDF `<mimic>` says.
#[derive(Clone, Debug, PartialEq)]
pub struct Mimic {
    pub joint: JointId,
    pub multiplier: f64,
    pub offset: f64,
}

#[derive(Clone, Debug)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: LinkId,
    pub child: LinkId,
    /// `T_parent_joint` at zero joint value.
    pub origin: Isometry3<f64>,
    /// Axis in the joint frame (unit).
    pub axis: Unit<Vector3<f64>>,
    /// `None` for fixed and continuous joints (and where a URDF gives none).
    pub limits: Option<JointLimits>,
    pub mimic: Option<Mimic>,
}
