//! Intrinsic calibration: Zhang's closed form from plane homographies, then Levenberg-Marquardt
//! over fx, fy, cx, cy, the radial-tangential distortion (k1, k2, p1, p2, k3) and every view's
//! pose, on the pixel reprojection error.

use crate::lm::{minimize, LmOptions, Loss};
use crate::pnp::{homography, pose_from_homography, reprojection};
use crate::synth::Board;
use crate::CalibError;
use cell_types::Intrinsics;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

#[derive(Clone, Debug)]
pub struct IntrinsicsResult {
    pub intrinsics: Intrinsics,
    /// Standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3.
    pub std_devs: [f64; 9],
    /// `T_camera_target` per view.
    pub poses: Vec<Isometry3<f64>>,
    /// RMS reprojection error per view (px).
    pub view_rms_px: Vec<f64>,
    pub rms_px: f64,
}

/// Zhang's closed form (zero skew) from homographies plane → pixel.
pub fn zhang_initial(hs: &[Matrix3<f64>]) -> Result<Intrinsics, CalibError> {
    let v = |h: &Matrix3<f64>, i: usize, j: usize| -> [f64; 6] {
        let (hi, hj) = (h.column(i), h.column(j));
        [
            hi[0] * hj[0],
            hi[0] * hj[1] + hi[1] * hj[0],
            hi[1] * hj[1],
            hi[2] * hj[0] + hi[0] * hj[2],
            hi[2] * hj[1] + hi[1] * hj[2],
            hi[2] * hj[2],
        ]
    };
    let mut a = DMatrix::zeros(2 * hs.len() + 1, 6);
    for (k, h) in hs.iter().enumerate() {
        let h = h / h.column(0).norm().max(1e-300);
        let v12 = v(&h, 0, 1);
        let v11 = v(&h, 0, 0);
        let v22 = v(&h, 1, 1);
        for j in 0..6 {
            a[(2 * k, j)] = v12[j];
            a[(2 * k + 1, j)] = v11[j] - v22[j];
        }
    }
    // Zero skew: B12 = 0.
    a[(2 * hs.len(), 1)] = 1.0;
    let b = &crate::se3::null_vectors(&a, 1)[0];
    let b = if b[0] < 0.0 { -b } else { b.clone() };
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let u0 = -b13 * alpha * alpha / lambda;
    if !(alpha.is_finite() && beta.is_finite() && u0.is_finite() && v0.is_finite())
        || alpha <= 0.0
        || beta <= 0.0
    {
        return Err(CalibError::Degenerate(
            "Zhang's closed form failed: the views do not tilt the board enough (tilt it by 20-45° about different axes)".into(),
        ));
    }
    Ok(Intrinsics::pinhole(alpha, beta, u0, v0))
}

#[derive(Clone)]
struct State {
    k: [f64; 9],
    poses: Vec<Isometry3<f64>>,
}

fn to_k(p: &[f64; 9]) -> Intrinsics {
    Intrinsics {
        distortion: [p[4], p[5], p[6], p[7], p[8]],
        ..Intrinsics::pinhole(p[0], p[1], p[2], p[3])
    }
}

/// Calibrate from corner lists (board order) of ≥ 3 views.
pub fn calibrate(board: &Board, views: &[Vec<[f64; 2]>]) -> Result<IntrinsicsResult, CalibError> {
    board.validate()?;
    if views.len() < 3 {
        return Err(CalibError::Input(format!(
            "intrinsics: {} views, at least 3 are needed (better 10-20)",
            views.len()
        )));
    }
    for (i, v) in views.iter().enumerate() {
        if v.len() != board.len() {
            return Err(CalibError::Input(format!(
                "view {i}: {} corners, the board has {}",
                v.len(),
                board.len()
            )));
        }
        if v.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
            return Err(CalibError::Input(format!("view {i}: corner not finite")));
        }
    }
    let obj = board.corners();
    let plane: Vec<[f64; 2]> = obj.iter().map(|p| [p.x, p.y]).collect();
    let hs: Vec<Matrix3<f64>> = views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            homography(&plane, v)
                .ok_or_else(|| CalibError::Solver(format!("view {i}: homography failed")))
        })
        .collect::<Result<_, _>>()?;
    let k0 = zhang_initial(&hs)?;
    let kinv = Matrix3::new(k0.fx, 0.0, k0.cx, 0.0, k0.fy, k0.cy, 0.0, 0.0, 1.0)
        .try_inverse()
        .expect("K invertible");
    let poses: Vec<Isometry3<f64>> = hs
        .iter()
        .map(|h| pose_from_homography(&(kinv * h)))
        .collect();
    let s0 = State {
        k: [k0.fx, k0.fy, k0.cx, k0.cy, 0.0, 0.0, 0.0, 0.0, 0.0],
        poses,
    };
    let n = views.len();
    let m = n * obj.len() * 2;
    let residual = |s: &State| -> DVector<f64> {
        let k = to_k(&s.k);
        let mut r = DVector::zeros(m);
        for (i, (p, v)) in s.poses.iter().zip(views).enumerate() {
            let ri = reprojection(&k, p, &obj, v);
            r.rows_mut(i * obj.len() * 2, ri.len()).copy_from(&ri);
        }
        r
    };
    let retract = |s: &State, d: &[f64]| -> State {
        let mut k = s.k;
        for j in 0..9 {
            k[j] += d[j];
        }
        let poses = s
            .poses
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let o = 9 + 6 * i;
                Isometry3::from_parts(
                    Translation3::from(
                        p.translation.vector + Vector3::new(d[o + 3], d[o + 4], d[o + 5]),
                    ),
                    p.rotation
                        * UnitQuaternion::from_scaled_axis(Vector3::new(d[o], d[o + 1], d[o + 2])),
                )
            })
            .collect();
        State { k, poses }
    };
    let lm = minimize(
        s0,
        9 + 6 * n,
        residual,
        retract,
        &LmOptions {
            max_iter: 200,
            loss: Loss::Squared,
            block: 2,
            h: 1e-7,
        },
    );
    let sd = lm.std_devs();
    let k = to_k(&lm.state.k);
    if !(k.fx > 0.0 && k.fy > 0.0) {
        return Err(CalibError::Solver("intrinsic refinement diverged".into()));
    }
    let mut view_rms_px = Vec::with_capacity(n);
    let mut total = 0.0;
    for (p, v) in lm.state.poses.iter().zip(views) {
        let r = reprojection(&k, p, &obj, v);
        total += r.norm_squared();
        view_rms_px.push((r.norm_squared() / obj.len() as f64).sqrt());
    }
    let mut std_devs = [0.0; 9];
    std_devs.copy_from_slice(&sd[0..9]);
    Ok(IntrinsicsResult {
        intrinsics: k,
        std_devs,
        poses: lm.state.poses,
        view_rms_px,
        rms_px: (total / (n * obj.len()) as f64).sqrt(),
    })
}
