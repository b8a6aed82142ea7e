//! Domain-randomized training data for the learned initial pose estimate, written in the BOP
//! format (<https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md>) so
//! BOP tools and the project's training script read it.
//!
//! Every image is its own randomized cell, seeded from `(seed, image index)`, so a dataset is
//! the same whatever the thread count and any image can be rendered again alone:
//! - the cell's obstacles (table, carts, posts) with random reflectance;
//! - every part of the cell description, each present with probability [`PART_PRESENT`], at a
//!   random pose around its `[sim] part_placement` (translation spread widened to
//!   [`placement_spread`], yaw over the whole circle), in a random one of its states, parts kept
//!   apart; a part with no placement sits on the first cart's deck;
//! - up to [`MAX_DISTRACTORS`] distractor boxes and cylinders of random size and reflectance;
//! - the calibration board, sometimes;
//! - the camera looking at a random present part (or the cart) from a random direction above,
//!   1.1-2.2 of its diameters away (within 0.45-1.8 m), with a random roll, using the chosen sensor's measurement model with its
//!   depth noise scaled by a random factor;
//! - "lighting": a random gain, offset and colour tint on the rendered intensity, and pixel noise.
//!
//! Frames and units follow BOP: the world frame is the robot base, poses are model → camera
//! (`cam_R_m2c` row-major, `cam_t_m2c` in mm), models are in mm, depth is `u16` with
//! `depth_scale` mm per unit. Images are pinhole: the sensor's intrinsics scaled by `scale`,
//! distortion left out (BOP has no distortion model).

mod bop;

pub use bop::ObjectInfo;

use crate::sensors::{self, pixel_rays, Instance, Material, MeshBvh, Model, Scene};
use crate::world::shapes;
use crate::world::World;
use cell_types::cell::CellDescription;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use programs::mesh::TriMesh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Probability that a part is in an image (so the estimator also learns "not there").
pub const PART_PRESENT: f64 = 0.85;
/// Most distractor objects in one image.
pub const MAX_DISTRACTORS: usize = 5;
/// Images per BOP scene folder.
pub const IMAGES_PER_FOLDER: usize = 1000;
/// mm per unit of the depth PNGs (0.1 mm: up to 6.5 m).
pub const DEPTH_SCALE_MM: f64 = 0.1;
/// Camera distance to the point it looks at, in diameters of the part it looks at: at one
/// diameter a part about fills the demo sensor's image.
const CAMERA_DISTANCE: (f64, f64) = (1.1, 2.2);
/// ...kept within the sensors' working range (m).
const CAMERA_RANGE: (f64, f64) = (0.45, 1.8);
/// Elevation of the camera above the horizontal plane through that point (rad).
const CAMERA_ELEVATION: (f64, f64) = (0.7, 1.5);

/// What to generate.
#[derive(Clone, Debug)]
pub struct DatasetConfig {
    /// Number of images, each its own randomized cell.
    pub scenes: usize,
    pub seed: u64,
    /// Sensor whose model and intrinsics are used (default: the first one).
    pub sensor: Option<String>,
    /// Image scale against the sensor's resolution, in (0, 1].
    pub scale: f64,
    /// BOP split folder name (`train`, `val`, `test`).
    pub split: String,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            scenes: 100,
            seed: 0,
            sensor: None,
            scale: 0.5,
            split: "train".into(),
        }
    }
}

/// Why a dataset could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{0}")]
    Config(String),
    #[error("cell description: {0}")]
    Cell(String),
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
}

/// What was written.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DatasetSummary {
    pub out: PathBuf,
    pub split: String,
    pub images: usize,
    /// Annotated part instances, and those with at least one visible pixel.
    pub instances: usize,
    pub visible_instances: usize,
    pub objects: Vec<ObjectInfo>,
    pub width: u32,
    pub height: u32,
}

/// A part the generator places: its BOP object id, meshes and placement.
struct PartModel {
    obj_id: u32,
    name: String,
    mesh: Arc<MeshBvh>,
    /// The mesh (m, part frame): its vertices bound the mask's image rectangle, and it is
    /// written as the BOP model.
    trimesh: TriMesh,
    /// Radius of the part's footprint about its origin in its xy plane (m).
    radius: f64,
    /// Largest distance between two of its vertices (m).
    diameter: f64,
    around: Isometry3<f64>,
    spread_xy: [f64; 2],
    /// Per state: the fitted components' meshes and `T_part_component`.
    states: Vec<Vec<(Arc<MeshBvh>, Isometry3<f64>)>>,
}

/// Everything every image shares.
struct Setup {
    parts: Vec<PartModel>,
    obstacles: Vec<(Arc<MeshBvh>, Isometry3<f64>, String)>,
    board: Option<(Arc<MeshBvh>, Isometry3<f64>, sensors::Checker)>,
    k: Intrinsics,
    width: u32,
    height: u32,
    model: Model,
    rays: Vec<Vector3<f32>>,
}

/// Translation spread (m, each of x and y) of a part in the dataset: 2.5 × its `[sim]` spread,
/// at least 5 cm, so the estimator sees more than the cell's own placement.
pub fn placement_spread(sim_spread: f64) -> f64 {
    (2.5 * sim_spread).max(0.05)
}

/// The work volume (`base_link` min and max corners) a localizer of `part`, whose diameter
/// is `diameter`, should crop a dataset capture to: the region the dataset places it in
/// ([`placement_spread`] about its `[sim]` placement), grown by its radius and 5 cm, from 5 cm
/// below its placement height to a diameter above. `None` when the cell has no `[sim]`
/// placement of `part`.
pub fn work_volume(
    desc: &CellDescription,
    part: &str,
    diameter: f64,
) -> Option<([f64; 3], [f64; 3])> {
    let pl = desc
        .sim
        .as_ref()?
        .part_placement
        .iter()
        .find(|q| q.part == part)?;
    let c = pl.around.iso().translation.vector;
    let grow = 0.5 * diameter + 0.05;
    let sx = placement_spread(pl.spread.translation[0]) + grow;
    let sy = placement_spread(pl.spread.translation[1]) + grow;
    Some((
        [c.x - sx, c.y - sy, c.z - 0.05],
        [c.x + sx, c.y + sy, c.z + diameter],
    ))
}

fn load_mesh(path: &Path) -> Result<TriMesh, DatasetError> {
    programs::mesh::load_mesh(path, [1.0; 3]).map_err(|e| DatasetError::Cell(e.to_string()))
}

fn setup(desc: &CellDescription, cfg: &DatasetConfig) -> Result<Setup, DatasetError> {
    if cfg.scenes == 0 {
        return Err(DatasetError::Config("--scenes must be at least 1".into()));
    }
    if !(cfg.scale > 0.0 && cfg.scale <= 1.0) {
        return Err(DatasetError::Config(format!(
            "--scale must be in (0, 1], got {}",
            cfg.scale
        )));
    }
    if cfg.split.is_empty() || cfg.split.contains(['/', '\\']) || cfg.split.starts_with('.') {
        return Err(DatasetError::Config(format!(
            "--split must be a plain folder name, got `{}`",
            cfg.split
        )));
    }
    if desc.parts.is_empty() {
        return Err(DatasetError::Cell("the cell has no [[parts]]".into()));
    }
    let world = World::new(desc, Some(cfg.seed)).map_err(|e| DatasetError::Cell(e.to_string()))?;
    let sensor = match &cfg.sensor {
        Some(name) => world
            .sensor(name)
            .ok_or_else(|| DatasetError::Config(format!("no sensor named `{name}` in the cell")))?,
        None => world
            .sensors()
            .first()
            .ok_or_else(|| DatasetError::Cell("the cell has no [[sensors]]".into()))?,
    };
    let k0 = &sensor.intrinsics;
    let (w0, h0) = (k0.width.unwrap_or(0), k0.height.unwrap_or(0));
    let (width, height) = (
        ((w0 as f64 * cfg.scale).round() as u32).max(1),
        ((h0 as f64 * cfg.scale).round() as u32).max(1),
    );
    // Pixel centres scale about the image corner: (c + 0.5) · s − 0.5.
    let (sx, sy) = (width as f64 / w0 as f64, height as f64 / h0 as f64);
    let k = Intrinsics {
        width: Some(width),
        height: Some(height),
        ..Intrinsics::pinhole(
            k0.fx * sx,
            k0.fy * sy,
            (k0.cx + 0.5) * sx - 0.5,
            (k0.cy + 0.5) * sy - 0.5,
        )
    };
    let placements = desc
        .sim
        .as_ref()
        .map(|s| s.part_placement.clone())
        .unwrap_or_default();
    let first_cart = desc
        .obstacles
        .iter()
        .find(|o| o.name.contains("cart"))
        .map(|o| o.pose.0 * Isometry3::translation(0.0, 0.0, crate::parts::CART_DECK_HEIGHT));
    let mut parts = Vec::new();
    for (i, part) in desc.parts.iter().enumerate() {
        let mesh = load_mesh(&part.mesh)?;
        let radius = mesh
            .vertices
            .iter()
            .map(|v| v[0].hypot(v[1]))
            .fold(0.0, f64::max);
        let pl = placements.iter().find(|p| p.part == part.name);
        let (around, spread_xy) = match pl {
            Some(p) => (
                p.around.0,
                [
                    placement_spread(p.spread.translation[0]),
                    placement_spread(p.spread.translation[1]),
                ],
            ),
            None => (
                first_cart.unwrap_or_else(Isometry3::identity),
                [placement_spread(0.0); 2],
            ),
        };
        let mut states = Vec::new();
        let state_list: Vec<Vec<String>> = if part.states.is_empty() {
            vec![vec![]]
        } else {
            part.states.iter().map(|s| s.components.clone()).collect()
        };
        for comps in state_list {
            let mut v = Vec::new();
            for c in comps {
                let comp = part.component(&c).ok_or_else(|| {
                    DatasetError::Cell(format!(
                        "parts.{}: a state names component `{c}`, which is not declared",
                        part.name
                    ))
                })?;
                v.push((Arc::new(MeshBvh::new(&load_mesh(&comp.mesh)?)), comp.pose.0));
            }
            states.push(v);
        }
        parts.push(PartModel {
            obj_id: i as u32 + 1,
            name: part.name.clone(),
            mesh: Arc::new(MeshBvh::new(&mesh)),
            radius,
            diameter: bop::diameter(&mesh.vertices),
            trimesh: mesh,
            around,
            spread_xy,
            states,
        });
    }
    let mut obstacles = Vec::new();
    for ob in &desc.obstacles {
        let mesh =
            crate::world::shape_mesh(&ob.shape).map_err(|e| DatasetError::Cell(e.to_string()))?;
        obstacles.push((Arc::new(MeshBvh::new(&mesh)), ob.pose.0, ob.name.clone()));
    }
    let board = match (world.board(), world.t_base_target()) {
        (Some(c), Some(pose)) => {
            let s = c.square;
            let mesh = shapes::cuboid_mesh(
                [-2.0 * s, -2.0 * s, 0.0],
                [(c.cols as f64 + 1.0) * s, (c.rows as f64 + 1.0) * s, 0.005],
            );
            Some((Arc::new(MeshBvh::new(&mesh)), pose, c))
        }
        _ => None,
    };
    let rays = pixel_rays(&k, width, height);
    Ok(Setup {
        parts,
        obstacles,
        board,
        k,
        width,
        height,
        model: sensor.model.clone(),
        rays,
    })
}

/// One part instance in one image.
#[derive(Clone, Debug)]
pub struct Placed {
    pub obj_id: u32,
    pub part: String,
    /// `T_camera_part`.
    pub t_camera_part: Isometry3<f64>,
    /// Full silhouette (occlusion ignored), and the pixels where the part is what is seen.
    pub mask: Vec<bool>,
    pub mask_visib: Vec<bool>,
}

/// One rendered image with its annotations.
pub struct Image {
    /// The sensor's capture as rendered (its intensity before the lighting randomization).
    pub capture: sensors::Capture,
    pub rgb: Vec<u8>,
    /// Depth in units of [`DEPTH_SCALE_MM`], 0 = no measurement.
    pub depth: Vec<u16>,
    /// `T_base_camera`.
    pub t_base_camera: Isometry3<f64>,
    pub placed: Vec<Placed>,
    /// Index in `placed` of the part the camera looks at (at a point within 15 cm of its
    /// origin, from 0.45-1.8 m); `None` when no part was placed and it looks at the cart.
    pub aimed_at: Option<usize>,
}

/// Seed of image `index`: a counter-based mix, so images are independent of thread order.
fn image_seed(seed: u64, index: usize) -> u64 {
    sensors::splitmix_finalize(seed ^ (index as u64).wrapping_mul(sensors::GOLDEN_GAMMA))
}

fn scaled_noise(model: &Model, f: f64) -> Model {
    match model {
        Model::Ideal => Model::Ideal,
        Model::StructuredLight(s) => Model::StructuredLight(sensors::StructuredLight {
            noise_a: s.noise_a * f,
            noise_b: s.noise_b * f,
            ..s.clone()
        }),
        Model::Realsense(r) => Model::Realsense(sensors::Realsense {
            subpixel: r.subpixel * f,
            ..r.clone()
        }),
    }
}

/// Camera at `distance` from `target`, seen from (`azimuth`, `elevation`), z axis (OpenCV)
/// through the target, rotated `roll` about it: `T_base_camera`.
fn look_at(
    target: &Point3<f64>,
    azimuth: f64,
    elevation: f64,
    distance: f64,
    roll: f64,
) -> Isometry3<f64> {
    let dir = Vector3::new(
        elevation.cos() * azimuth.cos(),
        elevation.cos() * azimuth.sin(),
        elevation.sin(),
    );
    let eye = target + dir * distance;
    let z = -dir;
    // Any x perpendicular to z; the random roll makes the choice immaterial.
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = helper.cross(&z).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    let q = UnitQuaternion::from_rotation_matrix(&r)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
    Isometry3::from_parts(Translation3::from(eye.coords), q)
}

fn random_material(rng: &mut ChaCha8Rng, specular_p: f64) -> Material {
    Material {
        albedo: rng.random_range(0.25..0.95),
        specular: rng.random_bool(specular_p),
    }
}

/// Render image `index`.
fn render_image(s: &Setup, seed: u64, index: usize) -> Image {
    let mut rng = ChaCha8Rng::seed_from_u64(image_seed(seed, index));
    let mut instances = Vec::new();
    let mut labels = vec!["none".to_string()];
    let push = |labels: &mut Vec<String>, name: String, inst: Instance| {
        labels.push(name);
        Instance {
            label: (labels.len() - 1) as u16,
            ..inst
        }
    };
    for (mesh, pose, name) in &s.obstacles {
        let m = random_material(&mut rng, 0.1);
        instances.push(push(
            &mut labels,
            name.clone(),
            Instance {
                mesh: mesh.clone(),
                pose: *pose,
                label: 0,
                material: m,
                checker: None,
            },
        ));
    }
    if let Some((mesh, pose, checker)) = &s.board {
        if rng.random_bool(0.5) {
            instances.push(push(
                &mut labels,
                "calibration_target".into(),
                Instance {
                    mesh: mesh.clone(),
                    pose: *pose,
                    label: 0,
                    material: Material {
                        albedo: 0.9,
                        specular: false,
                    },
                    checker: Some(*checker),
                },
            ));
        }
    }
    // Parts, kept apart by their footprints.
    let mut footprints: Vec<(Vector3<f64>, f64)> = Vec::new();
    let mut placed_parts: Vec<(usize, Isometry3<f64>, u16)> = Vec::new();
    for (pi, p) in s.parts.iter().enumerate() {
        if !rng.random_bool(PART_PRESENT) {
            continue;
        }
        let mut pose = None;
        for _ in 0..50 {
            let dx = rng.random_range(-p.spread_xy[0]..=p.spread_xy[0]);
            let dy = rng.random_range(-p.spread_xy[1]..=p.spread_xy[1]);
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let t = Isometry3::from_parts(
                Translation3::from(p.around.translation.vector + Vector3::new(dx, dy, 0.0)),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * p.around.rotation,
            );
            let c = t.translation.vector;
            if footprints
                .iter()
                .all(|(o, r)| (o - c).xy().norm() > r + p.radius)
            {
                pose = Some(t);
                break;
            }
        }
        let Some(t_base_part) = pose else { continue };
        footprints.push((t_base_part.translation.vector, p.radius));
        let m = random_material(&mut rng, 0.2);
        let inst = push(
            &mut labels,
            p.name.clone(),
            Instance {
                mesh: p.mesh.clone(),
                pose: t_base_part,
                label: 0,
                material: m,
                checker: None,
            },
        );
        placed_parts.push((pi, t_base_part, inst.label));
        instances.push(inst);
        let state = rng.random_range(0..p.states.len());
        for (k, (cmesh, t_part_comp)) in p.states[state].iter().enumerate() {
            instances.push(push(
                &mut labels,
                format!("{}/component{k}", p.name),
                Instance {
                    mesh: cmesh.clone(),
                    pose: t_base_part * t_part_comp,
                    label: 0,
                    material: m,
                    checker: None,
                },
            ));
        }
    }
    // Distractors on the supports the parts use, kept off the parts.
    let n_distractors = rng.random_range(0..=MAX_DISTRACTORS);
    for d in 0..n_distractors {
        let p = &s.parts[rng.random_range(0..s.parts.len())];
        let size: [f64; 3] = [
            rng.random_range(0.03..0.15),
            rng.random_range(0.03..0.15),
            rng.random_range(0.03..0.15),
        ];
        let r = 0.5 * size[0].hypot(size[1]);
        let spread = p.spread_xy[0].max(p.spread_xy[1]) + p.radius;
        let mut pose = None;
        for _ in 0..20 {
            let dx = rng.random_range(-spread..=spread);
            let dy = rng.random_range(-spread..=spread);
            let c = p.around.translation.vector + Vector3::new(dx, dy, 0.0);
            if footprints
                .iter()
                .all(|(o, ro)| (o - c).xy().norm() > r + ro)
            {
                let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
                pose = Some(Isometry3::from_parts(
                    Translation3::from(c),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                ));
                footprints.push((c, r));
                break;
            }
        }
        let Some(pose) = pose else { continue };
        let mesh = if rng.random_bool(0.5) {
            shapes::cuboid_mesh(
                [-size[0] / 2.0, -size[1] / 2.0, 0.0],
                [size[0] / 2.0, size[1] / 2.0, size[2]],
            )
        } else {
            // Centred on its axis: lift it onto the support.
            let mut m = shapes::cylinder_mesh(size[0] / 2.0, size[2], 24);
            m.vertices.iter_mut().for_each(|v| v[2] += size[2] / 2.0);
            m
        };
        let m = random_material(&mut rng, 0.2);
        instances.push(push(
            &mut labels,
            format!("distractor{d}"),
            Instance {
                mesh: Arc::new(MeshBvh::new(&mesh)),
                pose,
                label: 0,
                material: m,
                checker: None,
            },
        ));
    }
    // Camera.
    let (looked_at, target, aimed_at) = if placed_parts.is_empty() {
        let p = &s.parts[rng.random_range(0..s.parts.len())];
        (p, p.around.translation.vector, None)
    } else {
        let k = rng.random_range(0..placed_parts.len());
        let (pi, t, _) = placed_parts[k];
        (&s.parts[pi], t.translation.vector, Some(k))
    };
    let distance = (looked_at.diameter * rng.random_range(CAMERA_DISTANCE.0..CAMERA_DISTANCE.1))
        .clamp(CAMERA_RANGE.0, CAMERA_RANGE.1);
    let target = Point3::from(target)
        + Vector3::new(
            rng.random_range(-0.08..0.08),
            rng.random_range(-0.08..0.08),
            rng.random_range(0.0..0.1),
        );
    let t_base_camera = look_at(
        &target,
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        rng.random_range(CAMERA_ELEVATION.0..CAMERA_ELEVATION.1),
        distance,
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    );
    let model = scaled_noise(&s.model, rng.random_range(0.5..2.0));
    let scene = Scene::new(instances, labels);
    let cap = sensors::render_with_rays(
        &scene,
        &t_base_camera,
        &s.k,
        s.width,
        s.height,
        &s.rays,
        &model,
        rng.random(),
    );
    // Lighting and imager randomization on the intensity.
    let gain: f64 = rng.random_range(0.6..1.4);
    let offset: f64 = rng.random_range(-20.0..20.0);
    let tint: [f64; 3] = [
        rng.random_range(0.85..1.15),
        rng.random_range(0.85..1.15),
        rng.random_range(0.85..1.15),
    ];
    let pixel_sigma: f64 = rng.random_range(0.0..4.0);
    let noise_seed: u64 = rng.random();
    let rgb: Vec<u8> = cap
        .intensity
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, &v)| {
            let mut r = ChaCha8Rng::seed_from_u64(noise_seed ^ i as u64);
            let base = v as f64 * gain + offset;
            tint.map(|t| {
                let n: f64 = r.random_range(-1.0..1.0) * pixel_sigma * 1.732;
                (base * t + n).round().clamp(0.0, 255.0) as u8
            })
        })
        .collect();
    let depth: Vec<u16> = cap
        .depth
        .iter()
        .map(|&z| {
            let units = (z as f64 * 1000.0 / DEPTH_SCALE_MM).round();
            // Beyond the format's 6.5 m there is no measurement rather than a wrong one.
            if z.is_finite() && z > 0.0 && units <= u16::MAX as f64 {
                units as u16
            } else {
                0
            }
        })
        .collect();
    let t_camera_base = t_base_camera.inverse();
    let placed = placed_parts
        .into_iter()
        .map(|(pi, t_base_part, label)| {
            let p = &s.parts[pi];
            let t_camera_part = t_camera_base * t_base_part;
            Placed {
                obj_id: p.obj_id,
                part: p.name.clone(),
                t_camera_part,
                mask: silhouette(s, p, &t_camera_part),
                mask_visib: cap.labels.iter().map(|&l| l == label).collect(),
            }
        })
        .collect();
    Image {
        capture: cap,
        rgb,
        depth,
        t_base_camera,
        placed,
        aimed_at,
    }
}

/// Renders images of randomized cells one at a time, as [`generate`] writes them: for
/// evaluating an estimator on fresh scenes without files.
pub struct Generator {
    setup: Setup,
    seed: u64,
}

impl Generator {
    pub fn new(desc: &CellDescription, cfg: &DatasetConfig) -> Result<Generator, DatasetError> {
        Ok(Generator {
            setup: setup(desc, cfg)?,
            seed: cfg.seed,
        })
    }

    /// Image `index` (the same as image `index` of a dataset with this seed and scale).
    pub fn image(&self, index: usize) -> Image {
        render_image(&self.setup, self.seed, index)
    }

    /// The pinhole intrinsics of the images.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.setup.k
    }
}

/// The part's full silhouette (occluders ignored): its mesh alone, cast over the image
/// rectangle its vertices project into.
fn silhouette(s: &Setup, p: &PartModel, t_camera_part: &Isometry3<f64>) -> Vec<bool> {
    let (w, h) = (s.width as usize, s.height as usize);
    let mut mask = vec![false; w * h];
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for v in &p.trimesh.vertices {
        let q = t_camera_part * Point3::from(*v);
        if q.z <= 1e-6 {
            // Part of it is behind the camera: search the whole image.
            (u0, v0, u1, v1) = (0.0, 0.0, w as f64, h as f64);
            break;
        }
        let (u, vv) = (s.k.fx * q.x / q.z + s.k.cx, s.k.fy * q.y / q.z + s.k.cy);
        u0 = u0.min(u);
        v0 = v0.min(vv);
        u1 = u1.max(u);
        v1 = v1.max(vv);
    }
    let clamp = |x: f64, n: usize| (x.max(0.0) as usize).min(n);
    let (c0, c1) = (clamp(u0.floor() - 1.0, w), clamp(u1.ceil() + 2.0, w));
    let (r0, r1) = (clamp(v0.floor() - 1.0, h), clamp(v1.ceil() + 2.0, h));
    if c0 >= c1 || r0 >= r1 {
        return mask;
    }
    let t_part_camera: Isometry3<f32> = t_camera_part.inverse().cast();
    let o = t_part_camera.translation.vector;
    mask.par_chunks_mut(w)
        .enumerate()
        .skip(r0)
        .take(r1 - r0)
        .for_each(|(r, row)| {
            for (c, m) in row.iter_mut().enumerate().take(c1).skip(c0) {
                let d = t_part_camera.rotation * s.rays[r * w + c];
                *m = p.mesh.cast(&o, &d, 100.0).is_some();
            }
        });
    mask
}

/// Write `cfg.scenes` images of randomized cells into `out` (BOP layout, see the module
/// docs); `on_image` is called after each image is written. `out` must not exist or be empty.
pub fn generate(
    desc: &CellDescription,
    cfg: &DatasetConfig,
    out: &Path,
    on_image: &(dyn Fn() + Sync),
) -> Result<DatasetSummary, DatasetError> {
    let s = setup(desc, cfg)?;
    bop::prepare_out(out)?;
    let objects = bop::write_models(out, &s.parts)?;
    bop::write_camera(out, &s.k)?;
    let folders = cfg.scenes.div_ceil(IMAGES_PER_FOLDER);
    let mut instances = 0;
    let mut visible = 0;
    for f in 0..folders {
        let first = f * IMAGES_PER_FOLDER;
        let last = (first + IMAGES_PER_FOLDER).min(cfg.scenes);
        let dir = out.join(&cfg.split).join(format!("{f:06}"));
        bop::make_folders(&dir)?;
        let records = (first..last)
            .into_par_iter()
            .map(|index| {
                let im = render_image(&s, cfg.seed, index);
                let im_id = index - first;
                let rec = bop::write_image(&dir, im_id, &im, &s)?;
                on_image();
                Ok(rec)
            })
            .collect::<Result<Vec<_>, DatasetError>>()?;
        for r in &records {
            instances += r.gt.len();
            visible += r.gt_info.iter().filter(|g| g.px_count_visib > 0).count();
        }
        bop::write_scene_json(&dir, &records)?;
    }
    bop::write_info(out, cfg, &objects, s.width, s.height)?;
    Ok(DatasetSummary {
        out: out.to_path_buf(),
        split: cfg.split.clone(),
        images: cfg.scenes,
        instances,
        visible_instances: visible,
        objects,
        width: s.width,
        height: s.height,
    })
}
