//! Triangle meshes and their file formats (STL, OBJ, COLLADA).
//!
//! [`load_mesh`] picks the reader by the file extension (case-insensitive): `.stl` (binary or
//! ASCII), `.obj`, `.dae`. Every error names the file and what is wrong with it. Vertices are in
//! metres in the mesh file's own frame (COLLADA `unit` and `up_axis` are applied, so a `.dae`
//! comes out in metres with z up), multiplied by the per-axis `scale` (URDF `<mesh scale>`).

mod dae;
mod obj;
mod stl;

use nalgebra::{Isometry3, Matrix4, Point3};
use std::path::{Path, PathBuf};

/// An indexed triangle mesh. Triangles are counter-clockwise seen from outside for closed meshes
/// (so [`TriMesh::volume`] is positive).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// Why a mesh file could not be loaded. The display form starts with the file path.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("{}: cannot read mesh file: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
}

impl MeshError {
    pub(crate) fn format(path: &Path, message: impl Into<String>) -> MeshError {
        MeshError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            MeshError::Io { path, .. } | MeshError::Format { path, .. } => path,
        }
    }
}

/// Load a mesh file (binary/ASCII STL, OBJ, COLLADA `.dae`, chosen by extension) and multiply
/// every vertex by `scale` per axis. A negative scale (mirroring) flips the triangle winding so
/// that closed meshes stay outward-oriented.
pub fn load_mesh(path: &Path, scale: [f64; 3]) -> Result<TriMesh, MeshError> {
    if scale.iter().any(|s| !s.is_finite() || *s == 0.0) {
        return Err(MeshError::format(
            path,
            format!("invalid mesh scale {scale:?}: every factor must be finite and non-zero"),
        ));
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    let read = || {
        std::fs::read(path).map_err(|source| MeshError::Io {
            path: path.to_path_buf(),
            source,
        })
    };
    let mesh = match ext.as_deref() {
        Some("stl") => stl::parse(path, &read()?)?,
        Some("obj") => obj::parse(path, &read()?)?,
        Some("dae") => dae::parse(path, &read()?)?,
        Some(other) => {
            return Err(MeshError::format(
                path,
                format!("unsupported mesh format `.{other}` (supported: .stl, .obj, .dae)"),
            ))
        }
        None => {
            return Err(MeshError::format(
                path,
                "mesh file has no extension (supported: .stl, .obj, .dae)",
            ))
        }
    };
    let mut mesh = mesh;
    if scale != [1.0, 1.0, 1.0] {
        mesh = mesh.scaled(scale);
    }
    mesh.validate(path)?;
    Ok(mesh)
}

impl TriMesh {
    /// The axis-aligned box between `lo` and `hi`: 8 corners (corner i has x from bit 0, y from
    /// bit 1, z from bit 2: `lo` where the bit is 0, `hi` where it is 1) and 12 outward,
    /// counter-clockwise triangles.
    pub fn cuboid(lo: [f64; 3], hi: [f64; 3]) -> TriMesh {
        let vertices = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { lo[0] } else { hi[0] },
                    if i & 2 == 0 { lo[1] } else { hi[1] },
                    if i & 4 == 0 { lo[2] } else { hi[2] },
                ]
            })
            .collect();
        let triangles = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        TriMesh {
            vertices,
            triangles,
        }
    }

    /// Check that every vertex is finite and every index refers to a vertex, and that there is
    /// at least one triangle.
    pub fn validate(&self, path: &Path) -> Result<(), MeshError> {
        if let Some((i, v)) = self
            .vertices
            .iter()
            .enumerate()
            .find(|(_, v)| v.iter().any(|c| !c.is_finite()))
        {
            return Err(MeshError::format(
                path,
                format!("vertex {i} is not finite: {v:?}"),
            ));
        }
        let n = self.vertices.len();
        if let Some((i, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&k| k as usize >= n))
        {
            return Err(MeshError::format(
                path,
                format!(
                    "triangle {i} has vertex index out of range: {t:?} (mesh has {n} vertices)"
                ),
            ));
        }
        if self.triangles.is_empty() {
            return Err(MeshError::format(path, "mesh contains no triangles"));
        }
        Ok(())
    }

    /// Axis-aligned bounding box `(min, max)`; `None` for a mesh without vertices.
    pub fn aabb(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.vertices.first()?;
        let (mut lo, mut hi) = (first, first);
        for v in &self.vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        Some((lo, hi))
    }

    fn corners(&self, t: &[u32; 3]) -> [Point3<f64>; 3] {
        t.map(|i| Point3::from(self.vertices[i as usize]))
    }

    /// Signed volume enclosed by the mesh (divergence theorem); meaningful for closed meshes,
    /// positive when triangles are counter-clockwise seen from outside.
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t);
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
    }

    /// Total triangle area.
    pub fn surface_area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t);
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .sum()
    }

    /// Append `other`'s vertices and triangles (indices re-based).
    pub fn merge(&mut self, other: &TriMesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// The mesh with every vertex mapped by `T_a_mesh` (the result is in frame `a`).
    pub fn transformed(&self, t_a_mesh: &Isometry3<f64>) -> TriMesh {
        TriMesh {
            vertices: self
                .vertices
                .iter()
                .map(|v| (t_a_mesh * Point3::from(*v)).coords.into())
                .collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The mesh with every vertex mapped by a general affine 4×4 matrix; the winding is flipped
    /// when the matrix mirrors (negative determinant) so closed meshes stay outward-oriented.
    pub fn transformed_affine(&self, m: &Matrix4<f64>) -> TriMesh {
        let vertices = self
            .vertices
            .iter()
            .map(|v| m.transform_point(&Point3::from(*v)).coords.into())
            .collect();
        let mirror = m.fixed_view::<3, 3>(0, 0).determinant() < 0.0;
        let triangles = if mirror {
            self.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect()
        } else {
            self.triangles.clone()
        };
        TriMesh {
            vertices,
            triangles,
        }
    }

    /// The mesh with every vertex multiplied by `scale` per axis.
    pub fn scaled(&self, scale: [f64; 3]) -> TriMesh {
        self.transformed_affine(&Matrix4::new_nonuniform_scaling(&scale.into()))
    }

    /// Merge vertices with bit-identical coordinates (STL stores every triangle corner
    /// separately) so that shared edges share indices.
    pub fn weld(&mut self) {
        let mut map = std::collections::HashMap::with_capacity(self.vertices.len());
        let mut vertices = Vec::with_capacity(self.vertices.len());
        let remap: Vec<u32> = self
            .vertices
            .iter()
            .map(|v| {
                let key = v.map(|c| if c == 0.0 { 0u64 } else { c.to_bits() });
                *map.entry(key).or_insert_with(|| {
                    vertices.push(*v);
                    (vertices.len() - 1) as u32
                })
            })
            .collect();
        self.vertices = vertices;
        for t in &mut self.triangles {
            *t = t.map(|i| remap.get(i as usize).copied().unwrap_or(i));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_cube() -> TriMesh {
        let v = (0..8)
            .map(|i| [(i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64])
            .collect();
        // Outward CCW faces of the unit cube (vertex i = x + 2y + 4z).
        let t = vec![
            [0, 2, 1],
            [1, 2, 3], // z = 0
            [4, 5, 6],
            [5, 7, 6], // z = 1
            [0, 1, 4],
            [1, 5, 4], // y = 0
            [2, 6, 3],
            [3, 6, 7], // y = 1
            [0, 4, 2],
            [2, 4, 6], // x = 0
            [1, 3, 5],
            [3, 7, 5], // x = 1
        ];
        TriMesh {
            vertices: v,
            triangles: t,
        }
    }

    #[test]
    fn cube_measures() {
        let c = unit_cube();
        assert!((c.volume() - 1.0).abs() < 1e-12);
        assert!((c.surface_area() - 6.0).abs() < 1e-12);
        assert_eq!(c.aabb(), Some(([0.0; 3], [1.0; 3])));
        let s = c.scaled([2.0, 3.0, -4.0]);
        assert!(
            (s.volume() - 24.0).abs() < 1e-12,
            "mirrored scale keeps the volume positive"
        );
        let mut m = c.clone();
        m.merge(&c.transformed(&Isometry3::translation(5.0, 0.0, 0.0)));
        assert!((m.volume() - 2.0).abs() < 1e-12);
        assert_eq!(m.aabb(), Some(([0.0; 3], [6.0, 1.0, 1.0])));
    }
}
