//! The in-plane pose of a near-planar part, set by where its face ends in the capture.
//!
//! A plate lying on a table shows the sensor one face. Point-to-plane ICP measures only motion
//! along that face's normal, so the plate's two in-plane translations and its turn about the
//! normal are all but unobserved (the information matrix's ratio for them is 10⁻⁷ to 10⁻¹⁹
//! on the estimator bench's plates): the layers leave them where the start put them, and the
//! searches of [`super::slide`] and [`super::surface_end`] set them only to 0.5-6 mm and a
//! degree (scenes 43, 92, 117 and 121 of that bench).
//!
//! What does fix them is the face's outline: its outer edge, its holes and notches. In an
//! ordered capture the outline is sharp: a pixel on the face and its neighbour beyond the edge
//! (the table through a hole, the floor past the rim, the part's own side wall) bracket the
//! edge, and where both pixels' rays cross the face's plane the edge lies between, uniformly.
//! Their midpoint is an edge sample with no bias, within half a pixel. The model's outline is
//! its side walls: their samples lie on the outline exactly (a wall is the outline extruded
//! along the normal), with the outline's normal as their own. A 2-D point-to-line ICP of the
//! edge samples against the wall samples, in the face's plane, then sets the three in-plane
//! motions from a thousand or more edge samples at once.
//!
//! Only edges the part's own: a neighbour in front of the face is an occluder (its edge is
//! the occluder's), a neighbour without a measurement says nothing (a shadow), and pixels off
//! the crop or the image bound no edge.
//!
//! Written here because no crate does image-edge registration of a known outline; the solve is
//! a 3 × 3 Gauss-Newton step.

use super::icp::Model;
use super::kdtree::KdTree3;
use super::planar::NearPlanar;
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

type V = Vector3<f64>;

/// A model sample is on a side wall when its normal is within this angle of the face's plane.
const WALL_ANGLE_DEG: f64 = 20.0;
/// How far outside the face's silhouette (at the pose given) a face pixel may lie and still
/// count as the part's (m): the in-plane error the refinement is asked to mend.
const REACH: f64 = 0.02;
/// Fewest edge samples matched for the refinement to be trusted.
pub const MIN_EDGES: usize = 60;
/// Correspondence distances of the 2-D ICP's stages (m): the first covers [`REACH`].
const STAGES: [f64; 4] = [0.02, 0.008, 0.003, 0.0015];

/// The outline of a near-planar part's two large faces, in the part's frame.
#[derive(Clone)]
pub struct Outline {
    faces: Vec<Face>,
}

/// One face: outward normal `n` (part frame), the plane `n · x = offset`, in-plane axes `a`
/// and `b = n × a`, the wall samples in `(a, b)` coordinates with their outward 2-D normals,
/// and the face's silhouette on a grid, grown by [`REACH`].
#[derive(Clone)]
struct Face {
    n: V,
    offset: f64,
    /// The part's extent along `n` (m): a pixel less deep than this behind the face is on a
    /// side wall.
    thickness: f64,
    a: V,
    b: V,
    walls: Vec<[f64; 2]>,
    wall_normals: Vec<[f64; 2]>,
    tree: std::sync::Arc<KdTree3>,
    mask: Mask,
}

impl std::fmt::Debug for Outline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outline")
            .field("faces", &self.faces.len())
            .field(
                "wall_samples",
                &self.faces.iter().map(|f| f.walls.len()).collect::<Vec<_>>(),
            )
            .finish()
    }
}

/// A boolean grid over a face's `(a, b)` coordinates.
#[derive(Clone, Debug)]
struct Mask {
    lo: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    on: Vec<bool>,
}

impl Mask {
    fn contains(&self, p: [f64; 2]) -> bool {
        let i = ((p[0] - self.lo[0]) / self.cell).floor();
        let j = ((p[1] - self.lo[1]) / self.cell).floor();
        if i < 0.0 || j < 0.0 || i >= self.nx as f64 || j >= self.ny as f64 {
            return false;
        }
        self.on[j as usize * self.nx + i as usize]
    }
}

fn v3(p: &[f32; 3]) -> V {
    V::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// The capture's pixels inside the crop, still in their image order: a window of the image
/// (`u0`, `v0`, `width` × `height`), its points in the scene's frame, NaN where the sensor
/// measured nothing or the point lies outside the crop.
#[derive(Clone, Debug, Default)]
pub struct OrderedWindow {
    pub u0: usize,
    pub v0: usize,
    pub width: usize,
    pub height: usize,
    pub points: Vec<[f32; 3]>,
}

impl OrderedWindow {
    /// The window of an ordered `width` × `height` capture (`points` in image order) around
    /// its points at `kept` (ascending indices: the crop's); `None` for an unordered cloud or
    /// when none is kept.
    pub fn new(
        points: &[[f32; 3]],
        width: usize,
        height: usize,
        kept: &[usize],
    ) -> Option<OrderedWindow> {
        if height < 2 || width < 2 || points.len() != width * height {
            return None;
        }
        let (v0, v1) = (kept.first()? / width, kept.last()? / width);
        let (u0, u1) = kept
            .par_iter()
            .fold(
                || (usize::MAX, 0),
                |(lo, hi), &i| (lo.min(i % width), hi.max(i % width)),
            )
            .reduce(|| (usize::MAX, 0), |a, b| (a.0.min(b.0), a.1.max(b.1)));
        let (w, h) = (u1 - u0 + 1, v1 - v0 + 1);
        let mut out = vec![[f32::NAN; 3]; w * h];
        for &i in kept {
            out[(i / width - v0) * w + i % width - u0] = points[i];
        }
        Some(OrderedWindow {
            u0,
            v0,
            width: w,
            height: h,
            points: out,
        })
    }
}

/// The in-plane refinement's result.
#[derive(Clone, Debug, PartialEq)]
pub struct InPlane {
    pub t_scene_model: Isometry3<f64>,
    /// Edge samples matched in the last stage.
    pub edges: usize,
    /// Their RMS point-to-line distance (m).
    pub rms: f64,
    /// How far the face's centroid moved in its plane (m) and the turn about its normal (rad).
    pub moved: f64,
    pub turned: f64,
}

impl Outline {
    /// The outline of `model`'s two large faces when the part is near-planar and has side
    /// walls; `None` otherwise.
    pub fn from_model(model: &Model) -> Option<Outline> {
        let near = NearPlanar::of(model)?;
        let sin_wall = WALL_ANGLE_DEG.to_radians().sin();
        let faces: Vec<Face> = [1.0f64, -1.0]
            .into_iter()
            .filter_map(|s| {
                // The face's own normal and plane: its samples' mean normal (the principal
                // axis of a sampled model tilts by the sampling's imbalance, 10⁻³ rad, which
                // over a 0.4 m plate puts its plane 0.2 mm off) and their mean height.
                let on_face = near.face_samples(model, s);
                if on_face.len() < 50 {
                    return None;
                }
                let nf = on_face.iter().map(|(_, q)| q).sum::<V>().normalize();
                let offset =
                    on_face.iter().map(|(p, _)| p.dot(&nf)).sum::<f64>() / on_face.len() as f64;
                let a = (near.a - nf * near.a.dot(&nf)).normalize();
                let bf = nf.cross(&a);
                let uv = |p: &V| [p.dot(&a), p.dot(&bf)];
                let mut walls = Vec::new();
                let mut wall_normals = Vec::new();
                for (p, q) in model.points.iter().zip(&model.normals) {
                    let (p, q) = (v3(p), v3(q));
                    if q.dot(&nf).abs() <= sin_wall {
                        let m = [q.dot(&a), q.dot(&bf)];
                        let l = (m[0] * m[0] + m[1] * m[1]).sqrt();
                        if l > 0.5 {
                            walls.push(uv(&p));
                            wall_normals.push([m[0] / l, m[1] / l]);
                        }
                    }
                }
                if walls.len() < MIN_EDGES {
                    return None;
                }
                let face_pts: Vec<[f64; 2]> = on_face.iter().map(|(p, _)| uv(p)).collect();
                let tree = KdTree3::new(
                    &walls
                        .iter()
                        .map(|w| [w[0] as f32, w[1] as f32, 0.0])
                        .collect::<Vec<_>>(),
                );
                Some(Face {
                    n: nf,
                    offset,
                    thickness: near.thickness(),
                    a,
                    b: bf,
                    walls,
                    wall_normals,
                    tree: std::sync::Arc::new(tree),
                    mask: grown_mask(&face_pts, model.spacing),
                })
            })
            .collect();
        (!faces.is_empty()).then_some(Outline { faces })
    }

    /// Refine `t_scene_model`'s in-plane motions (the two translations in the face's plane and
    /// the turn about its normal) by the outline of the face `camera` (the sensor's origin,
    /// scene frame) sees, in `window`. The plane itself is left as given. `None` when no face
    /// is turned toward the camera or fewer than [`MIN_EDGES`] edge samples are matched.
    pub fn refine(
        &self,
        window: &OrderedWindow,
        camera: &V,
        t_scene_model: &Isometry3<f64>,
    ) -> Option<InPlane> {
        // The face turned toward the camera.
        let face = self.faces.iter().find(|f| {
            let n = t_scene_model.rotation * f.n;
            let on = t_scene_model * Point3::from(f.n * f.offset);
            n.dot(&(camera - on.coords)) > 0.0
        })?;
        let samples = edge_samples(face, window, camera, t_scene_model);
        if samples.len() < MIN_EDGES {
            return None;
        }
        let centre = samples
            .iter()
            .fold([0.0, 0.0], |s, e| [s[0] + e.0[0], s[1] + e.0[1]]);
        let centre = [
            centre[0] / samples.len() as f64,
            centre[1] / samples.len() as f64,
        ];
        // G (a 2-D rigid motion about `centre`, part-frame face coordinates) takes the edge
        // samples onto the walls.
        let (mut theta, mut t) = (0.0f64, [0.0f64, 0.0]);
        let apply = |theta: f64, t: [f64; 2], p: [f64; 2]| {
            let (s, c) = theta.sin_cos();
            let (x, y) = (p[0] - centre[0], p[1] - centre[1]);
            [
                c * x - s * y + centre[0] + t[0],
                s * x + c * y + centre[1] + t[1],
            ]
        };
        let rotate = |theta: f64, d: [f64; 2]| {
            let (s, c) = theta.sin_cos();
            [c * d[0] - s * d[1], s * d[0] + c * d[1]]
        };
        let (mut edges, mut rms) = (0, 0.0);
        for max_d in STAGES {
            for _ in 0..20 {
                let mut h = Matrix3::<f64>::zeros();
                let mut g = V::zeros();
                let (mut n_used, mut ss) = (0usize, 0.0);
                for (p, dir) in &samples {
                    let q = apply(theta, t, *p);
                    let Some((k, _)) = face
                        .tree
                        .nearest_within(&[q[0] as f32, q[1] as f32, 0.0], (max_d * max_d) as f32)
                    else {
                        continue;
                    };
                    let nm = face.wall_normals[k];
                    let d = rotate(theta, *dir);
                    // The edge's outward direction (face to beyond) agrees with the wall's
                    // outward normal: a hole's rim is not matched to the outer edge beside it.
                    if d[0] * nm[0] + d[1] * nm[1] < 0.3 {
                        continue;
                    }
                    let m = face.walls[k];
                    let r = nm[0] * (q[0] - m[0]) + nm[1] * (q[1] - m[1]);
                    let (x, y) = (q[0] - centre[0] - t[0], q[1] - centre[1] - t[1]);
                    let j = V::new(nm[0] * -y + nm[1] * x, nm[0], nm[1]);
                    // Huber weights at a third of the stage's distance.
                    let k_h = max_d / 3.0;
                    let w = if r.abs() <= k_h { 1.0 } else { k_h / r.abs() };
                    h += w * j * j.transpose();
                    g += w * r * j;
                    n_used += 1;
                    ss += r * r;
                }
                if n_used < MIN_EDGES {
                    return None;
                }
                edges = n_used;
                rms = (ss / n_used as f64).sqrt();
                let step = h.cholesky()?.solve(&(-g));
                // Linearised about the samples' centre where G puts it (`centre + t`), so the
                // step composes by adding: R(dθ)(q − c) + c + dt = R(θ + dθ)(p − centre) +
                // centre + t + dt.
                let (dth, dt) = (step[0], [step[1], step[2]]);
                theta += dth;
                t = [t[0] + dt[0], t[1] + dt[1]];
                if dth.abs() < 1e-7 && dt[0].hypot(dt[1]) < 1e-7 {
                    break;
                }
            }
        }
        // G in the part frame, as a 3-D isometry: the turn about the face's normal through
        // `centre` on the plane, then the offset in the plane.
        let axis = nalgebra::Unit::new_normalize(face.n);
        let rot = UnitQuaternion::from_axis_angle(&axis, theta);
        let c3 = face.a * centre[0] + face.b * centre[1];
        let shift = face.a * t[0] + face.b * t[1];
        let g = Translation3::from(c3 + shift) * rot * Translation3::from(-c3);
        let t_new = t_scene_model * g.inverse();
        Some(InPlane {
            t_scene_model: t_new,
            edges,
            rms,
            moved: t[0].hypot(t[1]),
            turned: theta.abs(),
        })
    }
}

/// The face's silhouette on a grid of cells of three model spacings (at least 3 mm), grown
/// by [`REACH`].
fn grown_mask(face: &[[f64; 2]], spacing: f64) -> Mask {
    let cell = (3.0 * spacing).max(0.003);
    let grow = (REACH / cell).ceil() as usize + 1;
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for p in face {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let lo = [
        lo[0] - (grow + 1) as f64 * cell,
        lo[1] - (grow + 1) as f64 * cell,
    ];
    let nx = ((hi[0] - lo[0]) / cell).ceil() as usize + grow + 2;
    let ny = ((hi[1] - lo[1]) / cell).ceil() as usize + grow + 2;
    let mut seed = vec![false; nx * ny];
    for p in face {
        let i = ((p[0] - lo[0]) / cell) as usize;
        let j = ((p[1] - lo[1]) / cell) as usize;
        seed[j * nx + i] = true;
    }
    // Grown by a square of `grow` cells each way: a 1-D maximum along the rows, then along the
    // columns.
    let on = grown_along(&grown_along(&seed, nx, ny, grow, true), nx, ny, grow, false);
    Mask {
        lo,
        cell,
        nx,
        ny,
        on,
    }
}

/// `cells` (an `nx` × `ny` grid, row-major) with each set cell also setting the `grow` cells on
/// either side of it along its row (`along_rows`) or its column.
fn grown_along(cells: &[bool], nx: usize, ny: usize, grow: usize, along_rows: bool) -> Vec<bool> {
    let mut out = vec![false; nx * ny];
    for j in 0..ny {
        for i in 0..nx {
            if !cells[j * nx + i] {
                continue;
            }
            let (at, len) = if along_rows { (i, nx) } else { (j, ny) };
            for k in at.saturating_sub(grow)..(at + grow + 1).min(len) {
                let (ii, jj) = if along_rows { (k, j) } else { (i, k) };
                out[jj * nx + ii] = true;
            }
        }
    }
    out
}

/// The face's edge samples in `window`: for each pair of neighbouring pixels (along a row or a
/// column) of which one lies on the face's plane within the part's grown silhouette and the
/// other measurably behind it, the midpoint of where their rays from `camera` cross the plane,
/// with the direction from the first to the second; both in the face's coordinates (part
/// frame) at `t_scene_model`.
fn edge_samples(
    face: &Face,
    window: &OrderedWindow,
    camera: &V,
    t_scene_model: &Isometry3<f64>,
) -> Vec<([f64; 2], [f64; 2])> {
    let n = t_scene_model.rotation * face.n;
    let d = (t_scene_model * Point3::from(face.n * face.offset))
        .coords
        .dot(&n);
    let t_model_scene = t_scene_model.inverse();
    let height = |p: &[f32; 3]| v3(p).dot(&n) - d;
    let to_face = |x: &V| {
        let m = t_model_scene * Point3::from(*x);
        [m.coords.dot(&face.a), m.coords.dot(&face.b)]
    };
    // The plane's measurement noise: three robust deviations of the heights of the pixels
    // near it and on the face, at least 0.3 mm, at most 2 mm.
    let w = window.width;
    let on_plane = |i: usize| -> Option<f64> {
        let p = &window.points[i];
        if !p[0].is_finite() {
            return None;
        }
        let h = height(p);
        (h.abs() < 0.004 && face.mask.contains(to_face(&v3(p)))).then_some(h)
    };
    let mut hs: Vec<f64> = (0..window.points.len())
        .into_par_iter()
        .step_by(7)
        .filter_map(|i| on_plane(i).map(f64::abs))
        .collect();
    if hs.len() < 20 {
        return Vec::new();
    }
    let mid = hs.len() / 2;
    let (_, m, _) = hs.select_nth_unstable_by(mid, f64::total_cmp);
    let tol = (3.0 * 1.4826 * *m).clamp(0.0003, 0.002);
    let ray_on_plane = |p: &[f32; 3]| -> Option<V> {
        let dir = v3(p) - camera;
        let den = dir.dot(&n);
        (den.abs() > 1e-9).then(|| camera + dir * ((d - camera.dot(&n)) / den))
    };
    (0..window.height)
        .into_par_iter()
        .flat_map_iter(|j| {
            let mut out = Vec::new();
            for i in 0..w {
                let here = j * w + i;
                let p = &window.points[here];
                if !p[0].is_finite() {
                    continue;
                }
                let hp = height(p);
                for there in [
                    (i + 1 < w).then_some(here + 1),
                    (j + 1 < window.height).then_some(here + w),
                ]
                .into_iter()
                .flatten()
                {
                    let q = &window.points[there];
                    if !q[0].is_finite() {
                        continue;
                    }
                    let hq = height(q);
                    // One on the plane, the other behind it by more than the noise.
                    let (inner, outer) = if hp.abs() <= tol && hq < -2.0 * tol {
                        (p, q)
                    } else if hq.abs() <= tol && hp < -2.0 * tol {
                        (q, p)
                    } else {
                        continue;
                    };
                    let (Some(a), Some(b)) = (ray_on_plane(inner), ray_on_plane(outer)) else {
                        continue;
                    };
                    let fa = to_face(&a);
                    if !face.mask.contains(fa) {
                        continue;
                    }
                    let fb = to_face(&b);
                    let (dx, dy) = (fb[0] - fa[0], fb[1] - fa[1]);
                    let l = dx.hypot(dy);
                    // Two pixels' rays cross the plane far apart only at a grazing view.
                    if l <= 0.0 || l > 0.01 {
                        continue;
                    }
                    // A pixel on a side wall turned toward the sensor lies on the outline
                    // itself (the wall is the outline extruded along the normal), within the
                    // noise. The face pixel before it may be on the wall's top too, within the
                    // noise of the plane, and its ray crosses the plane outside the outline by
                    // up to a millimetre; the midpoint would take half of that outward.
                    let h_outer = height(outer);
                    let edge = if h_outer > -face.thickness + tol {
                        let x = v3(outer) - n * h_outer;
                        to_face(&x)
                    } else {
                        [0.5 * (fa[0] + fb[0]), 0.5 * (fa[1] + fb[1])]
                    };
                    out.push((edge, [dx / l, dy / l]));
                }
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::localize::PreparedScene;
    use crate::pose::metrics::pose_error;
    use crate::pose::planar::tests::{model, prepared_on_table};
    use crate::pose::synth;

    /// Translation (mm) and rotation (deg) between two poses.
    fn error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        let (m, r) = pose_error(a, b);
        (m * 1e3, r.to_degrees())
    }

    /// The capture of `meshes` by a camera at `t_camera_table` with `noise` (m) of depth noise,
    /// prepared as the pipeline prepares one.
    fn prepared(
        meshes: &[(&crate::pose::mesh::Mesh, Isometry3<f64>)],
        t_camera_table: &Isometry3<f64>,
        noise: f64,
    ) -> PreparedScene {
        let opts = synth::SceneOptions {
            noise,
            ..Default::default()
        };
        prepared_on_table(meshes, t_camera_table, &opts)
    }

    /// The true pose moved in the plate's plane (part frame): 3 mm, −2 mm and 1.5° about its
    /// normal, as ICP leaves a plate on a table.
    fn off_in_plane(t_table_part: &Isometry3<f64>) -> Isometry3<f64> {
        t_table_part * Isometry3::new(V::new(0.003, -0.002, 0.0), V::z() * 1.5f64.to_radians())
    }

    #[test]
    fn only_near_planar_parts_with_walls_have_an_outline() {
        assert!(Outline::from_model(&model(&synth::plate_with_holes())).is_some());
        assert!(Outline::from_model(&model(&synth::featured_block())).is_none());
        assert!(Outline::from_model(&model(&synth::curved_panel())).is_none());
    }

    /// The plate on the table, face up and face down, seen straight down and obliquely,
    /// noise-free and with 0.3 mm of depth noise, from 3.6 mm / 1.5° off in its plane: the
    /// outline puts it back within 0.15 mm and 0.03° (pixels 1.0-1.3 mm on the plate). The
    /// plane is not moved.
    #[test]
    fn the_outline_sets_the_plates_in_plane_pose() {
        let plate = synth::plate_with_holes();
        let outline = Outline::from_model(&model(&plate)).unwrap();
        for (cam, flip, noise) in [
            (0, false, 0.0),
            (0, true, 0.0003),
            (1, false, 0.0),
            (1, false, 0.0003),
            (1, true, 0.0003),
        ] {
            let t_camera_table = if cam == 0 {
                synth::camera_above_table(0.6)
            } else {
                synth::camera_oblique(0.65, 0.5, 0.4)
            };
            let mut t_table_part = Isometry3::new(V::new(0.03, -0.02, 0.0), V::z() * 0.7);
            if flip {
                t_table_part *=
                    Isometry3::new(V::new(0.0, 0.0, 0.01), V::x() * std::f64::consts::PI);
            }
            let scene = prepared(
                &[(&plate, t_camera_table * t_table_part)],
                &t_camera_table,
                noise,
            );
            let start = off_in_plane(&t_table_part);
            let camera = scene.view.t_scene_camera.translation.vector;
            let found = outline
                .refine(scene.window.as_ref().unwrap(), &camera, &start)
                .expect("edges in view");
            let (mm, deg) = error(&found.t_scene_model, &t_table_part);
            let case = format!("camera {cam} flip {flip} noise {noise}");
            assert!(
                mm < 0.15 && deg < 0.03,
                "{case}: {mm:.3} mm {deg:.4}° off, {} edges, rms {:.3} mm",
                found.edges,
                found.rms * 1e3
            );
            assert!(found.edges > 300, "{case}: {} edges", found.edges);
            // The face's plane stays where it was given.
            let n0 = start.rotation * V::z();
            let n1 = found.t_scene_model.rotation * V::z();
            assert!(n0.angle(&n1) < 1e-6, "{case}: the plane turned");
            let along =
                (found.t_scene_model.translation.vector - start.translation.vector).dot(&n0);
            assert!(along.abs() < 1e-6, "{case}: the plane moved {along} m");
        }
    }

    /// A block held above the plate, seen at 29°, hides about a fifth of it: where the plate
    /// disappears behind the block, the pixel beside the plate's is the block's, in front of
    /// the face, and bounds no edge (an edge taken there would pull the pose millimetres off).
    /// The pose is still set within 0.15 mm and 0.05°.
    #[test]
    fn an_occluders_edges_are_not_the_plates() {
        let plate = synth::plate_with_holes();
        let outline = Outline::from_model(&model(&plate)).unwrap();
        let t_camera_table = synth::camera_oblique(0.65, 0.5, 0.4);
        let t_table_part = Isometry3::new(V::new(0.03, -0.02, 0.0), V::z() * 0.7);
        let t_camera_part = t_camera_table * t_table_part;
        let cover = synth::box_mesh([0.03, -0.04, 0.06], [0.11, 0.04, 0.14]);
        let scene = prepared(
            &[(&plate, t_camera_part), (&cover, t_camera_part)],
            &t_camera_table,
            0.0003,
        );
        let camera = scene.view.t_scene_camera.translation.vector;
        let found = outline
            .refine(
                scene.window.as_ref().unwrap(),
                &camera,
                &off_in_plane(&t_table_part),
            )
            .expect("edges in view");
        let (mm, deg) = error(&found.t_scene_model, &t_table_part);
        assert!(mm < 0.15 && deg < 0.05, "{mm:.3} mm {deg:.4}° off");
    }

    /// An unordered cloud has no image order, and a window holds the crop's pixels in place.
    #[test]
    fn a_window_keeps_the_image_order_of_the_crop() {
        let pts: Vec<[f32; 3]> = (0..12).map(|i| [i as f32, 0.0, 1.0]).collect();
        let all: Vec<usize> = (0..12).collect();
        assert!(OrderedWindow::new(&pts, 12, 1, &all).is_none());
        assert!(OrderedWindow::new(&pts, 5, 2, &all).is_none());
        // 4 × 3, keep pixels (1,1), (2,1) and (1,2).
        let w = OrderedWindow::new(&pts, 4, 3, &[5, 6, 9]).unwrap();
        assert_eq!((w.u0, w.v0, w.width, w.height), (1, 1, 2, 2));
        assert_eq!(w.points[0][0], 5.0);
        assert_eq!(w.points[1][0], 6.0);
        assert_eq!(w.points[2][0], 9.0);
        assert!(w.points[3][0].is_nan());
        assert!(OrderedWindow::new(&pts, 4, 3, &[]).is_none());
    }
}
