//! Errors of the robot model: loading, kinematics and IK.

/// Why a robot could not be loaded or a kinematic query could not be answered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    /// The URDF is unreadable or invalid; `location` is `FILE` or `FILE:LINE`, `element` names
    /// the joint, link or geometry (e.g. `joint 'elbow_joint': origin xyz`).
    #[error("{location}: {element}: {message}")]
    Urdf {
        location: String,
        element: String,
        message: String,
    },
    #[error("link '{link}' is not in the robot (links: {})", known.join(", "))]
    UnknownLink { link: String, known: Vec<String> },
    #[error("cannot choose the chain tip: the leaves {} tie; name the link", candidates.join(", "))]
    AmbiguousTip { candidates: Vec<String> },
    #[error("expected {expected} joint values ({names}), got {got}")]
    JointCount {
        expected: usize,
        got: usize,
        names: String,
    },
    #[error("joint value {index} ({name}) is not finite ({value})")]
    NotFinite {
        index: usize,
        name: String,
        value: f64,
    },
    #[error("no chain from '{base}' to '{tip}': {reason}")]
    NoChain {
        base: String,
        tip: String,
        reason: String,
    },
    /// The chain does not have the structure the analytic UR solver needs.
    #[error("not a UR-type chain: {0}")]
    NotUr(String),
    #[error(
        "unknown UR kinematics family '{0}' (known: ur3, ur5, ur10, ur3e, ur5e, ur10e, ur16e)"
    )]
    UnknownFamily(String),
    #[error("pose is not finite")]
    PoseNotFinite,
}
