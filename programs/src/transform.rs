//! Moving a program onto the cell: `T_base_tcp_target = T_base_part · T_part_tcp` for a
//! program taught in a part's frame (the part where it was located), and the flange target
//! `T_base_flange = T_base_tcp · T_tcp_flange` for the mounted tool (`T_flange_tcp` inverted).

use crate::program::{Frame, Move, MoveKind, Program, Step, Target};
use nalgebra::Isometry3;

/// A motion target in the robot's base frame.
#[derive(Debug, Clone, PartialEq)]
pub enum BaseTarget {
    Joints(Vec<f64>),
    Pose {
        t_base_tcp: Isometry3<f64>,
        t_base_flange: Isometry3<f64>,
    },
}

/// A motion of the program with its target moved into the base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseMove {
    /// Index of the step in the program.
    pub step: usize,
    pub kind: MoveKind,
    pub target: BaseTarget,
    pub speed: Option<f64>,
    pub acceleration: Option<f64>,
    pub blend: f64,
    pub time: Option<f64>,
}

/// A program step in the base frame.
#[derive(Debug, Clone, PartialEq)]
pub enum BaseStep {
    Move(BaseMove),
    SetDigitalOut { step: usize, pin: u32, value: bool },
    Dwell { step: usize, seconds: f64 },
}

/// Why a program could not be moved onto the cell.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    #[error("frame `{frame}`: the program is taught on part `{part}` but no pose of that part was given (locate it or pass --part-pose)")]
    MissingPartPose { frame: String, part: String },
    #[error("frame `{frame}`: the given part pose is for part `{given}`, not `{part}`")]
    WrongPart {
        frame: String,
        part: String,
        given: String,
    },
    #[error("{what}: pose is not finite")]
    NotFinite { what: String },
}

fn finite(t: &Isometry3<f64>) -> bool {
    t.to_homogeneous().iter().all(|v| v.is_finite())
}

/// Move `program` into the base frame. `part` is the located part `(name, T_base_part)`;
/// `t_flange_tcp` the mounted tool's TCP (identity: the flange is the TCP).
pub fn to_base(
    program: &Program,
    part: Option<(&str, &Isometry3<f64>)>,
    t_flange_tcp: &Isometry3<f64>,
) -> Result<Vec<BaseStep>, TransformError> {
    if !finite(t_flange_tcp) {
        return Err(TransformError::NotFinite {
            what: "tool tcp (T_flange_tcp)".into(),
        });
    }
    let t_base_frame = match &program.frame {
        Frame::Base => Isometry3::identity(),
        Frame::Part(name) => match part {
            None => {
                return Err(TransformError::MissingPartPose {
                    frame: program.frame.to_string(),
                    part: name.clone(),
                })
            }
            Some((given, _)) if given != name => {
                return Err(TransformError::WrongPart {
                    frame: program.frame.to_string(),
                    part: name.clone(),
                    given: given.to_string(),
                })
            }
            Some((_, t)) => {
                if !finite(t) {
                    return Err(TransformError::NotFinite {
                        what: format!("T_base_part of part `{name}`"),
                    });
                }
                *t
            }
        },
    };
    let t_tcp_flange = t_flange_tcp.inverse();
    let mut out = Vec::with_capacity(program.steps.len());
    for (i, s) in program.steps.iter().enumerate() {
        out.push(match s {
            Step::Move(Move {
                kind,
                target,
                speed,
                acceleration,
                blend,
                time,
            }) => BaseStep::Move(BaseMove {
                step: i,
                kind: *kind,
                target: match target {
                    Target::Joints(q) => BaseTarget::Joints(q.clone()),
                    Target::Pose(p) => {
                        let t_base_tcp = t_base_frame * p.iso();
                        BaseTarget::Pose {
                            t_base_tcp,
                            t_base_flange: t_base_tcp * t_tcp_flange,
                        }
                    }
                },
                speed: *speed,
                acceleration: *acceleration,
                blend: *blend,
                time: *time,
            }),
            Step::SetDigitalOut { pin, value } => BaseStep::SetDigitalOut {
                step: i,
                pin: *pin,
                value: *value,
            },
            Step::Dwell { seconds } => BaseStep::Dwell {
                step: i,
                seconds: *seconds,
            },
        });
    }
    Ok(out)
}
