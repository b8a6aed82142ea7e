//! What the sensor saw along each line of sight: the nearest measured depth per angular bin.
//! A model point predicted visible that lies clearly in front of the measured surface on its
//! ray would have hidden what was measured there: the space it occupies was seen to be empty,
//! which is evidence against the pose (free-space violation). A model point clearly behind the
//! measured surface is occluded by something else and is neither evidence for nor against.

use super::visibility::View;
use nalgebra::{Isometry3, Point3};
use std::collections::HashMap;

/// How one model point relates to the measurement on its ray.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RayState {
    /// Nothing was measured on this ray (hole, cropped away, or out of view).
    Unknown,
    /// The model point is at the measured depth (within the tolerance).
    Consistent,
    /// The model point is in front of the measured surface: it would have occluded it.
    InFreeSpace,
    /// The model point is behind the measured surface: occluded.
    Occluded,
}

/// Nearest measured range (distance from the camera) per bin of normalised image coordinates.
#[derive(Clone, Debug)]
pub struct DepthMap {
    t_camera_scene: Isometry3<f64>,
    bin: f64,
    nearest: HashMap<(i32, i32), f32>,
}

impl DepthMap {
    /// From the scene points (frame `scene`) seen from `view`; `bin` is the bin size in
    /// normalised image coordinates (about one or two point spacings over the depth).
    pub fn new(points: &[[f32; 3]], view: &View, bin: f64) -> Self {
        let t_camera_scene = view.t_scene_camera.inverse();
        let bin = bin.max(1e-6);
        let mut nearest: HashMap<(i32, i32), f32> = HashMap::with_capacity(points.len());
        for p in points {
            let c = t_camera_scene * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if c.z <= 1e-6 || !c.coords.iter().all(|v| v.is_finite()) {
                continue;
            }
            let r = c.coords.norm() as f32;
            let e = nearest
                .entry(Self::key_of(bin, &c))
                .or_insert(f32::INFINITY);
            if r < *e {
                *e = r;
            }
        }
        DepthMap {
            t_camera_scene,
            bin,
            nearest,
        }
    }

    fn key_of(bin: f64, c: &Point3<f64>) -> (i32, i32) {
        (
            ((c.x / c.z) / bin).floor() as i32,
            ((c.y / c.z) / bin).floor() as i32,
        )
    }

    /// Classify the point `p_scene` with depth tolerance `tolerance` (m).
    pub fn classify(&self, p_scene: &Point3<f64>, tolerance: f64) -> RayState {
        let c = self.t_camera_scene * p_scene;
        if c.z <= 1e-6 {
            return RayState::Unknown;
        }
        let Some(&measured) = self.nearest.get(&Self::key_of(self.bin, &c)) else {
            return RayState::Unknown;
        };
        let r = c.coords.norm();
        let m = measured as f64;
        if r < m - tolerance {
            RayState::InFreeSpace
        } else if r > m + tolerance {
            RayState::Occluded
        } else {
            RayState::Consistent
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_in_front_of_behind_and_at_the_surface() {
        // A measured wall at z = 0.5 m in front of the camera.
        let mut wall = Vec::new();
        for i in -20..=20 {
            for j in -20..=20 {
                wall.push([i as f32 * 0.001, j as f32 * 0.001, 0.5]);
            }
        }
        let map = DepthMap::new(&wall, &View::default(), 0.004);
        let at = |z: f64| map.classify(&Point3::new(0.005, 0.003, z), 0.003);
        assert_eq!(at(0.5), RayState::Consistent);
        assert_eq!(at(0.45), RayState::InFreeSpace);
        assert_eq!(at(0.56), RayState::Occluded);
        assert_eq!(
            map.classify(&Point3::new(0.3, 0.0, 0.5), 0.003),
            RayState::Unknown
        );
    }
}
