//! Wavefront OBJ via `tobj` (polygons triangulated, all objects merged, materials ignored).

use super::{MeshError, TriMesh};
use std::path::Path;

pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let mut reader = std::io::BufReader::new(bytes);
    let (models, _materials) =
        tobj::load_obj_buf(&mut reader, &opts, |_| Err(tobj::LoadError::OpenFileFailed))
            .map_err(|e| MeshError::format(path, format!("invalid OBJ: {e}")))?;
    let mut mesh = TriMesh::default();
    for model in &models {
        let m = &model.mesh;
        if !m.positions.len().is_multiple_of(3) {
            return Err(MeshError::format(
                path,
                format!("object `{}`: positions not in triples", model.name),
            ));
        }
        let part = TriMesh {
            vertices: m
                .positions
                .chunks_exact(3)
                .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
                .collect(),
            triangles: m
                .indices
                .chunks_exact(3)
                .map(|t| [t[0], t[1], t[2]])
                .collect(),
        };
        let n = part.vertices.len();
        if let Some(t) = part
            .triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= n))
        {
            return Err(MeshError::format(
                path,
                format!(
                    "object `{}`: face refers to vertex {} but there are only {n}",
                    model.name,
                    t.iter().max().map_or(0, |i| i + 1)
                ),
            ));
        }
        mesh.merge(&part);
    }
    Ok(mesh)
}
