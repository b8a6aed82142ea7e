//! Board corners in 3-D from a structured-light ordered cloud, and hand-eye from them.
//!
//! A corner's camera-frame point is the intersection of its viewing ray (through the sub-pixel
//! corner, undistorted) with a plane fitted to the cloud points of the board around it. The
//! plane fit averages the sensor's depth noise over hundreds of pixels, and the ray carries the
//! image's sub-pixel accuracy, which a nearest-pixel lookup in the cloud would lose.
//!
//! The hand-eye variant registers the board model onto each view's measured corners
//! (3-D–3-D, [`register_points`]) to get `T_camera_target` per view, solves a closed form on
//! those pose pairs, then refines `X` and `Y` jointly on all views' point residuals (metres).

use crate::handeye::{solve_pairs, HandEyeOptions, Method, PosePair, Setup};
use crate::lm::{minimize, LmOptions, Loss};
use crate::registration::register_points;
use crate::se3::retract;
use crate::synth::Board;
use crate::CalibError;
use cell_types::{Intrinsics, Pose};
use nalgebra::{DVector, Isometry3, Matrix3, Point3, Vector3};

/// Local plane fit settings.
#[derive(Clone, Copy, Debug)]
pub struct CloudCornerOptions {
    /// Half size (px) of the square window of cloud points around each corner.
    pub radius_px: usize,
    /// Fewer valid points than this in the window: the corner has no 3-D point.
    pub min_points: usize,
    /// Points farther from the first fit than this many RMS are dropped before the final fit.
    pub outlier_rms: f64,
}

impl Default for CloudCornerOptions {
    fn default() -> Self {
        CloudCornerOptions {
            radius_px: 20,
            min_points: 50,
            outlier_rms: 3.0,
        }
    }
}

/// A plane n·p = d (unit normal).
#[derive(Clone, Copy, Debug)]
struct Plane {
    n: Vector3<f64>,
    d: f64,
}

fn fit_plane(pts: &[Vector3<f64>]) -> Option<(Plane, f64)> {
    if pts.len() < 3 {
        return None;
    }
    let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in pts {
        cov += (p - c) * (p - c).transpose();
    }
    let e = cov.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    // A line of points (one row of pixels) does not define a plane.
    if e.eigenvalues[idx[1]] <= 1e-9 * e.eigenvalues[idx[2]].max(1e-300) {
        return None;
    }
    let n = e.eigenvectors.column(idx[0]).into_owned();
    let rms = (e.eigenvalues[idx[0]].max(0.0) / pts.len() as f64).sqrt();
    Some((Plane { n, d: n.dot(&c) }, rms))
}

/// Camera-frame 3-D point of each corner from an ordered cloud (`width × height`, row-major,
/// NaN where invalid, metres, in the camera frame of `k`). `None` where the window around a
/// corner holds too few valid points or the ray grazes the plane.
pub fn corner_points_from_cloud(
    k: &Intrinsics,
    width: usize,
    height: usize,
    cloud: &[[f32; 3]],
    corners: &[[f64; 2]],
    opts: &CloudCornerOptions,
) -> Result<Vec<Option<Vector3<f64>>>, CalibError> {
    if cloud.len() != width * height {
        return Err(CalibError::Input(format!(
            "cloud has {} points, {width}×{height} needs {}",
            cloud.len(),
            width * height
        )));
    }
    if let Some(i) = corners
        .iter()
        .position(|c| !(c[0].is_finite() && c[1].is_finite()))
    {
        return Err(CalibError::Input(format!("corner {i} is not finite")));
    }
    let r = opts.radius_px as i64;
    let mut out = Vec::with_capacity(corners.len());
    for c in corners {
        let (cu, cv) = (c[0].round() as i64, c[1].round() as i64);
        let mut pts = Vec::new();
        for v in (cv - r).max(0)..=(cv + r).min(height as i64 - 1) {
            for u in (cu - r).max(0)..=(cu + r).min(width as i64 - 1) {
                let p = cloud[v as usize * width + u as usize];
                if p.iter().all(|x| x.is_finite()) {
                    pts.push(Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                }
            }
        }
        if pts.len() < opts.min_points.max(3) {
            out.push(None);
            continue;
        }
        let Some((plane, rms)) = fit_plane(&pts) else {
            out.push(None);
            continue;
        };
        // One robust pass: drop points off the first plane (the board's edge, mixed pixels).
        let tol = (opts.outlier_rms * rms).max(1e-6);
        let kept: Vec<Vector3<f64>> = pts
            .into_iter()
            .filter(|p| (plane.n.dot(p) - plane.d).abs() <= tol)
            .collect();
        let plane = if kept.len() >= opts.min_points.max(3) {
            fit_plane(&kept).map(|p| p.0).unwrap_or(plane)
        } else {
            plane
        };
        let (x, y) = k.undistort_pixel(c[0], c[1]);
        let ray = Vector3::new(x, y, 1.0);
        let denom = plane.n.dot(&ray);
        // Grazing rays (> ~84° incidence) amplify depth noise beyond use.
        if denom.abs() < 0.1 * ray.norm() {
            out.push(None);
            continue;
        }
        let t = plane.d / denom;
        out.push((t > 0.0).then_some(ray * t));
    }
    Ok(out)
}

/// One robot pose with the board corners measured in 3-D (camera frame, board order; `None`
/// where a corner has no point).
#[derive(Clone, Debug)]
pub struct PointView {
    pub t_base_flange: Isometry3<f64>,
    pub points: Vec<Option<Vector3<f64>>>,
}

/// Result of the 3-D–3-D hand-eye.
#[derive(Clone, Debug)]
pub struct PointHandEye {
    /// `T_flange_camera` or `T_base_camera` (see `setup.camera_key()`).
    pub camera: Isometry3<f64>,
    /// `T_base_target` or `T_flange_target`.
    pub target: Isometry3<f64>,
    /// Per view `T_camera_target` from the registration.
    pub t_camera_target: Vec<Isometry3<f64>>,
    /// Per view RMS of the corner point residuals after the joint refinement (m).
    pub rms_m: Vec<f64>,
}

/// Hand-eye from 3-D corner points: per-view registration, `method`'s closed form on the
/// registered poses, then a joint Levenberg-Marquardt on the point residuals (Huber at 1 mm).
pub fn solve_point_views(
    setup: Setup,
    views: &[PointView],
    board: &Board,
    method: Method,
    opts: &HandEyeOptions,
) -> Result<PointHandEye, CalibError> {
    board.validate()?;
    if views.len() < 3 {
        return Err(CalibError::Input(format!(
            "hand-eye needs at least 3 views, got {}",
            views.len()
        )));
    }
    let model = board.corners();
    for (i, v) in views.iter().enumerate() {
        if v.points.len() != model.len() {
            return Err(CalibError::Input(format!(
                "view {i}: {} corner points, the {}x{} board has {}",
                v.points.len(),
                board.cols,
                board.rows,
                model.len()
            )));
        }
        if !v
            .t_base_flange
            .to_homogeneous()
            .iter()
            .all(|x| x.is_finite())
        {
            return Err(CalibError::Input(format!(
                "view {i}: T_base_flange is not finite"
            )));
        }
    }
    let mut pairs = Vec::new();
    let mut t_ct = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let (a, b): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = v
            .points
            .iter()
            .zip(&model)
            .filter_map(|(p, m)| p.map(|p| (p, *m)))
            .unzip();
        if a.len() < 4 {
            return Err(CalibError::NotFound(format!(
                "view {i}: only {} corners have a 3-D point (need 4)",
                a.len()
            )));
        }
        let t = register_points(&a, &b, None).map_err(|e| match e {
            CalibError::Degenerate(m) | CalibError::Input(m) => {
                CalibError::Degenerate(format!("view {i}: {m}"))
            }
            other => other,
        })?;
        t_ct.push(t);
        pairs.push(PosePair {
            t_base_flange: Pose(v.t_base_flange),
            t_camera_target: Pose(t),
        });
    }
    let init = solve_pairs(setup, &pairs, method, opts)?;
    let a: Vec<Isometry3<f64>> = views
        .iter()
        .map(|v| setup_a(setup, &v.t_base_flange))
        .collect();
    let residual = |s: &(Isometry3<f64>, Isometry3<f64>)| -> DVector<f64> {
        let mut r = Vec::new();
        for (ai, v) in a.iter().zip(views) {
            let c = s.0.inverse() * ai.inverse() * s.1;
            for (p, m) in v.points.iter().zip(&model) {
                if let Some(p) = p {
                    let e = c * Point3::from(*m) - Point3::from(*p);
                    r.extend_from_slice(&[e.x, e.y, e.z]);
                }
            }
        }
        DVector::from_vec(r)
    };
    let lm = minimize(
        (init.camera, init.target),
        12,
        residual,
        |s, d| (retract(&s.0, &d[..6]), retract(&s.1, &d[6..])),
        &LmOptions {
            max_iter: 100,
            loss: Loss::Huber(1e-3),
            block: 3,
            h: 1e-8,
        },
    );
    let (x, y) = lm.state;
    let rms_m = a
        .iter()
        .zip(views)
        .map(|(ai, v)| {
            let c = x.inverse() * ai.inverse() * y;
            let (s, n) = v
                .points
                .iter()
                .zip(&model)
                .filter_map(|(p, m)| {
                    p.map(|p| (c * Point3::from(*m) - Point3::from(p)).norm_squared())
                })
                .fold((0.0, 0usize), |acc, e| (acc.0 + e, acc.1 + 1));
            (s / n.max(1) as f64).sqrt()
        })
        .collect();
    Ok(PointHandEye {
        camera: x,
        target: y,
        t_camera_target: t_ct,
        rms_m,
    })
}

fn setup_a(setup: Setup, t_base_flange: &Isometry3<f64>) -> Isometry3<f64> {
    match setup {
        Setup::EyeInHand => *t_base_flange,
        Setup::EyeToHand => t_base_flange.inverse(),
    }
}
