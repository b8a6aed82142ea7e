//! Simulated sensors against geometry known in closed form.

use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use sim::sensors::{render, Instance, Material, MeshBvh, Model, Realsense, Scene, StructuredLight};
use sim::world::shapes::cuboid_mesh;
use std::sync::Arc;

fn inst(lo: [f64; 3], hi: [f64; 3], pose: Isometry3<f64>, label: u16) -> Instance {
    Instance {
        mesh: Arc::new(MeshBvh::new(&cuboid_mesh(lo, hi))),
        pose,
        label,
        material: Material::default(),
        checker: None,
    }
}

fn k(w: u32, h: u32, f: f64) -> Intrinsics {
    Intrinsics {
        width: Some(w),
        height: Some(h),
        ..Intrinsics::pinhole(f, f, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0)
    }
}

#[test]
fn rendered_points_lie_on_a_known_plane() {
    // Plane through (0, 0, 0.8) with normal n (tilted 25° about y, 10° about x), camera frame.
    let rot = UnitQuaternion::from_euler_angles(0.17, 0.44, 0.0);
    let pose = Isometry3::from_parts(Vector3::new(0.0, 0.0, 0.8).into(), rot);
    let scene = Scene::new(
        vec![inst([-2.0, -2.0, 0.0], [2.0, 2.0, 0.1], pose, 1)],
        vec!["none".into(), "plane".into()],
    );
    let n = rot * Vector3::z();
    let intr = k(320, 256, 300.0);
    let dist = |p: &[f32; 3]| {
        (Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - Vector3::new(0.0, 0.0, 0.8)).dot(&n)
    };
    // Exact without noise.
    let ideal = render(
        &scene,
        &Isometry3::identity(),
        &intr,
        320,
        256,
        &Model::Ideal,
        1,
    );
    let valid: Vec<_> = ideal
        .cloud
        .points
        .iter()
        .filter(|p| p[2].is_finite())
        .collect();
    assert_eq!(valid.len(), 320 * 256);
    assert!(
        valid.iter().all(|p| dist(p).abs() < 2e-5),
        "max {}",
        valid.iter().map(|p| dist(p).abs()).fold(0.0, f64::max)
    );
    assert!(ideal.labels.iter().all(|&l| l == 1));
    // Within noise for structured light: σ(z) = a + b z², along the ray.
    let sl = StructuredLight {
        noise_a: 0.0002,
        noise_b: 0.0005,
        ..Default::default()
    };
    let c = render(
        &scene,
        &Isometry3::identity(),
        &intr,
        320,
        256,
        &Model::StructuredLight(sl.clone()),
        2,
    );
    let mut n_valid = 0;
    for p in c.cloud.points.iter().filter(|p| p[2].is_finite()) {
        n_valid += 1;
        let z = p[2] as f64;
        let sigma = sl.noise_a + sl.noise_b * z * z;
        // Noise along the ray moves the point off the plane by at most |Δz| · |n_z|-ish; 6σ bound.
        assert!(
            dist(p).abs() < 6.0 * sigma / 0.5,
            "{} vs σ {sigma}",
            dist(p)
        );
    }
    assert!(n_valid > 320 * 256 * 9 / 10, "{n_valid}");
}

#[test]
fn structured_light_shadows_appear_where_geometry_says() {
    // Wall at z = 1 (camera frame), a post at z ∈ [0.5, 0.55], x ∈ [-0.03, 0.03]; projector at
    // x = +0.12. A wall point P is in shadow when the segment P → projector crosses the post.
    let wall = inst([-3.0, -3.0, 1.0], [3.0, 3.0, 1.1], Isometry3::identity(), 1);
    let (plo, phi) = ([-0.03, -3.0, 0.5], [0.03, 3.0, 0.55]);
    let post = inst(plo, phi, Isometry3::identity(), 2);
    let scene = Scene::new(
        vec![wall, post],
        vec!["none".into(), "wall".into(), "post".into()],
    );
    let sl = StructuredLight {
        noise_a: 0.0,
        noise_b: 0.0,
        max_incidence: 89f64.to_radians(),
        ..Default::default()
    };
    let (w, h) = (320u32, 240u32);
    let intr = k(w, h, 250.0);
    let c = render(
        &scene,
        &Isometry3::identity(),
        &intr,
        w,
        h,
        &Model::StructuredLight(sl.clone()),
        3,
    );
    let hits_post = |o: Vector3<f64>, e: Vector3<f64>| {
        // Slab test of the segment o → e against the post box.
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for a in 0..3 {
            let d = e[a] - o[a];
            if d.abs() < 1e-15 {
                if o[a] < plo[a] || o[a] > phi[a] {
                    return false;
                }
                continue;
            }
            let (mut ta, mut tb) = ((plo[a] - o[a]) / d, (phi[a] - o[a]) / d);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
        t0 <= t1
    };
    let projector = Vector3::new(sl.baseline, 0.0, 0.0);
    let (mut agree, mut shadows, mut total) = (0, 0, 0);
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            let ray = Vector3::new(
                (u as f64 - intr.cx) / intr.fx,
                (v as f64 - intr.cy) / intr.fy,
                1.0,
            );
            let p_wall = ray; // z = 1
            if hits_post(Vector3::zeros(), p_wall) {
                continue; // the camera sees the post here
            }
            total += 1;
            let shadow = hits_post(p_wall, projector);
            shadows += shadow as usize;
            let valid = c.cloud.points[i][2].is_finite();
            agree += (valid != shadow) as usize;
        }
    }
    assert!(shadows > 1000, "{shadows}");
    assert!(agree as f64 >= 0.995 * total as f64, "{agree} of {total}");
}

#[test]
fn realsense_noise_matches_the_published_formula() {
    for (model, z) in [
        (Realsense::d435(), 1.0),
        (Realsense::d435(), 2.0),
        (Realsense::d415(), 1.5),
    ] {
        let wall = inst(
            [-10.0, -10.0, z],
            [10.0, 10.0, z + 0.1],
            Isometry3::identity(),
            1,
        );
        let scene = Scene::new(vec![wall], vec!["none".into(), "wall".into()]);
        let intr = model.intrinsics(1280, 720);
        let rs = Realsense {
            edge_jump: 10.0,
            ..model.clone()
        };
        let c = render(
            &scene,
            &Isometry3::identity(),
            &intr,
            1280,
            720,
            &Model::Realsense(rs),
            11,
        );
        let errs: Vec<f64> = c
            .depth
            .iter()
            .filter(|d| d.is_finite())
            .take(10_000)
            .map(|&d| d as f64 - z)
            .collect();
        assert_eq!(errs.len(), 10_000);
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let want = z * z * model.subpixel / (intr.fx * model.baseline);
        assert!(
            (rms / want - 1.0).abs() < 0.10,
            "z {z}: rms {rms} vs formula {want}"
        );
        assert!(mean.abs() < 0.1 * want);
    }
}

#[test]
fn realsense_min_range_and_edge_holes() {
    let rs = Realsense::d435();
    let near = inst(
        [-0.05, -0.05, 0.2],
        [0.05, 0.05, 0.25],
        Isometry3::identity(),
        2,
    );
    let far = inst(
        [-10.0, -10.0, 1.0],
        [10.0, 10.0, 1.1],
        Isometry3::identity(),
        1,
    );
    let scene = Scene::new(
        vec![near, far],
        vec!["none".into(), "far".into(), "near".into()],
    );
    let intr = rs.intrinsics(320, 180);
    let c = render(
        &scene,
        &Isometry3::identity(),
        &intr,
        320,
        180,
        &Model::Realsense(rs.clone()),
        5,
    );
    for i in 0..c.depth.len() {
        if c.labels[i] == 2 {
            assert!(c.depth[i].is_nan(), "nearer than min range must be invalid");
        }
    }
    // The column next to the near box's silhouette is a hole; far from it the wall is valid.
    let row = 90 * 320;
    let first_far = (160..320).find(|&u| c.labels[row + u] == 1).unwrap();
    assert!(c.depth[row + first_far].is_nan());
    assert!(c.depth[row + 300].is_finite());
}

#[test]
fn ideal_camera_sees_world_geometry_at_the_right_place() {
    // A box face at known depth, camera rotated: the centre pixel's point maps back to it.
    let t_scene_camera = Isometry3::from_parts(
        Vector3::new(0.2, 0.1, 0.0).into(),
        UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0),
    );
    let target = t_scene_camera * Point3::new(0.0, 0.0, 1.2);
    let b = inst(
        [-0.1, -0.1, -0.1],
        [0.1, 0.1, 0.1],
        Isometry3::translation(target.x, target.y, target.z),
        1,
    );
    let scene = Scene::new(vec![b], vec!["none".into(), "box".into()]);
    let c = render(
        &scene,
        &t_scene_camera,
        &k(101, 101, 100.0),
        101,
        101,
        &Model::Ideal,
        0,
    );
    let p = c.cloud.points[50 * 101 + 50];
    let ps = t_scene_camera * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    // The centre ray hits the box's near face, which is 0.1 m before its centre along the ray's
    // dominant axis; it lies inside the box's bounds.
    assert!(
        ((ps - target).abs().max() - 0.1).abs() < 1e-4,
        "{ps:?} vs {target:?}"
    );
    assert_eq!(c.labels[50 * 101 + 50], 1);
    assert!(c.labels[0] == 0 && c.depth[0].is_nan());
}
