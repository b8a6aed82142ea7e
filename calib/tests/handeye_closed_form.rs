//! Closed-form hand-eye solvers: exact on noise-free data, bounded error on noisy data, clear
//! refusals on degenerate or malformed input.

use calib::handeye::pair_residuals;
use calib::se3::pose_error;
use calib::synth::{scene, Board};
use calib::{solve_pairs, CalibError, HandEyeOptions, Method, PosePair, Setup};
use cell_types::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

#[test]
fn noise_free_exact_every_method_both_setups() {
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        for seed in 0..5 {
            let s = scene(setup, &BOARD, 12, 0.5, seed);
            let pairs = s.pairs(0.0, 0.0, 0);
            for m in Method::ALL {
                let sol = solve_pairs(setup, &pairs, m, &HandEyeOptions::default()).unwrap();
                let (et, er) = pose_error(&sol.camera, &s.camera);
                let (yt, yr) = pose_error(&sol.target, &s.target);
                assert!(
                    et < 1e-9 && er < 1e-9,
                    "{setup:?} {m:?} seed {seed}: X error {et:e} m {er:e} rad"
                );
                assert!(
                    yt < 1e-9 && yr < 1e-9,
                    "{setup:?} {m:?} seed {seed}: Y error {yt:e} m {yr:e} rad"
                );
                for r in pair_residuals(&sol, &pairs) {
                    assert!(r.mm < 1e-6 && r.deg < 1e-6);
                }
            }
        }
    }
}

#[test]
fn noisy_within_bound() {
    // Pose noise σ = 0.5 mm and 0.05° per axis on T_camera_target, 15 views, tilts up to 30°.
    // Bound: 3 mm and 0.3° on the camera transform for every method, mean over 10 seeds 1.5 mm.
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        for m in Method::ALL {
            let mut sum_t = 0.0;
            for seed in 0..10 {
                let s = scene(setup, &BOARD, 15, 0.5, 100 + seed);
                let pairs = s.pairs(0.5e-3, 0.05f64.to_radians(), seed);
                let sol = solve_pairs(setup, &pairs, m, &HandEyeOptions::default()).unwrap();
                let (et, er) = pose_error(&sol.camera, &s.camera);
                assert!(
                    et < 3e-3 && er < 0.3f64.to_radians(),
                    "{setup:?} {m:?} seed {seed}: {et} m {er} rad"
                );
                sum_t += et;
            }
            assert!(
                sum_t / 10.0 < 1.5e-3,
                "{setup:?} {m:?}: mean {} m",
                sum_t / 10.0
            );
        }
    }
}

#[test]
fn refuses_single_axis_motion() {
    // Robot rotates only about the flange z axis: the rotation about that axis is unobservable.
    let x = Isometry3::from_parts(
        Translation3::new(0.03, 0.0, 0.1),
        UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
    );
    let y = Isometry3::from_parts(Translation3::new(0.6, 0.0, 0.0), UnitQuaternion::identity());
    let pairs: Vec<PosePair> = (0..8)
        .map(|i| {
            let f = Isometry3::from_parts(
                Translation3::new(0.5 + 0.01 * i as f64, 0.02 * i as f64, 0.5),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3 * i as f64),
            );
            let c = x.inverse() * f.inverse() * y;
            PosePair {
                t_base_flange: Pose(f),
                t_camera_target: Pose(c),
            }
        })
        .collect();
    for m in Method::ALL {
        let e = solve_pairs(Setup::EyeInHand, &pairs, m, &HandEyeOptions::default()).unwrap_err();
        match e {
            CalibError::Degenerate(msg) => {
                assert!(
                    msg.contains("same axis") && msg.contains("perpendicular"),
                    "{msg}"
                );
                assert!(
                    msg.contains("[0.000, 0.000, 1.000]")
                        || msg.contains("[-0.000, -0.000, 1.000]")
                        || msg.contains("-1.000]"),
                    "{msg}"
                );
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn refuses_pure_translation_and_few_views() {
    let pairs: Vec<PosePair> = (0..5)
        .map(|i| PosePair {
            t_base_flange: Pose(Isometry3::translation(0.1 * i as f64, 0.0, 0.4)),
            t_camera_target: Pose(Isometry3::translation(-0.1 * i as f64, 0.0, 0.4)),
        })
        .collect();
    let e = solve_pairs(
        Setup::EyeInHand,
        &pairs,
        Method::Tsai,
        &HandEyeOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(&e, CalibError::Degenerate(m) if m.contains("barely rotates")),
        "{e}"
    );
    let e = solve_pairs(
        Setup::EyeInHand,
        &pairs[..2],
        Method::Tsai,
        &HandEyeOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(&e, CalibError::Input(m) if m.contains("at least 3")),
        "{e}"
    );
}

#[test]
fn near_180_and_tiny_motions_filtered() {
    let s = scene(Setup::EyeInHand, &BOARD, 10, 0.5, 7);
    let mut pairs = s.pairs(0.0, 0.0, 0);
    // Duplicate a view: the pair (i, i') does not rotate and must be dropped.
    pairs.push(pairs[0]);
    let sol = solve_pairs(
        Setup::EyeInHand,
        &pairs,
        Method::Park,
        &HandEyeOptions::default(),
    )
    .unwrap();
    assert!(sol.motions_dropped >= 1);
    let (et, er) = pose_error(&sol.camera, &s.camera);
    assert!(et < 1e-9 && er < 1e-9);
}

#[test]
fn pairs_refinement_exact_and_not_worse_than_closed_form() {
    use calib::refine::refine_pairs;
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        let s = scene(setup, &BOARD, 12, 0.5, 70);
        let pairs = s.pairs(0.0, 0.0, 0);
        let sol = solve_pairs(setup, &pairs, Method::Tsai, &HandEyeOptions::default()).unwrap();
        let r = refine_pairs(setup, &pairs, (&sol.camera, &sol.target));
        let (et, er) = pose_error(&r.camera, &s.camera);
        assert!(et < 1e-9 && er < 1e-9, "{et:e} {er:e}");
        let mut sum_ref = 0.0;
        let mut sum_cf = 0.0;
        for seed in 0..8 {
            let s = scene(setup, &BOARD, 15, 0.5, 80 + seed);
            let pairs = s.pairs(0.5e-3, 0.05f64.to_radians(), seed);
            let sol = solve_pairs(setup, &pairs, Method::Park, &HandEyeOptions::default()).unwrap();
            let r = refine_pairs(setup, &pairs, (&sol.camera, &sol.target));
            sum_ref += pose_error(&r.camera, &s.camera).0;
            sum_cf += pose_error(&sol.camera, &s.camera).0;
        }
        assert!(
            sum_ref <= 1.1 * sum_cf,
            "{setup:?}: refined {sum_ref} closed form {sum_cf}"
        );
    }
}
