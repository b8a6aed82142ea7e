//! Synthetic checkerboard renders with exact ground-truth corners: anti-aliased (supersampled)
//! perspective projection, optional blur, lighting gradient and sensor noise.

use crate::detect::{gaussian, Gray};
use crate::synth::Board;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub width: usize,
    pub height: usize,
    /// Supersamples per pixel side (anti-aliasing).
    pub supersample: usize,
    /// Gaussian blur σ (px) after sampling (defocus).
    pub blur: f64,
    /// Multiplicative lighting ramp across the image: 1 − gradient … 1.
    pub gradient: f64,
    /// Additive Gaussian noise σ (intensity, 0-1 scale).
    pub noise: f64,
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: 640,
            height: 480,
            supersample: 4,
            blur: 0.0,
            gradient: 0.0,
            noise: 0.0,
            seed: 0,
        }
    }
}

/// Render `board` seen at `t_camera_target` by a pinhole camera (distortion ignored); returns the
/// image and the exact corners in board order. The outer square next to corner 0 is dark; a
/// white margin of one square surrounds the board, on a mid-grey background.
pub fn render(
    board: &Board,
    k: &Intrinsics,
    t_camera_target: &Isometry3<f64>,
    o: &RenderOptions,
) -> (Gray, Vec<[f64; 2]>) {
    let km = Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
    let r = t_camera_target.rotation.to_rotation_matrix();
    let t = t_camera_target.translation.vector;
    let h = km
        * Matrix3::from_columns(&[
            r.matrix().column(0).into_owned(),
            r.matrix().column(1).into_owned(),
            t,
        ]);
    let hinv = h.try_inverse().expect("board plane seen edge-on");
    let s = board.square;
    let (cols, rows) = (board.cols as f64, board.rows as f64);
    let color = |x: f64, y: f64| -> f64 {
        let a = (x / s).floor() + 1.0;
        let b = (y / s).floor() + 1.0;
        if a >= 0.0 && b >= 0.0 && a <= cols && b <= rows {
            if (a + b) as i64 % 2 == 0 {
                0.08
            } else {
                0.92
            }
        } else if x >= -2.0 * s && y >= -2.0 * s && x <= (cols + 1.0) * s && y <= (rows + 1.0) * s {
            0.92
        } else {
            0.45
        }
    };
    let n = o.supersample.max(1);
    let mut img = Gray::new(o.width, o.height);
    for py in 0..o.height {
        for px in 0..o.width {
            let mut acc = 0.0;
            for sy in 0..n {
                for sx in 0..n {
                    let u = px as f64 - 0.5 + (sx as f64 + 0.5) / n as f64;
                    let v = py as f64 - 0.5 + (sy as f64 + 0.5) / n as f64;
                    let q = hinv * Vector3::new(u, v, 1.0);
                    acc += if q.z.abs() > 1e-15 {
                        color(q.x / q.z, q.y / q.z)
                    } else {
                        0.45
                    };
                }
            }
            img.data[py * o.width + px] = (acc / (n * n) as f64) as f32;
        }
    }
    let mut img = gaussian(&img, o.blur);
    if o.gradient > 0.0 {
        for py in 0..o.height {
            for px in 0..o.width {
                let f = 1.0
                    - o.gradient
                        * (px as f64 / o.width as f64 * 0.7 + py as f64 / o.height as f64 * 0.3);
                img.data[py * o.width + px] *= f as f32;
            }
        }
    }
    if o.noise > 0.0 {
        let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
        let nd = Normal::new(0.0, o.noise).expect("normal");
        for v in img.data.iter_mut() {
            *v = (*v as f64 + nd.sample(&mut rng)).clamp(0.0, 1.0) as f32;
        }
    }
    let corners = board
        .corners()
        .iter()
        .map(|p| {
            let q = t_camera_target * Point3::from(*p);
            [k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy]
        })
        .collect();
    (img, corners)
}
