//! Ray casting against triangle meshes: a binned-SAH bounding volume hierarchy per mesh (built
//! once, in the mesh's own frame) and a scene of posed instances.

use nalgebra::{Isometry3, Point3, Vector3};
use programs::mesh::TriMesh;
use std::sync::Arc;

type V3 = Vector3<f32>;

#[derive(Clone, Copy, Debug)]
struct Aabb {
    lo: V3,
    hi: V3,
}

impl Aabb {
    fn empty() -> Self {
        Aabb {
            lo: V3::repeat(f32::INFINITY),
            hi: V3::repeat(f32::NEG_INFINITY),
        }
    }
    fn grow(&mut self, p: &V3) {
        self.lo = self.lo.inf(p);
        self.hi = self.hi.sup(p);
    }
    fn merge(&mut self, o: &Aabb) {
        self.lo = self.lo.inf(&o.lo);
        self.hi = self.hi.sup(&o.hi);
    }
    fn area(&self) -> f32 {
        let d = self.hi - self.lo;
        if d.x < 0.0 {
            return 0.0;
        }
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    }
    /// Entry distance of the ray into the box, if it enters before `tmax`.
    #[inline]
    fn hit(&self, o: &V3, inv_d: &V3, tmax: f32) -> Option<f32> {
        let t1 = (self.lo - o).component_mul(inv_d);
        let t2 = (self.hi - o).component_mul(inv_d);
        let tn = t1.inf(&t2).max();
        let tf = t1.sup(&t2).min();
        if tn <= tf && tf >= 0.0 && tn < tmax {
            Some(tn.max(0.0))
        } else {
            None
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bb: Aabb,
    /// Leaf: first triangle; inner: index of the left child (right = left + 1).
    first: u32,
    /// Leaf: triangle count (> 0); inner: 0.
    count: u32,
}

/// A ray hit: distance along the (unit) ray and the triangle's index.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub triangle: u32,
    /// Unit geometric normal of the hit triangle, in the mesh frame, facing the ray origin.
    pub normal: [f32; 3],
}

/// A triangle mesh with its BVH.
pub struct MeshBvh {
    nodes: Vec<Node>,
    /// Per triangle (in BVH order): v0, e1 = v1 − v0, e2 = v2 − v0.
    tris: Vec<[V3; 3]>,
    /// Original triangle index per BVH slot.
    ids: Vec<u32>,
}

const BINS: usize = 12;
const LEAF: usize = 4;

impl MeshBvh {
    pub fn new(mesh: &TriMesh) -> MeshBvh {
        let v = |i: u32| {
            let p = mesh.vertices[i as usize];
            V3::new(p[0] as f32, p[1] as f32, p[2] as f32)
        };
        let mut tris: Vec<[V3; 3]> = Vec::with_capacity(mesh.triangles.len());
        let mut ids = Vec::with_capacity(mesh.triangles.len());
        for (k, t) in mesh.triangles.iter().enumerate() {
            if t.iter().any(|&i| i as usize >= mesh.vertices.len()) {
                continue;
            }
            tris.push([v(t[0]), v(t[1]), v(t[2])]);
            ids.push(k as u32);
        }
        let centroids: Vec<V3> = tris.iter().map(|t| (t[0] + t[1] + t[2]) / 3.0).collect();
        let mut order: Vec<u32> = (0..tris.len() as u32).collect();
        let mut nodes = vec![Node {
            bb: Aabb::empty(),
            first: 0,
            count: tris.len() as u32,
        }];
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let (first, count) = (nodes[ni].first as usize, nodes[ni].count as usize);
            let mut bb = Aabb::empty();
            let mut cb = Aabb::empty();
            for &k in &order[first..first + count] {
                for p in &tris[k as usize] {
                    bb.grow(p);
                }
                cb.grow(&centroids[k as usize]);
            }
            nodes[ni].bb = bb;
            if count <= LEAF {
                continue;
            }
            // Binned SAH over the longest centroid axis.
            let ext = cb.hi - cb.lo;
            let axis = if ext.x >= ext.y && ext.x >= ext.z {
                0
            } else if ext.y >= ext.z {
                1
            } else {
                2
            };
            if ext[axis] <= 0.0 {
                continue;
            }
            let scale = BINS as f32 / ext[axis];
            let bin_of = |k: u32| {
                (((centroids[k as usize][axis] - cb.lo[axis]) * scale) as usize).min(BINS - 1)
            };
            let mut bins = [(Aabb::empty(), 0usize); BINS];
            for &k in &order[first..first + count] {
                let b = &mut bins[bin_of(k)];
                b.1 += 1;
                for p in &tris[k as usize] {
                    b.0.grow(p);
                }
            }
            let mut best = (f32::INFINITY, 0);
            for split in 1..BINS {
                let (mut l, mut r) = (Aabb::empty(), Aabb::empty());
                let (mut nl, mut nr) = (0, 0);
                for b in &bins[..split] {
                    l.merge(&b.0);
                    nl += b.1;
                }
                for b in &bins[split..] {
                    r.merge(&b.0);
                    nr += b.1;
                }
                if nl == 0 || nr == 0 {
                    continue;
                }
                let cost = l.area() * nl as f32 + r.area() * nr as f32;
                if cost < best.0 {
                    best = (cost, split);
                }
            }
            if best.1 == 0 || best.0 >= bb.area() * count as f32 {
                continue;
            }
            let slice = &mut order[first..first + count];
            let mut i = 0;
            for j in 0..slice.len() {
                if bin_of(slice[j]) < best.1 {
                    slice.swap(i, j);
                    i += 1;
                }
            }
            let left = nodes.len();
            nodes.push(Node {
                bb: Aabb::empty(),
                first: first as u32,
                count: i as u32,
            });
            nodes.push(Node {
                bb: Aabb::empty(),
                first: (first + i) as u32,
                count: (count - i) as u32,
            });
            nodes[ni].first = left as u32;
            nodes[ni].count = 0;
            stack.push(left);
            stack.push(left + 1);
        }
        let tris_sorted = order.iter().map(|&k| {
            let t = tris[k as usize];
            [t[0], t[1] - t[0], t[2] - t[0]]
        });
        MeshBvh {
            tris: tris_sorted.collect(),
            ids: order.iter().map(|&k| ids[k as usize]).collect(),
            nodes,
        }
    }

    /// Node count, largest leaf and mean leaf size (triangles): for diagnosing slow casts.
    pub fn stats(&self) -> (usize, usize, f64) {
        let leaves: Vec<usize> = self
            .nodes
            .iter()
            .filter(|n| n.count > 0)
            .map(|n| n.count as usize)
            .collect();
        let max = leaves.iter().copied().max().unwrap_or(0);
        let mean = leaves.iter().sum::<usize>() as f64 / leaves.len().max(1) as f64;
        (self.nodes.len(), max, mean)
    }

    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    /// Triangles in BVH-slot order as `[v0, e1, e2]`, exactly what [`intersect`] tests: for
    /// casting that bypasses the hierarchy (`frame_cast`).
    pub(crate) fn slot_triangles(&self) -> &[[V3; 3]] {
        &self.tris
    }

    /// Bounding box `(lo, hi)` of the mesh, in its frame.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        let bb = self.nodes[0].bb;
        (bb.lo.into(), bb.hi.into())
    }

    /// Nearest hit of the ray `o + t·d` (d unit) with `t` in `(0, tmax)`.
    pub fn cast(&self, o: &V3, d: &V3, tmax: f32) -> Option<Hit> {
        let inv_d = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let (t, k) = self.traverse(o, d, &inv_d, tmax, false)?;
        Some(Hit {
            t,
            triangle: self.ids[k],
            normal: facing_normal(&self.tris[k], d).into(),
        })
    }

    /// Whether the ray `o + t·d` hits anything with `t` in `(0, tmax)`; stops at the first hit
    /// found (shadow rays need no nearest hit).
    pub fn any_hit(&self, o: &V3, d: &V3, tmax: f32) -> bool {
        let inv_d = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        self.traverse(o, d, &inv_d, tmax, true).is_some()
    }

    /// Front-to-back traversal. Children are box-tested once, when their parent is opened; the
    /// stack keeps their entry distance so that a node is skipped without a second box test
    /// once a nearer hit is known.
    #[inline]
    fn traverse(&self, o: &V3, d: &V3, inv_d: &V3, tmax: f32, any: bool) -> Option<(f32, usize)> {
        if self.tris.is_empty() {
            return None;
        }
        // A ray that misses the root box misses everything (most rays of a scene do).
        let root = self.nodes.first()?;
        let t_root = root.bb.hit(o, inv_d, tmax)?;
        let mut best: Option<(f32, usize)> = None;
        let mut tbest = tmax;
        let mut stack = [(0u32, 0f32); 64];
        stack[0] = (0, t_root);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, t_entry) = stack[sp];
            if t_entry >= tbest {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.count > 0 {
                for k in node.first as usize..(node.first + node.count) as usize {
                    if let Some(t) = intersect(&self.tris[k], o, d) {
                        if t < tbest {
                            tbest = t;
                            best = Some((t, k));
                            if any {
                                return best;
                            }
                        }
                    }
                }
            } else {
                let (l, r) = (node.first, node.first + 1);
                let tl = self.nodes[l as usize].bb.hit(o, inv_d, tbest);
                let tr = self.nodes[r as usize].bb.hit(o, inv_d, tbest);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b {
                            ((l, a), (r, b))
                        } else {
                            ((r, b), (l, a))
                        };
                        if sp + 2 <= stack.len() {
                            stack[sp] = far;
                            stack[sp + 1] = near;
                            sp += 2;
                        }
                    }
                    (Some(a), None) if sp < stack.len() => {
                        stack[sp] = (l, a);
                        sp += 1;
                    }
                    (None, Some(b)) if sp < stack.len() => {
                        stack[sp] = (r, b);
                        sp += 1;
                    }
                    _ => {}
                }
            }
        }
        best
    }
}

/// Unit geometric normal of a triangle (`[v0, e1, e2]`) facing the origin of a ray along `d`.
#[inline]
pub(crate) fn facing_normal(t: &[V3; 3], d: &V3) -> V3 {
    let [_, e1, e2] = t;
    let n = e1.cross(e2).normalize();
    if n.dot(d) > 0.0 {
        -n
    } else {
        n
    }
}

/// The ray a shadow test casts for the segment from `a` to `b` with both ends excluded by `eps`:
/// origin, unit direction and `tmax`; `None` when the segment is too short to hold anything.
#[inline]
pub(crate) fn shadow_segment(a: &V3, b: &V3, eps: f32) -> Option<(V3, V3, f32)> {
    let d = b - a;
    let len = d.norm();
    if len <= 2.0 * eps {
        return None;
    }
    let d = d / len;
    Some((a + d * eps, d, len - 2.0 * eps))
}

/// Möller–Trumbore; both faces.
#[inline]
pub(crate) fn intersect(t: &[V3; 3], o: &V3, d: &V3) -> Option<f32> {
    let [v0, e1, e2] = t;
    let p = d.cross(e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - v0;
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = d.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(&q) * inv;
    (t > 1e-6).then_some(t)
}

/// Surface appearance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Diffuse reflectance in [0, 1].
    pub albedo: f32,
    /// Shiny (metal) surfaces saturate the sensor near the mirror direction.
    pub specular: bool,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            albedo: 0.6,
            specular: false,
        }
    }
}

/// A checkerboard printed on the `z = 0` face of an instance: `cols × rows` inner corners,
/// `square` apart, corner 0 at the origin, with one white square of margin around the squares.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Checker {
    pub cols: u32,
    pub rows: u32,
    pub square: f64,
}

/// A mesh placed in the scene.
#[derive(Clone)]
pub struct Instance {
    pub mesh: Arc<MeshBvh>,
    /// `T_scene_object`.
    pub pose: Isometry3<f64>,
    /// Ground-truth label of every pixel that sees this object (index into [`Scene::labels`]).
    pub label: u16,
    pub material: Material,
    pub checker: Option<Checker>,
}

/// What a scene ray hit.
#[derive(Clone, Copy, Debug)]
pub struct SceneHit {
    pub t: f32,
    pub instance: usize,
    /// Unit normal in the scene frame, facing the ray origin.
    pub normal: V3,
    /// The hit point in the instance's frame.
    pub local: Point3<f32>,
}

struct Placed {
    to_local: Isometry3<f32>,
    to_scene: Isometry3<f32>,
    /// The mesh's box, posed: the instance's box in the scene frame.
    bb: Aabb,
}

/// A node of the top-level hierarchy over the instances' scene-frame boxes.
#[derive(Clone, Copy, Debug)]
struct TopNode {
    bb: Aabb,
    /// Leaf: the instance's index; inner: index of the left child (right = left + 1).
    index: u32,
    leaf: bool,
}

/// Posed instances, ready for ray casting (frame: `scene`, usually the robot base).
///
/// Rays first traverse a hierarchy over the instances' boxes, nearest box first, and enter an
/// instance's own mesh hierarchy only when its box lies in front of the nearest hit so far: a
/// ray over the cell visits a few of its instances, not all of them. The nearest hit is the one
/// testing every instance in order would find, ties going to the lowest instance index, so the
/// traversal order never changes a capture.
pub struct Scene {
    pub instances: Vec<Instance>,
    /// Label names; label 0 is `none` (no hit).
    pub labels: Vec<String>,
    placed: Vec<Placed>,
    top: Vec<TopNode>,
}

/// Depth of the traversal stacks; a hierarchy deeper than this (never built: instance and
/// triangle counts would have to exceed 2^32) would skip subtrees rather than overflow.
const STACK: usize = 64;

impl Scene {
    pub fn new(instances: Vec<Instance>, labels: Vec<String>) -> Scene {
        let placed: Vec<Placed> = instances
            .iter()
            .map(|inst| {
                let to_scene: Isometry3<f32> = inst.pose.cast();
                let (lo, hi) = inst.mesh.bounds();
                let mut bb = Aabb::empty();
                for i in 0..8 {
                    let c = V3::new(
                        if i & 1 == 0 { lo[0] } else { hi[0] },
                        if i & 2 == 0 { lo[1] } else { hi[1] },
                        if i & 4 == 0 { lo[2] } else { hi[2] },
                    );
                    bb.grow(&(to_scene * Point3::from(c)).coords);
                }
                Placed {
                    to_local: to_scene.inverse(),
                    to_scene,
                    bb,
                }
            })
            .collect();
        let top = build_top(&placed);
        Scene {
            instances,
            labels,
            placed,
            top,
        }
    }

    /// Nearest hit of the ray `o + t·d` (scene frame, d unit) with `t < tmax`.
    pub fn cast(&self, o: &V3, d: &V3, tmax: f32) -> Option<SceneHit> {
        let inv_d = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let root = self.top.first()?;
        let t_root = root.bb.hit(o, &inv_d, tmax)?;
        // (instance, hit, ray origin and direction in the instance frame)
        let mut best: Option<(usize, Hit, V3, V3)> = None;
        let mut tbest = tmax;
        // An instance with a lower index than the best one so far wins a tie: it may still
        // improve on a hit at exactly `tbest`, so it is searched up to just past it.
        let limit = |i: usize, tbest: f32, best: &Option<(usize, Hit, V3, V3)>| match best {
            Some((b, ..)) if i < *b => tbest.next_up(),
            _ => tbest,
        };
        let mut stack = [(0u32, 0f32); STACK];
        stack[0] = (0, t_root);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, t_entry) = stack[sp];
            if t_entry > tbest {
                continue;
            }
            let node = &self.top[ni as usize];
            if node.leaf {
                let i = node.index as usize;
                let lim = limit(i, tbest, &best);
                if t_entry >= lim {
                    continue;
                }
                let pl = &self.placed[i];
                let lo = (pl.to_local * Point3::from(*o)).coords;
                let ld = pl.to_local.rotation * d;
                if let Some(h) = self.instances[i].mesh.cast(&lo, &ld, lim) {
                    tbest = h.t;
                    best = Some((i, h, lo, ld));
                }
                continue;
            }
            // Children are tested against the loosest limit any instance could still use.
            let lim = tbest.next_up();
            let (l, r) = (node.index, node.index + 1);
            let tl = self.top[l as usize].bb.hit(o, &inv_d, lim);
            let tr = self.top[r as usize].bb.hit(o, &inv_d, lim);
            push_near_first(&mut stack, &mut sp, (l, tl), (r, tr));
        }
        let (i, h, lo, ld) = best?;
        Some(SceneHit {
            t: h.t,
            instance: i,
            normal: self.placed[i].to_scene.rotation * V3::from(h.normal),
            local: Point3::from(lo + ld * h.t),
        })
    }

    /// `T_object_scene` of instance `i` as ray casts use it (f32).
    pub(crate) fn to_local(&self, i: usize) -> &Isometry3<f32> {
        &self.placed[i].to_local
    }

    /// `T_scene_object` of instance `i` as ray casts use it (f32).
    pub(crate) fn to_scene(&self, i: usize) -> &Isometry3<f32> {
        &self.placed[i].to_scene
    }

    /// Whether anything lies on the segment from `a` to `b` (ends excluded by `eps`).
    pub fn occluded(&self, a: &V3, b: &V3, eps: f32) -> bool {
        let Some((o, d, tmax)) = shadow_segment(a, b, eps) else {
            return false;
        };
        let inv_d = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let Some(root) = self.top.first() else {
            return false;
        };
        let Some(t_root) = root.bb.hit(&o, &inv_d, tmax) else {
            return false;
        };
        let mut stack = [(0u32, 0f32); STACK];
        stack[0] = (0, t_root);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.top[stack[sp].0 as usize];
            if node.leaf {
                let (inst, pl) = (
                    &self.instances[node.index as usize],
                    &self.placed[node.index as usize],
                );
                if inst.mesh.any_hit(
                    &(pl.to_local * Point3::from(o)).coords,
                    &(pl.to_local.rotation * d),
                    tmax,
                ) {
                    return true;
                }
                continue;
            }
            let (l, r) = (node.index, node.index + 1);
            let tl = self.top[l as usize].bb.hit(&o, &inv_d, tmax);
            let tr = self.top[r as usize].bb.hit(&o, &inv_d, tmax);
            push_near_first(&mut stack, &mut sp, (l, tl), (r, tr));
        }
        false
    }
}

/// Pushes the children a ray enters so that the nearer one is popped first.
#[inline]
fn push_near_first(
    stack: &mut [(u32, f32); STACK],
    sp: &mut usize,
    (l, tl): (u32, Option<f32>),
    (r, tr): (u32, Option<f32>),
) {
    match (tl, tr) {
        (Some(a), Some(b)) => {
            let (near, far) = if a <= b {
                ((l, a), (r, b))
            } else {
                ((r, b), (l, a))
            };
            if *sp + 2 <= STACK {
                stack[*sp] = far;
                stack[*sp + 1] = near;
                *sp += 2;
            }
        }
        (Some(a), None) if *sp < STACK => {
            stack[*sp] = (l, a);
            *sp += 1;
        }
        (None, Some(b)) if *sp < STACK => {
            stack[*sp] = (r, b);
            *sp += 1;
        }
        _ => {}
    }
}

/// Top-level hierarchy, one instance per leaf, split by the surface-area heuristic over a full
/// sweep of the box centres (a scene has tens of instances, so the exact sweep costs nothing).
fn build_top(placed: &[Placed]) -> Vec<TopNode> {
    if placed.is_empty() {
        return Vec::new();
    }
    let centre = |i: u32| {
        let bb = &placed[i as usize].bb;
        (bb.lo + bb.hi) / 2.0
    };
    let bounds = |ids: &[u32]| {
        let mut bb = Aabb::empty();
        for &i in ids {
            bb.merge(&placed[i as usize].bb);
        }
        bb
    };
    let mut order: Vec<u32> = (0..placed.len() as u32).collect();
    let mut nodes = vec![TopNode {
        bb: bounds(&order),
        index: 0,
        leaf: false,
    }];
    // (node, first, count) still to split
    let mut work = vec![(0usize, 0usize, order.len())];
    while let Some((ni, first, count)) = work.pop() {
        if count == 1 {
            nodes[ni].leaf = true;
            nodes[ni].index = order[first];
            continue;
        }
        let mut best: Option<(f32, usize, usize)> = None; // (cost, axis, split)
        for axis in 0..3 {
            let slice = &mut order[first..first + count];
            slice.sort_by(|&a, &b| centre(a)[axis].total_cmp(&centre(b)[axis]).then(a.cmp(&b)));
            let mut right = vec![0f32; count];
            let mut acc = Aabb::empty();
            for k in (1..count).rev() {
                acc.merge(&placed[slice[k] as usize].bb);
                right[k] = acc.area() * (count - k) as f32;
            }
            let mut left = Aabb::empty();
            for k in 1..count {
                left.merge(&placed[slice[k - 1] as usize].bb);
                let cost = left.area() * k as f32 + right[k];
                if best.is_none_or(|b| cost < b.0) {
                    best = Some((cost, axis, k));
                }
            }
        }
        let (_, axis, split) = best.expect("count ≥ 2 gives a split");
        let slice = &mut order[first..first + count];
        slice.sort_by(|&a, &b| centre(a)[axis].total_cmp(&centre(b)[axis]).then(a.cmp(&b)));
        let left = nodes.len();
        for (f, c) in [(first, split), (first + split, count - split)] {
            nodes.push(TopNode {
                bb: bounds(&order[f..f + c]),
                index: 0,
                leaf: false,
            });
            work.push((nodes.len() - 1, f, c));
        }
        nodes[ni].index = left as u32;
    }
    nodes
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube() -> TriMesh {
        TriMesh::cuboid([0.0; 3], [1.0; 3])
    }

    /// The nearest hit as testing every instance in index order finds it (the renderer before
    /// the top-level hierarchy): the reference the hierarchy must reproduce bit for bit.
    fn cast_every_instance(scene: &Scene, o: &V3, d: &V3, tmax: f32) -> Option<SceneHit> {
        let inv_d = V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let mut best = None;
        let mut tbest = tmax;
        for (i, (inst, pl)) in scene.instances.iter().zip(&scene.placed).enumerate() {
            if pl.bb.hit(o, &inv_d, tbest).is_none() {
                continue;
            }
            let lo = (pl.to_local * Point3::from(*o)).coords;
            let ld = pl.to_local.rotation * d;
            if let Some(h) = inst.mesh.cast(&lo, &ld, tbest) {
                tbest = h.t;
                best = Some(SceneHit {
                    t: h.t,
                    instance: i,
                    normal: pl.to_scene.rotation * V3::from(h.normal),
                    local: Point3::from(lo + ld * h.t),
                });
            }
        }
        best
    }

    fn occluded_every_instance(scene: &Scene, a: &V3, b: &V3, eps: f32) -> bool {
        let d = b - a;
        let len = d.norm();
        if len <= 2.0 * eps {
            return false;
        }
        let d = d / len;
        let o = a + d * eps;
        let tmax = len - 2.0 * eps;
        scene.instances.iter().zip(&scene.placed).any(|(inst, pl)| {
            inst.mesh.any_hit(
                &(pl.to_local * Point3::from(o)).coords,
                &(pl.to_local.rotation * d),
                tmax,
            )
        })
    }

    #[test]
    fn top_level_hierarchy_finds_what_testing_every_instance_finds() {
        use cell_types::cell::CellDescription;
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
        let desc = CellDescription::load(&path).unwrap();
        let world = crate::world::World::new(&desc, Some(1)).unwrap();
        let scene = world.scene();
        assert!(scene.instances.len() > 10, "{}", scene.instances.len());
        // The render benchmark's view (down at the cart, robot in view) and one from the side
        // across the whole cell, so that rays cross many overlapping instance boxes.
        let views = [
            (Point3::new(0.72, 0.0, 0.60), Point3::new(0.72, 0.0, -0.05)),
            (Point3::new(-0.6, -1.2, 0.9), Point3::new(0.6, 0.3, 0.0)),
        ];
        let mut hits = 0;
        let mut occluded = 0;
        for (eye, target) in views {
            let t = Isometry3::face_towards(&eye, &target, &Vector3::new(-1.0, 0.0, 0.0));
            let t: Isometry3<f32> = t.cast();
            let o = t.translation.vector;
            let emitter = (t * Point3::new(0.12, 0.0, 0.0)).coords;
            for v in (0..1024).step_by(5) {
                for u in (0..1280).step_by(5) {
                    let dc = V3::new(
                        (u as f32 - 640.0) / 1100.0,
                        (v as f32 - 512.0) / 1100.0,
                        1.0,
                    );
                    let d = t.rotation * dc.normalize();
                    let got = scene.cast(&o, &d, 3.0);
                    let want = cast_every_instance(&scene, &o, &d, 3.0);
                    match (got, want) {
                        (Some(g), Some(w)) => {
                            hits += 1;
                            assert_eq!(g.t.to_bits(), w.t.to_bits());
                            assert_eq!(g.instance, w.instance);
                            assert_eq!(g.normal.map(f32::to_bits), w.normal.map(f32::to_bits));
                            assert_eq!(
                                g.local.coords.map(f32::to_bits),
                                w.local.coords.map(f32::to_bits)
                            );
                            let p = o + d * g.t;
                            let s = scene.occluded(&p, &emitter, 1e-4);
                            assert_eq!(s, occluded_every_instance(&scene, &p, &emitter, 1e-4));
                            occluded += s as usize;
                        }
                        (None, None) => {}
                        (g, w) => panic!("pixel ({u}, {v}): {g:?} vs {w:?}"),
                    }
                }
            }
        }
        // Both views see mostly geometry, some of it in the projector's shadow.
        assert!(hits > 60_000, "{hits}");
        assert!(occluded > 100, "{occluded}");
    }

    #[test]
    fn equal_distances_go_to_the_lowest_instance_index() {
        // Both instances are hit at exactly t = 2 (face x = 2 of a unit cube). The second mesh
        // also holds a cube off the ray at x ∈ [1, 1.1], so its box is entered first (t = 1) and
        // the hierarchy finds its hit first: instance 0 must still win the tie, whichever of
        // the two it is.
        let a = Arc::new(MeshBvh::new(&cube()));
        let mut two = cube();
        let off = TriMesh::cuboid([-1.0, 3.0, 0.0], [-0.9, 4.0, 1.0]);
        let n = two.vertices.len() as u32;
        two.vertices.extend(off.vertices);
        two.triangles
            .extend(off.triangles.iter().map(|t| t.map(|i| i + n)));
        let b = Arc::new(MeshBvh::new(&two));
        let inst = |mesh: &Arc<MeshBvh>, label| Instance {
            mesh: mesh.clone(),
            pose: Isometry3::translation(2.0, 0.0, 0.0),
            label,
            material: Material::default(),
            checker: None,
        };
        let labels = || vec!["none".into(), "a".into(), "b".into()];
        let o = V3::new(0.0, 0.5, 0.5);
        for swap in [false, true] {
            let mut v = vec![inst(&a, 1), inst(&b, 2)];
            if swap {
                v.reverse();
            }
            let scene = Scene::new(v, labels());
            let h = scene.cast(&o, &V3::x(), 100.0).unwrap();
            assert_eq!(h.t, 2.0);
            assert_eq!(h.instance, 0, "swap {swap}");
            let w = cast_every_instance(&scene, &o, &V3::x(), 100.0).unwrap();
            assert_eq!((w.t, w.instance), (h.t, h.instance));
        }
    }

    #[test]
    fn bvh_matches_brute_force_on_random_rays() {
        use rand::{Rng, SeedableRng};
        let mesh = crate::parts::feature_box();
        let bvh = MeshBvh::new(&mesh);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let brute = |o: &V3, d: &V3| {
            mesh.triangles
                .iter()
                .filter_map(|t| {
                    let v = |i: u32| V3::from(mesh.vertices[i as usize].map(|c| c as f32));
                    intersect(&[v(t[0]), v(t[1]) - v(t[0]), v(t[2]) - v(t[0])], o, d)
                })
                .fold(f32::INFINITY, f32::min)
        };
        let mut hits = 0;
        for _ in 0..2000 {
            let o = V3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.3..0.6),
            );
            let target = V3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(0.0..0.2),
            );
            let d = (target - o).normalize();
            let want = brute(&o, &d);
            assert_eq!(bvh.any_hit(&o, &d, f32::INFINITY), want.is_finite());
            assert!(!bvh.any_hit(&o, &d, want * 0.999));
            match bvh.cast(&o, &d, f32::INFINITY) {
                Some(h) => {
                    hits += 1;
                    assert!((h.t - want).abs() < 1e-6, "{} vs {want}", h.t);
                }
                None => assert!(want.is_infinite()),
            }
        }
        assert!(hits > 1000);
    }

    #[test]
    fn scene_cast_uses_instance_poses() {
        let bvh = Arc::new(MeshBvh::new(&cube()));
        let inst = Instance {
            mesh: bvh,
            pose: Isometry3::translation(2.0, 0.0, 0.0),
            label: 1,
            material: Material::default(),
            checker: None,
        };
        let scene = Scene::new(vec![inst], vec!["none".into(), "cube".into()]);
        let h = scene
            .cast(&V3::new(0.0, 0.5, 0.5), &V3::x(), 100.0)
            .unwrap();
        assert!((h.t - 2.0).abs() < 1e-6);
        assert!((h.normal - (-V3::x())).norm() < 1e-6);
        assert!(scene
            .cast(&V3::new(0.0, 0.5, 0.5), &(-V3::x()), 100.0)
            .is_none());
        assert!(scene.occluded(&V3::new(0.0, 0.5, 0.5), &V3::new(4.0, 0.5, 0.5), 1e-4));
        assert!(!scene.occluded(&V3::new(0.0, 0.5, 0.5), &V3::new(1.9, 0.5, 0.5), 1e-4));
    }
}
