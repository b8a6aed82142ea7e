//! Camera pose from 2D-3D correspondences: planar homography (Zhang) or DLT initialisation,
//! Levenberg-Marquardt on the reprojection error with OpenCV's distortion model, and RANSAC.

use crate::lm::{minimize, LmOptions, Loss};
use crate::se3::{iso, null_vectors, project_to_so3};
use crate::CalibError;
use cell_types::Intrinsics;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3,
};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A PnP solution.
#[derive(Clone, Debug)]
pub struct PnpResult {
    /// `T_camera_target`: maps the object (target) points into the camera frame.
    pub t_camera_target: Isometry3<f64>,
    /// RMS reprojection error over the inliers (px).
    pub rms_px: f64,
    /// Indices of the correspondences used.
    pub inliers: Vec<usize>,
}

/// Pixel residuals of a pose (2 per point).
pub fn reprojection(
    k: &Intrinsics,
    pose: &Isometry3<f64>,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
) -> DVector<f64> {
    let mut r = DVector::zeros(2 * obj.len());
    for (i, (p, uv)) in obj.iter().zip(px).enumerate() {
        let q = pose * Point3::from(*p);
        match k.project([q.x, q.y, q.z]) {
            Some(pr) => {
                r[2 * i] = pr[0] - uv[0];
                r[2 * i + 1] = pr[1] - uv[1];
            }
            None => {
                r[2 * i] = 1e4;
                r[2 * i + 1] = 1e4;
            }
        }
    }
    r
}

/// Homography `H` with `x ~ H [X, Y, 1]` (normalised DLT, least squares over all points).
pub fn homography(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    if src.len() < 4 || src.len() != dst.len() {
        return None;
    }
    let norm = |pts: &[[f64; 2]]| -> Matrix3<f64> {
        let n = pts.len() as f64;
        let (mx, my) = pts
            .iter()
            .fold((0.0, 0.0), |a, p| (a.0 + p[0] / n, a.1 + p[1] / n));
        let d = pts
            .iter()
            .map(|p| ((p[0] - mx).powi(2) + (p[1] - my).powi(2)).sqrt())
            .sum::<f64>()
            / n;
        let s = if d > 1e-300 {
            std::f64::consts::SQRT_2 / d
        } else {
            1.0
        };
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let ts = norm(src);
    let td = norm(dst);
    let mut a = DMatrix::zeros(2 * src.len(), 9);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let p = ts * Vector3::new(s[0], s[1], 1.0);
        let q = td * Vector3::new(d[0], d[1], 1.0);
        let (x, y) = (p.x / p.z, p.y / p.z);
        let (u, v) = (q.x / q.z, q.y / q.z);
        let row1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let row2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for j in 0..9 {
            a[(2 * i, j)] = row1[j];
            a[(2 * i + 1, j)] = row2[j];
        }
    }
    let h = &null_vectors(&a, 1)[0];
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = td.try_inverse()? * hn * ts;
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(h / h[(2, 2)])
}

/// Pose of a plane (z = 0) from the homography between plane (X, Y) and normalised image points.
pub fn pose_from_homography(h: &Matrix3<f64>) -> Isometry3<f64> {
    let h1 = h.column(0).into_owned();
    let h2 = h.column(1).into_owned();
    let h3 = h.column(2).into_owned();
    let mut lambda = 2.0 / (h1.norm() + h2.norm());
    if h3.z * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = h1 * lambda;
    let r2 = h2 * lambda;
    let r3 = r1.cross(&r2);
    let r = project_to_so3(&Matrix3::from_columns(&[r1, r2, r3]));
    iso(&r, &(h3 * lambda))
}

/// How the initial pose is found before Levenberg-Marquardt (and inside RANSAC).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PnpMethod {
    /// Homography (Zhang) for planar objects with z = 0, DLT otherwise (≥ 6 points).
    #[default]
    Linear,
    /// EPnP (Lepetit et al.), planar or not.
    Epnp,
    /// SQPnP (Terzakis & Lourakis), planar or not.
    Sqpnp,
}

impl PnpMethod {
    pub fn parse(s: &str) -> Option<PnpMethod> {
        match s.to_ascii_lowercase().as_str() {
            "linear" | "dlt" | "homography" => Some(PnpMethod::Linear),
            "epnp" => Some(PnpMethod::Epnp),
            "sqpnp" => Some(PnpMethod::Sqpnp),
            _ => None,
        }
    }

    /// Points a minimal RANSAC sample holds.
    pub fn minimal_points(&self, planar: bool) -> usize {
        match (self, planar) {
            (PnpMethod::Linear, false) => 6,
            _ => 4,
        }
    }

    /// A RANSAC sample's pose: [`Self::initial_pose`], with SQPnP trying fewer starts
    /// (see [`crate::sqpnp::sqpnp_starts`]).
    fn sample_pose(&self, obj: &[Vector3<f64>], norm: &[[f64; 2]]) -> Option<Isometry3<f64>> {
        match self {
            PnpMethod::Sqpnp => crate::sqpnp::sqpnp_starts(obj, norm, false).ok(),
            _ => self.initial_pose(obj, norm),
        }
    }

    /// Initial pose from undistorted normalised image coordinates, no refinement.
    pub fn initial_pose(&self, obj: &[Vector3<f64>], norm: &[[f64; 2]]) -> Option<Isometry3<f64>> {
        match self {
            PnpMethod::Linear => initial_pose(obj, norm),
            PnpMethod::Epnp => crate::epnp::epnp(obj, norm).ok(),
            PnpMethod::Sqpnp => crate::sqpnp::sqpnp(obj, norm).ok(),
        }
    }
}

/// Initial pose from correspondences in undistorted normalised coordinates: homography for planar
/// objects (all z = 0), DLT otherwise (≥ 6 points).
fn initial_pose(obj: &[Vector3<f64>], norm: &[[f64; 2]]) -> Option<Isometry3<f64>> {
    let planar = obj.iter().all(|p| p.z.abs() < 1e-12);
    if planar {
        let src: Vec<[f64; 2]> = obj.iter().map(|p| [p.x, p.y]).collect();
        return homography(&src, norm).map(|h| pose_from_homography(&h));
    }
    if obj.len() < 6 {
        return None;
    }
    let mut a = DMatrix::zeros(2 * obj.len(), 12);
    for (i, (p, q)) in obj.iter().zip(norm).enumerate() {
        let x = [p.x, p.y, p.z, 1.0];
        for j in 0..4 {
            a[(2 * i, j)] = x[j];
            a[(2 * i, 8 + j)] = -q[0] * x[j];
            a[(2 * i + 1, 4 + j)] = x[j];
            a[(2 * i + 1, 8 + j)] = -q[1] * x[j];
        }
    }
    let v = &null_vectors(&a, 1)[0];
    let m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    let t = Vector3::new(v[3], v[7], v[11]);
    let svd = m.svd(false, false);
    let mut s = 1.0 / (svd.singular_values.sum() / 3.0);
    if m.determinant() < 0.0 {
        s = -s;
    }
    let r = project_to_so3(&(m * s));
    Some(iso(&r, &(t * s)))
}

fn retract(p: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    let w = Vector3::new(d[0], d[1], d[2]);
    Isometry3::from_parts(
        Translation3::from(p.translation.vector + Vector3::new(d[3], d[4], d[5])),
        p.rotation * UnitQuaternion::from_scaled_axis(w),
    )
}

/// Levenberg-Marquardt refinement of a pose on the pixel reprojection error.
pub fn refine_pose(
    k: &Intrinsics,
    pose: Isometry3<f64>,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
    loss: Loss,
) -> Isometry3<f64> {
    let opts = LmOptions {
        max_iter: 50,
        loss,
        block: 2,
        h: 1e-7,
    };
    minimize(pose, 6, |p| reprojection(k, p, obj, px), retract, &opts).state
}

fn rms(r: &DVector<f64>) -> f64 {
    (r.norm_squared() / (r.len() / 2).max(1) as f64).sqrt()
}

fn check_input(obj: &[Vector3<f64>], px: &[[f64; 2]]) -> Result<(), CalibError> {
    if obj.len() != px.len() {
        return Err(CalibError::Input(format!(
            "{} object points but {} image points",
            obj.len(),
            px.len()
        )));
    }
    if obj.len() < 4 {
        return Err(CalibError::Input(format!(
            "PnP needs at least 4 points, got {}",
            obj.len()
        )));
    }
    if let Some(i) = px
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(CalibError::Input(format!("image point {i} is not finite")));
    }
    if let Some(i) = obj.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(CalibError::Input(format!("object point {i} is not finite")));
    }
    Ok(())
}

/// PnP on all correspondences (linear initialisation, see [`solve_pnp_with`]).
pub fn solve_pnp(
    k: &Intrinsics,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
) -> Result<PnpResult, CalibError> {
    solve_pnp_with(k, obj, px, PnpMethod::Linear)
}

/// PnP on all correspondences: `method`'s initial pose, then Levenberg-Marquardt on the pixel
/// reprojection error (distortion included).
pub fn solve_pnp_with(
    k: &Intrinsics,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
    method: PnpMethod,
) -> Result<PnpResult, CalibError> {
    check_input(obj, px)?;
    let norm: Vec<[f64; 2]> = px
        .iter()
        .map(|p| {
            let (x, y) = k.undistort_pixel(p[0], p[1]);
            [x, y]
        })
        .collect();
    let init = method.initial_pose(obj, &norm).ok_or_else(|| {
        CalibError::Solver(format!(
            "PnP initialisation ({method:?}) failed (points collinear?)"
        ))
    })?;
    let pose = refine_pose(k, init, obj, px, Loss::Squared);
    let r = reprojection(k, &pose, obj, px);
    Ok(PnpResult {
        t_camera_target: pose,
        rms_px: rms(&r),
        inliers: (0..obj.len()).collect(),
    })
}

/// PnP with RANSAC over points (minimal sets of 4 for planar objects, 6 otherwise); inliers
/// reproject within `threshold_px`. Linear initialisation, see [`solve_pnp_ransac_with`].
pub fn solve_pnp_ransac(
    k: &Intrinsics,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
    threshold_px: f64,
    iterations: usize,
    seed: u64,
) -> Result<PnpResult, CalibError> {
    solve_pnp_ransac_with(
        k,
        obj,
        px,
        threshold_px,
        iterations,
        seed,
        PnpMethod::Linear,
    )
}

/// PnP with RANSAC over points: minimal samples solved by `method`
/// ([`PnpMethod::minimal_points`]), the consensus refit by `method` and Levenberg-Marquardt
/// with a Huber loss; inliers reproject within `threshold_px`. Stops early once a sample of
/// inliers only has been drawn with 99.9 % probability ([`PnpRansac`]).
pub fn solve_pnp_ransac_with(
    k: &Intrinsics,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
    threshold_px: f64,
    iterations: usize,
    seed: u64,
    method: PnpMethod,
) -> Result<PnpResult, CalibError> {
    let opts = PnpRansac {
        threshold_px,
        max_iterations: iterations,
        seed,
        ..PnpRansac::default()
    };
    solve_pnp_ransac_opts(k, obj, px, &opts, method)
}

/// RANSAC settings for [`solve_pnp_ransac_opts`].
#[derive(Clone, Debug)]
pub struct PnpRansac {
    /// A correspondence is an inlier when it reprojects within this many pixels.
    pub threshold_px: f64,
    /// At most this many samples.
    pub max_iterations: usize,
    /// Stop once the best consensus so far says a sample of inliers only has been drawn
    /// with this probability (the usual adaptive stopping rule, N = log(1 − p) / log(1 − wᵐ)
    /// for inlier ratio w and sample size m); 1 draws `max_iterations` unless every point
    /// agrees.
    pub confidence: f64,
    /// Points per sample; None: the method's minimum ([`PnpMethod::minimal_points`]). A
    /// larger sample costs more draws but averages the noise of regressed correspondences,
    /// and SQPnP is cheaper from six points than from four (fewer starts in Ω's null space).
    pub sample_size: Option<usize>,
    /// Seed of the sampling.
    pub seed: u64,
}

impl Default for PnpRansac {
    fn default() -> Self {
        PnpRansac {
            threshold_px: 2.0,
            max_iterations: 200,
            confidence: 0.999,
            sample_size: None,
            seed: 1,
        }
    }
}

/// Samples needed to draw one of inliers only with probability `confidence`, given the
/// inlier ratio `w` and sample size `m`.
fn ransac_samples_needed(confidence: f64, w: f64, m: usize) -> f64 {
    let all_inliers = w.powi(m as i32);
    if all_inliers >= 1.0 {
        return 1.0;
    }
    if all_inliers <= 0.0 || confidence >= 1.0 {
        return f64::INFINITY;
    }
    (1.0 - confidence).ln() / (1.0 - all_inliers).ln()
}

/// PnP with RANSAC over points, `opts` its settings (see [`solve_pnp_ransac_with`]).
pub fn solve_pnp_ransac_opts(
    k: &Intrinsics,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
    opts: &PnpRansac,
    method: PnpMethod,
) -> Result<PnpResult, CalibError> {
    let threshold_px = opts.threshold_px;
    check_input(obj, px)?;
    if !(threshold_px.is_finite() && threshold_px > 0.0) {
        return Err(CalibError::Input(format!(
            "RANSAC threshold must be a positive number of pixels, got {threshold_px}"
        )));
    }
    if !(opts.confidence > 0.0 && opts.confidence <= 1.0) {
        return Err(CalibError::Input(format!(
            "RANSAC confidence must be in (0, 1], got {}",
            opts.confidence
        )));
    }
    let norm: Vec<[f64; 2]> = px
        .iter()
        .map(|p| {
            let (x, y) = k.undistort_pixel(p[0], p[1]);
            [x, y]
        })
        .collect();
    let planar = obj.iter().all(|p| p.z.abs() < 1e-12);
    let minimal = method.minimal_points(planar);
    let m = opts.sample_size.unwrap_or(minimal);
    if m < minimal || m > obj.len() {
        return Err(CalibError::Input(format!(
            "RANSAC sample of {m} points: {method:?} needs at least {minimal}, and there are {}",
            obj.len()
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut best: Vec<usize> = Vec::new();
    let mut needed = f64::INFINITY;
    for drawn in 0..opts.max_iterations.max(1) {
        if drawn as f64 >= needed {
            break;
        }
        let idx = sample(&mut rng, obj.len(), m).into_vec();
        let o: Vec<Vector3<f64>> = idx.iter().map(|&i| obj[i]).collect();
        let n: Vec<[f64; 2]> = idx.iter().map(|&i| norm[i]).collect();
        let Some(pose) = method.sample_pose(&o, &n) else {
            continue;
        };
        let r = reprojection(k, &pose, obj, px);
        let inl: Vec<usize> = (0..obj.len())
            .filter(|&i| (r[2 * i].powi(2) + r[2 * i + 1].powi(2)).sqrt() < threshold_px)
            .collect();
        if inl.len() > best.len() {
            best = inl;
            if best.len() == obj.len() {
                break;
            }
            let w = best.len() as f64 / obj.len() as f64;
            needed = ransac_samples_needed(opts.confidence, w, m);
        }
    }
    if best.len() < minimal {
        return Err(CalibError::Solver(format!(
            "PnP RANSAC: no consensus within {threshold_px} px"
        )));
    }
    // Refit on the consensus, then re-collect inliers once.
    let mut inl = best;
    let mut pose = Isometry3::identity();
    for _ in 0..2 {
        let o: Vec<Vector3<f64>> = inl.iter().map(|&i| obj[i]).collect();
        let p: Vec<[f64; 2]> = inl.iter().map(|&i| px[i]).collect();
        let n: Vec<[f64; 2]> = inl.iter().map(|&i| norm[i]).collect();
        let init = method
            .initial_pose(&o, &n)
            .ok_or_else(|| CalibError::Solver("PnP refit failed".into()))?;
        pose = refine_pose(k, init, &o, &p, Loss::Huber(threshold_px / 2.0));
        let r = reprojection(k, &pose, obj, px);
        inl = (0..obj.len())
            .filter(|&i| (r[2 * i].powi(2) + r[2 * i + 1].powi(2)).sqrt() < threshold_px)
            .collect();
        if inl.len() < minimal {
            return Err(CalibError::Solver(
                "PnP RANSAC: consensus lost on refit".into(),
            ));
        }
    }
    let o: Vec<Vector3<f64>> = inl.iter().map(|&i| obj[i]).collect();
    let p: Vec<[f64; 2]> = inl.iter().map(|&i| px[i]).collect();
    let r = reprojection(k, &pose, &o, &p);
    Ok(PnpResult {
        t_camera_target: pose,
        rms_px: rms(&r),
        inliers: inl,
    })
}

#[cfg(test)]
mod tests {
    use super::ransac_samples_needed;

    #[test]
    fn samples_needed_follow_the_stopping_rule() {
        // Half inliers, samples of 4, 99 %: ln 0.01 / ln(15/16) = 71.36.
        assert!((ransac_samples_needed(0.99, 0.5, 4) - 71.36).abs() < 0.01);
        // Larger samples need more draws for the same ratio.
        assert!(ransac_samples_needed(0.999, 0.7, 6) > ransac_samples_needed(0.999, 0.7, 4));
        assert_eq!(ransac_samples_needed(0.999, 1.0, 6), 1.0);
        assert_eq!(ransac_samples_needed(0.999, 0.0, 6), f64::INFINITY);
        assert_eq!(ransac_samples_needed(1.0, 0.9, 6), f64::INFINITY);
    }
}
