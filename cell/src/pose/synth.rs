//! Synthetic parts and scenes for tests, benchmarks and the demo: part meshes generated in code,
//! a z-buffer rasteriser that renders an ordered cloud of only the visible surfaces from a
//! pinhole camera (each pixel's point is the exact ray/triangle intersection), and sensor noise,
//! outliers and clutter.
//!
//! Parts sit with their bottom face on z = 0 of the `part` frame, +z up.

use super::mesh::Mesh;
use cell_types::{Intrinsics, PointCloud};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Add the quad a-b-c-d (a polygon in order) as two triangles facing `outward`.
fn quad(m: &mut Mesh, c: [[f64; 3]; 4], outward: [f64; 3]) {
    let base = m.vertices.len() as u32;
    m.vertices.extend_from_slice(&c);
    let (a, b, cc) = (
        Vector3::from(c[0]),
        Vector3::from(c[1]),
        Vector3::from(c[2]),
    );
    let n = (b - a).cross(&(cc - a));
    if n.dot(&Vector3::from(outward)) >= 0.0 {
        m.triangles.push([base, base + 1, base + 2]);
        m.triangles.push([base, base + 2, base + 3]);
    } else {
        m.triangles.push([base, base + 2, base + 1]);
        m.triangles.push([base, base + 3, base + 2]);
    }
}

/// Axis-aligned box from `lo` to `hi`, outward normals.
pub fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> Mesh {
    let mut m = Mesh::default();
    let [x0, y0, z0] = lo;
    let [x1, y1, z1] = hi;
    quad(
        &mut m,
        [[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
        [0.0, 0.0, 1.0],
    );
    quad(
        &mut m,
        [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0]],
        [0.0, 0.0, -1.0],
    );
    quad(
        &mut m,
        [[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]],
        [1.0, 0.0, 0.0],
    );
    quad(
        &mut m,
        [[x0, y0, z0], [x0, y1, z0], [x0, y1, z1], [x0, y0, z1]],
        [-1.0, 0.0, 0.0],
    );
    quad(
        &mut m,
        [[x0, y1, z0], [x1, y1, z0], [x1, y1, z1], [x0, y1, z1]],
        [0.0, 1.0, 0.0],
    );
    quad(
        &mut m,
        [[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]],
        [0.0, -1.0, 0.0],
    );
    m
}

/// A 120 × 80 × 50 mm block with a distinct feature on every side (a boss on top, a rib on +x, a
/// step on −y, a tab on −x, a ledge on +y), so that no rotation maps it onto itself.
pub fn featured_block() -> Mesh {
    let mut m = box_mesh([-0.06, -0.04, 0.0], [0.06, 0.04, 0.05]);
    m.append(&box_mesh([0.01, -0.03, 0.05], [0.045, -0.005, 0.07])); // boss on top, off-centre
    m.append(&box_mesh([0.06, -0.02, 0.0], [0.075, 0.035, 0.03])); // rib on +x
    m.append(&box_mesh([-0.05, -0.055, 0.0], [0.02, -0.04, 0.02])); // step on −y
    m.append(&box_mesh([-0.07, -0.01, 0.02], [-0.06, 0.03, 0.045])); // tab on −x
    m.append(&box_mesh([-0.03, 0.04, 0.0], [0.05, 0.05, 0.012])); // ledge on +y
    m
}

/// Extrude a 2-D occupancy grid (`cells[j][i]`, cell edge `cell` m) to thickness `thick`.
fn extrude(cells: &[Vec<bool>], cell: f64, thick: f64) -> Mesh {
    let mut m = Mesh::default();
    let ny = cells.len() as i64;
    let nx = cells[0].len() as i64;
    let filled =
        |i: i64, j: i64| i >= 0 && j >= 0 && i < nx && j < ny && cells[j as usize][i as usize];
    for j in 0..ny {
        for i in 0..nx {
            if !filled(i, j) {
                continue;
            }
            let (x0, y0) = (i as f64 * cell, j as f64 * cell);
            let (x1, y1) = (x0 + cell, y0 + cell);
            quad(
                &mut m,
                [
                    [x0, y0, thick],
                    [x1, y0, thick],
                    [x1, y1, thick],
                    [x0, y1, thick],
                ],
                [0.0, 0.0, 1.0],
            );
            quad(
                &mut m,
                [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]],
                [0.0, 0.0, -1.0],
            );
            if !filled(i + 1, j) {
                quad(
                    &mut m,
                    [
                        [x1, y0, 0.0],
                        [x1, y1, 0.0],
                        [x1, y1, thick],
                        [x1, y0, thick],
                    ],
                    [1.0, 0.0, 0.0],
                );
            }
            if !filled(i - 1, j) {
                quad(
                    &mut m,
                    [
                        [x0, y0, 0.0],
                        [x0, y1, 0.0],
                        [x0, y1, thick],
                        [x0, y0, thick],
                    ],
                    [-1.0, 0.0, 0.0],
                );
            }
            if !filled(i, j + 1) {
                quad(
                    &mut m,
                    [
                        [x0, y1, 0.0],
                        [x1, y1, 0.0],
                        [x1, y1, thick],
                        [x0, y1, thick],
                    ],
                    [0.0, 1.0, 0.0],
                );
            }
            if !filled(i, j - 1) {
                quad(
                    &mut m,
                    [
                        [x0, y0, 0.0],
                        [x1, y0, 0.0],
                        [x1, y0, thick],
                        [x0, y0, thick],
                    ],
                    [0.0, -1.0, 0.0],
                );
            }
        }
    }
    m
}

/// A 160 × 120 × 10 mm plate with three holes and a notch at asymmetric places, centred on the
/// origin in x and y.
pub fn plate_with_holes() -> Mesh {
    let cell = 0.005;
    let (nx, ny) = (32usize, 24usize);
    let mut cells = vec![vec![true; nx]; ny];
    let mut cut = |i0: usize, i1: usize, j0: usize, j1: usize| {
        for row in cells.iter_mut().take(j1).skip(j0) {
            for c in row.iter_mut().take(i1).skip(i0) {
                *c = false;
            }
        }
    };
    cut(4, 9, 4, 9); // 25 mm square hole
    cut(20, 23, 15, 18); // 15 mm hole
    cut(14, 26, 5, 7); // slot
    cut(0, 3, 18, 24); // corner notch
    let m = extrude(&cells, cell, 0.01);
    m.transformed(&Isometry3::translation(-0.08, -0.06, 0.0))
}

/// A curved panel: a cylindrical shell section (radius 0.3 m, ±0.35 rad, 150 mm tall along x,
/// 5 mm thick), convex side up. It is symmetric under a half turn about z: see
/// [`curved_panel_symmetries`].
pub fn curved_panel() -> Mesh {
    let (r_out, thick, half_angle, len): (f64, f64, f64, f64) = (0.3, 0.005, 0.35, 0.15);
    let (na, nl) = (40usize, 12usize);
    let mut m = Mesh::default();
    // Cylinder axis along x at z = -r_out + height, so the top of the outer surface is at z = h.
    let h = r_out - (r_out) * half_angle.cos() + thick;
    let zc = h - r_out;
    let pt = |r: f64, a: f64, x: f64| [x, r * a.sin(), zc + r * a.cos()];
    for ia in 0..na {
        let a0 = -half_angle + 2.0 * half_angle * ia as f64 / na as f64;
        let a1 = -half_angle + 2.0 * half_angle * (ia + 1) as f64 / na as f64;
        let am = 0.5 * (a0 + a1);
        for il in 0..nl {
            let x0 = -len / 2.0 + len * il as f64 / nl as f64;
            let x1 = -len / 2.0 + len * (il + 1) as f64 / nl as f64;
            let out = [0.0, am.sin(), am.cos()];
            quad(
                &mut m,
                [
                    pt(r_out, a0, x0),
                    pt(r_out, a1, x0),
                    pt(r_out, a1, x1),
                    pt(r_out, a0, x1),
                ],
                out,
            );
            let r_in = r_out - thick;
            quad(
                &mut m,
                [
                    pt(r_in, a0, x0),
                    pt(r_in, a1, x0),
                    pt(r_in, a1, x1),
                    pt(r_in, a0, x1),
                ],
                out.map(|v| -v),
            );
        }
        // End caps at x = ±len/2.
        let r_in = r_out - thick;
        for (x, s) in [(-len / 2.0, -1.0), (len / 2.0, 1.0)] {
            quad(
                &mut m,
                [
                    pt(r_in, a0, x),
                    pt(r_out, a0, x),
                    pt(r_out, a1, x),
                    pt(r_in, a1, x),
                ],
                [s, 0.0, 0.0],
            );
        }
    }
    // Long edges at ±half_angle.
    let r_in = r_out - thick;
    for il in 0..nl {
        let x0 = -len / 2.0 + len * il as f64 / nl as f64;
        let x1 = -len / 2.0 + len * (il + 1) as f64 / nl as f64;
        for s in [-1.0f64, 1.0] {
            let a = s * half_angle;
            // Outward: along the tangent of the arc, away from the panel.
            let out = [0.0, s * a.cos(), -s * a.sin()];
            quad(
                &mut m,
                [
                    pt(r_in, a, x0),
                    pt(r_out, a, x0),
                    pt(r_out, a, x1),
                    pt(r_in, a, x1),
                ],
                out,
            );
        }
    }
    m
}

/// The proper symmetries of [`curved_panel`]: identity and a half turn about z (T_part_part).
pub fn curved_panel_symmetries() -> Vec<Isometry3<f64>> {
    vec![
        Isometry3::identity(),
        Isometry3::rotation(Vector3::z() * std::f64::consts::PI),
    ]
}

/// Render `mesh` (already in the camera frame: x right, y down, z forward) into an ordered
/// width × height cloud; pixels that see nothing are NaN. Pinhole model (distortion ignored).
pub fn render(mesh: &Mesh, k: &Intrinsics, width: usize, height: usize) -> PointCloud {
    let mut depth = vec![f64::INFINITY; width * height];
    let mut points = vec![[f32::NAN; 3]; width * height];
    for t in &mesh.triangles {
        let v = t.map(|i| Vector3::from(mesh.vertices[i as usize]));
        if v.iter().any(|p| p.z <= 1e-4) {
            continue;
        }
        let n = (v[1] - v[0]).cross(&(v[2] - v[0]));
        if n.norm() < 1e-18 {
            continue;
        }
        let uv: Vec<[f64; 2]> = v
            .iter()
            .map(|p| [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy])
            .collect();
        let umin = uv
            .iter()
            .map(|p| p[0])
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0) as i64;
        let umax = uv
            .iter()
            .map(|p| p[0])
            .fold(f64::NEG_INFINITY, f64::max)
            .floor()
            .min(width as f64 - 1.0) as i64;
        let vmin = uv
            .iter()
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0) as i64;
        let vmax = uv
            .iter()
            .map(|p| p[1])
            .fold(f64::NEG_INFINITY, f64::max)
            .floor()
            .min(height as f64 - 1.0) as i64;
        let edge = |a: [f64; 2], b: [f64; 2], p: [f64; 2]| {
            (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        };
        let area = edge(uv[0], uv[1], uv[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let nv0 = n.dot(&v[0]);
        for y in vmin..=vmax {
            for x in umin..=umax {
                let p = [x as f64, y as f64];
                let w0 = edge(uv[1], uv[2], p) / area;
                let w1 = edge(uv[2], uv[0], p) / area;
                let w2 = edge(uv[0], uv[1], p) / area;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let d = Vector3::new((p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy, 1.0);
                let s = nv0 / n.dot(&d);
                let idx = y as usize * width + x as usize;
                if s > 0.0 && s < depth[idx] {
                    depth[idx] = s;
                    let q = d * s;
                    points[idx] = [q.x as f32, q.y as f32, q.z as f32];
                }
            }
        }
    }
    PointCloud {
        points,
        normals: None,
        colors: None,
        width,
        height,
        frame: "camera".into(),
    }
}

/// Standard normal sample (Box-Muller).
pub fn gaussian<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Scene options for [`scene`].
#[derive(Clone, Debug)]
pub struct SceneOptions {
    pub intrinsics: Intrinsics,
    pub width: usize,
    pub height: usize,
    /// Depth noise σ along each pixel's ray (m).
    pub noise: f64,
    /// Fraction of valid pixels replaced by uniform outliers in the view frustum.
    pub outliers: f64,
    /// Number of random clutter boxes on the table.
    pub clutter: usize,
    /// Whether to render the table plane (z = 0 of the `table` frame).
    pub table: bool,
    pub seed: u64,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions {
            intrinsics: Intrinsics::pinhole(600.0, 600.0, 319.5, 239.5),
            width: 640,
            height: 480,
            noise: 0.0,
            outliers: 0.0,
            clutter: 0,
            table: true,
            seed: 1,
        }
    }
}

/// A camera 0.6 m above a table looking straight down (T_camera_table).
pub fn camera_above_table(height: f64) -> Isometry3<f64> {
    // Camera z points down (−table z), camera x along table x, camera y along −table y.
    let r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    Isometry3::from_parts(Translation3::new(0.0, 0.0, height), r).inverse()
}

/// A camera `distance` from the table origin, tilted `tilt` (rad) from straight down, from the
/// side at `azimuth` (rad, about table z from +x), looking at the origin (T_camera_table;
/// OpenCV camera frame).
pub fn camera_oblique(distance: f64, tilt: f64, azimuth: f64) -> Isometry3<f64> {
    let eye = Point3::new(
        distance * tilt.sin() * azimuth.cos(),
        distance * tilt.sin() * azimuth.sin(),
        distance * tilt.cos(),
    );
    let t_table_camera =
        Isometry3::face_towards(&eye, &Point3::origin(), &Vector3::new(0.0, -1.0, 0.0));
    t_table_camera.inverse()
}

/// Render the parts (each mesh with its T_camera_part) on the table (T_camera_table) with
/// clutter, noise and outliers. Returns an ordered cloud in the `camera` frame.
pub fn scene(
    parts: &[(&Mesh, Isometry3<f64>)],
    t_camera_table: &Isometry3<f64>,
    o: &SceneOptions,
) -> PointCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let mut world = Mesh::default();
    for (m, t_camera_part) in parts {
        world.append(&m.transformed(t_camera_part));
    }
    if o.table {
        world.append(&box_mesh([-0.5, -0.5, -0.02], [0.5, 0.5, 0.0]).transformed(t_camera_table));
    }
    for _ in 0..o.clutter {
        let s = [
            rng.random_range(0.01..0.04),
            rng.random_range(0.01..0.04),
            rng.random_range(0.005..0.03),
        ];
        let c = [rng.random_range(-0.25..0.25), rng.random_range(-0.2..0.2)];
        let yaw = rng.random_range(0.0..std::f64::consts::TAU);
        let t_table_box = Isometry3::new(Vector3::new(c[0], c[1], 0.0), Vector3::z() * yaw);
        let b = box_mesh([-s[0], -s[1], 0.0], [s[0], s[1], s[2]]);
        world.append(&b.transformed(&(t_camera_table * t_table_box)));
    }
    let mut cloud = render(&world, &o.intrinsics, o.width, o.height);
    for p in cloud.points.iter_mut() {
        if !p[2].is_finite() {
            continue;
        }
        if o.outliers > 0.0 && rng.random::<f64>() < o.outliers {
            let z = rng.random_range(0.2..1.0);
            let d = Vector3::new(p[0] as f64 / p[2] as f64, p[1] as f64 / p[2] as f64, 1.0) * z;
            *p = [d.x as f32, d.y as f32, d.z as f32];
        } else if o.noise > 0.0 {
            let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let q = v + v.normalize() * (o.noise * gaussian(&mut rng));
            *p = [q.x as f32, q.y as f32, q.z as f32];
        }
    }
    cloud
}

/// A random rigid perturbation with translation of length `max_t` (m) times u ∈ [0.5, 1] and
/// rotation angle `max_r` (rad) times u' ∈ [0.5, 1], about random axes.
pub fn perturbation(rng: &mut impl Rng, max_t: f64, max_r: f64) -> Isometry3<f64> {
    let t = unit_vector(rng) * max_t * rng.random_range(0.5..=1.0);
    let r = unit_vector(rng) * max_r * rng.random_range(0.5..=1.0);
    Isometry3::new(t, r)
}

/// A uniformly distributed random unit vector.
pub fn unit_vector<R: Rng + ?Sized>(rng: &mut R) -> Vector3<f64> {
    let v = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng));
    v.try_normalize(1e-12).unwrap_or_else(Vector3::x)
}

/// Map a point with an isometry, f32 in and out.
pub fn apply(t: &Isometry3<f64>, p: &[f32; 3]) -> [f32; 3] {
    let q = t * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    [q.x as f32, q.y as f32, q.z as f32]
}
