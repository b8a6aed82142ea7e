//! Full validation of a 1000-waypoint spray program on the UR5e in the demo cell: Cartesian
//! interpolation (1 mm / 0.5°), IK per sample, discrete and continuous collision checks
//! against the cell, the located door and the robot itself. Target: ≤ 200 ms on 2 cores.
//! Measured twice: without blends, and with 5 mm blends (arcs at the turns between passes).
//!
//! `cargo bench -p programs --bench validate`

// Joint values such as 1.5708 are the literal values of UR programs, not approximations of π/2.
#![allow(clippy::approx_constant)]

use cell_types::cell::CellDescription;
use cell_types::Pose;
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use programs::program::{Frame, Move, MoveKind, Program, Step, Target};
use programs::validate::{cell_scene, check_program, CellSceneOptions, CheckOptions};
use std::path::Path;

/// 20 passes of 50 waypoints 1 cm apart, 12 cm above the door, the gun pointing down; every
/// waypoint with blend radius `blend` (the turns between passes become arcs).
fn spray_program(blend: f64) -> Program {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let mv = |kind, target, speed| {
        Step::Move(Move {
            kind,
            target,
            speed,
            acceleration: None,
            blend,
            time: None,
        })
    };
    let mut steps = vec![mv(
        MoveKind::J,
        Target::Joints(vec![0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]),
        None,
    )];
    let mut first = true;
    for pass in 0..20 {
        let x = 0.36 + 0.01 * pass as f64;
        for k in 0..50 {
            let k = if pass % 2 == 0 { k } else { 49 - k };
            let y = -0.245 + 0.01 * k as f64;
            let pose =
                Pose::from_isometry(Isometry3::from_parts(Translation3::new(x, y, 0.25), down));
            let kind = if first { MoveKind::L } else { MoveKind::P };
            first = false;
            steps.push(mv(kind, Target::Pose(pose), Some(0.2)));
        }
    }
    assert_eq!(steps.len(), 1001);
    Program {
        name: "bench".into(),
        frame: Frame::Base,
        tool: None,
        tcp: None,
        start_joints: None,
        steps,
    }
}

fn bench(c: &mut Criterion) {
    let cell_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    let cell = CellDescription::load(&cell_path).unwrap();
    let t_base_door = Isometry3::from_parts(
        Translation3::new(0.56, 0.0, 0.111),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    );
    let (scene, arm, tcp) = cell_scene(
        &cell,
        &CellSceneOptions {
            tool: Some("spray_gun".into()),
            part: Some(("door".into(), t_base_door)),
            acm_samples: 5000,
            seed: 1,
            part_state: None,
        },
    )
    .unwrap();
    let options = CheckOptions::default();
    let mut g = c.benchmark_group("validate");
    g.sample_size(10);
    // Without blends (as in the first measurement) and with 5 mm blends at every waypoint (the
    // 38 turns between passes become arcs; the straight waypoints are passed without a stop).
    for (name, blend) in [
        ("spray_1000_waypoints_ur5e", 0.0),
        ("spray_1000_waypoints_ur5e_blend_5mm", 0.005),
    ] {
        let program = spray_program(blend);
        let report = check_program(&program, &scene, &arm, &tcp, None, &options).unwrap();
        assert!(report.pass, "{}", report.text());
        eprintln!(
            "{name}: {} samples, min clearance {:.1} mm, {} threads",
            report.samples,
            report.min_clearance_m * 1e3,
            rayon::current_num_threads()
        );
        g.bench_function(name, |b| {
            b.iter(|| check_program(&program, &scene, &arm, &tcp, None, &options).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
