//! `cell pose localize --model MESH_OR_CLOUD --scene CLOUD [--init POSE.json] [--layers ...]`:
//! the pose T_scene_model of a model (mesh or cloud, frame `part`) in a scene cloud.
//! `--cell CELL.toml --part NAME` takes the model from a part of a cell description instead and,
//! for a part with states, judges its state at the pose found.
//!
//! Output: `{ "pose": POSE, "frame": "T_scene_model", "status", "fitness", "rmse", "coverage",
//! "layers": [...], "state": {...} }` (`state`: the state found, the evidence per component and
//! the score per state; only for a part with states). A part that is not found (or is
//! ambiguous), or whose state is ambiguous or not recognised, still prints its document, then
//! exits non-zero with the reason.

use crate::pose::filter::CropBox;
use crate::pose::icp::Layer;
use crate::pose::io;
use crate::pose::localize::{localize, prepare_scene, Part, PartConfig, SceneConfig};
use crate::pose::normals::estimate_normals;
use crate::pose::state::{Presence, StateModel, StateVerdict};
use crate::pose::verify::Verdict;
use crate::pose::visibility::with_image_size;
use anyhow::{bail, Context};
use cell_types::cell::CellDescription;
use cell_types::{Intrinsics, Pose};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct LocalizeArgs {
    /// Model: a mesh (.stl, .obj, .ply with faces) or a cloud (.ply, .pcd) in the part frame.
    #[arg(long, required_unless_present = "part", conflicts_with = "part")]
    pub model: Option<PathBuf>,
    /// A part of `--cell` instead of `--model`: its mesh is the model (the base, for a part
    /// with states) and its state is judged at the pose found.
    #[arg(long, requires = "cell")]
    pub part: Option<String>,
    /// The cell description of `--part`.
    #[arg(long, requires = "part")]
    pub cell: Option<PathBuf>,
    /// Scale applied to a mesh model (e.g. 0.001 for millimetres).
    #[arg(long, default_value_t = 1.0)]
    pub model_scale: f64,
    /// Scene cloud (.ply or .pcd), in the camera frame unless --camera-pose says otherwise.
    #[arg(long)]
    pub scene: PathBuf,
    /// Initial pose T_scene_model (pose file); global registration without it.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// ICP layers: JSON list (inline or a file), e.g.
    /// '[{"max_distance":0.05},{"max_distance":0.01,"method":"point_to_plane"}]'.
    #[arg(long)]
    pub layers: Option<String>,
    /// Voxel size of the scene for ICP (m).
    #[arg(long, default_value_t = 0.002)]
    pub voxel: f64,
    /// Model sample spacing (m).
    #[arg(long, default_value_t = 0.002)]
    pub spacing: f64,
    /// Axis-aligned crop box in the scene frame: xmin,ymin,zmin,xmax,ymax,zmax (m), e.g.
    /// `--crop=-0.3,-0.3,0.01,0.3,0.3,0.5` (with `=` when the first value is negative).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub crop: Option<Vec<f64>>,
    /// Sensor pose T_scene_camera (pose file); identity (scene in the camera frame) without it.
    #[arg(long)]
    pub camera_pose: Option<PathBuf>,
    /// The sensor's intrinsics (JSON: fx, fy, cx, cy, distortion, width, height, as `cell sim
    /// render` writes them; width and height may come from an ordered scene cloud): model
    /// points outside its image are not visible. Without it the field of view is unbounded,
    /// which pulls a part larger than the view toward the view's middle.
    #[arg(long)]
    pub intrinsics: Option<PathBuf>,
    /// Per-part thresholds and settings (JSON object of PartConfig fields: thresholds, global...).
    #[arg(long)]
    pub part_config: Option<PathBuf>,
}

/// The intrinsics file `path`, with the image size of `cloud` where the file has none.
fn read_intrinsics(path: &Path, cloud: &cell_types::PointCloud) -> anyhow::Result<Intrinsics> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let k: Intrinsics = serde_json::from_str(&text)
        .with_context(|| format!("{}: not intrinsics (fx, fy, cx, cy, ...)", path.display()))?;
    let k = with_image_size(&k, cloud);
    // an image size, when one is given at all, must be whole and positive
    k.check(k.width.is_some() || k.height.is_some())
        .map_err(|m| anyhow::anyhow!("{}: {m}", path.display()))?;
    Ok(k)
}

fn read_pose(path: &Path) -> anyhow::Result<Pose> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let pose: Pose = if path.extension().is_some_and(|e| e == "toml") {
        toml::from_str(&text).with_context(|| format!("{}: not a pose", path.display()))?
    } else {
        serde_json::from_str(&text).with_context(|| format!("{}: not a pose", path.display()))?
    };
    Ok(pose)
}

fn parse_layers(arg: &str) -> anyhow::Result<Vec<Layer>> {
    let (text, name) = if arg.trim_start().starts_with('[') {
        (arg.to_string(), "--layers".to_string())
    } else {
        (
            std::fs::read_to_string(arg)
                .with_context(|| format!("{arg}: cannot read layers file"))?,
            arg.to_string(),
        )
    };
    let layers: Vec<Layer> =
        serde_json::from_str(&text).with_context(|| format!("{name}: not a list of ICP layers"))?;
    if layers.is_empty() {
        bail!("{name}: the layer list is empty");
    }
    for (i, l) in layers.iter().enumerate() {
        if !(l.max_distance > 0.0 && l.max_distance.is_finite()) {
            bail!(
                "{name}: layer {i}: max_distance must be positive, got {}",
                l.max_distance
            );
        }
    }
    Ok(layers)
}

/// Load the model as a Part: a mesh is sampled, a cloud is used as is (normals estimated,
/// oriented away from its centroid, when the file has none).
fn load_part(model: &Path, args: &LocalizeArgs, config: PartConfig) -> anyhow::Result<Part> {
    let ext = model
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let is_mesh = match ext.as_str() {
        "stl" | "obj" | "dae" => true,
        "ply" => !io::ply::read(model)?.faces.is_empty(),
        _ => false,
    };
    if is_mesh {
        let mesh = io::read_mesh(model, args.model_scale)?;
        return Ok(Part::from_mesh("model", &mesh, Vec::new(), config)?);
    }
    let mut cloud = crate::pose::filter::remove_invalid(&io::read_cloud(model)?);
    if cloud.len() < 10 {
        bail!(
            "{}: model cloud has only {} valid points",
            model.display(),
            cloud.len()
        );
    }
    if cloud.normals.is_none() {
        let n = cloud.len() as f64;
        let c = cloud.points.iter().fold([0.0; 3], |a, p| {
            [
                a[0] + p[0] as f64 / n,
                a[1] + p[1] as f64 / n,
                a[2] + p[2] as f64 / n,
            ]
        });
        estimate_normals(&mut cloud, 12, c);
        for nrm in cloud.normals.as_mut().unwrap() {
            *nrm = nrm.map(|v| -v); // toward the centroid → flip to point outward
        }
    }
    Ok(Part::from_cloud("model", &cloud, Vec::new(), config)?)
}

pub fn run(args: &LocalizeArgs, json: bool) -> anyhow::Result<()> {
    let mut config: PartConfig = match &args.part_config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read", p.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a part configuration", p.display()))?
        }
        None => PartConfig::default(),
    };
    if let Some(l) = &args.layers {
        config.layers = parse_layers(l)?;
    }
    if args.spacing.is_nan() || args.spacing <= 0.0 || args.voxel.is_nan() || args.voxel < 0.0 {
        bail!("--spacing must be positive and --voxel non-negative");
    }
    config.spacing = args.spacing;
    let described = match (&args.cell, &args.part) {
        (Some(cell), Some(name)) => {
            let cell = CellDescription::load(cell)?;
            let p = cell.part(name).cloned().ok_or_else(|| {
                let known: Vec<&str> = cell.parts.iter().map(|p| p.name.as_str()).collect();
                anyhow::anyhow!(
                    "--part {name}: not a part of {} (parts: {})",
                    cell.path.display(),
                    known.join(", ")
                )
            })?;
            Some(p)
        }
        _ => None,
    };
    let model = match (&args.model, &described) {
        (Some(m), _) => m.clone(),
        (None, Some(p)) => p.mesh.clone(),
        (None, None) => bail!("give --model, or --cell and --part"),
    };
    let mut part = load_part(&model, args, config)?;
    if let Some(p) = &described {
        part.states = StateModel::from_description(p, &part.model, args.spacing)
            .map_err(|e| anyhow::anyhow!("--part {}: {e}", p.name))?;
    }
    let scene_cloud = io::read_cloud(&args.scene)?;
    let mut scfg = SceneConfig {
        voxel: args.voxel,
        ..SceneConfig::default()
    };
    if let Some(c) = &args.crop {
        if c.len() != 6 || c.iter().any(|v| !v.is_finite()) || (0..3).any(|k| c[k] > c[k + 3]) {
            anyhow::bail!(
                "--crop: need six finite numbers xmin,ymin,zmin,xmax,ymax,zmax (m) with each min <= max, got {c:?}"
            );
        }
        scfg.crop = Some(CropBox::aligned([c[0], c[1], c[2]], [c[3], c[4], c[5]]));
    }
    if let Some(p) = &args.camera_pose {
        scfg.view.t_scene_camera = read_pose(p)?.0;
    }
    if let Some(p) = &args.intrinsics {
        scfg.view.image = Some(read_intrinsics(p, &scene_cloud)?);
    }
    let scene =
        prepare_scene(&scene_cloud, &scfg).with_context(|| format!("{}", args.scene.display()))?;
    let init = match &args.init {
        Some(p) => Some(read_pose(p)?.0),
        None => None,
    };
    let loc = localize(&part, &scene, init.as_ref())?;
    let pose = Pose(loc.t_scene_model);
    let (status, mut reason) = match &loc.verdict {
        Verdict::Found => ("found", None),
        Verdict::NotFound { reason } => ("not_found", Some(reason.clone())),
        Verdict::Ambiguous { reason } => ("ambiguous", Some(reason.clone())),
    };
    let state = match (&part.states, &loc.verdict) {
        (Some(states), Verdict::Found) => {
            Some(states.assess(&scene, &loc.t_scene_model, &part.config.thresholds))
        }
        _ => None,
    };
    if let Some(r) = &state {
        reason = match &r.verdict {
            StateVerdict::Found { .. } => None,
            StateVerdict::Ambiguous { reason, .. } => Some(format!("state ambiguous: {reason}")),
            StateVerdict::Unrecognised { reason } => {
                Some(format!("state not recognised: {reason}"))
            }
        };
    }
    let mut doc = serde_json::json!({
        "pose": pose,
        "frame": "T_scene_model",
        "status": status,
        "reason": reason,
        "fitness": loc.score.fitness,
        "rmse": loc.score.rmse,
        "coverage": loc.score.coverage,
        "hypotheses": loc.hypotheses,
        "layers": loc.layers,
    });
    if let Some(r) = &state {
        doc["state"] = serde_json::to_value(r)?;
    }
    crate::cli::emit(json, &doc, || {
        let mut s = format!(
            "{status}: T_scene_model {pose}\nfitness {:.3}, inlier RMSE {:.3} mm, coverage {:.3}\n",
            loc.score.fitness,
            loc.score.rmse * 1e3,
            loc.score.coverage
        );
        for (i, l) in loc.layers.iter().enumerate() {
            s += &format!(
                "layer {i}: max {:.1} mm, {:?}, {} iterations{}, fitness {:.3}, RMSE {:.3} mm\n",
                l.max_distance * 1e3,
                l.method,
                l.iterations,
                if l.converged { " (converged)" } else { "" },
                l.fitness,
                l.rmse * 1e3
            );
        }
        if let Some(r) = &state {
            match &r.verdict {
                StateVerdict::Found { state, confidence } => {
                    s += &format!("state {state} (confidence {confidence:.2})\n")
                }
                StateVerdict::Ambiguous { .. } => s += "state ambiguous\n",
                StateVerdict::Unrecognised { .. } => s += "state not recognised\n",
            }
            for e in &r.components {
                let t = &e.tally;
                s += &format!(
                    "component {}: {}: {} measured, {} in free space, {} occluded, {} not measured of {} visible\n",
                    e.component,
                    match &e.presence {
                        Presence::Present => "fitted".to_string(),
                        Presence::Absent => "missing".to_string(),
                        Presence::Undecided { why } => format!("undecided ({why})"),
                    },
                    t.explained,
                    t.in_free_space,
                    t.occluded,
                    t.unmeasured,
                    t.visible
                );
            }
            for st in &r.states {
                s += &format!(
                    "state {}: fitness {:.3}, RMSE {:.3} mm, free space {:.3}{}\n",
                    st.state,
                    st.fitness,
                    st.rmse_m * 1e3,
                    st.free_space,
                    if st.consistent {
                        ", agrees with the evidence"
                    } else {
                        ""
                    }
                );
            }
        }
        s.trim_end().to_string()
    });
    match reason {
        None => Ok(()),
        Some(r) if status == "found" => bail!("{}: {r}", args.scene.display()),
        Some(r) => bail!("{}: part {status}: {r}", args.scene.display()),
    }
}
