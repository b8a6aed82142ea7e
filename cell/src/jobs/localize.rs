//! The localize stage: the captured cloud moved into the robot's `base_link` frame through the
//! calibration (`T_base_camera`), cropped to the job's work volume, and the part found in it:
//! from the learned estimate when the part has a model (`[[parts]] estimator`), refined by its
//! ICP layers and verified; by global registration when it has none, or when the estimate
//! finds nothing or is not verified (`crate::pose::localize`).

use crate::pose::estimator::{Estimator, EstimatorError};
use crate::pose::filter::CropBox;
use crate::pose::icp::{default_layers, Layer, Method};
use crate::pose::io;
use crate::pose::localize::{
    localize, prepare_scene, Part, PartConfig, PreparedScene, SceneConfig,
};
use crate::pose::state::{StateModel, StateReport};
use crate::pose::verify::Verdict;
use crate::pose::visibility::with_image_size;
use cell_types::cell::CellDescription;
use cell_types::{Intrinsics, PointCloud};
use nalgebra::{Isometry3, Point3, Vector3};

/// The localization model of a part of the cell: its mesh sampled at diagonal / 250 (at least
/// 1.5 mm: a 1 m door at 1.5 mm would be 400 k model points, as in `cell pose eval`), the ICP
/// layers of `[[parts]] icp_layers` (distances, iterations and method over the default layer
/// settings), no symmetries unless `symmetry = "none"` says otherwise.
pub fn build_part(cell: &CellDescription, name: &str) -> Result<Part, String> {
    let file = cell.path.display().to_string();
    let p = cell.part(name).ok_or_else(|| {
        let known: Vec<&str> = cell.parts.iter().map(|p| p.name.as_str()).collect();
        format!(
            "part `{name}` is not in {file} (parts: {})",
            known.join(", ")
        )
    })?;
    if p.symmetry != "none" {
        return Err(format!(
            "{file}: parts.{name}.symmetry = \"{}\": only \"none\" is supported by the job pipeline",
            p.symmetry
        ));
    }
    let mesh = io::read_mesh(&p.mesh, 1.0).map_err(|e| format!("{}: {e}", p.mesh.display()))?;
    let (lo, hi) = mesh.bounds();
    let diagonal = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f64>().sqrt();
    let mut layers = default_layers();
    if !p.icp_layers.is_empty() {
        let defaults = default_layers();
        layers = p
            .icp_layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let base = defaults
                    .get(i)
                    .cloned()
                    .unwrap_or_else(|| defaults[defaults.len() - 1]);
                let method = match l.method.as_deref() {
                    None => Ok(base.method),
                    Some("point_to_point") => Ok(Method::PointToPoint),
                    Some("point_to_plane") => Ok(Method::PointToPlane),
                    Some("generalized") => Ok(Method::Generalized),
                    Some(m) => Err(format!(
                        "{file}: parts.{name}.icp_layers[{i}].method: unknown method `{m}` (point_to_point, point_to_plane, generalized)"
                    )),
                }?;
                Ok(Layer {
                    max_distance: l.max_distance,
                    max_iterations: l
                        .iterations
                        .map_or(base.max_iterations, |n| n as usize),
                    method,
                    ..base
                })
            })
            .collect::<Result<Vec<Layer>, String>>()?;
    }
    let config = PartConfig {
        spacing: 0.0015f64.max(diagonal / 250.0),
        layers,
        ..Default::default()
    };
    let spacing = config.spacing;
    let mut part = Part::from_mesh(name, &mesh, Vec::new(), config)
        .map_err(|e| format!("part {name}: {}: {e}", p.mesh.display()))?;
    part.states = StateModel::from_description(p, &part.model, spacing)
        .map_err(|e| format!("{file}: parts.{name}: {e}"))?;
    Ok(part)
}

/// `cloud` (camera frame) expressed in `base_link` through `T_base_camera`; normals rotated.
pub fn cloud_in_base(cloud: &PointCloud, t_base_camera: &Isometry3<f64>) -> PointCloud {
    let mut out = cloud.clone();
    for p in &mut out.points {
        if p.iter().all(|v| v.is_finite()) {
            let q = t_base_camera * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            *p = [q.x as f32, q.y as f32, q.z as f32];
        }
    }
    if let Some(ns) = out.normals.as_mut() {
        for n in ns {
            if n.iter().all(|v| v.is_finite()) {
                let m =
                    t_base_camera.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                *n = [m.x as f32, m.y as f32, m.z as f32];
            }
        }
    }
    out.frame = "base_link".into();
    out
}

/// What the localize stage found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Located {
    pub part: String,
    #[serde(rename = "T_base_part")]
    pub t_base_part: cell_types::Pose,
    pub fitness: f64,
    pub rmse_m: f64,
    pub coverage: f64,
    pub hypotheses: usize,
    /// Scene points used after cropping and downsampling.
    pub scene_points: usize,
    /// For a part with states: the state judged at the pose, the evidence for each component
    /// and the score of each state.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state: Option<StateReport>,
    /// Where the refinement started from.
    pub initial: Initial,
}

/// The start of a localization: the learned estimate, or global registration.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Initial {
    /// `learned estimate` or `global registration`.
    pub source: &'static str,
    /// For a part with a model: why global registration ran instead (nothing detected in the
    /// work volume, the estimate not verified after ICP, a capture the model does not fit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<String>,
    /// The estimate, `T_base_part`, and its confidence, when the model detected the part.
    #[serde(rename = "T_base_part", skip_serializing_if = "Option::is_none")]
    pub t_base_part: Option<cell_types::Pose>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// Time the estimate took (inference and decoding), ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimate_ms: Option<f64>,
}

impl Initial {
    /// Global registration, no estimate tried.
    pub(crate) fn global() -> Initial {
        Initial {
            source: "global registration",
            fallback: None,
            t_base_part: None,
            confidence: None,
            estimate_ms: None,
        }
    }
}

/// The learned estimate's inputs for one capture: the part's model and the capture's
/// intensity, pixel-aligned with the ordered cloud (one byte per pixel).
#[derive(Clone, Copy)]
pub struct EstimateInput<'a> {
    pub estimator: &'a Estimator,
    pub intensity: &'a [u8],
}

/// Intensity from an image of 1 (as is) or 3 channels (their mean), one byte per pixel.
pub fn intensity_of(channels: u8, data: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>, String> {
    match channels {
        1 => Ok(std::borrow::Cow::Borrowed(data)),
        3 => Ok(std::borrow::Cow::Owned(
            data.chunks_exact(3)
                .map(|c| ((c[0] as u16 + c[1] as u16 + c[2] as u16) / 3) as u8)
                .collect(),
        )),
        n => Err(format!(
            "an image of {n} channels (the estimator reads 1 or 3)"
        )),
    }
}

/// Why the part was not located.
#[derive(Clone, Debug, PartialEq)]
pub enum NotLocated {
    /// The capture had nothing inside the crop box.
    EmptyScene(String),
    NotFound(String),
    Ambiguous(String),
    Error(String),
}

/// The scene `part` is localized in: `cloud` (camera frame) moved into `base_link` through
/// `t_base_camera`, seen by a sensor with `intrinsics` (its field of view bounds which model
/// points can be seen; an image size it lacks is taken from an ordered cloud), cropped to `crop`
/// (`base_link`, min and max corners) when given, voxelized at the part's spacing.
pub fn prepare_capture(
    part: &Part,
    cloud: &PointCloud,
    intrinsics: Option<&Intrinsics>,
    t_base_camera: &Isometry3<f64>,
    crop: Option<([f64; 3], [f64; 3])>,
) -> Result<PreparedScene, NotLocated> {
    let base_cloud = cloud_in_base(cloud, t_base_camera);
    let mut cfg = SceneConfig {
        voxel: part.config.spacing,
        ..Default::default()
    };
    cfg.view.t_scene_camera = *t_base_camera;
    cfg.view.image = intrinsics.map(|k| with_image_size(k, cloud));
    cfg.crop = crop.map(|(lo, hi)| CropBox::aligned(lo, hi));
    prepare_scene(&base_cloud, &cfg).map_err(|e| NotLocated::EmptyScene(e.to_string()))
}

/// The learned estimate of `part`'s pose, `T_base_part`, in a capture: the detection of the
/// part with the highest confidence whose origin lies in `crop` (grown by a tenth of the
/// part's diameter: the estimate is rough). `Err` says why there is none; a model or runtime
/// failure is `NotLocated::Error`.
fn learned_estimate(
    part: &Part,
    input: &EstimateInput,
    cloud: &PointCloud,
    intrinsics: &Intrinsics,
    t_base_camera: &Isometry3<f64>,
    crop: Option<([f64; 3], [f64; 3])>,
) -> Result<Result<(Isometry3<f64>, f64), String>, NotLocated> {
    let (w, h) = (cloud.width, cloud.height);
    if cloud.points.len() != w * h || input.intensity.len() != w * h || h < 2 {
        return Ok(Err(format!(
            "the capture is not an ordered {w}×{h} cloud with an image of as many pixels"
        )));
    }
    let depth: Vec<f32> = cloud.points.iter().map(|p| p[2]).collect();
    let found = match input
        .estimator
        .detect(input.intensity, &depth, w, h, intrinsics)
    {
        Ok(d) => d,
        Err(EstimatorError::Input(m)) => return Ok(Err(m)),
        Err(e) => return Err(NotLocated::Error(e.to_string())),
    };
    let grow = 0.1 * part.diameter();
    let inside = |t: &Isometry3<f64>| {
        crop.is_none_or(|(lo, hi)| {
            (0..3).all(|k| {
                let v = t.translation.vector[k];
                v >= lo[k] - grow && v <= hi[k] + grow
            })
        })
    };
    // detect sorts by confidence, highest first
    Ok(found
        .iter()
        .filter(|d| d.part == part.name)
        .map(|d| (t_base_camera * d.t_camera_part, d.confidence))
        .find(|(t, _)| inside(t))
        .ok_or_else(|| format!("the model detected no `{}` in the work volume", part.name)))
}

/// Localize `part` in the scene of [`prepare_capture`]: from the learned estimate when
/// `estimate` is given (its ICP layers and verification from there), by global registration
/// when it is not, or when the estimate finds nothing or is not verified.
pub fn locate(
    part: &Part,
    cloud: &PointCloud,
    intrinsics: Option<&Intrinsics>,
    t_base_camera: &Isometry3<f64>,
    crop: Option<([f64; 3], [f64; 3])>,
    estimate: Option<EstimateInput>,
) -> Result<Located, NotLocated> {
    let scene = prepare_capture(part, cloud, intrinsics, t_base_camera, crop)?;
    let mut initial = Initial::global();
    let mut from_estimate = None;
    if let Some(input) = &estimate {
        let t = std::time::Instant::now();
        let est = match intrinsics {
            Some(k) => learned_estimate(part, input, cloud, k, t_base_camera, crop)?,
            None => Err("the capture has no intrinsics".to_string()),
        };
        initial.estimate_ms = Some(t.elapsed().as_secs_f64() * 1e3);
        match est {
            Ok((t_base_part, confidence)) => {
                initial.t_base_part = Some(cell_types::Pose(t_base_part));
                initial.confidence = Some(confidence);
                let loc = localize(part, &scene, Some(&t_base_part))
                    .map_err(|e| NotLocated::Error(e.to_string()))?;
                match loc.verdict {
                    Verdict::Found => {
                        initial.source = "learned estimate";
                        from_estimate = Some(loc);
                    }
                    Verdict::NotFound { reason } | Verdict::Ambiguous { reason } => {
                        initial.fallback =
                            Some(format!("the estimate was not verified after ICP: {reason}"))
                    }
                }
            }
            Err(why) => initial.fallback = Some(why),
        }
    }
    let loc = match from_estimate {
        Some(l) => l,
        None => localize(part, &scene, None).map_err(|e| NotLocated::Error(e.to_string()))?,
    };
    match loc.verdict {
        Verdict::Found => Ok(Located {
            state: part
                .states
                .as_ref()
                .map(|s| s.assess(&scene, &loc.t_scene_model, &part.config.thresholds)),
            part: part.name.clone(),
            t_base_part: cell_types::Pose(loc.t_scene_model),
            fitness: loc.score.fitness,
            rmse_m: loc.score.rmse,
            coverage: loc.score.coverage,
            hypotheses: loc.hypotheses,
            scene_points: scene.cloud.len(),
            initial,
        }),
        Verdict::NotFound { reason } => Err(NotLocated::NotFound(reason)),
        Verdict::Ambiguous { reason } => Err(NotLocated::Ambiguous(reason)),
    }
}
