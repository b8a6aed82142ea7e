//! Starts beyond the first ICP layer (the seed paper's corrections reach 120 mm / 20°) are
//! brought in by the coarse stage of `localize` with the part's default layers; a good start
//! never builds the point-pair-feature table, and the table is built once per part.

use cell::pose::filter::CropBox;
use cell::pose::localize::{localize, prepare_scene, Part, PartConfig, PreparedScene, SceneConfig};
use cell::pose::metrics::pose_error;
use cell::pose::synth;
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A rendered scene of `mesh` on the table (oblique camera, `clutter` boxes), prepared as the
/// cell does (crop above the table), with the true T_camera_part.
fn scene(
    mesh: &cell::pose::mesh::Mesh,
    noise: f64,
    clutter: usize,
    seed: u64,
) -> (PreparedScene, Isometry3<f64>) {
    let t_camera_table = synth::camera_oblique(0.65, 0.45, -0.8 - 0.5 * (seed % 5) as f64);
    let t_table_part = Isometry3::new(
        Vector3::new(0.01 * (seed % 3) as f64, -0.01, 0.0),
        Vector3::z() * ((seed as f64 * 1.3) % std::f64::consts::TAU),
    );
    let t_camera_part = t_camera_table * t_table_part;
    let opts = synth::SceneOptions {
        noise,
        outliers: 0.001,
        clutter,
        seed: 100 + seed,
        ..Default::default()
    };
    let cloud = synth::scene(&[(mesh, t_camera_part)], &t_camera_table, &opts);
    let prepared = prepare_scene(
        &cloud,
        &SceneConfig {
            crop: Some(CropBox {
                t_cloud_box: t_camera_table,
                min: [-0.4, -0.4, 0.002],
                max: [0.4, 0.4, 0.3],
            }),
            voxel: 0.0015,
            ..Default::default()
        },
    )
    .unwrap();
    (prepared, t_camera_part)
}

fn part(name: &str, mesh: &cell::pose::mesh::Mesh) -> Part {
    Part::from_mesh(
        name,
        mesh,
        vec![],
        PartConfig {
            spacing: 0.0015,
            ..Default::default()
        },
    )
    .unwrap()
}

/// `t` moved by `dt` and turned by the rotation vector `dr` about its own origin.
fn offset(t: &Isometry3<f64>, dt: Vector3<f64>, dr: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(t.translation.vector + dt),
        nalgebra::UnitQuaternion::from_scaled_axis(dr) * t.rotation,
    )
}

#[test]
fn starts_up_to_120mm_20deg_reach_the_bar_with_default_layers() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    for (name, mesh) in [
        ("block", synth::featured_block()),
        ("plate", synth::plate_with_holes()),
    ] {
        let p = part(name, &mesh);
        for seed in 0..3 {
            let (scene, truth) = scene(&mesh, 0.0002, 0, seed);
            // 90..120 mm and 15..20°: well outside the 50 mm first default layer.
            let u = synth::unit_vector(&mut rng);
            let dt = u * rng.random_range(0.09..0.12);
            let dr = synth::unit_vector(&mut rng) * rng.random_range(15f64..20.0).to_radians();
            let init = offset(&truth, dt, dr);
            let loc = localize(&p, &scene, Some(&init)).unwrap();
            let (et, er) = pose_error(&loc.t_scene_model, &truth);
            assert!(
                loc.verdict.is_found() && et <= 0.0005 && er <= 0.1f64.to_radians(),
                "{name} seed {seed}: {:?} {:.3} mm {:.3} deg from {:.0} mm {:.1} deg",
                loc.verdict,
                et * 1e3,
                er.to_degrees(),
                dt.norm() * 1e3,
                dr.norm().to_degrees()
            );
            // Starting off did not need the global table.
            assert!(!p.ppf_built(), "{name}: PPF table built for a refinement");
        }
    }
}

#[test]
fn noise_free_far_start_is_exact() {
    let mesh = synth::featured_block();
    let p = part("block", &mesh);
    let (scene, truth) = scene(&mesh, 0.0, 0, 1);
    let init = offset(
        &truth,
        Vector3::new(0.07, -0.08, 0.04),
        Vector3::new(0.2, 0.15, -0.18),
    );
    let loc = localize(&p, &scene, Some(&init)).unwrap();
    let (et, er) = pose_error(&loc.t_scene_model, &truth);
    assert!(loc.verdict.is_found(), "{:?}", loc.verdict);
    // Exact up to the render's sampling of the surface (no noise, voxel 1.5 mm).
    assert!(
        et < 1e-4 && er < 0.02f64.to_radians(),
        "{:.4} mm {:.4} deg",
        et * 1e3,
        er.to_degrees()
    );
}

#[test]
fn far_start_on_an_absent_part_is_not_found() {
    // The plate is in the scene; the block is asked for from a start near the plate.
    let plate = synth::plate_with_holes();
    let block = part("block", &synth::featured_block());
    let (scene, t_plate) = scene(&plate, 0.0002, 2, 2);
    let init = offset(&t_plate, Vector3::new(0.05, 0.05, 0.02), Vector3::zeros());
    let loc = localize(&block, &scene, Some(&init)).unwrap();
    assert!(!loc.verdict.is_found(), "{:?}", loc.score);
}

#[test]
fn ppf_table_is_built_on_first_global_use_once() {
    let mesh = synth::featured_block();
    let p = part("block", &mesh);
    assert!(!p.ppf_built());
    let (scene, truth) = scene(&mesh, 0.0002, 0, 0);
    let good = offset(&truth, Vector3::new(0.004, -0.003, 0.002), Vector3::zeros());
    let loc = localize(&p, &scene, Some(&good)).unwrap();
    assert!(loc.verdict.is_found());
    assert!(!p.ppf_built(), "a good start built the PPF table");
    let first = p.ppf_model().unwrap() as *const _;
    assert!(p.ppf_built());
    let loc = localize(&p, &scene, None).unwrap();
    let (et, er) = pose_error(&loc.t_scene_model, &truth);
    assert!(
        loc.verdict.is_found() && et <= 0.0005 && er <= 0.1f64.to_radians(),
        "{:?} {:.3} mm {:.3} deg",
        loc.verdict,
        et * 1e3,
        er.to_degrees()
    );
    // The same table, not a rebuilt one.
    assert_eq!(p.ppf_model().unwrap() as *const _, first);
}
