//! View planning: camera poses on a spherical cap around the board's centre, tilted about the
//! board's two in-plane axes (and rolled about the optical axis), each mapped to a flange pose,
//! solved by the analytic UR IK, and kept only when the joint motion from the previous view is
//! collision-free at every sample.
//!
//! Frames: the board is seen from its −z side (its printed face is the target frame's z = 0
//! plane); at zero tilt the camera's optical axis is the target's +z axis.

use calib::synth::Board;
use calib::Setup;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use programs::collision::{CheckResult, CollisionError, CollisionModel, QueryOptions};
use programs::robot::{Turns, UrIk};

/// Planning settings.
#[derive(Clone, Debug)]
pub struct PlanOptions {
    /// Views wanted (12-20).
    pub views: usize,
    /// Camera distance to the board centre (m).
    pub distance: f64,
    /// Largest tilt of the viewing direction from the board normal (rad), the cap's half angle.
    pub max_tilt: f64,
    /// Largest roll about the optical axis (rad).
    pub max_roll: f64,
    /// Collision checks along each joint motion at least every this much joint travel (rad).
    pub max_joint_step: f64,
    /// Clearance required along the motions (m).
    pub margin: f64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            views: 15,
            distance: 0.5,
            max_tilt: 30f64.to_radians(),
            max_roll: 30f64.to_radians(),
            max_joint_step: 0.05,
            margin: 0.005,
        }
    }
}

/// One planned view.
#[derive(Clone, Debug)]
pub struct PlannedView {
    /// Joint target (rad).
    pub q: Vec<f64>,
    /// Commanded `T_base_flange`.
    pub t_base_flange: Isometry3<f64>,
    /// Planned `T_camera_target` (from the nominal mounting).
    pub t_camera_target: Isometry3<f64>,
    /// Tilts about the target's x and y axes and the roll about the optical axis (rad).
    pub tilt: [f64; 3],
}

/// Where things nominally are (from `cell.toml`): the planner needs them only roughly.
#[derive(Clone, Debug)]
pub struct Nominal {
    pub setup: Setup,
    /// Eye-in-hand: `T_flange_camera`; eye-to-hand: `T_base_camera`.
    pub camera: Isometry3<f64>,
    /// Eye-in-hand: `T_base_target`; eye-to-hand: `T_flange_target`.
    pub target: Isometry3<f64>,
}

/// Candidate `T_camera_target`s: a grid of tilts about the target's x and y axes within the
/// cap, rolls alternating in sign and growing, ordered in a serpentine so that neighbours are
/// near each other.
fn candidates(board: &Board, opts: &PlanOptions) -> Vec<(Isometry3<f64>, [f64; 3])> {
    let c = board.center();
    let steps = [-1.0, -2.0 / 3.0, -1.0 / 3.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0];
    let mut out = Vec::new();
    let mut k = 0usize;
    for (row, &sa) in steps.iter().enumerate() {
        let cols: Vec<f64> = if row % 2 == 0 {
            steps.to_vec()
        } else {
            steps.iter().rev().copied().collect()
        };
        for sb in cols {
            let (a, b) = (sa * opts.max_tilt, sb * opts.max_tilt);
            if (a * a + b * b).sqrt() > opts.max_tilt * 1.05 {
                continue;
            }
            let roll = opts.max_roll * [0.0, 0.5, -0.5, 1.0, -1.0][k % 5];
            k += 1;
            let r_target_camera = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
            let p = c - (r_target_camera * Vector3::z()) * opts.distance;
            let t_target_camera = Isometry3::from_parts(Translation3::from(p), r_target_camera);
            out.push((t_target_camera.inverse(), [a, b, roll]));
        }
    }
    out
}

/// Whether the whole board (with one square of margin) projects inside the image, in front.
fn board_in_view(k: &Intrinsics, board: &Board, t_camera_target: &Isometry3<f64>) -> bool {
    let (Some(w), Some(h)) = (k.width, k.height) else {
        return true;
    };
    let s = board.square;
    let (x1, y1) = ((board.cols - 1) as f64 * s, (board.rows - 1) as f64 * s);
    [(-s, -s), (x1 + s, -s), (-s, y1 + s), (x1 + s, y1 + s)]
        .iter()
        .all(|&(x, y)| {
            let q = t_camera_target * Point3::new(x, y, 0.0);
            matches!(k.project([q.x, q.y, q.z]), Some([u, v]) if u >= 5.0 && v >= 5.0 && u <= w as f64 - 6.0 && v <= h as f64 - 6.0)
        })
}

/// First colliding sample of the straight joint-space motion `from → to`, as a message.
fn motion_collision(
    model: &CollisionModel,
    from: &[f64],
    to: &[f64],
    opts: &PlanOptions,
) -> Option<String> {
    first_collision_on_joint_line(from, to, opts.max_joint_step, false, opts.margin, |q, o| {
        model.check(q, o)
    })
}

/// First collision along the straight joint-space line `from → to`, sampled every `step` rad of
/// the largest joint travel (from the first step on, or from `from` itself with
/// `include_start`), checked by `check` with `margin`; as a message naming the colliding pairs.
/// Shared by the view planner and the job pipeline's moves to a program's start.
pub(crate) fn first_collision_on_joint_line(
    from: &[f64],
    to: &[f64],
    step: f64,
    include_start: bool,
    margin: f64,
    check: impl Fn(&[f64], &QueryOptions) -> Result<CheckResult, CollisionError>,
) -> Option<String> {
    let travel = from
        .iter()
        .zip(to)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let n = ((travel / step).ceil() as usize).max(1);
    let q_opts = QueryOptions {
        margin,
        max_distance: margin.max(0.01),
        ..Default::default()
    };
    for i in usize::from(!include_start)..=n {
        let s = i as f64 / n as f64;
        let q: Vec<f64> = from.iter().zip(to).map(|(a, b)| a + s * (b - a)).collect();
        match check(&q, &q_opts) {
            Ok(r) if r.collision => {
                let pairs: Vec<String> = r
                    .pairs
                    .iter()
                    .map(|p| format!("{}/{}", p[0], p[1]))
                    .collect();
                return Some(format!(
                    "collision at {:.0}% of the motion ({})",
                    s * 100.0,
                    pairs.join(", ")
                ));
            }
            Ok(_) => {}
            Err(e) => return Some(e.to_string()),
        }
    }
    None
}

/// Plan the views from `q_start`. Returns the views in execution order and, per rejected
/// candidate, why it was rejected; fails when fewer than 12 views (or `opts.views` when that is
/// smaller) are feasible.
pub fn plan_views(
    ik: &UrIk,
    model: &CollisionModel,
    nominal: &Nominal,
    board: &Board,
    intrinsics: &Intrinsics,
    q_start: &[f64],
    opts: &PlanOptions,
) -> anyhow::Result<(Vec<PlannedView>, Vec<String>)> {
    if !(3..=50).contains(&opts.views) {
        anyhow::bail!(
            "view planning: {} views requested, expected 3 to 50 (12-20 advised)",
            opts.views
        );
    }
    if !(opts.distance.is_finite() && opts.distance > 0.0) {
        anyhow::bail!(
            "view planning: distance must be positive, got {}",
            opts.distance
        );
    }
    if q_start.len() != 6 || q_start.iter().any(|v| !v.is_finite()) {
        anyhow::bail!(
            "view planning: start configuration must be 6 finite joint values, got {q_start:?}"
        );
    }
    let mut views = Vec::new();
    let mut rejected = Vec::new();
    let mut q_prev = q_start.to_vec();
    for (i, (t_ct, tilt)) in candidates(board, opts).into_iter().enumerate() {
        if views.len() >= opts.views {
            break;
        }
        let label = format!(
            "candidate {i} (tilt {:.0}°, {:.0}°, roll {:.0}°)",
            tilt[0].to_degrees(),
            tilt[1].to_degrees(),
            tilt[2].to_degrees()
        );
        if !board_in_view(intrinsics, board, &t_ct) {
            rejected.push(format!("{label}: board not fully in the image"));
            continue;
        }
        let t_base_flange = match nominal.setup {
            // T_base_target · T_camera_target⁻¹ · T_flange_camera⁻¹
            Setup::EyeInHand => nominal.target * t_ct.inverse() * nominal.camera.inverse(),
            // T_base_camera · T_camera_target · T_flange_target⁻¹
            Setup::EyeToHand => nominal.camera * t_ct * nominal.target.inverse(),
        };
        let sols = match ik.solve_within_limits(&t_base_flange, Turns::Nearest) {
            Ok(s) => s,
            Err(e) => {
                rejected.push(format!("{label}: {e}"));
                continue;
            }
        };
        if sols.is_empty() {
            rejected.push(format!(
                "{label}: unreachable (no IK solution within the joint limits)"
            ));
            continue;
        }
        let mut sols: Vec<[f64; 6]> = sols;
        let dist = |q: &[f64; 6]| {
            q.iter()
                .zip(&q_prev)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        sols.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
        let mut why = String::new();
        let mut chosen = None;
        for q in sols.iter().take(4) {
            match motion_collision(model, &q_prev, q, opts) {
                None => {
                    chosen = Some(q.to_vec());
                    break;
                }
                Some(m) => why = m,
            }
        }
        match chosen {
            Some(q) => {
                q_prev = q.clone();
                views.push(PlannedView {
                    q,
                    t_base_flange,
                    t_camera_target: t_ct,
                    tilt,
                });
            }
            None => rejected.push(format!("{label}: {why}")),
        }
    }
    let need = opts.views.min(12);
    if views.len() < need {
        anyhow::bail!(
            "view planning: only {} of the {} views wanted are reachable and collision-free:\n  {}",
            views.len(),
            opts.views,
            rejected.join("\n  ")
        );
    }
    Ok((views, rejected))
}
