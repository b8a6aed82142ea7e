//! Checkerboard detection on synthetic renders with exact ground truth.

use calib::detect::detect_checkerboard;
use calib::render::{render, RenderOptions};
use calib::synth::Board;
use calib::CalibError;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

fn cam() -> Intrinsics {
    Intrinsics::pinhole(600.0, 600.0, 319.5, 239.5)
}

fn pose(ax: f64, ay: f64, az: f64, d: f64) -> Isometry3<f64> {
    let c = BOARD.center();
    Isometry3::from_parts(
        Translation3::new(0.01, -0.005, d),
        UnitQuaternion::from_euler_angles(ax, ay, az),
    ) * Isometry3::translation(-c.x, -c.y, 0.0)
}

fn mean_err(found: &[[f64; 2]], truth: &[[f64; 2]]) -> f64 {
    found
        .iter()
        .zip(truth)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .sum::<f64>()
        / truth.len() as f64
}

#[test]
fn renders_within_005px() {
    let cases = [
        (pose(0.0, 0.0, 0.1, 0.45), RenderOptions::default()),
        (
            pose(0.5, 0.2, -0.3, 0.45),
            RenderOptions {
                blur: 1.2,
                ..Default::default()
            },
        ),
        (
            pose(-0.3, 0.55, 0.4, 0.5),
            RenderOptions {
                noise: 0.02,
                seed: 3,
                ..Default::default()
            },
        ),
        (
            pose(0.35, -0.35, 2.0, 0.45),
            RenderOptions {
                gradient: 0.7,
                blur: 0.8,
                noise: 0.01,
                seed: 4,
                ..Default::default()
            },
        ),
        (
            pose(0.5, 0.0, 3.0, 0.55),
            RenderOptions {
                blur: 1.5,
                gradient: 0.5,
                noise: 0.01,
                seed: 5,
                ..Default::default()
            },
        ),
    ];
    for (n, (p, o)) in cases.iter().enumerate() {
        let (img, truth) = render(&BOARD, &cam(), p, o);
        let found = detect_checkerboard(&img, 9, 6).unwrap_or_else(|e| panic!("case {n}: {e}"));
        assert_eq!(found.len(), 54);
        let e = mean_err(&found, &truth);
        assert!(e <= 0.05, "case {n}: mean error {e} px");
    }
}

#[test]
fn board_order_follows_target_frame() {
    // Rotated by ~180° in the image: the order must still follow the board, not the image.
    for az in [0.2, 1.6, 3.1, -1.5] {
        let (img, truth) = render(
            &BOARD,
            &cam(),
            &pose(0.2, -0.1, az, 0.45),
            &RenderOptions::default(),
        );
        let found = detect_checkerboard(&img, 9, 6).unwrap();
        assert!(
            mean_err(&found, &truth) < 0.05,
            "az {az}: {}",
            mean_err(&found, &truth)
        );
    }
}

#[test]
fn partial_and_wrong_size_rejected() {
    // Board shifted so that part of it leaves the image.
    let mut p = pose(0.0, 0.0, 0.0, 0.45);
    p.translation.vector.x += 0.2;
    let (img, _) = render(&BOARD, &cam(), &p, &RenderOptions::default());
    let e = detect_checkerboard(&img, 9, 6).unwrap_err();
    assert!(
        matches!(&e, CalibError::NotFound(m) if m.contains("partial")),
        "{e}"
    );
    let (img, _) = render(
        &BOARD,
        &cam(),
        &pose(0.1, 0.1, 0.1, 0.45),
        &RenderOptions::default(),
    );
    let e = detect_checkerboard(&img, 8, 6).unwrap_err();
    assert!(
        matches!(&e, CalibError::NotFound(m) if m.contains("9x6")),
        "{e}"
    );
    let blank = calib::detect::Gray::new(100, 100);
    assert!(detect_checkerboard(&blank, 9, 6).is_err());
}

#[test]
fn edge_blur_is_measured_and_refinement_stays_accurate() {
    // The renders' own edges (4×4 supersampled pixels) measure σ ≈ 0.55 px; an optical blur b
    // adds in quadrature. The refinement blurs crisp edges up to σ 1 px and leaves blurred ones.
    for (blur, seed) in [(0.0, 1), (1.0, 2), (1.5, 3), (2.0, 4)] {
        let (img, truth) = render(
            &BOARD,
            &cam(),
            &pose(0.3, -0.2, 0.5, 0.45),
            &RenderOptions {
                blur,
                noise: 0.005,
                seed,
                ..Default::default()
            },
        );
        let d = calib::detect::detect(&img, 9, 6).unwrap();
        let expected = (blur * blur + 0.55f64 * 0.55).sqrt();
        assert!(
            (d.edge_blur_px - expected).abs() < 0.15,
            "blur {blur}: measured edge σ {} px, expected ≈ {expected}",
            d.edge_blur_px
        );
        assert!((2..=11).contains(&d.window_half), "{}", d.window_half);
        let e = mean_err(&d.corners, &truth);
        assert!(e <= 0.05, "blur {blur}: mean error {e} px");
    }
}
