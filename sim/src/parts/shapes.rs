//! The parametric parts. All dimensions in metres.

use super::builder::{
    circle, oriented, point_in_polygon, rect, slot, subdivide, triangulate, MeshBuilder, Plane,
};
use nalgebra::{Point3, Vector3};
use programs::mesh::TriMesh;

/// Height of the cart's deck top above the floor (cart frame z).
pub const CART_DECK_HEIGHT: f64 = 0.70;
/// Height of the table top above the floor (table frame z).
pub const TABLE_TOP_HEIGHT: f64 = 0.75;

fn finish(b: MeshBuilder) -> TriMesh {
    TriMesh {
        vertices: b.vertices,
        triangles: b.triangles,
    }
}

enum Feature {
    /// Raised by `h` above the face.
    Boss(Vec<[f64; 2]>, f64),
    /// Sunk by `h` below the face.
    Pocket(Vec<[f64; 2]>, f64),
}

struct Face {
    /// Outward unit normal and offset: the solid is `n · p <= d`.
    n: Vector3<f64>,
    d: f64,
    /// The face's 2-D frame (`u × v = n`) for placing features, when it has any.
    frame: Option<Plane>,
    features: Vec<Feature>,
}

impl Face {
    fn plain(n: Vector3<f64>, d: f64) -> Face {
        let n = n.normalize();
        Face {
            n,
            d,
            frame: None,
            features: Vec::new(),
        }
    }

    fn plane(&self) -> Plane {
        self.frame.unwrap_or_else(|| {
            let helper = if self.n.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let u = helper.cross(&self.n).normalize();
            let v = self.n.cross(&u);
            Plane::new(Point3::from(self.n * self.d), u, v)
        })
    }
}

/// Chamfer plane between two perpendicular faces, cutting `c` off each.
fn chamfer(a: &Face, b: &Face, c: f64) -> Face {
    let s = a.n + b.n;
    let k = s.norm();
    Face::plain(s / k, (a.d + b.d - c) / k)
}

/// Corner cut between three mutually perpendicular faces, cutting `c` off each edge.
fn corner(a: &Face, b: &Face, c_face: &Face, c: f64) -> Face {
    let s = a.n + b.n + c_face.n;
    let k = s.norm();
    Face::plain(s / k, (a.d + b.d + c_face.d - c) / k)
}

/// Clip a convex polygon (in `plane`'s 2-D frame) by the half-space `n · p <= d`.
fn clip(poly: &[[f64; 2]], plane: &Plane, n: &Vector3<f64>, d: f64) -> Vec<[f64; 2]> {
    // n · (o + a u + b v) <= d  ⇔  ka a + kb b <= k0
    let (ka, kb) = (n.dot(&plane.u), n.dot(&plane.v));
    let k0 = d - n.dot(&plane.origin.coords);
    let f = |p: [f64; 2]| ka * p[0] + kb * p[1] - k0;
    let mut out = Vec::new();
    for i in 0..poly.len() {
        let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
        let (fp, fq) = (f(p), f(q));
        if fp <= 0.0 {
            out.push(p);
        }
        if (fp < 0.0 && fq > 0.0) || (fp > 0.0 && fq < 0.0) {
            let t = fp / (fp - fq);
            out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
        }
    }
    // Drop repeated points (a clip line through a vertex).
    let mut dedup: Vec<[f64; 2]> = Vec::new();
    for p in out {
        if dedup
            .last()
            .is_none_or(|l| (l[0] - p[0]).hypot(l[1] - p[1]) > 1e-9)
        {
            dedup.push(p);
        }
    }
    while dedup.len() > 1 {
        let (f, l) = (dedup[0], dedup[dedup.len() - 1]);
        if (f[0] - l[0]).hypot(f[1] - l[1]) > 1e-9 {
            break;
        }
        dedup.pop();
    }
    dedup
}

/// A convex polyhedron `∩ {n_i · p <= d_i}` with bosses and pockets on its faces.
fn featured_polyhedron(faces: &[Face]) -> Result<TriMesh, String> {
    let mut b = MeshBuilder::new();
    for (i, face) in faces.iter().enumerate() {
        let plane = face.plane();
        let big = 100.0;
        let mut poly = vec![[-big, -big], [big, -big], [big, big], [-big, big]];
        for (j, other) in faces.iter().enumerate() {
            if i != j {
                poly = clip(&poly, &plane, &other.n, other.d);
            }
        }
        if poly.len() < 3 {
            continue;
        }
        let mut holes = Vec::new();
        for feat in &face.features {
            let (Feature::Boss(p, _) | Feature::Pocket(p, _)) = feat;
            if let Some(q) = p.iter().find(|q| !point_in_polygon(**q, &poly)) {
                return Err(format!(
                    "face {i}: feature point {q:?} lies outside the face"
                ));
            }
            holes.push(oriented(p, false));
            match feat {
                Feature::Boss(p, h) => {
                    let p = oriented(p, true);
                    b.walls(&plane, &p, 0.0, *h);
                    b.region(&plane, *h, &p, &[], true)?;
                }
                Feature::Pocket(p, h) => {
                    let cw = oriented(p, false);
                    b.walls(&plane, &cw, -h, 0.0);
                    b.region(&plane, -h, &oriented(p, true), &[], true)?;
                }
            }
        }
        b.region(&plane, 0.0, &poly, &holes, true)?;
    }
    Ok(finish(b))
}

/// The feature box: 0.30 (x) × 0.24 (y) × 0.18 (z) with two chamfered edges, one cut corner
/// and a different boss or pocket on each of its six sides, so that no rotation maps it onto
/// itself.
///
/// Part frame: origin at the centre of the bottom face, z up through the top face, x along the
/// 0.30 m side. The box occupies x ∈ [-0.15, 0.15], y ∈ [-0.12, 0.12], z ∈ [0, 0.18] (bosses
/// stand out up to 0.02 m beyond these faces; the bottom face is flat apart from a pocket, so the
/// part rests on it).
pub fn feature_box() -> TriMesh {
    feature_box_impl().expect("feature box parameters are valid (checked by tests)")
}

fn feature_box_impl() -> Result<TriMesh, String> {
    let (hx, hy, sz) = (0.15, 0.12, 0.18);
    let o = |x, y, z| Point3::new(x, y, z);
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    let px = Face {
        n: x,
        d: hx,
        frame: Some(Plane::new(o(hx, 0.0, sz / 2.0), y, z)),
        features: vec![Feature::Boss(rect([0.04, -0.02], 0.07, 0.05), 0.015)],
    };
    let nx = Face {
        n: -x,
        d: hx,
        frame: Some(Plane::new(o(-hx, 0.0, sz / 2.0), -y, z)),
        features: vec![Feature::Pocket(circle([-0.02, -0.02], 0.025, 32), 0.03)],
    };
    let py = Face {
        n: y,
        d: hy,
        frame: Some(Plane::new(o(0.0, hy, sz / 2.0), -x, z)),
        features: vec![
            Feature::Pocket(circle([-0.06, 0.02], 0.012, 20), 0.02),
            Feature::Pocket(circle([0.05, -0.04], 0.012, 20), 0.02),
        ],
    };
    let ny = Face {
        n: -y,
        d: hy,
        frame: Some(Plane::new(o(0.0, -hy, sz / 2.0), x, z)),
        features: vec![Feature::Boss(
            vec![[0.02, -0.04], [0.09, -0.04], [0.02, 0.03]],
            0.012,
        )],
    };
    let pz = Face {
        n: z,
        d: sz,
        frame: Some(Plane::new(o(0.0, 0.0, sz), x, y)),
        features: vec![
            Feature::Boss(circle([-0.05, 0.02], 0.03, 32), 0.02),
            Feature::Pocket(rect([0.04, -0.06], 0.08, 0.04), 0.015),
        ],
    };
    let nz = Face {
        n: -z,
        d: 0.0,
        frame: Some(Plane::new(o(0.0, 0.0, 0.0), x, -y)),
        features: vec![Feature::Pocket(rect([0.03, 0.02], 0.12, 0.06), 0.01)],
    };
    let c1 = chamfer(&px, &pz, 0.02);
    let c2 = chamfer(&ny, &nx, 0.03);
    let c3 = corner(&nx, &py, &pz, 0.04);
    featured_polyhedron(&[px, nx, py, ny, pz, nz, c1, c2, c3])
}

/// The angle bracket fitted on the box's top face in its `bracket` and `complete` states: 100 mm
/// long (y), a 30 mm foot and a 45 mm web of 6 mm stock.
///
/// Frame: origin at the centre of the foot's underside, z up, the web on the +x edge.
pub fn box_bracket() -> TriMesh {
    let mut b = MeshBuilder::new();
    // The L profile in (x, z), extruded along y: u = x, v = z makes the plane's normal −y.
    let profile = [
        [-0.015, 0.0],
        [0.015, 0.0],
        [0.015, 0.045],
        [0.009, 0.045],
        [0.009, 0.006],
        [-0.015, 0.006],
    ];
    let plane = Plane::new(Point3::origin(), Vector3::x(), Vector3::z());
    b.prism(&plane, &profile, &[], -0.05, 0.05)
        .expect("the bracket's L profile triangulates");
    finish(b)
}

/// The clip fitted on the box's top face in its `complete` state: a 30 (x) × 20 (y) × 15 (z)
/// block, the small component (under 0.1 % of the box's volume).
///
/// Frame: origin at the centre of its underside, z up.
pub fn box_clip() -> TriMesh {
    let mut b = MeshBuilder::new();
    b.cuboid([-0.015, -0.01, 0.0], [0.015, 0.01, 0.015]);
    finish(b)
}

/// The plate: 0.40 (x) × 0.30 (y) × 0.008 (z), near-planar, with one cut corner, a notch in one
/// short side, four round holes of different sizes and a slot.
///
/// Part frame: origin at the centre of the outline's bounding rectangle on the bottom face, z
/// along the plate normal (the plate occupies z ∈ [0, 0.008]), x along the 0.40 m side; the cut
/// corner is at +x +y, the notch on the −x side.
pub fn plate() -> TriMesh {
    plate_impl().expect("plate parameters are valid (checked by tests)")
}

fn plate_impl() -> Result<TriMesh, String> {
    let outline = vec![
        [-0.20, -0.15],
        [0.20, -0.15],
        [0.20, 0.10],
        [0.15, 0.15],
        [-0.20, 0.15],
        [-0.20, 0.08],
        [-0.17, 0.08],
        [-0.17, 0.04],
        [-0.20, 0.04],
    ];
    let holes = vec![
        circle([-0.09, -0.04], 0.035, 40),
        circle([0.12, -0.09], 0.012, 20),
        circle([0.10, 0.06], 0.02, 28),
        circle([-0.02, 0.09], 0.008, 16),
        slot([0.02, -0.08], 0.08, 0.02, 10),
    ];
    let mut b = MeshBuilder::new();
    let plane = Plane::new(Point3::origin(), Vector3::x(), Vector3::y());
    b.prism(&plane, &outline, &holes, 0.0, 0.008)?;
    Ok(finish(b))
}

/// Door panel parameters.
const DOOR_RADIUS: f64 = 2.0;
const DOOR_HEIGHT: f64 = 0.7;
/// Width at the top relative to the bottom (the panel tapers).
const DOOR_TOP_SCALE: f64 = 0.92;

/// The door: a curved panel 1.0 m wide (measured along the arc at its bottom edge, tapering to
/// 0.92 m at the top) and 0.7 m tall, bent about a vertical axis with radius 2 m. Its skin is
/// 12 mm thick, with a 50 mm deep rim folded back along the left (−x) edge, a 35 mm rim along
/// the right edge and a raised swage line off-centre (x ≈ 0.23 m).
///
/// Part frame: origin at the centre of the inner (concave) skin surface, x along the width
/// (tangent to the arc at the origin), y up along the height (y ∈ [-0.35, 0.35]), z along the
/// outward normal of the convex side. The part occupies z ∈ [−0.111, 0.013]: the edges drop by
/// ≈ 0.06 m through the curvature and the rims reach 0.05 m behind the skin.
pub fn door() -> TriMesh {
    door_impl().expect("door parameters are valid (checked by tests)")
}

fn door_impl() -> Result<TriMesh, String> {
    // Cross-section (s along the arc, n along the normal), counter-clockwise.
    let profile = vec![
        [-0.50, -0.05],
        [-0.48, -0.05],
        [-0.48, 0.0],
        [0.47, 0.0],
        [0.47, -0.035],
        [0.50, -0.035],
        [0.50, 0.012],
        [0.26, 0.012],
        [0.25, 0.022],
        [0.21, 0.022],
        [0.20, 0.012],
        [-0.50, 0.012],
    ];
    let profile = subdivide(&oriented(&profile, true), 0.02);
    let rows = 5;
    let map = |p: [f64; 2], j: usize| -> Point3<f64> {
        let t = j as f64 / (rows - 1) as f64;
        let y = (t - 0.5) * DOOR_HEIGHT;
        let scale = 1.0 + (DOOR_TOP_SCALE - 1.0) * t;
        let phi = p[0] * scale / DOOR_RADIUS;
        let r = DOOR_RADIUS + p[1];
        Point3::new(r * phi.sin(), y, r * phi.cos() - DOOR_RADIUS)
    };
    let mut b = MeshBuilder::new();
    // Walls between rows. In (s, n, y) a counter-clockwise profile triangle faces −y.
    let n = profile.len();
    for j in 0..rows - 1 {
        for i in 0..n {
            let (a, c) = (profile[i], profile[(i + 1) % n]);
            let (a0, c0, a1, c1) = (map(a, j), map(c, j), map(a, j + 1), map(c, j + 1));
            b.triangle(a0, c1, c0);
            b.triangle(a0, a1, c1);
        }
    }
    for [p, q, r] in triangulate(&profile, &[])? {
        b.triangle(map(p, 0), map(q, 0), map(r, 0));
        b.triangle(map(p, rows - 1), map(r, rows - 1), map(q, rows - 1));
    }
    Ok(finish(b))
}

/// The cart the parts are presented on: a 0.8 (x) × 0.6 (y) × 0.03 deck whose top is at
/// [`CART_DECK_HEIGHT`], four 40 mm legs on casters, a lower shelf and a push handle on the −x
/// side. Built from separate closed boxes and cylinders that touch but do not overlap.
///
/// Part frame: origin on the floor below the deck centre, z up, x along the 0.8 m side.
pub fn cart() -> TriMesh {
    let mut b = MeshBuilder::new();
    let top = CART_DECK_HEIGHT;
    b.cuboid([-0.40, -0.30, top - 0.03], [0.40, 0.30, top]);
    for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let (cx, cy) = (0.36 * sx, 0.26 * sy);
        b.cuboid(
            [cx - 0.02, cy - 0.02, 0.08],
            [cx + 0.02, cy + 0.02, top - 0.03],
        );
        b.cylinder_z([cx, cy], 0.035, 0.0, 0.08, 20);
    }
    b.cuboid([-0.34, -0.24, 0.20], [0.34, 0.24, 0.22]);
    for sy in [1.0, -1.0] {
        b.cuboid(
            [-0.39, 0.21 * sy - 0.01, top],
            [-0.37, 0.21 * sy + 0.01, top + 0.25],
        );
    }
    b.cuboid([-0.39, -0.23, top + 0.25], [-0.37, 0.23, top + 0.27]);
    finish(b)
}

/// The table: a 1.2 (x) × 0.8 (y) × 0.04 top whose upper surface is at [`TABLE_TOP_HEIGHT`], on
/// four 50 mm square legs inset 50 mm, with a stretcher between the legs of the −x side.
///
/// Part frame: origin on the floor below the table top's centre, z up, x along the 1.2 m side.
pub fn table() -> TriMesh {
    let mut b = MeshBuilder::new();
    let top = TABLE_TOP_HEIGHT;
    b.cuboid([-0.60, -0.40, top - 0.04], [0.60, 0.40, top]);
    for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let (cx, cy) = (0.525 * sx, 0.325 * sy);
        b.cuboid(
            [cx - 0.025, cy - 0.025, 0.0],
            [cx + 0.025, cy + 0.025, top - 0.04],
        );
    }
    b.cuboid([-0.54, -0.30, 0.15], [-0.51, 0.30, 0.19]);
    finish(b)
}
