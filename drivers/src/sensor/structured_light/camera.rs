//! The camera half of a projector + camera structured-light pair: a hardware-triggered camera
//! that delivers one image per trigger pulse of the projector controller.
//!
//! [`TriggeredCamera`] is what [`super::ProjectorCameraSource`] needs from a camera.
//! [`FolderCamera`] is its implementation for the set-up every industrial camera vendor's own
//! acquisition tool supports: the camera runs in hardware-trigger mode (trigger input wired to the
//! projector controller's trigger output) and the vendor tool (or any program on the camera's
//! SDK) saves each triggered frame as a PNG file into an output folder, which may also be a network
//! share or FTP-upload folder of a smart camera. The driver then reads those files in the order
//! the triggers fired. This is written here rather than taken from a crate because no Rust crate
//! speaks the vendor SDKs (pylon, Spinnaker, Vimba, IDS peak) without the proprietary libraries,
//! and the folder contract is the one interface they all share.

use crate::sensor::{BoxFuture, SensorError};
use std::collections::HashSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One camera image, grey levels of `bits` significant bits, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraImage {
    pub width: u32,
    pub height: u32,
    pub bits: u32,
    pub data: Vec<u16>,
    /// Where it came from (the file), for error messages.
    pub origin: String,
}

/// A camera that takes one image per hardware trigger.
pub trait TriggeredCamera: Send {
    /// What it is, for sensor info and messages (e.g. `camera folder /srv/cam0`).
    fn describe(&self) -> String;

    /// Called before the first trigger of a sequence: images that arrived before now belong to
    /// no trigger of this sequence and are ignored.
    fn arm(&mut self) -> BoxFuture<'_, Result<(), SensorError>>;

    /// The image of the trigger that has just fired; fails after `timeout` without one.
    fn frame(&mut self, timeout: Duration) -> BoxFuture<'_, Result<CameraImage, SensorError>>;
}

/// How a [`FolderCamera`] reads its folder.
#[derive(Clone, Debug, PartialEq)]
pub struct FolderCameraOptions {
    /// Significant bits of the camera's pixel format (8 for Mono8, 10/12 for Mono10/12 saved as
    /// 16-bit PNG with values `0..2^bits`, 16 for left-aligned ("MSB") 16-bit saving).
    pub bits: u32,
    /// Delete each image once read (a spool folder that would otherwise grow without end).
    pub remove_frames: bool,
    /// How often the folder is listed while waiting.
    pub poll: Duration,
}

impl Default for FolderCameraOptions {
    fn default() -> Self {
        FolderCameraOptions {
            bits: 8,
            remove_frames: false,
            poll: Duration::from_millis(2),
        }
    }
}

/// A hardware-triggered camera whose images a vendor tool writes into a folder as `*.png`
/// (8-bit or 16-bit greyscale). One new file is expected per trigger; files with other
/// extensions (a tool's temporary files) are ignored, and a file that does not decode yet (still
/// being written) is read again until it does or the timeout passes.
pub struct FolderCamera {
    dir: PathBuf,
    options: FolderCameraOptions,
    /// Files already taken or present when armed.
    seen: HashSet<OsString>,
}

impl FolderCamera {
    /// Fails when `dir` is not a readable folder or `bits` is not 8..=16.
    pub fn open(dir: impl Into<PathBuf>, options: FolderCameraOptions) -> Result<Self, String> {
        let dir = dir.into();
        if !(8..=16).contains(&options.bits) {
            return Err(format!(
                "bits must be 8..=16 (the camera's pixel format), got {}",
                options.bits
            ));
        }
        std::fs::read_dir(&dir)
            .map_err(|e| format!("{}: not a readable folder: {e}", dir.display()))?;
        Ok(FolderCamera {
            dir,
            options,
            seen: HashSet::new(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// The `*.png` files of `dir`, sorted by name.
fn list_images(dir: &Path) -> Result<Vec<OsString>, String> {
    let mut names = Vec::new();
    let entries =
        std::fs::read_dir(dir).map_err(|e| format!("camera folder {}: {e}", dir.display()))?;
    for entry in entries {
        let entry = entry.map_err(|e| format!("camera folder {}: {e}", dir.display()))?;
        let name = entry.file_name();
        let is_png = Path::new(&name)
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        if is_png {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

/// Reads one image file into grey levels of `bits` bits.
fn read_image(path: &Path, bits: u32) -> Result<CameraImage, ImageProblem> {
    let bytes = std::fs::read(path).map_err(|e| ImageProblem::Unreadable(e.to_string()))?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| ImageProblem::Unreadable(e.to_string()))?;
    let (width, height) = (img.width(), img.height());
    let origin = path.display().to_string();
    let data: Vec<u16> = match img {
        image::DynamicImage::ImageLuma8(g) => {
            if bits != 8 {
                return Err(ImageProblem::Wrong(format!(
                    "is an 8-bit image but the camera is set to {bits} bits (settings.bits)"
                )));
            }
            g.into_raw().into_iter().map(u16::from).collect()
        }
        image::DynamicImage::ImageLuma16(g) => {
            let data = g.into_raw();
            let max = ((1u32 << bits) - 1) as u16;
            if let Some(i) = data.iter().position(|&v| v > max) {
                return Err(ImageProblem::Wrong(format!(
                    "pixel ({}, {}) is {} but a {bits}-bit camera gives at most {max} \
                     (is the image left-aligned? then settings.bits = 16)",
                    i as u32 % width,
                    i as u32 / width,
                    data[i]
                )));
            }
            data
        }
        other => {
            let colour = other.color();
            return Err(ImageProblem::Wrong(format!(
                "has colour type {colour:?}; structured light needs a greyscale \
                 (Mono8/Mono12/Mono16) image"
            )));
        }
    };
    Ok(CameraImage {
        width,
        height,
        bits,
        data,
        origin,
    })
}

enum ImageProblem {
    /// Cannot be read or decoded (yet): may still be being written.
    Unreadable(String),
    /// Decodes but is not what the camera should deliver.
    Wrong(String),
}

impl TriggeredCamera for FolderCamera {
    fn describe(&self) -> String {
        format!("camera folder {}", self.dir.display())
    }

    fn arm(&mut self) -> BoxFuture<'_, Result<(), SensorError>> {
        Box::pin(async move {
            let dir = self.dir.clone();
            let names = tokio::task::spawn_blocking(move || list_images(&dir))
                .await
                .map_err(|e| SensorError::Capture(format!("camera folder task failed: {e}")))?
                .map_err(SensorError::Disconnected)?;
            self.seen = names.into_iter().collect();
            Ok(())
        })
    }

    fn frame(&mut self, timeout: Duration) -> BoxFuture<'_, Result<CameraImage, SensorError>> {
        Box::pin(async move {
            let start = Instant::now();
            // The last decode problem of the file waited for, reported if it never decodes.
            let mut pending: Option<(PathBuf, String)> = None;
            loop {
                let dir = self.dir.clone();
                let names = tokio::task::spawn_blocking(move || list_images(&dir))
                    .await
                    .map_err(|e| SensorError::Capture(format!("camera folder task failed: {e}")))?
                    .map_err(SensorError::Disconnected)?;
                let new: Vec<&OsString> =
                    names.iter().filter(|n| !self.seen.contains(*n)).collect();
                if new.len() > 1 {
                    return Err(SensorError::Capture(format!(
                        "camera folder {}: {} new images ({}) for one trigger; the camera must \
                         be in hardware-trigger mode, not free-running",
                        self.dir.display(),
                        new.len(),
                        new.iter()
                            .map(|n| n.to_string_lossy())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
                if let Some(name) = new.first() {
                    let path = self.dir.join(name);
                    let bits = self.options.bits;
                    let p = path.clone();
                    let read = tokio::task::spawn_blocking(move || read_image(&p, bits))
                        .await
                        .map_err(|e| {
                            SensorError::Capture(format!("camera image task failed: {e}"))
                        })?;
                    match read {
                        Ok(img) => {
                            self.seen.insert((*name).clone());
                            if self.options.remove_frames {
                                if let Err(e) = std::fs::remove_file(&path) {
                                    tracing::warn!(file = %path.display(), "cannot remove camera image: {e}");
                                }
                            }
                            return Ok(img);
                        }
                        Err(ImageProblem::Wrong(problem)) => {
                            self.seen.insert((*name).clone());
                            return Err(SensorError::Capture(format!(
                                "camera image {}: {problem}",
                                path.display()
                            )));
                        }
                        Err(ImageProblem::Unreadable(problem)) => pending = Some((path, problem)),
                    }
                }
                if start.elapsed() >= timeout {
                    return Err(SensorError::Capture(match pending {
                        Some((path, problem)) => {
                            if let Some(n) = path.file_name() {
                                self.seen.insert(n.to_owned());
                            }
                            format!(
                                "camera image {} is not a readable PNG after {timeout:?}: {problem}",
                                path.display()
                            )
                        }
                        None => format!(
                            "no image from the camera in {} within {timeout:?} of the trigger \
                             (camera not armed for hardware trigger, not saving there, or \
                             disconnected)",
                            self.dir.display()
                        ),
                    }));
                }
                tokio::time::sleep(self.options.poll).await;
            }
        })
    }
}
