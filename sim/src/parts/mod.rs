//! Parametric CAD parts of the demo cell, as closed, outward-oriented triangle meshes.
//!
//! Every part is generated here from a few numbers; `assets/parts/*.stl` are the committed binary
//! STL exports of exactly these meshes (a test checks that they are equal). Part frames (origin
//! and axes of each mesh) are documented in `docs/parts.md` and on each generator.
//!
//! | name | generator | size (m) |
//! |---|---|---|
//! | `box` | [`feature_box`] | 0.30 × 0.24 × 0.18, chamfers, bosses and pockets on all six sides |
//! | `box_bracket` | [`box_bracket`] | 0.03 × 0.10 × 0.045 angle, a component of the box |
//! | `box_clip` | [`box_clip`] | 0.03 × 0.02 × 0.015 block, a component of the box |
//! | `plate` | [`plate`] | 0.40 × 0.30 × 0.008, five holes, one cut corner, a notch |
//! | `door` | [`door`] | 1.0 wide (arc) × 0.7 tall, curved (R = 2 m), rims and a swage line |
//! | `cart` | [`cart`] | 0.8 × 0.6 deck at 0.70 m on four legs, with a handle |
//! | `table` | [`table`] | 1.2 × 0.8 top at 0.75 m on four legs |

mod builder;
mod shapes;

pub use shapes::{
    box_bracket, box_clip, cart, door, feature_box, plate, table, CART_DECK_HEIGHT,
    TABLE_TOP_HEIGHT,
};

use programs::mesh::TriMesh;
use std::collections::HashMap;
use std::io::Write;

/// Every demo part and fixture with its file stem (`assets/parts/<name>.stl`).
pub fn all() -> Vec<(&'static str, TriMesh)> {
    vec![
        ("box", feature_box()),
        ("box_bracket", box_bracket()),
        ("box_clip", box_clip()),
        ("plate", plate()),
        ("door", door()),
        ("cart", cart()),
        ("table", table()),
    ]
}

/// The part generator of a given name (`box`, `box_bracket`, `box_clip`, `plate`, `door`,
/// `cart`, `table`).
pub fn by_name(name: &str) -> Option<TriMesh> {
    match name {
        "box" => Some(feature_box()),
        "box_bracket" => Some(box_bracket()),
        "box_clip" => Some(box_clip()),
        "plate" => Some(plate()),
        "door" => Some(door()),
        "cart" => Some(cart()),
        "table" => Some(table()),
        _ => None,
    }
}

/// Check that a mesh is closed and consistently oriented: every directed edge occurs exactly
/// once and its reverse exactly once, no triangle is degenerate, and the enclosed volume is
/// positive (normals point outward).
pub fn check_closed_oriented(mesh: &TriMesh) -> Result<(), String> {
    let n = mesh.vertices.len() as u32;
    let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
    for (k, t) in mesh.triangles.iter().enumerate() {
        if t.iter().any(|&i| i >= n) {
            return Err(format!("triangle {k} indexes a vertex past {n}"));
        }
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return Err(format!("triangle {k} repeats a vertex: {t:?}"));
        }
        let p = |i: u32| nalgebra::Vector3::from(mesh.vertices[i as usize]);
        if (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0]))).norm() < 1e-14 {
            return Err(format!("triangle {k} has zero area"));
        }
        for e in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            *edges.entry(e).or_default() += 1;
        }
    }
    for (&(a, b), &count) in &edges {
        if count != 1 {
            return Err(format!(
                "directed edge {a}->{b} occurs {count} times (inconsistent orientation)"
            ));
        }
        if edges.get(&(b, a)) != Some(&1) {
            return Err(format!(
                "edge {a}->{b} has no opposite edge (hole in the surface)"
            ));
        }
    }
    let v = mesh.volume();
    if v <= 0.0 {
        return Err(format!(
            "enclosed volume {v} is not positive (normals point inward)"
        ));
    }
    Ok(())
}

/// Binary STL bytes of a mesh (f32 coordinates, facet normals from the vertex order).
pub fn stl_bytes(mesh: &TriMesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * mesh.triangles.len());
    let mut header = [0u8; 80];
    let title = b"cell sim::parts generated mesh (metres)";
    header[..title.len()].copy_from_slice(title);
    out.extend_from_slice(&header);
    out.extend_from_slice(&(mesh.triangles.len() as u32).to_le_bytes());
    for t in &mesh.triangles {
        let p: Vec<nalgebra::Vector3<f64>> = t
            .iter()
            .map(|&i| nalgebra::Vector3::from(mesh.vertices[i as usize]))
            .collect();
        let nrm = (p[1] - p[0]).cross(&(p[2] - p[0]));
        let nrm = if nrm.norm() > 0.0 {
            nrm.normalize()
        } else {
            nrm
        };
        for c in nrm.iter().chain(p.iter().flat_map(|v| v.iter())) {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}

/// Write a mesh as binary STL.
pub fn write_stl(mesh: &TriMesh, path: &std::path::Path) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(&stl_bytes(mesh))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn every_part_is_closed_and_outward() {
        for (name, mesh) in all() {
            check_closed_oriented(&mesh).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    /// V − E + F of a mesh (2 per closed genus-0 component, 2 − 2g for genus g).
    fn euler_characteristic(m: &TriMesh) -> i64 {
        let mut edges = std::collections::HashSet::new();
        for t in &m.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                edges.insert((a.min(b), a.max(b)));
            }
        }
        m.vertices.len() as i64 - edges.len() as i64 + m.triangles.len() as i64
    }

    /// Distance from `p` to the triangle `abc`.
    fn point_triangle_distance(
        p: Vector3<f64>,
        a: Vector3<f64>,
        b: Vector3<f64>,
        c: Vector3<f64>,
    ) -> f64 {
        let n = (b - a).cross(&(c - a));
        let nn = n.norm_squared();
        // Inside the prism over the triangle: distance to the plane.
        let inside = [(a, b), (b, c), (c, a)]
            .iter()
            .all(|(u, v)| (v - u).cross(&(p - u)).dot(&n) >= 0.0);
        if inside && nn > 0.0 {
            return (p - a).dot(&n).abs() / nn.sqrt();
        }
        [(a, b), (b, c), (c, a)]
            .iter()
            .map(|(u, v)| {
                let d = v - u;
                let t = ((p - u).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                (p - (u + d * t)).norm()
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Largest distance from a vertex of `moved` to the surface of `fixed`.
    fn max_vertex_to_surface(moved: &TriMesh, fixed: &TriMesh) -> f64 {
        let v = |m: &TriMesh, i: u32| Vector3::from(m.vertices[i as usize]);
        moved
            .vertices
            .iter()
            .map(|p| {
                fixed
                    .triangles
                    .iter()
                    .map(|t| {
                        point_triangle_distance(
                            Vector3::from(*p),
                            v(fixed, t[0]),
                            v(fixed, t[1]),
                            v(fixed, t[2]),
                        )
                    })
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn parts_have_their_documented_size_and_topology() {
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        let (lo, hi) = feature_box().aabb().unwrap();
        // Bosses stand out: +x by 0.015, −y by 0.012, +z by 0.02; the bottom is flat.
        assert!(close(lo[0], -0.15) && close(hi[0], 0.165), "{lo:?} {hi:?}");
        assert!(close(lo[1], -0.132) && close(hi[1], 0.12), "{lo:?} {hi:?}");
        assert!(close(lo[2], 0.0) && close(hi[2], 0.20), "{lo:?} {hi:?}");
        assert_eq!(euler_characteristic(&feature_box()), 2);

        let (lo, hi) = plate().aabb().unwrap();
        assert!(
            close(lo[0], -0.2) && close(hi[0], 0.2) && close(lo[1], -0.15) && close(hi[1], 0.15)
        );
        assert!(close(lo[2], 0.0) && close(hi[2], 0.008));
        // Five through holes: genus 5.
        assert_eq!(euler_characteristic(&plate()), 2 - 2 * 5);
        let area = 0.4 * 0.3 - 0.05 * 0.05 / 2.0 - 0.03 * 0.04;
        let holes = std::f64::consts::PI
            * (0.035f64.powi(2) + 0.012f64.powi(2) + 0.02f64.powi(2) + 0.008f64.powi(2))
            + 0.06 * 0.02
            + std::f64::consts::PI * 0.01f64.powi(2);
        // Polygonal circles are slightly smaller than true ones (< 1 % here).
        let v = plate().volume();
        assert!(
            (v / (0.008 * (area - holes)) - 1.0).abs() < 0.01,
            "plate volume {v}"
        );

        let d = door();
        let (lo, hi) = d.aabb().unwrap();
        assert!(close(lo[1], -0.35) && close(hi[1], 0.35));
        // Chord of a 1.0 m arc of radius 2 m (plus the rim thickness at the ends).
        let chord = 2.0 * 2.012 * (0.25f64).sin();
        assert!(
            (hi[0] - lo[0] - chord).abs() < 1e-3,
            "door width {}",
            hi[0] - lo[0]
        );
        assert!(
            hi[2] > 0.012 && hi[2] < 0.013 && (lo[2] + 0.1107).abs() < 1e-3,
            "{lo:?} {hi:?}"
        );
        assert_eq!(euler_characteristic(&d), 2);

        // Cart: deck, shelf, 4 legs, 4 casters, 2 posts, 1 bar; table: top, 4 legs, stretcher.
        assert_eq!(euler_characteristic(&cart()), 2 * 13);
        assert_eq!(euler_characteristic(&table()), 2 * 6);
        assert!(close(cart().aabb().unwrap().1[2], CART_DECK_HEIGHT + 0.27));
        assert!(close(table().aabb().unwrap().1[2], TABLE_TOP_HEIGHT));
    }

    #[test]
    fn the_box_has_no_rotational_symmetry() {
        // The box's sides have different lengths, so only the half turns about the axes through
        // its centre could map it onto itself; each moves some vertex ≥ 1 cm off the surface.
        let m = feature_box();
        let centre = Vector3::new(0.0, 0.0, 0.09);
        for axis in [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()] {
            let r = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::from(centre),
                nalgebra::UnitQuaternion::from_axis_angle(&axis, std::f64::consts::PI),
            ) * nalgebra::Translation3::from(-centre);
            let moved = m.transformed(&r);
            let d = max_vertex_to_surface(&moved, &m);
            assert!(
                d > 0.01,
                "half turn about {axis:?} moves no vertex off the surface ({d})"
            );
        }
        // The identity moves nothing: the measure itself works.
        assert!(max_vertex_to_surface(&m, &m) < 1e-9);
        // The door and plate are not symmetric under the half turn about their normal either.
        for m in [door(), plate()] {
            let r = nalgebra::Isometry3::rotation(Vector3::z() * std::f64::consts::PI);
            assert!(max_vertex_to_surface(&m.transformed(&r), &m) > 0.01);
        }
    }

    #[test]
    fn committed_stl_files_match_the_generators() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/parts");
        for (name, mesh) in all() {
            let bytes = stl_bytes(&mesh);
            let path = dir.join(format!("{name}.stl"));
            if std::env::var_os("CELL_UPDATE_ASSETS").is_some() {
                std::fs::write(&path, &bytes).unwrap();
            }
            let committed = std::fs::read(&path).unwrap_or_else(|e| {
                panic!("{}: {e} (CELL_UPDATE_ASSETS=1 writes it)", path.display())
            });
            assert!(
                committed == bytes,
                "{} differs from sim::parts::{name} (regenerate with CELL_UPDATE_ASSETS=1)",
                path.display()
            );
            // It reads back as the same closed solid.
            let back = programs::mesh::load_mesh(&path, [1.0; 3]).unwrap();
            assert_eq!(back.triangles.len(), mesh.triangles.len());
            assert!((back.volume() / mesh.volume() - 1.0).abs() < 1e-5, "{name}");
        }
    }

    #[test]
    fn checker_rejects_open_and_flipped_meshes() {
        let mut m = feature_box();
        m.triangles.pop();
        assert!(check_closed_oriented(&m)
            .unwrap_err()
            .contains("no opposite"));
        let mut m = plate();
        m.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        assert!(check_closed_oriented(&m).unwrap_err().contains("volume"));
        let mut m = table();
        m.triangles[0].swap(1, 2);
        assert!(check_closed_oriented(&m).is_err());
    }
}
