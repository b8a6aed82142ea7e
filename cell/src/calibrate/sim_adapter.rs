//! The routine's robot and sensor over an in-process `sim::world::World`: joints are set
//! directly (the world's robot reaches its commanded joints in one step) and captures are the
//! world's rendered frames. Used by `cell calibrate --sim` and the tests until the simulated
//! cell's own controller and sensor back-ends are wired in.

use super::routine::Motion;
use cell_types::Intrinsics;
use drivers::sensor::{
    BoxFuture, Frame, Health, Image, Sensor, SensorError, SensorInfo, SensorSettings,
};
use sim::world::World;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

/// The world's robot as a [`Motion`].
pub struct WorldMotion(pub Arc<Mutex<World>>);

impl Motion for WorldMotion {
    fn move_j(&mut self, q: &[f64]) -> anyhow::Result<()> {
        let mut w = self
            .0
            .lock()
            .map_err(|_| anyhow::anyhow!("world lock poisoned"))?;
        w.set_joint_targets(q).map_err(|e| anyhow::anyhow!("{e}"))
    }

    fn wait_settled(&mut self) -> anyhow::Result<Vec<f64>> {
        let mut w = self
            .0
            .lock()
            .map_err(|_| anyhow::anyhow!("world lock poisoned"))?;
        w.step(0.5);
        Ok(w.joints().to_vec())
    }
}

/// One of the world's sensors as a [`Sensor`].
pub struct WorldSensor {
    pub world: Arc<Mutex<World>>,
    pub name: String,
    settings: SensorSettings,
    frames: u64,
}

impl WorldSensor {
    pub fn new(world: Arc<Mutex<World>>, name: &str) -> anyhow::Result<WorldSensor> {
        let known = world
            .lock()
            .map_err(|_| anyhow::anyhow!("world lock poisoned"))?
            .sensor(name)
            .is_some();
        if !known {
            anyhow::bail!("simulated cell has no sensor '{name}'");
        }
        Ok(WorldSensor {
            world,
            name: name.to_string(),
            settings: SensorSettings::default(),
            frames: 0,
        })
    }
}

impl Sensor for WorldSensor {
    fn info(&self) -> SensorInfo {
        SensorInfo {
            name: self.name.clone(),
            model: "sim".into(),
            serial: format!("sim-{}", self.name),
            firmware: None,
        }
    }

    fn intrinsics(&self) -> Intrinsics {
        self.world
            .lock()
            .ok()
            .and_then(|w| w.sensor(&self.name).map(|s| s.intrinsics.clone()))
            .unwrap_or_else(|| Intrinsics::pinhole(1.0, 1.0, 0.0, 0.0))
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
        Health::Ok
    }

    fn capture(&mut self, _timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        self.frames += 1;
        let seed = self.frames;
        let result = (|| {
            let w = self
                .world
                .lock()
                .map_err(|_| SensorError::Capture("world lock poisoned".into()))?;
            let c = w
                .capture(&self.name, seed)
                .ok_or_else(|| SensorError::Disconnected(self.name.clone()))?;
            Ok(Frame {
                timestamp: SystemTime::UNIX_EPOCH + Duration::from_secs_f64(w.time()),
                image: Image::mono(c.width, c.height, c.intensity),
                cloud: c.cloud,
                intrinsics: c.intrinsics,
                camera_frame: self.name.clone(),
            })
        })();
        Box::pin(async move { result })
    }
}
