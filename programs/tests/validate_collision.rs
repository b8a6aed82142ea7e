//! Collision validation at the samples and continuously between them.

// Joint values such as 1.5708 are the literal values of UR programs, not approximations of π/2.
#![allow(clippy::approx_constant)]

use cell_types::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use programs::collision::{AcmSampling, Attachment, CollisionModel, Obstacle};
use programs::plan::{ArmKinematics, PlanOptions};
use programs::program::{Frame, Move, MoveKind, Program, Step, Target};
use programs::robot::{GeometrySpec, Robot, UrdfOptions};
use programs::validate::{check_program, plot, CheckOptions, Problem, Scene, ValidateOptions};
use std::path::Path;

const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

fn robot() -> Robot {
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/ur5e/ur5e.urdf");
    Robot::from_urdf_file(&urdf, &UrdfOptions::default()).unwrap()
}

fn tcp() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, 0.1)
}

/// The UR5e with a 1 mm sphere at the TCP and a 5 mm cube centred at `cube` (base frame).
fn scene(cube: Vector3<f64>) -> (Scene, ArmKinematics) {
    scene_turned(cube, UnitQuaternion::identity())
}

/// [`scene`] with the cube turned by `rotation`.
fn scene_turned(cube: Vector3<f64>, rotation: UnitQuaternion<f64>) -> (Scene, ArmKinematics) {
    let robot = robot();
    let arm = ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let tip = Attachment {
        name: "tip".into(),
        link: "tool0".into(),
        geometry: GeometrySpec::Sphere { radius: 0.001 },
        origin: tcp(),
        touch_links: vec!["wrist_3_link".into()],
    };
    let obstacle = Obstacle {
        name: "cube".into(),
        geometry: GeometrySpec::Box { size: [0.005; 3] },
        pose: Isometry3::from_parts(Translation3::from(cube), rotation),
    };
    let mut model = CollisionModel::new(&robot, &[obstacle], &[tip]).unwrap();
    let acm = model.sample_acm(&AcmSampling {
        samples: 2000,
        seed: 1,
        always_fraction: 0.95,
    });
    model.allow(&acm);
    (Scene::new(model, &arm, None).unwrap(), arm)
}

/// movej home, then a 10 cm movel along +x sampled every 1 cm.
fn program(start: &Isometry3<f64>) -> Program {
    let end =
        Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.0), UnitQuaternion::identity()) * start;
    Program {
        name: "line".into(),
        frame: Frame::Base,
        tool: None,
        tcp: None,
        start_joints: None,
        steps: vec![
            Step::Move(Move {
                kind: MoveKind::J,
                target: Target::Joints(HOME.to_vec()),
                speed: None,
                acceleration: None,
                blend: 0.0,
                time: None,
            }),
            Step::Move(Move {
                kind: MoveKind::L,
                target: Target::Pose(Pose::from_isometry(end)),
                speed: Some(0.1),
                acceleration: None,
                blend: 0.0,
                time: None,
            }),
        ],
    }
}

fn options(continuous: bool) -> CheckOptions {
    CheckOptions {
        plan: PlanOptions {
            linear_step: 0.01,
            ..Default::default()
        },
        validate: ValidateOptions {
            margin: 0.0,
            continuous,
            ..Default::default()
        },
        timing: None,
    }
}

#[test]
fn a_5mm_obstacle_between_two_1cm_samples_is_found() {
    let robot = robot();
    let arm0 = ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let start = arm0.fk(&HOME) * tcp();
    // Samples at x0 + 0.04 and x0 + 0.05; the cube spans x0 + [0.0425, 0.0475].
    let cube = start.translation.vector + Vector3::new(0.045, 0.0, 0.0);
    let (scene, arm) = scene(cube);
    let prog = program(&start);
    let discrete = check_program(&prog, &scene, &arm, &tcp(), None, &options(false)).unwrap();
    assert!(
        discrete.pass,
        "the samples alone miss it: {}",
        discrete.text()
    );
    assert!(
        discrete.min_clearance_m > 0.001,
        "{}",
        discrete.min_clearance_m
    );
    let full = check_program(&prog, &scene, &arm, &tcp(), None, &options(true)).unwrap();
    assert!(!full.pass);
    let v = full.first_violation.as_ref().unwrap();
    let Problem::Collision {
        pair,
        between_samples,
        fraction,
        ..
    } = &v.problem
    else {
        panic!("{v:?}")
    };
    assert!(*between_samples);
    assert_eq!(pair, &["tip".to_string(), "cube".to_string()]);
    // Between the samples at +4 cm and +5 cm of the movel (step 1).
    assert_eq!(v.step, 1);
    let s = &full.clearance.tcp_path_m;
    assert!(
        (s[v.sample] - 0.04).abs() < 1e-9 && (s[v.sample + 1] - 0.05).abs() < 1e-9,
        "{v:?}"
    );
    assert!(*fraction > 0.2 && *fraction < 0.8, "{fraction}");
    let svg = plot::clearance_svg(&full, 0.0);
    assert!(svg.starts_with("<svg") && svg.contains("polyline") && svg.contains("fill=\"red\""));
}

#[test]
fn a_5mm_obstacle_3mm_beside_the_path_is_not_reported() {
    let robot = robot();
    let arm0 = ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let start = arm0.fk(&HOME) * tcp();
    // Cube face 3 mm beside the line the 1 mm sphere travels (centre 2.5 + 1 + 3 mm off).
    let cube = start.translation.vector + Vector3::new(0.045, 0.0065, 0.0);
    let (scene, arm) = scene(cube);
    let full = check_program(&program(&start), &scene, &arm, &tcp(), None, &options(true)).unwrap();
    assert!(full.pass, "{}", full.text());
    assert!(
        full.min_clearance_m > 0.003 - 1e-4,
        "{}",
        full.min_clearance_m
    );
}

#[test]
fn a_sample_inside_an_obstacle_is_reported_with_pair_and_depth() {
    let robot = robot();
    let arm0 = ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let start = arm0.fk(&HOME) * tcp();
    // The cube centred on the sample at +5 cm.
    let cube = start.translation.vector + Vector3::new(0.05, 0.0, 0.0);
    let (scene, arm) = scene(cube);
    let r = check_program(&program(&start), &scene, &arm, &tcp(), None, &options(true)).unwrap();
    assert!(!r.pass);
    let v = r.first_violation.as_ref().unwrap();
    let Problem::Collision {
        pair,
        between_samples,
        depth,
        distance,
        ..
    } = &v.problem
    else {
        panic!()
    };
    assert_eq!(pair[1], "cube");
    assert!(!between_samples);
    assert_eq!(*distance, 0.0);
    // Sphere r = 1 mm at the cube centre (half side 2.5 mm): penetration 3.5 mm.
    assert!((depth - 0.0035).abs() < 2e-4, "{depth}");
    assert!(
        r.text().contains("FAIL") && r.text().contains("tip / cube"),
        "{}",
        r.text()
    );
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["first_violation"]["kind"], "collision");
    assert_eq!(json["first_violation"]["step"], 1);
}

/// movej home, movel 10 cm along +x with blend `r`, movel 10 cm along +y.
fn corner_program(start: &Isometry3<f64>, r: f64) -> Program {
    let to = |d: Vector3<f64>| {
        Target::Pose(Pose::from_isometry(
            Isometry3::from_parts(Translation3::from(d), UnitQuaternion::identity()) * start,
        ))
    };
    let mv = |kind, target, blend| {
        Step::Move(Move {
            kind,
            target,
            speed: Some(0.1),
            acceleration: None,
            blend,
            time: None,
        })
    };
    Program {
        name: "corner".into(),
        frame: Frame::Base,
        tool: None,
        tcp: None,
        start_joints: None,
        steps: vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
            mv(MoveKind::L, to(Vector3::new(0.1, 0.0, 0.0)), r),
            mv(MoveKind::L, to(Vector3::new(0.1, 0.1, 0.0)), 0.0),
        ],
    }
}

#[test]
fn the_blend_arc_is_validated_between_its_samples() {
    let robot = robot();
    let arm0 = ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let start = arm0.fk(&HOME) * tcp();
    let r = 0.02;
    let corner = start.translation.vector + Vector3::new(0.1, 0.0, 0.0);
    // The cube sits on the middle of the 20 mm arc, r (√2 − 1) = 8.3 mm inside the corner,
    // turned 45° so a face is square to the arc. Samples every 12 mm put arc samples at 30° and
    // 60°: the straight step between them passes 0.7 mm from the cube's centre (inside it), the
    // samples themselves 1.7 mm from its faces; the unblended corner stays 1.3 mm away.
    let cube = corner + Vector3::new(-1.0, 1.0, 0.0).normalize() * r * (2f64.sqrt() - 1.0);
    let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_4);
    let (scene, arm) = scene_turned(cube, turned);
    let opts = |continuous| CheckOptions {
        plan: PlanOptions {
            linear_step: 0.012,
            ..Default::default()
        },
        ..options(continuous)
    };
    let blended = corner_program(&start, r);
    let discrete = check_program(&blended, &scene, &arm, &tcp(), None, &opts(false)).unwrap();
    assert!(discrete.pass, "{}", discrete.text());
    assert!(
        discrete.min_clearance_m > 0.001,
        "{}",
        discrete.min_clearance_m
    );
    let full = check_program(&blended, &scene, &arm, &tcp(), None, &opts(true)).unwrap();
    assert!(!full.pass);
    let v = full.first_violation.as_ref().unwrap();
    let Problem::Collision {
        pair,
        between_samples,
        ..
    } = &v.problem
    else {
        panic!("{v:?}")
    };
    assert!(*between_samples);
    assert_eq!(pair, &["tip".to_string(), "cube".to_string()]);
    // On the arc, which belongs to the motion it leads into, between its 30° and 60° samples.
    let steps = programs::transform::to_base(&blended, None, &tcp()).unwrap();
    let p = programs::plan::plan(&arm, &steps, &tcp(), None, &opts(true).plan).unwrap();
    let b = &p.blends[0];
    assert_eq!(b.last - b.first, 3);
    assert_eq!((v.step, v.sample), (2, b.first + 1));
    // Without the blend the path keeps its distance from the cube.
    let sharp = corner_program(&start, 0.0);
    let full = check_program(&sharp, &scene, &arm, &tcp(), None, &opts(true)).unwrap();
    assert!(full.pass, "{}", full.text());
    assert!(full.min_clearance_m > 0.001, "{}", full.min_clearance_m);
}

#[test]
fn the_report_gives_the_io_actions_at_their_times() {
    let robot = robot();
    let arm0 = ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let start = arm0.fk(&HOME) * tcp();
    // The cube far away: the program passes.
    let (scene, arm) = scene(start.translation.vector + Vector3::new(0.0, -0.2, 0.0));
    let mut prog = corner_program(&start, 0.0);
    prog.steps.insert(2, Step::Dwell { seconds: 0.25 });
    prog.steps.insert(
        3,
        Step::SetDigitalOut {
            pin: 1,
            value: true,
        },
    );
    let options = CheckOptions {
        timing: Some((
            programs::timing::JointLimits {
                vmax: vec![1.0; 6],
                amax: vec![2.0; 6],
            },
            programs::timing::TimingOptions::default(),
        )),
        ..options(true)
    };
    let r = check_program(&prog, &scene, &arm, &tcp(), None, &options).unwrap();
    assert!(r.pass, "{}", r.text());
    assert_eq!(r.events.len(), 2);
    let json = serde_json::to_value(&r).unwrap();
    let io = &json["events"][1];
    assert_eq!(io["kind"], "set_digital_out");
    assert_eq!(
        (io["pin"].as_u64(), io["value"].as_bool()),
        (Some(1), Some(true))
    );
    // After the 0.25 s dwell that starts when the arm arrives at the corner.
    let arrive = json["events"][0]["time"].as_f64().unwrap();
    assert!((io["time"].as_f64().unwrap() - arrive - 0.25).abs() < 1e-9);
    assert_eq!(
        io["tick"].as_u64().unwrap(),
        json["events"][0]["tick"].as_u64().unwrap() + 125
    );
    assert!(r.text().contains("digital out 1 = on"), "{}", r.text());
}
