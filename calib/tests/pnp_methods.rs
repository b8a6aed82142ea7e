//! EPnP and SQPnP: exact on noise-free data (planar board and a non-planar point set), bounded
//! on noisy data, and inside RANSAC with outliers.

use calib::epnp::epnp;
use calib::pnp::{
    solve_pnp_ransac_opts, solve_pnp_ransac_with, solve_pnp_with, PnpMethod, PnpRansac,
};
use calib::se3::pose_error;
use calib::sqpnp::sqpnp;
use calib::synth::{default_intrinsics, rng, scene, Board};
use calib::Setup;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

/// A non-planar object: 30 points in a 0.3 m box.
fn cloud(seed: u64) -> Vec<Vector3<f64>> {
    let mut r = rng(seed);
    (0..30)
        .map(|_| {
            Vector3::new(
                r.random_range(-0.15..0.15),
                r.random_range(-0.15..0.15),
                r.random_range(-0.15..0.15),
            )
        })
        .collect()
}

fn project(
    k: &Intrinsics,
    t: &Isometry3<f64>,
    obj: &[Vector3<f64>],
    sigma: f64,
    seed: u64,
) -> Vec<[f64; 2]> {
    let mut r = rng(seed);
    let n = Normal::new(0.0, sigma.max(1e-300)).unwrap();
    obj.iter()
        .map(|p| {
            let q = t * Point3::from(*p);
            let uv = k.project([q.x, q.y, q.z]).unwrap();
            if sigma > 0.0 {
                [uv[0] + n.sample(&mut r), uv[1] + n.sample(&mut r)]
            } else {
                uv
            }
        })
        .collect()
}

fn normalised(k: &Intrinsics, px: &[[f64; 2]]) -> Vec<[f64; 2]> {
    px.iter()
        .map(|p| {
            let (x, y) = k.undistort_pixel(p[0], p[1]);
            [x, y]
        })
        .collect()
}

fn nonplanar_poses() -> Vec<Isometry3<f64>> {
    (0..8)
        .map(|i| {
            let a = i as f64;
            Isometry3::from_parts(
                Translation3::new(0.05 * a.sin(), -0.04 * a.cos(), 0.7 + 0.05 * a),
                UnitQuaternion::from_euler_angles(0.4 * a.cos(), 0.3 * (2.0 * a).sin(), 0.8 * a),
            )
        })
        .collect()
}

/// Both minimal solvers alone (no LM) are exact on noise-free data.
#[test]
fn minimal_solvers_are_exact_noise_free() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 10, 0.6, 3);
    let obj = BOARD.corners();
    let clean = s.corners(&BOARD, &k, 0.0, 0);
    for (i, px) in clean.iter().enumerate() {
        let norm = normalised(&k, px);
        for (name, est) in [("epnp", epnp(&obj, &norm)), ("sqpnp", sqpnp(&obj, &norm))] {
            let (t, a) = pose_error(&est.unwrap(), &s.t_camera_target[i]);
            assert!(
                t < 1e-9 && a < 1e-9,
                "planar view {i} {name}: {t:e} m {a:e} rad"
            );
        }
    }
    let obj = cloud(5);
    for (i, pose) in nonplanar_poses().iter().enumerate() {
        let norm = normalised(&k, &project(&k, pose, &obj, 0.0, 0));
        for (name, est) in [("epnp", epnp(&obj, &norm)), ("sqpnp", sqpnp(&obj, &norm))] {
            let (t, a) = pose_error(&est.unwrap(), pose);
            assert!(
                t < 1e-9 && a < 1e-9,
                "non-planar pose {i} {name}: {t:e} m {a:e} rad"
            );
        }
    }
}

/// With LM refinement: exact noise-free, and within bounds at σ = 0.5 px.
#[test]
fn epnp_and_sqpnp_with_lm_exact_and_noisy() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 10, 0.6, 4);
    let obj = BOARD.corners();
    let clean = s.corners(&BOARD, &k, 0.0, 0);
    let noisy = s.corners(&BOARD, &k, 0.5, 9);
    for method in [PnpMethod::Epnp, PnpMethod::Sqpnp] {
        for i in 0..10 {
            let r = solve_pnp_with(&k, &obj, &clean[i], method).unwrap();
            let (t, a) = pose_error(&r.t_camera_target, &s.t_camera_target[i]);
            assert!(t < 1e-9 && a < 1e-9, "{method:?} view {i}: {t:e} {a:e}");
            // σ = 0.5 px, 54 corners at about 0.5 m: typically ~0.3 mm; bound 3 mm and 0.5°.
            let r = solve_pnp_with(&k, &obj, &noisy[i], method).unwrap();
            let (t, a) = pose_error(&r.t_camera_target, &s.t_camera_target[i]);
            assert!(
                t < 3e-3 && a < 0.5f64.to_radians(),
                "{method:?} noisy view {i}: {t} {a}"
            );
            assert!(r.rms_px < 1.0, "{}", r.rms_px);
        }
        let obj3 = cloud(6);
        for (i, pose) in nonplanar_poses().iter().enumerate() {
            let px = project(&k, pose, &obj3, 0.0, 0);
            let r = solve_pnp_with(&k, &obj3, &px, method).unwrap();
            let (t, a) = pose_error(&r.t_camera_target, pose);
            assert!(
                t < 1e-9 && a < 1e-9,
                "{method:?} non-planar {i}: {t:e} {a:e}"
            );
            let px = project(&k, pose, &obj3, 0.5, 10 + i as u64);
            let r = solve_pnp_with(&k, &obj3, &px, method).unwrap();
            let (t, a) = pose_error(&r.t_camera_target, pose);
            assert!(
                t < 5e-3 && a < 0.5f64.to_radians(),
                "{method:?} noisy non-planar {i}: {t} {a}"
            );
        }
    }
}

/// Noisy minimal solvers without LM stay close (they are the RANSAC hypotheses).
#[test]
fn minimal_solvers_noisy_bound() {
    let k = default_intrinsics();
    let obj = cloud(8);
    for (i, pose) in nonplanar_poses().iter().enumerate() {
        let norm = normalised(&k, &project(&k, pose, &obj, 0.3, 20 + i as u64));
        for (name, est) in [("epnp", epnp(&obj, &norm)), ("sqpnp", sqpnp(&obj, &norm))] {
            let (t, a) = pose_error(&est.unwrap(), pose);
            assert!(
                t < 1e-2 && a < 1f64.to_radians(),
                "{name} pose {i}: {t} m {a} rad"
            );
        }
    }
}

/// 20 % gross outliers: RANSAC with either method finds the inliers and the exact pose of the
/// rest.
#[test]
fn ransac_with_epnp_and_sqpnp_rejects_outliers() {
    let k = default_intrinsics();
    for (planar, obj) in [(true, BOARD.corners()), (false, cloud(11))] {
        let pose = Isometry3::from_parts(
            Translation3::new(-0.05, 0.02, 0.6),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5),
        );
        let mut px = project(&k, &pose, &obj, 0.0, 0);
        let mut r = rng(3);
        let bad: Vec<usize> = (0..obj.len()).filter(|i| i % 5 == 2).collect();
        for &i in &bad {
            px[i][0] += r.random_range(20.0..80.0);
            px[i][1] -= r.random_range(20.0..80.0);
        }
        for method in [PnpMethod::Epnp, PnpMethod::Sqpnp] {
            let res = solve_pnp_ransac_with(&k, &obj, &px, 2.0, 200, 7, method).unwrap();
            assert!(
                bad.iter().all(|i| !res.inliers.contains(i)),
                "{method:?} planar={planar}"
            );
            assert_eq!(
                res.inliers.len(),
                obj.len() - bad.len(),
                "{method:?} planar={planar}"
            );
            let (t, a) = pose_error(&res.t_camera_target, &pose);
            assert!(
                t < 1e-8 && a < 1e-8,
                "{method:?} planar={planar}: {t:e} {a:e}"
            );
        }
    }
}

/// The estimator's use: many noisy correspondences (0.5 px), 40 % of them gross outliers,
/// six-point samples and adaptive stopping. Every outlier is rejected and the pose is within
/// the noise's bound, for several seeds of the sampling.
#[test]
fn ransac_with_larger_samples_and_adaptive_stopping() {
    let k = default_intrinsics();
    let obj: Vec<Vector3<f64>> = (0..3).flat_map(cloud).collect();
    let pose = Isometry3::from_parts(
        Translation3::new(0.04, -0.03, 0.9),
        UnitQuaternion::from_euler_angles(-0.4, 0.25, 2.0),
    );
    let mut px = project(&k, &pose, &obj, 0.5, 11);
    let mut r = rng(12);
    let bad: Vec<usize> = (0..obj.len()).filter(|i| i % 5 < 2).collect();
    for &i in &bad {
        px[i][0] += r.random_range(15.0..120.0) * if i % 2 == 0 { 1.0 } else { -1.0 };
        px[i][1] += r.random_range(15.0..120.0);
    }
    for seed in 1..6 {
        let opts = PnpRansac {
            threshold_px: 3.0,
            max_iterations: 200,
            confidence: 0.999,
            sample_size: Some(6),
            seed,
        };
        let res = solve_pnp_ransac_opts(&k, &obj, &px, &opts, PnpMethod::Sqpnp).unwrap();
        assert!(bad.iter().all(|i| !res.inliers.contains(i)), "seed {seed}");
        assert!(
            res.inliers.len() >= obj.len() - bad.len() - 2,
            "seed {seed}: {} inliers of {}",
            res.inliers.len(),
            obj.len() - bad.len()
        );
        let (t, a) = pose_error(&res.t_camera_target, &pose);
        assert!(
            t < 3e-3 && a < 0.2f64.to_radians(),
            "seed {seed}: {t} m {a} rad"
        );
    }
}

#[test]
fn bad_ransac_settings_are_refused() {
    let k = default_intrinsics();
    let obj = cloud(4);
    let pose = nonplanar_poses()[0];
    let px = project(&k, &pose, &obj, 0.0, 0);
    let run = |opts: PnpRansac| {
        solve_pnp_ransac_opts(&k, &obj, &px, &opts, PnpMethod::Sqpnp)
            .unwrap_err()
            .to_string()
    };
    let e = run(PnpRansac {
        sample_size: Some(3),
        ..PnpRansac::default()
    });
    assert!(e.contains("sample of 3") && e.contains("at least 4"), "{e}");
    let e = run(PnpRansac {
        sample_size: Some(31),
        ..PnpRansac::default()
    });
    assert!(e.contains("there are 30"), "{e}");
    for c in [0.0, 1.5, f64::NAN] {
        let e = run(PnpRansac {
            confidence: c,
            ..PnpRansac::default()
        });
        assert!(e.contains("confidence"), "{e}");
    }
}

#[test]
fn too_few_points_and_bad_threshold_are_refused() {
    let k = default_intrinsics();
    let obj = BOARD.corners();
    let px = vec![[100.0, 100.0]; 3];
    let e = solve_pnp_with(&k, &obj[..3], &px, PnpMethod::Sqpnp).unwrap_err();
    assert!(e.to_string().contains("at least 4"), "{e}");
    let px = vec![[100.0, 100.0]; obj.len()];
    let e = solve_pnp_ransac_with(&k, &obj, &px, f64::NAN, 10, 1, PnpMethod::Epnp).unwrap_err();
    assert!(e.to_string().contains("threshold"), "{e}");
    assert_eq!(PnpMethod::parse("SQPnP"), Some(PnpMethod::Sqpnp));
    assert_eq!(PnpMethod::parse("p3p"), None);
}
