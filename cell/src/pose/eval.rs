//! Evaluation over simulated structured-light scenes: each scene places one demo part on the
//! table in front of an oblique camera with the demo sensor's image (1280×1024, f = 1250 px),
//! renders it ([`super::synth`]: exact depth per pixel, Gaussian noise along the rays), and
//! localizes the part
//! from a perturbed initial pose (refinement) and/or from the CAD model alone (global), then
//! scores the result against the truth (translation/rotation error, ADD, ADD-S, BOP MSSD/MSPD)
//! and against the quality bars (≤ 0.5 mm and ≤ 0.1°).
//!
//! Scenes are independent and run in parallel (rayon); each is seeded from `seed + index` so a
//! run is reproducible whatever the thread count.

use super::filter::CropBox;
use super::localize::{localize, prepare_scene, LocalizeError, Part, SceneConfig};
use super::mesh::Mesh;
use super::metrics::{add, add_s, mspd, mssd, pose_error};
use super::synth;
use super::verify::Verdict;
use super::visibility::{with_image_size, View};
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// The success bar on the final pose: translation (m) and rotation (rad) error.
pub const BAR_TRANSLATION: f64 = 0.0005;
pub const BAR_ROTATION_DEG: f64 = 0.1;

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    pub scenes: usize,
    pub seed: u64,
    /// Radius of the initial translation error ball (m).
    pub init_translation: f64,
    /// Radius of the initial rotation error ball (rad, rotation-vector ball).
    pub init_rotation: f64,
    /// Localize from a perturbed initial pose.
    pub refine: bool,
    /// Localize with global registration alone (no initial pose).
    pub global: bool,
    /// Depth noise σ (m), outlier fraction, clutter boxes.
    pub noise: f64,
    pub outliers: f64,
    pub clutter: usize,
    /// Voxel edge of the prepared scene (m).
    pub voxel: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            scenes: 200,
            seed: 1,
            init_translation: 0.12,
            init_rotation: 20f64.to_radians(),
            refine: true,
            global: false,
            noise: 0.0002,
            outliers: 0.001,
            clutter: 0,
            voxel: 0.0015,
        }
    }
}

/// The result of one localization in one scene.
#[derive(Clone, Debug, Serialize)]
pub struct Trial {
    /// "found", or "not_found: REASON" / "ambiguous: REASON".
    pub status: String,
    /// Initial error (refinement only): translation (m), rotation (deg).
    pub init_translation_error: Option<f64>,
    pub init_rotation_error_deg: Option<f64>,
    pub translation_error: f64,
    pub rotation_error_deg: f64,
    pub add: f64,
    pub add_s: f64,
    pub mssd: f64,
    /// Pixels.
    pub mspd: f64,
    /// Found and within the bar.
    pub success: bool,
    /// Scene preparation (crop, voxel, normals) and localization times (s).
    pub prepare_seconds: f64,
    pub localize_seconds: f64,
}

/// One scene.
#[derive(Clone, Debug, Serialize)]
pub struct SceneResult {
    pub index: usize,
    pub part: String,
    pub scene_points: usize,
    pub refine: Option<Trial>,
    pub global: Option<Trial>,
}

/// Aggregate over the scenes for one mode.
#[derive(Clone, Debug, Serialize)]
pub struct ModeSummary {
    pub trials: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// The rate the quality bar asks for (0.99 refinement, 0.95 global).
    pub required_rate: f64,
    pub meets_bar: bool,
    pub median_translation_error: f64,
    pub median_rotation_error_deg: f64,
    pub median_localize_seconds: f64,
    pub max_localize_seconds: f64,
}

/// The whole evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub scenes: usize,
    pub seed: u64,
    pub parts: Vec<String>,
    pub init_translation: f64,
    pub init_rotation_deg: f64,
    pub bar_translation: f64,
    pub bar_rotation_deg: f64,
    pub refine: Option<ModeSummary>,
    pub global: Option<ModeSummary>,
    pub wall_seconds: f64,
    pub results: Vec<SceneResult>,
}

/// A vector uniformly distributed in the ball of radius `r`.
fn in_ball(rng: &mut ChaCha8Rng, r: f64) -> Vector3<f64> {
    synth::unit_vector(rng) * r * rng.random::<f64>().cbrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn summarize(trials: &[&Trial], required_rate: f64) -> ModeSummary {
    let successes = trials.iter().filter(|t| t.success).count();
    let rate = if trials.is_empty() {
        0.0
    } else {
        successes as f64 / trials.len() as f64
    };
    ModeSummary {
        trials: trials.len(),
        successes,
        success_rate: rate,
        required_rate,
        meets_bar: !trials.is_empty() && rate >= required_rate,
        median_translation_error: median(trials.iter().map(|t| t.translation_error).collect()),
        median_rotation_error_deg: median(trials.iter().map(|t| t.rotation_error_deg).collect()),
        median_localize_seconds: median(trials.iter().map(|t| t.localize_seconds).collect()),
        max_localize_seconds: trials
            .iter()
            .map(|t| t.localize_seconds)
            .fold(0.0, f64::max),
    }
}

/// The lowest vertex height of `mesh` (part frame z), so the part can rest on the table.
fn min_z(mesh: &Mesh) -> f64 {
    mesh.vertices
        .iter()
        .map(|v| v[2])
        .fold(f64::INFINITY, f64::min)
}

#[allow(clippy::too_many_arguments)]
fn trial(
    part: &Part,
    cloud: &cell_types::PointCloud,
    scfg: &SceneConfig,
    t_camera_part: &Isometry3<f64>,
    init: Option<&Isometry3<f64>>,
    k: &cell_types::Intrinsics,
) -> Result<Trial, LocalizeError> {
    let t0 = Instant::now();
    let scene = prepare_scene(cloud, scfg)?;
    let prepare_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let loc = localize(part, &scene, init)?;
    let localize_seconds = t1.elapsed().as_secs_f64();
    let est = &loc.t_scene_model;
    let (dt, dr) = pose_error(est, t_camera_part);
    let (it, ir) = match init {
        Some(i) => {
            let (a, b) = pose_error(i, t_camera_part);
            (Some(a), Some(b.to_degrees()))
        }
        None => (None, None),
    };
    let pts = &part.model.points;
    // The verdict and, for a rejection, why: a pose within the bar that verification rejects
    // is a threshold problem, not a registration one.
    let status = match &loc.verdict {
        Verdict::Found => "found".to_string(),
        Verdict::NotFound { reason } => format!("not_found: {reason}"),
        Verdict::Ambiguous { reason } => format!("ambiguous: {reason}"),
    };
    Ok(Trial {
        status,
        init_translation_error: it,
        init_rotation_error_deg: ir,
        translation_error: dt,
        rotation_error_deg: dr.to_degrees(),
        add: add(est, t_camera_part, pts),
        add_s: add_s(est, t_camera_part, pts),
        mssd: mssd(est, t_camera_part, pts, &part.symmetries),
        mspd: mspd(est, t_camera_part, pts, &part.symmetries, k),
        success: loc.verdict.is_found()
            && dt <= BAR_TRANSLATION
            && dr.to_degrees() <= BAR_ROTATION_DEG,
        prepare_seconds,
        localize_seconds,
    })
}

/// Run the evaluation: scene `i` shows part `i mod parts.len()`. `meshes` pairs each part with
/// the mesh it was built from (for rendering). Errors only for configuration problems; a scene
/// whose localization fails counts as a failure.
pub fn evaluate(parts: &[(Part, Mesh)], cfg: &EvalConfig) -> Result<Report, LocalizeError> {
    if parts.is_empty() {
        return Err(LocalizeError::Config("no parts to evaluate".into()));
    }
    let valid = |v: f64| v.is_finite() && v >= 0.0;
    if !valid(cfg.init_translation) || !valid(cfg.init_rotation) {
        return Err(LocalizeError::Config(format!(
            "initial error must be non-negative and finite, got {} m / {} rad",
            cfg.init_translation, cfg.init_rotation
        )));
    }
    if !cfg.refine && !cfg.global {
        return Err(LocalizeError::Config(
            "nothing to evaluate: neither refinement nor global registration".into(),
        ));
    }
    let start = Instant::now();
    let results: Vec<SceneResult> = (0..cfg.scenes)
        .into_par_iter()
        .map(|index| {
            let (part, mesh) = &parts[index % parts.len()];
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(index as u64));
            // The camera backs off for large parts (the door is 1 m long) so the part stays in view.
            let reach = part.diameter().max(0.4);
            let t_camera_table = synth::camera_oblique(
                1.5 * reach * rng.random_range(1.0..1.25),
                rng.random_range(0.3..0.6),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let t_table_part = Isometry3::new(
                Vector3::new(
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.05..0.05),
                    -min_z(mesh),
                ),
                Vector3::z() * rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let t_camera_part = t_camera_table * t_table_part;
            tracing::debug!(
                index,
                part = %part.name,
                translation_mm = ?(t_camera_part.translation.vector * 1e3).as_slice(),
                rotation = ?t_camera_part.rotation.scaled_axis().as_slice(),
                "scene truth"
            );
            let opts = synth::SceneOptions {
                noise: cfg.noise,
                outliers: cfg.outliers,
                clutter: cfg.clutter,
                seed: rng.random(),
                // The demo cell's structured-light sensor (`assets/cell/cell.toml`, zivid),
                // without its lens distortion.
                intrinsics: Intrinsics::pinhole(1250.0, 1250.0, 639.5, 511.5),
                width: 1280,
                height: 1024,
                ..Default::default()
            };
            let cloud = synth::scene(&[(mesh, t_camera_part)], &t_camera_table, &opts);
            let scfg = SceneConfig {
                // The table top and everything below it go; the part rests on it.
                crop: Some(CropBox {
                    t_cloud_box: t_camera_table,
                    min: [-reach, -reach, 0.002],
                    max: [reach, reach, reach],
                }),
                voxel: cfg.voxel.max(part.config.spacing),
                // The cloud is in the camera's frame. With the image's size the model's
                // points outside the image are not visible, and an end of the part's surface
                // can be told from the image's edge (the door's slide, `surface_end`).
                view: View {
                    image: Some(with_image_size(&opts.intrinsics, &cloud)),
                    ..View::default()
                },
                ..Default::default()
            };
            let fail = |e: LocalizeError| Trial {
                status: format!("error: {e}"),
                init_translation_error: None,
                init_rotation_error_deg: None,
                translation_error: f64::INFINITY,
                rotation_error_deg: f64::INFINITY,
                add: f64::INFINITY,
                add_s: f64::INFINITY,
                mssd: f64::INFINITY,
                mspd: f64::INFINITY,
                success: false,
                prepare_seconds: 0.0,
                localize_seconds: 0.0,
            };
            let init = {
                let dt = in_ball(&mut rng, cfg.init_translation);
                let dr = in_ball(&mut rng, cfg.init_rotation);
                Isometry3::from_parts(
                    Translation3::from(t_camera_part.translation.vector + dt),
                    UnitQuaternion::from_scaled_axis(dr) * t_camera_part.rotation,
                )
            };
            let k = &opts.intrinsics;
            let refine = cfg.refine.then(|| {
                trial(part, &cloud, &scfg, &t_camera_part, Some(&init), k).unwrap_or_else(fail)
            });
            let global = cfg
                .global
                .then(|| trial(part, &cloud, &scfg, &t_camera_part, None, k).unwrap_or_else(fail));
            SceneResult {
                index,
                part: part.name.clone(),
                scene_points: cloud.points.iter().filter(|p| p[2].is_finite()).count(),
                refine,
                global,
            }
        })
        .collect();
    let refine: Vec<&Trial> = results.iter().filter_map(|r| r.refine.as_ref()).collect();
    let global: Vec<&Trial> = results.iter().filter_map(|r| r.global.as_ref()).collect();
    Ok(Report {
        scenes: cfg.scenes,
        seed: cfg.seed,
        parts: parts.iter().map(|p| p.0.name.clone()).collect(),
        init_translation: cfg.init_translation,
        init_rotation_deg: cfg.init_rotation.to_degrees(),
        bar_translation: BAR_TRANSLATION,
        bar_rotation_deg: BAR_ROTATION_DEG,
        refine: cfg.refine.then(|| summarize(&refine, 0.99)),
        global: cfg.global.then(|| summarize(&global, 0.95)),
        wall_seconds: start.elapsed().as_secs_f64(),
        results,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ball_samples_stay_inside_and_fill_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let v: Vec<f64> = (0..2000).map(|_| in_ball(&mut rng, 0.12).norm()).collect();
        assert!(v.iter().all(|r| *r <= 0.12));
        // Uniform in a ball: P(r ≤ R/2) = 1/8.
        let inner = v.iter().filter(|r| **r <= 0.06).count() as f64 / v.len() as f64;
        assert!((inner - 0.125).abs() < 0.03, "{inner}");
    }

    #[test]
    fn summary_counts_successes_against_the_rate() {
        let t = |ok: bool| Trial {
            status: "found".into(),
            init_translation_error: None,
            init_rotation_error_deg: None,
            translation_error: 0.0001,
            rotation_error_deg: 0.01,
            add: 0.0,
            add_s: 0.0,
            mssd: 0.0,
            mspd: 0.0,
            success: ok,
            prepare_seconds: 0.0,
            localize_seconds: 0.1,
        };
        let v = [t(true), t(true), t(false)];
        let s = summarize(&v.iter().collect::<Vec<_>>(), 0.95);
        assert_eq!(s.successes, 2);
        assert!(!s.meets_bar);
        let s = summarize(&v[..2].iter().collect::<Vec<_>>(), 0.95);
        assert!(s.meets_bar);
    }
}
