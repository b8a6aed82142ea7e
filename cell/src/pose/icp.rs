//! Layered ICP: the sampled model (source) is registered to the scene (target), each layer
//! starting from the previous layer's pose, with a shrinking maximum correspondence distance.
//!
//! Methods: point-to-point (closed-form weighted Kabsch/SVD), point-to-plane (Gauss-Newton on
//! the 6×6 normal equations, target normals), generalized ICP (plane-to-plane, covariances from
//! the normals, Segal et al. 2009). Robust kernels (Huber, Tukey, Cauchy) reweight the residuals
//! (IRLS). Correspondences are nearest neighbours in a KD-tree, found in parallel. Only model
//! points visible from the sensor at the current pose take part (see [`super::visibility`]).

use super::kdtree::KdTree3;
use super::visibility::{visible_points, View};
use super::warm_nn::{Known, NeighbourGraph};
use cell_types::PointCloud;
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// ICP error model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    PointToPoint,
    #[default]
    PointToPlane,
    Generalized,
}

/// Robust kernel on the residual; the parameter is a scale in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    #[default]
    None,
    Huber(f64),
    Tukey(f64),
    Cauchy(f64),
}

impl Kernel {
    /// IRLS weight of a residual of magnitude `r` (m).
    pub fn weight(&self, r: f64) -> f64 {
        let r = r.abs();
        match *self {
            Kernel::None => 1.0,
            Kernel::Huber(k) => {
                if r <= k {
                    1.0
                } else {
                    k / r
                }
            }
            Kernel::Tukey(k) => {
                if r < k {
                    let u = 1.0 - (r / k).powi(2);
                    u * u
                } else {
                    0.0
                }
            }
            Kernel::Cauchy(k) => 1.0 / (1.0 + (r / k).powi(2)),
        }
    }
}

fn default_iterations() -> usize {
    30
}

fn default_normal_angle() -> f64 {
    20f64.to_radians()
}

/// One ICP layer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layer {
    /// Maximum correspondence distance (m).
    pub max_distance: f64,
    #[serde(default = "default_iterations")]
    pub max_iterations: usize,
    #[serde(default)]
    pub method: Method,
    #[serde(default)]
    pub kernel: Kernel,
    /// Correspondences whose model and scene normals differ by more than this (rad) are
    /// dropped (when the scene has normals): it keeps points near an edge from pairing with the
    /// neighbouring face.
    #[serde(default = "default_normal_angle")]
    pub max_normal_angle: f64,
    /// Trimming: each iteration drops the correspondences farther than this multiple of the
    /// median correspondence distance (never below two model spacings). A wide layer otherwise
    /// pairs model points hidden by clutter (or missing from the capture) with the clutter next
    /// to them, and on a part whose surface leaves a direction weakly constrained (a cylinder's
    /// arc) those few wrong pairs drag the pose along it. `None` keeps every pair within
    /// `max_distance`.
    #[serde(default)]
    pub trim: Option<f64>,
    /// Point-to-plane only: weight of a point-to-point term added to each correspondence. A
    /// curved or prismatic part (a cylinder patch) leaves the slide along its axis and arc
    /// constrained only by its narrow edges; the planar residual is blind there, so small
    /// sampling biases move the pose freely. A small point term makes those directions
    /// observable while the planar term still dominates the well-constrained ones. 0 is pure
    /// point-to-plane.
    #[serde(default)]
    pub point_weight: f64,
    /// At most this many (visible) model points take part, evenly strided. A wide layer only
    /// has to bring the pose into the next layer's basin, which a few thousand points do as
    /// well as all of them at a fraction of the cost; the last layer should keep every point
    /// (`None`), since it sets the accuracy.
    #[serde(default)]
    pub max_points: Option<usize>,
    /// A fine layer starts within a few millimetres of the pose and sets its accuracy, so it
    /// uses the capture's own normals when the scene has them ([`Target::capture_normals`]). A
    /// sensor computes its normals on the full-resolution surface, while normals estimated over
    /// the voxel grid span about two voxels and blend a face with the one beyond a crease. On a
    /// plate seen from above, whose in-plane pose hangs on the few wall points at its holes and
    /// outline, the blended normals left 1 mm and 0.2° of error from the true pose, and the
    /// capture's 0.2 mm and 0.02-0.15° (demo capture, 2 mm voxels). Wide layers keep the blended
    /// ones: with the capture's normals in every layer, ICP from the plate's global hypotheses
    /// did not converge to it.
    ///
    /// `None`: fine when `max_distance` is at most [`FINE_BELOW`].
    #[serde(default)]
    pub fine: Option<bool>,
}

/// Layers this narrow (m) or narrower are fine unless they say otherwise ([`Layer::fine`]).
pub const FINE_BELOW: f64 = 0.005;

impl Layer {
    pub fn new(max_distance: f64, max_iterations: usize, method: Method) -> Self {
        Layer {
            max_distance,
            max_iterations,
            method,
            kernel: Kernel::None,
            max_normal_angle: default_normal_angle(),
            trim: None,
            point_weight: 0.0,
            max_points: None,
            fine: None,
        }
    }

    /// Whether this is a fine layer ([`Layer::fine`]).
    pub fn is_fine(&self) -> bool {
        self.fine.unwrap_or(self.max_distance <= FINE_BELOW)
    }
}

/// The layers used when a part names none: 50 mm → 10 mm → 3 mm (DESIGN §4), point-to-plane,
/// the two wide ones trimmed at 3 × the median distance, the last with a Huber kernel.
pub fn default_layers() -> Vec<Layer> {
    vec![
        Layer {
            trim: Some(3.0),
            ..Layer::new(0.05, 30, Method::PointToPlane)
        },
        Layer {
            trim: Some(3.0),
            ..Layer::new(0.01, 30, Method::PointToPlane)
        },
        Layer {
            kernel: Kernel::Huber(0.001),
            ..Layer::new(0.003, 30, Method::PointToPlane)
        },
    ]
}

/// Convergence: a layer stops when an update moves less than both `translation` (m) and
/// `rotation` (rad), or the RMSE changes by less than `relative_rmse` (relative).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Convergence {
    pub translation: f64,
    pub rotation: f64,
    pub relative_rmse: f64,
}

impl Default for Convergence {
    fn default() -> Self {
        Convergence {
            translation: 1e-7,
            rotation: 1e-7,
            relative_rmse: 1e-7,
        }
    }
}

impl Convergence {
    /// Whether the iteration that applied `dt` with inlier RMSE `rmse` ends the layer: the
    /// update is below both step sizes, or the RMSE changed by less than `relative_rmse` of
    /// `prev_rmse` (the last iteration's, updated here).
    fn reached(&self, dt: &Isometry3<f64>, rmse: f64, prev_rmse: &mut f64) -> bool {
        let small =
            dt.translation.vector.norm() < self.translation && dt.rotation.angle() < self.rotation;
        let flat = prev_rmse.is_finite()
            && (*prev_rmse - rmse).abs() <= self.relative_rmse * prev_rmse.max(1e-12);
        *prev_rmse = rmse;
        small || flat
    }
}

/// The model: points and unit normals in the `part` frame, and its mean sample spacing.
#[derive(Clone, Debug)]
pub struct Model {
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Mean nearest-neighbour distance between samples (m).
    pub spacing: f64,
}

/// Why registration could not run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IcpError {
    #[error("{0} cloud has no normals (needed for this method)")]
    MissingNormals(&'static str),
    #[error("{0} cloud is empty")]
    Empty(&'static str),
    #[error(
        "layer {layer}: only {found} correspondences within {max_distance} m (at least 6 needed)"
    )]
    TooFewCorrespondences {
        layer: usize,
        found: usize,
        max_distance: f64,
    },
    #[error("layer {layer}: max_distance must be positive and finite, got {value}")]
    BadLayer { layer: usize, value: f64 },
}

impl Model {
    /// From a cloud with normals (e.g. [`super::sample::sample_surface`]); invalid points dropped.
    pub fn from_cloud(cloud: &PointCloud) -> Result<Self, IcpError> {
        let normals = cloud
            .normals
            .as_ref()
            .ok_or(IcpError::MissingNormals("model"))?;
        let mut points = Vec::new();
        let mut nrm = Vec::new();
        for (p, n) in cloud.points.iter().zip(normals) {
            if p.iter().chain(n.iter()).all(|v| v.is_finite()) {
                points.push(*p);
                nrm.push(*n);
            }
        }
        if points.is_empty() {
            return Err(IcpError::Empty("model"));
        }
        let spacing = mean_spacing(&points, &KdTree3::new(&points));
        Ok(Model {
            points,
            normals: nrm,
            spacing,
        })
    }

    /// Indices visible from `view` with the model at `t_scene_model`; all points without a view.
    pub fn visible(&self, t_scene_model: &Isometry3<f64>, view: Option<&View>) -> Vec<usize> {
        match view {
            Some(v) => visible_points(&self.points, &self.normals, self.spacing, t_scene_model, v),
            None => (0..self.points.len()).collect(),
        }
    }
}

/// Mean nearest-neighbour distance (m) over at most about 2000 evenly strided points.
fn mean_spacing(points: &[[f32; 3]], tree: &KdTree3) -> f64 {
    let step = (points.len() / 2000).max(1);
    let probe: Vec<f64> = points
        .iter()
        .step_by(step)
        .map(|p| {
            tree.knn(p, 2)
                .get(1)
                .map(|r| (r.1 as f64).sqrt())
                .unwrap_or(0.0)
        })
        .collect();
    (probe.iter().sum::<f64>() / probe.len().max(1) as f64).max(1e-6)
}

/// The scene: points, normals (for point-to-plane and GICP) and a KD-tree over the points.
pub struct Target {
    pub points: Vec<[f32; 3]>,
    /// Mean nearest-neighbour distance between the points (m): about the voxel edge of a
    /// downsampled capture.
    pub spacing: f64,
    pub normals: Option<Vec<[f32; 3]>>,
    pub tree: KdTree3,
    /// The capture's own normals (the sensor's, averaged per voxel), for fine layers
    /// ([`Layer::is_fine`]); `None` when the capture had none.
    pub capture_normals: Option<Vec<[f32; 3]>>,
    /// Neighbour graph for warm-started nearest-neighbour search, built on the first
    /// registration that uses it ([`Target::neighbour_graph`]).
    neighbours: OnceLock<NeighbourGraph>,
}

impl Target {
    /// From a cloud (invalid points dropped).
    pub fn from_cloud(cloud: &PointCloud) -> Result<Self, IcpError> {
        Self::from_cloud_with(cloud, None)
    }

    /// From a cloud whose normals are estimated, with the capture's normals (one per cloud point)
    /// for the fine layers.
    pub fn from_cloud_with(
        cloud: &PointCloud,
        capture_normals: Option<&[[f32; 3]]>,
    ) -> Result<Self, IcpError> {
        let keep: Vec<usize> = (0..cloud.len())
            .filter(|&i| cloud.points[i].iter().all(|v| v.is_finite()))
            .collect();
        if keep.is_empty() {
            return Err(IcpError::Empty("scene"));
        }
        let points: Vec<[f32; 3]> = keep.iter().map(|&i| cloud.points[i]).collect();
        let normals = cloud
            .normals
            .as_ref()
            .map(|n| keep.iter().map(|&i| n[i]).collect());
        let capture_normals = capture_normals
            .filter(|n| n.len() == cloud.len())
            .map(|n| keep.iter().map(|&i| n[i]).collect());
        let tree = KdTree3::new(&points);
        Ok(Target {
            spacing: mean_spacing(&points, &tree),
            points,
            normals,
            tree,
            capture_normals,
            neighbours: OnceLock::new(),
        })
    }

    /// A copy with a KD-tree of its own and no neighbour graph yet: what a fresh capture of
    /// the same points costs before its first registration (the refinement benchmark times a
    /// registration from scratch with it).
    pub fn rebuilt(&self) -> Target {
        Target {
            points: self.points.clone(),
            spacing: self.spacing,
            normals: self.normals.clone(),
            tree: KdTree3::new(&self.points),
            capture_normals: self.capture_normals.clone(),
            neighbours: OnceLock::new(),
        }
    }

    /// The scene's neighbour graph for warm-started nearest neighbours, built on first use.
    pub fn neighbour_graph(&self) -> &NeighbourGraph {
        self.neighbours
            .get_or_init(|| NeighbourGraph::new(&self.points, &self.tree))
    }

    /// The normals a layer uses: the capture's in fine layers when there are any, else the
    /// estimated ones.
    fn normals_for(&self, fine: bool) -> Option<&Vec<[f32; 3]>> {
        match (&self.capture_normals, fine) {
            (Some(n), true) => Some(n),
            _ => self.normals.as_ref(),
        }
    }
}

impl Target {
    /// Indices of the scene points within `radius` (m) of `center`.
    pub fn within_radius(&self, center: &Vector3<f64>, radius: f64) -> Vec<usize> {
        self.tree
            .within(
                &[center.x as f32, center.y as f32, center.z as f32],
                radius as f32,
            )
            .into_iter()
            .map(|r| r.0)
            .collect()
    }
}

/// Result of one layer.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LayerReport {
    pub max_distance: f64,
    pub method: Method,
    pub iterations: usize,
    pub converged: bool,
    /// Fraction of the visible model points with a correspondence within `max_distance`.
    pub fitness: f64,
    /// RMS distance of those correspondences (m).
    pub rmse: f64,
    pub correspondences: usize,
    pub visible_points: usize,
}

/// Result of a layered registration.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    pub t_scene_model: Isometry3<f64>,
    pub layers: Vec<LayerReport>,
}

impl IcpResult {
    pub fn fitness(&self) -> f64 {
        self.layers.last().map(|l| l.fitness).unwrap_or(0.0)
    }
    pub fn rmse(&self) -> f64 {
        self.layers.last().map(|l| l.rmse).unwrap_or(0.0)
    }
}

#[derive(Clone, Copy)]
struct Corr {
    src: u32,
    tgt: u32,
    d2: f32,
}

fn v3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Nearest-neighbour pairs of the `source` model points within `max_distance`, dropping those
/// whose model normal and target normal (from `normals`, when given) differ by more than
/// `max_normal_angle`. With `known` (one entry per source point: what its last search proved,
/// [`Known::NOTHING`] at first), the search starts from there
/// ([`NeighbourGraph::nearest_within`], exact) and `known` is updated.
#[allow(clippy::too_many_arguments)]
fn correspondences(
    model: &Model,
    source: &[usize],
    target: &Target,
    normals: Option<&Vec<[f32; 3]>>,
    t: &Isometry3<f64>,
    max_distance: f64,
    max_normal_angle: f64,
    known: Option<&mut [Known]>,
) -> Vec<Corr> {
    let max2 = (max_distance * max_distance) as f32;
    let cos_min = max_normal_angle.cos();
    let check_normals = max_normal_angle < std::f64::consts::PI;
    let accept = |i: usize, j: usize, d2: f32| {
        if d2 > max2 {
            return None;
        }
        if check_normals {
            if let Some(tn) = normals {
                let ns = t.rotation * v3(&model.normals[i]);
                if ns.dot(&v3(&tn[j])) < cos_min {
                    return None;
                }
            }
        }
        Some(Corr {
            src: i as u32,
            tgt: j as u32,
            d2,
        })
    };
    let moved = |i: usize| {
        let p = t * Point3::from(v3(&model.points[i]));
        [p.x as f32, p.y as f32, p.z as f32]
    };
    match known {
        None => source
            .par_iter()
            .with_min_len(256)
            .filter_map(|&i| {
                let (j, d2) = target.tree.nearest(&moved(i))?;
                accept(i, j, d2)
            })
            .collect(),
        Some(known) => {
            let graph = target.neighbour_graph();
            let max = max_distance as f32;
            source
                .par_iter()
                .zip(known.par_iter_mut())
                .with_min_len(256)
                .filter_map(|(&i, known)| {
                    let (j, d2) = graph.nearest_within(
                        &target.points,
                        &target.tree,
                        &moved(i),
                        max,
                        known,
                    )?;
                    accept(i, j as usize, d2)
                })
                .collect()
        }
    }
}

/// Plane-like covariance of a point with unit normal `n`: ε along the normal, 1 in the plane.
fn plane_cov(n: &Vector3<f64>) -> Matrix3<f64> {
    const EPS: f64 = 1e-3;
    Matrix3::identity() - n * n.transpose() * (1.0 - EPS)
}

fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// One update `dT` (scene frame, applied on the left: T ← dT·T) for the given correspondences.
fn step(
    layer: &Layer,
    model: &Model,
    target: &Target,
    normals: Option<&Vec<[f32; 3]>>,
    t: &Isometry3<f64>,
    corr: &[Corr],
    held: Option<&HeldMotion>,
) -> Option<Isometry3<f64>> {
    let (method, kernel, point_weight) = (layer.method, layer.kernel, layer.point_weight);
    let moved = |c: &Corr| (t * Point3::from(v3(&model.points[c.src as usize]))).coords;
    match method {
        Method::PointToPoint => {
            let src: Vec<Vector3<f64>> = corr.iter().map(moved).collect();
            let w: Vec<f64> = corr
                .iter()
                .map(|c| kernel.weight((c.d2 as f64).sqrt()))
                .collect();
            let ws: f64 = w.iter().sum();
            if ws <= 0.0 {
                return None;
            }
            let q: Vec<Vector3<f64>> = corr
                .iter()
                .map(|c| v3(&target.points[c.tgt as usize]))
                .collect();
            let mp = src
                .iter()
                .zip(&w)
                .map(|(p, w)| p * *w)
                .sum::<Vector3<f64>>()
                / ws;
            let mq = q.iter().zip(&w).map(|(p, w)| p * *w).sum::<Vector3<f64>>() / ws;
            let mut h = Matrix3::zeros();
            for ((p, q), w) in src.iter().zip(&q).zip(&w) {
                h += (q - mq) * (p - mp).transpose() * *w;
            }
            let r = kabsch_rotation(&h)?;
            let tr = mq - r * mp;
            Some(Isometry3::from_parts(
                Translation3::from(tr),
                cell_types::pose::rotation_from_matrix(&r),
            ))
        }
        Method::PointToPlane | Method::Generalized => {
            let tn = normals?;
            let rot = t.rotation;
            // The linearisation point: the correspondences' centroid (the mean of the model
            // points, moved), so that rotation and translation are well separated.
            let model_sum = corr
                .iter()
                .map(|c| v3(&model.points[c.src as usize]))
                .sum::<Vector3<f64>>();
            let centroid = (t * Point3::from(model_sum / corr.len() as f64)).coords;
            // Summed per chunk in a plain loop (see `point_to_plane_pass`).
            let (h, g) = corr
                .par_chunks(CHUNK)
                .map(|chunk| {
                    let (mut h, mut g) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
                    for c in chunk {
                        let p = &moved(c);
                        let q = v3(&target.points[c.tgt as usize]);
                        let n = v3(&tn[c.tgt as usize]);
                        let a = p - centroid;
                        if method == Method::PointToPlane {
                            add_point_to_plane(&mut h, &mut g, p, &q, &n, &a, kernel, point_weight);
                        } else {
                            let ns = rot * v3(&model.normals[c.src as usize]);
                            let m = (plane_cov(&n) + plane_cov(&ns))
                                .try_inverse()
                                .unwrap_or_else(Matrix3::identity);
                            let r = q - p;
                            let w = kernel.weight(r.norm());
                            // r(ξ) = q − (p + ω×a + v): ∂r/∂ω = [a]×, ∂r/∂v = −I.
                            let mut j = nalgebra::Matrix3x6::<f64>::zeros();
                            j.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew(&a));
                            j.fixed_view_mut::<3, 3>(0, 3)
                                .copy_from(&(-Matrix3::identity()));
                            let jt_m = j.transpose() * m;
                            h += jt_m * j * w;
                            g += jt_m * r * w;
                        }
                    }
                    (h, g)
                })
                .reduce(
                    || (Matrix6::zeros(), Vector6::zeros()),
                    |a, b| (a.0 + b.0, a.1 + b.1),
                );
            solve_about(&mirror_upper(&h), &g, &centroid, held)
        }
    }
}

/// Adds one correspondence's point-to-plane row (model point moved to `p`, target point `q`
/// with normal `n`, `a` = p minus the linearisation point) to the normal equations, with the
/// kernel's weight, and its point-to-point term when `point_weight` > 0. Only the upper
/// triangle of `h` is updated: the 21 products of the symmetric rank-one term written out
/// (nalgebra's `ger` forms all 36, and this sum is a fifth of a registration's work); the
/// caller mirrors it with [`mirror_upper`] once the sum is complete.
#[allow(clippy::too_many_arguments)]
#[inline]
fn add_point_to_plane(
    h: &mut Matrix6<f64>,
    g: &mut Vector6<f64>,
    p: &Vector3<f64>,
    q: &Vector3<f64>,
    n: &Vector3<f64>,
    a: &Vector3<f64>,
    kernel: Kernel,
    point_weight: f64,
) {
    let r = (p - q).dot(n);
    let w = kernel.weight(r);
    let j = Vector6::new(
        a.y * n.z - a.z * n.y,
        a.z * n.x - a.x * n.z,
        a.x * n.y - a.y * n.x,
        n.x,
        n.y,
        n.z,
    );
    let wj = j * w;
    let hs = h.as_mut_slice();
    for col in 0..6 {
        for row in 0..=col {
            // Column-major storage: element (row, col).
            hs[col * 6 + row] += wj[row] * j[col];
        }
    }
    g.axpy(r, &wj, 1.0);
    if point_weight > 0.0 {
        // e(ξ) = p − q + ω×a + v: ∂e/∂ω = −[a]×, ∂e/∂v = I.
        let e = p - q;
        let wp = point_weight * kernel.weight(e.norm());
        let mut jp = nalgebra::Matrix3x6::<f64>::zeros();
        jp.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(a)));
        jp.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        *h += jp.transpose() * jp * wp;
        *g += jp.transpose() * e * wp;
    }
}

/// `h` with its lower triangle copied from its upper one.
fn mirror_upper(h: &Matrix6<f64>) -> Matrix6<f64> {
    let mut full = *h;
    full.fill_lower_triangle_with_upper_triangle();
    full
}

/// How stiffly a held motion is held: its penalty over the trace of the normal equations.
const HOLD_STIFFNESS: f64 = 1e6;

/// The Gauss-Newton update for normal equations `H ξ = −g` in ξ = (ω, v), linearised about
/// `centroid` (p ↦ p + ω×(p − centroid) + v), as a transform applied on the left; with no
/// component along `held` (a stiff penalty on it: the update is then the least-squares one
/// constrained to the other motions, to a part in [`HOLD_STIFFNESS`]).
fn solve_about(
    h: &Matrix6<f64>,
    g: &Vector6<f64>,
    centroid: &Vector3<f64>,
    held: Option<&HeldMotion>,
) -> Option<Isometry3<f64>> {
    // Levenberg-Marquardt damping: a directly overhead view of flat faces leaves some
    // directions weakly observed; the damping keeps those steps finite and small.
    let lambda = 1e-6 * h.trace() / 6.0;
    let mut hd = h + Matrix6::identity() * lambda;
    if let Some(m) = held {
        // The held twist about the centroid: its velocity there is the centre's plus
        // ω × (c − centre).
        let v = m.velocity + m.omega.cross(&(centroid - m.center));
        let d = Vector6::new(m.omega.x, m.omega.y, m.omega.z, v.x, v.y, v.z);
        if let Some(d) = d.try_normalize(1e-12) {
            hd += d * d.transpose() * (HOLD_STIFFNESS * h.trace());
        }
    }
    let xi = hd.cholesky().map(|c| c.solve(&(-g)))?;
    let omega = Vector3::new(xi[0], xi[1], xi[2]);
    let v = Vector3::new(xi[3], xi[4], xi[5]);
    let r = UnitQuaternion::from_scaled_axis(omega);
    // Rotation about the centroid, then the translation: p ↦ c + R(p − c) + v.
    let tr = centroid - r * centroid + v;
    Some(Isometry3::from_parts(Translation3::from(tr), r))
}

/// Source points per task of a parallel pass over them.
const CHUNK: usize = 256;

/// Point-to-plane normal equations summed in the same pass as the correspondences.
struct PlaneSums {
    /// H and g with the rotation linearised about `reference`.
    h: Matrix6<f64>,
    g: Vector6<f64>,
    /// Sum of the matched model points (model frame) and of their squared distances.
    model_sum: Vector3<f64>,
    d2_sum: f64,
    count: usize,
}

impl PlaneSums {
    fn zero() -> Self {
        PlaneSums {
            h: Matrix6::zeros(),
            g: Vector6::zeros(),
            model_sum: Vector3::zeros(),
            d2_sum: 0.0,
            count: 0,
        }
    }

    fn add(mut self, other: PlaneSums) -> Self {
        self.h += other.h;
        self.g += other.g;
        self.model_sum += other.model_sum;
        self.d2_sum += other.d2_sum;
        self.count += other.count;
        self
    }
}

/// One point-to-plane iteration without trimming, in a single pass over the source points:
/// each one's correspondence (as [`correspondences`] finds it, with `known`) goes straight into
/// the normal equations instead of into a list that [`step`] reads again. Returns the update
/// (`None` when the equations are singular), the number of correspondences and their RMS
/// distance. The update is the one [`step`] computes: the sums are linearised about a fixed
/// point near the model and then moved, exactly, to the correspondences' centroid.
#[allow(clippy::too_many_arguments)]
fn point_to_plane_pass(
    layer: &Layer,
    model: &Model,
    source: &[usize],
    target: &Target,
    normals: &[[f32; 3]],
    t: &Isometry3<f64>,
    reference_model: &Vector3<f64>,
    known: &mut [Known],
    held: Option<&HeldMotion>,
) -> (Option<Isometry3<f64>>, usize, f64) {
    let (kernel, point_weight) = (layer.kernel, layer.point_weight);
    let max = layer.max_distance as f32;
    let max2 = (layer.max_distance * layer.max_distance) as f32;
    let cos_min = layer.max_normal_angle.cos();
    let check_normals = layer.max_normal_angle < std::f64::consts::PI;
    let rot = t.rotation.to_rotation_matrix().into_inner();
    let tr = t.translation.vector;
    let reference = rot * reference_model + tr;
    let graph = target.neighbour_graph();
    // Summed per chunk in a plain loop, not with rayon's `fold`: its accumulator (47 f64) is
    // moved in and out of the closure at every point, which took a sixth of the pass.
    let sums = source
        .par_chunks(CHUNK)
        .zip(known.par_chunks_mut(CHUNK))
        .map(|(chunk, known)| {
            let mut s = PlaneSums::zero();
            for (&i, known) in chunk.iter().zip(known) {
                let m = v3(&model.points[i]);
                let p = rot * m + tr;
                let q32 = [p.x as f32, p.y as f32, p.z as f32];
                let Some((j, d2)) =
                    graph.nearest_within(&target.points, &target.tree, &q32, max, known)
                else {
                    continue;
                };
                let j = j as usize;
                if d2 > max2 {
                    continue;
                }
                let n = v3(&normals[j]);
                if check_normals && (rot * v3(&model.normals[i])).dot(&n) < cos_min {
                    continue;
                }
                let q = v3(&target.points[j]);
                let a = p - reference;
                add_point_to_plane(&mut s.h, &mut s.g, &p, &q, &n, &a, kernel, point_weight);
                s.model_sum += m;
                s.d2_sum += d2 as f64;
                s.count += 1;
            }
            s
        })
        .reduce(PlaneSums::zero, PlaneSums::add);
    if sums.count == 0 {
        return (None, 0, 0.0);
    }
    let rmse = (sums.d2_sum / sums.count as f64).sqrt();
    let centroid = rot * (sums.model_sum / sums.count as f64) + tr;
    // Moving the linearisation point from `reference` to `centroid` is the linear change of
    // variables ω×(p − reference) + v = ω×(p − centroid) + v′: each Jacobian row j becomes
    // j·M with M = [[I, 0], [[e]×, I]], e = centroid − reference, so H ↦ MᵀHM and g ↦ Mᵀg.
    let mut m6 = Matrix6::<f64>::identity();
    m6.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&skew(&(centroid - reference)));
    let h = m6.transpose() * mirror_upper(&sums.h) * m6;
    let g = m6.transpose() * sums.g;
    (solve_about(&h, &g, &centroid, held), sums.count, rmse)
}

/// Rotation maximising tr(Rᵀ H) for H = Σ q pᵀ (proper, det +1).
pub(crate) fn kabsch_rotation(h: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = h.svd(true, true);
    let u = svd.u?;
    let vt = svd.v_t?;
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some(u * d * vt)
}

/// Drop the correspondences farther than `factor` × the median distance (at least `floor`).
fn trim(corr: &mut Vec<Corr>, factor: f64, floor: f64) {
    // NaN or non-positive factors trim nothing.
    if corr.is_empty() || factor.is_nan() || factor <= 0.0 {
        return;
    }
    let mut d2: Vec<f32> = corr.iter().map(|c| c.d2).collect();
    let mid = d2.len() / 2;
    let median2 = *d2.select_nth_unstable_by(mid, f32::total_cmp).1 as f64;
    let limit2 = (factor * factor * median2).max(floor * floor) as f32;
    corr.retain(|c| c.d2 <= limit2);
}

fn stats(corr: &[Corr], visible: usize) -> (f64, f64) {
    if corr.is_empty() || visible == 0 {
        return (0.0, 0.0);
    }
    let s: f64 = corr.iter().map(|c| c.d2 as f64).sum();
    (
        corr.len() as f64 / visible as f64,
        (s / corr.len() as f64).sqrt(),
    )
}

/// A rigid motion a registration leaves where it is: the twist of angular velocity `omega`
/// that moves the point `center` with `velocity` (scene frame; any scale).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeldMotion {
    pub center: Vector3<f64>,
    pub omega: Vector3<f64>,
    pub velocity: Vector3<f64>,
}

/// Register `model` to `target` starting from `t_scene_model_init`, layer by layer.
/// With a `view`, each layer uses only the model points visible at its starting pose.
pub fn register(
    model: &Model,
    target: &Target,
    t_scene_model_init: &Isometry3<f64>,
    layers: &[Layer],
    convergence: &Convergence,
    view: Option<&View>,
) -> Result<IcpResult, IcpError> {
    register_holding(
        model,
        target,
        t_scene_model_init,
        layers,
        convergence,
        view,
        None,
    )
}

/// [`register`], with no update along `held` (point-to-plane and generalized layers): a
/// motion the visible surface does not observe, which ICP would otherwise drift along on the
/// smallest systematic residuals (the door's slide along its skin's axis, [`super::slide`]).
pub fn register_holding(
    model: &Model,
    target: &Target,
    t_scene_model_init: &Isometry3<f64>,
    layers: &[Layer],
    convergence: &Convergence,
    view: Option<&View>,
    held: Option<&HeldMotion>,
) -> Result<IcpResult, IcpError> {
    if target.points.is_empty() {
        return Err(IcpError::Empty("scene"));
    }
    let mut t = *t_scene_model_init;
    let mut reports = Vec::with_capacity(layers.len());
    for (li, layer) in layers.iter().enumerate() {
        if !(layer.max_distance > 0.0 && layer.max_distance.is_finite()) {
            return Err(IcpError::BadLayer {
                layer: li,
                value: layer.max_distance,
            });
        }
        if layer.method != Method::PointToPoint && target.normals.is_none() {
            return Err(IcpError::MissingNormals("scene"));
        }
        let normals = target.normals_for(layer.is_fine());
        let mut visible = model.visible(&t, view);
        if let Some(m) = layer.max_points.filter(|&m| m > 0 && visible.len() > m) {
            let stride = visible.len().div_ceil(m);
            visible = visible.into_iter().step_by(stride).collect();
        }
        let mut iterations = 0;
        let mut converged = false;
        let mut prev_rmse = f64::INFINITY;
        let mut known = vec![Known::NOTHING; visible.len()];
        // Point-to-plane without trimming needs no list of correspondences: one pass per
        // iteration finds them and sums the normal equations.
        let single_pass = layer.method == Method::PointToPlane && layer.trim.is_none();
        let reference_model = visible
            .iter()
            .map(|&i| v3(&model.points[i]))
            .sum::<Vector3<f64>>()
            / visible.len().max(1) as f64;
        for _ in 0..layer.max_iterations {
            if let (true, Some(normals)) = (single_pass, normals) {
                let (update, found, rmse) = point_to_plane_pass(
                    layer,
                    model,
                    &visible,
                    target,
                    normals,
                    &t,
                    &reference_model,
                    &mut known,
                    held,
                );
                if found < 6 {
                    return Err(IcpError::TooFewCorrespondences {
                        layer: li,
                        found,
                        max_distance: layer.max_distance,
                    });
                }
                let Some(dt) = update else {
                    break;
                };
                t = dt * t;
                iterations += 1;
                if convergence.reached(&dt, rmse, &mut prev_rmse) {
                    converged = true;
                    break;
                }
                continue;
            }
            let mut corr = correspondences(
                model,
                &visible,
                target,
                normals,
                &t,
                layer.max_distance,
                layer.max_normal_angle,
                Some(&mut known),
            );
            if let Some(k) = layer.trim {
                trim(&mut corr, k, 2.0 * model.spacing);
            }
            if corr.len() < 6 {
                return Err(IcpError::TooFewCorrespondences {
                    layer: li,
                    found: corr.len(),
                    max_distance: layer.max_distance,
                });
            }
            let (_, rmse) = stats(&corr, visible.len());
            let Some(dt) = step(layer, model, target, normals, &t, &corr, held) else {
                break;
            };
            t = dt * t;
            iterations += 1;
            if convergence.reached(&dt, rmse, &mut prev_rmse) {
                converged = true;
                break;
            }
        }
        let corr = correspondences(
            model,
            &visible,
            target,
            normals,
            &t,
            layer.max_distance,
            layer.max_normal_angle,
            Some(&mut known),
        );
        let (fitness, rmse) = stats(&corr, visible.len());
        reports.push(LayerReport {
            max_distance: layer.max_distance,
            method: layer.method,
            iterations,
            converged,
            fitness,
            rmse,
            correspondences: corr.len(),
            visible_points: visible.len(),
        });
    }
    Ok(IcpResult {
        t_scene_model: t,
        layers: reports,
    })
}

/// Fitness and inlier RMSE of `model` at `t_scene_model` against `target`: the fraction of the
/// (visible) model points with a scene point within `inlier_distance`, and their RMS distance.
pub fn evaluate(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    inlier_distance: f64,
    view: Option<&View>,
) -> (f64, f64, usize) {
    let visible = model.visible(t_scene_model, view);
    let corr = correspondences(
        model,
        &visible,
        target,
        target.normals.as_ref(),
        t_scene_model,
        inlier_distance,
        std::f64::consts::PI,
        None,
    );
    let (f, r) = stats(&corr, visible.len());
    (f, r, visible.len())
}

/// Indices of target points within `distance` of the model placed at `t_scene_model`.
pub fn explained_target_points(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    distance: f64,
) -> Vec<usize> {
    let mut hit = vec![false; target.points.len()];
    let model_tree = KdTree3::new(
        &model
            .points
            .iter()
            .map(|p| {
                let q = t_scene_model * Point3::from(v3(p));
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect::<Vec<_>>(),
    );
    let d2 = (distance * distance) as f32;
    let flags: Vec<bool> = target
        .points
        .par_iter()
        .map(|q| model_tree.nearest(q).is_some_and(|(_, d)| d <= d2))
        .collect();
    for (h, f) in hit.iter_mut().zip(flags) {
        *h = f;
    }
    (0..hit.len()).filter(|&i| hit[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 cm square of points on z = 0 with normals +z, 2 mm apart.
    fn square() -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let mut p = Vec::new();
        for i in 0..50 {
            for j in 0..50 {
                p.push([i as f32 * 0.002, j as f32 * 0.002, 0.0]);
            }
        }
        let n = vec![[0.0, 0.0, 1.0]; p.len()];
        (p, n)
    }

    #[test]
    fn fine_layers_use_the_capture_normals_and_wide_ones_the_estimated() {
        let (points, normals) = square();
        let model = Model {
            points: points.clone(),
            normals,
            spacing: 0.002,
        };
        // The scene is the square 1 mm higher; its estimated normals are tilted 40° (beyond
        // the 20° normal filter), its capture normals are exact.
        let lifted: Vec<[f32; 3]> = points.iter().map(|p| [p[0], p[1], 0.001]).collect();
        let (s, c) = (40f32.to_radians().sin(), 40f32.to_radians().cos());
        let target = Target {
            tree: KdTree3::new(&lifted),
            points: lifted,
            spacing: model.spacing,
            normals: Some(vec![[0.0, s, c]; points.len()]),
            capture_normals: Some(vec![[0.0, 0.0, 1.0]; points.len()]),
            neighbours: OnceLock::new(),
        };
        let fine = Layer::new(0.003, 10, Method::PointToPlane);
        assert!(fine.is_fine());
        let r = register(
            &model,
            &target,
            &Isometry3::identity(),
            &[fine],
            &Convergence::default(),
            None,
        )
        .unwrap();
        assert!(
            (r.t_scene_model.translation.vector.z - 0.001).abs() < 1e-6,
            "{}",
            r.t_scene_model.translation.vector
        );
        // The same layer told it is not fine pairs with the tilted normals, all filtered out.
        let wide = Layer {
            fine: Some(false),
            ..fine
        };
        let e = register(
            &model,
            &target,
            &Isometry3::identity(),
            &[wide],
            &Convergence::default(),
            None,
        );
        assert!(
            matches!(e, Err(IcpError::TooFewCorrespondences { found: 0, .. })),
            "{e:?}"
        );
        // A 10 mm layer is wide by default.
        assert!(!Layer::new(0.01, 10, Method::PointToPlane).is_fine());
    }

    /// Point-to-plane normal equations of a featureless cylinder patch (radius 2 m, axis
    /// along y through (0, 0, −2), 0.6 × 0.7 m about the origin), linearised about the origin.
    fn cylinder_patch_h() -> Matrix6<f64> {
        let (mut h, mut g) = (Matrix6::zeros(), Vector6::zeros());
        for i in -30..=30 {
            let a = i as f64 * 0.01 / 2.0;
            for j in -35..=35 {
                let p = Vector3::new(2.0 * a.sin(), j as f64 * 0.01, 2.0 * a.cos() - 2.0);
                let n = Vector3::new(a.sin(), 0.0, a.cos());
                add_point_to_plane(&mut h, &mut g, &p, &p, &n, &p, Kernel::None, 0.0);
            }
        }
        mirror_upper(&h)
    }

    #[test]
    fn a_held_motion_is_not_updated_and_the_rest_is_solved() {
        let h = cylinder_patch_h();
        // Unobserved: the slide along the axis, and the turn about it.
        let slide = Vector6::new(0.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        assert!((h * slide).norm() < 1e-9);
        // A correction the patch observes (a tilt about x and a lift), and a gradient along
        // the slide such as a few tilted normals at the skin's end leave.
        let truth = Vector6::new(1e-3, 0.0, -2e-4, 0.0, 0.0, 2e-3);
        let g = -(h * truth) + slide * 1e-6;
        // Held: the slide of the point (0.1, 0.2, 0.3) along y (scaled, as a weak motion is).
        let held = HeldMotion {
            center: Vector3::new(0.1, 0.2, 0.3),
            omega: Vector3::zeros(),
            velocity: Vector3::new(0.0, -0.5, 0.0),
        };
        let dt = solve_about(&h, &g, &Vector3::zeros(), Some(&held)).unwrap();
        let (omega, v) = (dt.rotation.scaled_axis(), dt.translation.vector);
        assert!(v.y.abs() < 1e-9, "slid {:e} m", v.y);
        let err_w = (omega - truth.fixed_rows::<3>(0)).norm();
        let err_v = (v - truth.fixed_rows::<3>(3)).norm();
        assert!(err_w < 1e-6 && err_v < 1e-6, "{err_w:e} rad, {err_v:e} m");
        // Not held, the same gradient slides it by millimetres in one step (it over the
        // damping), and by as much again at every step it persists.
        let free = solve_about(&h, &g, &Vector3::zeros(), None).unwrap();
        assert!(
            free.translation.vector.y.abs() > 1e-3,
            "{}",
            free.translation.vector
        );
    }

    #[test]
    fn a_held_turn_is_held_about_its_own_axis() {
        // The turn about the patch's axis, given about a point on it (0, 0.3, −2): about the
        // origin it is ω = ŷ with v = −ω × (0, 0, −2) = (2, 0, 0) (direction only).
        let h = cylinder_patch_h();
        let turn = Vector6::new(0.0, 1.0, 0.0, 2.0, 0.0, 0.0);
        assert!((h * turn).norm() < 1e-9);
        let g = turn * 1e-6;
        let held = HeldMotion {
            center: Vector3::new(0.0, 0.3, -2.0),
            omega: Vector3::new(0.0, 0.25, 0.0),
            velocity: Vector3::zeros(),
        };
        let dt = solve_about(&h, &g, &Vector3::zeros(), Some(&held)).unwrap();
        let xi = Vector6::new(
            dt.rotation.scaled_axis().x,
            dt.rotation.scaled_axis().y,
            dt.rotation.scaled_axis().z,
            dt.translation.vector.x,
            dt.translation.vector.y,
            dt.translation.vector.z,
        );
        assert!(xi.norm() < 1e-9, "{xi}");
        let free = solve_about(&h, &g, &Vector3::zeros(), None).unwrap();
        assert!(free.translation.vector.norm() > 1e-3);
    }
}
