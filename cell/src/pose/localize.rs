//! The localization pipeline: prepare the scene (crop, drop invalid points, optional outlier
//! removal, voxel downsample, normals toward the sensor), get pose hypotheses (the caller's
//! initial pose, or global registration), refine each with the part's ICP layers, verify, and
//! for several parts/instances remove the explained scene points and go on.

use super::filter::{self, CropBox};
use super::freespace::DepthMap;
use super::global::{register_global, GlobalConfig, GlobalMethod};
use super::icp::{
    default_layers, register, register_holding, Convergence, HeldMotion, IcpError, Layer,
    LayerReport, Model, Target,
};
use super::mesh::Mesh;
use super::normals::estimate_normals;
use super::outline::{OrderedWindow, Outline};
use super::planar::PlanarPart;
use super::ppf::{self, PpfModel};
use super::sample::{sample_surface_spacing, SampleError};
use super::slide;
use super::surface_end;
use super::verify::{accept, decide, score_with_depth, Score, Thresholds, Verdict};
use super::visibility::View;
use cell_types::PointCloud;
use nalgebra::Isometry3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    #[error("model: {0}")]
    Sample(#[from] SampleError),
    #[error(transparent)]
    Icp(#[from] IcpError),
    #[error("scene has no valid points after cropping")]
    EmptyScene,
    #[error("configuration: {0}")]
    Config(String),
}

/// Scene preparation settings (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct SceneConfig {
    pub crop: Option<CropBox>,
    /// Voxel edge for the ICP target (0 keeps every point).
    pub voxel: f64,
    /// Neighbours for normal estimation.
    pub normal_k: usize,
    /// Statistical outlier removal (k, std ratio), if any.
    pub outliers: Option<(usize, f64)>,
    /// The sensor in the scene frame (for normal orientation and model visibility).
    pub view: View,
    /// Keep the capture's normals (when the cloud has them) for the fine ICP layers
    /// ([`super::icp::Layer::fine`]); everything else uses normals estimated over the voxel
    /// grid.
    pub capture_normals: bool,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            crop: None,
            voxel: 0.002,
            normal_k: 12,
            outliers: Some((12, 3.0)),
            view: View::default(),
            capture_normals: true,
        }
    }
}

/// A scene ready for registration.
pub struct PreparedScene {
    pub cloud: PointCloud,
    pub target: Target,
    pub view: View,
    /// The measured depth along each ray, from the whole (uncropped) capture: the free-space
    /// evidence for verification.
    pub depth: DepthMap,
    /// The cropped capture thinned by a stride to at most [`SURFACE_SAMPLE`] points, not
    /// averaged: measured surface points, for the search along motions ICP cannot see
    /// ([`slide`]). A voxel's centroid at the end of a surface lies inside it by up to half a
    /// voxel (1.2 mm on average at the door's 4.9 mm), which that search, set by the end of the
    /// surface, would take for a shift.
    pub surface: Target,
    /// The cropped capture's valid points, thinned by a stride to at most [`MEASURED_POINTS`]:
    /// the end of a surface along a motion ICP cannot see is measured on them
    /// ([`super::surface_end`]), which needs every pixel along the end.
    pub measured: Vec<[f32; 3]>,
    /// The cropped capture in its image order, when it is an ordered cloud: a near-planar
    /// part's in-plane pose is set by where its face ends in the image ([`super::outline`]).
    pub window: Option<std::sync::Arc<OrderedWindow>>,
}

/// Most points in [`PreparedScene::surface`].
pub const SURFACE_SAMPLE: usize = 40_000;

/// Most points in [`PreparedScene::measured`].
pub const MEASURED_POINTS: usize = 1_000_000;

/// `cloud`'s valid points thinned by a stride to at most [`SURFACE_SAMPLE`].
fn surface_sample(cloud: &PointCloud) -> Result<Target, LocalizeError> {
    Ok(Target::from_cloud(&PointCloud::unordered(
        strided_valid(cloud, SURFACE_SAMPLE),
        cloud.frame.clone(),
    ))?)
}

/// Every n-th point of `cloud` (n chosen so that about `at_most` are read), invalid ones
/// dropped.
fn strided_valid(cloud: &PointCloud, at_most: usize) -> Vec<[f32; 3]> {
    let stride = cloud.len().div_ceil(at_most).max(1);
    cloud
        .points
        .iter()
        .step_by(stride)
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .copied()
        .collect()
}

/// Most capture points the depth map is built from.
const DEPTH_MAP_POINTS: usize = 400_000;

/// The depth map of a raw capture.
///
/// An ordered capture (width × height = its points) is thinned to every k-th row and column
/// (at most about 400 k points) and binned at 2.5 of its own thinned pixel pitch, measured
/// along its rows: the bins follow what the sensor resolved, not the ICP voxel. Bins tied to a
/// coarse voxel (4.9 mm for the 1 m door) were 25 mm wide at 0.65 m, and on a surface seen at
/// 40° the nearest range in such a bin lies 15-20 mm in front of its far half, which then read
/// as occluded at the true pose. An unordered cloud, which has no pixel pitch, is thinned by a
/// stride and binned at 2.5 voxels at its mean range.
pub fn depth_map(cloud: &PointCloud, view: &View, voxel: f64) -> DepthMap {
    let t_camera_scene = view.t_scene_camera.inverse();
    if let Some((pts, pitch)) = ordered_thinned(cloud, &t_camera_scene) {
        return DepthMap::new(&pts, view, 2.5 * pitch);
    }
    let stride = cloud.len().div_ceil(DEPTH_MAP_POINTS).max(1);
    let pts = strided_valid(cloud, DEPTH_MAP_POINTS);
    let probe = (pts.len() / 1000).max(1);
    let (sum, n) = pts.iter().step_by(probe).fold((0.0, 0usize), |(s, n), p| {
        let c = t_camera_scene * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        (s + c.coords.norm(), n + 1)
    });
    let mean_range = if n > 0 { sum / n as f64 } else { 1.0 };
    let voxel = if voxel > 0.0 { voxel } else { 0.002 };
    DepthMap::new(
        &pts,
        view,
        2.5 * voxel * stride.min(2) as f64 / mean_range.max(1e-3),
    )
}

/// An ordered capture's valid points on every k-th row and column (k chosen so that at most
/// about 400 k pixels are read), and the median pitch between neighbouring kept pixels of a row
/// in normalised image coordinates (camera frame). `None` for an unordered cloud or one with
/// too few neighbouring valid pixels to measure a pitch.
fn ordered_thinned(
    cloud: &PointCloud,
    t_camera_scene: &Isometry3<f64>,
) -> Option<(Vec<[f32; 3]>, f64)> {
    let (w, h) = (cloud.width, cloud.height);
    if h < 2 || w < 2 || w.checked_mul(h) != Some(cloud.len()) {
        return None;
    }
    let k = ((cloud.len() as f64 / DEPTH_MAP_POINTS as f64).sqrt().ceil() as usize).max(1);
    let valid = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
    let normalised = |p: &[f32; 3]| {
        let c = t_camera_scene * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        (c.z > 1e-6).then(|| (c.x / c.z, c.y / c.z))
    };
    let mut pts = Vec::with_capacity((w / k + 1) * (h / k + 1));
    let mut pitches = Vec::new();
    let probe_rows = (h / k / 64).max(1);
    for (r, row) in cloud.points.chunks_exact(w).step_by(k).enumerate() {
        let mut previous: Option<(f64, f64)> = None;
        for p in row.iter().step_by(k) {
            if !valid(p) {
                previous = None;
                continue;
            }
            pts.push(*p);
            if r % probe_rows == 0 {
                let here = normalised(p);
                if let (Some(a), Some(b)) = (previous, here) {
                    pitches.push((a.0 - b.0).hypot(a.1 - b.1));
                }
                previous = here;
            }
        }
    }
    if pitches.len() < 16 {
        return None;
    }
    let mid = pitches.len() / 2;
    let pitch = *pitches.select_nth_unstable_by(mid, f64::total_cmp).1;
    (pitch.is_finite() && pitch > 0.0).then_some((pts, pitch))
}

/// Crop, clean, downsample and estimate normals.
pub fn prepare_scene(
    cloud: &PointCloud,
    cfg: &SceneConfig,
) -> Result<PreparedScene, LocalizeError> {
    let kept = match &cfg.crop {
        Some(b) => filter::crop_indices(cloud, b),
        None => filter::valid_indices(cloud),
    };
    let mut c = filter::select(cloud, &kept);
    if c.is_empty() {
        return Err(LocalizeError::EmptyScene);
    }
    let window = OrderedWindow::new(&cloud.points, cloud.width, cloud.height, &kept)
        .map(std::sync::Arc::new);
    let surface = surface_sample(&c)?;
    let measured = strided_valid(&c, MEASURED_POINTS);
    if cfg.voxel > 0.0 {
        c = filter::voxel_downsample(&c, cfg.voxel);
    }
    if let Some((k, r)) = cfg.outliers {
        c = filter::remove_statistical_outliers(&c, k, r).0;
    }
    if c.len() < 10 {
        return Err(LocalizeError::EmptyScene);
    }
    let capture_normals = c
        .normals
        .take()
        .filter(|_| cfg.capture_normals)
        .map(|n| toward_sensor(&c.points, n, &cfg.view));
    estimate_normals(&mut c, cfg.normal_k, cfg.view.viewpoint());
    let capture_normals = capture_normals.map(|mut n| {
        // A point without a usable capture normal takes the estimated one.
        for (n, e) in n.iter_mut().zip(c.normals.iter().flatten()) {
            if !n.iter().all(|v| v.is_finite()) {
                *n = *e;
            }
        }
        n
    });
    let target = Target::from_cloud_with(&c, capture_normals.as_deref())?;
    let mut view = cfg.view.clone();
    if let Some(deepest) = deepest_depth(cloud, &view) {
        // Short of the deepest point by two voxels, so that a part reaching past the range
        // ends in the visible model before it ends in the capture, and that end says nothing.
        let margin = 2.0 * if cfg.voxel > 0.0 { cfg.voxel } else { 0.002 };
        let limit = deepest - margin;
        view.max_depth = Some(view.max_depth.map_or(limit, |d| d.min(limit)));
    }
    Ok(PreparedScene {
        cloud: c,
        target,
        depth: depth_map(cloud, &view, cfg.voxel),
        view,
        surface,
        measured,
        window,
    })
}

/// The largest camera-frame depth (z) of `cloud`'s valid points: the sensor measured nothing
/// past it, whatever its range. `None` for a cloud without valid points in front of the camera.
fn deepest_depth(cloud: &PointCloud, view: &View) -> Option<f64> {
    let t_camera_scene = view.t_scene_camera.inverse();
    let deepest = cloud
        .points
        .par_iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(|p| (t_camera_scene * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)).z)
        .reduce(|| f64::NEG_INFINITY, f64::max);
    (deepest > 0.0).then_some(deepest)
}

/// The capture's normals (averaged per voxel by the downsampling) made unit and turned toward
/// the sensor; NaN where a point has none (or the voxel's normals cancelled out).
fn toward_sensor(points: &[[f32; 3]], mut normals: Vec<[f32; 3]>, view: &View) -> Vec<[f32; 3]> {
    let eye = view.viewpoint().map(|v| v as f32);
    for (p, n) in points.iter().zip(normals.iter_mut()) {
        let len2: f32 = n.iter().map(|v| v * v).sum();
        if !(len2.is_finite() && len2 > 0.25) {
            *n = [f32::NAN; 3];
            continue;
        }
        let facing: f32 = (0..3).map(|k| (eye[k] - p[k]) * n[k]).sum();
        let s = len2.sqrt().recip() * if facing < 0.0 { -1.0 } else { 1.0 };
        *n = n.map(|v| v * s);
    }
    normals
}

/// How a part is localized (configurable per part).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PartConfig {
    /// Model sample spacing (m).
    pub spacing: f64,
    pub layers: Vec<Layer>,
    pub thresholds: Thresholds,
    pub global: GlobalConfig,
}

impl Default for PartConfig {
    fn default() -> Self {
        PartConfig {
            spacing: 0.002,
            layers: default_layers(),
            thresholds: Thresholds::default(),
            global: GlobalConfig::default(),
        }
    }
}

/// A part ready for localization: the dense model for ICP and a coarser one for features.
pub struct Part {
    pub name: String,
    pub model: Model,
    pub feature_model: Model,
    /// T_part_part transforms that leave the part unchanged.
    pub symmetries: Vec<Isometry3<f64>>,
    pub config: PartConfig,
    /// A point-pair-feature table built ahead of time. When `None` (what the constructors
    /// leave), the table is built on the first global registration and cached in the part
    /// ([`Part::ppf_model`]), so a part localized only from initial poses never pays for it, and
    /// one reused over many scenes builds it once.
    pub ppf: Option<PpfModel>,
    ppf_cache: OnceLock<PpfModel>,
    /// The model thinned to about 1/40 of its diagonal, for the wide coarse ICP stage that
    /// pulls a far initial pose (beyond the first layer) into the basin of the part's layers.
    coarse: Model,
    /// For a near-planar part, its two large faces: global registration matches their
    /// silhouettes with the scene's planar patches instead of voting with point pairs.
    planar: Option<PlanarPart>,
    /// For a near-planar part with side walls, its faces' outlines: they set its in-plane
    /// pose, which point-to-plane ICP leaves all but unobserved.
    outline: Option<Outline>,
    /// The part's states, when it has several: the model above is its base (in every state),
    /// and the state is judged at the pose found on it.
    pub states: Option<super::state::StateModel>,
}

impl Part {
    /// Sample the mesh (frame `part`) at the configured spacing.
    pub fn from_mesh(
        name: &str,
        mesh: &Mesh,
        symmetries: Vec<Isometry3<f64>>,
        config: PartConfig,
    ) -> Result<Self, LocalizeError> {
        if config.spacing.is_nan() || config.spacing <= 0.0 {
            return Err(LocalizeError::Config(format!(
                "spacing must be positive, got {}",
                config.spacing
            )));
        }
        let cloud = sample_surface_spacing(mesh, config.spacing, 400_000, 1, "part")?;
        Self::from_cloud(name, &cloud, symmetries, config)
    }

    /// From a model cloud with normals (frame `part`).
    pub fn from_cloud(
        name: &str,
        cloud: &PointCloud,
        symmetries: Vec<Isometry3<f64>>,
        config: PartConfig,
    ) -> Result<Self, LocalizeError> {
        let model = Model::from_cloud(cloud)?;
        let feature_model =
            Model::from_cloud(&filter::voxel_downsample(cloud, config.global.voxel))?;
        let diameter = model_diameter(&model);
        let coarse = Model::from_cloud(&filter::voxel_downsample(
            cloud,
            (diameter / 40.0).max(model.spacing),
        ))?;
        Ok(Part {
            name: name.to_string(),
            planar: PlanarPart::from_model(&model),
            outline: Outline::from_model(&model),
            model,
            feature_model,
            symmetries,
            config,
            ppf: None,
            ppf_cache: OnceLock::new(),
            coarse,
            states: None,
        })
    }

    /// The point-pair-feature table when the part's global method is PPF: the prebuilt one, or
    /// the cached one (built here on first use, once, whichever thread asks first).
    pub fn ppf_model(&self) -> Option<&PpfModel> {
        if self.config.global.method != GlobalMethod::Ppf {
            return None;
        }
        if let Some(p) = &self.ppf {
            return Some(p);
        }
        Some(
            self.ppf_cache
                .get_or_init(|| PpfModel::from_model(&self.model, self.config.global.ppf_sampling)),
        )
    }

    /// Whether the point-pair-feature table exists yet (prebuilt or built on first use).
    pub fn ppf_built(&self) -> bool {
        self.ppf.is_some() || self.ppf_cache.get().is_some()
    }
}

/// Bounding box (min and max corners) of a model's points.
fn model_bounds(model: &Model) -> ([f32; 3], [f32; 3]) {
    model.points.iter().fold(
        ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
        |(mut lo, mut hi), p| {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            (lo, hi)
        },
    )
}

/// Bounding-box diagonal of a model (m).
fn model_diameter(model: &Model) -> f64 {
    let (lo, hi) = model_bounds(model);
    (0..3)
        .map(|k| ((hi[k] - lo[k]) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

impl Part {
    /// The centre of the model's bounding box (frame `part`).
    pub fn centre(&self) -> nalgebra::Point3<f64> {
        let (lo, hi) = model_bounds(&self.model);
        nalgebra::Point3::new(
            0.5 * (lo[0] + hi[0]) as f64,
            0.5 * (lo[1] + hi[1]) as f64,
            0.5 * (lo[2] + hi[2]) as f64,
        )
    }

    /// Bounding-box diagonal of the model (m).
    pub fn diameter(&self) -> f64 {
        model_diameter(&self.model)
    }
}

/// Result of localizing one part (instance).
#[derive(Clone, Debug, PartialEq)]
pub struct Localization {
    pub verdict: Verdict,
    /// Best pose found (meaningful when `verdict` is Found).
    pub t_scene_model: Isometry3<f64>,
    pub score: Score,
    pub layers: Vec<LayerReport>,
    /// How many hypotheses were refined.
    pub hypotheses: usize,
}

/// Localize `part` in `scene`, from `init` (T_scene_model) or, without one, from global
/// registration.
///
/// With an initial pose the part's layers run from it first. Only when that result is not
/// accepted (the start was outside the first layer's basin: the seed paper corrects starts up to
/// 120 mm / 20°, beyond a 50 mm first layer) does a wide coarse stage run: point-to-point ICP on
/// the thinned model with a correspondence distance covering the start error, from the initial
/// pose and from the initial rotation moved onto the centroid of the scene near it; each result
/// then goes through the part's layers and verification with the first attempt. A good initial
/// pose therefore costs one layered ICP and never builds the point-pair-feature table.
pub fn localize(
    part: &Part,
    scene: &PreparedScene,
    init: Option<&Isometry3<f64>>,
) -> Result<Localization, LocalizeError> {
    let Some(t0) = init else {
        let starts = global_hypotheses(part, scene)?;
        let mut candidates = Vec::new();
        refine_into(part, scene, &starts, None, &mut candidates)?;
        return Ok(conclude(part, candidates, starts.len(), None));
    };
    let mut candidates = Vec::new();
    refine_into(part, scene, &[*t0], None, &mut candidates)?;
    let mut hypotheses = 1;
    let accepted = |c: &[Candidate]| {
        let th = part.config.thresholds.clone();
        c.iter().any(|c| accept(&c.1, &th).is_ok())
    };
    if !accepted(&candidates) {
        let starts = coarse_starts(part, scene, t0);
        hypotheses += starts.len();
        refine_into(
            part,
            scene,
            &starts,
            Some(&coarse_layers(part)),
            &mut candidates,
        )?;
    }
    Ok(conclude(part, candidates, hypotheses, Some(t0)))
}

/// A refined pose, its verification score and its layer reports.
type Candidate = (Isometry3<f64>, Score, Vec<LayerReport>);

/// The wide stage before the part's layers for a far start: the first distance covers a
/// 120 mm start on a small part and a third of a large one; trimmed, no normal filter (a start
/// 20° off turns normals by as much), point-to-point (robust far from the basin).
fn coarse_layers(part: &Part) -> Vec<Layer> {
    let wide = (0.4 * part.diameter()).max(0.15);
    let spacing = part.coarse.spacing;
    vec![
        Layer {
            trim: Some(2.5),
            max_normal_angle: std::f64::consts::PI,
            ..Layer::new(wide, 60, super::icp::Method::PointToPoint)
        },
        Layer {
            trim: Some(2.5),
            max_normal_angle: 45f64.to_radians(),
            ..Layer::new(
                (0.1 * wide).max(4.0 * spacing),
                40,
                super::icp::Method::PointToPoint,
            )
        },
    ]
}

/// Starts for the coarse stage: the initial pose itself, and the initial rotation with the
/// visible model's centroid moved onto the centroid of the scene points near it.
fn coarse_starts(part: &Part, scene: &PreparedScene, t0: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
    let mut out = vec![*t0];
    let vis = part.coarse.visible(t0, Some(&scene.view));
    if vis.is_empty() {
        return out;
    }
    let v = |p: &[f32; 3]| nalgebra::Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let cm = vis
        .iter()
        .map(|&i| (t0 * nalgebra::Point3::from(v(&part.coarse.points[i]))).coords)
        .sum::<nalgebra::Vector3<f64>>()
        / vis.len() as f64;
    let radius = 0.5 * part.diameter() + 0.15;
    let near = scene.target.within_radius(&cm, radius);
    if near.len() < 10 {
        return out;
    }
    let cs = near
        .iter()
        .map(|&j| v(&scene.target.points[j]))
        .sum::<nalgebra::Vector3<f64>>()
        / near.len() as f64;
    let mut t = *t0;
    t.translation.vector += cs - cm;
    out.push(t);
    out
}

/// Refine each start (optionally through `pre` layers on the thinned model first) with the
/// part's layers, score it and add it to `out`. A start that finds too few correspondences is
/// dropped.
fn refine_into(
    part: &Part,
    scene: &PreparedScene,
    starts: &[Isometry3<f64>],
    pre: Option<&[Layer]>,
    out: &mut Vec<Candidate>,
) -> Result<(), LocalizeError> {
    let conv = Convergence::default();
    for s in starts {
        let mut start = *s;
        let mut reports = Vec::new();
        if let Some(pre) = pre {
            match register(
                &part.coarse,
                &scene.target,
                s,
                pre,
                &conv,
                Some(&scene.view),
            ) {
                Ok(r) => {
                    start = r.t_scene_model;
                    reports = r.layers;
                }
                Err(IcpError::TooFewCorrespondences { .. }) => continue,
                Err(e) => return Err(e.into()),
            }
        }
        if let Some((t, sc, layers)) = refine_one(part, scene, &start)? {
            reports.extend(layers);
            out.push((t, sc, reports));
        }
    }
    Ok(())
}

/// What [`set_by_surface_end`] found along the pose's slide.
enum SurfaceEnd {
    /// No slide to set, or not looked for.
    NoSlide,
    /// A slide, and no end of the surface's own within reach of the model's.
    NotMeasured(slide::WeakMotion),
    /// A slide, and the end measured (the move kept or not).
    Measured,
}

/// The part's layers from `start`, then, when the pose leaves a motion unobserved by ICP (the
/// door's slide along its axis), the search along it ([`slide`]) and the layers again from
/// its best pose when that is a gross slide away; scored with the free-space evidence. The
/// searched pose replaces the first only when it agrees better with the scene and verifies no
/// worse. `None` when ICP finds too few correspondences.
///
/// When that leaves a slide whose end is not measured, the layers may have drifted along it
/// (on the smallest systematic residuals: from the true pose, the bench's door views far
/// enough for their skin to carry no end-face correspondences slid 30-210 mm), past the
/// reach of the end's measurement. Then the same refinement runs again from `start` with ICP
/// holding the slide ([`super::icp::register_holding`]), so that the slide stays where the
/// start put it for the search and the end to set; its result replaces the first when the
/// end is measured there and it verifies no worse.
///
/// A near-planar part's in-plane pose is then set by its face's outline ([`set_by_outline`]).
fn refine_one(
    part: &Part,
    scene: &PreparedScene,
    start: &Isometry3<f64>,
) -> Result<Option<Candidate>, LocalizeError> {
    Ok(refine_one_by_surface(part, scene, start)?.map(|c| set_by_outline(part, scene, c)))
}

/// `c` with its in-plane pose set by the outline of the face it shows in the ordered capture
/// ([`super::outline`]); `c` as it is for a part without an outline, a scene without an image
/// order, too few edges in view, or a moved pose that verifies worse.
fn set_by_outline(part: &Part, scene: &PreparedScene, c: Candidate) -> Candidate {
    let (Some(outline), Some(window)) = (&part.outline, &scene.window) else {
        return c;
    };
    let th = &part.config.thresholds;
    if c.1.free_space > th.max_free_space {
        return c;
    }
    let camera = scene.view.t_scene_camera.translation.vector;
    let Some(found) = outline.refine(window, &camera, &c.0) else {
        tracing::debug!(part = %part.name, "outline: too few edges");
        return c;
    };
    let score = score_on(part, scene, &found.t_scene_model);
    let kept = no_worse(&score, &c.1, FINE_MOVE_SLACK);
    tracing::debug!(
        part = %part.name,
        edges = found.edges,
        rms_mm = found.rms * 1e3,
        moved_mm = found.moved * 1e3,
        turned_deg = found.turned.to_degrees(),
        fitness = score.fitness,
        fitness_before = c.1.fitness,
        free_space = score.free_space,
        free_space_before = c.1.free_space,
        kept,
        "outline"
    );
    if kept {
        (found.t_scene_model, score, c.2)
    } else {
        c
    }
}

/// [`refine_one`] up to the outline.
fn refine_one_by_surface(
    part: &Part,
    scene: &PreparedScene,
    start: &Isometry3<f64>,
) -> Result<Option<Candidate>, LocalizeError> {
    let Some((first, end)) = refine_from(part, scene, start, None)? else {
        return Ok(None);
    };
    let SurfaceEnd::NotMeasured(slide) = end else {
        return Ok(Some(first));
    };
    let held = slide.held();
    let Some((again, SurfaceEnd::Measured)) = refine_from(part, scene, start, Some(&held))? else {
        return Ok(Some(first));
    };
    let better = no_worse(&again.1, &first.1, REFINED_AGAIN_SLACK);
    tracing::debug!(
        part = %part.name,
        fitness = again.1.fitness,
        fitness_before = first.1.fitness,
        free_space = again.1.free_space,
        free_space_before = first.1.free_space,
        taken = better,
        "slide held"
    );
    Ok(Some(if better { again } else { first }))
}

/// [`refine_one`]'s refinement from `start`, with ICP holding `held` when given, and what the
/// surface-end step found.
fn refine_from(
    part: &Part,
    scene: &PreparedScene,
    start: &Isometry3<f64>,
    held: Option<&HeldMotion>,
) -> Result<Option<(Candidate, SurfaceEnd)>, LocalizeError> {
    let conv = Convergence::default();
    let th = &part.config.thresholds;
    let run = |from: &Isometry3<f64>| -> Result<Option<Candidate>, LocalizeError> {
        match register_holding(
            &part.model,
            &scene.target,
            from,
            &part.config.layers,
            &conv,
            Some(&scene.view),
            held,
        ) {
            Ok(r) => {
                let sc = score_on(part, scene, &r.t_scene_model);
                Ok(Some((r.t_scene_model, sc, r.layers)))
            }
            Err(IcpError::TooFewCorrespondences { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    };
    let Some(first) = run(start)? else {
        return Ok(None);
    };
    let search = |t: &Isometry3<f64>, wide: bool| {
        slide::search_weak_motion(
            &part.model,
            &scene.target,
            &scene.surface,
            t,
            &scene.view,
            if wide {
                slide::Range::Wide(0.5 * part.diameter())
            } else {
                slide::Range::Narrow
            },
            th.inlier_distance,
        )
    };
    // A pose with its surface in measured free space is wrong along an observed motion, which
    // no search along an unobserved one mends.
    if first.1.free_space > th.max_free_space {
        return Ok(Some((first, SurfaceEnd::NoSlide)));
    }
    let Some(found) = search(&first.0, true) else {
        return Ok(Some((first, SurfaceEnd::NoSlide)));
    };
    // Only a gross slide (more than two sample spacings at the model's centre) is taken; a
    // smaller one is left to ICP. At the plate's placements where few of its walls are in view
    // its in-plane motions fall below the weak ratio too, and moving ICP's pose to the
    // agreement's optimum put it 0.5 mm off instead of 0.1 mm (demo seeds 11-13). The slid
    // pose goes through the layers again, which settle the observed motions; they leave the
    // weak one where they found it or drift along it a little (4 mm for the door from its
    // true pose), so a last narrow search sets it.
    let centre = part.centre();
    let moved = (found.t_scene_model * centre - first.0 * centre).norm();
    tracing::debug!(
        part = %part.name,
        motions = found.motions.len(),
        ratios = ?found.motions.iter().map(|m| m.ratio).collect::<Vec<_>>(),
        moved_mm = moved * 1e3,
        agreement_before = found.agreement_before,
        agreement_after = found.agreement_after,
        "slide search"
    );
    if found.agreement_after < found.agreement_before + SLIDE_GAIN
        || moved <= 2.0 * part.model.spacing
    {
        return Ok(Some(set_by_surface_end(part, scene, first)));
    }
    let Some(mut slid) = run(&found.t_scene_model)? else {
        return Ok(Some(set_by_surface_end(part, scene, first)));
    };
    if let Some(last) = search(&slid.0, false) {
        if last.agreement_after >= last.agreement_before + NARROW_GAIN {
            slid.0 = last.t_scene_model;
            slid.1 = score_on(part, scene, &slid.0);
        }
    }
    let chosen = if no_worse(&slid.1, &first.1, REFINED_AGAIN_SLACK) {
        slid
    } else {
        first
    };
    Ok(Some(set_by_surface_end(part, scene, chosen)))
}

/// `part`'s model at `t_scene_model` scored against `scene` with its free-space evidence, with
/// the part's thresholds.
fn score_on(part: &Part, scene: &PreparedScene, t_scene_model: &Isometry3<f64>) -> Score {
    score_with_depth(
        &part.model,
        &scene.target,
        t_scene_model,
        &part.config.thresholds,
        Some(&scene.view),
        Some(&scene.depth),
    )
}

/// `c` with its slide along a motion ICP cannot see set by the end of the visible surface
/// ([`surface_end`]), which the search leaves 0.2-8 mm off; `c` as it is when it has no such
/// motion, no end of its own in view, or when the moved pose verifies worse; and what was
/// found.
fn set_by_surface_end(part: &Part, scene: &PreparedScene, c: Candidate) -> (Candidate, SurfaceEnd) {
    let th = &part.config.thresholds;
    let Some(slide) = slide::slide_motion(
        &part.model,
        &scene.target,
        &c.0,
        &scene.view,
        th.inlier_distance,
    ) else {
        tracing::debug!(part = %part.name, "surface end: no slide");
        return (c, SurfaceEnd::NoSlide);
    };
    let Some(aligned) = surface_end::align_surface_end(
        &part.model,
        &scene.measured,
        &c.0,
        &scene.view,
        &slide,
        th.inlier_distance,
    ) else {
        tracing::debug!(part = %part.name, "surface end: no end measured");
        return (c, SurfaceEnd::NotMeasured(slide));
    };
    let score = score_on(part, scene, &aligned.t_scene_model);
    let kept = no_worse(&score, &c.1, FINE_MOVE_SLACK);
    tracing::debug!(
        part = %part.name,
        shift_mm = aligned.shift * 1e3,
        ends = aligned.ends,
        fitness = score.fitness,
        fitness_before = c.1.fitness,
        free_space = score.free_space,
        free_space_before = c.1.free_space,
        kept,
        "surface end"
    );
    if kept {
        ((aligned.t_scene_model, score, c.2), SurfaceEnd::Measured)
    } else {
        (c, SurfaceEnd::Measured)
    }
}

/// Whether a moved pose's score `after` verifies no worse than `before`'s: its fitness lower
/// by at most `slack.0`, its free space higher by at most `slack.1`.
fn no_worse(after: &Score, before: &Score, slack: (f64, f64)) -> bool {
    after.fitness >= before.fitness - slack.0 && after.free_space <= before.free_space + slack.1
}

/// [`no_worse`]'s slack for a pose the layers ran again on (after a slide, or holding one).
const REFINED_AGAIN_SLACK: (f64, f64) = (0.02, 0.01);

/// [`no_worse`]'s slack for a pose moved by a measurement and not refined again (the surface's
/// end, the face's outline).
const FINE_MOVE_SLACK: (f64, f64) = (0.01, 0.005);

/// The least gain in agreement ([`slide::SlideSearch`], at most 2) for which a searched pose
/// goes through the layers again.
const SLIDE_GAIN: f64 = 0.01;

/// The least gain in agreement for which the last narrow search, after a gross slide, moves
/// the pose the layers left: the agreement is bumpy at a tenth of a millimetre, and a drift of
/// millimetres (the door's 4 mm along its axis) gains about 3·10⁻³.
const NARROW_GAIN: f64 = 1e-3;

/// Verify the candidates against the part's thresholds and pick the result.
fn conclude(
    part: &Part,
    candidates: Vec<Candidate>,
    hypotheses: usize,
    init: Option<&Isometry3<f64>>,
) -> Localization {
    let scored: Vec<(Isometry3<f64>, Score)> = candidates.iter().map(|c| (c.0, c.1)).collect();
    for (i, (t, s)) in scored.iter().enumerate() {
        tracing::debug!(
            part = %part.name,
            candidate = i,
            translation_mm = ?(t.translation.vector * 1e3).as_slice(),
            rotation = ?t.rotation.scaled_axis().as_slice(),
            fitness = s.fitness,
            free_space = s.free_space,
            "candidate"
        );
    }
    let mut th = part.config.thresholds.clone();
    if th.ambiguity_radius <= 0.0 {
        th.ambiguity_radius = part.diameter();
    }
    let (best, verdict) = decide(&scored, &part.symmetries, &th);
    match best {
        Some(b) => Localization {
            verdict,
            t_scene_model: candidates[b].0,
            score: candidates[b].1,
            layers: candidates[b].2.clone(),
            hypotheses,
        },
        None => Localization {
            verdict: if hypotheses == 0 {
                Verdict::NotFound {
                    reason: "global registration found no hypothesis".into(),
                }
            } else {
                Verdict::NotFound {
                    reason: "ICP found too few correspondences from every start".into(),
                }
            },
            t_scene_model: init.copied().unwrap_or_else(Isometry3::identity),
            score: Score {
                fitness: 0.0,
                rmse: 0.0,
                coverage: 0.0,
                visible_points: 0,
                free_space: 0.0,
                occluded_points: 0,
                unmeasured_points: 0,
            },
            layers: Vec::new(),
            hypotheses,
        },
    }
}

/// Pose hypotheses from global registration (no initial pose), best first.
///
/// A near-planar part ([`PlanarPart`]) takes its face silhouettes' matches with the scene's
/// planar patches, best overlap first, when there is any; otherwise, and for every other part,
/// the part's global method runs. PPF: the vote clusters are pre-scored on the feature clouds
/// (fitness within two voxels, free space against the measured depth) and the best `hypotheses`
/// are returned; FPFH: the RANSAC hypotheses as they come.
pub fn global_hypotheses(
    part: &Part,
    scene: &PreparedScene,
) -> Result<Vec<Isometry3<f64>>, LocalizeError> {
    if scene.cloud.is_empty() {
        return Err(LocalizeError::EmptyScene);
    }
    let g = &part.config.global;
    if let Some(planar) = &part.planar {
        let viewpoint = nalgebra::Vector3::from(scene.view.viewpoint());
        let found = planar.hypotheses(&scene.target, &viewpoint);
        if !found.is_empty() {
            return Ok(found
                .into_iter()
                .take(g.hypotheses.max(1))
                .map(|m| m.t_scene_model)
                .collect());
        }
    }
    let Some(ppf_model) = part.ppf_model() else {
        let mut c = filter::voxel_downsample(&scene.cloud, g.voxel);
        estimate_normals(&mut c, 12, scene.view.viewpoint());
        let feat_scene = Target::from_cloud(&c)?;
        return Ok(register_global(&part.feature_model, &feat_scene, g)
            .into_iter()
            .map(|h| h.t_scene_model)
            .collect());
    };
    // The prepared scene's normals (fine scale, toward the sensor) averaged per voxel.
    let Some(scene_normals) = scene.target.normals.as_ref() else {
        return Ok(Vec::new());
    };
    let (ppf_points, ppf_normals) =
        ppf::downsample(&scene.target.points, scene_normals, ppf_model.sampling());
    let ppf_tree = super::kdtree::KdTree3::new(&ppf_points);
    let clusters = ppf::vote(
        ppf_model,
        &ppf_points,
        &ppf_normals,
        &ppf_tree,
        g.ref_step,
        (0.1 * ppf_model.diameter()).max(2.0 * ppf_model.sampling()),
        15f64.to_radians(),
    );
    let feat_scene = Target::from_cloud(&filter::voxel_downsample(&scene.cloud, g.voxel))?;
    let th = Thresholds {
        inlier_distance: 2.0 * g.voxel,
        ..part.config.thresholds.clone()
    };
    let mut scored: Vec<(f64, Isometry3<f64>)> = clusters
        .iter()
        .take(g.candidates.max(1))
        .map(|h| {
            let s = score_with_depth(
                &part.feature_model,
                &feat_scene,
                &h.t_scene_model,
                &th,
                Some(&scene.view),
                Some(&scene.depth),
            );
            // Explained surface, penalised by what lies in free space.
            (
                s.coverage * (1.0 - 4.0 * s.free_space).max(0.0),
                h.t_scene_model,
            )
        })
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    Ok(scored
        .into_iter()
        .filter(|s| s.0 > 0.0)
        .take(g.hypotheses.max(1))
        .map(|s| s.1)
        .collect())
}

/// One detection in a multi-part scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub part: String,
    pub localization: Localization,
}

/// Localize every part, up to `max_instances` instances each, by global registration, greedily:
/// each round localizes every part still in play in what is left of the scene, keeps the best
/// detection (highest fitness, found before ambiguous), removes the scene points it explains
/// (within 2 × its inlier distance) and goes on, until no part is found. A part is out of play
/// after a NotFound or `max_instances` detections. The free-space evidence stays that of the
/// whole capture.
pub fn localize_all(
    parts: &[Part],
    scene: &PreparedScene,
    max_instances: usize,
) -> Result<Vec<Detection>, LocalizeError> {
    let mut cloud = scene.cloud.clone();
    // One per point of `cloud`: the target holds every point of the prepared cloud.
    let mut capture_normals = scene.target.capture_normals.clone();
    let mut surface = scene.surface.points.clone();
    let mut measured = scene.measured.clone();
    let mut out: Vec<Detection> = Vec::new();
    let mut in_play = vec![max_instances > 0; parts.len()];
    loop {
        if cloud.len() < 10 {
            break;
        }
        let current = PreparedScene {
            target: Target::from_cloud_with(&cloud, capture_normals.as_deref())?,
            cloud: cloud.clone(),
            view: scene.view.clone(),
            depth: scene.depth.clone(),
            // the sample can run out before the voxel cloud does: the cloud then stands in
            surface: Target::from_cloud(&PointCloud::unordered(
                if surface.is_empty() {
                    cloud.points.clone()
                } else {
                    surface.clone()
                },
                cloud.frame.clone(),
            ))?,
            measured: measured.clone(),
            window: scene.window.clone(),
        };
        let mut best: Option<(usize, Localization)> = None;
        for (pi, part) in parts.iter().enumerate() {
            if !in_play[pi] {
                continue;
            }
            let loc = localize(part, &current, None)?;
            if matches!(loc.verdict, Verdict::NotFound { .. }) {
                in_play[pi] = false;
                continue;
            }
            let key = |l: &Localization| (u8::from(l.verdict.is_found()), l.score.fitness);
            let better = best.as_ref().is_none_or(|(_, b)| {
                let (kb, kl) = (key(b), key(&loc));
                kl.0.cmp(&kb.0).then(kl.1.total_cmp(&kb.1)).is_gt()
            });
            if better {
                best = Some((pi, loc));
            }
        }
        let Some((pi, loc)) = best else { break };
        let part = &parts[pi];
        let explained = super::icp::explained_target_points(
            &part.model,
            &current.target,
            &loc.t_scene_model,
            2.0 * part.config.thresholds.inlier_distance,
        );
        let mut keep = vec![true; cloud.len()];
        for i in explained {
            keep[i] = false;
        }
        let mut keep_surface = vec![true; surface.len()];
        for i in super::icp::explained_target_points(
            &part.model,
            &current.surface,
            &loc.t_scene_model,
            2.0 * part.config.thresholds.inlier_distance,
        ) {
            keep_surface[i] = false;
        }
        surface = (0..surface.len())
            .filter(|&i| keep_surface[i])
            .map(|i| surface[i])
            .collect();
        measured = unexplained(
            &measured,
            &part.model,
            &loc.t_scene_model,
            2.0 * part.config.thresholds.inlier_distance,
        );
        let idx: Vec<usize> = (0..cloud.len()).filter(|&i| keep[i]).collect();
        cloud = filter::select(&cloud, &idx);
        capture_normals = capture_normals.map(|n| idx.iter().map(|&i| n[i]).collect());
        out.push(Detection {
            part: part.name.clone(),
            localization: loc,
        });
        if out.iter().filter(|d| d.part == part.name).count() >= max_instances {
            in_play[pi] = false;
        }
    }
    Ok(out)
}

/// The `points` (scene frame) farther than `distance` from every point of `model` at
/// `t_scene_model`.
fn unexplained(
    points: &[[f32; 3]],
    model: &Model,
    t_scene_model: &Isometry3<f64>,
    distance: f64,
) -> Vec<[f32; 3]> {
    let tree = super::kdtree::KdTree3::new(&model.points);
    let t_model_scene = t_scene_model.inverse();
    let d2 = (distance * distance) as f32;
    points
        .par_iter()
        .filter(|q| {
            let m = t_model_scene * nalgebra::Point3::new(q[0] as f64, q[1] as f64, q[2] as f64);
            tree.nearest_within(&[m.x as f32, m.y as f32, m.z as f32], d2)
                .is_none()
        })
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_keeps_the_capture_normals_turned_toward_the_sensor() {
        // A 6 cm square 0.5 m in front of the camera (at the origin, looking along +z); the
        // capture's normals point away from the camera (+z) and one point has none.
        let mut points = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                points.push([i as f32 * 0.002 - 0.03, j as f32 * 0.002 - 0.03, 0.5]);
            }
        }
        let mut normals = vec![[0.0, 0.0, 1.0]; points.len()];
        normals[7] = [f32::NAN; 3];
        let cloud = PointCloud {
            normals: Some(normals),
            ..PointCloud::unordered(points, "camera")
        };
        let cfg = SceneConfig {
            voxel: 0.0,
            outliers: None,
            ..Default::default()
        };
        let scene = prepare_scene(&cloud, &cfg).unwrap();
        let kept = scene.target.capture_normals.as_ref().unwrap();
        assert_eq!(kept.len(), scene.cloud.len());
        assert!(
            kept.iter().all(|n| (n[2] + 1.0).abs() < 1e-5),
            "{:?}",
            &kept[..3]
        );
        // Without them, only estimated normals.
        let off = prepare_scene(
            &cloud,
            &SceneConfig {
                capture_normals: false,
                ..cfg
            },
        )
        .unwrap();
        assert!(off.target.capture_normals.is_none());
    }
}
