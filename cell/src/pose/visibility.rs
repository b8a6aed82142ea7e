//! Which model points the sensor can see at a given pose: the normal must face the camera and the
//! point must be the front-most surface along its line of sight (a z-buffer over the points, in
//! angular bins the size of about two sample spacings at the point's depth).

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
    /// The work volume the scene was cropped to (scene frame): a model point outside it cannot
    /// have a scene match, so it is not counted as visible. Without this a part whose lower
    /// edges the crop cuts off (a thin plate just above the deck) would have its edge points
    /// pull ICP sideways and lower its fitness.
    pub crop: Option<crate::pose::filter::CropBox>,
    /// The sensor's field of view as bounds of the normalised image coordinates
    /// `[x/z min, x/z max, y/z min, y/z max]` (camera frame): a model point outside the image
    /// cannot be measured. Without it a part larger than the image (a door seen from 0.6 m)
    /// counts its unseen area against its fitness.
    pub field_of_view: Option<[f64; 4]>,
}

impl Default for View {
    fn default() -> Self {
        View {
            t_scene_camera: Isometry3::identity(),
            bin: None,
            depth_tolerance: None,
            crop: None,
            field_of_view: None,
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

/// The angular extent (normalised image coordinates `[x/z min, x/z max, y/z min, y/z max]`) of
/// the valid points of `cloud` (scene frame) seen from `t_scene_camera`; `None` without any.
pub fn field_of_view_of(
    cloud: &cell_types::PointCloud,
    t_scene_camera: &Isometry3<f64>,
) -> Option<[f64; 4]> {
    let t_camera_scene = t_scene_camera.inverse();
    let b = cloud
        .points
        .par_iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .filter_map(|p| {
            let c = t_camera_scene * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            (c.z > 1e-6).then(|| [c.x / c.z, c.x / c.z, c.y / c.z, c.y / c.z])
        })
        .reduce_with(|a, b| [a[0].min(b[0]), a[1].max(b[1]), a[2].min(b[2]), a[3].max(b[3])])?;
    Some(b)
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
    // Facing test in the camera frame: the normal points toward the camera origin.
    let cam: Vec<Option<Vector3<f64>>> = points
        .par_iter()
        .zip(normals.par_iter())
        .map(|(p, n)| {
            let pm = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if let Some(c) = &view.crop {
                let ps = t_scene_model * pm;
                if !c.contains(&[ps.x as f32, ps.y as f32, ps.z as f32]) {
                    return None;
                }
            }
            let pc = t_camera_model * pm;
            if let Some([x0, x1, y0, y1]) = view.field_of_view {
                if pc.z <= 1e-6 {
                    return None;
                }
                let (u, v) = (pc.x / pc.z, pc.y / pc.z);
                if u < x0 || u > x1 || v < y0 || v > y1 {
                    return None;
                }
            }
            let nc = t_camera_model.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
            (pc.z > 1e-6 && nc.dot(&pc.coords) < 0.0).then_some(pc.coords)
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
    fn points_outside_the_crop_are_not_visible() {
        // A 20 × 20 mm square facing the camera at z = 0.5, placed 5 mm to +x in the scene;
        // the crop keeps scene x >= 0 only: the model columns at model x < -5 mm fall outside.
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                pts.push([i as f32 * 0.001 - 0.0095, j as f32 * 0.001 - 0.0095, 0.5]);
                nrm.push([0.0, 0.0, -1.0]);
            }
        }
        let t = Isometry3::translation(0.005, 0.0, 0.0);
        let view = View {
            crop: Some(crate::pose::filter::CropBox::aligned(
                [0.0, -1.0, 0.0],
                [1.0, 1.0, 1.0],
            )),
            ..View::default()
        };
        let vis = visible_points(&pts, &nrm, 0.001, &t, &view);
        assert_eq!(vis.len(), 15 * 20);
        assert!(vis.iter().all(|&i| pts[i][0] as f64 + 0.005 >= 0.0));
        assert_eq!(
            visible_points(&pts, &nrm, 0.001, &t, &View::default()).len(),
            400
        );
    }

    #[test]
    fn points_outside_the_field_of_view_are_not_visible() {
        // A row of points at z = 1 from x = -0.5 to 0.5 facing the camera; a scene cloud that
        // spans x/z in [-0.2, 0.3] gives the field of view.
        let pts: Vec<[f32; 3]> = (0..101).map(|i| [i as f32 * 0.01 - 0.5, 0.0, 1.0]).collect();
        let nrm = vec![[0.0f32, 0.0, -1.0]; pts.len()];
        let mut scene = cell_types::PointCloud::default();
        scene.points = vec![[-0.4, -0.1, 2.0], [0.6, 0.1, 2.0], [f32::NAN, 0.0, 0.0]];
        let fov = field_of_view_of(&scene, &Isometry3::identity()).unwrap();
        assert!((fov[0] + 0.2).abs() < 1e-6 && (fov[1] - 0.3).abs() < 1e-6, "{fov:?}");
        let view = View {
            field_of_view: Some(fov),
            ..View::default()
        };
        let vis = visible_points(&pts, &nrm, 0.01, &Isometry3::identity(), &view);
        assert!(vis.iter().all(|&i| (-0.2001..=0.3001).contains(&pts[i][0])));
        assert!((49..=51).contains(&vis.len()), "{}", vis.len());
    }
}
