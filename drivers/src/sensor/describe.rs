//! From a `cell.toml` `[[sensors]]` entry to a working [`Sensor`]: every field and `settings`
//! key is checked before anything is opened, and each error names the sensor and the field
//! (`sensor "zivid": `settings.period`: …`).
//!
//! | kind | needs | settings |
//! |---|---|---|
//! | `replay` | `source` | `loop`, `realtime`, `depth_scale`, `camera_frame` |
//! | `structured_light` | `intrinsics` or `intrinsics_file` (with `width`, `height`) | see [`STRUCTURED_LIGHT_KEYS`] |
//! | `realsense` | `serial` (a camera; none: the first found) or `source` (a `.bag`) | `model`, `width`, `height`, `fps`, `loop`, `camera_frame` |
//!
//! `sim` sensors are built by the simulated cell, not here.

use super::projector::open_serial;
use super::replay;
use super::structured_light::{
    FolderCamera, FolderCameraOptions, PatternError, PatternSequence, ProjectorCameraSource,
    ProjectorModel, StructuredLightSensor,
};
use super::{Sensor, SensorError, SensorInfo, SensorSettings};
use cell_types::cell::{Sensor as SensorDesc, SensorKind};
use cell_types::{Intrinsics, Pose};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why [`from_description`] could not build a sensor.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescriptionError {
    #[error("sensor {name:?}: kind {kind} cannot be built here")]
    Unsupported { name: String, kind: String },
    #[error("sensor {name:?}: `{field}`: {message}")]
    Field {
        name: String,
        field: String,
        message: String,
    },
    #[error("sensor {name:?}: {source}")]
    Replay {
        name: String,
        source: replay::ReplayError,
    },
    /// The backend is behind a cargo feature this binary was built without.
    #[error("sensor {name:?}: this binary was built without {kind} support: {how}")]
    NotBuilt {
        name: String,
        kind: String,
        how: String,
    },
    /// The device could not be opened.
    #[error("sensor {name:?}: {source}")]
    Device { name: String, source: SensorError },
}

/// The `settings` keys of a `structured_light` sensor: the projector controller's serial line
/// (`projector_port`, `baud` = 115200, `reply_timeout` = 1 s), the camera–projector calibration
/// (`projector` = projector intrinsics with `width`/`height`, no distortion;
/// `t_camera_projector` = pose of the projector in the camera frame), the sequence (`period` =
/// 16, `phase_steps` = 8, `first_pattern` = 0: its pattern-memory slot), the camera's image folder
/// (`image_dir`, `bits` = 8, `remove_frames` = false, `image_timeout` = 2 s per frame), and
/// `exposure` (s, 0.01), `camera_frame` (the sensor's name), `model`.
pub const STRUCTURED_LIGHT_KEYS: &[&str] = &[
    "projector_port",
    "baud",
    "reply_timeout",
    "projector",
    "t_camera_projector",
    "period",
    "phase_steps",
    "first_pattern",
    "image_dir",
    "bits",
    "remove_frames",
    "image_timeout",
    "exposure",
    "camera_frame",
    "model",
];

const REALSENSE_KEYS: &[&str] = &["model", "width", "height", "fps", "loop", "camera_frame"];
const REPLAY_KEYS: &[&str] = &["loop", "realtime", "depth_scale", "camera_frame"];

/// Builds the sensor a `cell.toml` `[[sensors]]` entry declares. Relative paths are taken
/// from `base_dir` (the folder of `cell.toml`; paths already resolved by
/// `CellDescription` are absolute and kept). A `structured_light` sensor opens its projector's
/// serial line with tokio, so call this inside a tokio runtime.
pub fn from_description(
    desc: &SensorDesc,
    base_dir: &Path,
) -> Result<Box<dyn Sensor>, DescriptionError> {
    match desc.kind {
        SensorKind::Replay => replay_sensor(desc, base_dir),
        SensorKind::StructuredLight => structured_light_sensor(desc, base_dir),
        SensorKind::Realsense => realsense_sensor(desc, base_dir),
        SensorKind::Sim => Err(DescriptionError::Unsupported {
            name: desc.name.clone(),
            kind: "sim (the simulated cell builds it)".into(),
        }),
    }
}

/// Reads the `settings` table: typed getters naming the key in errors, and a final check that
/// no unknown key is left.
struct Settings<'a> {
    name: &'a str,
    kind: &'static str,
    table: Option<&'a toml::Table>,
    allowed: &'static [&'static str],
}

impl<'a> Settings<'a> {
    fn new(desc: &'a SensorDesc, kind: &'static str, allowed: &'static [&'static str]) -> Self {
        Settings {
            name: &desc.name,
            kind,
            table: desc.settings.as_ref(),
            allowed,
        }
    }

    fn error(&self, key: &str, message: String) -> DescriptionError {
        DescriptionError::Field {
            name: self.name.into(),
            field: format!("settings.{key}"),
            message,
        }
    }

    /// Every key must be one this kind knows.
    fn check_keys(&self) -> Result<(), DescriptionError> {
        for key in self.table.iter().flat_map(|t| t.keys()) {
            if !self.allowed.contains(&key.as_str()) {
                return Err(self.error(
                    key,
                    format!(
                        "unknown setting for a {} sensor (known: {})",
                        self.kind,
                        self.allowed.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    fn get(&self, key: &str) -> Option<&'a toml::Value> {
        self.table.and_then(|t| t.get(key))
    }

    fn required<T>(&self, key: &str, v: Option<T>, what: &str) -> Result<T, DescriptionError> {
        v.ok_or_else(|| self.error(key, format!("missing: {what}")))
    }

    fn string(&self, key: &str) -> Result<Option<&'a str>, DescriptionError> {
        self.get(key)
            .map(|v| {
                v.as_str()
                    .filter(|s| !s.is_empty())
                    .ok_or_else(|| self.error(key, format!("must be a non-empty string, got {v}")))
            })
            .transpose()
    }

    fn boolean(&self, key: &str) -> Result<Option<bool>, DescriptionError> {
        self.get(key)
            .map(|v| {
                v.as_bool()
                    .ok_or_else(|| self.error(key, format!("must be true or false, got {v}")))
            })
            .transpose()
    }

    fn uint(
        &self,
        key: &str,
        range: std::ops::RangeInclusive<u32>,
    ) -> Result<Option<u32>, DescriptionError> {
        self.get(key)
            .map(|v| {
                v.as_integer()
                    .and_then(|i| u32::try_from(i).ok())
                    .filter(|i| range.contains(i))
                    .ok_or_else(|| {
                        self.error(
                            key,
                            format!(
                                "must be a whole number in {}..={}, got {v}",
                                range.start(),
                                range.end()
                            ),
                        )
                    })
            })
            .transpose()
    }

    fn positive(&self, key: &str, unit: &str) -> Result<Option<f64>, DescriptionError> {
        self.get(key)
            .map(|v| {
                v.as_float()
                    .or_else(|| v.as_integer().map(|i| i as f64))
                    .filter(|x| x.is_finite() && *x > 0.0)
                    .ok_or_else(|| {
                        self.error(key, format!("must be a positive number of {unit}, got {v}"))
                    })
            })
            .transpose()
    }

    fn seconds(&self, key: &str) -> Result<Option<Duration>, DescriptionError> {
        self.positive(key, "seconds")?
            .map(|s| {
                Duration::try_from_secs_f64(s).map_err(|e| self.error(key, format!("{s} s: {e}")))
            })
            .transpose()
    }

    fn parse<T: serde::de::DeserializeOwned>(
        &self,
        key: &str,
        what: &str,
    ) -> Result<Option<T>, DescriptionError> {
        self.get(key)
            .map(|v| {
                v.clone()
                    .try_into::<T>()
                    .map_err(|e| self.error(key, format!("expected {what}: {}", e.message())))
            })
            .transpose()
    }
}

fn field_error(desc: &SensorDesc, field: &str, message: String) -> DescriptionError {
    DescriptionError::Field {
        name: desc.name.clone(),
        field: field.into(),
        message,
    }
}

/// `intrinsics` or the JSON file `intrinsics_file`, whichever is given.
fn intrinsics_of(
    desc: &SensorDesc,
    base_dir: &Path,
) -> Result<Option<(Intrinsics, &'static str)>, DescriptionError> {
    Ok(match (&desc.intrinsics, &desc.intrinsics_file) {
        (Some(_), Some(_)) => {
            return Err(field_error(
                desc,
                "intrinsics",
                "give `intrinsics` or `intrinsics_file`, not both".into(),
            ))
        }
        (Some(k), None) => Some((k.clone(), "intrinsics")),
        (None, Some(f)) => {
            let path = base_dir.join(f);
            let text = std::fs::read_to_string(&path).map_err(|e| {
                field_error(desc, "intrinsics_file", format!("{}: {e}", path.display()))
            })?;
            let k = serde_json::from_str(&text).map_err(|e| {
                field_error(
                    desc,
                    "intrinsics_file",
                    format!("{}: invalid intrinsics: {e}", path.display()),
                )
            })?;
            Some((k, "intrinsics_file"))
        }
        (None, None) => None,
    })
}

fn replay_sensor(desc: &SensorDesc, base_dir: &Path) -> Result<Box<dyn Sensor>, DescriptionError> {
    let name = desc.name.clone();
    let s = Settings::new(desc, "replay", REPLAY_KEYS);
    s.check_keys()?;
    let source = desc.source.as_ref().ok_or_else(|| {
        field_error(
            desc,
            "source",
            "a replay sensor needs a folder or file".into(),
        )
    })?;
    let mut options = replay::ReplayOptions {
        camera_frame: name.clone(),
        ..Default::default()
    };
    options.intrinsics = intrinsics_of(desc, base_dir)?.map(|(k, _)| k);
    if let Some(v) = s.boolean("loop")? {
        options.looping = v;
    }
    if let Some(v) = s.boolean("realtime")? {
        options.realtime = v;
    }
    if let Some(v) = s.positive("depth_scale", "metres per unit")? {
        options.depth_scale = v;
    }
    if let Some(v) = s.string("camera_frame")? {
        options.camera_frame = v.into();
    }
    let sensor = replay::ReplaySensor::open(name.clone(), base_dir.join(source), options)
        .map_err(|source| DescriptionError::Replay { name, source })?;
    Ok(Box::new(sensor))
}

fn structured_light_sensor(
    desc: &SensorDesc,
    base_dir: &Path,
) -> Result<Box<dyn Sensor>, DescriptionError> {
    let s = Settings::new(desc, "structured_light", STRUCTURED_LIGHT_KEYS);
    s.check_keys()?;
    if desc.source.is_some() {
        return Err(field_error(
            desc,
            "source",
            "a structured_light sensor captures live; to replay its recordings use kind = \"replay\""
                .into(),
        ));
    }
    let (camera, camera_field) = intrinsics_of(desc, base_dir)?.ok_or_else(|| {
        field_error(
            desc,
            "intrinsics",
            "a structured_light sensor needs the camera's calibrated intrinsics (`intrinsics` \
             or `intrinsics_file`, with width and height)"
                .into(),
        )
    })?;
    camera
        .check(true)
        .map_err(|m| field_error(desc, camera_field, m))?;

    let port = s.required(
        "projector_port",
        s.string("projector_port")?,
        "the serial port of the projector / trigger controller (e.g. \"/dev/ttyUSB0\")",
    )?;
    let baud = s.uint("baud", 300..=4_000_000)?.unwrap_or(115_200);
    let reply_timeout = s
        .seconds("reply_timeout")?
        .unwrap_or(Duration::from_secs(1));
    let projector: Intrinsics = s.required(
        "projector",
        s.parse(
            "projector",
            "projector intrinsics { fx, fy, cx, cy, width, height }",
        )?,
        "the projector's intrinsics { fx, fy, cx, cy, width, height } from the camera–projector \
         calibration",
    )?;
    projector.check(true).map_err(|m| s.error("projector", m))?;
    if projector.distortion.iter().any(|&d| d != 0.0) {
        return Err(s.error(
            "projector",
            format!(
                "distortion {:?} is not supported: a distorted projector column is not a plane \
                 (calibrate the projector as a pinhole)",
                projector.distortion
            ),
        ));
    }
    let t_camera_projector: Pose = s.required(
        "t_camera_projector",
        s.parse("t_camera_projector", "a pose")?,
        "the projector's pose in the camera frame, from the camera–projector calibration",
    )?;
    let period = s.uint("period", 4..=1 << 16)?.unwrap_or(16);
    let phase_steps = s.uint("phase_steps", 3..=256)?.unwrap_or(8);
    let (pw, ph) = (projector.width.unwrap_or(0), projector.height.unwrap_or(0));
    let sequence = PatternSequence::new(pw, ph, period, phase_steps).map_err(|e| match e {
        PatternError::Size { .. } => s.error("projector", e.to_string()),
        PatternError::Period(_) => s.error("period", e.to_string()),
        PatternError::Steps(_) => s.error("phase_steps", e.to_string()),
    })?;
    let first_pattern = s
        .uint("first_pattern", 0..=u32::MAX - sequence.len() as u32)?
        .unwrap_or(0);
    let image_dir: PathBuf = base_dir.join(s.required(
        "image_dir",
        s.string("image_dir")?,
        "the folder the camera's acquisition tool saves each triggered image into",
    )?);
    let camera_options = FolderCameraOptions {
        bits: s.uint("bits", 8..=16)?.unwrap_or(8),
        remove_frames: s.boolean("remove_frames")?.unwrap_or(false),
        ..Default::default()
    };
    let image_timeout = s
        .seconds("image_timeout")?
        .unwrap_or(Duration::from_secs(2));
    let settings = SensorSettings {
        exposure: s
            .positive("exposure", "seconds")?
            .unwrap_or(SensorSettings::default().exposure),
        ..Default::default()
    };
    settings
        .validate()
        .map_err(|e| s.error("exposure", e.to_string()))?;
    let camera_frame = s.string("camera_frame")?.unwrap_or(desc.name.as_str());
    let model = s.string("model")?.unwrap_or("");

    // Everything is checked: open the devices.
    let folder =
        FolderCamera::open(&image_dir, camera_options).map_err(|m| s.error("image_dir", m))?;
    if tokio::runtime::Handle::try_current().is_err() {
        return Err(s.error(
            "projector_port",
            "the projector's serial line is opened with tokio: build this sensor inside a tokio \
             runtime"
                .into(),
        ));
    }
    let line = open_serial(port, baud, reply_timeout)
        .map_err(|e| s.error("projector_port", e.to_string()))?;
    let info = SensorInfo {
        name: desc.name.clone(),
        model: model.into(),
        serial: desc.serial.clone().unwrap_or_default(),
        firmware: None,
    };
    let source = ProjectorCameraSource::new(line, port, folder, info, first_pattern, image_timeout);
    let model = ProjectorModel {
        projector,
        t_camera_projector: t_camera_projector.0,
    };
    let mut sensor = StructuredLightSensor::new(source, sequence, camera, model, camera_frame)
        .map_err(|e| match e {
            SensorError::Settings {
                field: "intrinsics",
                message,
            } => field_error(desc, camera_field, message),
            other => s.error("projector", other.to_string()),
        })?;
    sensor
        .set_settings(settings)
        .map_err(|e| s.error("exposure", e.to_string()))?;
    Ok(Box::new(sensor))
}

/// What a `realsense` entry asks for, checked; opened by [`open_realsense`] when the backend is
/// built in.
#[cfg_attr(not(feature = "realsense"), allow(dead_code))]
struct RealSensePlan {
    name: String,
    serial: Option<String>,
    bag: Option<(PathBuf, bool)>,
    width: u32,
    height: u32,
    fps: u32,
    camera_frame: String,
}

fn realsense_sensor(
    desc: &SensorDesc,
    base_dir: &Path,
) -> Result<Box<dyn Sensor>, DescriptionError> {
    let s = Settings::new(desc, "realsense", REALSENSE_KEYS);
    s.check_keys()?;
    // `model` selects the simulated cell's noise model; a real camera reports its own.
    s.string("model")?;
    let width = s.uint("width", 1..=8192)?.unwrap_or(640);
    let height = s.uint("height", 1..=8192)?.unwrap_or(480);
    let fps = s.uint("fps", 1..=1000)?.unwrap_or(30);
    let looping = s.boolean("loop")?;
    let camera_frame = s
        .string("camera_frame")?
        .unwrap_or(desc.name.as_str())
        .to_string();
    if let Some((k, f)) = intrinsics_of(desc, base_dir)? {
        k.check(false).map_err(|m| field_error(desc, f, m))?;
        tracing::warn!(
            sensor = %desc.name,
            "`{f}` of a RealSense is used by the simulated cell only; the camera's own calibration is used"
        );
    }
    let bag = match (&desc.serial, &desc.source) {
        (Some(_), Some(_)) => {
            return Err(field_error(
                desc,
                "source",
                "give `serial` (a live camera) or `source` (a .bag recording), not both".into(),
            ))
        }
        (_, Some(src)) => {
            let path = base_dir.join(src);
            if !path.is_file() {
                return Err(field_error(
                    desc,
                    "source",
                    format!("{}: no such .bag recording", path.display()),
                ));
            }
            Some((path, looping.unwrap_or(false)))
        }
        (_, None) => {
            if looping.is_some() {
                return Err(s.error(
                    "loop",
                    "only a .bag recording (`source`) can loop, not a live camera".into(),
                ));
            }
            None
        }
    };
    if let Some(serial) = &desc.serial {
        if serial.is_empty() || serial.contains('\0') {
            return Err(field_error(
                desc,
                "serial",
                format!("{serial:?} is not a device serial number"),
            ));
        }
    }
    open_realsense(RealSensePlan {
        name: desc.name.clone(),
        serial: desc.serial.clone(),
        bag,
        width,
        height,
        fps,
        camera_frame,
    })
}

#[cfg(feature = "realsense")]
fn open_realsense(plan: RealSensePlan) -> Result<Box<dyn Sensor>, DescriptionError> {
    use super::realsense::{RealSenseOptions, RealSenseSensor, RealSenseSource};
    let source = match plan.bag {
        Some((path, looping)) => RealSenseSource::Bag { path, looping },
        None => RealSenseSource::Device {
            serial: plan.serial,
        },
    };
    let options = RealSenseOptions {
        width: plan.width as usize,
        height: plan.height as usize,
        fps: plan.fps as usize,
        camera_frame: plan.camera_frame,
    };
    let sensor = RealSenseSensor::open(plan.name.clone(), source, options).map_err(|source| {
        DescriptionError::Device {
            name: plan.name,
            source,
        }
    })?;
    Ok(Box::new(sensor))
}

#[cfg(not(feature = "realsense"))]
fn open_realsense(plan: RealSensePlan) -> Result<Box<dyn Sensor>, DescriptionError> {
    Err(DescriptionError::NotBuilt {
        name: plan.name,
        kind: "RealSense".into(),
        how: "build librealsense with `./scripts/realsense-sdk`, then \
              `eval \"$(./scripts/realsense-sdk --env)\"` and rebuild with \
              `cargo build --release -p cell --features drivers/realsense`"
            .into(),
    })
}
