//! Point-cloud and mesh files. The cloud formats (PLY, PCD) are `drivers::cloud_file`, shared
//! with the sensor recorder and replay, and re-exported here; meshes are read from PLY faces
//! here and from STL, OBJ and COLLADA through `programs::mesh`. Every error names the file and
//! what is wrong (and the line or byte where that is known).

pub use drivers::cloud_file::{lzf, pcd, ply, read_cloud, write_cloud, IoError};

use drivers::cloud_file::extension;

use super::mesh::Mesh;
use std::path::Path;

/// Read a triangle mesh: `.ply` with faces here, `.stl`/`.obj` through `programs::mesh`.
/// `scale` multiplies every coordinate (e.g. 0.001 for a CAD file in millimetres).
pub fn read_mesh(path: impl AsRef<Path>, scale: f64) -> Result<Mesh, IoError> {
    let path = path.as_ref();
    let mut mesh = match extension(path).as_str() {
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
