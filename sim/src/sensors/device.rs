//! The simulated sensors behind the drivers' [`Sensor`] trait.
//!
//! A [`SimSensorDevice`] renders the shared rapier world as it is at the moment of the capture:
//! before each frame it moves the world's robot to the joints the robot reports now (the
//! emulator's `actual_q`, through a [`RobotStateSource`]), so an eye-in-hand camera follows the
//! flange and robot links appear in every view. The frame's timestamp is the simulation clock
//! (the controller's time, else the world's) mapped onto the UNIX epoch.

use super::{render_with_rays, Capture, Model, V3};
use crate::world::monitor::SharedWorld;
use crate::world::{SimSensor, World};
use cell_types::cell::{Mount, SensorKind};
use cell_types::{Intrinsics, PointCloud};
use drivers::sensor::{
    BoxFuture, Frame, Health, Image, Sensor, SensorError, SensorInfo, SensorSettings,
};
use nalgebra::Isometry3;
use std::sync::{Arc, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

/// The robot as it is now: simulation time (s) and joint positions (rad, URDF order).
#[derive(Clone, Debug, PartialEq)]
pub struct RobotSample {
    pub time: f64,
    pub q: Vec<f64>,
}

/// Where a simulated sensor learns the robot's current joints; `None` when the source is gone
/// (e.g. the emulator was shut down): the world's last joints are used and health degrades.
pub type RobotStateSource = Arc<dyn Fn() -> Option<RobotSample> + Send + Sync>;

/// Default capture settings of the exposure the renderer's intensities correspond to.
const NOMINAL_EXPOSURE: f64 = 0.01;

/// One simulated 3-D camera of the shared world.
pub struct SimSensorDevice {
    world: SharedWorld,
    name: String,
    info: SensorInfo,
    intrinsics: Intrinsics,
    model: Model,
    settings: SensorSettings,
    source: Option<RobotStateSource>,
    /// Unit ray per pixel (camera frame), computed once: inverting the distortion per pixel
    /// costs as much as a sizeable part of the ray casting.
    rays: Arc<Vec<V3>>,
    frames: u64,
    last_error: Option<String>,
}

/// Physical range of a measurement model (m, along z).
fn model_range(model: &Model) -> (f64, f64) {
    match model {
        Model::Ideal => (0.0, 100.0),
        Model::StructuredLight(s) => (s.min_range, s.max_range),
        Model::Realsense(r) => (r.min_range, r.max_range),
    }
}

fn model_name(s: &SimSensor) -> String {
    match (&s.model, s.kind) {
        (Model::StructuredLight(_), _) => "sim structured light (Zivid-class)".into(),
        (Model::Realsense(r), _) => {
            if (r.baseline - 0.055).abs() < 1e-9 {
                "sim RealSense D415".into()
            } else {
                "sim RealSense D435".into()
            }
        }
        (Model::Ideal, SensorKind::Sim) => "sim ideal depth camera".into(),
        (Model::Ideal, k) => format!("sim ideal depth camera ({k:?})"),
    }
}

/// A stable serial number from the sensor's name and the world seed (FNV-1a).
fn serial(name: &str, seed: u64) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes().chain(seed.to_le_bytes()) {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("SIM-{:012X}", h & 0xFFFF_FFFF_FFFF)
}

fn lock(world: &SharedWorld) -> MutexGuard<'_, World> {
    match world.lock() {
        Ok(w) => w,
        // A panic elsewhere while holding the lock leaves the world as it was; keep serving.
        Err(poisoned) => poisoned.into_inner(),
    }
}

impl SimSensorDevice {
    /// The sensor `name` of the world. Without `source` the world's robot is rendered where it
    /// stands (set it with `World::set_joint_targets` + `World::step`).
    pub fn new(
        world: SharedWorld,
        name: &str,
        source: Option<RobotStateSource>,
    ) -> Result<SimSensorDevice, SensorError> {
        let (sensor, seed) = {
            let w = lock(&world);
            let s = w.sensor(name).cloned().ok_or_else(|| {
                SensorError::Disconnected(format!(
                    "the simulated cell has no sensor `{name}` (it has: {})",
                    w.sensors()
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?;
            (s, w.seed)
        };
        let (width, height) = match (sensor.intrinsics.width, sensor.intrinsics.height) {
            (Some(w), Some(h)) if w > 0 && h > 0 => (w, h),
            _ => {
                return Err(SensorError::Settings {
                    field: "intrinsics",
                    message: format!("sensor `{name}` needs a positive width and height"),
                })
            }
        };
        let (min_range, max_range) = model_range(&sensor.model);
        let settings = SensorSettings {
            exposure: NOMINAL_EXPOSURE,
            gain: 1.0,
            min_range,
            max_range,
            normals: true,
        };
        let rays = Arc::new(super::pixel_rays(&sensor.intrinsics, width, height));
        Ok(SimSensorDevice {
            info: SensorInfo {
                name: name.to_string(),
                model: model_name(&sensor),
                serial: serial(name, seed),
                firmware: Some(format!("sim {}", env!("CARGO_PKG_VERSION"))),
            },
            intrinsics: sensor.intrinsics.clone(),
            model: sensor.model.clone(),
            world,
            name: name.to_string(),
            settings,
            source,
            rays,
            frames: 0,
            last_error: None,
        })
    }

    /// How the sensor is mounted and `T_flange_camera` (flange) or `T_base_camera` (world).
    pub fn mount(&self) -> Option<(Mount, Isometry3<f64>)> {
        lock(&self.world)
            .sensor(&self.name)
            .map(|s| (s.mount, s.pose))
    }

    /// Render one capture now, with everything the renderer knows (true depth, labels), and
    /// the simulation time of the exposure. Settings are applied (range, gain, normals).
    pub fn render_capture(&mut self) -> Result<(Capture, f64), SensorError> {
        let sample = self.source.as_ref().and_then(|s| s());
        if self.source.is_some() && sample.is_none() {
            self.last_error = Some("robot state unavailable (controller stopped)".into());
        } else {
            self.last_error = None;
        }
        // Hold the world only to pose the robot and snapshot the scene: the controller's
        // 500 Hz contact monitor shares this lock, and rendering takes far longer than 2 ms.
        let (scene, t_base_camera, seed, time) = {
            let mut w = lock(&self.world);
            if let Some(s) = &sample {
                w.set_joint_targets(&s.q).map_err(|e| {
                    SensorError::Capture(format!("robot joints from the controller: {e}"))
                })?;
                w.step(0.0);
            }
            let t = w.t_base_camera(&self.name).ok_or_else(|| {
                SensorError::Disconnected(format!("sensor `{}` left the world", self.name))
            })?;
            let time = sample.as_ref().map(|s| s.time).unwrap_or(w.time());
            (w.scene(), t, w.seed, time)
        };
        let (width, height) = (
            self.intrinsics.width.unwrap_or(0),
            self.intrinsics.height.unwrap_or(0),
        );
        // Different noise in every frame, the same frames for the same seed.
        let frame_seed = seed ^ self.frames.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.frames += 1;
        let mut c = render_with_rays(
            &scene,
            &t_base_camera,
            &self.intrinsics,
            width,
            height,
            &self.rays,
            &self.model,
            frame_seed,
        );
        self.apply_settings(&mut c);
        Ok((c, time))
    }

    fn apply_settings(&self, c: &mut Capture) {
        let s = &self.settings;
        let (lo, hi) = (s.min_range as f32, s.max_range as f32);
        let nan = [f32::NAN; 3];
        for i in 0..c.cloud.points.len() {
            let z = c.cloud.points[i][2];
            if z.is_finite() && (z < lo || z > hi) {
                c.cloud.points[i] = nan;
                if let Some(n) = c.cloud.normals.as_mut() {
                    n[i] = nan;
                }
                c.depth[i] = f32::NAN;
            }
        }
        if !s.normals {
            c.cloud.normals = None;
        }
        let scale = s.exposure / NOMINAL_EXPOSURE * s.gain;
        if (scale - 1.0).abs() > 1e-12 {
            for v in &mut c.intensity {
                *v = (*v as f64 * scale).round().clamp(0.0, 255.0) as u8;
            }
        }
        c.cloud.frame = self.name.clone();
    }
}

/// The frame a capture returns through the trait.
fn to_frame(c: Capture, time: f64, camera_frame: &str) -> Frame {
    let Capture {
        width,
        height,
        intrinsics,
        cloud,
        intensity,
        ..
    } = c;
    Frame {
        timestamp: SystemTime::UNIX_EPOCH + Duration::from_secs_f64(time.max(0.0)),
        cloud: PointCloud {
            frame: camera_frame.to_string(),
            ..cloud
        },
        image: Image::mono(width, height, intensity),
        intrinsics,
        camera_frame: camera_frame.to_string(),
    }
}

impl Sensor for SimSensorDevice {
    fn info(&self) -> SensorInfo {
        self.info.clone()
    }

    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics.clone()
    }

    fn settings(&self) -> SensorSettings {
        self.settings.clone()
    }

    fn set_settings(&mut self, settings: SensorSettings) -> Result<(), SensorError> {
        settings.validate()?;
        let (lo, hi) = model_range(&self.model);
        if settings.max_range > hi + 1e-12 || settings.min_range < lo - 1e-12 {
            // The simulated hardware measures nothing outside its physical range; say so
            // instead of silently returning less than was asked for.
            return Err(SensorError::Settings {
                field: if settings.max_range > hi + 1e-12 {
                    "max_range"
                } else {
                    "min_range"
                },
                message: format!(
                    "{} measures between {lo} m and {hi} m; asked for [{}, {}] m",
                    self.info.model, settings.min_range, settings.max_range
                ),
            });
        }
        self.settings = settings;
        Ok(())
    }

    fn health(&self) -> Health {
        let w = lock(&self.world);
        if w.sensor(&self.name).is_none() {
            return Health::Failed(format!("sensor `{}` is not in the world", self.name));
        }
        drop(w);
        if self.source.as_ref().is_some_and(|s| s().is_none()) {
            return Health::Degraded(
                "robot state unavailable (controller stopped): rendering the last joints".into(),
            );
        }
        match &self.last_error {
            Some(e) => Health::Degraded(e.clone()),
            None => Health::Ok,
        }
    }

    fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        Box::pin(async move {
            let start = Instant::now();
            // Rendering is CPU-bound (rayon); run it off the async executor and stop waiting
            // when the timeout passes (the frame is then dropped, as a driver drops a late one).
            let mut dev = SimSensorDevice {
                world: self.world.clone(),
                name: self.name.clone(),
                info: self.info.clone(),
                intrinsics: self.intrinsics.clone(),
                model: self.model.clone(),
                settings: self.settings.clone(),
                source: self.source.clone(),
                rays: self.rays.clone(),
                frames: self.frames,
                last_error: None,
            };
            self.frames += 1;
            let job = tokio::task::spawn_blocking(move || {
                let r = dev.render_capture();
                (r, dev.last_error)
            });
            let (result, last_error) = match tokio::time::timeout(timeout, job).await {
                Err(_) => return Err(SensorError::Timeout(timeout)),
                Ok(Err(e)) => return Err(SensorError::Capture(format!("render task: {e}"))),
                Ok(Ok(r)) => r,
            };
            self.last_error = last_error;
            let (c, time) = result?;
            if start.elapsed() > timeout {
                return Err(SensorError::Timeout(timeout));
            }
            let frame = to_frame(c, time, &self.name);
            frame.check().map_err(SensorError::Capture)?;
            Ok(frame)
        })
    }
}
