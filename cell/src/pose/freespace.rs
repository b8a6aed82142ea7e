//! What the sensor saw along each line of sight: the nearest measured depth per angular bin.
//! A model point predicted visible that lies clearly in front of the measured surface on its
//! ray would have hidden what was measured there: the space it occupies was seen to be empty,
//! which is evidence against the pose (free-space violation). A model point clearly behind the
//! measured surface is occluded by something else and is neither evidence for nor against.

use super::visibility::View;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;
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
    bins: Bins,
}

/// The bins: a dense grid over the occupied key range when it is small enough (a camera's
/// field of view always is: one lookup, no hashing, which matters for 1.3-MP captures), a hash
/// map otherwise (a scene frame with points behind or beside the camera).
#[derive(Clone, Debug)]
enum Bins {
    Dense {
        min: (i32, i32),
        width: usize,
        height: usize,
        nearest: Vec<f32>,
    },
    Sparse(HashMap<(i32, i32), f32>),
}

/// Largest dense grid (cells): 64 MB of f32.
const MAX_DENSE: usize = 16 << 20;

impl DepthMap {
    /// From the scene points (frame `scene`) seen from `view`; `bin` is the bin size in
    /// normalised image coordinates (about one or two point spacings over the depth).
    pub fn new(points: &[[f32; 3]], view: &View, bin: f64) -> Self {
        let t_camera_scene = view.t_scene_camera.inverse();
        let bin = bin.max(1e-6);
        let keyed: Vec<((i32, i32), f32)> = points
            .par_iter()
            .with_min_len(4096)
            .filter_map(|p| {
                let c = t_camera_scene * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                if c.z <= 1e-6 || !c.coords.iter().all(|v| v.is_finite()) {
                    return None;
                }
                Some((Self::key_of(bin, &c), c.coords.norm() as f32))
            })
            .collect();
        let (lo, hi) = keyed.iter().fold(
            ((i32::MAX, i32::MAX), (i32::MIN, i32::MIN)),
            |(lo, hi), (k, _)| {
                (
                    (lo.0.min(k.0), lo.1.min(k.1)),
                    (hi.0.max(k.0), hi.1.max(k.1)),
                )
            },
        );
        let span = |a: i32, b: i32| (b as i64 - a as i64 + 1).max(0) as usize;
        let (w, h) = (span(lo.0, hi.0), span(lo.1, hi.1));
        let bins = if !keyed.is_empty() && w.saturating_mul(h) <= MAX_DENSE {
            let mut nearest = vec![f32::INFINITY; w * h];
            for (k, r) in &keyed {
                let i = (k.1 - lo.1) as usize * w + (k.0 - lo.0) as usize;
                if *r < nearest[i] {
                    nearest[i] = *r;
                }
            }
            Bins::Dense {
                min: lo,
                width: w,
                height: h,
                nearest,
            }
        } else {
            let mut nearest: HashMap<(i32, i32), f32> = HashMap::with_capacity(keyed.len());
            for (k, r) in keyed {
                let e = nearest.entry(k).or_insert(f32::INFINITY);
                if r < *e {
                    *e = r;
                }
            }
            Bins::Sparse(nearest)
        };
        DepthMap {
            t_camera_scene,
            bin,
            bins,
        }
    }

    fn key_of(bin: f64, c: &Point3<f64>) -> (i32, i32) {
        (
            ((c.x / c.z) / bin).floor() as i32,
            ((c.y / c.z) / bin).floor() as i32,
        )
    }

    /// The nearest measured range in bin `k`, if any point fell there.
    fn lookup(&self, k: (i32, i32)) -> Option<f32> {
        match &self.bins {
            Bins::Dense {
                min,
                width,
                height,
                nearest,
            } => {
                let (x, y) = (k.0 as i64 - min.0 as i64, k.1 as i64 - min.1 as i64);
                if x < 0 || y < 0 || x >= *width as i64 || y >= *height as i64 {
                    return None;
                }
                let r = nearest[y as usize * width + x as usize];
                r.is_finite().then_some(r)
            }
            Bins::Sparse(m) => m.get(&k).copied(),
        }
    }

    /// Classify the point `p_scene` with depth tolerance `tolerance` (m).
    pub fn classify(&self, p_scene: &Point3<f64>, tolerance: f64) -> RayState {
        let c = self.t_camera_scene * p_scene;
        if c.z <= 1e-6 {
            return RayState::Unknown;
        }
        let Some(measured) = self.lookup(Self::key_of(self.bin, &c)) else {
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

    #[test]
    fn sparse_bins_answer_like_dense_ones() {
        // A point far off to the side (x/z huge) widens the key range past the dense limit;
        // the answers for the wall must not change.
        let mut wall = Vec::new();
        for i in -20..=20 {
            for j in -20..=20 {
                wall.push([i as f32 * 0.001, j as f32 * 0.001, 0.5]);
            }
        }
        let dense = DepthMap::new(&wall, &View::default(), 0.004);
        assert!(matches!(dense.bins, Bins::Dense { .. }));
        wall.push([1000.0, 1000.0, 0.01]);
        let sparse = DepthMap::new(&wall, &View::default(), 0.004);
        assert!(matches!(sparse.bins, Bins::Sparse(_)));
        for z in [0.45, 0.5, 0.56] {
            for x in [-0.03, 0.0, 0.005, 0.3] {
                let p = Point3::new(x, 0.003, z);
                assert_eq!(dense.classify(&p, 0.003), sparse.classify(&p, 0.003));
            }
        }
    }
}
