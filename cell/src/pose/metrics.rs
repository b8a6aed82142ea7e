//! Pose-error metrics: translation/rotation error, ADD, ADD-S, and BOP's MSSD and MSPD
//! (Hodaň et al., BOP challenge 2019+). Poses are T_camera_model (or any T_scene_model); model
//! points are in the model frame (metres); symmetries are T_model_model transforms that leave
//! the part unchanged (include the identity).

use super::kdtree::KdTree3;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;

fn p3(p: &[f32; 3]) -> Point3<f64> {
    Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Translation error (m) and rotation error (rad) of `est` against `gt`.
pub fn pose_error(est: &Isometry3<f64>, gt: &Isometry3<f64>) -> (f64, f64) {
    let t = (est.translation.vector - gt.translation.vector).norm();
    let r = (gt.rotation.inverse() * est.rotation).angle();
    (t, r)
}

/// ADD: mean distance between the model points under the two poses (m).
pub fn add(est: &Isometry3<f64>, gt: &Isometry3<f64>, points: &[[f32; 3]]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    points
        .par_iter()
        .map(|p| (est * p3(p) - gt * p3(p)).norm())
        .sum::<f64>()
        / points.len() as f64
}

/// ADD-S: mean distance from each model point under `est` to the closest model point under `gt`.
pub fn add_s(est: &Isometry3<f64>, gt: &Isometry3<f64>, points: &[[f32; 3]]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let gt_pts: Vec<[f32; 3]> = points
        .iter()
        .map(|p| {
            let q = gt * p3(p);
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect();
    let tree = KdTree3::new(&gt_pts);
    points
        .par_iter()
        .map(|p| {
            let q = est * p3(p);
            tree.nearest(&[q.x as f32, q.y as f32, q.z as f32])
                .map(|r| (r.1 as f64).sqrt())
                .unwrap_or(0.0)
        })
        .sum::<f64>()
        / points.len() as f64
}

/// MSSD: min over symmetries S of the max distance ‖est·x − gt·S·x‖ over model vertices (m).
pub fn mssd(
    est: &Isometry3<f64>,
    gt: &Isometry3<f64>,
    points: &[[f32; 3]],
    symmetries: &[Isometry3<f64>],
) -> f64 {
    let ident = [Isometry3::identity()];
    let syms = if symmetries.is_empty() {
        &ident[..]
    } else {
        symmetries
    };
    syms.iter()
        .map(|s| {
            let g = gt * s;
            points
                .par_iter()
                .map(|p| (est * p3(p) - g * p3(p)).norm())
                .reduce(|| 0.0, f64::max)
        })
        .fold(f64::INFINITY, f64::min)
}

/// MSPD: min over symmetries of the max image distance (pixels) between the projections of the
/// model vertices under the two poses (T_camera_model). Points behind the camera count as ∞.
pub fn mspd(
    est: &Isometry3<f64>,
    gt: &Isometry3<f64>,
    points: &[[f32; 3]],
    symmetries: &[Isometry3<f64>],
    k: &Intrinsics,
) -> f64 {
    let ident = [Isometry3::identity()];
    let syms = if symmetries.is_empty() {
        &ident[..]
    } else {
        symmetries
    };
    let proj = |q: Point3<f64>| k.project([q.x, q.y, q.z]);
    syms.iter()
        .map(|s| {
            let g = gt * s;
            points
                .par_iter()
                .map(|p| match (proj(est * p3(p)), proj(g * p3(p))) {
                    (Some(a), Some(b)) => ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt(),
                    _ => f64::INFINITY,
                })
                .reduce(|| 0.0, f64::max)
        })
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn metrics_on_known_offsets() {
        let pts: Vec<[f32; 3]> = vec![
            [0.1, 0.0, 0.0],
            [-0.1, 0.0, 0.0],
            [0.0, 0.1, 0.0],
            [0.0, -0.1, 0.0],
        ];
        let gt = Isometry3::translation(0.0, 0.0, 0.5);
        let est = Isometry3::translation(0.003, 0.0, 0.5);
        let (t, r) = pose_error(&est, &gt);
        assert!((t - 0.003).abs() < 1e-12 && r.abs() < 1e-12);
        assert!((add(&est, &gt, &pts) - 0.003).abs() < 1e-9);
        assert!((mssd(&est, &gt, &pts, &[]) - 0.003).abs() < 1e-9);
        // A quarter turn about z maps this cross onto itself: ADD is large, ADD-S zero, and MSSD
        // with the 4-fold symmetry is zero.
        let rot = Isometry3::new(
            Vector3::new(0.0, 0.0, 0.5),
            Vector3::z() * std::f64::consts::FRAC_PI_2,
        );
        assert!((add(&rot, &gt, &pts) - 0.1 * 2f64.sqrt()).abs() < 1e-6);
        assert!(add_s(&rot, &gt, &pts) < 1e-6);
        let syms: Vec<Isometry3<f64>> = (0..4)
            .map(|k| Isometry3::rotation(Vector3::z() * k as f64 * std::f64::consts::FRAC_PI_2))
            .collect();
        assert!(mssd(&rot, &gt, &pts, &syms) < 1e-6);
        assert!((mssd(&rot, &gt, &pts, &[]) - 0.1 * 2f64.sqrt()).abs() < 1e-6);
        let k = Intrinsics::pinhole(600.0, 600.0, 320.0, 240.0);
        // 3 mm at 0.5 m with f = 600 px: 3.6 px.
        assert!((mspd(&est, &gt, &pts, &[], &k) - 3.6).abs() < 1e-6);
        assert!(mspd(&rot, &gt, &pts, &syms, &k) < 1e-6);
    }
}
