//! Casting every ray of a frame that shares one origin (a camera centre, or a projector that
//! every shadow ray ends at) at once, with a projective grid instead of one hierarchy traversal
//! per ray.
//!
//! From a viewpoint, a ray with view-frame direction `d` (d.z > 0) has the projective
//! coordinate `q = (d.x / d.z, d.y / d.z)`, and so has every point on it. A triangle can only
//! be hit by rays whose `q` lies in the projection of the triangle (clipped to the half-space in
//! front of the viewpoint), so each triangle is binned, by the box of that projection grown by
//! a margin larger than any rounding, on a uniform grid over the frame's `q` range. The image is
//! cut into tiles; a tile gathers the triangles whose boxes overlap its pixels' `q` box, and
//! each pixel tests those whose box contains its `q`.
//!
//! The tests are exactly [`Scene::cast`]'s and [`Scene::occluded`]'s: the same ray in each
//! instance's frame, the same [`intersect`] on the same triangles, the same `t` limits, the
//! nearest hit with ties to the lowest instance index. The grid only decides which triangles
//! are tested, so a result can differ from the hierarchy's only where its box tests and the
//! triangle test disagree by a rounding (a ray through a shared edge or a box face).

use super::bvh::{facing_normal, intersect, shadow_segment, Scene, SceneHit};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rayon::prelude::*;

type V3 = Vector3<f32>;
type D3 = Vector3<f64>;

/// Tile edge (pixels).
const TILE: usize = 16;
/// Grid cells per axis over the frame's `q` range.
const GRID: usize = 128;
/// Cells per axis of the blocks a large triangle's cone is tested against first.
const BLOCK: usize = 8;
/// Triangles are clipped to `z ≥ Z_NEAR` (view frame). Rays that take the grid have
/// `d.z ≥ MIN_DZ` and hits have `t > 1e-6`, so every hit lies at `z > 1e-7`.
const Z_NEAR: f64 = 1e-8;
/// Rays closer than this (cosine) to the viewpoint's image plane are cast one at a time: their
/// `q` would stretch the grid over a huge range.
const MIN_DZ: f32 = 0.1;

/// `[x0, y0, x1, y1]` in projective coordinates.
type QBox = [f32; 4];

const EMPTY: QBox = [
    f32::INFINITY,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::NEG_INFINITY,
];

fn grow(b: &mut QBox, q: [f32; 2]) {
    b[0] = b[0].min(q[0]);
    b[1] = b[1].min(q[1]);
    b[2] = b[2].max(q[0]);
    b[3] = b[3].max(q[1]);
}

fn overlaps(a: &QBox, b: &QBox) -> bool {
    a[0] <= b[2] && b[0] <= a[2] && a[1] <= b[3] && b[1] <= a[3]
}

#[inline]
fn contains(b: &QBox, q: [f32; 2]) -> bool {
    q[0] >= b[0] && q[0] <= b[2] && q[1] >= b[1] && q[1] <= b[3]
}

/// The projective coordinate of view-frame direction `d`, if it takes the grid.
#[inline]
fn project_ray(d: &V3) -> Option<[f32; 2]> {
    let n = d.norm();
    (d.z >= MIN_DZ * n).then(|| [d.x / d.z, d.y / d.z])
}

/// The scene's triangles, numbered instance-major and BVH-slot-minor: ascending number is the
/// order ties are broken in.
struct Tris<'a> {
    tri: Vec<&'a [V3; 3]>,
    inst: Vec<u32>,
}

impl<'a> Tris<'a> {
    fn new(scene: &'a Scene) -> Self {
        let mut tri = Vec::new();
        let mut inst = Vec::new();
        for (i, instance) in scene.instances.iter().enumerate() {
            for t in instance.mesh.slot_triangles() {
                tri.push(t);
                inst.push(i as u32);
            }
        }
        Tris { tri, inst }
    }
}

/// The scene's triangles binned by their projection from one viewpoint.
struct Grid {
    lo: [f64; 2],
    scale: [f64; 2],
    /// Per triangle, its grown projection box (only meaningful for binned triangles).
    boxes: Vec<QBox>,
    /// Per triangle, a lower bound of its points' view-frame z (so of a ray's `t` to it, and
    /// below any rounding of that `t`): candidates are tested nearest first and a pixel stops
    /// at the first one beyond its nearest hit (or its shadow ray's end).
    zlo: Vec<f32>,
    /// Per triangle, its cone from the viewpoint (see [`Cone`]).
    cones: Vec<Cone>,
    /// CSR: cell `c` holds `items[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    /// Bins every triangle whose projection from `origin` (scene frame; `rot` turns scene
    /// directions into the view frame) overlaps `range` and that has a point with
    /// `z ≤ zmax` in front of the viewpoint.
    fn build(
        scene: &Scene,
        tris: &Tris,
        origin: &V3,
        rot: &UnitQuaternion<f32>,
        range: &QBox,
        zmax: f64,
    ) -> Grid {
        let origin: D3 = origin.cast();
        let rot: UnitQuaternion<f64> = rot.cast();
        let poses: Vec<_> = (0..scene.instances.len())
            .map(|i| {
                let to_scene = scene.to_scene(i).cast::<f64>();
                // Rotation and translation straight into the view frame.
                let r = rot * to_scene.rotation;
                let t = rot * (to_scene.translation.vector - origin);
                let scale = 1.0 + origin.norm() + to_scene.translation.vector.norm();
                (r, t, scale)
            })
            .collect();
        let projected: Vec<Option<(QBox, f32, Cone)>> = (0..tris.tri.len())
            .into_par_iter()
            .map(|g| {
                let (r, t, scale) = &poses[tris.inst[g] as usize];
                let (b, z, c) = project_triangle(tris.tri[g], r, t, *scale, zmax)?;
                overlaps(&b, range).then_some((b, z, c))
            })
            .collect();
        let zlo = projected
            .iter()
            .map(|p| p.map_or(f32::INFINITY, |p| p.1))
            .collect();
        let cones: Vec<Cone> = projected
            .iter()
            .map(|p| p.map_or(Cone::NONE, |p| p.2))
            .collect();
        let boxes: Vec<Option<QBox>> = projected.into_iter().map(|p| p.map(|p| p.0)).collect();
        let span = |k: usize| (range[k + 2] as f64 - range[k] as f64).max(1e-9);
        let lo = [range[0] as f64, range[1] as f64];
        let scale = [GRID as f64 / span(0), GRID as f64 / span(1)];
        let cells = |b: &QBox| {
            let c = |v: f32, k: usize| {
                ((v as f64 - lo[k]) * scale[k])
                    .floor()
                    .clamp(0.0, (GRID - 1) as f64) as usize
            };
            (c(b[0], 0), c(b[1], 1), c(b[2], 0), c(b[3], 1))
        };
        // The cells each triangle goes into: those its box overlaps, less those its cone
        // misses (a long thin or a clipped triangle has a box over far more cells than it
        // covers). A cell's box is grown by 1 % of a cell, more than the rounding of the cell
        // index, so a cell holds every triangle that may hit a q it takes.
        let cell_box = |x: usize, y: usize| -> QBox {
            [
                (lo[0] + (x as f64 - 0.01) / scale[0]) as f32,
                (lo[1] + (y as f64 - 0.01) / scale[1]) as f32,
                (lo[0] + (x as f64 + 1.01) / scale[0]) as f32,
                (lo[1] + (y as f64 + 1.01) / scale[1]) as f32,
            ]
        };
        let lists: Vec<Vec<u32>> = boxes
            .par_iter()
            .zip(&cones)
            .map(|(b, cone)| {
                let Some(b) = b else { return Vec::new() };
                let (x0, y0, x1, y1) = cells(b);
                let few = (x1 - x0 + 1) * (y1 - y0 + 1) <= 4;
                let mut v = Vec::new();
                // Blocks of BLOCK × BLOCK cells first: a triangle over the whole frame would
                // otherwise test every cell.
                for by in (y0..=y1).step_by(BLOCK) {
                    for bx in (x0..=x1).step_by(BLOCK) {
                        let (bx1, by1) = ((bx + BLOCK - 1).min(x1), (by + BLOCK - 1).min(y1));
                        let (c0, c1) = (cell_box(bx, by), cell_box(bx1, by1));
                        if !few && !cone.admits_box(&[c0[0], c0[1], c1[2], c1[3]]) {
                            continue;
                        }
                        for y in by..=by1 {
                            for x in bx..=bx1 {
                                if few || cone.admits_box(&cell_box(x, y)) {
                                    v.push((y * GRID + x) as u32);
                                }
                            }
                        }
                    }
                }
                v
            })
            .collect();
        let mut start = vec![0u32; GRID * GRID + 1];
        for &c in lists.iter().flatten() {
            start[c as usize + 1] += 1;
        }
        for c in 0..GRID * GRID {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; start[GRID * GRID] as usize];
        for (g, list) in lists.iter().enumerate() {
            for &c in list {
                items[fill[c as usize] as usize] = g as u32;
                fill[c as usize] += 1;
            }
        }
        Grid {
            lo,
            scale,
            boxes: boxes.into_iter().map(|b| b.unwrap_or(EMPTY)).collect(),
            zlo,
            cones,
            start,
            items,
        }
    }

    /// The triangles whose boxes overlap `tb`, nearest (`zlo`) first, equal `zlo` by
    /// ascending number. `stamp` (one slot per triangle)
    /// dedupes triangles binned in several cells; `tag` must differ from every tag this `stamp`
    /// has seen.
    fn gather(&self, tb: &QBox, stamp: &mut [u32], tag: u32, out: &mut Vec<u32>) {
        out.clear();
        let c = |v: f32, k: usize| {
            ((v as f64 - self.lo[k]) * self.scale[k])
                .floor()
                .clamp(0.0, (GRID - 1) as f64) as usize
        };
        let (x0, y0, x1, y1) = (c(tb[0], 0), c(tb[1], 1), c(tb[2], 0), c(tb[3], 1));
        for y in y0..=y1 {
            let cells = y * GRID + x0..=y * GRID + x1;
            let items = &self.items
                [self.start[*cells.start()] as usize..self.start[cells.end() + 1] as usize];
            for &g in items {
                let s = &mut stamp[g as usize];
                if *s != tag {
                    *s = tag;
                    if overlaps(&self.boxes[g as usize], tb)
                        && self.cones[g as usize].admits_box(tb)
                    {
                        out.push(g);
                    }
                }
            }
        }
        out.sort_unstable_by(|&a, &b| {
            self.zlo[a as usize]
                .total_cmp(&self.zlo[b as usize])
                .then(a.cmp(&b))
        });
    }
}

/// The directions from the viewpoint that can hit a triangle: `d · n[k] ≥ −margin` for its
/// three side planes through the viewpoint (unit normals, inward), a test that, unlike the
/// box, is as tight for a long thin triangle or one crossing `z = 0` as for any other.
#[derive(Clone, Copy, Debug)]
struct Cone {
    n: [V3; 3],
    margin: f32,
}

impl Cone {
    /// Admits no direction (for triangles not binned).
    const NONE: Cone = Cone {
        n: [V3::new(0.0, 0.0, 0.0); 3],
        margin: -1.0,
    };

    /// Whether unit view-frame direction `d` may hit the triangle.
    #[inline]
    fn admits(&self, d: &V3) -> bool {
        self.n.iter().all(|n| n.dot(d) >= -self.margin)
    }

    /// Whether some direction through `tb` (projective box) may hit the triangle: false only
    /// when one side plane rejects the whole box. `n · (q, 1)` is linear and `|(q, 1)|` convex
    /// in `q`, so their maxima over the box lie at its corners.
    fn admits_box(&self, tb: &QBox) -> bool {
        let corners = [
            [tb[0], tb[1]],
            [tb[2], tb[1]],
            [tb[0], tb[3]],
            [tb[2], tb[3]],
        ];
        let len = corners
            .iter()
            .map(|q| (q[0] * q[0] + q[1] * q[1] + 1.0).sqrt())
            .fold(0.0, f32::max);
        self.n.iter().all(|n| {
            let most = corners
                .iter()
                .map(|q| n.x * q[0] + n.y * q[1] + n.z)
                .fold(f32::NEG_INFINITY, f32::max);
            // A small relative slack for the f32 evaluation itself.
            most + self.margin * len * 1.001 + 1e-6 * len >= 0.0
        })
    }

    /// The cone of view-frame triangle `p`; `err` bounds the rounding of positions.
    fn new(p: &[D3; 3], err: f64) -> Cone {
        let det = p[0].dot(&p[1].cross(&p[2]));
        let sign = if det < 0.0 { -1.0 } else { 1.0 };
        let n = [0, 1, 2].map(|k| {
            let c = p[(k + 1) % 3].cross(&p[(k + 2) % 3]) * sign;
            let l = c.norm();
            // Viewpoint and edge collinear: the side plane is undefined; admit all.
            if l > 1e-300 {
                (c / l).cast::<f32>()
            } else {
                V3::zeros()
            }
        });
        // The plane's distance from the viewpoint bounds every point's: a hit's direction is
        // off by at most err/dist plus the ray's own turn; the margin is ten times that.
        let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
        let dist = det.abs() / normal.norm().max(1e-300);
        let margin = (1e-5 + 10.0 * err / dist.max(1e-300)).min(1e30);
        Cone {
            n,
            margin: margin as f32,
        }
    }
}

/// The box of the projection of triangle `[v0, e1, e2]` (instance frame; `r`, `t` take
/// instance points to the view frame), clipped to `z ≥ Z_NEAR`, grown by more than any rounding
/// in the ray casts, and a lower bound of its z; `None` if no part of it lies at
/// `Z_NEAR ≤ z ≤ zmax`.
fn project_triangle(
    tri: &[V3; 3],
    r: &UnitQuaternion<f64>,
    t: &D3,
    scale: f64,
    zmax: f64,
) -> Option<(QBox, f32, Cone)> {
    let v0: D3 = tri[0].cast();
    let local = [v0, v0 + tri[1].cast::<f64>(), v0 + tri[2].cast::<f64>()];
    let p = local.map(|v| r * v + t);
    if p.iter().all(|p| p.z < Z_NEAR) || p.iter().all(|p| p.z > zmax) {
        return None;
    }
    // Sutherland–Hodgman against the one plane z = Z_NEAR.
    let mut poly = [D3::zeros(); 4];
    let mut m = 0;
    for k in 0..3 {
        let (a, b) = (p[k], p[(k + 1) % 3]);
        if a.z >= Z_NEAR {
            poly[m] = a;
            m += 1;
        }
        if (a.z >= Z_NEAR) != (b.z >= Z_NEAR) {
            let s = (Z_NEAR - a.z) / (b.z - a.z);
            let mut c = a + (b - a) * s;
            c.z = Z_NEAR;
            poly[m] = c;
            m += 1;
        }
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    let mut zmin = f64::MAX;
    for c in &poly[..m] {
        let z = c.z.max(Z_NEAR);
        let (qx, qy) = (c.x / z, c.y / z);
        x0 = x0.min(qx);
        y0 = y0.min(qy);
        x1 = x1.max(qx);
        y1 = y1.max(qy);
        zmin = zmin.min(z);
    }
    // Rounding in the f32 casts moves a hit by a few ulps of the coordinates' magnitude
    // (`scale` bounds them, with the mesh's extent) and turns the ray by a few ulps: in q that
    // is at most ~1e-6·scale/z + 1e-6·(1 + |q|). The margin is ten times that.
    let extent = local.iter().map(|v| v.norm()).fold(0.0, f64::max);
    let qa = 1.0 + x0.abs().max(x1.abs()).max(y0.abs()).max(y1.abs());
    let margin = 1e-5 * qa + 1e-5 * (scale + extent) * qa / zmin;
    // Distances: a hit's t ≥ its z, less the same rounding.
    let zlo = zmin * (1.0 - 1e-5) - 1e-5 * (scale + extent);
    Some((
        [
            (x0 - margin) as f32,
            (y0 - margin) as f32,
            (x1 + margin) as f32,
            (y1 + margin) as f32,
        ],
        zlo as f32,
        Cone::new(&p, 1e-6 * (scale + extent)),
    ))
}

/// What a pixel's loop reads of a candidate triangle, copied per tile so that the loop streams
/// through one array.
#[derive(Clone, Copy)]
struct Cand {
    b: QBox,
    zlo: f32,
    /// Triangle number and its instance.
    g: u32,
    inst: u32,
    cone: Cone,
}

/// One thread's scratch for gathering tiles' candidates from one grid.
struct Gather {
    stamp: Vec<u32>,
    ids: Vec<u32>,
    cands: Vec<Cand>,
}

impl Gather {
    fn new(tris: &Tris) -> Self {
        Gather {
            stamp: vec![0; tris.tri.len()],
            ids: Vec::new(),
            cands: Vec::new(),
        }
    }

    /// The candidates of a tile whose pixels' projective coordinates have the box `tb`: every
    /// triangle whose box contains one of them (and more), in [`Grid::gather`]'s order; none for
    /// an empty box. `tag` must differ from every earlier tile's.
    fn gather(&mut self, grid: &Grid, tris: &Tris, tb: &QBox, tag: u32) -> &[Cand] {
        self.cands.clear();
        if tb[0] <= tb[2] {
            grid.gather(tb, &mut self.stamp, tag, &mut self.ids);
            self.cands.extend(self.ids.iter().map(|&g| Cand {
                b: grid.boxes[g as usize],
                zlo: grid.zlo[g as usize],
                g,
                inst: tris.inst[g as usize],
                cone: grid.cones[g as usize],
            }));
        }
        &self.cands
    }
}

/// Rows of pixels in each band of the frame that [`cast_frame`] hands its results out by: band
/// `k` holds pixels `k · BAND_ROWS · width ..` of the row-major image.
pub(crate) const BAND_ROWS: usize = TILE;

/// The box of the projective coordinates `q_of(i)` of pixels `0..n` that have one.
fn range_of(n: usize, q_of: impl Fn(usize) -> Option<[f32; 2]> + Sync) -> QBox {
    (0..n)
        .into_par_iter()
        .filter_map(&q_of)
        .fold(
            || EMPTY,
            |mut b, q| {
                grow(&mut b, q);
                b
            },
        )
        .reduce(
            || EMPTY,
            |mut a, b| {
                grow(&mut a, [b[0], b[1]]);
                grow(&mut a, [b[2], b[3]]);
                a
            },
        )
}

/// Shadow rays that [`cast_frame`] casts along with the primary rays: [`Scene::occluded`]`(a,
/// emitter, eps)` from every scene point `a` that `put` hands back.
pub(crate) struct ShadowRays {
    /// Scene frame; its view frame has the camera's orientation (its z axis should point at the
    /// points).
    pub emitter: V3,
    pub eps: f32,
    /// Camera-frame z range of the points: the emitter's grid covers the camera's view at these
    /// depths (a point outside it is tested on its own, as are points off the camera's grid).
    pub depths: [f32; 2],
}

/// The emitter's grid over the camera's view at depths `depths`: the q box of the frustum's
/// corners and their largest z (emitter view frame, `emitter_c` the emitter in the camera
/// frame), grown by more than a point's rounding so that the frustum's points are inside; `None`
/// if a corner cannot take the emitter's grid.
fn emitter_range(range: &QBox, depths: [f32; 2], emitter_c: &V3) -> Option<(QBox, f32)> {
    if range[0] > range[2] {
        return None;
    }
    // The frustum is convex and, when every corner is in front of the emitter, so is its
    // projection: the corners' box bounds every point's q.
    let mut b = EMPTY;
    let mut zmax = 0f64;
    for qx in [range[0], range[2]] {
        for qy in [range[1], range[3]] {
            for z in depths {
                let z = z as f64;
                let e = D3::new(qx as f64 * z, qy as f64 * z, z) - emitter_c.cast::<f64>();
                let n = e.norm();
                if e.z < MIN_DZ as f64 * n * 1.01 {
                    return None;
                }
                grow(&mut b, [(e.x / e.z) as f32, (e.y / e.z) as f32]);
                zmax = zmax.max(e.z);
            }
        }
    }
    let m = 1e-4 * (1.0 + b.iter().fold(0f32, |m, v| m.max(v.abs())));
    Some((
        [b[0] - m, b[1] - m, b[2] + m, b[3] + m],
        (zmax * (1.0 + 1e-4) + 1e-4) as f32,
    ))
}

/// [`Scene::cast`] of the ray from the camera centre along every pixel's ray `i` (`rays`:
/// unit, camera frame, row-major with `width` per row), handed to `put(band, j, i, hit)`, `j`
/// being the pixel's index within its band (`bands` yields one output per band of
/// [`BAND_ROWS`] rows, in order). With `shadows`, `put` may hand back a scene point, and
/// `shadowed(band, j)` runs for each such pixel whose shadow ray is blocked (without, what
/// `put` returns is ignored).
///
/// The hits go straight to the caller instead of into a frame of [`SceneHit`]s: at 48 bytes a
/// pixel that buffer's writing, reading and freeing cost more than a tenth of a frame. The
/// shadow rays of a tile are cast right after its primary rays, for the same reason: a frame of
/// shadow points is 21 MB.
#[allow(clippy::too_many_arguments)]
pub(crate) fn cast_frame<B: Send>(
    scene: &Scene,
    t_scene_camera: &Isometry3<f32>,
    rays: &[V3],
    width: usize,
    tmax: f32,
    shadows: Option<&ShadowRays>,
    bands: impl IndexedParallelIterator<Item = B>,
    put: impl Fn(&mut B, usize, usize, Option<SceneHit>) -> Option<V3> + Sync,
    shadowed: impl Fn(&mut B, usize) + Sync,
) {
    if width == 0 {
        return;
    }
    let (origin, rot_sc) = (&t_scene_camera.translation.vector, &t_scene_camera.rotation);
    let rot_cs = rot_sc.inverse();
    let q_of = |i: usize| project_ray(&rays[i]);
    let tris = Tris::new(scene);
    let range = range_of(rays.len(), q_of);
    // Every point at distance t < tmax has z < tmax.
    let grid = Grid::build(scene, &tris, origin, &rot_cs, &range, tmax as f64 * 1.01);
    let lo: Vec<V3> = (0..scene.instances.len())
        .map(|i| (scene.to_local(i) * Point3::from(*origin)).coords)
        .collect();
    // Every point of the segment from a point to the emitter has the point's q and no larger
    // z, so the emitter's grid needs the triangles at z ≤ the frustum's farthest.
    let shadow_grid = shadows.and_then(|s| {
        let (range_e, zmax_e) = emitter_range(&range, s.depths, &(rot_cs * (s.emitter - origin)))?;
        let grid_e = Grid::build(
            scene,
            &tris,
            &s.emitter,
            &rot_cs,
            &range_e,
            zmax_e as f64 * 1.01 + 1e-3,
        );
        Some((grid_e, range_e, zmax_e))
    });
    // A shadow point's coordinate from the emitter (NaN for one off its grid, or without a
    // grid) and the point in the emitter's view frame.
    let view_e = |a: &V3| {
        let e = shadows.map_or(V3::zeros(), |s| rot_cs * (a - s.emitter));
        let on_grid = shadow_grid.as_ref().and_then(|(_, range_e, zmax_e)| {
            project_ray(&e).filter(|qe| contains(range_e, *qe) && e.z <= *zmax_e)
        });
        (on_grid.unwrap_or([f32::NAN; 2]), e)
    };
    let height = rays.len() / width;
    let tiles_x = width.div_ceil(TILE);
    bands.enumerate().for_each_init(
        || {
            let scratch = (Gather::new(&tris), Vec::new(), Vec::new());
            let shadow_scratch = shadow_grid.as_ref().map(|_| Gather::new(&tris));
            (scratch, shadow_scratch)
        },
        |((prim, q, pts), shad), (ty, mut band)| {
            let y0 = ty * TILE;
            let nrows = TILE.min(height.saturating_sub(y0));
            // The band's projective coordinates, computed band by band into a buffer each
            // thread keeps (a frame's worth is 10 MB) and, like the band, indexed from the
            // band's first pixel.
            let first = y0 * width;
            q.clear();
            q.extend((first..first + nrows * width).map(|i| q_of(i).unwrap_or([f32::NAN; 2])));
            for tx in 0..tiles_x {
                let xs = tx * TILE..((tx + 1) * TILE).min(width);
                let tag = (ty * tiles_x + tx + 1) as u32;
                let mut tb = EMPTY;
                for y in 0..nrows {
                    for qi in &q[y * width + xs.start..y * width + xs.end] {
                        if !qi[0].is_nan() {
                            grow(&mut tb, *qi);
                        }
                    }
                }
                let cands = prim.gather(&grid, &tris, &tb, tag);
                pts.clear();
                for y in 0..nrows {
                    for x in xs.clone() {
                        let j = y * width + x;
                        let i = first + j;
                        let d = rot_sc * rays[i];
                        let hit = if q[j][0].is_nan() {
                            // Too far off the view axis for the grid.
                            scene.cast(origin, &d, tmax)
                        } else {
                            nearest_hit(scene, &tris, &lo, cands, q[j], &rays[i], &d, tmax)
                        };
                        if let Some(a) = put(&mut band, j, i, hit) {
                            let (qe, ae) = view_e(&a);
                            pts.push((j, a, qe, ae));
                        }
                    }
                }
                let Some(s) = shadows else { continue };
                let blocked = |a: &V3| scene.occluded(a, &s.emitter, s.eps);
                let (Some((grid_e, ..)), Some(shad)) = (&shadow_grid, shad.as_mut()) else {
                    // No grid from the emitter: every shadow ray on its own.
                    for (j, a, ..) in pts.iter() {
                        if blocked(a) {
                            shadowed(&mut band, *j);
                        }
                    }
                    continue;
                };
                let mut tb = EMPTY;
                for (_, _, qe, _) in pts.iter() {
                    if !qe[0].is_nan() {
                        grow(&mut tb, *qe);
                    }
                }
                let cands = shad.gather(grid_e, &tris, &tb, tag);
                for (j, a, qe, ae) in pts.iter() {
                    let b = if qe[0].is_nan() {
                        blocked(a)
                    } else {
                        segment_blocked(scene, &tris, cands, *qe, a, ae, s)
                    };
                    if b {
                        shadowed(&mut band, *j);
                    }
                }
            }
        },
    );
}

/// [`Scene::cast`] of ray `d` (scene frame; `dc` in the camera frame) from the camera centre
/// (`lo[k]`: in instance `k`'s frame), which has projective coordinate `qi`, against its tile's
/// candidates.
#[allow(clippy::too_many_arguments)]
#[inline]
fn nearest_hit(
    scene: &Scene,
    tris: &Tris,
    lo: &[V3],
    cands: &[Cand],
    qi: [f32; 2],
    dc: &V3,
    d: &V3,
    tmax: f32,
) -> Option<SceneHit> {
    let mut best: Option<(u32, f32, V3)> = None;
    let mut tbest = tmax;
    let mut cur = u32::MAX;
    let mut ld = V3::zeros();
    for c in cands {
        if c.zlo > tbest {
            // This and every later candidate lie beyond the nearest hit.
            break;
        }
        if !contains(&c.b, qi) || !c.cone.admits(dc) {
            continue;
        }
        let (g, inst) = (c.g, c.inst);
        if inst != cur {
            cur = inst;
            ld = scene.to_local(inst as usize).rotation * d;
        }
        if let Some(t) = intersect(tris.tri[g as usize], &lo[inst as usize], &ld) {
            // The nearest hit below tmax; an equal t goes to the lower number, so to the lower
            // instance (as `Scene::cast`) and within it the lower slot.
            let wins = match best {
                None => t < tmax,
                Some((gb, tb, _)) => t < tb || (t == tb && g < gb),
            };
            if wins {
                tbest = t;
                best = Some((g, t, ld));
            }
        }
    }
    best.map(|(g, t, ld)| {
        let inst = tris.inst[g as usize] as usize;
        // As `MeshBvh::cast` and `Scene::cast` build it.
        let n = facing_normal(tris.tri[g as usize], &ld);
        SceneHit {
            t,
            instance: inst,
            normal: scene.to_scene(inst).rotation * n,
            local: Point3::from(lo[inst] + ld * t),
        }
    })
}

/// [`Scene::occluded`]`(a, emitter, eps)` against its tile's candidates from the emitter's grid;
/// `ae` is `a` in the emitter's view frame and `qe` its projective coordinate.
#[inline]
fn segment_blocked(
    scene: &Scene,
    tris: &Tris,
    cands: &[Cand],
    qe: [f32; 2],
    a: &V3,
    ae: &V3,
    s: &ShadowRays,
) -> bool {
    // As `Scene::occluded` sets the segment up.
    let Some((o, d, tmax)) = shadow_segment(a, &s.emitter, s.eps) else {
        return false;
    };
    // The segment's points lie no farther (in the emitter's z) than `a`.
    let za = ae.z;
    let ue = ae.normalize();
    let mut cur = u32::MAX;
    let (mut lo, mut ld) = (V3::zeros(), V3::zeros());
    for c in cands {
        if c.zlo > za {
            break;
        }
        if !contains(&c.b, qe) || !c.cone.admits(&ue) {
            continue;
        }
        let (g, inst) = (c.g, c.inst);
        if inst != cur {
            cur = inst;
            let pl = scene.to_local(inst as usize);
            lo = (pl * Point3::from(o)).coords;
            ld = pl.rotation * d;
        }
        if intersect(tris.tri[g as usize], &lo, &ld).is_some_and(|t| t < tmax) {
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensors::bvh::{Instance, Material, MeshBvh};
    use crate::sensors::pixel_rays;
    use cell_types::Intrinsics;
    use programs::mesh::TriMesh;
    use std::sync::Arc;

    /// [`cast_frame`]'s hits, gathered into one frame, and with `shadows`, whether the shadow
    /// ray from each hit point is blocked.
    fn cast_frame_vec(
        scene: &Scene,
        t_sc: &Isometry3<f32>,
        rays: &[V3],
        width: usize,
        tmax: f32,
        shadows: Option<&ShadowRays>,
    ) -> (Vec<Option<SceneHit>>, Vec<bool>) {
        let mut hits = vec![None; rays.len()];
        let mut blocked = vec![false; rays.len()];
        let band = BAND_ROWS * width;
        let bands = (hits.par_chunks_mut(band), blocked.par_chunks_mut(band)).into_par_iter();
        let put =
            |(h, _): &mut (&mut [Option<SceneHit>], &mut [bool]), j, i, hit: Option<SceneHit>| {
                h[j] = hit;
                hit.map(|hit| t_sc.translation.vector + (t_sc.rotation * rays[i]) * hit.t)
            };
        let shadowed = |(_, b): &mut (&mut [Option<SceneHit>], &mut [bool]), j| b[j] = true;
        cast_frame(
            scene, t_sc, rays, width, tmax, shadows, bands, put, shadowed,
        );
        (hits, blocked)
    }

    /// Per pixel, [`cast_frame`]'s hits against [`Scene::cast`] and its shadow rays (from every
    /// hit point, to an emitter at camera-frame `(baseline, 0, 0)`, its grid over `depths`)
    /// against [`Scene::occluded`]: `(pixels, hits, hits that differ, shadow rays, occluded,
    /// shadow results that differ)`. A hit differs when its instance or `t` does (bit for bit); an equal
    /// `t` on another triangle (a ray through a shared edge) is allowed to carry that
    /// triangle's normal.
    fn compare(
        scene: &Scene,
        t_sc: &Isometry3<f32>,
        rays: &[V3],
        width: usize,
        tmax: f32,
        baseline: f32,
        depths: [f32; 2],
    ) -> [usize; 6] {
        let origin = t_sc.translation.vector;
        let rot = t_sc.rotation;
        let emitter = (t_sc * Point3::new(baseline, 0.0, 0.0)).coords;
        let shadows = ShadowRays {
            emitter,
            eps: 1e-4,
            depths,
        };
        let (got, blocked) = cast_frame_vec(scene, t_sc, rays, width, tmax, Some(&shadows));
        let want: Vec<_> = rays
            .par_iter()
            .map(|dc| scene.cast(&origin, &(rot * dc), tmax))
            .collect();
        let mut hit_diff = 0;
        let mut hits = 0;
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            match (g, w) {
                (Some(g), Some(w)) => {
                    hits += 1;
                    if g.instance != w.instance || g.t.to_bits() != w.t.to_bits() {
                        eprintln!("pixel {i}: {g:?} vs {w:?}");
                        hit_diff += 1;
                    } else if g.normal == w.normal {
                        // Same triangle (or an identical one): everything else is identical.
                        assert_eq!(
                            g.local.coords.map(f32::to_bits),
                            w.local.coords.map(f32::to_bits)
                        );
                    }
                }
                (None, None) => {}
                _ => {
                    eprintln!("pixel {i}: {g:?} vs {w:?}");
                    hit_diff += 1;
                }
            }
        }
        // The shadow rays start where `cast_frame_vec`'s `put` says: at the frame cast's hits.
        let want: Vec<bool> = got
            .par_iter()
            .zip(rays)
            .map(|(h, dc)| {
                h.is_some_and(|h| scene.occluded(&(origin + (rot * dc) * h.t), &emitter, 1e-4))
            })
            .collect();
        let shadow_diff = blocked.iter().zip(&want).filter(|(g, w)| g != w).count();
        let occluded = want.iter().filter(|&&o| o).count();
        let shadow_rays = got.iter().flatten().count();
        [
            rays.len(),
            hits,
            hit_diff,
            shadow_rays,
            occluded,
            shadow_diff,
        ]
    }

    #[test]
    fn frame_casts_match_per_ray_casts_on_demo_cell_views() {
        use cell_types::cell::CellDescription;
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
        let desc = CellDescription::load(&path).unwrap();
        let world = crate::world::World::new(&desc, Some(1)).unwrap();
        let scene = world.scene();
        // The zivid's intrinsics (with its lens distortion), full resolution; the render
        // benchmark's view and one from the side across the whole cell.
        let k = world.sensor("zivid").unwrap().intrinsics.clone();
        assert_ne!(k.distortion[0], 0.0);
        let (w, h) = (k.width.unwrap(), k.height.unwrap());
        let rays = pixel_rays(&k, w, h);
        let views = [
            (Point3::new(0.72, 0.0, 0.60), Point3::new(0.72, 0.0, -0.05)),
            (Point3::new(-0.6, -1.2, 0.9), Point3::new(0.6, 0.3, 0.0)),
        ];
        let mut total = [0usize; 6];
        for (eye, target) in views {
            let t = Isometry3::face_towards(&eye, &target, &Vector3::new(-1.0, 0.0, 0.0));
            let c = compare(&scene, &t.cast(), &rays, w as usize, 3.0, 0.12, [0.3, 2.0]);
            eprintln!("view {eye}: [pixels, hits, differ, shadow rays, occluded, differ] {c:?}");
            for (t, c) in total.iter_mut().zip(c) {
                *t += c;
            }
        }
        let [pixels, hits, hit_diff, shadows, occluded, shadow_diff] = total;
        // Mostly geometry in view, some of it in the projector's shadow.
        assert!(hits > pixels / 2, "{hits} of {pixels}");
        assert!(occluded > 10_000, "{occluded}");
        // Only rounding in the hierarchy's box tests could tell the two apart.
        assert!(
            hit_diff * 100_000 <= pixels,
            "{hit_diff} of {pixels} hits differ"
        );
        assert!(
            shadow_diff * 100_000 <= shadows,
            "{shadow_diff} of {shadows} differ"
        );
    }

    #[test]
    fn frame_casts_clip_geometry_around_the_camera_and_follow_lens_distortion() {
        // The camera sits inside a box, so most of the box's triangles cross its z = 0 plane;
        // a large quad, nearly along the view axis, passes 0.2 m beside the camera centre
        // (crossing z = 0 too) and a small cube stands in front, casting shadows from the
        // emitter.
        let room = Arc::new(MeshBvh::new(&TriMesh::cuboid(
            [-1.0, -0.8, -0.7],
            [1.2, 0.9, 1.5],
        )));
        let mut quad = TriMesh::cuboid([-2.0, -2.0, 0.0], [2.0, 2.0, 0.001]);
        quad.triangles.truncate(2);
        let quad = Arc::new(MeshBvh::new(&quad));
        let cube = Arc::new(MeshBvh::new(&TriMesh::cuboid([0.0; 3], [0.2; 3])));
        let inst = |mesh: &Arc<MeshBvh>, pose: Isometry3<f64>, label| Instance {
            mesh: mesh.clone(),
            pose,
            label,
            material: Material::default(),
            checker: None,
        };
        let scene = Scene::new(
            vec![
                inst(&room, Isometry3::identity(), 1),
                inst(
                    &quad,
                    Isometry3::new(Vector3::new(0.2, 0.0, 0.02), Vector3::new(0.1, 1.45, 0.1)),
                    2,
                ),
                inst(&cube, Isometry3::translation(-0.3, -0.1, 0.5), 3),
            ],
            vec!["none".into(), "room".into(), "quad".into(), "cube".into()],
        );
        // Strong barrel distortion and a wide field: the tiles' q boxes are far from the
        // pixel grid's rectangles.
        let k = Intrinsics {
            distortion: [-0.25, 0.05, 0.001, -0.002, 0.0],
            ..Intrinsics::pinhole(60.0, 62.0, 47.5, 35.5)
        };
        let (w, h) = (96usize, 72usize);
        let mut rays = pixel_rays(&k, w as u32, h as u32);
        // The last rows: directions all around, some behind the camera, which the grid cannot
        // take (they are cast one by one).
        let mut behind = 0;
        for (j, r) in rays[(h - 8) * w..].iter_mut().enumerate() {
            let (a, b) = (j as f32 * 0.37, j as f32 * 0.11);
            *r = V3::new(a.cos() * b.sin(), a.sin() * b.sin(), b.cos()).normalize();
            behind += (r.z < MIN_DZ) as usize;
        }
        assert!(behind > 100, "{behind}");
        let t_sc = Isometry3::new(
            Vector3::new(0.02, 0.01, -0.03),
            Vector3::new(0.1, -0.2, 0.05),
        );
        // The emitter's grid over depths that leave some points nearer and some farther (their
        // shadow rays are cast on their own), and none: at 1 cm the frustum's corners are too
        // far off the emitter's axis for its grid.
        let (field, emitter_c) = ([-0.9, -0.7, 0.9, 0.7], V3::new(0.12, 0.0, 0.0));
        assert!(emitter_range(&field, [0.4, 1.2], &emitter_c).is_some());
        assert!(emitter_range(&field, [0.01, 10.0], &emitter_c).is_none());
        for depths in [[0.4, 1.2], [0.01, 10.0]] {
            let [pixels, hits, hit_diff, _, occluded, shadow_diff] =
                compare(&scene, &t_sc.cast(), &rays, w, 10.0, 0.12, depths);
            // Every ray is inside the room: all hit.
            assert_eq!(hits, pixels);
            assert!(occluded > 50, "{occluded}");
            assert_eq!((hit_diff, shadow_diff), (0, 0), "depths {depths:?}");
        }
        // Both sides of the quad near the camera and the cube are seen.
        let (got, _) = cast_frame_vec(&scene, &t_sc.cast(), &rays, w, 10.0, None);
        for i in 0..3 {
            let n = got.iter().flatten().filter(|h| h.instance == i).count();
            assert!(n > 20, "instance {i}: {n} pixels");
        }
    }
}
