//! The executor: for each planned view move (joint motion), wait until the robot is at rest,
//! capture, detect the board; then solve hand-eye (joint reprojection refinement) on most views
//! and verify it on the held-back ones.

use super::plan::PlannedView;
use anyhow::{bail, Context};
use calib::detect::{detect_checkerboard, Gray};
use calib::pnp::{solve_pnp_with, PnpMethod};
use calib::refine::{solve_views, RefineOptions, View};
use calib::synth::Board;
use calib::Setup;
use cell_types::Pose;
use drivers::sensor::{Frame, Image, Sensor};
use nalgebra::{Isometry3, Point3};
use serde_json::{json, Value};
use std::time::{Duration, SystemTime};

/// The robot as the routine needs it: a joint motion and a wait until it has settled.
pub trait Motion {
    /// Start a joint-space motion to `q` (rad).
    fn move_j(&mut self, q: &[f64]) -> anyhow::Result<()>;
    /// Block until the motion is done and the arm has settled; return the actual joints.
    fn wait_settled(&mut self) -> anyhow::Result<Vec<f64>>;
}

/// Progress, reported once per event.
#[derive(Clone, Debug)]
pub enum Progress {
    Moving {
        view: usize,
        of: usize,
    },
    Captured {
        view: usize,
        of: usize,
        corners: usize,
    },
    Skipped {
        view: usize,
        of: usize,
        reason: String,
    },
    Solved {
        views: usize,
        rms_px: f64,
    },
    Verified {
        views: usize,
        rms_px: f64,
        max_mm: f64,
        max_deg: f64,
    },
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Progress::Moving { view, of } => write!(f, "view {}/{of}: moving", view + 1),
            Progress::Captured { view, of, corners } => {
                write!(f, "view {}/{of}: captured, {corners} corners", view + 1)
            }
            Progress::Skipped { view, of, reason } => {
                write!(f, "view {}/{of}: skipped: {reason}", view + 1)
            }
            Progress::Solved { views, rms_px } => {
                write!(f, "solved on {views} views: {rms_px:.3} px RMS")
            }
            Progress::Verified { views, rms_px, max_mm, max_deg } => write!(
                f,
                "verified on {views} held-back views: {rms_px:.3} px RMS, worst {max_mm:.3} mm / {max_deg:.4}°"
            ),
        }
    }
}

/// Routine settings.
#[derive(Clone, Debug)]
pub struct RoutineOptions {
    pub setup: Setup,
    pub board: Board,
    /// Every `holdout_every`-th successful view (1-based) is held back for verification.
    pub holdout_every: usize,
    pub capture_timeout: Duration,
    /// Names written into the calibration file.
    pub robot_id: String,
    pub sensor_name: String,
}

/// Intensity image of a frame as the detector's grey image.
pub fn gray_of(img: &Image) -> anyhow::Result<Gray> {
    img.check()
        .map_err(|e| anyhow::anyhow!("captured image: {e}"))?;
    let (w, h) = (img.width as usize, img.height as usize);
    let mut g = Gray::new(w, h);
    for i in 0..w * h {
        let v = match img.channels {
            1 => img.data[i] as f32,
            _ => {
                let p = &img.data[3 * i..3 * i + 3];
                0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
            }
        };
        g.data[i] = v / 255.0;
    }
    Ok(g)
}

fn block_on<F: std::future::Future>(f: F) -> anyhow::Result<F::Output> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the capture runtime")?;
    Ok(rt.block_on(f))
}

/// RFC 3339 UTC time stamp (seconds), from the civil-from-days algorithm (no date crate in the
/// workspace).
pub fn utc_stamp(t: SystemTime) -> String {
    let secs = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// Run the routine over `plan`; `fk` maps actual joints to `T_base_flange`. Returns the
/// calibration document (see [`super::record`]).
pub fn execute(
    motion: &mut dyn Motion,
    sensor: &mut dyn Sensor,
    fk: &dyn Fn(&[f64]) -> anyhow::Result<Isometry3<f64>>,
    plan: &[PlannedView],
    opts: &RoutineOptions,
    progress: &mut dyn FnMut(&Progress),
) -> anyhow::Result<Value> {
    opts.board.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = plan.len();
    let k = sensor.intrinsics();
    let mut views: Vec<(usize, View, Frame)> = Vec::new();
    for (i, pv) in plan.iter().enumerate() {
        progress(&Progress::Moving { view: i, of: n });
        motion
            .move_j(&pv.q)
            .with_context(|| format!("view {}: move", i + 1))?;
        let q = motion
            .wait_settled()
            .with_context(|| format!("view {}: settle", i + 1))?;
        let t_base_flange =
            fk(&q).with_context(|| format!("view {}: forward kinematics", i + 1))?;
        let frame = match block_on(sensor.capture(opts.capture_timeout))? {
            Ok(f) => f,
            Err(e) => {
                progress(&Progress::Skipped {
                    view: i,
                    of: n,
                    reason: format!("capture: {e}"),
                });
                continue;
            }
        };
        let gray = gray_of(&frame.image)?;
        match detect_checkerboard(&gray, opts.board.cols, opts.board.rows) {
            Ok(corners) => {
                progress(&Progress::Captured {
                    view: i,
                    of: n,
                    corners: corners.len(),
                });
                views.push((
                    i,
                    View {
                        t_base_flange: Pose(t_base_flange),
                        corners,
                    },
                    frame,
                ));
            }
            Err(e) => progress(&Progress::Skipped {
                view: i,
                of: n,
                reason: e.to_string(),
            }),
        }
    }
    let every = opts.holdout_every.max(2);
    let (held, used): (Vec<_>, Vec<_>) = views
        .iter()
        .enumerate()
        .partition(|(j, _)| (j + 1) % every == 0);
    let used: Vec<&(usize, View, Frame)> = used.into_iter().map(|(_, v)| v).collect();
    let held: Vec<&(usize, View, Frame)> = held.into_iter().map(|(_, v)| v).collect();
    if used.len() < 3 {
        bail!(
            "only {} views with the board detected ({} planned); hand-eye needs at least 3 besides the held-back ones",
            views.len(),
            n
        );
    }
    let solve_in: Vec<View> = used.iter().map(|v| v.1.clone()).collect();
    let r = solve_views(
        opts.setup,
        &solve_in,
        &opts.board,
        &k,
        &RefineOptions::default(),
    )
    .map_err(|e| anyhow::anyhow!("hand-eye: {e}"))?;
    progress(&Progress::Solved {
        views: solve_in.len(),
        rms_px: r.rms_px,
    });

    // Held-back views: the pose the calibration predicts against the view's own PnP pose, and
    // the reprojection error of its corners under the prediction.
    let obj = opts.board.corners();
    let mut checks = Vec::new();
    let (mut sq, mut cnt, mut max_mm, mut max_deg) = (0.0, 0usize, 0.0f64, 0.0f64);
    for (i, v, _) in &held {
        let f = *v.t_base_flange.iso();
        let a = match opts.setup {
            Setup::EyeInHand => f,
            Setup::EyeToHand => f.inverse(),
        };
        let predicted = r.camera.inverse() * a.inverse() * r.target;
        let pnp = solve_pnp_with(&k, &obj, &v.corners, PnpMethod::Sqpnp)
            .map_err(|e| anyhow::anyhow!("held-back view {}: {e}", i + 1))?;
        let (mm, deg) = calib::se3::pose_error(&predicted, &pnp.t_camera_target);
        let (mm, deg) = (mm * 1e3, deg.to_degrees());
        let mut vsq = 0.0;
        for (p, uv) in obj.iter().zip(&v.corners) {
            let q = predicted * Point3::from(*p);
            let e = match k.project([q.x, q.y, q.z]) {
                Some(pr) => (pr[0] - uv[0]).powi(2) + (pr[1] - uv[1]).powi(2),
                None => 1e8,
            };
            vsq += e;
        }
        sq += vsq;
        cnt += obj.len();
        max_mm = max_mm.max(mm);
        max_deg = max_deg.max(deg);
        checks.push(
            json!({ "view": i, "mm": mm, "deg": deg, "rms_px": (vsq / obj.len() as f64).sqrt() }),
        );
    }
    let holdout_rms = if cnt > 0 {
        Some((sq / cnt as f64).sqrt())
    } else {
        None
    };
    if let Some(rms) = holdout_rms {
        progress(&Progress::Verified {
            views: held.len(),
            rms_px: rms,
            max_mm,
            max_deg,
        });
    }
    let info = sensor.info();
    let std = |s: &calib::refine::PoseStd| json!({ "rotation_deg": s.rotation_rad.map(f64::to_degrees), "translation_mm": s.translation_m.map(|v| v * 1e3) });
    let residuals: Vec<Value> = r
        .residuals
        .iter()
        .zip(&used)
        .map(|(res, v)| json!({ "view": v.0, "inlier": res.inlier, "mm": res.mm, "deg": res.deg, "rms_px": res.rms_px, "max_px": res.max_px }))
        .collect();
    Ok(json!({
        "setup": opts.setup,
        opts.setup.camera_key(): Pose(r.camera),
        opts.setup.target_key(): Pose(r.target),
        "intrinsics": k,
        "method": "refine: joint reprojection Levenberg-Marquardt over all views (Huber loss), Park-Martin start",
        "date": utc_stamp(SystemTime::now()),
        "robot": opts.robot_id,
        "sensor": { "name": opts.sensor_name, "model": info.model, "serial": info.serial },
        "std": { opts.setup.camera_key(): std(&r.camera_std), opts.setup.target_key(): std(&r.target_std) },
        "residuals": { "rms_px": r.rms_px, "views": residuals },
        "verification": {
            "views": checks,
            "rms_px": holdout_rms,
            "max_mm": max_mm,
            "max_deg": max_deg,
        },
        "views_planned": n,
        "views_detected": views.len(),
        "views_solved": used.len(),
        "views_held_back": held.len(),
    }))
}
