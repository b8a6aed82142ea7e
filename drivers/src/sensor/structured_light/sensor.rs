//! A structured-light [`Sensor`]: a pattern acquisition (projector + camera, real or simulated)
//! followed by decoding and triangulation.

use super::decode::{decode, DecodeOptions, PixelStatus};
use super::patterns::PatternSequence;
use super::triangulate::{ProjectorModel, Triangulator};
use crate::sensor::{
    BoxFuture, Frame, Health, Image, Sensor, SensorError, SensorInfo, SensorSettings,
};
use cell_types::Intrinsics;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

/// The camera images of one pattern sequence, in sequence order.
#[derive(Clone, Debug)]
pub struct Acquisition {
    pub width: u32,
    pub height: u32,
    /// Bits per pixel of the camera (8 or 12 typically).
    pub bits: u32,
    pub images: Vec<Vec<u16>>,
    /// When the first frame was exposed.
    pub timestamp: SystemTime,
}

/// Shows each frame of a sequence and captures it: the projector/trigger controller and the
/// camera of a real sensor, or the simulated cell.
pub trait PatternSource: Send {
    fn info(&self) -> SensorInfo;
    fn acquire<'a>(
        &'a mut self,
        sequence: &'a PatternSequence,
        settings: &'a SensorSettings,
    ) -> BoxFuture<'a, Result<Acquisition, SensorError>>;
}

/// Structured-light sensor over a [`PatternSource`].
pub struct StructuredLightSensor<S> {
    source: S,
    sequence: PatternSequence,
    camera: Intrinsics,
    width: u32,
    height: u32,
    triangulator: Arc<Triangulator>,
    settings: SensorSettings,
    /// Decode thresholds for 8-bit images; scaled to the acquisition's bit depth.
    pub decode_options: DecodeOptions,
    camera_frame: String,
    last_error: Option<String>,
}

impl<S: PatternSource> StructuredLightSensor<S> {
    /// `camera` must carry its image size.
    pub fn new(
        source: S,
        sequence: PatternSequence,
        camera: Intrinsics,
        projector: ProjectorModel,
        camera_frame: &str,
    ) -> Result<Self, SensorError> {
        let (Some(width), Some(height)) = (camera.width, camera.height) else {
            return Err(SensorError::Settings {
                field: "intrinsics",
                message: "camera intrinsics need width and height".into(),
            });
        };
        let triangulator = Triangulator::new(&camera, width, height, projector).map_err(|e| {
            SensorError::Settings {
                field: "projector",
                message: e.to_string(),
            }
        })?;
        Ok(StructuredLightSensor {
            source,
            sequence,
            camera,
            width,
            height,
            triangulator: Arc::new(triangulator),
            settings: SensorSettings::default(),
            decode_options: DecodeOptions::default(),
            camera_frame: camera_frame.to_string(),
            last_error: None,
        })
    }

    async fn capture_inner(&mut self) -> Result<Frame, SensorError> {
        let acq = self.source.acquire(&self.sequence, &self.settings).await?;
        if acq.width != self.width || acq.height != self.height {
            return Err(SensorError::Capture(format!(
                "camera delivered {}×{} images, intrinsics are for {}×{}",
                acq.width, acq.height, self.width, self.height
            )));
        }
        let base = &self.decode_options;
        let scale = 2f32.powi(acq.bits as i32 - 8);
        let opts = DecodeOptions {
            min_contrast: base.min_contrast * scale,
            min_modulation: base.min_modulation * scale,
            min_bit_margin: base.min_bit_margin,
            saturation: Some(2f32.powi(acq.bits as i32) - 1.0),
        };
        // Decoding takes a CPU for a while: off the async runtime's threads.
        let (sequence, triangulator, frame) = (
            self.sequence.clone(),
            self.triangulator.clone(),
            self.camera_frame.clone(),
        );
        let (width, height) = (acq.width, acq.height);
        let (acq, decoded, cloud) = tokio::task::spawn_blocking(move || {
            let views: Vec<&[u16]> = acq.images.iter().map(|v| v.as_slice()).collect();
            let decoded = decode(&sequence, width, height, &views, &opts)
                .map_err(|e| SensorError::Capture(e.to_string()))?;
            let cloud = triangulator
                .cloud(&decoded, &frame)
                .map_err(|e| SensorError::Capture(e.to_string()))?;
            Ok::<_, SensorError>((acq, decoded, cloud))
        })
        .await
        .map_err(|e| SensorError::Capture(format!("decoding task failed: {e}")))??;
        let mut cloud = cloud;
        let (lo, hi) = (
            self.settings.min_range as f32,
            self.settings.max_range as f32,
        );
        for p in cloud.points.iter_mut() {
            if !(p[2] >= lo && p[2] <= hi) {
                *p = [f32::NAN; 3];
            }
        }
        // The intensity image is the fully lit frame, scaled to 8 bits.
        let shift = acq.bits.saturating_sub(8);
        let image = Image::mono(
            acq.width,
            acq.height,
            acq.images[0]
                .iter()
                .map(|&v| (v >> shift).min(255) as u8)
                .collect(),
        );
        let valid = decoded.count(PixelStatus::Valid);
        tracing::debug!(
            valid,
            shadow = decoded.count(PixelStatus::Shadow),
            "structured-light capture decoded"
        );
        Ok(Frame {
            timestamp: acq.timestamp,
            cloud,
            image,
            intrinsics: self.camera.clone(),
            camera_frame: self.camera_frame.clone(),
        })
    }
}

impl<S: PatternSource> Sensor for StructuredLightSensor<S> {
    fn info(&self) -> SensorInfo {
        self.source.info()
    }

    fn intrinsics(&self) -> Intrinsics {
        self.camera.clone()
    }

    fn settings(&self) -> SensorSettings {
        self.settings.clone()
    }

    fn set_settings(&mut self, settings: SensorSettings) -> Result<(), SensorError> {
        settings.validate()?;
        self.settings = settings;
        Ok(())
    }

    fn health(&self) -> Health {
        match &self.last_error {
            None => Health::Ok,
            Some(e) => Health::Degraded(format!("last capture failed: {e}")),
        }
    }

    fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        Box::pin(async move {
            let r = match tokio::time::timeout(timeout, self.capture_inner()).await {
                Ok(r) => r,
                Err(_) => Err(SensorError::Timeout(timeout)),
            };
            self.last_error = r.as_ref().err().map(|e| e.to_string());
            r
        })
    }
}
