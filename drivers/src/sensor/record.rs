//! Recording any sensor's frames to disk, in the folder layout [`super::replay`] reads back
//! bit for bit:
//!
//! ```text
//! DIR/recording.json   manifest: format, version, one entry per frame
//! DIR/000000.pcd       ordered cloud, PCD v0.7 `DATA binary`: x y z [normal_x normal_y normal_z] [rgb]
//! DIR/000000.png       the frame's image, 8-bit grey or RGB (lossless)
//! ```
//!
//! Each manifest entry holds the capture timestamp (ns since the UNIX epoch), the intrinsics,
//! the camera frame name and the cloud's frame name. PCD binary stores the f32 coordinates
//! as they are (NaN included), so PCL, Open3D and CloudCompare read the clouds too.

use super::{Frame, Sensor, SensorError};
use crate::cloud_file::pcd;
use cell_types::Intrinsics;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, UNIX_EPOCH};

/// File name of the manifest in a recording folder.
pub const MANIFEST: &str = "recording.json";
/// `format` value of the manifest.
pub const FORMAT: &str = "cell-recording";
pub const VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {problem}")]
    Invalid { path: PathBuf, problem: String },
    #[error("recording: capture failed: {0}")]
    Capture(#[from] SensorError),
}

/// The manifest (`recording.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub frames: Vec<FrameEntry>,
}

/// One recorded frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameEntry {
    /// Capture time, nanoseconds since the UNIX epoch.
    pub timestamp_ns: u64,
    /// Cloud file, relative to the folder.
    pub cloud: String,
    /// Image file, relative to the folder.
    pub image: String,
    pub intrinsics: Intrinsics,
    pub camera_frame: String,
    /// Frame the cloud's points are expressed in.
    pub cloud_frame: String,
}

/// Writes frames into a recording folder.
pub struct Recorder {
    dir: PathBuf,
    manifest: Manifest,
}

impl Recorder {
    /// Creates `dir` (and its parents); refuses a folder that already holds a recording, so
    /// nothing is silently overwritten.
    pub fn create(dir: impl Into<PathBuf>) -> Result<Self, RecordError> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(|source| RecordError::Io {
            path: dir.clone(),
            source,
        })?;
        let m = dir.join(MANIFEST);
        if m.exists() {
            return Err(RecordError::Invalid {
                path: m,
                problem: "a recording is already there; choose an empty folder".into(),
            });
        }
        let r = Recorder {
            dir,
            manifest: Manifest {
                format: FORMAT.into(),
                version: VERSION,
                frames: Vec::new(),
            },
        };
        r.write_manifest()?;
        Ok(r)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frames written so far.
    pub fn len(&self) -> usize {
        self.manifest.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.manifest.frames.is_empty()
    }

    /// Appends one frame: its cloud, its image, then the manifest entry.
    pub fn write(&mut self, frame: &Frame) -> Result<(), RecordError> {
        let i = self.manifest.frames.len();
        let invalid = |problem: String| RecordError::Invalid {
            path: self.dir.join(format!("{i:06}")),
            problem,
        };
        frame.check().map_err(&invalid)?;
        let timestamp_ns = frame
            .timestamp
            .duration_since(UNIX_EPOCH)
            .ok()
            .and_then(|d| u64::try_from(d.as_nanos()).ok())
            .ok_or_else(|| invalid("timestamp is before the UNIX epoch or too far after".into()))?;
        let cloud = format!("{i:06}.pcd");
        let image = format!("{i:06}.png");
        let cloud_path = self.dir.join(&cloud);
        let bytes = pcd::encode(&frame.cloud, pcd::DataKind::Binary).map_err(&invalid)?;
        std::fs::write(&cloud_path, bytes).map_err(|source| RecordError::Io {
            path: cloud_path,
            source,
        })?;
        let image_path = self.dir.join(&image);
        let colour = if frame.image.channels == 3 {
            image::ColorType::Rgb8
        } else {
            image::ColorType::L8
        };
        image::save_buffer_with_format(
            &image_path,
            &frame.image.data,
            frame.image.width,
            frame.image.height,
            colour,
            image::ImageFormat::Png,
        )
        .map_err(|e| RecordError::Invalid {
            path: image_path.clone(),
            problem: format!("writing PNG: {e}"),
        })?;
        self.manifest.frames.push(FrameEntry {
            timestamp_ns,
            cloud,
            image,
            intrinsics: frame.intrinsics.clone(),
            camera_frame: frame.camera_frame.clone(),
            cloud_frame: frame.cloud.frame.clone(),
        });
        self.write_manifest()
    }

    /// Captures `count` frames from `sensor` (each within `timeout`) and writes them.
    pub async fn record(
        &mut self,
        sensor: &mut dyn Sensor,
        count: usize,
        timeout: Duration,
    ) -> Result<(), RecordError> {
        for _ in 0..count {
            let f = sensor.capture(timeout).await?;
            self.write(&f)?;
        }
        Ok(())
    }

    /// Rewrites the manifest through a temporary file, so a crash never leaves half of it.
    fn write_manifest(&self) -> Result<(), RecordError> {
        let path = self.dir.join(MANIFEST);
        let tmp = self.dir.join(format!("{MANIFEST}.tmp"));
        let text =
            serde_json::to_string_pretty(&self.manifest).map_err(|e| RecordError::Invalid {
                path: path.clone(),
                problem: e.to_string(),
            })?;
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, &path))
            .map_err(|source| RecordError::Io { path, source })
    }
}
