//! Point-cloud files: PLY ([`ply`], also the vertices and faces of a mesh) and PCD ([`pcd`],
//! with PCL's LZF for `binary_compressed`, [`lzf`]). One reader and writer for every crate: the
//! sensor recorder and replay here, the pose pipeline's models and scenes in `cell`. Every error
//! names the file and what is wrong (and the line or byte where that is known).

pub mod lzf;
pub mod pcd;
pub mod ply;

use cell_types::PointCloud;
use std::path::Path;

/// The frame a file's cloud is in when the file does not say (`# frame …` / `comment frame …`).
const DEFAULT_FRAME: &str = "camera";

/// The frame name a writer records for `cloud`: its own, or [`DEFAULT_FRAME`] when unnamed.
fn frame_name(cloud: &PointCloud) -> &str {
    if cloud.frame.is_empty() {
        DEFAULT_FRAME
    } else {
        &cloud.frame
    }
}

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

/// Reads `path` and parses its bytes with `parse`, naming the file in either error.
fn parse_file<T>(
    path: &Path,
    parse: impl FnOnce(&[u8]) -> Result<T, String>,
) -> Result<T, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::new(path, format!("cannot read: {e}")))?;
    parse(&bytes).map_err(|m| IoError::new(path, m))
}

/// Writes the bytes an encoder made to `path`, naming the file in either error.
fn write_file(path: &Path, encoded: Result<Vec<u8>, String>) -> Result<(), IoError> {
    let bytes = encoded.map_err(|m| IoError::new(path, m))?;
    std::fs::write(path, bytes).map_err(|e| IoError::new(path, format!("cannot write: {e}")))
}

/// The file's extension, lower case (empty when it has none).
pub fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Read a point cloud from a `.ply` or `.pcd` file (by extension).
pub fn read_cloud(path: impl AsRef<Path>) -> Result<PointCloud, IoError> {
    let path = path.as_ref();
    match extension(path).as_str() {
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
    match extension(path).as_str() {
        "ply" => ply::write(path, cloud, None, ply::Format::BinaryLittleEndian),
        "pcd" => pcd::write(path, cloud, pcd::DataKind::Binary),
        e => Err(IoError::new(
            path,
            format!("unknown point-cloud extension `.{e}` (expected .ply or .pcd)"),
        )),
    }
}
