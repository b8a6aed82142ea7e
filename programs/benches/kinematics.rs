//! FK and all-8 analytic IK per call on the project's UR5e (base_link → tool0), plus whole-tree
//! FK and one numeric IK solve on the Panda for reference.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Isometry3;
use programs::robot::{NumericIk, NumericIkOptions, Robot, UrIk, UrdfOptions};
use std::hint::black_box;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let p = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/ur5e/ur5e.urdf"
    ));
    let robot = Robot::from_urdf_file(p, &UrdfOptions::default()).unwrap();
    let chain = robot.chain("base_link", "tool0").unwrap();
    let ik = UrIk::from_chain(&chain, None).unwrap();
    let q = [0.5, -1.2, 1.4, -1.8, -1.57, 0.3];
    let target = chain.fk(&q);

    c.bench_function("ur5e_fk_chain", |b| b.iter(|| chain.fk(black_box(&q))));
    let mut poses = vec![Isometry3::identity(); robot.links.len()];
    c.bench_function("ur5e_fk_all_links", |b| {
        b.iter(|| robot.link_poses_into(black_box(&q), &mut poses).unwrap())
    });
    let mut out = [[0.0; 6]; 8];
    c.bench_function("ur5e_ik_analytic_all8", |b| {
        b.iter(|| ik.solve_into(black_box(&target), &mut out))
    });

    let panda_path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/robots/franka_panda/panda_arm.urdf"
    ));
    if let Ok(panda) = Robot::from_urdf_file(panda_path, &UrdfOptions::default()) {
        let pc = panda.chain("panda_link0", "panda_link8").unwrap();
        let num = NumericIk::new(&pc, NumericIkOptions::default());
        let pq = [0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5];
        let pt = pc.fk(&pq);
        let start = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
        c.bench_function("panda_ik_numeric_from_nearby", |b| {
            b.iter(|| num.solve(black_box(&pt), Some(&start)).unwrap())
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
