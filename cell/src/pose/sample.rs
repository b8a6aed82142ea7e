//! Area-weighted uniform sampling of a mesh surface, with the triangle normals.
//!
//! Each sample picks a triangle with probability proportional to its area, then a uniformly
//! distributed point in it (`p = (1-√r1)·a + √r1(1-r2)·b + √r1·r2·c`). The generator is seeded,
//! so the same mesh, count and seed always give the same cloud.

use super::mesh::Mesh;
use cell_types::PointCloud;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Why a mesh could not be sampled.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SampleError {
    #[error("mesh has no triangles with positive area")]
    NoArea,
    #[error("invalid mesh: {0}")]
    Invalid(String),
}

/// `n` points uniformly distributed over the surface of `mesh`, with unit normals, in frame
/// `frame` (the mesh's frame, usually `part`).
pub fn sample_surface(
    mesh: &Mesh,
    n: usize,
    seed: u64,
    frame: &str,
) -> Result<PointCloud, SampleError> {
    mesh.check().map_err(SampleError::Invalid)?;
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for i in 0..mesh.triangles.len() {
        total += mesh.triangle_area(i);
        cumulative.push(total);
    }
    if total.is_nan() || total <= 0.0 {
        return Err(SampleError::NoArea);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(n);
    for _ in 0..n {
        let x = rng.random::<f64>() * total;
        let i = cumulative
            .partition_point(|&c| c <= x)
            .min(cumulative.len() - 1);
        let t = mesh.triangles[i];
        let [a, b, c] = t.map(|k| nalgebra::Vector3::from(mesh.vertices[k as usize]));
        let s = rng.random::<f64>().sqrt();
        let r2 = rng.random::<f64>();
        let p = a * (1.0 - s) + b * (s * (1.0 - r2)) + c * (s * r2);
        let nrm = mesh.triangle_normal(i);
        points.push([p.x as f32, p.y as f32, p.z as f32]);
        normals.push([nrm.x as f32, nrm.y as f32, nrm.z as f32]);
    }
    let mut cloud = PointCloud::unordered(points, frame);
    cloud.normals = Some(normals);
    Ok(cloud)
}

/// Sample with a target mean spacing `spacing` (m) between neighbouring samples: the count is
/// area / spacing², capped at `max_points`.
pub fn sample_surface_spacing(
    mesh: &Mesh,
    spacing: f64,
    max_points: usize,
    seed: u64,
    frame: &str,
) -> Result<PointCloud, SampleError> {
    let n = ((mesh.area() / (spacing * spacing)).ceil() as usize).clamp(1, max_points.max(1));
    sample_surface(mesh, n, seed, frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_square_and_big_triangle() -> Mesh {
        // A 1×1 square (two triangles, z = 0) and a 2×2 right triangle (area 2, z = 1).
        Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [2.0, 0.0, 1.0],
                [0.0, 2.0, 1.0],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]],
        }
    }

    #[test]
    fn samples_are_on_the_surface_and_area_weighted() {
        let m = unit_square_and_big_triangle();
        let c = sample_surface(&m, 30_000, 7, "part").unwrap();
        let on_square = c.points.iter().filter(|p| p[2] == 0.0).count();
        // Expected fraction 1/3; binomial σ ≈ 0.0027, allow 5σ.
        let f = on_square as f64 / 30_000.0;
        assert!((f - 1.0 / 3.0).abs() < 0.014, "fraction {f}");
        for (p, n) in c.points.iter().zip(c.normals.as_ref().unwrap()) {
            if p[2] == 0.0 {
                assert!((0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1]));
            } else {
                assert_eq!(p[2], 1.0);
                assert!(p[0] >= 0.0 && p[1] >= 0.0 && p[0] + p[1] <= 2.0 + 1e-6);
            }
            assert_eq!(*n, [0.0, 0.0, 1.0]);
        }
        // Uniform in the square: mean x ≈ 0.5.
        let mx: f64 = c
            .points
            .iter()
            .filter(|p| p[2] == 0.0)
            .map(|p| p[0] as f64)
            .sum::<f64>()
            / on_square as f64;
        assert!((mx - 0.5).abs() < 0.01, "mean x {mx}");
        // Seeded: same seed, same cloud.
        assert_eq!(c, sample_surface(&m, 30_000, 7, "part").unwrap());
    }

    #[test]
    fn degenerate_meshes_are_errors() {
        let flat = Mesh {
            vertices: vec![[0.0; 3]; 3],
            triangles: vec![[0, 1, 2]],
        };
        assert_eq!(
            sample_surface(&flat, 10, 1, "part"),
            Err(SampleError::NoArea)
        );
        let bad = Mesh {
            vertices: vec![[0.0; 3]; 3],
            triangles: vec![[0, 1, 5]],
        };
        assert!(matches!(
            sample_surface(&bad, 10, 1, "part"),
            Err(SampleError::Invalid(_))
        ));
    }
}
