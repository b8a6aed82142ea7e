//! Collision model: hand-built free and colliding UR5e configurations (self and environment),
//! analytic distances, the allowed-collision matrix, attachments, margins, and the broad phase
//! against brute force.

use nalgebra::{Isometry3, Vector3};
use programs::collision::shapes::mesh_shape;
use programs::collision::{
    Acm, AcmSampling, Attachment, CollisionModel, MeshRepr, Obstacle, QueryOptions, Reason,
};
use programs::mesh::TriMesh;
use programs::robot::{GeometrySpec, Robot, UrdfOptions};
use rand::{Rng, SeedableRng};
use std::f64::consts::FRAC_PI_2;
use std::path::Path;

const OWN_UR5E: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/robots/ur5e/ur5e.urdf"
);
const SHARED_UR5E: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

fn robot(path: &str) -> Robot {
    Robot::from_urdf_file(Path::new(path), &UrdfOptions::default())
        .unwrap_or_else(|e| panic!("{e}"))
}

fn pair(a: &str, b: &str) -> [String; 2] {
    [a.to_string(), b.to_string()]
}

fn opts() -> QueryOptions {
    QueryOptions::default()
}

const UPRIGHT: [f64; 6] = [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0];
/// Elbow folded back by 166°: the forearm lies on the shoulder, the wrist on the upper arm.
const FOLDED: [f64; 6] = [0.0, -FRAC_PI_2, 2.9, 0.0, 0.0, 0.0];

#[test]
fn shared_ur5e_self_collision_free_and_folded() {
    let r = robot(SHARED_UR5E);
    let m = CollisionModel::new(&r, &[], &[]).unwrap();
    for b in m.bodies() {
        assert!(
            b.parts.iter().all(|p| p.built.mesh_repr.is_some()),
            "{}: meshes expected",
            b.name
        );
    }
    for q in [[0.0; 6], UPRIGHT] {
        let res = m.check(&q, &opts()).unwrap();
        assert!(!res.collision, "{q:?}: {:?}", res.pairs);
        assert!(
            res.min_distance > 0.005 && res.min_distance < 0.05,
            "{}",
            res.min_distance
        );
    }
    let res = m.check(&FOLDED, &opts()).unwrap();
    assert!(res.collision);
    assert_eq!(res.min_distance, 0.0);
    for want in [
        pair("shoulder_link", "forearm_link"),
        pair("upper_arm_link", "wrist_1_link"),
    ] {
        assert!(res.pairs.contains(&want), "{want:?} not in {:?}", res.pairs);
    }
    // Adjacent links are never reported, even though they touch at the joints.
    assert!(!res.pairs.contains(&pair("upper_arm_link", "forearm_link")));
    // Mirror fold: the same contacts.
    let mut q = FOLDED;
    q[2] = -2.9;
    let res = m.check(&q, &opts()).unwrap();
    assert!(
        res.pairs.contains(&pair("upper_arm_link", "wrist_1_link")),
        "{:?}",
        res.pairs
    );
}

#[test]
fn environment_box_where_the_forearm_is() {
    let r = robot(SHARED_UR5E);
    // At q = 0 the forearm runs along +x from (0.425, 0, 0.1625) to (0.817, 0.133, 0.1625).
    let obstacles = [
        Obstacle {
            name: "box".into(),
            geometry: GeometrySpec::Box {
                size: [0.1, 0.1, 0.1],
            },
            pose: Isometry3::translation(0.6, 0.0, 0.17),
        },
        Obstacle {
            name: "table".into(),
            geometry: GeometrySpec::Box {
                size: [2.0, 2.0, 0.05],
            },
            pose: Isometry3::translation(0.0, 0.0, -0.03),
        },
    ];
    let m = CollisionModel::new(&r, &obstacles, &[]).unwrap();
    let res = m.check(&[0.0; 6], &opts()).unwrap();
    assert!(res.collision);
    assert_eq!(res.pairs, vec![pair("forearm_link", "box")]);
    // The base stands 5 mm above the table: free.
    assert!(!res.pairs.iter().any(|p| p[1] == "table"));
    // Upright, the arm is clear of the box.
    let res = m.check(&UPRIGHT, &opts()).unwrap();
    assert!(!res.collision, "{:?}", res.pairs);
    // Reaching down into the table: shoulder lift +0.6 rad drops the wrist through it.
    let res = m.check(&[0.0, 0.9, 0.0, 0.0, 0.0, 0.0], &opts()).unwrap();
    assert!(res.pairs.iter().any(|p| p[1] == "table"), "{:?}", res.pairs);
    assert!(res.pairs.iter().all(|p| p[1] == "table" || p[1] == "box"));
    // Environment only / self only.
    let env_only = QueryOptions {
        self_collision: false,
        ..opts()
    };
    let res = m.check(&FOLDED, &env_only).unwrap();
    assert!(
        res.pairs.iter().all(|p| p[1] == "box" || p[1] == "table"),
        "{:?}",
        res.pairs
    );
}

/// A two-link robot whose distances are known in closed form.
const TOY: &str = r#"<robot name="toy">
  <link name="base_link"><collision><geometry><box size="0.2 0.2 0.2"/></geometry></collision></link>
  <link name="arm"><collision><origin xyz="0.5 0 0"/><geometry><sphere radius="0.05"/></geometry></collision></link>
  <joint name="j" type="revolute"><parent link="base_link"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
</robot>"#;

fn toy() -> Robot {
    Robot::from_urdf_str(TOY, Path::new("toy.urdf"), &UrdfOptions::default()).unwrap()
}

#[test]
fn distances_match_closed_form() {
    let r = toy();
    let ball = Obstacle {
        name: "ball".into(),
        geometry: GeometrySpec::Sphere { radius: 0.1 },
        pose: Isometry3::translation(0.0, 0.8, 0.0),
    };
    let m = CollisionModel::new(&r, &[ball], &[]).unwrap();
    for k in 0..=72 {
        let th = -3.1 + 6.2 * k as f64 / 72.0;
        let c = Vector3::new(0.5 * th.cos(), 0.5 * th.sin(), 0.0);
        let d_arm = (c - Vector3::new(0.0, 0.8, 0.0)).norm() - 0.15;
        let d_base = 0.8 - 0.1 - 0.1;
        let want = d_arm.min(d_base).max(0.0);
        let res = m.check(&[th], &opts()).unwrap();
        assert!(
            (res.min_distance - want).abs() < 2e-6,
            "θ={th}: {} vs {want}",
            res.min_distance
        );
        assert_eq!(res.collision, d_arm < 0.0, "θ={th}");
    }
    // Collision exactly when the ball is reached: θ = 90° puts the arm sphere 0.3 - 0.15 away.
    let res = m.check(&[FRAC_PI_2], &opts()).unwrap();
    assert!((res.min_distance - 0.15).abs() < 2e-6);
    assert_eq!(res.closest, Some(pair("arm", "ball")));

    // Capped by the search distance.
    let far = QueryOptions {
        max_distance: 0.1,
        ..opts()
    };
    assert_eq!(m.check(&[-FRAC_PI_2], &far).unwrap().min_distance, 0.1);

    // Safety margin: 0.15 m clearance is a collision under a 0.2 m margin, not under 0.1 m.
    let res = m
        .check(
            &[FRAC_PI_2],
            &QueryOptions {
                margin: 0.2,
                ..opts()
            },
        )
        .unwrap();
    assert!(res.collision && res.pairs == vec![pair("arm", "ball")]);
    assert!(
        !m.check(
            &[FRAC_PI_2],
            &QueryOptions {
                margin: 0.1,
                ..opts()
            }
        )
        .unwrap()
        .collision
    );
}

#[test]
fn cylinder_axis_is_urdf_z() {
    // A z-axis cylinder (r 0.05, length 0.4) centred at (0, -0.5, 0.6): its bottom rim is 0.3 m
    // above the base box top and 0.35 m beside it: distance hypot(0.35, 0.3). A y-axis
    // cylinder would give 0.492.
    let r = toy();
    let cyl = Obstacle {
        name: "post".into(),
        geometry: GeometrySpec::Cylinder {
            radius: 0.05,
            length: 0.4,
        },
        pose: Isometry3::translation(0.0, -0.5, 0.6),
    };
    let m = CollisionModel::new(&r, &[cyl], &[]).unwrap();
    let res = m.check(&[FRAC_PI_2], &opts()).unwrap();
    // parry's GJK stops at a relative gap of sqrt(10 * f32::EPSILON) ~ 1.1e-3; the bound
    // stated here is 0.3% of the distance.
    let want = 0.35f64.hypot(0.3);
    assert!(
        (res.min_distance - want).abs() < 3e-3 * want,
        "{} vs {want}",
        res.min_distance
    );
    assert_eq!(res.closest, Some(pair("base_link", "post")));
}

#[test]
fn acm_sampling_adjacency_srdf_and_json() {
    let r = robot(OWN_UR5E);
    let mut m = CollisionModel::new(&r, &[], &[]).unwrap();
    assert_eq!(
        m.acm().reason("shoulder_link", "upper_arm_link"),
        Some(Reason::Adjacent)
    );
    assert_eq!(
        m.acm().reason("base_link", "shoulder_link"),
        Some(Reason::Adjacent)
    );
    assert_eq!(
        m.acm().reason("wrist_3_link", "wrist_2_link"),
        Some(Reason::Adjacent)
    );
    assert!(!m.acm().is_allowed("upper_arm_link", "wrist_1_link"));

    let s = AcmSampling {
        samples: 2000,
        seed: 7,
        always_fraction: 0.95,
    };
    let sampled = m.sample_acm(&s);
    assert_eq!(sampled, m.sample_acm(&s), "deterministic for a seed");
    // The project's wrist primitives overlap the forearm's end cylinder in every configuration.
    assert_eq!(
        sampled.reason("forearm_link", "wrist_2_link"),
        Some(Reason::Always)
    );
    // The shoulder and the upper arm's far end can meet, so that pair stays checked.
    assert!(!sampled.is_allowed("shoulder_link", "wrist_1_link"));
    assert!(sampled.iter().any(|(_, _, r)| r == Reason::Never));
    assert!(
        sampled.iter().all(|(a, b, _)| !m.acm().is_allowed(a, b)),
        "only new pairs"
    );

    // Save / load round trip.
    let path = std::env::temp_dir().join(format!("acm-{}.json", std::process::id()));
    sampled.save(&path, "ur5e").unwrap();
    let known_owned: Vec<String> = m.known_names().iter().map(|s| s.to_string()).collect();
    let known: Vec<&str> = known_owned.iter().map(String::as_str).collect();
    assert_eq!(Acm::load(&path, &known).unwrap(), sampled);
    std::fs::write(
        &path,
        r#"{"robot":"ur5e","pairs":[{"link1":"nope","link2":"base_link","reason":"never"}]}"#,
    )
    .unwrap();
    let e = Acm::load(&path, &known).unwrap_err().to_string();
    assert!(e.contains("pairs[0]") && e.contains("nope"), "{e}");

    let before = m.checked_pairs().len();
    m.allow(&sampled);
    assert_eq!(m.checked_pairs().len(), before - sampled.len());
    // With the always-colliding pair allowed, the upright arm is free and the fold still hits.
    assert!(!m.check(&UPRIGHT, &opts()).unwrap().collision);
    let res = m.check(&FOLDED, &opts()).unwrap();
    assert!(res.collision, "{:?}", res.pairs);

    // SRDF.
    let srdf = r#"<robot name="ur5e">
  <disable_collisions link1="base_link" link2="wrist_1_link" reason="Never"/>
  <disable_collisions link1="upper_arm_link" link2="wrist_3_link" reason="User"/>
</robot>"#;
    let a = Acm::from_srdf_str(srdf, "ur5e.srdf", &known).unwrap();
    assert_eq!(a.len(), 2);
    assert_eq!(a.reason("wrist_1_link", "base_link"), Some(Reason::Srdf));
    let bad = srdf.replace("wrist_3_link", "wrist_9_link");
    let e = Acm::from_srdf_str(&bad, "ur5e.srdf", &known)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("ur5e.srdf:3:") && e.contains("wrist_9_link"),
        "{e}"
    );
    let e = Acm::from_srdf_str(
        &srdf.replacen("link2=\"wrist_1_link\"", "", 1),
        "x.srdf",
        &known,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing attribute `link2`"), "{e}");
}

#[test]
fn attached_tool_collides_with_the_base_not_its_link() {
    let r = robot(SHARED_UR5E);
    // A 30 cm rod along tool0's z.
    let tool = Attachment {
        name: "rod".into(),
        link: "tool0".into(),
        geometry: GeometrySpec::Cylinder {
            radius: 0.02,
            length: 0.3,
        },
        origin: Isometry3::translation(0.0, 0.0, 0.15),
        touch_links: vec!["wrist_3_link".into()],
    };
    let m = CollisionModel::new(&r, &[], &[tool]).unwrap();
    assert_eq!(m.acm().reason("rod", "tool0"), Some(Reason::Attached));
    let res = m.check(&UPRIGHT, &opts()).unwrap();
    assert!(!res.collision, "{:?}", res.pairs);
    // Tool pointing straight down from an arm reaching low next to the base.
    let q = [0.0, -0.3, 2.3, -0.5, -FRAC_PI_2, 0.0];
    let res = m.check(&q, &opts()).unwrap();
    let tool_pairs: Vec<_> = res
        .pairs
        .iter()
        .filter(|p| p.contains(&"rod".to_string()))
        .collect();
    eprintln!("{:?} {}", res.pairs, res.min_distance);
    assert!(tool_pairs
        .iter()
        .all(|p| !p.contains(&"wrist_3_link".to_string())));
    let e = CollisionModel::new(
        &r,
        &[],
        &[Attachment {
            name: "x".into(),
            link: "nolink".into(),
            geometry: GeometrySpec::Sphere { radius: 0.1 },
            origin: Isometry3::identity(),
            touch_links: vec![],
        }],
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("nolink"), "{e}");
}

#[test]
fn convexity_decides_the_mesh_representation() {
    let cube = TriMesh::cuboid([0.0; 3], [1.0; 3]);
    assert_eq!(
        mesh_shape(cube.clone()).unwrap().mesh_repr,
        Some(MeshRepr::ConvexHull)
    );
    // Two cubes side by side with a gap: far from convex.
    let mut two = cube.clone();
    two.merge(&cube.transformed(&Isometry3::translation(3.0, 0.0, 0.0)));
    assert_eq!(
        mesh_shape(two).unwrap().mesh_repr,
        Some(MeshRepr::TriangleMesh)
    );
}

#[test]
fn broad_phase_and_branch_and_bound_match_brute_force() {
    for path in [SHARED_UR5E, OWN_UR5E] {
        let r = robot(path);
        let obstacles: Vec<Obstacle> = (0..10)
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
                        Vector3::new(0.55 * a.cos(), 0.55 * a.sin(), 0.1 + 0.06 * i as f64),
                        Vector3::new(0.3 * a, 0.2, -0.1 * a),
                    ),
                }
            })
            .collect();
        let m = CollisionModel::new(&r, &obstacles, &[]).unwrap();
        let names: Vec<&str> = m.bodies().iter().map(|b| b.name.as_str()).collect();
        let pairs: Vec<(usize, usize)> = m
            .checked_pairs()
            .iter()
            .map(|[a, b]| {
                (
                    names.iter().position(|n| n == a).unwrap(),
                    names.iter().position(|n| n == b).unwrap(),
                )
            })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut hits = 0;
        for _ in 0..300 {
            let q: Vec<f64> = (0..6).map(|_| rng.random_range(-3.1..3.1)).collect();
            let poses = r.link_poses(&q).unwrap();
            let res = m.check_poses(&poses, &opts());
            assert_eq!(res.collision, m.in_collision_poses(&poses, &opts()));
            let world = m.part_poses(&poses);
            let mut brute = f64::INFINITY;
            let mut brute_pairs = Vec::new();
            for &(a, b) in &pairs {
                let mut d_pair = f64::INFINITY;
                for (i, pa) in m.bodies()[a].parts.iter().enumerate() {
                    for (j, pb) in m.bodies()[b].parts.iter().enumerate() {
                        let pose = |t: &Isometry3<f64>| {
                            let q = t.rotation.coords;
                            let v = t.translation.vector;
                            parry3d::math::Pose::from_parts(
                                parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32),
                                parry3d::math::Rotation::from_xyzw(
                                    q[0] as f32,
                                    q[1] as f32,
                                    q[2] as f32,
                                    q[3] as f32,
                                ),
                            )
                        };
                        let d = parry3d::query::distance(
                            &pose(&world[a][i]),
                            &*pa.shape,
                            &pose(&world[b][j]),
                            &*pb.shape,
                        )
                        .unwrap()
                        .distance as f64;
                        d_pair = d_pair.min(d);
                    }
                }
                if d_pair <= 0.0 {
                    brute_pairs.push([names[a].to_string(), names[b].to_string()]);
                }
                brute = brute.min(d_pair);
            }
            let want = brute.min(1.0);
            assert!(
                (res.min_distance - want).abs() < 1e-6,
                "{q:?}: {} vs brute {want}",
                res.min_distance
            );
            // Touching within f32 rounding may go either way; otherwise the pair sets agree.
            if !brute_pairs.is_empty() {
                hits += 1;
            }
            for p in &res.pairs {
                assert!(
                    brute_pairs.contains(p) || want < 1e-5,
                    "{q:?}: {p:?} not in brute force"
                );
            }
        }
        assert!(
            hits > 20,
            "{path}: random configurations should collide sometimes ({hits})"
        );
    }
}

/// The base bolted onto its table touches it in every configuration: sampling allows that pair
/// (as "always"), while a moving link reaching into the table is still a collision.
#[test]
fn base_on_its_table_is_always_in_contact_and_allowed_by_sampling() {
    let r = robot(OWN_UR5E);
    let table = Obstacle {
        name: "table".into(),
        geometry: GeometrySpec::Box {
            size: [1.2, 1.2, 0.05],
        },
        // Top face at z = 0, where the base stands.
        pose: Isometry3::translation(0.0, 0.0, -0.025),
    };
    let mut m = CollisionModel::new(&r, &[table], &[]).unwrap();
    let before = m.check(&UPRIGHT, &opts()).unwrap();
    assert!(
        before.pairs.contains(&pair("base_link", "table")),
        "{:?}",
        before.pairs
    );
    let sampled = m.sample_acm(&AcmSampling {
        samples: 200,
        seed: 3,
        always_fraction: 0.95,
    });
    assert_eq!(sampled.reason("base_link", "table"), Some(Reason::Always));
    assert!(!sampled.is_allowed("forearm_link", "table"));
    m.allow(&sampled);
    let upright = m.check(&UPRIGHT, &opts()).unwrap();
    assert!(!upright.collision, "{:?}", upright.pairs);
    // Shoulder lifted down by 90° past horizontal: the arm reaches into the table top.
    let down = m.check(&[0.0, 0.6, 0.0, 0.0, 0.0, 0.0], &opts()).unwrap();
    assert!(down.collision, "arm into the table must still collide");
    assert!(
        down.pairs.iter().all(|p| p[0] != "base_link"),
        "{:?}",
        down.pairs
    );
}
