//! Which model points the sensor can see at a given pose: the point must project into the image
//! (when the sensor's intrinsics and image size are known), the normal must face the camera and
//! the point must be the front-most surface along its line of sight (a z-buffer over the points,
//! in angular bins the size of about two sample spacings at the point's depth).

use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;
use std::collections::HashMap;

/// The sensor as seen from the scene: its pose `t_scene_camera` (identity when the scene cloud is
/// in the camera frame), optical axis +z (OpenCV camera frame).
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    pub t_scene_camera: Isometry3<f64>,
    /// Z-buffer bin size in normalised image coordinates (x/z, y/z); `None` picks two model
    /// sample spacings at the model's mean depth.
    pub bin: Option<f64>,
    /// A point is hidden when it lies more than this (m) behind the front-most point of its bin;
    /// `None` picks three sample spacings.
    pub depth_tolerance: Option<f64>,
    /// The sensor's intrinsics with its image size: model points projecting outside the image
    /// are not visible. Without it (or without a width and height) the field of view is
    /// unbounded. A part larger than the view (the 1 m door seen from 0.65 m) needs it: its
    /// points beyond the image edge would otherwise pair with the scene's points along that
    /// edge in the wide ICP layers and pull the part toward the middle of the view.
    pub image: Option<Intrinsics>,
    /// Model points deeper than this (camera-frame z, m) are not visible: the sensor measures
    /// nothing past its range, so a part reaching beyond it ends there in the capture, not at
    /// its own edge. `None`: no limit.
    pub max_depth: Option<f64>,
}

impl Default for View {
    fn default() -> Self {
        View {
            t_scene_camera: Isometry3::identity(),
            bin: None,
            depth_tolerance: None,
            image: None,
            max_depth: None,
        }
    }
}

impl View {
    /// The camera origin in the scene frame.
    pub fn viewpoint(&self) -> [f64; 3] {
        let t = self.t_scene_camera.translation.vector;
        [t.x, t.y, t.z]
    }
}

/// `k` with the image size of `cloud` where `k` has none and the cloud is ordered.
pub fn with_image_size(k: &Intrinsics, cloud: &cell_types::PointCloud) -> Intrinsics {
    let mut k = k.clone();
    if cloud.height > 1 && cloud.width * cloud.height == cloud.len() {
        k.width = k.width.or(u32::try_from(cloud.width).ok());
        k.height = k.height.or(u32::try_from(cloud.height).ok());
    }
    k
}

/// Indices of the model points (with normals `normals`, frame `model`) visible from `view` when
/// the model sits at `t_scene_model`. `spacing` is the model's mean sample spacing (m).
pub fn visible_points(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    spacing: f64,
    t_scene_model: &Isometry3<f64>,
    view: &View,
) -> Vec<usize> {
    let t_camera_model = view.t_scene_camera.inverse() * t_scene_model;
    let image = view.image.as_ref().and_then(|k| {
        let (w, h) = (k.width?, k.height?);
        Some((k, w as f64 - 0.5, h as f64 - 0.5))
    });
    // Far outside the view a radial distortion polynomial can fold back into the image, so
    // the undistorted projection must also lie near it (a quarter of the image beyond).
    let in_image = |pc: &Point3<f64>| match image {
        None => true,
        Some((k, u_max, v_max)) => {
            let (u0, v0) = (k.fx * pc.x / pc.z + k.cx, k.fy * pc.y / pc.z + k.cy);
            let near = |c: f64, max: f64| (-0.25 * max..=1.25 * max).contains(&c);
            near(u0, u_max)
                && near(v0, v_max)
                && k.project([pc.x, pc.y, pc.z]).is_some_and(|[u, v]| {
                    (-0.5..=u_max).contains(&u) && (-0.5..=v_max).contains(&v)
                })
        }
    };
    let max_depth = view.max_depth.unwrap_or(f64::INFINITY);
    // Facing test in the camera frame: the normal points toward the camera origin.
    let cam: Vec<Option<Vector3<f64>>> = points
        .par_iter()
        .zip(normals.par_iter())
        .map(|(p, n)| {
            let pc = t_camera_model * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let nc = t_camera_model.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
            (pc.z > 1e-6 && pc.z <= max_depth && nc.dot(&pc.coords) < 0.0 && in_image(&pc))
                .then_some(pc.coords)
        })
        .collect();
    let facing: Vec<usize> = (0..points.len()).filter(|&i| cam[i].is_some()).collect();
    if facing.is_empty() {
        return facing;
    }
    let mean_z = facing.iter().map(|&i| cam[i].unwrap().z).sum::<f64>() / facing.len() as f64;
    let bin = view.bin.unwrap_or(2.0 * spacing / mean_z.max(1e-6));
    let tol = view.depth_tolerance.unwrap_or(3.0 * spacing);
    let key = |p: &Vector3<f64>| -> (i32, i32) {
        (
            ((p.x / p.z) / bin).floor() as i32,
            ((p.y / p.z) / bin).floor() as i32,
        )
    };
    let mut zbuf: HashMap<(i32, i32), f64> = HashMap::with_capacity(facing.len());
    for &i in &facing {
        let p = cam[i].unwrap();
        let d = p.norm();
        let e = zbuf.entry(key(&p)).or_insert(f64::INFINITY);
        if d < *e {
            *e = d;
        }
    }
    facing
        .into_iter()
        .filter(|&i| {
            let p = cam[i].unwrap();
            p.norm() <= zbuf[&key(&p)] + tol
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_faces_and_occluded_points_are_hidden() {
        // Two parallel squares facing the camera (normal -z), one 5 cm behind the other, and one
        // square facing away. Camera at the origin looking along +z.
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (i as f32 * 0.001 - 0.01, j as f32 * 0.001 - 0.01);
                pts.push([x, y, 0.5]);
                nrm.push([0.0, 0.0, -1.0]);
                pts.push([x, y, 0.55]);
                nrm.push([0.0, 0.0, -1.0]);
                pts.push([x + 0.1, y, 0.5]);
                nrm.push([0.0, 0.0, 1.0]);
            }
        }
        let vis = visible_points(&pts, &nrm, 0.001, &Isometry3::identity(), &View::default());
        assert_eq!(vis.len(), 400);
        assert!(vis.iter().all(|&i| i % 3 == 0));
    }

    #[test]
    fn points_past_the_range_are_hidden() {
        // A strip of the plane y = 0.1 running away from the camera (origin, looking along +z),
        // normals toward it (-y), from z = 0.005 to 0.5.
        let pts: Vec<[f32; 3]> = (1..=100).map(|i| [0.0, 0.1, i as f32 * 0.005]).collect();
        let nrm = vec![[0.0, -1.0, 0.0]; pts.len()];
        let at = |view: &View| -> Vec<usize> {
            visible_points(&pts, &nrm, 0.005, &Isometry3::identity(), view)
        };
        // Bins fine enough that no point of the strip hides another.
        let all = View {
            bin: Some(1e-4),
            ..View::default()
        };
        assert_eq!(at(&all).len(), 100);
        let near = View {
            max_depth: Some(0.2025),
            ..all.clone()
        };
        // z = 0.005 i ≤ 0.2025: the first 40.
        assert_eq!(at(&near), (0..40).collect::<Vec<_>>());
    }
}
