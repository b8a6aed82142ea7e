//! Triangle meshes as the pose pipeline uses them, and loading them from files.
//!
//! PLY meshes are read here ([`crate::pose::io::ply`]); STL and OBJ go through
//! `programs::mesh` when that lands.

/// A triangle mesh in metres (after any scale applied at load time).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Check that every index is in range and every vertex is finite.
    pub fn check(&self) -> Result<(), String> {
        if let Some((i, v)) = self
            .vertices
            .iter()
            .enumerate()
            .find(|(_, v)| !v.iter().all(|c| c.is_finite()))
        {
            return Err(format!("vertex {i} is not finite: {v:?}"));
        }
        let n = self.vertices.len() as u32;
        if let Some((i, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&k| k >= n))
        {
            return Err(format!("triangle {i} {t:?} indexes past the {n} vertices"));
        }
        Ok(())
    }

    /// Total surface area (m²).
    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| self.triangle_area(i))
            .sum()
    }

    fn corners(&self, i: usize) -> [nalgebra::Vector3<f64>; 3] {
        let t = self.triangles[i];
        t.map(|k| nalgebra::Vector3::from(self.vertices[k as usize]))
    }

    pub fn triangle_area(&self, i: usize) -> f64 {
        let [a, b, c] = self.corners(i);
        0.5 * (b - a).cross(&(c - a)).norm()
    }

    /// Unit normal of triangle `i` by the right-hand rule (counter-clockwise seen from outside).
    pub fn triangle_normal(&self, i: usize) -> nalgebra::Vector3<f64> {
        let [a, b, c] = self.corners(i);
        (b - a)
            .cross(&(c - a))
            .try_normalize(1e-300)
            .unwrap_or_else(nalgebra::Vector3::z)
    }

    /// Axis-aligned bounds (min, max); zeros for an empty mesh.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        if self.vertices.is_empty() {
            return ([0.0; 3], [0.0; 3]);
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in &self.vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        (lo, hi)
    }

    /// Append another mesh (indices shifted).
    pub fn append(&mut self, other: &Mesh) {
        let off = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|k| k + off)));
    }

    /// The mesh with every vertex mapped by `t_a_mesh` (the result is in frame `a`).
    pub fn transformed(&self, t_a_mesh: &nalgebra::Isometry3<f64>) -> Mesh {
        Mesh {
            vertices: self
                .vertices
                .iter()
                .map(|v| {
                    let p = t_a_mesh * nalgebra::Point3::from(*v);
                    [p.x, p.y, p.z]
                })
                .collect(),
            triangles: self.triangles.clone(),
        }
    }
}
