//! Primitive shapes (box, cylinder along z, sphere) as closed, outward-oriented triangle meshes,
//! centred on their frame's origin like URDF and `cell.toml` primitives.

use programs::mesh::TriMesh;

/// Axis-aligned box between `lo` and `hi`.
pub fn cuboid_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriMesh {
    TriMesh::cuboid(lo, hi)
}

/// Box of full side lengths `size`, centred.
pub fn box_mesh(size: [f64; 3]) -> TriMesh {
    let h = size.map(|s| s / 2.0);
    cuboid_mesh([-h[0], -h[1], -h[2]], h)
}

/// Cylinder along z, centred, `n` sides.
pub fn cylinder_mesh(radius: f64, length: f64, n: usize) -> TriMesh {
    let mut m = TriMesh::default();
    let h = length / 2.0;
    for z in [-h, h] {
        for i in 0..n {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            m.vertices.push([radius * a.cos(), radius * a.sin(), z]);
        }
    }
    let (bot, top) = (2 * n as u32, 2 * n as u32 + 1);
    m.vertices.push([0.0, 0.0, -h]);
    m.vertices.push([0.0, 0.0, h]);
    for i in 0..n as u32 {
        let j = (i + 1) % n as u32;
        let n = n as u32;
        m.triangles.push([i, j, n + j]);
        m.triangles.push([i, n + j, n + i]);
        m.triangles.push([bot, j, i]);
        m.triangles.push([top, n + i, n + j]);
    }
    m
}

/// UV sphere, centred.
pub fn sphere_mesh(radius: f64, nu: usize, nv: usize) -> TriMesh {
    let mut m = TriMesh::default();
    m.vertices.push([0.0, 0.0, -radius]);
    for j in 1..nv {
        let th = std::f64::consts::PI * j as f64 / nv as f64 - std::f64::consts::FRAC_PI_2;
        for i in 0..nu {
            let ph = std::f64::consts::TAU * i as f64 / nu as f64;
            m.vertices.push([
                radius * th.cos() * ph.cos(),
                radius * th.cos() * ph.sin(),
                radius * th.sin(),
            ]);
        }
    }
    m.vertices.push([0.0, 0.0, radius]);
    let top = m.vertices.len() as u32 - 1;
    let ring = |j: usize, i: usize| (1 + (j - 1) * nu + i % nu) as u32;
    for i in 0..nu {
        m.triangles.push([0, ring(1, i + 1), ring(1, i)]);
        m.triangles
            .push([top, ring(nv - 1, i), ring(nv - 1, i + 1)]);
    }
    for j in 1..nv - 1 {
        for i in 0..nu {
            m.triangles
                .push([ring(j, i), ring(j, i + 1), ring(j + 1, i + 1)]);
            m.triangles
                .push([ring(j, i), ring(j + 1, i + 1), ring(j + 1, i)]);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_are_closed_outward_and_of_the_right_volume() {
        for (m, v) in [
            (box_mesh([0.1, 0.2, 0.3]), 0.006),
            (
                cylinder_mesh(0.1, 0.5, 64),
                std::f64::consts::PI * 0.01 * 0.5,
            ),
            (
                sphere_mesh(0.2, 48, 24),
                4.0 / 3.0 * std::f64::consts::PI * 0.008,
            ),
        ] {
            crate::parts::check_closed_oriented(&m).unwrap();
            assert!((m.volume() / v - 1.0).abs() < 0.02, "{} vs {v}", m.volume());
        }
    }
}
