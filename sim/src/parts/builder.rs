//! Building blocks for closed, consistently oriented triangle meshes: welded vertices, planar
//! regions with holes (constrained Delaunay triangulation), prism walls, lofts.
//!
//! Orientation convention: a triangle `[a, b, c]` faces the side its right-handed normal
//! `(b - a) × (c - a)` points to, and every closed solid built here has outward normals.

use nalgebra::{Point3, Vector3};
use spade::{ConstrainedDelaunayTriangulation, Point2, Triangulation};
use std::collections::HashMap;

/// Vertex welding grid (m): positions are snapped to it so that vertices computed along
/// different paths (two faces sharing an edge) become one vertex.
const WELD: f64 = 1e-7;

/// A planar frame: `origin + a·u + b·v`, with `u × v` the face normal.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Plane {
    pub origin: Point3<f64>,
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
}

impl Plane {
    pub fn new(origin: Point3<f64>, u: Vector3<f64>, v: Vector3<f64>) -> Self {
        Plane { origin, u, v }
    }

    pub fn normal(&self) -> Vector3<f64> {
        self.u.cross(&self.v)
    }

    /// The point `(a, b)` of the plane, moved `h` along the normal.
    pub fn at(&self, p: [f64; 2], h: f64) -> Point3<f64> {
        self.origin + self.u * p[0] + self.v * p[1] + self.normal() * h
    }
}

/// Signed area of a 2-D polygon (positive when counter-clockwise).
pub(crate) fn signed_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            p[0] * q[1] - q[0] * p[1]
        })
        .sum::<f64>()
        * 0.5
}

/// The polygon counter-clockwise (`ccw = true`) or clockwise.
pub(crate) fn oriented(poly: &[[f64; 2]], ccw: bool) -> Vec<[f64; 2]> {
    let mut p = poly.to_vec();
    if (signed_area(&p) > 0.0) != ccw {
        p.reverse();
    }
    p
}

/// Even-odd point-in-polygon test.
pub(crate) fn point_in_polygon(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let n = poly.len();
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1])
            && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0]
        {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// A regular polygon (counter-clockwise) of `n` vertices.
pub(crate) fn circle(center: [f64; 2], r: f64, n: usize) -> Vec<[f64; 2]> {
    (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            [center[0] + r * a.cos(), center[1] + r * a.sin()]
        })
        .collect()
}

/// An axis-aligned rectangle (counter-clockwise) of full size `w × h`.
pub(crate) fn rect(center: [f64; 2], w: f64, h: f64) -> Vec<[f64; 2]> {
    let (x, y) = (center[0], center[1]);
    vec![
        [x - w / 2.0, y - h / 2.0],
        [x + w / 2.0, y - h / 2.0],
        [x + w / 2.0, y + h / 2.0],
        [x - w / 2.0, y + h / 2.0],
    ]
}

/// A rectangle with rounded ends (a slot) of full length `l` along x and width `w`.
pub(crate) fn slot(center: [f64; 2], l: f64, w: f64, n_half: usize) -> Vec<[f64; 2]> {
    let r = w / 2.0;
    let half = (l - w) / 2.0;
    let mut p = Vec::new();
    for i in 0..=n_half {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / n_half as f64;
        p.push([center[0] + half + r * a.cos(), center[1] + r * a.sin()]);
    }
    for i in 0..=n_half {
        let a = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / n_half as f64;
        p.push([center[0] - half + r * a.cos(), center[1] + r * a.sin()]);
    }
    p
}

/// Insert points so that no edge of the closed polygon is longer than `max_len`.
pub(crate) fn subdivide(poly: &[[f64; 2]], max_len: f64) -> Vec<[f64; 2]> {
    let n = poly.len();
    let mut out = Vec::new();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let k = (len / max_len).ceil().max(1.0) as usize;
        for j in 0..k {
            let t = j as f64 / k as f64;
            out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
        }
    }
    out
}

/// Triangulate a planar region (outer polygon minus holes); triangles counter-clockwise in 2-D.
/// Uses exactly the given boundary vertices (no Steiner points), so neighbouring walls that use
/// the same vertices close up without T-junctions.
pub(crate) fn triangulate(
    outer: &[[f64; 2]],
    holes: &[Vec<[f64; 2]>],
) -> Result<Vec<[[f64; 2]; 3]>, String> {
    let mut cdt = ConstrainedDelaunayTriangulation::<Point2<f64>>::new();
    for poly in std::iter::once(outer).chain(holes.iter().map(|h| h.as_slice())) {
        let mut handles = Vec::with_capacity(poly.len());
        for p in poly {
            handles.push(
                cdt.insert(Point2::new(p[0], p[1]))
                    .map_err(|e| format!("{e:?}"))?,
            );
        }
        for i in 0..handles.len() {
            let (a, b) = (handles[i], handles[(i + 1) % handles.len()]);
            if !cdt.can_add_constraint(a, b) {
                return Err("polygon edges intersect".into());
            }
            cdt.add_constraint(a, b);
        }
    }
    let mut tris = Vec::new();
    for face in cdt.inner_faces() {
        let [a, b, c] = face.positions();
        let centroid = [(a.x + b.x + c.x) / 3.0, (a.y + b.y + c.y) / 3.0];
        if point_in_polygon(centroid, outer) && !holes.iter().any(|h| point_in_polygon(centroid, h))
        {
            tris.push([[a.x, a.y], [b.x, b.y], [c.x, c.y]]);
        }
    }
    Ok(tris)
}

/// An indexed triangle mesh under construction.
#[derive(Default)]
pub(crate) struct MeshBuilder {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    index: HashMap<[i64; 3], u32>,
}

impl MeshBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The welded index of a position.
    pub fn vertex(&mut self, p: Point3<f64>) -> u32 {
        let key = [
            (p.x / WELD).round() as i64,
            (p.y / WELD).round() as i64,
            (p.z / WELD).round() as i64,
        ];
        if let Some(&i) = self.index.get(&key) {
            return i;
        }
        let i = self.vertices.len() as u32;
        self.vertices.push([
            key[0] as f64 * WELD,
            key[1] as f64 * WELD,
            key[2] as f64 * WELD,
        ]);
        self.index.insert(key, i);
        i
    }

    pub fn triangle(&mut self, a: Point3<f64>, b: Point3<f64>, c: Point3<f64>) {
        let t = [self.vertex(a), self.vertex(b), self.vertex(c)];
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            self.triangles.push(t);
        }
    }

    /// Quad `a b c d` (counter-clockwise seen from the side it faces), split along `a c`.
    pub fn quad(&mut self, a: Point3<f64>, b: Point3<f64>, c: Point3<f64>, d: Point3<f64>) {
        self.triangle(a, b, c);
        self.triangle(a, c, d);
    }

    /// A planar region at height `h` over `plane`, facing `+normal` (`up`) or `-normal`.
    pub fn region(
        &mut self,
        plane: &Plane,
        h: f64,
        outer: &[[f64; 2]],
        holes: &[Vec<[f64; 2]>],
        up: bool,
    ) -> Result<(), String> {
        for [a, b, c] in triangulate(outer, holes)? {
            let (a, b, c) = (plane.at(a, h), plane.at(b, h), plane.at(c, h));
            if up {
                self.triangle(a, b, c);
            } else {
                self.triangle(a, c, b);
            }
        }
        Ok(())
    }

    /// Side walls of the prism over `poly` from height `h0` to `h1` (h0 < h1). The walls face
    /// away from the polygon's interior when it is counter-clockwise, towards it when clockwise.
    pub fn walls(&mut self, plane: &Plane, poly: &[[f64; 2]], h0: f64, h1: f64) {
        let n = poly.len();
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            self.quad(
                plane.at(a, h0),
                plane.at(b, h0),
                plane.at(b, h1),
                plane.at(a, h1),
            );
        }
    }

    /// A closed prism: `outer` minus `holes`, extruded from `h0` to `h1` over `plane`.
    pub fn prism(
        &mut self,
        plane: &Plane,
        outer: &[[f64; 2]],
        holes: &[Vec<[f64; 2]>],
        h0: f64,
        h1: f64,
    ) -> Result<(), String> {
        let outer = oriented(outer, true);
        let holes: Vec<_> = holes.iter().map(|h| oriented(h, false)).collect();
        self.region(plane, h1, &outer, &holes, true)?;
        self.region(plane, h0, &outer, &holes, false)?;
        self.walls(plane, &outer, h0, h1);
        for h in &holes {
            self.walls(plane, h, h0, h1);
        }
        Ok(())
    }

    /// An axis-aligned box between `lo` and `hi`.
    pub fn cuboid(&mut self, lo: [f64; 3], hi: [f64; 3]) {
        let plane = Plane::new(Point3::new(0.0, 0.0, 0.0), Vector3::x(), Vector3::y());
        let outer = [
            [lo[0], lo[1]],
            [hi[0], lo[1]],
            [hi[0], hi[1]],
            [lo[0], hi[1]],
        ];
        // A rectangle triangulates without failure.
        self.prism(&plane, &outer, &[], lo[2], hi[2])
            .expect("rectangle triangulates");
    }

    /// A cylinder of radius `r` along z from `z0` to `z1`, centred at `(x, y)`.
    pub fn cylinder_z(&mut self, center: [f64; 2], r: f64, z0: f64, z1: f64, n: usize) {
        let plane = Plane::new(Point3::new(0.0, 0.0, 0.0), Vector3::x(), Vector3::y());
        self.prism(&plane, &circle(center, r, n), &[], z0, z1)
            .expect("circle triangulates");
    }
}
