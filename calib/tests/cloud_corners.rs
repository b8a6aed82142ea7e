//! Corner 3-D points from an ordered structured-light cloud, and the 3-D–3-D hand-eye.

use calib::cloud_corners::{
    corner_points_from_cloud, solve_point_views, CloudCornerOptions, PointView,
};
use calib::handeye::{HandEyeOptions, Method};
use calib::se3::pose_error;
use calib::synth::{default_intrinsics, rng, scene, Board, Scene};
use calib::Setup;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3, Vector3};
use rand_distr::{Distribution, Normal};

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

/// Ordered cloud of the board plane seen from `T_camera_target`, with the structured-light
/// depth noise σ(z) = 0.1 mm + 0.2 mm/m² · z² along each ray (the simulated sensor's model),
/// stored in f32 like every sensor frame.
fn board_cloud(
    k: &Intrinsics,
    t_camera_target: &Isometry3<f64>,
    noisy: bool,
    seed: u64,
) -> Vec<[f32; 3]> {
    let (w, h) = (k.width.unwrap() as usize, k.height.unwrap() as usize);
    let n = t_camera_target.rotation * Vector3::z();
    let d = n.dot(&t_camera_target.translation.vector);
    let mut r = rng(seed);
    let g = Normal::new(0.0, 1.0).unwrap();
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let (x, y) = k.undistort_pixel(u as f64, v as f64);
            let ray = Vector3::new(x, y, 1.0);
            let t = d / n.dot(&ray);
            let mut p = ray * t;
            if noisy {
                let sigma = 1e-4 + 2e-4 * p.z * p.z;
                p *= (p.z + sigma * g.sample(&mut r)) / p.z;
            }
            out.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    out
}

fn point_views(s: &Scene, k: &Intrinsics, corner_sigma: f64, noisy: bool) -> Vec<PointView> {
    let corners = s.corners(&BOARD, k, corner_sigma, 77);
    let (w, h) = (k.width.unwrap() as usize, k.height.unwrap() as usize);
    corners
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let cloud = board_cloud(k, &s.t_camera_target[i], noisy, 100 + i as u64);
            let points =
                corner_points_from_cloud(k, w, h, &cloud, c, &CloudCornerOptions::default())
                    .unwrap();
            PointView {
                t_base_flange: s.t_base_flange[i],
                points,
            }
        })
        .collect()
}

#[test]
fn corner_points_noise_free_match_the_board_to_f32_precision() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 3, 0.5, 21);
    let views = point_views(&s, &k, 0.0, false);
    for (i, v) in views.iter().enumerate() {
        for (j, p) in v.points.iter().enumerate() {
            let truth = s.t_camera_target[i] * Point3::from(BOARD.corner(j));
            let e = (p.expect("every corner has a point") - truth.coords).norm();
            // The cloud is f32 (~3e-8 m resolution at 0.5 m); the plane fit averages that.
            assert!(e < 1e-6, "view {i} corner {j}: {e:e} m");
        }
    }
}

#[test]
fn point_handeye_noise_free_and_with_structured_light_noise() {
    let k = default_intrinsics();
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        let s = scene(setup, &BOARD, 15, 0.5, 22);
        let clean = point_views(&s, &k, 0.0, false);
        let r = solve_point_views(
            setup,
            &clean,
            &BOARD,
            Method::Park,
            &HandEyeOptions::default(),
        )
        .unwrap();
        let (t, a) = pose_error(&r.camera, &s.camera);
        assert!(
            t < 2e-6 && a < 2e-6,
            "{setup:?} noise-free (f32 cloud): {t:e} m {a:e} rad"
        );
        // Structured-light depth noise and 0.05 px corner noise: the bar is 0.2 mm and
        // 0.02° on T_flange_camera.
        let noisy = point_views(&s, &k, 0.05, true);
        let r = solve_point_views(
            setup,
            &noisy,
            &BOARD,
            Method::Park,
            &HandEyeOptions::default(),
        )
        .unwrap();
        let (t, a) = pose_error(&r.camera, &s.camera);
        eprintln!(
            "{setup:?} 3-D hand-eye: {:.4} mm {:.5} deg, rms {:?}",
            t * 1e3,
            a.to_degrees(),
            &r.rms_m[..3]
        );
        assert!(
            t < 0.2e-3 && a.to_degrees() < 0.02,
            "{setup:?}: {} mm {} deg",
            t * 1e3,
            a.to_degrees()
        );
    }
}

#[test]
fn missing_points_and_bad_input_are_reported() {
    let k = Intrinsics {
        width: Some(64),
        height: Some(48),
        ..Intrinsics::pinhole(60.0, 60.0, 31.5, 23.5)
    };
    let cloud = vec![[f32::NAN; 3]; 64 * 48];
    let got = corner_points_from_cloud(
        &k,
        64,
        48,
        &cloud,
        &[[30.0, 20.0]],
        &CloudCornerOptions::default(),
    )
    .unwrap();
    assert_eq!(got, vec![None]);
    let e = corner_points_from_cloud(
        &k,
        64,
        40,
        &cloud,
        &[[30.0, 20.0]],
        &CloudCornerOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("64×40"), "{e}");
    let e = corner_points_from_cloud(
        &k,
        64,
        48,
        &cloud,
        &[[f64::NAN, 20.0]],
        &CloudCornerOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("corner 0"), "{e}");
    let s = scene(Setup::EyeInHand, &BOARD, 3, 0.5, 23);
    let mut views: Vec<PointView> = (0..3)
        .map(|i| PointView {
            t_base_flange: s.t_base_flange[i],
            points: vec![Some(Vector3::new(0.0, 0.0, 1.0)); 54],
        })
        .collect();
    let e = solve_point_views(
        Setup::EyeInHand,
        &views[..2],
        &BOARD,
        Method::Park,
        &HandEyeOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("at least 3 views"), "{e}");
    views[1].points.pop();
    let e = solve_point_views(
        Setup::EyeInHand,
        &views,
        &BOARD,
        Method::Park,
        &HandEyeOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("view 1: 53 corner points"), "{e}");
}
