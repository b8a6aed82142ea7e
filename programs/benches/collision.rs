//! Collision check per configuration: the ../shared UR5e (its collision STL meshes) with
//! self-collision against 10 obstacles. Before measuring, the scene (shapes, checked pairs, and
//! per configuration every shape's `T_root_geometry` with this model's answer) is written to
//! `target/collision_scene.json`, which `bench/fcl_collision.py` reads to run python-fcl on
//! the same meshes, poses and pairs.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Vector3};
use programs::collision::{CollisionModel, Obstacle, QueryOptions};
use programs::robot::{GeometrySpec, Robot, UrdfOptions};
use rand::{Rng, SeedableRng};
use std::hint::black_box;
use std::path::Path;

const SHARED_UR5E: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);
const CONFIGS: usize = 200;

fn obstacles() -> Vec<Obstacle> {
    (0..10)
        .map(|i| {
            let a = i as f64 * 0.628;
            Obstacle {
                name: format!("ob{i}"),
                geometry: match i % 3 {
                    0 => GeometrySpec::Box {
                        size: [0.1, 0.2, 0.3],
                    },
                    1 => GeometrySpec::Sphere { radius: 0.08 },
                    _ => GeometrySpec::Cylinder {
                        radius: 0.05,
                        length: 0.4,
                    },
                },
                pose: Isometry3::new(
                    Vector3::new(0.6 * a.cos(), 0.6 * a.sin(), 0.1 + 0.06 * i as f64),
                    Vector3::new(0.3 * a, 0.2, -0.1 * a),
                ),
            }
        })
        .collect()
}

fn configs(n: usize) -> Vec<Vec<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    (0..n)
        .map(|_| (0..6).map(|_| rng.random_range(-3.1..3.1)).collect())
        .collect()
}

fn iso_rows(t: &Isometry3<f64>) -> Vec<f64> {
    let m = t.to_homogeneous();
    (0..16).map(|k| m[(k / 4, k % 4)]).collect()
}

fn export(model: &CollisionModel, robot: &Robot, qs: &[Vec<f64>], opts: &QueryOptions) {
    use serde_json::json;
    let bodies: Vec<_> = model
        .bodies()
        .iter()
        .map(|b| {
            let parts: Vec<_> = b
                .parts
                .iter()
                .map(|p| {
                    let s = &p.shape;
                    if let Some(m) = &p.built.mesh {
                        let convex = p.built.mesh_repr == Some(programs::collision::MeshRepr::ConvexHull);
                        let mesh = if convex {
                            let pts: Vec<_> = m
                                .vertices
                                .iter()
                                .map(|v| parry3d::math::Vector::new(v[0] as f32, v[1] as f32, v[2] as f32))
                                .collect();
                            programs::collision::shapes::hull_of(&pts)
                        } else {
                            (**m).clone()
                        };
                        json!({ "kind": if convex { "convex" } else { "mesh" },
                                "vertices": mesh.vertices, "triangles": mesh.triangles })
                    } else if let Some(c) = s.as_cuboid() {
                        let h = c.half_extents;
                        json!({ "kind": "box", "size": [2.0 * h.x, 2.0 * h.y, 2.0 * h.z] })
                    } else if let Some(c) = s.as_ball() {
                        json!({ "kind": "sphere", "radius": c.radius })
                    } else if let Some(c) = s.as_cylinder() {
                        json!({ "kind": "cylinder", "radius": c.radius, "length": 2.0 * c.half_height })
                    } else {
                        panic!("unexpected shape in {}", b.name)
                    }
                })
                .collect();
            json!({ "name": b.name, "parts": parts })
        })
        .collect();
    let names: Vec<&str> = model.bodies().iter().map(|b| b.name.as_str()).collect();
    let pairs: Vec<[usize; 2]> = model
        .checked_pairs()
        .iter()
        .map(|[a, b]| {
            [
                names.iter().position(|n| n == a).unwrap(),
                names.iter().position(|n| n == b).unwrap(),
            ]
        })
        .collect();
    let cfgs: Vec<_> = qs
        .iter()
        .map(|q| {
            let poses = robot.link_poses(q).unwrap();
            let world = model.part_poses(&poses);
            // T_root_geometry = T_root_shape · T_geometry_shape⁻¹ (URDF conventions: z-axis cylinders).
            let geo: Vec<Vec<Vec<f64>>> = world
                .iter()
                .zip(model.bodies())
                .map(|(ts, b)| {
                    ts.iter().zip(&b.parts).map(|(t, p)| iso_rows(&(t * p.built.t_geometry_shape.inverse()))).collect()
                })
                .collect();
            let r = model.check_poses(&poses, opts);
            json!({ "q": q, "poses": geo, "collision": r.collision, "min_distance": r.min_distance, "pairs": r.pairs })
        })
        .collect();
    let doc = json!({ "bodies": bodies, "pairs": pairs, "max_distance": opts.max_distance, "configs": cfgs });
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(
        out.join("collision_scene.json"),
        serde_json::to_string(&doc).unwrap(),
    )
    .unwrap();
}

fn bench(c: &mut Criterion) {
    let robot = Robot::from_urdf_file(Path::new(SHARED_UR5E), &UrdfOptions::default()).unwrap();
    let model = CollisionModel::new(&robot, &obstacles(), &[]).unwrap();
    let opts = QueryOptions::default();
    let qs = configs(CONFIGS);
    export(&model, &robot, &qs, &opts);
    let poses: Vec<_> = qs.iter().map(|q| robot.link_poses(q).unwrap()).collect();
    let mut g = c.benchmark_group("collision_ur5e_10_obstacles");
    let mut k = 0;
    g.bench_function("check_per_config (collision + min distance + pairs)", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            black_box(model.check_poses(black_box(&poses[k]), &opts))
        })
    });
    g.bench_function("in_collision_per_config", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            black_box(model.in_collision_poses(black_box(&poses[k]), &opts))
        })
    });
    g.bench_function("check_per_config_with_fk", |b| {
        b.iter(|| {
            k = (k + 1) % qs.len();
            black_box(model.check(black_box(&qs[k]), &opts).unwrap())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
