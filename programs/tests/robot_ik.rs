//! Inverse kinematics: analytic UR (all 8 reference solutions, 10,000 random round trips, frames
//! around the six joints, named families, noisy targets) and numeric DLS on the Panda.

use nalgebra::{Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use programs::robot::{
    Chain, NumericIk, NumericIkOptions, Robot, Turns, UrIk, UrParams, UrdfOptions,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};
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

fn iso(m: &Matrix4<f64>) -> Isometry3<f64> {
    let r = Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn pose_err(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

fn same_mod_2pi(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| {
        let d = (x - y).rem_euclid(TAU);
        d.min(TAU - d) < tol
    })
}

#[test]
fn all_eight_reference_solutions_are_found() {
    let text = std::fs::read_to_string(shared("reference/ur5e_fk_ik_vectors.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let robots = [own_ur5e(), load("robots/ur_description/ur5e.urdf")];
    let cases = v["ik_vectors"].as_array().unwrap();
    assert_eq!(cases.len(), 4);
    for robot in &robots {
        let chain = robot.chain("base", "tool0").unwrap();
        let ik = UrIk::from_chain(&chain, None).unwrap();
        let named = UrIk::from_params(UrParams::family("ur5e").unwrap());
        for case in cases {
            let m = Matrix4::from_fn(|r, c| case["T_base_tool0"][r][c].as_f64().unwrap());
            let target = iso(&m);
            let want: Vec<Vec<f64>> = case["solutions_wrapped_to_[-pi,pi)"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| {
                    s.as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap())
                        .collect()
                })
                .collect();
            assert_eq!(want.len(), 8);
            for solver in [&ik, &named] {
                let got = solver.solve(&target);
                assert_eq!(got.len(), 8);
                for w in &want {
                    // The vector file gives 9 decimals and a pose rounded to 12.
                    assert!(
                        got.iter().any(|g| same_mod_2pi(g, w, 2e-8)),
                        "missing {w:?} in {got:?}"
                    );
                }
            }
        }
    }
}

fn random_q(rng: &mut impl Rng, chain: &Chain) -> [f64; 6] {
    std::array::from_fn(|i| {
        let (lo, hi) = chain.limits[i];
        rng.random_range(lo..hi)
    })
}

/// `q_tol`: how close the source configuration must be to one returned solution.
fn round_trip(chain: &Chain, ik: &UrIk, n: usize, seed: u64, tol: f64, q_tol: f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = [[0.0; 6]; 8];
    let mut total = 0;
    for _ in 0..n {
        let q = random_q(&mut rng, chain);
        let target = chain.fk(&q);
        let k = ik.solve_into(&target, &mut out);
        assert!(k >= 1, "no solution for {q:?}");
        total += k;
        let mut found_original = false;
        for s in &out[..k] {
            let (dp, dr) = pose_err(&chain.fk(s), &target);
            assert!(
                dp < tol && dr < tol,
                "q = {q:?}, solution {s:?}: {dp:e} m, {dr:e} rad"
            );
            found_original |= same_mod_2pi(s, &q, q_tol);
        }
        assert!(found_original, "{q:?} not among its own solutions");
    }
    assert!(
        total as f64 / n as f64 > 7.0,
        "mean solutions per pose {}",
        total as f64 / n as f64
    );
}

#[test]
fn ten_thousand_random_round_trips_own_ur5e() {
    let r = own_ur5e();
    let chain = r.chain("base_link", "tool0").unwrap();
    let ik = UrIk::from_chain(&chain, None).unwrap();
    round_trip(&chain, &ik, 10_000, 11, 1e-9, 1e-7);
}

#[test]
fn random_round_trips_on_other_frames_and_descriptions() {
    // The ROS description's own rounding (rpy 1.570796327, 2e-11 m offsets) is ~4e-10 m; near
    // singular configurations that moves the recovered source configuration by up to ~1e-6 rad.
    let shared_ur5e = load("robots/ur_description/ur5e.urdf");
    for (base, tip) in [
        ("base", "tool0"),
        ("base_link", "flange"),
        ("world", "wrist_3_link"),
        ("base", "ft_frame"),
    ] {
        let chain = shared_ur5e.chain(base, tip).unwrap();
        let ik = UrIk::from_chain(&chain, None).unwrap();
        round_trip(&chain, &ik, 2_000, 5, 1e-9, 1e-5);
    }
    let ur10e = load("robots/ur_description/ur10e.urdf");
    let chain = ur10e.chain("base_link", "tool0").unwrap();
    let ik = UrIk::from_chain(&chain, Some("ur10e")).unwrap();
    round_trip(&chain, &ik, 2_000, 6, 1e-9, 1e-5);
}

#[test]
fn named_family_must_match_the_chain() {
    let r = own_ur5e();
    let chain = r.chain("base_link", "tool0").unwrap();
    assert!(UrIk::from_chain(&chain, Some("ur5e")).is_ok());
    let e = UrIk::from_chain(&chain, Some("ur10e"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("differs from ur10e"), "{e}");
    let e = UrIk::from_chain(&chain, Some("ur99"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown UR kinematics family 'ur99'"), "{e}");
    // The named model in DH frames equals the URDF's base -> tool0.
    let named = UrIk::from_params(UrParams::family("ur5e").unwrap());
    let c2 = r.chain("base", "tool0").unwrap();
    let q = [0.3, -1.1, 1.7, -0.2, 0.9, -2.5];
    let (dp, dr) = pose_err(&named.fk(&q), &c2.fk(&q));
    assert!(dp < 1e-12 && dr < 1e-12);
}

#[test]
fn non_ur_chains_are_rejected() {
    let panda = load("robots/franka_panda/panda_arm.urdf");
    let c = panda.chain("panda_link0", "panda_link8").unwrap();
    let e = UrIk::from_chain(&c, None).unwrap_err().to_string();
    assert!(e.contains("not a UR-type chain"), "{e}");
    let r = own_ur5e();
    let c = r.chain("shoulder_link", "tool0").unwrap();
    assert!(UrIk::from_chain(&c, None).is_err());
}

#[test]
fn wrist_singularity_and_limits() {
    let r = own_ur5e();
    let chain = r.chain("base", "tool0").unwrap();
    let ik = UrIk::from_chain(&chain, None).unwrap();
    // q5 = 0: only q4 + q6 is determined.
    let q = [0.4, -1.2, 1.3, -0.5, 0.0, 0.7];
    let target = chain.fk(&q);
    let sols = ik.solve(&target);
    assert!(!sols.is_empty());
    for s in &sols {
        let (dp, dr) = pose_err(&chain.fk(s), &target);
        assert!(dp < 1e-9 && dr < 1e-9, "{s:?}: {dp:e} {dr:e}");
    }
    // q6 is free (joints 2, 3, 4, 6 parallel): the solver sets q6 = 0, or the value asked for,
    // and q2..q4 follow; with q6 = 0.7 the source configuration comes back.
    assert!(sols
        .iter()
        .all(|s| s[5].abs() < 1e-12 || !same_mod_2pi(&s[4..5], &[0.0], 1e-6)));
    let mut out = [[0.0; 6]; 8];
    let n = ik.solve_into_q6(&target, 0.7, &mut out);
    assert!(
        out[..n].iter().any(|s| same_mod_2pi(s, &q, 1e-7)),
        "{:?}",
        &out[..n]
    );
    for s in &out[..n] {
        let (dp, dr) = pose_err(&chain.fk(s), &target);
        assert!(dp < 1e-9 && dr < 1e-9);
    }
    // ±2π variants: every combination inside ±2π (elbow ±π) for a generic pose.
    let q = [0.5, -1.2, 1.4, -1.8, -1.57, 0.3];
    let target = chain.fk(&q);
    let all = ik.solve_within_limits(&target, Turns::All).unwrap();
    let near = ik.solve_within_limits(&target, Turns::Nearest).unwrap();
    assert_eq!(near.len(), 8);
    // 8 solutions × 2^5 turns (elbow has no 2π copy inside ±π).
    assert_eq!(all.len(), 8 * 32);
    for s in &all {
        assert!(chain.within_limits(s, 0.0));
        let (dp, dr) = pose_err(&chain.fk(s), &target);
        assert!(dp < 1e-9 && dr < 1e-9);
    }
    // Unreachable: 2 m away.
    let far = Isometry3::translation(2.0, 0.0, 0.3);
    assert!(ik.solve(&far).is_empty());
    let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
    assert!(ik.solve_within_limits(&nan, Turns::Nearest).is_err());
}

#[test]
fn noisy_targets_are_solved_exactly_and_stay_near_the_source() {
    // A pose measured with noise (0.1 mm, 1 mrad) is still reachable: IK reproduces the noisy
    // pose exactly, and the solution nearest the source configuration moves by at most
    // 0.05 rad away from singularities.
    let r = own_ur5e();
    let chain = r.chain("base_link", "tool0").unwrap();
    let ik = UrIk::from_chain(&chain, None).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut checked = 0;
    while checked < 500 {
        let q = random_q(&mut rng, &chain);
        // Away from the wrist, elbow and shoulder singularities (wrist centre near the
        // cylinder of radius d4 around the base axis).
        let t = chain.fk(&q);
        let wc = t.translation.vector - t.rotation * Vector3::z() * 0.0996;
        if q[4].sin().abs() < 0.2 || q[2].sin().abs() < 0.2 || wc.xy().norm() < 0.1333 + 0.02 {
            continue;
        }
        let noise = Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-1e-4..1e-4),
                rng.random_range(-1e-4..1e-4),
                rng.random_range(-1e-4..1e-4),
            ),
            UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.random_range(-1e-3..1e-3),
                rng.random_range(-1e-3..1e-3),
                rng.random_range(-1e-3..1e-3),
            )),
        );
        let target = chain.fk(&q) * noise;
        let sols = ik.solve(&target);
        let mut best = f64::INFINITY;
        for s in &sols {
            let (dp, dr) = pose_err(&chain.fk(s), &target);
            assert!(dp < 1e-9 && dr < 1e-9);
            let d = s
                .iter()
                .zip(&q)
                .map(|(a, b)| {
                    let d = (a - b).rem_euclid(TAU);
                    d.min(TAU - d)
                })
                .fold(0.0, f64::max);
            best = best.min(d);
        }
        assert!(best < 0.05, "nearest solution {best} rad from the source");
        checked += 1;
    }
    let _ = PI;
}

#[test]
fn numeric_ik_on_the_panda_converges_for_99_percent() {
    let panda = load("robots/franka_panda/panda.urdf");
    let chain = panda.chain("panda_link0", "panda_hand_tcp").unwrap();
    assert_eq!(chain.dof(), 7);
    let ik = NumericIk::new(&chain, NumericIkOptions::default());
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let n = 500;
    let mut ok = 0;
    for _ in 0..n {
        let q = ik.random_q(&mut rng);
        let target = chain.fk(&q);
        if let Some(sol) = ik.solve(&target, None).unwrap() {
            let (dp, dr) = pose_err(&chain.fk(&sol.q), &target);
            assert!(dp < 1e-9 && dr < 1e-9, "{dp:e} {dr:e}");
            assert!(chain.within_limits(&sol.q, 1e-12));
            ok += 1;
        }
    }
    println!("numeric IK Panda: {ok}/{n} converged");
    assert!(ok * 100 >= n * 99, "{ok}/{n} converged");
}

#[test]
fn numeric_ik_agrees_with_analytic_on_the_ur5e() {
    let r = own_ur5e();
    let chain = r.chain("base_link", "tool0").unwrap();
    let ana = UrIk::from_chain(&chain, None).unwrap();
    let num = NumericIk::new(&chain, NumericIkOptions::default());
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..50 {
        let q = random_q(&mut rng, &chain);
        let target = chain.fk(&q);
        let sol = num.solve(&target, None).unwrap().expect("converges");
        // Every numeric solution is one of the analytic ones (mod 2π).
        let sols = ana.solve(&target);
        assert!(
            sols.iter().any(|s| same_mod_2pi(s, &sol.q, 1e-6)),
            "{:?} not in {sols:?}",
            sol.q
        );
    }
    // Unreachable target: no convergence, no panic.
    let far = Isometry3::translation(3.0, 0.0, 0.0);
    let fast = NumericIk::new(
        &chain,
        NumericIkOptions {
            restarts: 3,
            ..Default::default()
        },
    );
    assert!(fast.solve(&far, None).unwrap().is_none());
}
