//! Transformation onto the part and the tool, interpolation, branch-keeping IK, reach, joint
//! limits and singularities.

// Joint values such as 1.5708 are the literal values of UR programs, not approximations of π/2.
#![allow(clippy::approx_constant)]

use cell_types::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use programs::plan::{plan, ArmKinematics, PlanOptions};
use programs::program::{Frame, Move, MoveKind, Program, Step, Target};
use programs::robot::{Robot, UrdfOptions};
use programs::transform::to_base;
use programs::validate::{Problem, SingularityKind};
use rand::{Rng, SeedableRng};
use std::path::Path;

const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

fn arm() -> ArmKinematics {
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/ur5e/ur5e.urdf");
    let robot = Robot::from_urdf_file(&urdf, &UrdfOptions::default()).unwrap();
    ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap()
}

fn tcp() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, 0.2)
}

fn mv(kind: MoveKind, target: Target) -> Step {
    Step::Move(Move {
        kind,
        target,
        speed: Some(0.2),
        acceleration: None,
        blend: 0.0,
        time: None,
    })
}

fn program(frame: Frame, steps: Vec<Step>) -> Program {
    Program {
        name: "t".into(),
        frame,
        tool: None,
        tcp: None,
        start_joints: None,
        steps,
    }
}

fn pose(t: [f64; 3], r: UnitQuaternion<f64>) -> Target {
    Target::Pose(Pose::from_isometry(Isometry3::from_parts(
        Translation3::from(Vector3::from(t)),
        r,
    )))
}

fn down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

/// A raster of poses in the part frame, the tool pointing down onto the part.
fn part_program() -> Program {
    let mut steps = vec![mv(MoveKind::J, Target::Joints(HOME.to_vec()))];
    steps.push(mv(MoveKind::L, pose([-0.1, -0.1, 0.1], down())));
    for (i, y) in [-0.1, 0.0, 0.1].iter().enumerate() {
        let x = if i % 2 == 0 { 0.1 } else { -0.1 };
        steps.push(mv(MoveKind::P, pose([x, *y, 0.1], down())));
        steps.push(mv(MoveKind::P, pose([x, y + 0.05, 0.1], down())));
    }
    program(Frame::Part("door".into()), steps)
}

#[test]
fn targets_are_moved_onto_the_part_and_the_tool_exactly() {
    let arm = arm();
    let t_base_part = Isometry3::from_parts(
        Translation3::new(0.45, 0.1, 0.05),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4),
    );
    let prog = part_program();
    let steps = to_base(&prog, Some(("door", &t_base_part)), &tcp()).unwrap();
    let p = plan(&arm, &steps, &tcp(), None, &PlanOptions::default()).unwrap();
    assert!(p.violations.is_empty(), "{:?}", p.violations);
    for seg in &p.segments[1..] {
        let Step::Move(m) = &prog.steps[seg.step] else {
            panic!()
        };
        let Target::Pose(t_part_tcp) = &m.target else {
            panic!()
        };
        let want = t_base_part * t_part_tcp.iso();
        let got = arm.fk(&p.samples[seg.last].q) * tcp();
        assert!((want.translation.vector - got.translation.vector).norm() < 1e-9);
        assert!(want.rotation.angle_to(&got.rotation) < 1e-9);
        // Every sample of the Cartesian segment lies on the straight TCP line, ≤ 1 mm apart.
        let (a, b) = (
            p.samples[seg.first].t_base_tcp,
            p.samples[seg.last].t_base_tcp,
        );
        let dir = (b.translation.vector - a.translation.vector).normalize();
        for k in seg.first..=seg.last {
            let s = &p.samples[k];
            let fk = arm.fk(&s.q) * tcp();
            assert!((fk.translation.vector - s.t_base_tcp.translation.vector).norm() < 1e-9);
            let off = s.t_base_tcp.translation.vector - a.translation.vector;
            assert!((off - dir * off.dot(&dir)).norm() < 1e-9);
            if k > seg.first {
                let step = (s.t_base_tcp.translation.vector
                    - p.samples[k - 1].t_base_tcp.translation.vector)
                    .norm();
                assert!(step <= 0.001 + 1e-12, "{step}");
            }
        }
    }
    assert!(to_base(&prog, None, &tcp())
        .unwrap_err()
        .to_string()
        .contains("no pose of that part"));
    assert!(to_base(&prog, Some(("box", &t_base_part)), &tcp()).is_err());
}

#[test]
fn noisy_part_poses_move_the_path_by_at_most_the_noise() {
    let arm = arm();
    let nominal = Isometry3::from_parts(
        Translation3::new(0.45, 0.0, 0.05),
        UnitQuaternion::identity(),
    );
    let prog = part_program();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (dt_max, dr_max) = (0.005, 2f64.to_radians());
    for _ in 0..5 {
        let noise = Isometry3::from_parts(
            Translation3::from(
                Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize()
                    * dt_max
                    * rng.random::<f64>(),
            ),
            UnitQuaternion::from_scaled_axis(
                Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize()
                    * dr_max
                    * rng.random::<f64>(),
            ),
        );
        let t_base_part = nominal * noise;
        let steps = to_base(&prog, Some(("door", &t_base_part)), &tcp()).unwrap();
        let p = plan(&arm, &steps, &tcp(), None, &PlanOptions::default()).unwrap();
        assert!(p.violations.is_empty(), "{:?}", p.violations);
        for seg in &p.segments[1..] {
            let Step::Move(m) = &prog.steps[seg.step] else {
                panic!()
            };
            let Target::Pose(t_part_tcp) = &m.target else {
                panic!()
            };
            let got = arm.fk(&p.samples[seg.last].q) * tcp();
            let nom = nominal * t_part_tcp.iso();
            let r = t_part_tcp.iso().translation.vector.norm();
            // |Δp| ≤ |Δt| + |Δθ|·|p_part|
            let dev = (got.translation.vector - nom.translation.vector).norm();
            assert!(dev <= dt_max + dr_max * r + 1e-9, "{dev}");
        }
    }
}

#[test]
fn a_cartesian_segment_keeps_one_arm_configuration() {
    let arm = arm();
    // A long movel across the front of the robot, seeded from every one of the 8 IK branches.
    let a = Isometry3::from_parts(Translation3::new(0.45, -0.3, 0.25), down());
    let b = Isometry3::from_parts(
        Translation3::new(0.45, 0.3, 0.35),
        down() * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.8),
    );
    let ur = arm.ur.as_ref().unwrap();
    let starts = ur.solve(&(a * tcp().inverse()));
    assert_eq!(starts.len(), 8);
    let mut branches = std::collections::HashSet::new();
    for q0 in starts {
        let prog = Program {
            start_joints: Some(q0.to_vec()),
            ..program(
                Frame::Base,
                vec![mv(MoveKind::L, Target::Pose(Pose::from_isometry(b)))],
            )
        };
        let steps = to_base(&prog, None, &tcp()).unwrap();
        let p = plan(
            &arm,
            &steps,
            &tcp(),
            prog.start_joints.as_deref(),
            &PlanOptions::default(),
        )
        .unwrap();
        let b0 = arm.branch(&q0).unwrap();
        branches.insert(format!("{b0}"));
        if p.violations.iter().any(|v| {
            !matches!(
                v.problem,
                Problem::Singularity { .. } | Problem::JointLimit { .. }
            )
        }) {
            // The branch cannot reach the whole line: reported, never a silent flip.
            assert!(p
                .violations
                .iter()
                .any(|v| matches!(v.problem, Problem::BranchFlip | Problem::Unreachable)));
            continue;
        }
        for w in p.samples.windows(2) {
            assert_eq!(arm.branch(&w[1].q), Some(b0));
            let jump = w[0]
                .q
                .iter()
                .zip(&w[1].q)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(jump < 0.05, "joint jump {jump}");
        }
    }
    assert_eq!(branches.len(), 8);
}

#[test]
fn unreachable_poses_and_joint_limits_are_reported_where_they_happen() {
    let arm = arm();
    let far = pose([1.5, 0.0, 0.3], down());
    let prog = program(
        Frame::Base,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec())),
            mv(MoveKind::L, far),
        ],
    );
    let p = plan(
        &arm,
        &to_base(&prog, None, &tcp()).unwrap(),
        &tcp(),
        None,
        &PlanOptions::default(),
    )
    .unwrap();
    let v = p
        .violations
        .iter()
        .find(|v| v.problem == Problem::Unreachable)
        .expect("unreachable");
    assert_eq!(v.step, 1);
    assert!(v.message.contains("out of reach"), "{}", v.message);
    let mut q = HOME.to_vec();
    q[0] = 7.0;
    let prog = program(
        Frame::Base,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec())),
            mv(MoveKind::J, Target::Joints(q)),
        ],
    );
    let p = plan(
        &arm,
        &to_base(&prog, None, &tcp()).unwrap(),
        &tcp(),
        None,
        &PlanOptions::default(),
    )
    .unwrap();
    assert!(p.violations.iter().any(
        |v| matches!(&v.problem, Problem::JointLimit { joint, .. } if joint == "shoulder_pan_joint")
    ));
    let mut q = HOME.to_vec();
    q[2] = f64::NAN;
    let prog = program(Frame::Base, vec![mv(MoveKind::J, Target::Joints(q))]);
    let e = plan(
        &arm,
        &to_base(&prog, None, &tcp()).unwrap(),
        &tcp(),
        None,
        &PlanOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("joint 2 is not finite"), "{e}");
}

#[test]
fn singularities_are_detected_and_named() {
    let arm = arm();
    let opts = PlanOptions::default();
    // Wrist: a movel through a configuration with q5 = 0 (its middle sample).
    let mut qa = vec![0.3, -1.2, 1.4, -1.5, 0.0, 0.0];
    let t_mid = arm.fk(&qa) * tcp();
    let shift = |d: f64| {
        Isometry3::from_parts(Translation3::new(d, 0.02, 0.0), UnitQuaternion::identity()) * t_mid
    };
    let ur = arm.ur.as_ref().unwrap();
    let q_start = ur
        .solve(&(shift(-0.05) * tcp().inverse()))
        .into_iter()
        .min_by(|x, y| {
            let d = |q: &[f64; 6]| q.iter().zip(&qa).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
            d(x).total_cmp(&d(y))
        })
        .unwrap();
    let prog = Program {
        start_joints: Some(q_start.to_vec()),
        ..program(
            Frame::Base,
            vec![mv(
                MoveKind::L,
                Target::Pose(Pose::from_isometry(shift(0.05))),
            )],
        )
    };
    let p = plan(
        &arm,
        &to_base(&prog, None, &tcp()).unwrap(),
        &tcp(),
        prog.start_joints.as_deref(),
        &opts,
    )
    .unwrap();
    let v = p
        .violations
        .iter()
        .find(|v| matches!(v.problem, Problem::Singularity { .. }))
        .unwrap_or_else(|| panic!("a singularity: {:?}", p.violations));
    assert!(
        matches!(
            v.problem,
            Problem::Singularity {
                singularity: SingularityKind::Wrist,
                ..
            }
        ),
        "{v:?}"
    );
    // Elbow: the arm stretched.
    qa = vec![0.3, -1.2, 1e-4, -1.5, 0.8, 0.0];
    assert_eq!(arm.singularity_kind(&qa), SingularityKind::Elbow);
    assert!(arm.manipulability(&qa) < opts.manipulability_threshold);
    // Shoulder: the wrist centre in the plane of joints 1 and 2 (ρ = d4 in the DH base frame).
    let d4 = ur.params.d4;
    let p5 = Vector3::new(d4 * 0.6, d4 * 0.8, 0.35);
    // p = p5 + z6 · d6 with the tool z axis pointing down.
    let t06 = Isometry3::from_parts(
        Translation3::from(p5 + (down() * Vector3::z()) * ur.params.d6),
        down(),
    );
    let t_base_flange = ur.t_base_dh0 * t06 * ur.t_dh6_tip;
    let sols = ur.solve(&t_base_flange);
    assert!(!sols.is_empty());
    for q in sols {
        assert_eq!(arm.singularity_kind(&q), SingularityKind::Shoulder, "{q:?}");
        assert!(arm.manipulability(&q) < 1e-6);
    }
    // A regular configuration is not singular.
    assert!(arm.manipulability(&HOME) > opts.manipulability_threshold);
}
