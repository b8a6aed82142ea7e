//! Pinhole camera with OpenCV's radial-tangential distortion (k1, k2, p1, p2, k3).
//!
//! Pixel centres sit at integer coordinates (DESIGN §5). The camera frame is OpenCV's:
//! x right, y down, z forward along the optical axis.

use serde::{Deserialize, Serialize};

/// Intrinsics in the file form `{ "fx", "fy", "cx", "cy", "distortion": [k1, k2, p1, p2, k3] }`,
/// plus the image size where it is known.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub distortion: [f64; 5],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
}

impl Intrinsics {
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Intrinsics {
            fx,
            fy,
            cx,
            cy,
            distortion: [0.0; 5],
            width: None,
            height: None,
        }
    }

    /// Focal lengths positive, centre finite, distortion finite, and (when `sized`) the image
    /// size given and positive.
    pub fn check(&self, sized: bool) -> Result<(), String> {
        if !(self.fx.is_finite() && self.fx > 0.0 && self.fy.is_finite() && self.fy > 0.0) {
            return Err(format!(
                "focal lengths must be positive, got fx {} fy {}",
                self.fx, self.fy
            ));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(format!(
                "principal point must be finite, got {} {}",
                self.cx, self.cy
            ));
        }
        if self.distortion.iter().any(|d| !d.is_finite()) {
            return Err(format!(
                "distortion must be finite, got {:?}",
                self.distortion
            ));
        }
        if sized {
            match (self.width, self.height) {
                (Some(w), Some(h)) if w > 0 && h > 0 => {}
                _ => return Err("needs the image size: `width` and `height` (pixels)".into()),
            }
        }
        Ok(())
    }

    /// Apply the distortion model to normalised coordinates (x/z, y/z).
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        (xd, yd)
    }

    /// Project a point in the camera frame to pixel coordinates; `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 || !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (xd, yd) = self.distort_normalized(p[0] / p[2], p[1] / p[2]);
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// Normalised, undistorted coordinates of a pixel (iterative inversion of the model, as
    /// OpenCV's `undistortPoints` does).
    pub fn undistort_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        let xd = (u - self.cx) / self.fx;
        let yd = (v - self.cy) / self.fy;
        if self.distortion.iter().all(|&k| k == 0.0) {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (fx, fy) = self.distort_normalized(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            x -= ex;
            y -= ey;
            if ex.abs() < 1e-15 && ey.abs() < 1e-15 {
                break;
            }
        }
        (x, y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_round_trip() {
        let k = Intrinsics {
            distortion: [-0.1, 0.02, 0.001, -0.0005, 0.0],
            ..Intrinsics::pinhole(900.0, 905.0, 640.0, 512.0)
        };
        let uv = k.project([0.1, -0.05, 0.8]).unwrap();
        let (x, y) = k.undistort_pixel(uv[0], uv[1]);
        assert!((x - 0.125).abs() < 1e-10 && (y + 0.0625).abs() < 1e-10);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
    }
}
