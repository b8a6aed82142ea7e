//! The SDP certificate of the hand-eye rotation.

use calib::certificate::certify;
use calib::synth::{scene, Board};
use calib::{solve_pairs, HandEyeOptions, Method, Setup};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

#[test]
fn noise_free_tight_zero_gap() {
    for setup in [Setup::EyeInHand, Setup::EyeToHand] {
        let s = scene(setup, &BOARD, 10, 0.5, 5);
        let pairs = s.pairs(0.0, 0.0, 0);
        let sol = solve_pairs(setup, &pairs, Method::Tsai, &HandEyeOptions::default()).unwrap();
        let c = certify(
            setup,
            &s.t_base_flange,
            &s.t_camera_target,
            &sol.camera,
            &HandEyeOptions::default(),
        )
        .unwrap();
        assert!(c.tight && c.certified, "{c:?}");
        assert!(
            c.duality_gap.abs() < 1e-6 && c.solution_deviation_deg < 1e-6,
            "{c:?}"
        );
    }
}

#[test]
fn noisy_tight_and_detects_a_wrong_rotation() {
    let setup = Setup::EyeInHand;
    let s = scene(setup, &BOARD, 15, 0.5, 9);
    let pairs = s.pairs(1e-3, 0.2f64.to_radians(), 3);
    let f: Vec<Isometry3<f64>> = pairs.iter().map(|p| *p.t_base_flange.iso()).collect();
    let c_: Vec<Isometry3<f64>> = pairs.iter().map(|p| *p.t_camera_target.iso()).collect();
    let sol = solve_pairs(setup, &pairs, Method::Park, &HandEyeOptions::default()).unwrap();
    let c = certify(setup, &f, &c_, &sol.camera, &HandEyeOptions::default()).unwrap();
    assert!(c.tight && c.certified, "{c:?}");
    assert!(c.local_cost > 1e-6, "noisy data has a positive cost: {c:?}");
    assert!(c.relative_gap.abs() < 1e-4, "{c:?}");
    // Park minimises a different cost; its rotation lies within a fraction of a degree.
    assert!(c.solution_deviation_deg < 0.2, "{c:?}");
    // Starting the local polish from a rotation 170° away still certifies the same optimum or
    // reports a gap; it must never certify a non-global rotation.
    let wrong = Isometry3::from_parts(
        sol.camera.translation,
        sol.camera.rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3.0),
    );
    let c2 = certify(setup, &f, &c_, &wrong, &HandEyeOptions::default()).unwrap();
    if c2.certified {
        assert!((c2.local_cost - c.local_cost).abs() < 1e-6 * (1.0 + c.local_cost));
    } else {
        assert!(c2.duality_gap > 1e-6);
    }
}
