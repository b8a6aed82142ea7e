//! The localization pipeline: prepare the scene (crop, drop invalid points, optional outlier
//! removal, voxel downsample, normals toward the sensor), get pose hypotheses (the caller's
//! initial pose, or global registration), refine each with the part's ICP layers, verify, and
//! for several parts/instances remove the explained scene points and go on.

use super::filter::{self, CropBox};
use super::global::{register_global, GlobalConfig};
use super::icp::{
    default_layers, register, Convergence, IcpError, Layer, LayerReport, Model, Target,
};
use super::mesh::Mesh;
use super::normals::estimate_normals;
use super::sample::{sample_surface_spacing, SampleError};
use super::verify::{decide, score, Score, Thresholds, Verdict};
use super::visibility::View;
use cell_types::PointCloud;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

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
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            crop: None,
            voxel: 0.002,
            normal_k: 12,
            outliers: Some((12, 3.0)),
            view: View::default(),
        }
    }
}

/// A scene ready for registration.
pub struct PreparedScene {
    pub cloud: PointCloud,
    pub target: Target,
    pub view: View,
}

/// Crop, clean, downsample and estimate normals.
pub fn prepare_scene(
    cloud: &PointCloud,
    cfg: &SceneConfig,
) -> Result<PreparedScene, LocalizeError> {
    let mut c = match &cfg.crop {
        Some(b) => filter::crop(cloud, b),
        None => filter::remove_invalid(cloud),
    };
    if c.is_empty() {
        return Err(LocalizeError::EmptyScene);
    }
    if cfg.voxel > 0.0 {
        c = filter::voxel_downsample(&c, cfg.voxel);
    }
    if let Some((k, r)) = cfg.outliers {
        c = filter::remove_statistical_outliers(&c, k, r).0;
    }
    if c.len() < 10 {
        return Err(LocalizeError::EmptyScene);
    }
    estimate_normals(&mut c, cfg.normal_k, cfg.view.viewpoint());
    let target = Target::from_cloud(&c)?;
    Ok(PreparedScene {
        cloud: c,
        target,
        view: cfg.view.clone(),
    })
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
        Ok(Part {
            name: name.to_string(),
            model,
            feature_model,
            symmetries,
            config,
        })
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
pub fn localize(
    part: &Part,
    scene: &PreparedScene,
    init: Option<&Isometry3<f64>>,
) -> Result<Localization, LocalizeError> {
    let starts: Vec<Isometry3<f64>> = match init {
        Some(t) => vec![*t],
        None => {
            let feat_scene = if !scene.cloud.is_empty() {
                let mut c = filter::voxel_downsample(&scene.cloud, part.config.global.voxel);
                estimate_normals(&mut c, 12, scene.view.viewpoint());
                Target::from_cloud(&c)?
            } else {
                return Err(LocalizeError::EmptyScene);
            };
            register_global(&part.feature_model, &feat_scene, &part.config.global)
                .into_iter()
                .map(|h| h.t_scene_model)
                .collect()
        }
    };
    let conv = Convergence::default();
    let mut candidates: Vec<(Isometry3<f64>, Score, Vec<LayerReport>)> = Vec::new();
    for s in &starts {
        match register(
            &part.model,
            &scene.target,
            s,
            &part.config.layers,
            &conv,
            Some(&scene.view),
        ) {
            Ok(r) => {
                let sc = score(
                    &part.model,
                    &scene.target,
                    &r.t_scene_model,
                    &part.config.thresholds,
                    Some(&scene.view),
                );
                candidates.push((r.t_scene_model, sc, r.layers));
            }
            Err(IcpError::TooFewCorrespondences { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    }
    let scored: Vec<(Isometry3<f64>, Score)> = candidates.iter().map(|c| (c.0, c.1)).collect();
    let (best, verdict) = decide(&scored, &part.symmetries, &part.config.thresholds);
    let hypotheses = starts.len();
    Ok(match best {
        Some(b) => Localization {
            verdict,
            t_scene_model: candidates[b].0,
            score: candidates[b].1,
            layers: candidates[b].2.clone(),
            hypotheses,
        },
        None => Localization {
            verdict: if starts.is_empty() {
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
            },
            layers: Vec::new(),
            hypotheses,
        },
    })
}

/// One detection in a multi-part scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub part: String,
    pub localization: Localization,
}

/// Localize every part, up to `max_instances` instances each, by global registration; after each
/// found instance the scene points it explains (within 2 × its inlier distance) are removed.
/// Returns the found (and ambiguous) detections; stops a part at its first NotFound.
pub fn localize_all(
    parts: &[Part],
    scene: &PreparedScene,
    max_instances: usize,
) -> Result<Vec<Detection>, LocalizeError> {
    let mut cloud = scene.cloud.clone();
    let mut out = Vec::new();
    for part in parts {
        for _ in 0..max_instances {
            if cloud.len() < 10 {
                break;
            }
            let target = Target::from_cloud(&cloud)?;
            let current = PreparedScene {
                cloud: cloud.clone(),
                target,
                view: scene.view.clone(),
            };
            let loc = localize(part, &current, None)?;
            if matches!(loc.verdict, Verdict::NotFound { .. }) {
                break;
            }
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
            let idx: Vec<usize> = (0..cloud.len()).filter(|&i| keep[i]).collect();
            cloud = filter::select(&cloud, &idx);
            out.push(Detection {
                part: part.name.clone(),
                localization: loc,
            });
        }
    }
    Ok(out)
}
