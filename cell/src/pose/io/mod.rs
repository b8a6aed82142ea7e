//! Point-cloud and mesh files: PLY ([`ply`]), PCD ([`pcd`]); STL and OBJ meshes via
//! `programs::mesh`. Every error names the file and what is wrong (and the line or byte where
//! that is known).

pub mod lzf;
pub mod pcd;
pub mod ply;

use super::mesh::Mesh;
use cell_types::PointCloud;
use std::path::Path;

/// A file that could not be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct IoError {
    pub path: String,
    pub msg: String,
}

impl IoError {
    pub fn new(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        IoError {
            path: path.as_ref().display().to_string(),
            msg: msg.into(),
        }
    }
}

fn ext(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Read a point cloud from a `.ply` or `.pcd` file (by extension).
pub fn read_cloud(path: impl AsRef<Path>) -> Result<PointCloud, IoError> {
    let path = path.as_ref();
    match ext(path).as_str() {
        "ply" => Ok(ply::read(path)?.cloud),
        "pcd" => pcd::read(path),
        e => Err(IoError::new(
            path,
            format!("unknown point-cloud extension `.{e}` (expected .ply or .pcd)"),
        )),
    }
}

/// Write a point cloud as `.ply` (binary little-endian) or `.pcd` (binary), by extension.
pub fn write_cloud(path: impl AsRef<Path>, cloud: &PointCloud) -> Result<(), IoError> {
    let path = path.as_ref();
    match ext(path).as_str() {
        "ply" => ply::write(path, cloud, None, ply::Format::BinaryLittleEndian),
        "pcd" => pcd::write(path, cloud, pcd::DataKind::Binary),
        e => Err(IoError::new(
            path,
            format!("unknown point-cloud extension `.{e}` (expected .ply or .pcd)"),
        )),
    }
}

/// Read a triangle mesh: `.ply` with faces here, `.stl`/`.obj` through `programs::mesh`.
/// `scale` multiplies every coordinate (e.g. 0.001 for a CAD file in millimetres).
pub fn read_mesh(path: impl AsRef<Path>, scale: f64) -> Result<Mesh, IoError> {
    let path = path.as_ref();
    let mut mesh = match ext(path).as_str() {
        "ply" => {
            let d = ply::read(path)?;
            if d.faces.is_empty() {
                return Err(IoError::new(
                    path,
                    "PLY file has no faces (it is a point cloud, not a mesh)",
                ));
            }
            Mesh {
                vertices: d
                    .cloud
                    .points
                    .iter()
                    .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
                    .collect(),
                triangles: d.faces,
            }
        }
        "stl" | "obj" => read_mesh_programs(path)?,
        "dae" => read_mesh_programs(path)?,
        e => {
            return Err(IoError::new(
                path,
                format!("unknown mesh extension `.{e}` (expected .ply, .stl, .obj or .dae)"),
            ))
        }
    };
    for v in &mut mesh.vertices {
        for c in v.iter_mut() {
            *c *= scale;
        }
    }
    mesh.check().map_err(|m| IoError::new(path, m))?;
    Ok(mesh)
}

/// STL/OBJ (and COLLADA) through `programs::mesh::load_mesh`; its errors already name the file.
fn read_mesh_programs(path: &Path) -> Result<Mesh, IoError> {
    let m = programs::mesh::load_mesh(path, [1.0; 3]).map_err(|e| IoError {
        path: path.display().to_string(),
        msg: e
            .to_string()
            .trim_start_matches(&format!("{}: ", path.display()))
            .to_string(),
    })?;
    Ok(Mesh {
        vertices: m.vertices,
        triangles: m.triangles,
    })
}
