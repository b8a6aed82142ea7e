//! Zhang + LM intrinsic calibration.

use calib::intrinsics::calibrate;
use calib::synth::{default_intrinsics, scene, Board};
use calib::{CalibError, Setup};

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

#[test]
fn noise_free_exact() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 12, 0.7, 51);
    let views = s.corners(&BOARD, &k, 0.0, 0);
    let r = calibrate(&BOARD, &views).unwrap();
    let e = r.intrinsics;
    assert!(
        (e.fx - k.fx).abs() < 1e-6 && (e.fy - k.fy).abs() < 1e-6,
        "{e:?}"
    );
    assert!(
        (e.cx - k.cx).abs() < 1e-6 && (e.cy - k.cy).abs() < 1e-6,
        "{e:?}"
    );
    for j in 0..5 {
        assert!((e.distortion[j] - k.distortion[j]).abs() < 1e-7, "{e:?}");
    }
    assert!(r.rms_px < 1e-6);
}

#[test]
fn noisy_within_bound() {
    // σ = 0.2 px, 15 views of a small board (k3 free): focal lengths within 0.3 %, principal
    // point within 6 px.
    let k = default_intrinsics();
    for seed in 0..3 {
        let s = scene(Setup::EyeToHand, &BOARD, 15, 0.7, 60 + seed);
        let views = s.corners(&BOARD, &k, 0.2, seed);
        let r = calibrate(&BOARD, &views).unwrap();
        let e = &r.intrinsics;
        assert!(
            (e.fx / k.fx - 1.0).abs() < 3e-3 && (e.fy / k.fy - 1.0).abs() < 3e-3,
            "{e:?}"
        );
        assert!(
            (e.cx - k.cx).abs() < 6.0 && (e.cy - k.cy).abs() < 6.0,
            "{e:?}"
        );
        assert!((r.rms_px - 0.2 * 2f64.sqrt()).abs() < 0.05, "{}", r.rms_px);
        assert!(r.std_devs[0] > 0.0 && r.std_devs[0] < 10.0);
    }
}

#[test]
fn too_few_views() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 2, 0.7, 1);
    let e = calibrate(&BOARD, &s.corners(&BOARD, &k, 0.0, 0)).unwrap_err();
    assert!(
        matches!(&e, CalibError::Input(m) if m.contains("at least 3")),
        "{e}"
    );
}
