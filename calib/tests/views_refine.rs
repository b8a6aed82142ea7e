//! PnP and the joint refinement over views.

use calib::lm::Loss;
use calib::pnp::{solve_pnp, solve_pnp_ransac};
use calib::refine::{solve_views, RefineOptions, View};
use calib::se3::pose_error;
use calib::synth::{default_intrinsics, scene, Board};
use calib::{CalibError, Setup};
use cell_types::Pose;

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

fn views(s: &calib::synth::Scene, sigma: f64, seed: u64) -> Vec<View> {
    let k = default_intrinsics();
    s.corners(&BOARD, &k, sigma, seed)
        .into_iter()
        .zip(&s.t_base_flange)
        .map(|(c, f)| View {
            t_base_flange: Pose(*f),
            corners: c,
        })
        .collect()
}

#[test]
fn pnp_exact_and_noisy() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 10, 0.6, 3);
    let clean = s.corners(&BOARD, &k, 0.0, 0);
    let noisy = s.corners(&BOARD, &k, 0.3, 1);
    for i in 0..10 {
        let r = solve_pnp(&k, &BOARD.corners(), &clean[i]).unwrap();
        let (t, a) = pose_error(&r.t_camera_target, &s.t_camera_target[i]);
        assert!(t < 1e-9 && a < 1e-9, "view {i}: {t:e} {a:e}");
        // σ = 0.3 px at ~0.5 m: a few tenths of a mm (bound 2 mm, 0.3°).
        let r = solve_pnp(&k, &BOARD.corners(), &noisy[i]).unwrap();
        let (t, a) = pose_error(&r.t_camera_target, &s.t_camera_target[i]);
        assert!(t < 2e-3 && a < 0.3f64.to_radians(), "view {i}: {t} {a}");
        assert!(r.rms_px < 0.6);
    }
}

#[test]
fn pnp_ransac_rejects_outlier_corners() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 3, 0.5, 4);
    let mut c = s.corners(&BOARD, &k, 0.1, 2).remove(0);
    for j in [3, 17, 40] {
        c[j][0] += 40.0;
    }
    let r = solve_pnp_ransac(&k, &BOARD.corners(), &c, 2.0, 200, 1).unwrap();
    assert_eq!(r.inliers.len(), BOARD.len() - 3);
    let (t, _) = pose_error(&r.t_camera_target, &s.t_camera_target[0]);
    assert!(t < 1e-3);
}

#[test]
fn views_noise_free_exact_both_setups() {
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        let s = scene(setup, &BOARD, 12, 0.5, 11);
        let v = views(&s, 0.0, 0);
        let r = solve_views(
            setup,
            &v,
            &BOARD,
            &default_intrinsics(),
            &RefineOptions::default(),
        )
        .unwrap();
        let (t, a) = pose_error(&r.camera, &s.camera);
        let (yt, ya) = pose_error(&r.target, &s.target);
        assert!(
            t < 1e-9 && a < 1e-9 && yt < 1e-9 && ya < 1e-9,
            "{setup:?}: {t:e} {a:e} {yt:e} {ya:e}"
        );
        assert!(r.rms_px < 1e-6);
    }
}

#[test]
fn views_noisy_within_bound_and_std_devs_consistent() {
    // σ = 0.5 px, 15 views: camera transform within 1 mm and 0.1° (typically ~0.2 mm); the
    // reported 1σ translation std must be within a factor 5 of the real error scale.
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        for seed in 0..3 {
            let s = scene(setup, &BOARD, 15, 0.5, 20 + seed);
            let v = views(&s, 0.5, seed);
            let r = solve_views(
                setup,
                &v,
                &BOARD,
                &default_intrinsics(),
                &RefineOptions::default(),
            )
            .unwrap();
            let (t, a) = pose_error(&r.camera, &s.camera);
            assert!(
                t < 1e-3 && a < 0.1f64.to_radians(),
                "{setup:?} {seed}: {t} {a}"
            );
            let sd = r.camera_std.translation_m;
            let sdn = (sd[0].powi(2) + sd[1].powi(2) + sd[2].powi(2)).sqrt();
            assert!(
                sdn > 1e-6 && sdn < 2e-3 && t < 5.0 * sdn + 1e-4,
                "{setup:?}: err {t} std {sdn}"
            );
            // Per-corner RMS of the 2D error: σ·√2.
            assert!(
                (r.rms_px - 0.5 * 2f64.sqrt()).abs() < 0.1,
                "rms {}",
                r.rms_px
            );
            assert!(r.residuals.iter().all(|x| x.inlier));
        }
    }
}

#[test]
fn views_ransac_rejects_bad_view() {
    let setup = Setup::EyeInHand;
    let s = scene(setup, &BOARD, 14, 0.5, 31);
    let mut v = views(&s, 0.3, 5);
    // A view whose robot pose is wrong by 2 cm (e.g. recorded before the robot settled).
    let mut f = *v[5].t_base_flange.iso();
    f.translation.vector.x += 0.02;
    v[5].t_base_flange = Pose(f);
    let r = solve_views(
        setup,
        &v,
        &BOARD,
        &default_intrinsics(),
        &RefineOptions::default(),
    )
    .unwrap();
    assert!(!r.residuals[5].inlier);
    assert_eq!(r.residuals.iter().filter(|x| x.inlier).count(), 13);
    let (t, a) = pose_error(&r.camera, &s.camera);
    assert!(t < 1e-3 && a < 0.1f64.to_radians(), "{t} {a}");
}

#[test]
fn views_refine_intrinsics() {
    let setup = Setup::EyeToHand;
    let s = scene(setup, &BOARD, 15, 0.6, 41);
    let v = views(&s, 0.2, 6);
    let mut k0 = default_intrinsics();
    k0.fx *= 1.01;
    k0.cy += 4.0;
    let opts = RefineOptions {
        refine_intrinsics: true,
        loss: Loss::Huber(1.0),
        ..Default::default()
    };
    let r = solve_views(setup, &v, &BOARD, &k0, &opts).unwrap();
    let k = default_intrinsics();
    assert!(
        (r.intrinsics.fx - k.fx).abs() < 3.0,
        "fx {}",
        r.intrinsics.fx
    );
    assert!(
        (r.intrinsics.cy - k.cy).abs() < 3.0,
        "cy {}",
        r.intrinsics.cy
    );
    assert!(r.intrinsics_std.is_some());
    let (t, _) = pose_error(&r.camera, &s.camera);
    assert!(t < 3e-3, "{t}");
}

#[test]
fn views_bad_input() {
    let s = scene(Setup::EyeInHand, &BOARD, 4, 0.5, 1);
    let mut v = views(&s, 0.0, 0);
    let k = default_intrinsics();
    let e = solve_views(
        Setup::EyeInHand,
        &v[..2],
        &BOARD,
        &k,
        &RefineOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(&e, CalibError::Input(m) if m.contains("at least 3")),
        "{e}"
    );
    v[1].corners.pop();
    let e = solve_views(Setup::EyeInHand, &v, &BOARD, &k, &RefineOptions::default()).unwrap_err();
    assert!(
        matches!(&e, CalibError::Input(m) if m.contains("views[1].corners") && m.contains("9x6")),
        "{e}"
    );
    v[1].corners.push([f64::NAN, 1.0]);
    let e = solve_views(Setup::EyeInHand, &v, &BOARD, &k, &RefineOptions::default()).unwrap_err();
    assert!(
        matches!(&e, CalibError::Input(m) if m.contains("not finite")),
        "{e}"
    );
}
