//! From a program in the base frame to a dense joint path: Cartesian interpolation of `movel` /
//! `movep` segments (default 1 mm / 0.5°), joint interpolation of `movej`, IK per sample that
//! keeps one arm configuration along a segment ([`segment_ik`]), and the time parameterization
//! of the result with the TCP speed of process segments ([`process_speed`]).

pub mod blend;
pub mod process_speed;
pub mod segment_ik;
pub mod trajectory;

pub use process_speed::{tcp_velocity, time_plan, TcpSpeedConstraint, TimedPlan};
pub use segment_ik::{plan, ArmKinematics, Branch, PlanError, PlanOptions};
pub use trajectory::{Rest, TimedEvent, TimedPiece, Trajectory};

use crate::program::MoveKind;
use crate::validate::report::Violation;
use nalgebra::Isometry3;

/// One point of the dense path.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Program step (motion) this sample belongs to; the first sample belongs to the first motion.
    pub step: usize,
    /// Joint values (rad), the arm chain's order.
    pub q: Vec<f64>,
    /// `T_base_tcp` reached at `q`.
    pub t_base_tcp: Isometry3<f64>,
}

/// A motion of the path: samples `first..=last` (the first one shared with the previous
/// segment's end). A motion that a blend arc leads into starts with the arc's samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub step: usize,
    pub kind: MoveKind,
    pub first: usize,
    pub last: usize,
    /// Constant TCP speed (m/s) of a `movep`, the TCP speed limit of a `movel` with `speed`.
    pub tcp_speed: Option<f64>,
}

/// What happens at a waypoint (after arriving at sample `sample`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    SetDigitalOut { pin: u32, value: bool },
    Dwell { seconds: f64 },
}

/// An I/O action or a dwell of the program at a sample of the path: a rest point (the motion
/// before it stops there), or the arc sample nearest the via point when the action sits
/// between two blended motions.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub step: usize,
    pub sample: usize,
    pub kind: EventKind,
}

/// A blended corner: the motion `step_in` does not stop at its target (`corner_tcp`,
/// `T_base_tcp`) but leaves its line `distance` before it (m for Cartesian motions, joint-space
/// rad for `movej`) on the arc of samples `first..=last` into the motion `step_out`.
#[derive(Debug, Clone, PartialEq)]
pub struct Blend {
    pub step_in: usize,
    pub step_out: usize,
    pub corner_tcp: Isometry3<f64>,
    pub distance: f64,
    pub first: usize,
    pub last: usize,
}

/// The dense joint path of a program and what planning found wrong with it (unreachable
/// samples, joint limits, singularities, configuration changes).
#[derive(Debug, Clone, Default)]
pub struct Plan {
    pub samples: Vec<Sample>,
    pub segments: Vec<Segment>,
    pub events: Vec<Event>,
    pub violations: Vec<Violation>,
    /// The blended corners, along the path.
    pub blends: Vec<Blend>,
    /// Samples where the arm is at rest: the start, the end, and every via point that is not
    /// blended (increasing). The timed path stops there ([`time_plan`]).
    pub stops: Vec<usize>,
}
