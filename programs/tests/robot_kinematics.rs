//! Forward kinematics and the Jacobian: the reference vectors on the project's UR5e and on the
//! shared ROS UR5e description, whole-tree FK against chain FK, Jacobian against finite
//! differences.

use nalgebra::{Isometry3, Matrix4};
use programs::robot::{Robot, UrdfOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

fn shared(rel: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared")).join(rel)
}

fn own_ur5e() -> Robot {
    let p = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/ur5e/ur5e.urdf"
    ));
    Robot::from_urdf_file(p, &UrdfOptions::default()).unwrap()
}

fn load(rel: &str) -> Robot {
    Robot::from_urdf_file(&shared(rel), &UrdfOptions::default()).unwrap()
}

fn vectors() -> serde_json::Value {
    let text = std::fs::read_to_string(shared("reference/ur5e_fk_ik_vectors.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn matrix(v: &serde_json::Value) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| v[r][c].as_f64().unwrap())
}

fn qvec(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn max_abs(a: &Matrix4<f64>, b: &Matrix4<f64>) -> f64 {
    (a - b).abs().max()
}

#[test]
fn fk_matches_the_reference_vectors_on_both_ur5e_descriptions() {
    let v = vectors();
    for (name, robot) in [
        ("own", own_ur5e()),
        ("shared", load("robots/ur_description/ur5e.urdf")),
    ] {
        let chain = robot.chain("base", "tool0").unwrap();
        let bl = robot.chain("base_link", "tool0").unwrap();
        let cases = v["fk_vectors"].as_array().unwrap();
        assert_eq!(cases.len(), 10);
        for case in cases {
            let q = qvec(&case["q"]);
            let want = matrix(&case["T_base_tool0"]);
            let got = chain.fk(&q).to_homogeneous();
            let err = max_abs(&got, &want);
            assert!(
                err < 1e-9,
                "{name}: q = {q:?}: error {err:e}\n{got}\n{want}"
            );
            // Whole-tree FK agrees: T_base_tool0 = T_root_base⁻¹ · T_root_tool0.
            let poses = robot.link_poses(&q).unwrap();
            let t = poses[robot.link_id("base").unwrap()].inverse()
                * poses[robot.link_id("tool0").unwrap()];
            assert!(
                max_abs(&t.to_homogeneous(), &want) < 1e-9,
                "{name}: tree FK"
            );
            // base_link is base rotated by π about z: negate x and y.
            let tb = bl.fk(&q).to_homogeneous();
            let flip = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, -1.0, 1.0, 1.0));
            assert!(max_abs(&tb, &(flip * want)) < 1e-9, "{name}: base_link");
        }
    }
}

#[test]
fn ur10e_zero_pose_matches_the_reference() {
    let r = load("robots/ur_description/ur10e.urdf");
    let t = r.chain("base", "tool0").unwrap().fk(&[0.0; 6]);
    let p = t.translation.vector;
    assert!(
        (p - nalgebra::Vector3::new(-1.18425, -0.2907, 0.06085)).norm() < 1e-9,
        "{p}"
    );
}

#[test]
fn link_poses_into_equals_link_poses_and_chains() {
    let r = load("robots/franka_panda/panda.urdf");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut buf = vec![Isometry3::identity(); r.links.len()];
    let tcp = r.chain("panda_link0", "panda_hand_tcp").unwrap();
    assert_eq!(tcp.dof(), 7);
    for _ in 0..100 {
        let q: Vec<f64> = (0..r.dof()).map(|_| rng.random_range(-2.0..2.0)).collect();
        r.link_poses_into(&q, &mut buf).unwrap();
        assert_eq!(buf, r.link_poses(&q).unwrap());
        let t = tcp.fk(&q[..7]);
        let l = r.link_id("panda_hand_tcp").unwrap();
        let root = r.link_id("panda_link0").unwrap();
        let want = buf[root].inverse() * buf[l];
        assert!((t.to_homogeneous() - want.to_homogeneous()).abs().max() < 1e-12);
        // Reverse chain is the inverse.
        let back = r.chain("panda_hand_tcp", "panda_link0").unwrap();
        let qb: Vec<f64> = back
            .joint_names
            .iter()
            .map(|n| q[r.active_joint_names().iter().position(|m| m == n).unwrap()])
            .collect();
        assert!(
            (back.fk(&qb).to_homogeneous() - want.inverse().to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
    }
}

#[test]
fn bad_joint_vectors_are_errors() {
    let r = own_ur5e();
    let e = r.link_poses(&[0.0; 5]).unwrap_err().to_string();
    assert!(
        e.contains("expected 6 joint values") && e.contains("got 5"),
        "{e}"
    );
    let e = r
        .link_poses(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("joint value 2 (elbow_joint) is not finite"),
        "{e}"
    );
    let c = r.chain("base_link", "tool0").unwrap();
    assert!(c.try_fk(&[0.0; 7]).is_err());
    assert!(r.chain("base_link", "nope").is_err());
}

fn check_jacobian(robot: &Robot, base: &str, tip: &str, seed: u64) {
    let chain = robot.chain(base, tip).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let h = 1e-6;
    for _ in 0..50 {
        let q: Vec<f64> = (0..chain.dof())
            .map(|_| rng.random_range(-2.5..2.5))
            .collect();
        let j = chain.jacobian(&q);
        let t0 = chain.fk(&q);
        for k in 0..chain.dof() {
            let mut qp = q.clone();
            let mut qm = q.clone();
            qp[k] += h;
            qm[k] -= h;
            let tp = chain.fk(&qp);
            let tm = chain.fk(&qm);
            let dv = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let dw = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for r in 0..3 {
                assert!(
                    (j[(r, k)] - dv[r]).abs() < 1e-7,
                    "{tip} linear col {k}: {} vs {}",
                    j[(r, k)],
                    dv[r]
                );
                assert!(
                    (j[(r + 3, k)] - dw[r]).abs() < 1e-7,
                    "{tip} angular col {k}"
                );
            }
        }
        let _ = t0;
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    check_jacobian(&own_ur5e(), "base_link", "tool0", 1);
    check_jacobian(
        &load("robots/ur_description/ur5e.urdf"),
        "base",
        "flange",
        2,
    );
    check_jacobian(
        &load("robots/franka_panda/panda.urdf"),
        "panda_link0",
        "panda_hand_tcp",
        3,
    );
    // Mimic fingers: a joint driving two motions.
    check_jacobian(
        &load("robots/franka_panda/panda.urdf"),
        "panda_leftfinger",
        "panda_rightfinger",
        4,
    );
}
