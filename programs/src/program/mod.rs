//! Offline robot programs: the in-memory form ([`Program`]), the TOML/JSON file format
//! ([`format`], documented in `docs/programs.md`) and importers for URScript
//! ([`import_urscript`]) and CSV pose lists ([`import_csv`]).
//!
//! Poses of a program are `T_frame_tcp`: the tool centre point in the program's frame (the
//! robot base, or the part the program was taught on), in metres and a unit quaternion.

pub mod format;
pub mod import_csv;
pub mod import_urscript;

use cell_types::Pose;
use std::fmt;
use std::path::PathBuf;

/// The frame a program's poses are given in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    /// The robot's `base_link` (the cell description's base frame).
    Base,
    /// The named part of the cell: poses are `T_part_tcp`, moved onto the located part.
    Part(String),
}

impl Frame {
    /// Parse `base` or `part:NAME`.
    pub fn parse(text: &str) -> Result<Frame, String> {
        let t = text.trim();
        if t == "base" {
            return Ok(Frame::Base);
        }
        match t.strip_prefix("part:") {
            Some(name) if !name.trim().is_empty() => Ok(Frame::Part(name.trim().to_string())),
            _ => Err(format!(
                "unknown frame `{text}`: expected `base` or `part:NAME` (e.g. `part:door`)"
            )),
        }
    }
}

impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Frame::Base => write!(f, "base"),
            Frame::Part(n) => write!(f, "part:{n}"),
        }
    }
}

/// The kind of a motion, as in URScript.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveKind {
    /// Linear in joint space (`speed` rad/s, `acceleration` rad/s²).
    J,
    /// Linear in tool space (`speed` m/s, `acceleration` m/s²).
    L,
    /// Process move: linear in tool space at constant TCP speed (`speed` m/s).
    P,
}

impl MoveKind {
    pub fn name(self) -> &'static str {
        match self {
            MoveKind::J => "movej",
            MoveKind::L => "movel",
            MoveKind::P => "movep",
        }
    }
}

/// Where a motion goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// Joint values (rad), URDF order of the arm's active joints.
    Joints(Vec<f64>),
    /// `T_frame_tcp`.
    Pose(Pose),
}

/// One motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Move {
    pub kind: MoveKind,
    pub target: Target,
    /// rad/s for `movej`, m/s (TCP) for `movel`/`movep`; the robot's limit when absent.
    pub speed: Option<f64>,
    /// rad/s² for `movej`, m/s² for `movel`/`movep`.
    pub acceleration: Option<f64>,
    /// Blend radius (m) towards the next motion; 0 stops at the target.
    pub blend: f64,
    /// Requested duration (s), URScript's `t=`; overrides speed and acceleration.
    pub time: Option<f64>,
}

/// One step of a program.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    Move(Move),
    /// Set a standard digital output when the previous motion has arrived (spray on/off).
    SetDigitalOut {
        pin: u32,
        value: bool,
    },
    /// Wait at the current waypoint.
    Dwell {
        seconds: f64,
    },
}

/// An offline program.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub name: String,
    pub frame: Frame,
    /// A tool of the cell description (`[[tools]] name`), whose `tcp` is `T_flange_tcp`.
    pub tool: Option<String>,
    /// `T_flange_tcp` given in the program itself; overrides the cell tool's TCP.
    pub tcp: Option<Pose>,
    /// The arm's configuration before the first motion (seeds the IK of a first pose target).
    pub start_joints: Option<Vec<f64>>,
    pub steps: Vec<Step>,
}

impl Program {
    /// The motions with their step index.
    pub fn moves(&self) -> impl Iterator<Item = (usize, &Move)> {
        self.steps.iter().enumerate().filter_map(|(i, s)| match s {
            Step::Move(m) => Some((i, m)),
            _ => None,
        })
    }
}

/// A located error in a program file or an import: `file:line:col: field: message`.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramError {
    pub file: PathBuf,
    /// 1-based line and column, where known.
    pub location: Option<(usize, usize)>,
    /// Dotted field path (`steps[3].pose`), empty for the document or a script line.
    pub field: String,
    pub message: String,
}

impl ProgramError {
    pub fn new(file: &std::path::Path, message: impl Into<String>) -> ProgramError {
        ProgramError {
            file: file.to_path_buf(),
            location: None,
            field: String::new(),
            message: message.into(),
        }
    }

    /// An error at a 1-based line of a text file (script, CSV).
    pub fn at_line(file: &std::path::Path, line: usize, message: impl Into<String>) -> Self {
        ProgramError {
            location: Some((line, 1)),
            ..ProgramError::new(file, message)
        }
    }
}

impl fmt::Display for ProgramError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        match self.location {
            Some((line, 1)) if self.field.is_empty() => write!(f, ":{line}")?,
            Some((line, col)) => write!(f, ":{line}:{col}")?,
            None => {}
        }
        if !self.field.is_empty() {
            write!(f, ": {}", self.field)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ProgramError {}
