//! Views mode: hand-eye from target observations (corner pixels per robot pose).
//!
//! Pipeline: PnP per view (RANSAC over corners) → closed-form hand-eye → RANSAC over views →
//! joint Levenberg-Marquardt over `X`, `Y` (and optionally the intrinsics) minimising the robust
//! (Huber) reprojection error of every corner of every inlier view → per-parameter standard
//! deviations from the Jacobian at the optimum and per-view residuals (mm, deg, px).
//!
//! Model: `T_camera_target_i = X⁻¹ · a_i⁻¹ · Y` with `a_i`, `X`, `Y` as in [`crate::handeye`].

use crate::handeye::{check_degeneracy, solve_generic, HandEyeOptions, Method, Setup};
use crate::lm::{minimize, LmOptions, Loss};
use crate::pnp::{reprojection, solve_pnp_ransac};
use crate::se3::pose_error;
use crate::synth::Board;
use crate::CalibError;
use cell_types::{Intrinsics, Pose};
use nalgebra::{DVector, Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One robot pose with the board corners seen there (DESIGN §5 order, px).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct View {
    #[serde(rename = "T_base_flange")]
    pub t_base_flange: Pose,
    pub corners: Vec<[f64; 2]>,
}

#[derive(Clone, Debug)]
pub struct RefineOptions {
    /// Closed form used for the initial estimate.
    pub init_method: Method,
    /// Robust loss on each corner's reprojection error.
    pub loss: Loss,
    /// Also refine fx, fy, cx, cy, k1, k2, p1, p2, k3.
    pub refine_intrinsics: bool,
    /// A view is an inlier when its RMS reprojection error is below this (px).
    pub view_threshold_px: f64,
    /// RANSAC samples over views (3 views each).
    pub ransac_iterations: usize,
    pub handeye: HandEyeOptions,
    pub seed: u64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            init_method: Method::Park,
            loss: Loss::Huber(1.0),
            refine_intrinsics: false,
            view_threshold_px: 3.0,
            ransac_iterations: 200,
            handeye: HandEyeOptions::default(),
            seed: 1,
        }
    }
}

/// Per-view residual: the predicted `T_camera_target` against the view's own PnP pose, and the
/// reprojection error of its corners.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ViewResidual {
    pub view: usize,
    pub inlier: bool,
    pub mm: f64,
    pub deg: f64,
    pub rms_px: f64,
    pub max_px: f64,
}

/// Standard deviations: rotation about the transform's own axes (rad, right perturbation) and
/// translation along the parent frame's axes (m).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PoseStd {
    pub rotation_rad: [f64; 3],
    pub translation_m: [f64; 3],
}

#[derive(Clone, Debug)]
pub struct RefineResult {
    pub setup: Setup,
    /// `T_flange_camera` or `T_base_camera` (`setup.camera_key()`).
    pub camera: Isometry3<f64>,
    /// `T_base_target` or `T_flange_target` (`setup.target_key()`).
    pub target: Isometry3<f64>,
    pub intrinsics: Intrinsics,
    pub camera_std: PoseStd,
    pub target_std: PoseStd,
    /// fx, fy, cx, cy, k1, k2, p1, p2, k3 standard deviations when refined.
    pub intrinsics_std: Option<[f64; 9]>,
    pub residuals: Vec<ViewResidual>,
    /// RMS reprojection error over the inlier views (px).
    pub rms_px: f64,
    /// The closed-form initial estimate.
    pub initial: (Isometry3<f64>, Isometry3<f64>),
    /// Per-view PnP poses (`T_camera_target`).
    pub pnp: Vec<Isometry3<f64>>,
}

#[derive(Clone)]
struct State {
    x: Isometry3<f64>,
    y: Isometry3<f64>,
    k: Intrinsics,
}

fn retract_pose(p: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(p.translation.vector + Vector3::new(d[3], d[4], d[5])),
        p.rotation * UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])),
    )
}

fn retract_state(s: &State, d: &[f64]) -> State {
    let mut k = s.k.clone();
    if d.len() > 12 {
        k.fx += d[12];
        k.fy += d[13];
        k.cx += d[14];
        k.cy += d[15];
        for j in 0..5 {
            k.distortion[j] += d[16 + j] * 1e-3;
        }
    }
    State {
        x: retract_pose(&s.x, &d[0..6]),
        y: retract_pose(&s.y, &d[6..12]),
        k,
    }
}

/// Validate the views against the board.
pub fn validate_views(views: &[View], board: &Board) -> Result<(), CalibError> {
    board.validate()?;
    if views.len() < 3 {
        return Err(CalibError::Input(format!(
            "views: {} given, at least 3 views are needed (better 10-20, tilted about two axes)",
            views.len()
        )));
    }
    for (i, v) in views.iter().enumerate() {
        if v.corners.len() != board.len() {
            return Err(CalibError::Input(format!(
                "views[{i}].corners: {} corners, but the {}x{} board has {}",
                v.corners.len(),
                board.cols,
                board.rows,
                board.len()
            )));
        }
        if let Some(k) = v
            .corners
            .iter()
            .position(|c| !(c[0].is_finite() && c[1].is_finite()))
        {
            return Err(CalibError::Input(format!(
                "views[{i}].corners[{k}]: not finite"
            )));
        }
        let p = &v.t_base_flange;
        if !(p.translation().iter().all(|x| x.is_finite())
            && p.quaternion_xyzw().iter().all(|x| x.is_finite()))
        {
            return Err(CalibError::Input(format!(
                "views[{i}].T_base_flange: pose is not finite"
            )));
        }
    }
    Ok(())
}

fn predicted(a: &Isometry3<f64>, x: &Isometry3<f64>, y: &Isometry3<f64>) -> Isometry3<f64> {
    x.inverse() * a.inverse() * y
}

fn view_rms(
    k: &Intrinsics,
    c: &Isometry3<f64>,
    obj: &[Vector3<f64>],
    px: &[[f64; 2]],
) -> (f64, f64) {
    let r = reprojection(k, c, obj, px);
    let n = obj.len();
    let mut max: f64 = 0.0;
    for i in 0..n {
        max = max.max((r[2 * i].powi(2) + r[2 * i + 1].powi(2)).sqrt());
    }
    ((r.norm_squared() / n as f64).sqrt(), max)
}

/// Solve hand-eye from views of the board.
pub fn solve_views(
    setup: Setup,
    views: &[View],
    board: &Board,
    intrinsics: &Intrinsics,
    opts: &RefineOptions,
) -> Result<RefineResult, CalibError> {
    validate_views(views, board)?;
    let obj = board.corners();
    let a: Vec<Isometry3<f64>> = views
        .iter()
        .map(|v| setup.a(v.t_base_flange.iso()))
        .collect();
    check_degeneracy(&a, setup, &opts.handeye)?;
    let mut pnp = Vec::with_capacity(views.len());
    for (i, v) in views.iter().enumerate() {
        let r = solve_pnp_ransac(intrinsics, &obj, &v.corners, 5.0, 100, opts.seed + i as u64)
            .map_err(|e| CalibError::Solver(format!("views[{i}]: {e}")))?;
        pnp.push(r.t_camera_target);
    }
    let n = views.len();
    // RANSAC over views: closed form from 3 views, consensus by per-view RMS reprojection.
    let score = |x: &Isometry3<f64>, y: &Isometry3<f64>| -> Vec<usize> {
        (0..n)
            .filter(|&i| {
                view_rms(intrinsics, &predicted(&a[i], x, y), &obj, &views[i].corners).0
                    < opts.view_threshold_px
            })
            .collect()
    };
    let full = solve_generic(setup, &a, &pnp, opts.init_method, &opts.handeye)?;
    let mut best_inl = score(&full.camera, &full.target);
    let mut best = (full.camera, full.target);
    if best_inl.len() < n && n > 3 {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        for _ in 0..opts.ransac_iterations {
            let idx = sample(&mut rng, n, 3).into_vec();
            let sa: Vec<Isometry3<f64>> = idx.iter().map(|&i| a[i]).collect();
            let sc: Vec<Isometry3<f64>> = idx.iter().map(|&i| pnp[i]).collect();
            let Ok(sol) = solve_generic(setup, &sa, &sc, opts.init_method, &opts.handeye) else {
                continue;
            };
            let inl = score(&sol.camera, &sol.target);
            if inl.len() > best_inl.len() {
                best_inl = inl;
                best = (sol.camera, sol.target);
            }
        }
        if best_inl.len() >= 3 {
            let sa: Vec<Isometry3<f64>> = best_inl.iter().map(|&i| a[i]).collect();
            let sc: Vec<Isometry3<f64>> = best_inl.iter().map(|&i| pnp[i]).collect();
            if let Ok(sol) = solve_generic(setup, &sa, &sc, opts.init_method, &opts.handeye) {
                best = (sol.camera, sol.target);
            }
        }
    }
    if best_inl.len() < 3 {
        // No consensus at the threshold: keep every view and let the robust loss decide.
        best_inl = (0..n).collect();
    }
    let initial = best;
    let dim = if opts.refine_intrinsics { 21 } else { 12 };
    let mut inliers = best_inl;
    let mut state = State {
        x: initial.0,
        y: initial.1,
        k: intrinsics.clone(),
    };
    let mut result = None;
    for _round in 0..3 {
        let ia: Vec<Isometry3<f64>> = inliers.iter().map(|&i| a[i]).collect();
        let ipx: Vec<&Vec<[f64; 2]>> = inliers.iter().map(|&i| &views[i].corners).collect();
        let m = ipx.len() * obj.len() * 2;
        let residual = |s: &State| -> DVector<f64> {
            let mut r = DVector::zeros(m);
            let mut off = 0;
            for (ai, px) in ia.iter().zip(&ipx) {
                let ri = reprojection(&s.k, &predicted(ai, &s.x, &s.y), &obj, px);
                r.rows_mut(off, ri.len()).copy_from(&ri);
                off += ri.len();
            }
            r
        };
        let lm = minimize(
            state.clone(),
            dim,
            residual,
            retract_state,
            &LmOptions {
                max_iter: 100,
                loss: opts.loss,
                block: 2,
                h: 1e-7,
            },
        );
        state = lm.state.clone();
        let new_inl: Vec<usize> = (0..n)
            .filter(|&i| {
                view_rms(
                    &state.k,
                    &predicted(&a[i], &state.x, &state.y),
                    &obj,
                    &views[i].corners,
                )
                .0 < opts.view_threshold_px
            })
            .collect();
        let stable = new_inl == inliers || new_inl.len() < 3;
        result = Some(lm);
        if stable {
            break;
        }
        inliers = new_inl;
    }
    let lm = result.expect("at least one round");
    if state.k.fx <= 0.0 || state.k.fy <= 0.0 {
        return Err(CalibError::Solver(
            "refinement diverged (non-positive focal length)".into(),
        ));
    }
    let sd = lm.std_devs();
    let pstd = |o: usize| PoseStd {
        rotation_rad: [sd[o], sd[o + 1], sd[o + 2]],
        translation_m: [sd[o + 3], sd[o + 4], sd[o + 5]],
    };
    let intrinsics_std = if opts.refine_intrinsics {
        let mut v = [0.0; 9];
        for j in 0..9 {
            v[j] = sd[12 + j] * if j >= 4 { 1e-3 } else { 1.0 };
        }
        Some(v)
    } else {
        None
    };
    let mut residuals = Vec::with_capacity(n);
    let mut sum = 0.0;
    let mut cnt = 0usize;
    for i in 0..n {
        let c = predicted(&a[i], &state.x, &state.y);
        let (rms, max) = view_rms(&state.k, &c, &obj, &views[i].corners);
        let (t, r) = pose_error(&c, &pnp[i]);
        let inlier = inliers.contains(&i);
        if inlier {
            sum += rms * rms * obj.len() as f64;
            cnt += obj.len();
        }
        residuals.push(ViewResidual {
            view: i,
            inlier,
            mm: t * 1e3,
            deg: r.to_degrees(),
            rms_px: rms,
            max_px: max,
        });
    }
    Ok(RefineResult {
        setup,
        camera: state.x,
        target: state.y,
        intrinsics: state.k,
        camera_std: pstd(0),
        target_std: pstd(6),
        intrinsics_std,
        residuals,
        rms_px: (sum / cnt.max(1) as f64).sqrt(),
        initial,
        pnp,
    })
}

/// Result of the nonlinear refinement of pose pairs.
#[derive(Clone, Debug)]
pub struct PairRefineResult {
    pub camera: Isometry3<f64>,
    pub target: Isometry3<f64>,
    pub camera_std: PoseStd,
    pub target_std: PoseStd,
}

/// Nonlinear refinement of `X`, `Y` on pose pairs: minimises Σ ρ(‖log(ĉ_i c_i⁻¹)‖²), ĉ_i = X⁻¹ a_i⁻¹ Y the predicted `T_camera_target`, with
/// rotations in units of 1 mrad and translations in units of 1 mm (Huber at 3 units), from a
/// closed-form start.
pub fn refine_pairs(
    setup: Setup,
    pairs: &[crate::handeye::PosePair],
    init: (&Isometry3<f64>, &Isometry3<f64>),
) -> PairRefineResult {
    let a: Vec<Isometry3<f64>> = pairs
        .iter()
        .map(|p| setup.a(p.t_base_flange.iso()))
        .collect();
    let c: Vec<Isometry3<f64>> = pairs.iter().map(|p| *p.t_camera_target.iso()).collect();
    let residual = |s: &State| -> DVector<f64> {
        let mut r = DVector::zeros(6 * a.len());
        for i in 0..a.len() {
            // Error of the predicted target pose in the camera frame (where the pose noise lives).
            let e = predicted(&a[i], &s.x, &s.y) * c[i].inverse();
            let w = e.rotation.scaled_axis() * 1e3;
            let t = e.translation.vector * 1e3;
            r.rows_mut(6 * i, 6)
                .copy_from_slice(&[w.x, w.y, w.z, t.x, t.y, t.z]);
        }
        r
    };
    let s0 = State {
        x: *init.0,
        y: *init.1,
        k: Intrinsics::pinhole(1.0, 1.0, 0.0, 0.0),
    };
    let lm = minimize(
        s0,
        12,
        residual,
        retract_state,
        &LmOptions {
            max_iter: 100,
            loss: Loss::Huber(3.0),
            block: 6,
            h: 1e-8,
        },
    );
    let sd = lm.std_devs();
    let pstd = |o: usize| PoseStd {
        rotation_rad: [sd[o], sd[o + 1], sd[o + 2]],
        translation_m: [sd[o + 3], sd[o + 4], sd[o + 5]],
    };
    PairRefineResult {
        camera: lm.state.x,
        target: lm.state.y,
        camera_std: pstd(0),
        target_std: pstd(6),
    }
}
