//! Camera–projector triangulation: the camera ray of a pixel meets the plane of light of its
//! decoded projector column.
//!
//! Frames: the camera frame (OpenCV: x right, y down, z forward) holds the result;
//! `T_camera_projector` places the projector's optical frame (same convention) in it. A projector
//! column `u` is the plane through the projector centre containing the rays `x/z = (u − cx)/fx`,
//! i.e. with normal `(1, 0, −(u − cx)/fx)` in the projector frame. The projector is a pinhole:
//! lens distortion would bend a column's rays off one plane, so it is refused rather than
//! silently ignored.

use super::decode::{Decoded, PixelStatus};
use cell_types::{Intrinsics, PointCloud};
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

/// The calibrated camera–projector pair.
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectorModel {
    /// Projector intrinsics (pixels of the projector image; distortion must be zero).
    pub projector: Intrinsics,
    /// Pose of the projector in the camera frame.
    pub t_camera_projector: Isometry3<f64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TriangulateError {
    #[error("projector distortion {0:?} is not supported: a distorted column is not a plane")]
    ProjectorDistortion([f64; 5]),
    #[error("decoded image is {got_w}×{got_h} but the camera rays are for {want_w}×{want_h}")]
    Size {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("non-finite or zero focal length in {0}")]
    Intrinsics(&'static str),
}

/// Precomputed camera rays and projector planes for one camera–projector pair.
pub struct Triangulator {
    width: u32,
    height: u32,
    /// Undistorted normalised ray `(x, y, 1)` per camera pixel.
    rays: Vec<[f64; 2]>,
    model: ProjectorModel,
    /// Depth window (m, along the camera z).
    pub min_z: f64,
    pub max_z: f64,
}

impl Triangulator {
    pub fn new(
        camera: &Intrinsics,
        width: u32,
        height: u32,
        model: ProjectorModel,
    ) -> Result<Self, TriangulateError> {
        let ok =
            |k: &Intrinsics| k.fx.is_finite() && k.fy.is_finite() && k.fx != 0.0 && k.fy != 0.0;
        if !ok(camera) {
            return Err(TriangulateError::Intrinsics("camera"));
        }
        if !ok(&model.projector) {
            return Err(TriangulateError::Intrinsics("projector"));
        }
        if model.projector.distortion.iter().any(|&d| d != 0.0) {
            return Err(TriangulateError::ProjectorDistortion(
                model.projector.distortion,
            ));
        }
        let rays = (0..width as usize * height as usize)
            .into_par_iter()
            .map(|i| {
                let (u, v) = ((i % width as usize) as f64, (i / width as usize) as f64);
                let (x, y) = camera.undistort_pixel(u, v);
                [x, y]
            })
            .collect();
        Ok(Triangulator {
            width,
            height,
            rays,
            model,
            min_z: 0.05,
            max_z: 10.0,
        })
    }

    /// The plane of projector column `u` in the camera frame: `n · p = d`.
    fn plane(&self, u: f64) -> (Vector3<f64>, f64) {
        let k = &self.model.projector;
        let a = (u - k.cx) / k.fx;
        let n = self.model.t_camera_projector.rotation * Vector3::new(1.0, 0.0, -a);
        let d = n.dot(&self.model.t_camera_projector.translation.vector);
        (n, d)
    }

    /// The 3-D point (camera frame) of pixel `(x, y)` lit by projector column `u`, or `None`
    /// when the ray grazes the plane or falls outside the depth window.
    pub fn point(&self, pixel: usize, u: f64) -> Option<[f64; 3]> {
        let [x, y] = self.rays[pixel];
        let (n, d) = self.plane(u);
        let ray = Vector3::new(x, y, 1.0);
        let den = n.dot(&ray);
        // The ray must cross the plane at a usable angle: |cos| of ray and plane normal.
        if den.abs() < 1e-9 * n.norm() * ray.norm() {
            return None;
        }
        let z = d / den;
        (z >= self.min_z && z <= self.max_z).then_some([x * z, y * z, z])
    }

    /// An ordered cloud (camera frame, NaN where the decode or triangulation failed).
    pub fn cloud(&self, decoded: &Decoded, frame: &str) -> Result<PointCloud, TriangulateError> {
        if decoded.width != self.width || decoded.height != self.height {
            return Err(TriangulateError::Size {
                got_w: decoded.width,
                got_h: decoded.height,
                want_w: self.width,
                want_h: self.height,
            });
        }
        let nan = [f32::NAN; 3];
        let points: Vec<[f32; 3]> = (0..self.rays.len())
            .into_par_iter()
            .map(|i| {
                if decoded.status[i] != PixelStatus::Valid as u8 {
                    return nan;
                }
                self.point(i, decoded.column[i] as f64)
                    .map_or(nan, |p| [p[0] as f32, p[1] as f32, p[2] as f32])
            })
            .collect();
        Ok(PointCloud {
            points,
            normals: None,
            colors: None,
            width: self.width as usize,
            height: self.height as usize,
            frame: frame.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn pair() -> (Intrinsics, ProjectorModel) {
        let mut cam = Intrinsics::pinhole(1200.0, 1200.0, 319.5, 239.5);
        cam.distortion = [-0.1, 0.02, 0.001, -0.0005, 0.0];
        let proj = Intrinsics::pinhole(1500.0, 1500.0, 639.5, 399.5);
        let t = Isometry3::from_parts(
            Translation3::new(0.15, 0.01, -0.005),
            UnitQuaternion::from_euler_angles(0.01, -0.2, 0.005),
        );
        (
            cam,
            ProjectorModel {
                projector: proj,
                t_camera_projector: t,
            },
        )
    }

    #[test]
    fn a_point_seen_by_both_triangulates_exactly() {
        let (cam, model) = pair();
        let tri = Triangulator::new(&cam, 640, 480, model.clone()).unwrap();
        let t_pc = model.t_camera_projector.inverse();
        let mut worst: f64 = 0.0;
        for (i, p) in [[0.05, -0.03, 0.7], [-0.12, 0.08, 0.62], [0.2, 0.1, 0.9]]
            .into_iter()
            .enumerate()
        {
            // camera pixel (not at an integer: use the ray of the nearest pixel instead)
            let px = cam.project(p).unwrap();
            let (u, v) = (px[0].round(), px[1].round());
            let (x, y) = cam.undistort_pixel(u, v);
            // choose the depth along that pixel's ray so the point is exactly on it
            let q = [x * p[2], y * p[2], p[2]];
            let qp = t_pc * nalgebra::Point3::from(q);
            let up = model.projector.fx * qp.x / qp.z + model.projector.cx;
            let got = tri.point(v as usize * 640 + u as usize, up).unwrap();
            let e = (0..3).map(|k| (got[k] - q[k]).powi(2)).sum::<f64>().sqrt();
            worst = worst.max(e);
            assert!(e < 1e-9, "point {i}: error {e}");
        }
        assert!(worst < 1e-9);
    }

    #[test]
    fn distorted_projector_is_refused() {
        let (cam, mut model) = pair();
        model.projector.distortion[0] = 0.1;
        assert!(matches!(
            Triangulator::new(&cam, 64, 48, model),
            Err(TriangulateError::ProjectorDistortion(_))
        ));
    }
}
