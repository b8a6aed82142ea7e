//! STL, binary and ASCII. Binary files are told apart by their size (84 + 50·n bytes for the
//! triangle count n in the header), so binary files whose 80-byte header begins with `solid`
//! still load as binary.

use super::{MeshError, TriMesh};
use std::path::Path;

pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let binary_len = (bytes.len() >= 84).then(|| {
        84u64 + 50 * u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64
    });
    // ASCII: starts with `solid`, the size is not that of a binary file, and the first bytes
    // are text (binary triangle data always has control bytes in it).
    let head = &bytes[..bytes.len().min(1024)];
    let is_text = head
        .iter()
        .all(|&b| b == b'\n' || b == b'\r' || b == b'\t' || b >= 0x20);
    let looks_ascii = String::from_utf8_lossy(&head[..head.len().min(80)])
        .trim_start()
        .starts_with("solid")
        && binary_len != Some(bytes.len() as u64)
        && is_text;
    let mut mesh = if looks_ascii {
        parse_ascii(path, bytes)?
    } else {
        parse_binary(path, bytes, binary_len)?
    };
    mesh.weld();
    Ok(mesh)
}

fn parse_binary(path: &Path, bytes: &[u8], expected: Option<u64>) -> Result<TriMesh, MeshError> {
    let Some(expected) = expected else {
        return Err(MeshError::format(
            path,
            format!(
                "not an STL file: {} bytes is too short for a binary STL (at least 84) and it does not start with `solid`",
                bytes.len()
            ),
        ));
    };
    let n = (expected - 84) / 50;
    if (bytes.len() as u64) < expected {
        return Err(MeshError::format(
            path,
            format!(
                "truncated binary STL: the header says {n} triangles ({expected} bytes) but the file has {} bytes",
                bytes.len()
            ),
        ));
    }
    let mut cursor = std::io::Cursor::new(&bytes[..expected as usize]);
    let indexed = stl_io::read_stl(&mut cursor)
        .map_err(|e| MeshError::format(path, format!("invalid binary STL: {e}")))?;
    let vertices = indexed
        .vertices
        .iter()
        .map(|v| [v[0] as f64, v[1] as f64, v[2] as f64])
        .collect();
    let triangles = indexed
        .faces
        .iter()
        .map(|f| f.vertices.map(|i| i as u32))
        .collect();
    Ok(TriMesh {
        vertices,
        triangles,
    })
}

/// ASCII STL: `solid [name]`, then `facet normal nx ny nz` / `outer loop` / 3 × `vertex x y z` /
/// `endloop` / `endfacet`, then `endsolid`. Errors give the line number.
fn parse_ascii(path: &Path, bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| MeshError::format(path, format!("ASCII STL is not valid UTF-8 ({e})")))?;
    let mut mesh = TriMesh::default();
    let mut corner: Vec<[f64; 3]> = Vec::with_capacity(3);
    let mut in_loop = false;
    let mut ended = false;
    let mut seen_solid = false;
    for (lineno, line) in text.lines().enumerate() {
        let lineno = lineno + 1;
        let err = |m: String| MeshError::format(path, format!("line {lineno}: {m}"));
        let mut words = line.split_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        match keyword {
            "solid" if !seen_solid => seen_solid = true,
            "facet" | "endfacet" if !in_loop => {}
            "outer" => {
                if in_loop {
                    return Err(err("`outer loop` inside another loop".into()));
                }
                in_loop = true;
                corner.clear();
            }
            "vertex" => {
                if !in_loop {
                    return Err(err("`vertex` outside `outer loop`".into()));
                }
                let mut v = [0.0; 3];
                for (k, c) in v.iter_mut().enumerate() {
                    let w = words
                        .next()
                        .ok_or_else(|| err(format!("vertex has {k} coordinates, expected 3")))?;
                    *c = w
                        .parse::<f64>()
                        .map_err(|_| err(format!("bad vertex coordinate `{w}`")))?;
                    if !c.is_finite() {
                        return Err(err(format!("vertex coordinate `{w}` is not finite")));
                    }
                }
                corner.push(v);
            }
            "endloop" => {
                if !in_loop {
                    return Err(err("`endloop` without `outer loop`".into()));
                }
                if corner.len() < 3 {
                    return Err(err(format!(
                        "facet has {} vertices, expected 3",
                        corner.len()
                    )));
                }
                // Fan-triangulate the (rare) polygon facets.
                let base = mesh.vertices.len() as u32;
                mesh.vertices.extend_from_slice(&corner);
                for k in 1..corner.len() as u32 - 1 {
                    mesh.triangles.push([base, base + k, base + k + 1]);
                }
                in_loop = false;
            }
            "endsolid" => {
                ended = true;
                break;
            }
            other => return Err(err(format!("unexpected `{other}` in ASCII STL"))),
        }
    }
    if in_loop {
        return Err(MeshError::format(
            path,
            "ASCII STL ends inside a facet (truncated file?)",
        ));
    }
    if !ended {
        return Err(MeshError::format(
            path,
            "ASCII STL has no `endsolid` (truncated file?)",
        ));
    }
    Ok(mesh)
}
