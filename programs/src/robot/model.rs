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
    Box {
        size: [f64; 3],
    },
    /// Along the geometry frame's z axis, centred on its origin.
    Cylinder {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// A mesh file, already resolved to a path on disk, with its per-axis scale.
    Mesh {
        path: std::path::PathBuf,
        scale: [f64; 3],
    },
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

/// A robot as read from a URDF: a tree of links connected by joints.
///
/// The joint-value vector `q` of [`Robot::link_poses`] holds one value per *active* joint
/// (revolute, continuous or prismatic, and not a mimic), in URDF document order: see
/// [`Robot::active_joints`]. Mimic joints follow their master; floating and planar joints are
/// parsed but held at their origin.
#[derive(Clone, Debug)]
pub struct Robot {
    pub name: String,
    /// The URDF file it was read from (or the name given to a string source).
    pub source: std::path::PathBuf,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    /// The root link: the one link that is no joint's child.
    pub root: LinkId,
    /// The active joints, in URDF order: the order of the values in `q`.
    pub active_joints: Vec<JointId>,
    /// For every joint, its index in `q` (`None` for fixed, mimic, floating and planar joints).
    pub q_index: Vec<Option<usize>>,
    /// Links ordered parents first (root first): FK visits them in this order.
    pub topo_order: Vec<LinkId>,
    /// For every link, its child joints.
    pub children: Vec<Vec<JointId>>,
}

impl JointKind {
    /// Revolute, continuous or prismatic.
    pub fn is_movable(self) -> bool {
        matches!(
            self,
            JointKind::Revolute | JointKind::Continuous | JointKind::Prismatic
        )
    }

    /// The URDF spelling of the type.
    pub fn urdf_name(self) -> &'static str {
        match self {
            JointKind::Fixed => "fixed",
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
            JointKind::Floating => "floating",
            JointKind::Planar => "planar",
        }
    }
}

impl Robot {
    /// Number of active joints (the length of `q`).
    pub fn dof(&self) -> usize {
        self.active_joints.len()
    }

    pub fn link_id(&self, name: &str) -> Option<LinkId> {
        self.links.iter().position(|l| l.name == name)
    }

    pub fn joint_id(&self, name: &str) -> Option<JointId> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The link by name, or an error naming the link and the robot's links.
    pub fn require_link(&self, name: &str) -> Result<LinkId, super::RobotError> {
        self.link_id(name)
            .ok_or_else(|| super::RobotError::UnknownLink {
                link: name.to_string(),
                known: self.links.iter().map(|l| l.name.clone()).collect(),
            })
    }

    /// Names of the active joints, in `q` order.
    pub fn active_joint_names(&self) -> Vec<&str> {
        self.active_joints
            .iter()
            .map(|&j| self.joints[j].name.as_str())
            .collect()
    }

    /// Lower and upper position limit of every active joint (`±inf` where the URDF gives none,
    /// e.g. continuous joints).
    pub fn position_limits(&self) -> Vec<(f64, f64)> {
        self.active_joints
            .iter()
            .map(|&j| self.joints[j].position_limits())
            .collect()
    }

    /// Number of active joints between the root and `link`.
    pub fn active_joints_above(&self, link: LinkId) -> usize {
        let mut n = 0;
        let mut l = link;
        while let Some(j) = self.links[l].parent_joint {
            if self.q_index[j].is_some() {
                n += 1;
            }
            l = self.joints[j].parent;
        }
        n
    }

    /// Number of joints (any kind) between the root and `link`.
    pub fn depth(&self, link: LinkId) -> usize {
        let mut n = 0;
        let mut l = link;
        while let Some(j) = self.links[l].parent_joint {
            n += 1;
            l = self.joints[j].parent;
        }
        n
    }

    /// The chain tip: the leaf link with the most active joints above it; ties are broken by
    /// the total number of joints (so `tool0` wins over `flange`-side sensor frames with fewer
    /// fixed joints); an exact tie is an error naming the candidates.
    pub fn default_tip(&self) -> Result<LinkId, super::RobotError> {
        let leaves: Vec<LinkId> = (0..self.links.len())
            .filter(|&l| self.children[l].is_empty())
            .collect();
        let key = |l: LinkId| (self.active_joints_above(l), self.depth(l));
        let best = leaves.iter().map(|&l| key(l)).max().unwrap_or((0, 0));
        let tied: Vec<LinkId> = leaves.into_iter().filter(|&l| key(l) == best).collect();
        match tied.as_slice() {
            [one] => Ok(*one),
            _ => Err(super::RobotError::AmbiguousTip {
                candidates: tied.iter().map(|&l| self.links[l].name.clone()).collect(),
            }),
        }
    }
}

impl Joint {
    /// Position limits: the URDF limits of revolute and prismatic joints, `±inf` otherwise.
    pub fn position_limits(&self) -> (f64, f64) {
        match (self.kind, self.limits) {
            (JointKind::Revolute | JointKind::Prismatic, Some(l)) => (l.lower, l.upper),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}
