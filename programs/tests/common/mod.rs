//! What the planned-program tests share: the project's UR5e with a 20 cm TCP, moves at
//! 0.1 m/s around a home pose, and planning a list of steps in the base frame.

// Joint values such as 1.5708 are the literal values of UR programs, not approximations of π/2.
#![allow(clippy::approx_constant)]
// Each test file compiles this module on its own and uses only part of it.
#![allow(dead_code)]

use cell_types::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use programs::plan::{plan, ArmKinematics, Plan, PlanOptions};
use programs::program::{Frame, Move, MoveKind, Program, Step, Target};
use programs::robot::{Robot, UrdfOptions};
use programs::transform::to_base;
use std::path::Path;

pub const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];
/// The TCP speed of every [`mv`] (m/s).
pub const V: f64 = 0.1;

pub fn arm() -> ArmKinematics {
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/ur5e/ur5e.urdf");
    let robot = Robot::from_urdf_file(&urdf, &UrdfOptions::default()).unwrap();
    ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap()
}

/// `T_flange_tcp`.
pub fn tcp() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, 0.2)
}

pub fn mv(kind: MoveKind, target: Target, blend: f64) -> Step {
    Step::Move(Move {
        kind,
        target,
        speed: Some(V),
        acceleration: None,
        blend,
        time: None,
    })
}

/// The TCP at HOME moved by `d` (base frame), same orientation.
pub fn at(arm: &ArmKinematics, d: Vector3<f64>) -> Target {
    let start = arm.fk(&HOME) * tcp();
    Target::Pose(Pose::from_isometry(
        Isometry3::from_parts(Translation3::from(d), UnitQuaternion::identity()) * start,
    ))
}

/// movej HOME, movel +10 cm x with blend `r`, movel +10 cm y.
pub fn corner(arm: &ArmKinematics, r: f64) -> Vec<Step> {
    vec![
        mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
        mv(MoveKind::L, at(arm, Vector3::new(0.1, 0.0, 0.0)), r),
        mv(MoveKind::L, at(arm, Vector3::new(0.1, 0.1, 0.0)), 0.0),
    ]
}

/// `steps` (base frame) planned with the default options; the plan must have no violations.
pub fn planned(arm: &ArmKinematics, steps: Vec<Step>) -> Plan {
    let prog = Program {
        name: "t".into(),
        frame: Frame::Base,
        tool: None,
        tcp: None,
        start_joints: None,
        steps,
    };
    let p = plan(
        arm,
        &to_base(&prog, None, &tcp()).unwrap(),
        &tcp(),
        None,
        &PlanOptions::default(),
    )
    .unwrap();
    assert!(p.violations.is_empty(), "{:?}", p.violations);
    p
}
