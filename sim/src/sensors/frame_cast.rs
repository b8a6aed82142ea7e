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

/// Rows of pixels in each band of the frame that [`cast_frame`] and [`occluded_frame`] hand
/// their results out by: band `k` holds pixels `k · BAND_ROWS · width ..` of the row-major
/// image.
pub(crate) const BAND_ROWS: usize = TILE;

/// What one pixel's loop gets: the pixel's projective coordinate and the candidates, all the
/// triangles whose boxes contain it (and more) in [`Grid::gather`]'s order; `None` for a pixel
/// without a coordinate (`q` NaN), which must be handled one at a time.
type OnGrid<'c> = Option<(&'c [Cand], [f32; 2])>;

/// Runs `f(band, j, i, on_grid)` for every pixel `i` of the `[width, height]` image, `j` being
/// its index within its band (`bands` yields one output per band of [`BAND_ROWS`] rows, in
/// order); `q_of(i)` is pixel `i`'s projective coordinate, if it has one.
///
/// The coordinates are computed band by band into a buffer each thread keeps, not for the whole
/// frame first: a frame's worth is 10 MB written, read and freed.
fn for_tiles<B: Send>(
    grid: &Grid,
    q_of: impl Fn(usize) -> Option<[f32; 2]> + Sync,
    [width, height]: [usize; 2],
    bands: impl IndexedParallelIterator<Item = B>,
    tris: &Tris,
    f: impl Fn(&mut B, usize, usize, OnGrid) + Sync,
) {
    if width == 0 {
        return;
    }
    let tiles_x = width.div_ceil(TILE);
    bands.enumerate().for_each_init(
        || {
            (
                vec![0u32; tris.tri.len()],
                Vec::new(),
                Vec::new(),
                Vec::new(),
            )
        },
        |(stamp, ids, cands, q), (ty, mut band)| {
            let y0 = ty * TILE;
            let nrows = TILE.min(height.saturating_sub(y0));
            q.clear();
            q.extend((y0 * width..(y0 + nrows) * width).map(|i| q_of(i).unwrap_or([f32::NAN; 2])));
            // `q`, like the band, is indexed from the band's first pixel.
            let first = y0 * width;
            for tx in 0..tiles_x {
                let xs = tx * TILE..((tx + 1) * TILE).min(width);
                let mut tb = EMPTY;
                for y in 0..nrows {
                    for x in xs.clone() {
                        let qi = q[y * width + x];
                        if !qi[0].is_nan() {
                            grow(&mut tb, qi);
                        }
                    }
                }
                cands.clear();
                if tb[0] <= tb[2] {
                    let tag = (ty * tiles_x + tx + 1) as u32;
                    grid.gather(&tb, stamp, tag, ids);
                    cands.extend(ids.iter().map(|&g| Cand {
                        b: grid.boxes[g as usize],
                        zlo: grid.zlo[g as usize],
                        g,
                        inst: tris.inst[g as usize],
                        cone: grid.cones[g as usize],
                    }));
                }
                for y in 0..nrows {
                    for x in xs.clone() {
                        let j = y * width + x;
                        let qi = q[j];
                        let on_grid = (!qi[0].is_nan()).then_some((&cands[..], qi));
                        f(&mut band, j, first + j, on_grid);
                    }
                }
            }
        },
    );
}

/// The box of the projective coordinates `q_of(i)` of pixels `0..n` that have one, and the
/// largest of the `z` that comes with each.
fn range_of(n: usize, q_of: impl Fn(usize) -> Option<([f32; 2], f32)> + Sync) -> (QBox, f32) {
    (0..n)
        .into_par_iter()
        .filter_map(&q_of)
        .fold(
            || (EMPTY, 0f32),
            |(mut b, z), (q, zq)| {
                grow(&mut b, q);
                (b, z.max(zq))
            },
        )
        .reduce(
            || (EMPTY, 0f32),
            |(mut a, za), (b, zb)| {
                grow(&mut a, [b[0], b[1]]);
                grow(&mut a, [b[2], b[3]]);
                (a, za.max(zb))
            },
        )
}

/// [`Scene::cast`] of the ray from the camera centre along every pixel's ray `i` (`rays`:
/// unit, camera frame, row-major with `width` per row), handed to `put(band, j, i, hit)` with
/// `bands` as in [`for_tiles`].
///
/// The hits go straight to the caller instead of into a frame of [`SceneHit`]s: at 48 bytes a
/// pixel that buffer's writing, reading and freeing cost more than a tenth of a frame.
pub(crate) fn cast_frame<B: Send>(
    scene: &Scene,
    t_scene_camera: &Isometry3<f32>,
    rays: &[V3],
    width: usize,
    tmax: f32,
    bands: impl IndexedParallelIterator<Item = B>,
    put: impl Fn(&mut B, usize, usize, Option<SceneHit>) + Sync,
) {
    let (origin, rot_sc) = (&t_scene_camera.translation.vector, &t_scene_camera.rotation);
    let q_of = |i: usize| project_ray(&rays[i]);
    let tris = Tris::new(scene);
    let (range, _) = range_of(rays.len(), |i| q_of(i).map(|q| (q, 0.0)));
    // Every point at distance t < tmax has z < tmax.
    let grid = Grid::build(
        scene,
        &tris,
        origin,
        &rot_sc.inverse(),
        &range,
        tmax as f64 * 1.01,
    );
    let lo: Vec<V3> = (0..scene.instances.len())
        .map(|i| (scene.to_local(i) * Point3::from(*origin)).coords)
        .collect();
    let size = [width, rays.len() / width.max(1)];
    for_tiles(&grid, q_of, size, bands, &tris, |band, j, i, on_grid| {
        let d = rot_sc * rays[i];
        let Some((cands, qi)) = on_grid else {
            // Too far off the view axis for the grid.
            return put(band, j, i, scene.cast(origin, &d, tmax));
        };
        let mut best: Option<(u32, f32, V3)> = None;
        let mut tbest = tmax;
        let mut cur = u32::MAX;
        let mut ld = V3::zeros();
        for c in cands {
            if c.zlo > tbest {
                // This and every later candidate lie beyond the nearest hit.
                break;
            }
            if !contains(&c.b, qi) || !c.cone.admits(&rays[i]) {
                continue;
            }
            let (g, inst) = (c.g, c.inst);
            if inst != cur {
                cur = inst;
                ld = scene.to_local(inst as usize).rotation * d;
            }
            if let Some(t) = intersect(tris.tri[g as usize], &lo[inst as usize], &ld) {
                // The nearest hit below tmax; an equal t goes to the lower number, so to
                // the lower instance (as `Scene::cast`) and within it the lower slot.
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
        let hit = best.map(|(g, t, ld)| {
            let inst = tris.inst[g as usize] as usize;
            // As `MeshBvh::cast` and `Scene::cast` build it.
            let n = facing_normal(tris.tri[g as usize], &ld);
            SceneHit {
                t,
                instance: inst,
                normal: scene.to_scene(inst).rotation * n,
                local: Point3::from(lo[inst] + ld * t),
            }
        });
        put(band, j, i, hit)
    });
}

/// [`Scene::occluded`]`(from[i], emitter, eps)` for every pixel `i` with a point (`None`:
/// false). `rot_sc` orients the emitter's view frame (its z axis should point at the points);
/// `width` is the image row length the pixels are tiled by.
pub(crate) fn occluded_frame(
    scene: &Scene,
    emitter: &V3,
    rot_sc: &UnitQuaternion<f32>,
    from: &[Option<V3>],
    width: usize,
    eps: f32,
) -> Vec<bool> {
    let rot_cs = rot_sc.inverse();
    // Every point of the segment from a point to the emitter has the point's q.
    let view = |i: usize| {
        let e = rot_cs * (from[i]? - emitter);
        Some((project_ray(&e)?, e.z))
    };
    let tris = Tris::new(scene);
    // Only the points that take the grid need their segments' triangles binned.
    let (range, zmax) = range_of(from.len(), view);
    let grid = Grid::build(
        scene,
        &tris,
        emitter,
        &rot_cs,
        &range,
        zmax as f64 * 1.01 + 1e-3,
    );
    let mut occ = vec![false; from.len()];
    let bands = occ.par_chunks_mut((BAND_ROWS * width).max(1));
    let size = [width, from.len() / width.max(1)];
    let q_of = |i: usize| view(i).map(|v| v.0);
    for_tiles(&grid, q_of, size, bands, &tris, |band, j, i, on_grid| {
        let Some(a) = from[i] else { return };
        let Some((cands, qi)) = on_grid else {
            // Too far off the emitter's view axis for the grid.
            band[j] = scene.occluded(&a, emitter, eps);
            return;
        };
        // As `Scene::occluded` sets the segment up.
        let Some((o, d, tmax)) = shadow_segment(&a, emitter, eps) else {
            return;
        };
        // The segment's points lie no farther (in the emitter's z) than `a`.
        let ae = rot_cs * (a - emitter);
        let za = ae.z;
        let ue = ae.normalize();
        let mut cur = u32::MAX;
        let (mut lo, mut ld) = (V3::zeros(), V3::zeros());
        for c in cands {
            if c.zlo > za {
                break;
            }
            if !contains(&c.b, qi) || !c.cone.admits(&ue) {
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
                band[j] = true;
                return;
            }
        }
    });
    occ
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensors::bvh::{Instance, Material, MeshBvh};
    use crate::sensors::pixel_rays;
    use cell_types::Intrinsics;
    use programs::mesh::TriMesh;
    use std::sync::Arc;

    /// [`cast_frame`]'s hits, gathered into one frame.
    fn cast_frame_vec(
        scene: &Scene,
        origin: &V3,
        rot_sc: &UnitQuaternion<f32>,
        rays: &[V3],
        width: usize,
        tmax: f32,
    ) -> Vec<Option<SceneHit>> {
        let mut hits = vec![None; rays.len()];
        let bands = hits.par_chunks_mut(BAND_ROWS * width);
        let t_sc = Isometry3::from_parts((*origin).into(), *rot_sc);
        cast_frame(scene, &t_sc, rays, width, tmax, bands, |band, j, _, hit| {
            band[j] = hit
        });
        hits
    }

    /// Per pixel, [`cast_frame`] against [`Scene::cast`] and [`occluded_frame`] against
    /// [`Scene::occluded`] (from every hit point, to an emitter at camera-frame
    /// `(baseline, 0, 0)`): `(pixels, hits, hits that differ, shadow rays, occluded, shadow
    /// results that differ)`. A hit differs when its instance or `t` does (bit for bit); an equal
    /// `t` on another triangle (a ray through a shared edge) is allowed to carry that
    /// triangle's normal.
    fn compare(
        scene: &Scene,
        t_sc: &Isometry3<f32>,
        rays: &[V3],
        width: usize,
        tmax: f32,
        baseline: f32,
    ) -> [usize; 6] {
        let origin = t_sc.translation.vector;
        let rot = t_sc.rotation;
        let got = cast_frame_vec(scene, &origin, &rot, rays, width, tmax);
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
        let emitter = (t_sc * Point3::new(baseline, 0.0, 0.0)).coords;
        let from: Vec<Option<V3>> = want
            .iter()
            .zip(rays)
            .map(|(h, dc)| h.map(|h| origin + (rot * dc) * h.t))
            .collect();
        let got = occluded_frame(scene, &emitter, &rot, &from, width, 1e-4);
        let want: Vec<bool> = from
            .par_iter()
            .map(|p| p.is_some_and(|p| scene.occluded(&p, &emitter, 1e-4)))
            .collect();
        let shadow_diff = got.iter().zip(&want).filter(|(g, w)| g != w).count();
        let occluded = want.iter().filter(|&&o| o).count();
        [rays.len(), hits, hit_diff, hits, occluded, shadow_diff]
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
            let c = compare(&scene, &t.cast(), &rays, w as usize, 3.0, 0.12);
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
        let [pixels, hits, hit_diff, _, occluded, shadow_diff] =
            compare(&scene, &t_sc.cast(), &rays, w, 10.0, 0.12);
        // Every ray is inside the room: all hit.
        assert_eq!(hits, pixels);
        assert!(occluded > 50, "{occluded}");
        assert_eq!((hit_diff, shadow_diff), (0, 0));
        // Both sides of the quad near the camera and the cube are seen.
        let got = cast_frame_vec(
            &scene,
            &t_sc.cast::<f32>().translation.vector,
            &t_sc.cast::<f32>().rotation,
            &rays,
            w,
            10.0,
        );
        for i in 0..3 {
            let n = got.iter().flatten().filter(|h| h.instance == i).count();
            assert!(n > 20, "instance {i}: {n} pixels");
        }
    }
}
