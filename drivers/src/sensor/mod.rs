//! The 3-D sensor interface every backend implements (structured light, RealSense, replay,
//! simulation), and the frame a capture returns.
//!
//! A [`Frame`] is expressed in the sensor's optical frame (OpenCV convention: x right, y down,
//! z forward), whose name is [`Frame::camera_frame`]. Its point cloud is ordered
//! (`width × height`, row-major, NaN for pixels without a measurement) and pixel-aligned with
//! the image and the intrinsics.

pub mod describe;
pub mod projector;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod record;
pub mod replay;
pub mod structured_light;

pub use describe::{from_description, DescriptionError};

use cell_types::{Intrinsics, PointCloud};
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::pin::Pin;
use std::time::{Duration, SystemTime};

/// A boxed future, so that [`Sensor`] stays usable as a trait object.
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// A 2-D image, row-major, 8 bits per channel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// 1 (intensity) or 3 (RGB).
    pub channels: u8,
    pub data: Vec<u8>,
}

impl Image {
    pub fn mono(width: u32, height: u32, data: Vec<u8>) -> Self {
        Image {
            width,
            height,
            channels: 1,
            data,
        }
    }

    pub fn rgb(width: u32, height: u32, data: Vec<u8>) -> Self {
        Image {
            width,
            height,
            channels: 3,
            data,
        }
    }

    /// Check that the data length matches the size.
    pub fn check(&self) -> Result<(), String> {
        if !matches!(self.channels, 1 | 3) {
            return Err(format!(
                "image has {} channels (expected 1 or 3)",
                self.channels
            ));
        }
        let want = self.width as usize * self.height as usize * self.channels as usize;
        if self.data.len() != want {
            return Err(format!(
                "image data has {} bytes, {}×{}×{} needs {want}",
                self.data.len(),
                self.width,
                self.height,
                self.channels
            ));
        }
        Ok(())
    }
}

/// One capture.
#[derive(Clone, Debug)]
pub struct Frame {
    /// When the exposure happened (for the simulated sensor: the simulation time mapped onto the
    /// UNIX epoch).
    pub timestamp: SystemTime,
    /// Ordered point cloud in `camera_frame`, metres, f32, NaN where invalid. Normals, when the
    /// sensor provides them, are in `cloud.normals`.
    pub cloud: PointCloud,
    /// Intensity or colour image, pixel-aligned with the cloud.
    pub image: Image,
    pub intrinsics: Intrinsics,
    /// Name of the optical frame (e.g. `camera` or the sensor's name).
    pub camera_frame: String,
}

impl Frame {
    /// Check that cloud, image and intrinsics agree in size.
    pub fn check(&self) -> Result<(), String> {
        self.cloud.check()?;
        self.image.check()?;
        if self.cloud.width != self.image.width as usize
            || self.cloud.height != self.image.height as usize
        {
            return Err(format!(
                "cloud is {}×{} but image is {}×{}",
                self.cloud.width, self.cloud.height, self.image.width, self.image.height
            ));
        }
        if let (Some(w), Some(h)) = (self.intrinsics.width, self.intrinsics.height) {
            if w as usize != self.cloud.width || h as usize != self.cloud.height {
                return Err(format!(
                    "intrinsics are for {w}×{h} but cloud is {}×{}",
                    self.cloud.width, self.cloud.height
                ));
            }
        }
        Ok(())
    }

    /// Depth (z in the camera frame) per pixel, NaN where invalid.
    pub fn depth(&self) -> Vec<f32> {
        self.cloud.points.iter().map(|p| p[2]).collect()
    }
}

/// What a sensor is.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SensorInfo {
    /// The name given in the cell description.
    pub name: String,
    /// Vendor model, e.g. `Zivid 2+ M60`, `RealSense D435`, `sim structured light`.
    pub model: String,
    pub serial: String,
    pub firmware: Option<String>,
}

/// Capture settings common to the backends. A backend rejects what it cannot do with
/// [`SensorError::Settings`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSettings {
    /// Exposure time (s).
    pub exposure: f64,
    /// Analogue gain (1 = none).
    pub gain: f64,
    /// Measurements nearer or farther than this (m, along z) are dropped.
    pub min_range: f64,
    pub max_range: f64,
    /// Whether normals are estimated and returned.
    pub normals: bool,
}

impl Default for SensorSettings {
    fn default() -> Self {
        SensorSettings {
            exposure: 0.01,
            gain: 1.0,
            min_range: 0.1,
            max_range: 3.0,
            normals: false,
        }
    }
}

impl SensorSettings {
    pub fn validate(&self) -> Result<(), SensorError> {
        let bad =
            |field: &'static str, message: String| Err(SensorError::Settings { field, message });
        if !(self.exposure.is_finite() && self.exposure > 0.0) {
            return bad(
                "exposure",
                format!(
                    "must be a positive number of seconds, got {}",
                    self.exposure
                ),
            );
        }
        if !(self.gain.is_finite() && self.gain > 0.0) {
            return bad("gain", format!("must be positive, got {}", self.gain));
        }
        if !(self.min_range.is_finite() && self.min_range >= 0.0) {
            return bad(
                "min_range",
                format!("must be >= 0 m, got {}", self.min_range),
            );
        }
        if !(self.max_range.is_finite() && self.max_range > self.min_range) {
            return bad(
                "max_range",
                format!(
                    "must be greater than min_range ({} m), got {}",
                    self.min_range, self.max_range
                ),
            );
        }
        Ok(())
    }
}

/// Sensor state.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "state", content = "reason", rename_all = "snake_case")]
pub enum Health {
    Ok,
    /// Working, but something needs attention (temperature, dropped frames).
    Degraded(String),
    /// Cannot capture.
    Failed(String),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    #[error("capture timed out after {0:?}")]
    Timeout(Duration),
    #[error("sensor not connected: {0}")]
    Disconnected(String),
    #[error("setting `{field}`: {message}")]
    Settings {
        field: &'static str,
        message: String,
    },
    #[error("capture failed: {0}")]
    Capture(String),
}

/// A 3-D camera.
pub trait Sensor: Send {
    fn info(&self) -> SensorInfo;

    /// Intrinsics of the frames this sensor returns (with width and height).
    fn intrinsics(&self) -> Intrinsics;

    fn settings(&self) -> SensorSettings;

    /// Validate and apply new settings; on error the old ones stay.
    fn set_settings(&mut self, settings: SensorSettings) -> Result<(), SensorError>;

    fn health(&self) -> Health;

    /// Capture one frame; fails with [`SensorError::Timeout`] when it takes longer than
    /// `timeout`.
    fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_are_validated_with_field_names() {
        assert!(SensorSettings::default().validate().is_ok());
        let s = SensorSettings {
            max_range: 0.05,
            ..Default::default()
        };
        let e = s.validate().unwrap_err();
        assert!(e.to_string().contains("max_range"), "{e}");
        let s = SensorSettings {
            exposure: f64::NAN,
            ..Default::default()
        };
        assert!(s.validate().unwrap_err().to_string().contains("exposure"));
    }

    #[test]
    fn frame_check_catches_size_mismatch() {
        let cloud = PointCloud {
            points: vec![[0.0; 3]; 6],
            normals: None,
            colors: None,
            width: 3,
            height: 2,
            frame: "camera".into(),
        };
        let mut f = Frame {
            timestamp: SystemTime::UNIX_EPOCH,
            cloud,
            image: Image::mono(3, 2, vec![0; 6]),
            intrinsics: Intrinsics::pinhole(1.0, 1.0, 1.0, 0.5),
            camera_frame: "camera".into(),
        };
        assert!(f.check().is_ok());
        f.image = Image::mono(2, 3, vec![0; 6]);
        assert!(f.check().unwrap_err().contains("image is 2×3"));
        f.image = Image::rgb(3, 2, vec![0; 6]);
        assert!(f.check().unwrap_err().contains("needs 18"));
    }
}
