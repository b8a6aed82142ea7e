//! Pose hypotheses for near-planar parts (a plate, a sheet-metal blank) from the face they show
//! the sensor.
//!
//! Point-pair features on such a part are almost all pairs on one plane, which any flat surface
//! in the scene matches as well as the part does: in the demo cell PPF put the plate 140 mm off
//! on the cart top under it. What tells a plate apart is its outline, its holes and its cut
//! corners. So the scene is region-grown into smooth patches: neighbours within 2.5 sample
//! spacings, normals within 10°, off each other's tangent plane by at most a quarter of that
//! distance (the plate's 8 mm step down to the cart breaks a patch). Each patch about the size of
//! one of the part's two large faces is fitted with a plane and matched against that face's 2-D
//! silhouette. The match is the overlap (intersection over union) of their occupancy grids, over
//! in-plane rotations in 2° steps, then climbed in rotation and offset around the two best (from
//! the centroids put together and from four starts off them, for a face partly hidden). The
//! face's plane is put on the patch's plane. A match is a pose whose plane is as good as the fit
//! and whose in-plane error is about a grid cell and a degree, well inside the first ICP layer.

use super::icp::{Model, Target};
use super::normals::covariance;
use nalgebra::{
    Isometry3, Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
};

type V = Vector3<f64>;

/// A part is near-planar when its thickness (extent along its least principal axis) is at most
/// this fraction of its extent along the middle one.
const MAX_THICKNESS_RATIO: f64 = 0.1;
/// A patch is matched with a face only when their radii of gyration agree within this factor.
const SIZE_RATIO: f64 = 1.4;
/// Matches with less overlap are dropped.
pub const MIN_OVERLAP: f64 = 0.5;

/// The two large faces of a near-planar part, each as a 2-D silhouette in its own plane.
#[derive(Clone, Debug)]
pub struct PlanarPart {
    faces: Vec<Flat>,
    /// Occupancy grid cell (m).
    cell: f64,
    /// The model's sample spacing (m), for the patches' neighbourhoods.
    spacing: f64,
}

/// A flat region in its own frame: outward normal `n` (toward the sensor, for a scene patch),
/// in-plane axes `a` and `b = n × a`, and centroid `c`, all in its cloud's frame (part or scene);
/// its points in `(a, b)` about `c`. A part's face and a scene's patch alike.
#[derive(Clone, Debug)]
struct Flat {
    n: V,
    a: V,
    b: V,
    c: V,
    pts: Vec<[f64; 2]>,
    /// Radius of gyration of `pts` (m).
    gyration: f64,
}

impl Flat {
    /// The region of `points` with normal `n` and first axis `a` (unit, orthogonal), its
    /// points thinned to one per `h × h` square when `thin_to` is `Some(h)`.
    fn new(n: V, a: V, points: &[V], thin_to: Option<f64>) -> Flat {
        let c = points.iter().sum::<V>() / points.len().max(1) as f64;
        let b = n.cross(&a);
        let mut pts: Vec<[f64; 2]> = points
            .iter()
            .map(|p| [(p - c).dot(&a), (p - c).dot(&b)])
            .collect();
        if let Some(h) = thin_to {
            let mut seen = std::collections::HashSet::new();
            pts.retain(|p| seen.insert(((p[0] / h).floor() as i64, (p[1] / h).floor() as i64)));
        }
        let gyration = (pts.iter().map(|p| p[0] * p[0] + p[1] * p[1]).sum::<f64>()
            / pts.len().max(1) as f64)
            .sqrt();
        Flat {
            n,
            a,
            b,
            c,
            pts,
            gyration,
        }
    }
}

/// A pose hypothesis: `T_scene_model` and the overlap of its silhouette with the patch.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanarMatch {
    pub t_scene_model: Isometry3<f64>,
    pub overlap: f64,
}

fn v3(p: &[f32; 3]) -> V {
    V::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Centroid and principal axes (eigenvalues ascending, axes as columns) of the points at `idx`.
fn principal(points: &[[f32; 3]], idx: impl Iterator<Item = usize>) -> (V, [f64; 3], Matrix3<f64>) {
    let (cov, c, _) = covariance(points, idx);
    let e = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| e.eigenvalues[i].total_cmp(&e.eigenvalues[j]));
    let axes = Matrix3::from_columns(&order.map(|k| e.eigenvectors.column(k).into_owned()));
    (c, order.map(|k| e.eigenvalues[k]), axes)
}

/// A near-planar model's principal frame: centroid `c0`, least axis `n` (the plate's normal,
/// either sign), largest axis `a`, and the model's extent along `n` about `c0`.
pub(super) struct NearPlanar {
    pub c0: V,
    pub n: V,
    pub a: V,
    pub lo: f64,
    pub hi: f64,
}

impl NearPlanar {
    /// The frame of `model` if it is near-planar (see [`MAX_THICKNESS_RATIO`]) and has a
    /// normal per point; `None` otherwise.
    pub(super) fn of(model: &Model) -> Option<NearPlanar> {
        if model.points.len() < 100 || model.normals.len() != model.points.len() {
            return None;
        }
        let (c0, _, axes) = principal(&model.points, 0..model.points.len());
        let (n, a) = (axes.column(0).into_owned(), axes.column(2).into_owned());
        let extent = |axis: &V| {
            model
                .points
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                    let s = (v3(p) - c0).dot(axis);
                    (lo.min(s), hi.max(s))
                })
        };
        let (lo, hi) = extent(&n);
        let (mlo, mhi) = extent(&axes.column(1).into_owned());
        // The model's points are all finite (`Model::from_cloud` drops the rest).
        (hi - lo <= MAX_THICKNESS_RATIO * (mhi - mlo)).then_some(NearPlanar { c0, n, a, lo, hi })
    }

    /// The part's extent along its normal (m).
    pub(super) fn thickness(&self) -> f64 {
        self.hi - self.lo
    }

    /// The samples (point, normal) of the face whose outward normal is `sign · n`: facing
    /// along it within 15°, in the outer half of the thickness.
    pub(super) fn face_samples(&self, model: &Model, sign: f64) -> Vec<(V, V)> {
        let nf = self.n * sign;
        let outer = if sign > 0.0 { self.hi } else { -self.lo };
        let cos_face = 15f64.to_radians().cos();
        model
            .points
            .iter()
            .zip(&model.normals)
            .map(|(p, q)| (v3(p), v3(q)))
            .filter(|(p, q)| {
                q.dot(&nf) >= cos_face && (p - self.c0).dot(&nf) >= outer - 0.5 * self.thickness()
            })
            .collect()
    }
}

impl PlanarPart {
    /// The part's two large faces, if the model is near-planar (see [`MAX_THICKNESS_RATIO`]);
    /// `None` otherwise.
    pub fn from_model(model: &Model) -> Option<PlanarPart> {
        let near = NearPlanar::of(model)?;
        let cell = (3.0 * model.spacing).max(0.003);
        let faces = [1.0, -1.0]
            .into_iter()
            .filter_map(|s: f64| {
                let on_face: Vec<V> = near
                    .face_samples(model, s)
                    .into_iter()
                    .map(|(p, _)| p)
                    .collect();
                // The face's samples in its plane, thinned to one per half cell.
                (on_face.len() >= 50)
                    .then(|| Flat::new(near.n * s, near.a, &on_face, Some(0.5 * cell)))
            })
            .collect::<Vec<_>>();
        (!faces.is_empty()).then_some(PlanarPart {
            faces,
            cell,
            spacing: model.spacing,
        })
    }

    /// Hypotheses for the part in `target` (which needs normals) seen from `viewpoint`, best
    /// overlap first, each at least [`MIN_OVERLAP`].
    pub fn hypotheses(&self, target: &Target, viewpoint: &V) -> Vec<PlanarMatch> {
        let mut out = Vec::new();
        for patch in patches(target, self.spacing, viewpoint) {
            for face in &self.faces {
                let ratio = patch.gyration / face.gyration;
                if !(1.0 / SIZE_RATIO..=SIZE_RATIO).contains(&ratio) {
                    continue;
                }
                out.extend(self.match_face(face, &patch));
            }
        }
        out.sort_by(|a, b| b.overlap.total_cmp(&a.overlap));
        out
    }

    /// The best two in-plane placements of `face` on `patch`.
    fn match_face(&self, face: &Flat, patch: &Flat) -> Vec<PlanarMatch> {
        let grid = Overlap::new(patch, face, self.cell);
        let mut stamp = vec![0u32; grid.occupied.len()];
        let mut tag = 0u32;
        let mut iou = |theta: f64, du: f64, dv: f64| {
            tag += 1;
            grid.iou(&face.pts, theta, du, dv, &mut stamp, tag)
        };
        let steps = 180;
        let coarse: Vec<f64> = (0..steps)
            .map(|k| iou(std::f64::consts::TAU * k as f64 / steps as f64, 0.0, 0.0))
            .collect();
        // Local maxima of the circular sweep, best first, at least 10° apart.
        let mut peaks: Vec<usize> = (0..steps)
            .filter(|&k| {
                coarse[k] >= coarse[(k + steps - 1) % steps] && coarse[k] >= coarse[(k + 1) % steps]
            })
            .collect();
        peaks.sort_by(|&i, &j| coarse[j].total_cmp(&coarse[i]));
        let mut chosen: Vec<usize> = Vec::new();
        for k in peaks {
            let apart = |j: &usize| {
                let d = (k as i64 - *j as i64).rem_euclid(steps as i64);
                d.min(steps as i64 - d) >= 5
            };
            if chosen.iter().all(apart) {
                chosen.push(k);
            }
            if chosen.len() == 2 {
                break;
            }
        }
        // A patch partly hidden (by a neighbour or a fixture above the part) has its centroid
        // off the face's, and a climb from the two centroids put together can end in a wrong
        // turn (the demo plate a fifth hidden: a half turn, or 6° / 7 mm off): each peak is
        // also climbed from starts moved along the patch's axes, and the best of its climbs
        // kept, one match per peak as before.
        let shift = 0.35 * face.gyration;
        let offsets = [
            [0.0, 0.0],
            [shift, 0.0],
            [-shift, 0.0],
            [0.0, shift],
            [0.0, -shift],
        ];
        let mut climb = |start: [f64; 3]| {
            // Hill-climb rotation and offset, halving the steps when no neighbour is better.
            let mut x = start;
            let mut best = iou(x[0], x[1], x[2]);
            let mut step = [1f64.to_radians(), 0.5 * self.cell, 0.5 * self.cell];
            for _ in 0..3 {
                for _ in 0..15 {
                    let mut moved = false;
                    for d in 0..3 {
                        for sign in [-1.0, 1.0] {
                            let mut y = x;
                            y[d] += sign * step[d];
                            let s = iou(y[0], y[1], y[2]);
                            if s > best {
                                (best, x, moved) = (s, y, true);
                            }
                        }
                    }
                    if !moved {
                        break;
                    }
                }
                step = step.map(|s| 0.5 * s);
            }
            (x, best)
        };
        chosen
            .into_iter()
            .filter_map(|k| {
                let theta = std::f64::consts::TAU * k as f64 / steps as f64;
                let (x, best) = offsets
                    .iter()
                    .map(|&[du, dv]| climb([theta, du, dv]))
                    .max_by(|a, b| a.1.total_cmp(&b.1))?;
                (best >= MIN_OVERLAP).then(|| PlanarMatch {
                    t_scene_model: pose(face, patch, x),
                    overlap: best,
                })
            })
            .collect()
    }
}

/// `T_scene_model` putting `face` on `patch`, turned by `theta` in the plane and its centroid
/// offset by `(du, dv)` from the patch's (patch axes).
fn pose(face: &Flat, patch: &Flat, [theta, du, dv]: [f64; 3]) -> Isometry3<f64> {
    let (s, c) = theta.sin_cos();
    let a = patch.a * c + patch.b * s;
    let b = -patch.a * s + patch.b * c;
    // Rotation taking the face's frame (a, b, n) onto the turned patch frame (a', b', n).
    let r = Matrix3::from_columns(&[a, b, patch.n])
        * Matrix3::from_columns(&[face.a, face.b, face.n]).transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    let t = patch.c + patch.a * du + patch.b * dv - rot * face.c;
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// The scene's smooth planar patches of at least 100 points, fitted within 2 mm rms.
fn patches(target: &Target, spacing: f64, viewpoint: &V) -> Vec<Flat> {
    let Some(normals) = target.normals.as_ref() else {
        return Vec::new();
    };
    let r = (2.5 * spacing) as f32;
    let cos_n = 10f64.to_radians().cos() as f32;
    let pts = &target.points;
    let dot = |a: &[f32; 3], b: &[f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let mut label = vec![u32::MAX; pts.len()];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..pts.len() {
        if label[seed] != u32::MAX {
            continue;
        }
        let id = seed as u32;
        label[seed] = id;
        stack.push(seed);
        let mut members = vec![seed];
        while let Some(i) = stack.pop() {
            let (p, n) = (&pts[i], &normals[i]);
            for (j, _) in target.tree.within(p, r) {
                if label[j] != u32::MAX || dot(n, &normals[j]) < cos_n {
                    continue;
                }
                let d = [pts[j][0] - p[0], pts[j][1] - p[1], pts[j][2] - p[2]];
                if dot(n, &d).abs() > 0.25 * r {
                    continue;
                }
                label[j] = id;
                stack.push(j);
                members.push(j);
            }
        }
        if members.len() < 100 {
            continue;
        }
        let (c, eig, axes) = principal(pts, members.iter().copied());
        if eig[0].max(0.0).sqrt() > 0.002 {
            continue;
        }
        let mut n = axes.column(0).into_owned();
        if n.dot(&(viewpoint - c)) < 0.0 {
            n = -n;
        }
        let members: Vec<V> = members.iter().map(|&i| v3(&pts[i])).collect();
        out.push(Flat::new(n, axes.column(2).into_owned(), &members, None));
    }
    out
}

/// A patch's occupancy grid, large enough for a face anywhere near it.
struct Overlap {
    half: f64,
    dim: usize,
    cell: f64,
    occupied: Vec<bool>,
    count: usize,
}

impl Overlap {
    fn new(patch: &Flat, face: &Flat, cell: f64) -> Overlap {
        let reach = |pts: &[[f64; 2]]| {
            pts.iter()
                .map(|p| p[0].abs().max(p[1].abs()))
                .fold(0.0, f64::max)
        };
        let half = reach(&patch.pts).max(reach(&face.pts) * std::f64::consts::SQRT_2) + 8.0 * cell;
        let dim = (2.0 * half / cell).ceil() as usize;
        let mut occupied = vec![false; dim * dim];
        let mut count = 0;
        for p in &patch.pts {
            if let Some(k) = Self::index(half, dim, cell, p[0], p[1]) {
                count += !occupied[k] as usize;
                occupied[k] = true;
            }
        }
        Overlap {
            half,
            dim,
            cell,
            occupied,
            count,
        }
    }

    #[inline]
    fn index(half: f64, dim: usize, cell: f64, u: f64, v: f64) -> Option<usize> {
        let (i, j) = (((u + half) / cell).floor(), ((v + half) / cell).floor());
        (i >= 0.0 && j >= 0.0 && (i as usize) < dim && (j as usize) < dim)
            .then(|| j as usize * dim + i as usize)
    }

    /// Intersection over union of the patch's cells and those of `pts` turned by `theta` and
    /// shifted by `(du, dv)`; `stamp` (one slot per cell) counts each cell once for `tag`.
    fn iou(
        &self,
        pts: &[[f64; 2]],
        theta: f64,
        du: f64,
        dv: f64,
        stamp: &mut [u32],
        tag: u32,
    ) -> f64 {
        let (s, c) = theta.sin_cos();
        let (mut cells, mut inter, mut outside) = (0usize, 0usize, 0usize);
        for p in pts {
            let (u, v) = (c * p[0] - s * p[1] + du, s * p[0] + c * p[1] + dv);
            match Self::index(self.half, self.dim, self.cell, u, v) {
                Some(k) if stamp[k] != tag => {
                    stamp[k] = tag;
                    cells += 1;
                    inter += self.occupied[k] as usize;
                }
                Some(_) => {}
                // Off the grid (a far offset): counted per point, an upper bound on its cells.
                None => outside += 1,
            }
        }
        let union = cells + outside + self.count - inter;
        inter as f64 / union.max(1) as f64
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::pose::localize::{prepare_scene, PreparedScene, SceneConfig};
    use crate::pose::sample::sample_surface_spacing;
    use crate::pose::synth;

    /// `mesh` sampled every 2 mm, as a part's model.
    pub(crate) fn model(mesh: &crate::pose::mesh::Mesh) -> Model {
        Model::from_cloud(&sample_surface_spacing(mesh, 0.002, 400_000, 1, "part").unwrap())
            .unwrap()
    }

    /// Rotation angle (deg) and translation (mm) between two poses.
    fn error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        let d = a.inverse() * b;
        (
            d.rotation.angle().to_degrees(),
            (a.translation.vector - b.translation.vector).norm() * 1e3,
        )
    }

    /// The capture of `meshes` (each with its `T_camera_mesh`) by a camera at
    /// `t_camera_table`, taken in the table's frame with normals estimated there, as the
    /// pipeline prepares a capture.
    pub(crate) fn prepared_on_table(
        meshes: &[(&crate::pose::mesh::Mesh, Isometry3<f64>)],
        t_camera_table: &Isometry3<f64>,
        opts: &synth::SceneOptions,
    ) -> PreparedScene {
        let cloud = synth::scene(meshes, t_camera_table, opts);
        let t_table_camera = t_camera_table.inverse();
        let mut base = crate::jobs::localize::cloud_in_base(&cloud, &t_table_camera);
        base.normals = None;
        let mut cfg = SceneConfig::default();
        cfg.view.t_scene_camera = t_table_camera;
        prepare_scene(&base, &cfg).unwrap()
    }

    /// `part`'s face matches in that capture ([`prepared_on_table`]).
    fn matches_on_table(
        part: &PlanarPart,
        meshes: &[(&crate::pose::mesh::Mesh, Isometry3<f64>)],
        t_camera_table: &Isometry3<f64>,
        opts: &synth::SceneOptions,
    ) -> Vec<PlanarMatch> {
        let scene = prepared_on_table(meshes, t_camera_table, opts);
        part.hypotheses(&scene.target, &scene.view.t_scene_camera.translation.vector)
    }

    #[test]
    fn only_near_planar_parts_have_faces() {
        assert!(PlanarPart::from_model(&model(&synth::plate_with_holes())).is_some());
        assert!(PlanarPart::from_model(&model(&synth::featured_block())).is_none());
        assert!(PlanarPart::from_model(&model(&synth::curved_panel())).is_none());
    }

    /// The plate on the table under a camera 0.6 m up, face up and face down, noise-free and
    /// with 0.5 mm of depth noise: the best match is the true pose within a grid cell and 2°
    /// before any ICP. (The plate turned a half turn overlaps by about 0.74 against 0.84: ICP
    /// and verification tell those apart.)
    #[test]
    fn the_plate_is_found_face_up_and_face_down_before_icp() {
        let plate = synth::plate_with_holes();
        let part = PlanarPart::from_model(&model(&plate)).unwrap();
        let t_camera_table = synth::camera_above_table(0.6);
        for (flip, noise) in [(false, 0.0), (true, 0.0), (false, 0.0005), (true, 0.0005)] {
            // On the table, turned 0.7 rad, off centre; upside down it rests on its top face.
            let mut t_table_part = Isometry3::new(V::new(0.03, -0.02, 0.0), V::z() * 0.7);
            if flip {
                t_table_part *=
                    Isometry3::new(V::new(0.0, 0.0, 0.01), V::x() * std::f64::consts::PI);
            }
            let opts = synth::SceneOptions {
                noise,
                ..Default::default()
            };
            let found = matches_on_table(
                &part,
                &[(&plate, t_camera_table * t_table_part)],
                &t_camera_table,
                &opts,
            );
            assert!(!found.is_empty(), "flip {flip} noise {noise}: no match");
            let (deg, mm) = error(&found[0].t_scene_model, &t_table_part);
            assert!(
                deg < 2.0 && mm < part.cell * 1e3,
                "flip {flip} noise {noise}: {deg:.2}° {mm:.2} mm, overlap {:.3}",
                found[0].overlap
            );
            assert!(found[0].overlap > 0.8, "{}", found[0].overlap);
        }
    }

    /// The plate with about a fifth of its face hidden under a block held above it (as
    /// a part on a cart is by its neighbour or a fixture): the patch the sensor sees is off
    /// the face's centroid, and a match climbed from the two centroids put together ended a
    /// half turn or 6° / 7 mm off in two of these three (a corner hidden the other way still
    /// ends turned a half turn, for ICP and verification to settle). Climbed from offsets too,
    /// the best match is the pose.
    #[test]
    fn a_plate_partly_hidden_is_matched_off_the_patch_centroid() {
        let plate = synth::plate_with_holes();
        let part = PlanarPart::from_model(&model(&plate)).unwrap();
        let t_camera_table = synth::camera_above_table(0.6);
        let t_table_part = Isometry3::new(V::new(0.03, -0.02, 0.0), V::z() * 0.7);
        let t_camera_part = t_camera_table * t_table_part;
        // The block's footprint in the plate's frame (the plate spans ±80 × ±60 mm); its top
        // is too small to be taken for the plate's face.
        for (lo, hi) in [
            ([0.03, -0.04], [0.11, 0.04]),
            ([0.02, -0.07], [0.10, 0.01]),
            ([-0.11, -0.07], [-0.03, 0.01]),
        ] {
            let cover = synth::box_mesh([lo[0], lo[1], 0.06], [hi[0], hi[1], 0.14]);
            let found = matches_on_table(
                &part,
                &[(&plate, t_camera_part), (&cover, t_camera_part)],
                &t_camera_table,
                &synth::SceneOptions::default(),
            );
            assert!(!found.is_empty(), "block at {lo:?}-{hi:?}: no match");
            let (deg, mm) = error(&found[0].t_scene_model, &t_table_part);
            assert!(
                deg < 2.0 && mm < part.cell * 1e3,
                "block at {lo:?}-{hi:?}: {deg:.2}° {mm:.2} mm, overlap {:.3}",
                found[0].overlap
            );
        }
    }
}
