//! The motion ICP cannot see, searched explicitly.
//!
//! Point-to-plane ICP only measures motion along the surface normals. A part whose visible
//! surface is (nearly) invariant under some motion leaves that motion unobserved: the 1 m door
//! seen from 0.65 m shows a patch of its cylindrical skin, which slides freely along the
//! cylinder's axis, and only the far edge, where the skin ends, says where it stops. Global
//! registration on such a patch puts the door 60-250 mm off along the axis, and every ICP layer
//! leaves it there: the model's overhang past the scene's edge lies on lines of sight the
//! sensor measured nothing on, so even the verifier has no evidence against it.
//!
//! The evidence that is left is the scene's own: at a pose slid off the truth, the strip of the
//! captured surface the model has slid away from is explained by nothing. So, when the visible
//! surface leaves one motion weakly constrained (the smallest eigenvalue of the point-to-plane
//! information matrix), that motion is searched: coarse steps over the part's extent, then
//! finer and finer steps around the best, scoring how well the scene and the model's visible
//! points explain each other (a two-way truncated chamfer distance, [`Agreement`]).

use super::icp::{Model, Target};
use super::kdtree::KdTree3;
use super::visibility::View;
use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

/// A motion ICP leaves unobserved: the unit twist (about the visible surface's centroid) and
/// how weakly it is constrained.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeakMotion {
    /// Centroid of the visible model points (scene frame): the twist's origin.
    pub center: Vector3<f64>,
    /// Rotation part (rad per metre of motion at `radius`), scaled by `radius`.
    pub rotation: Vector3<f64>,
    /// Translation part (unit-free share of the unit twist).
    pub translation: Vector3<f64>,
    /// RMS distance of the visible points from `center` (m): one metre of motion moves the
    /// points by about one metre on average.
    pub radius: f64,
    /// Smallest over largest eigenvalue of the information matrix.
    pub ratio: f64,
}

impl WeakMotion {
    /// The motion, for ICP to hold ([`super::icp::register_holding`]).
    pub fn held(&self) -> super::icp::HeldMotion {
        super::icp::HeldMotion {
            center: self.center,
            omega: self.rotation / self.radius,
            velocity: self.translation,
        }
    }

    /// `t_scene_model` moved by `s` metres along the motion: the screw motion the twist
    /// generates (its exponential), not the twist's first-order step. A surface invariant
    /// under the twist stays on itself at any `s`: the door's turn about its skin's axis, 2 m
    /// away, taken as a turn about the visible centroid plus a translation, leaves the skin
    /// 7 mm off its own cylinder 170 mm along the arc, where the search's agreement (within
    /// two spacings) sees nothing of it.
    pub fn apply(&self, t_scene_model: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
        // The exponential of the twist (rotation ω, velocity v of `center`), in coordinates
        // centred on `center`: p' = R (p - c) + c + V v, V = I + A [ω]× + B [ω]×², in the
        // closed form that stays exact as ω → 0 (where the screw's axis runs off to infinity).
        let omega = self.rotation * (s / self.radius);
        let v = self.translation * s;
        let theta2 = omega.norm_squared();
        let theta = theta2.sqrt();
        let (a, b) = if theta < 1e-4 {
            (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
        } else {
            (
                (1.0 - theta.cos()) / theta2,
                (theta - theta.sin()) / (theta2 * theta),
            )
        };
        let wxv = omega.cross(&v);
        let moved_centre = v + wxv * a + omega.cross(&wxv) * b;
        let rot = UnitQuaternion::from_scaled_axis(omega);
        let c = self.center;
        let t = c - rot * c + moved_centre;
        Isometry3::from_parts(Translation3::from(t), rot) * t_scene_model
    }
}

/// The motions of the model's visible points at `t_scene_model`, least constrained first
/// (eigenvectors of the point-to-plane information over their normals); empty with fewer than
/// 6 visible points.
fn motions(model: &Model, visible: &[usize], t_scene_model: &Isometry3<f64>) -> Vec<WeakMotion> {
    if visible.len() < 6 {
        return Vec::new();
    }
    let at = |i: usize| {
        let p = model.points[i];
        let n = model.normals[i];
        (
            (t_scene_model * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)).coords,
            t_scene_model.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64),
        )
    };
    let center = visible.iter().map(|&i| at(i).0).sum::<Vector3<f64>>() / visible.len() as f64;
    let radius = (visible
        .iter()
        .map(|&i| (at(i).0 - center).norm_squared())
        .sum::<f64>()
        / visible.len() as f64)
        .sqrt()
        .max(1e-6);
    let info = visible
        .par_iter()
        .map(|&i| {
            let (p, n) = at(i);
            let r = (p - center).cross(&n) / radius;
            let j = Vector6::new(r.x, r.y, r.z, n.x, n.y, n.z);
            j * j.transpose()
        })
        .reduce(Matrix6::zeros, |a, b| a + b);
    let eig = info.symmetric_eigen();
    let largest = eig.eigenvalues.max().max(1e-300);
    let mut order: Vec<usize> = (0..6).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    order
        .into_iter()
        .map(|k| {
            let e = eig.eigenvectors.column(k);
            WeakMotion {
                center,
                rotation: Vector3::new(e[0], e[1], e[2]),
                translation: Vector3::new(e[3], e[4], e[5]),
                radius,
                ratio: (eig.eigenvalues[k] / largest).max(0.0),
            }
        })
        .collect()
}

pub(super) fn point(p: &[f32; 3]) -> Point3<f64> {
    Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Whether the scene point nearest the model point `q` (scene frame, unit normal `nq`) is
/// within `reach2` (squared), `q` lies within `off_surface` of its tangent plane and the two
/// normals agree within 30° (without scene normals: whether there is such a point at all). The
/// normals matter at a model's edge: the top row of an end face lies within a few millimetres
/// of a scene surface running on past it, but faces another way.
fn on_scene(
    target: &Target,
    q: &Point3<f64>,
    nq: &Vector3<f64>,
    reach2: f32,
    off_surface: f64,
) -> bool {
    let q32 = [q.x as f32, q.y as f32, q.z as f32];
    match (
        target.tree.nearest_within(&q32, reach2),
        target.normals.as_ref(),
    ) {
        (Some((j, _)), Some(n)) => {
            let (s, n) = (target.points[j], n[j]);
            let n = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
            let off = (q.coords - point(&s).coords).dot(&n);
            // a NaN normal says nothing against the point
            !(off.abs() > off_surface || nq.dot(&n).abs() < SAME_FACE_COS)
        }
        (Some(_), None) => true,
        (None, _) => false,
    }
}

/// cos 30°: normals closer than this belong to the same face.
const SAME_FACE_COS: f64 = 0.866;

/// How well the model at a pose and the scene explain each other: a two-way truncated
/// chamfer distance. Each scene point costs its squared distance to the model's surface and each
/// visible model point its squared distance to the scene, both capped at `cap2`; the agreement
/// is 2 minus the two means over `cap2` (2: a perfect fit). A model slid off part of the
/// captured surface leaves scene points at the cap; one slid past the surface's end onto lines
/// of sight that measured nothing (where the verifier, which leaves those out, has no
/// evidence) leaves model points there. Near the truth both sides vary smoothly with the
/// offset, so the minimum is found to a fraction of the sample spacing.
struct Agreement<'a> {
    /// The model thinned for the visibility test at every offset.
    sparse: Model,
    /// All model points, in the part frame: each offset moves the scene points instead of
    /// rebuilding it.
    tree: &'a KdTree3,
    target: &'a Target,
    view: &'a View,
    scene: Vec<[f32; 3]>,
    cap2: f32,
}

impl Agreement<'_> {
    fn score(&self, t_scene_model: &Isometry3<f64>) -> f64 {
        let t_model_scene = t_scene_model.inverse();
        let cap2 = self.cap2;
        let scene_cost: f64 = self
            .scene
            .par_iter()
            .with_min_len(1024)
            .map(|q| {
                let m = t_model_scene * point(q);
                let m32 = [m.x as f32, m.y as f32, m.z as f32];
                self.tree.nearest_within(&m32, cap2).map_or(cap2, |r| r.1) as f64
            })
            .sum();
        let visible = self.sparse.visible(t_scene_model, Some(self.view));
        let model_cost: f64 = visible
            .par_iter()
            .with_min_len(1024)
            .map(|&i| {
                let q = t_scene_model * point(&self.sparse.points[i]);
                let q32 = [q.x as f32, q.y as f32, q.z as f32];
                self.target
                    .tree
                    .nearest_within(&q32, cap2)
                    .map_or(cap2, |r| r.1) as f64
            })
            .sum();
        let cap2 = cap2 as f64;
        2.0 - scene_cost / (cap2 * self.scene.len().max(1) as f64)
            - if visible.is_empty() {
                1.0
            } else {
                model_cost / (cap2 * visible.len() as f64)
            }
    }
}

/// The offset along `m` from `t` where a parabola least-squares fitted to the agreement at
/// `centre` ± 4 `step`s peaks (clamped to that range); the best sample when the fit does not
/// curve down. The agreement of a model sampled every few millimetres has bumps of a tenth of
/// its slope per millimetre: the fit spans them.
fn vertex_along(a: &Agreement, t: &Isometry3<f64>, m: &WeakMotion, centre: f64, step: f64) -> f64 {
    let samples: Vec<(f64, f64)> = (-4..=4)
        .into_par_iter()
        .map(|k| {
            let x = k as f64;
            (x, a.score(&m.apply(t, centre + x * step)))
        })
        .collect();
    // y = c0 + c1 x + c2 x² over x = -4..4 (symmetric: the odd sums vanish)
    let n = samples.len() as f64;
    let (sx2, sx4) = samples
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, _)| (a + x * x, b + x.powi(4)));
    let (sy, sxy, sx2y) = samples.iter().fold((0.0, 0.0, 0.0), |(a, b, c), (x, y)| {
        (a + y, b + x * y, c + x * x * y)
    });
    let c1 = sxy / sx2;
    let c2 = (n * sx2y - sx2 * sy) / (n * sx4 - sx2 * sx2);
    let best = samples
        .iter()
        .copied()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0.0, |(x, _)| x);
    let x = if c2 < 0.0 {
        (-c1 / (2.0 * c2)).clamp(-4.0, 4.0)
    } else {
        best
    };
    centre + x * step
}

/// What the search did.
#[derive(Clone, Debug, PartialEq)]
pub struct SlideSearch {
    /// The weak motions searched (at most [`MAX_WEAK`]).
    pub motions: Vec<WeakMotion>,
    /// The pose with the best agreement.
    pub t_scene_model: Isometry3<f64>,
    /// The agreement (scene fraction on the model plus visible model fraction on the scene,
    /// at most 2) at the start and at the end.
    pub agreement_before: f64,
    pub agreement_after: f64,
}

/// Motions constrained this weakly (their information eigenvalue over the largest) are
/// searched. Measured on the demo captures: the door's slide along its axis 2·10⁻⁵; the
/// plate's in-plane motions, held by its hole and outline walls, 1-3·10⁻³, and the box's
/// (seen mostly from above) 10⁻², both better set by ICP than by this search, whose optimum
/// lies 0.1-0.4 mm off theirs.
pub const WEAK_RATIO: f64 = 2e-4;

/// At most this many weak motions are searched (a cylinder patch without features has two:
/// along its axis and about it).
pub const MAX_WEAK: usize = 2;

/// How far a search reaches along each weak motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Range {
    /// ± this many metres, swept in steps of 4 sample spacings before the fine passes.
    Wide(f64),
    /// ± 4 sample spacings around the start.
    Narrow,
}

/// The motions ICP leaves unobserved at `t_scene_model` (at most [`MAX_WEAK`], least
/// constrained first, each with [`WeakMotion::ratio`] at most [`WEAK_RATIO`]), judged on the
/// visible model points the scene `target` supports: a wrong pose shows features of its own
/// (the door slid along its axis shows its end face on the middle of the captured skin) that
/// nothing measured backs. `off_surface` is the verifier's inlier distance.
pub fn weak_motions(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    view: &View,
    off_surface: f64,
) -> Vec<WeakMotion> {
    supported_motions(model, target, t_scene_model, view, off_surface)
        .into_iter()
        .take_while(|m| m.ratio <= WEAK_RATIO)
        .take(MAX_WEAK)
        .collect()
}

/// Every motion of the visible model points the scene supports, least constrained first.
fn supported_motions(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    view: &View,
    off_surface: f64,
) -> Vec<WeakMotion> {
    let spacing = model.spacing.max(target.spacing);
    let reach = 1.5 * spacing;
    let reach2 = (reach * reach) as f32;
    let supported: Vec<usize> = model
        .visible(t_scene_model, Some(view))
        .into_par_iter()
        .filter(|&i| {
            let n = model.normals[i];
            let n = t_scene_model.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
            on_scene(
                target,
                &(t_scene_model * point(&model.points[i])),
                &n,
                reach2,
                off_surface,
            )
        })
        .collect();
    motions(model, &supported, t_scene_model)
}

/// The slide ICP leaves unobserved at `t_scene_model`, when the visible surface the scene
/// supports is invariant along a line: its weakest motion is a translation (a share of at
/// least 0.95 of the unit twist) with [`WeakMotion::ratio`] at most [`WEAK_RATIO`], and at
/// most one other motion (the turn about a cylinder's axis) is as weak. `None` otherwise; in
/// particular for a flat face seen without its walls, which leaves three motions unobserved
/// and is set in the plane by its outline (the demo plate: ratios 0, 0, 0; the door: 9·10⁻⁹
/// for the slide, 6·10⁻⁶ for the turn, then 2-4·10⁻³).
pub fn slide_motion(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    view: &View,
    off_surface: f64,
) -> Option<WeakMotion> {
    let all = supported_motions(model, target, t_scene_model, view, off_surface);
    let weak = all.iter().take_while(|m| m.ratio <= WEAK_RATIO).count();
    let first = match weak {
        2 => purest_translation(&all[0], &all[1]),
        _ => *all.first()?,
    };
    ((1..=2).contains(&weak) && first.translation.norm() >= 0.95).then_some(first)
}

/// The unit combination of two weak motions with the least rotation. A cylinder leaves two
/// motions unobserved with (near) equal, zero eigenvalues: the slide along its axis and the
/// turn about it. The eigen-solver may return any orthonormal pair of that plane, and which
/// one depends on the rounding of the information matrix's parallel sum: the unit test below
/// once found the patch's slide mixed with its turn, in one run of four. The slide is the
/// motion of that plane with the least rotation part: the smaller eigenvector of the 2 × 2
/// Gram matrix of the two rotation parts.
fn purest_translation(a: &WeakMotion, b: &WeakMotion) -> WeakMotion {
    let g = nalgebra::Matrix2::new(
        a.rotation.norm_squared(),
        a.rotation.dot(&b.rotation),
        a.rotation.dot(&b.rotation),
        b.rotation.norm_squared(),
    );
    let eig = g.symmetric_eigen();
    let k = if eig.eigenvalues[0] <= eig.eigenvalues[1] {
        0
    } else {
        1
    };
    let (ca, cb) = (eig.eigenvectors[(0, k)], eig.eigenvectors[(1, k)]);
    WeakMotion {
        rotation: a.rotation * ca + b.rotation * cb,
        translation: a.translation * ca + b.translation * cb,
        ratio: a.ratio.max(b.ratio),
        ..*a
    }
}

/// When the model's visible surface at `t_scene_model` leaves motions weakly constrained
/// ([`WEAK_RATIO`]), search each in turn over `range` for the pose that agrees best with the
/// scene; `None` when no motion is weak. `target` is the scene ICP ran on; `surface` the
/// measured points the agreement is scored on (the capture thinned, not voxel-averaged:
/// [`super::localize::PreparedScene::surface`]). `off_surface` is the verifier's inlier
/// distance (it decides which visible points the scene supports).
pub fn search_weak_motion(
    model: &Model,
    target: &Target,
    surface: &Target,
    t_scene_model: &Isometry3<f64>,
    view: &View,
    range: Range,
    off_surface: f64,
) -> Option<SlideSearch> {
    let (extent, wide) = match range {
        Range::Wide(e) => (e, true),
        Range::Narrow => (0.0, false),
    };
    let spacing = model.spacing.max(target.spacing);
    let weak = weak_motions(model, target, t_scene_model, view, off_surface);
    if weak.is_empty() {
        return None;
    }
    let cap = 2.0 * spacing;
    let tree = KdTree3::new(&model.points);
    // Every third model point is plenty for the visible side of the agreement; the sweep over
    // the whole extent, in steps of 4 spacings, takes a quarter of that and of the scene.
    let agreement_with = |model_stride: usize, scene_stride: usize| Agreement {
        sparse: Model {
            points: model.points.iter().step_by(model_stride).copied().collect(),
            normals: model
                .normals
                .iter()
                .step_by(model_stride)
                .copied()
                .collect(),
            spacing: model.spacing * (model_stride as f64).sqrt(),
        },
        tree: &tree,
        target: surface,
        view,
        scene: surface
            .points
            .iter()
            .step_by(scene_stride)
            .copied()
            .collect(),
        cap2: (cap * cap) as f32,
    };
    let agreement = agreement_with(3, 1);
    let sweep = wide.then(|| agreement_with(12, 4));
    let before = agreement.score(t_scene_model);
    let best_along = |a: &Agreement, t: &Isometry3<f64>, m: &WeakMotion, offsets: Vec<f64>| {
        offsets
            .into_par_iter()
            .map(|s| (s, a.score(&m.apply(t, s))))
            .reduce(
                || (0.0, f64::NEG_INFINITY),
                |a, b| {
                    // ties go to the smaller move
                    if b.1 > a.1 || (b.1 == a.1 && b.0.abs() < a.0.abs()) {
                        b
                    } else {
                        a
                    }
                },
            )
    };
    // The sweep (when `wide`), then ± 4 steps of one spacing around the best, then the vertex
    // of a parabola fitted over ± 4 steps of a quarter spacing; the second round (only after
    // a sweep) repeats the last, since each motion's move changes the others' best a little.
    let coarse = 4.0 * spacing;
    let sweep_steps = (extent / coarse).ceil() as i64;
    let (mut t, mut best) = (*t_scene_model, before);
    for round in 0..if wide { 2 } else { 1 } {
        for m in &weak {
            let mut centre = 0.0;
            let mut step = if round == 0 { spacing } else { spacing / 4.0 };
            if let (Some(sw), 0) = (&sweep, round) {
                let offsets = (-sweep_steps..=sweep_steps).map(|k| k as f64 * coarse);
                centre = best_along(sw, &t, m, offsets.collect()).0;
            }
            if round == 0 {
                let offsets = (-4..=4).map(|k| centre + k as f64 * step);
                centre = best_along(&agreement, &t, m, offsets.collect()).0;
                step /= 4.0;
            }
            centre = vertex_along(&agreement, &t, m, centre, step);
            let score = agreement.score(&m.apply(&t, centre));
            if score > best {
                t = m.apply(&t, centre);
                best = score;
            }
        }
    }
    Some(SlideSearch {
        motions: weak,
        t_scene_model: t,
        agreement_before: before,
        agreement_after: best,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::icp::Model;

    /// A cylinder patch (radius 2 m, axis y) sampled on a grid, normals outward (+z at x = 0).
    fn patch(half_x: f64, half_y: f64, step: f64) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        let r = 2.0;
        let na = (half_x / step) as i64;
        let ny = (half_y / step) as i64;
        for i in -na..=na {
            let a = i as f64 * step / r;
            for j in -ny..=ny {
                let (x, z) = (r * a.sin(), r * a.cos() - r);
                pts.push([x as f32, (j as f64 * step) as f32, z as f32]);
                nrm.push([a.sin() as f32, 0.0, a.cos() as f32]);
            }
        }
        (pts, nrm)
    }

    #[test]
    fn the_slide_along_a_cylinder_axis_is_weak_and_is_found_from_the_scene() {
        let (pts, nrm) = patch(0.3, 0.35, 0.005);
        let model = Model {
            spacing: 0.005,
            points: pts.clone(),
            normals: nrm,
        };
        // The camera 0.7 m above, looking down; its image covers y ∈ [-0.5, 0.1]: the patch's
        // far edge (y = -0.35) is in view with nothing measured beyond it, its near edge
        // (y = 0.35) is out of view. The part is truly at the identity.
        let mut k = cell_types::Intrinsics::pinhole(500.0, 500.0, 250.0, 500.0 * 0.1 / 0.7);
        (k.width, k.height) = (Some(500), Some((500.0 * 0.6 / 0.7) as u32));
        let view = View {
            t_scene_camera: Isometry3::translation(0.0, 0.0, 0.7)
                * Isometry3::rotation(Vector3::x() * std::f64::consts::PI),
            image: Some(k),
            ..View::default()
        };
        let scene: Vec<[f32; 3]> = pts.iter().filter(|p| p[1] <= 0.1).copied().collect();
        let cloud = cell_types::PointCloud::unordered(scene, "scene");
        let target = Target::from_cloud(&cloud).unwrap();
        let visible = model.visible(&Isometry3::identity(), Some(&view));
        assert!(visible.iter().all(|&i| model.points[i][1] <= 0.101));
        // Unobserved: along the axis and about it (the patch has no feature on its arc); the
        // yaw of so shallow a patch (0.6 m of a 2 m radius) is weak too.
        let all = motions(&model, &visible, &Isometry3::identity());
        assert!(all[1].ratio < 1e-9 && all[3].ratio > WEAK_RATIO, "{all:?}");
        assert!(
            all[..2].iter().any(|m| m.translation.y.abs() > 0.99),
            "{all:?}"
        );
        // Slid 120 mm toward the near edge the scene's strip y ∈ [-0.35, -0.23] is explained
        // by nothing; slid toward the far edge the model overhangs it where nothing was
        // measured. The search brings both back to within a fifth of the 5 mm spacing.
        for slid in [0.12, -0.12, 0.3] {
            let start = Isometry3::translation(0.0, slid, 0.0);
            let found = search_weak_motion(
                &model,
                &target,
                &target,
                &start,
                &view,
                Range::Wide(0.5),
                0.002,
            )
            .unwrap();
            let end = found.t_scene_model;
            assert!(
                end.translation.vector.norm() <= 0.001 && end.rotation.angle() < 0.003,
                "from {slid}: ended at {end:?} ({found:?})"
            );
            assert!(found.agreement_after > found.agreement_before);
        }
        // At the truth nothing moves.
        let here = search_weak_motion(
            &model,
            &target,
            &target,
            &Isometry3::identity(),
            &view,
            Range::Wide(0.5),
            0.002,
        )
        .unwrap();
        assert!(
            here.t_scene_model.translation.vector.norm() <= 0.001,
            "{here:?}"
        );
    }

    #[test]
    fn the_slide_is_unmixed_from_the_turn_it_shares_a_zero_eigenvalue_with() {
        // Any orthonormal pair of the plane spanned by the slide along y and the turn about
        // the y axis (twist about a centroid 2 m above the axis: rotation about y with the
        // matching velocity along x) gives back the pure slide.
        let slide = Vector6::new(0.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let turn = Vector6::new(0.0, 0.3, 0.0, 0.95, 0.0, 0.0).normalize();
        for angle in [0.0f64, 0.3, 1.2, 2.0, 3.0] {
            let (c, s) = (angle.cos(), angle.sin());
            let motion = |v: Vector6<f64>| WeakMotion {
                center: Vector3::zeros(),
                rotation: Vector3::new(v[0], v[1], v[2]),
                translation: Vector3::new(v[3], v[4], v[5]),
                radius: 0.1,
                ratio: 0.0,
            };
            let a = motion(slide * c + turn * s);
            let b = motion(turn * c - slide * s);
            let m = purest_translation(&a, &b);
            assert!(m.rotation.norm() < 1e-12, "angle {angle}: {m:?}");
            assert!(
                (m.translation.y.abs() - 1.0).abs() < 1e-12,
                "angle {angle}: {m:?}"
            );
        }
    }

    #[test]
    fn a_cylinder_patch_has_a_slide_and_a_flat_face_has_none() {
        // Seen whole from above (no image bound): the patch leaves its slide along the axis
        // and its turn about it; the flat face leaves two slides and a turn.
        let view = View {
            t_scene_camera: Isometry3::translation(0.0, 0.0, 0.7)
                * Isometry3::rotation(Vector3::x() * std::f64::consts::PI),
            ..View::default()
        };
        let (pts, nrm) = patch(0.3, 0.35, 0.005);
        let curved = Model {
            spacing: 0.005,
            points: pts.clone(),
            normals: nrm,
        };
        let target = Target::from_cloud(&cell_types::PointCloud::unordered(pts, "scene")).unwrap();
        let slide = slide_motion(&curved, &target, &Isometry3::identity(), &view, 0.002)
            .expect("the patch slides along its axis");
        assert!(slide.translation.y.abs() > 0.99, "{slide:?}");
        let flat_pts: Vec<[f32; 3]> = (0..60 * 70)
            .map(|k| {
                [
                    (k % 60) as f32 * 0.005 - 0.15,
                    (k / 60) as f32 * 0.005 - 0.175,
                    0.0,
                ]
            })
            .collect();
        let flat = Model {
            spacing: 0.005,
            normals: vec![[0.0, 0.0, 1.0]; flat_pts.len()],
            points: flat_pts.clone(),
        };
        let target =
            Target::from_cloud(&cell_types::PointCloud::unordered(flat_pts, "scene")).unwrap();
        assert_eq!(
            slide_motion(&flat, &target, &Isometry3::identity(), &view, 0.002),
            None
        );
    }

    #[test]
    fn the_turn_about_a_cylinder_axis_keeps_the_surface_on_itself_far_along_the_arc() {
        // The patch's turn about its axis (2 m below it), found as a twist about the visible
        // centroid: moved 0.3 m along the arc, every point stays on the cylinder.
        let (pts, nrm) = patch(0.3, 0.35, 0.005);
        let model = Model {
            spacing: 0.005,
            points: pts,
            normals: nrm,
        };
        let all: Vec<usize> = (0..model.points.len()).collect();
        let turn = motions(&model, &all, &Isometry3::identity())
            .into_iter()
            .take(2)
            .find(|m| m.translation.x.abs() > 0.5)
            .expect("the turn about the axis is among the two weakest motions");
        let on_cylinder = |t: &Isometry3<f64>| {
            model
                .points
                .iter()
                .map(|p| {
                    let q = t * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                    // The axis: y, through (0, ·, -2).
                    (q.x.hypot(q.z + 2.0) - 2.0).abs()
                })
                .fold(0.0, f64::max)
        };
        for s in [0.01, 0.17, -0.3] {
            let t = turn.apply(&Isometry3::identity(), s);
            let moved = (t * Point3::origin()).coords.norm();
            assert!(moved > 0.5 * s.abs(), "s = {s}: moved {moved} m");
            assert!(on_cylinder(&t) < 1e-6, "s = {s}: {} m off", on_cylinder(&t));
            // One motion: two moves add up.
            let twice = turn.apply(&turn.apply(&Isometry3::identity(), 0.5 * s), 0.5 * s);
            assert!((twice.to_homogeneous() - t.to_homogeneous()).abs().max() < 1e-12);
        }
        // Nearly a translation (a turn of 1e-9 rad over the move), exact all the same.
        let nearly = WeakMotion {
            rotation: Vector3::new(0.0, 0.0, 1e-9),
            ..turn
        };
        let t = nearly.apply(&Isometry3::identity(), 0.2);
        let expected = UnitQuaternion::from_scaled_axis(Vector3::z() * (1e-9 * 0.2 / turn.radius));
        assert!((t.rotation.angle() - expected.angle()).abs() < 1e-15);
        let c = turn.center;
        let straight = c - expected * c + turn.translation * 0.2;
        assert!((t.translation.vector - straight).norm() < 1e-9);
        // A pure slide is a translation.
        let slide = WeakMotion {
            center: Vector3::new(0.1, 0.2, 0.3),
            rotation: Vector3::zeros(),
            translation: Vector3::y(),
            radius: 0.2,
            ratio: 0.0,
        };
        let t = slide.apply(&Isometry3::identity(), 0.25);
        assert!((t.translation.vector - Vector3::new(0.0, 0.25, 0.0)).norm() < 1e-12);
        assert!(t.rotation.angle() < 1e-12);
    }

    #[test]
    fn a_box_corner_has_no_weak_motion() {
        // Three faces of a cube seen from its corner: every motion is observed.
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        for i in 0..20 {
            for j in 0..20 {
                let (a, b) = (i as f32 * 0.005, j as f32 * 0.005);
                pts.extend([[a, b, 0.1], [a, 0.1, b], [0.1, a, b]]);
                nrm.extend([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]);
            }
        }
        let model = Model {
            spacing: 0.005,
            points: pts,
            normals: nrm,
        };
        let all: Vec<usize> = (0..model.points.len()).collect();
        let weak = motions(&model, &all, &Isometry3::identity());
        assert!(weak[0].ratio > WEAK_RATIO, "{weak:?}");
    }
}
