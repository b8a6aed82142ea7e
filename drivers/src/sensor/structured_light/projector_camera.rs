//! The real-hardware [`PatternSource`]: a projector / trigger controller on a serial line
//! ([`crate::sensor::projector`]) and a hardware-triggered camera ([`TriggeredCamera`]).
//!
//! The projector holds the sequence's frames in its pattern memory, frame `i` of the sequence at
//! slot `first_pattern + i` (the images are [`PatternSequence::projector_image`]). Per frame the
//! source selects the slot (`PAT`), fires `TRIG` (the controller projects the pattern and pulses
//! the camera trigger for the exposure, and answers when the exposure is over) and waits for the
//! camera's image of that trigger before the next one, so every image is tied to the pattern the
//! projector showed while it was exposed.

use super::camera::TriggeredCamera;
use super::patterns::PatternSequence;
use super::sensor::{Acquisition, PatternSource};
use crate::sensor::projector::{Projector, ProjectorError};
use crate::sensor::{BoxFuture, SensorError, SensorInfo, SensorSettings};
use std::time::{Duration, SystemTime};
use tokio::io::{AsyncRead, AsyncWrite};

/// Projector controller plus triggered camera.
pub struct ProjectorCameraSource<S, C> {
    projector: Projector<S>,
    camera: C,
    info: SensorInfo,
    /// Where the projector line is (for messages).
    port: String,
    /// Pattern-memory slot of the sequence's first frame.
    pub first_pattern: u32,
    /// How long after a trigger's reply the camera's image may take.
    pub frame_timeout: Duration,
    /// The serial the projector must report (`serial` in cell.toml); `None`: any.
    expected_serial: Option<String>,
    identified: bool,
}

impl<S, C> ProjectorCameraSource<S, C>
where
    S: AsyncRead + AsyncWrite + Unpin + Send,
    C: TriggeredCamera,
{
    /// `info.serial`, when not empty, must match what the projector reports on `ID?`; the
    /// projector is identified at the first acquisition (and `info` completed from it).
    pub fn new(
        projector: Projector<S>,
        port: impl Into<String>,
        camera: C,
        info: SensorInfo,
        first_pattern: u32,
        frame_timeout: Duration,
    ) -> Self {
        let expected_serial = (!info.serial.is_empty()).then(|| info.serial.clone());
        ProjectorCameraSource {
            projector,
            camera,
            info,
            port: port.into(),
            first_pattern,
            frame_timeout,
            expected_serial,
            identified: false,
        }
    }

    fn projector_error(&self, e: ProjectorError) -> SensorError {
        let text = format!("{} ({})", e, self.port);
        match e {
            ProjectorError::Timeout { .. } | ProjectorError::Closed(_) | ProjectorError::Io(_) => {
                SensorError::Disconnected(text)
            }
            _ => SensorError::Capture(text),
        }
    }

    async fn identify(&mut self, needed: u32) -> Result<(), SensorError> {
        let id = match self.projector.id().await {
            Ok(id) => id,
            Err(e) => return Err(self.projector_error(e)),
        };
        if let Some(want) = &self.expected_serial {
            if *want != id.serial {
                return Err(SensorError::Disconnected(format!(
                    "projector on {} reports serial {}, the cell description expects {want}",
                    self.port, id.serial
                )));
            }
        }
        let stored = match self.projector.pattern_count().await {
            Ok(n) => n,
            Err(e) => return Err(self.projector_error(e)),
        };
        if stored < needed {
            return Err(SensorError::Settings {
                field: "first_pattern",
                message: format!(
                    "projector on {} holds {stored} patterns, the sequence needs slots {}..{needed}: \
                     load the sequence's images (PatternSequence::write_projector_images) there",
                    self.port, self.first_pattern
                ),
            });
        }
        if self.info.model.is_empty() {
            self.info.model = format!("{} + {}", id.model, self.camera.describe());
        }
        self.info.serial = id.serial;
        self.info.firmware = Some(id.firmware);
        self.identified = true;
        Ok(())
    }

    async fn run(
        &mut self,
        sequence: &PatternSequence,
        settings: &SensorSettings,
    ) -> Result<Acquisition, SensorError> {
        let n = sequence.len() as u32;
        let needed = self
            .first_pattern
            .checked_add(n)
            .ok_or(SensorError::Settings {
                field: "first_pattern",
                message: "pattern slots overflow".into(),
            })?;
        if !self.identified {
            self.identify(needed).await?;
        }
        let exposure =
            Duration::try_from_secs_f64(settings.exposure).map_err(|e| SensorError::Settings {
                field: "exposure",
                message: e.to_string(),
            })?;
        if let Err(e) = self.projector.set_exposure(exposure).await {
            return Err(self.projector_error(e));
        }
        self.camera.arm().await?;
        let timestamp = SystemTime::now();
        let mut images = Vec::with_capacity(n as usize);
        let mut size: Option<(u32, u32, u32, String)> = None;
        for i in 0..n {
            let slot = self.first_pattern + i;
            if let Err(e) = self.projector.set_pattern(slot).await {
                return Err(self.projector_error(e));
            }
            if let Err(e) = self.projector.trigger(exposure).await {
                return Err(self.projector_error(e));
            }
            let img = self
                .camera
                .frame(self.frame_timeout)
                .await
                .map_err(|e| match e {
                    SensorError::Capture(m) => {
                        SensorError::Capture(format!("frame {i} of {n} (pattern slot {slot}): {m}"))
                    }
                    other => other,
                })?;
            match &size {
                None => size = Some((img.width, img.height, img.bits, img.origin.clone())),
                Some((w, h, b, first)) if (*w, *h, *b) != (img.width, img.height, img.bits) => {
                    return Err(SensorError::Capture(format!(
                        "camera image {} is {}×{} at {} bits but {first} was {w}×{h} at {b} bits",
                        img.origin, img.width, img.height, img.bits
                    )))
                }
                Some(_) => {}
            }
            images.push(img.data);
        }
        let (width, height, bits, _) =
            size.ok_or_else(|| SensorError::Capture("empty pattern sequence".into()))?;
        Ok(Acquisition {
            width,
            height,
            bits,
            images,
            timestamp,
        })
    }
}

impl<S, C> PatternSource for ProjectorCameraSource<S, C>
where
    S: AsyncRead + AsyncWrite + Unpin + Send,
    C: TriggeredCamera,
{
    fn info(&self) -> SensorInfo {
        self.info.clone()
    }

    fn acquire<'a>(
        &'a mut self,
        sequence: &'a PatternSequence,
        settings: &'a SensorSettings,
    ) -> BoxFuture<'a, Result<Acquisition, SensorError>> {
        Box::pin(self.run(sequence, settings))
    }
}
