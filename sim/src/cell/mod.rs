//! The simulated cell: the rapier world, the UR controller emulator driving its robot, and the
//! simulated sensors, started together from a `cell.toml`.
//!
//! The world's robot follows the emulator's joints: the emulator calls its contact monitor
//! ([`WorldContacts`]) with the next joint vector in every 2 ms cycle in which the arm moves
//! (and when a protective stop is unlocked), which moves the world's robot there and reports
//! contacts, so touching anything raises a protective stop. A sensor additionally reads the
//! emulator's `actual_q` before every frame, so it also sees joints set by other means.
//!
//! Frames: the world and every ground-truth pose are in the robot's `base_link` (the frame of
//! every pose in `cell.toml`); the emulator reports TCP poses in the controller's `base` frame,
//! as a real UR does, using the URDF chain `base` → flange link (`base_link` → flange when the
//! URDF has no `base` link).

use crate::controller::{ChainKinematics, Emulator, EmulatorConfig, EmulatorHandle};
use crate::sensors::device::{RobotSample, RobotStateSource, SimSensorDevice};
use crate::world::monitor::{SharedWorld, WorldContacts};
use crate::world::{World, WorldError};
use cell_types::cell::{CellDescription, Mount};
use cell_types::Pose;
use drivers::sensor::SensorError;
use nalgebra::Isometry3;
use programs::robot::{Robot, UrdfOptions};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, Weak};

#[derive(Debug, thiserror::Error)]
pub enum SimCellError {
    #[error(transparent)]
    World(#[from] WorldError),
    #[error("{file}: controller kinematics: {message}")]
    Kinematics { file: String, message: String },
    #[error("cannot start the UR emulator on {bind}: {source}")]
    Emulator {
        bind: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Sensor(#[from] SensorError),
}

/// Where a simulated sensor is and what it is.
#[derive(Clone, Debug, Serialize)]
pub struct SensorTruth {
    pub mount: &'static str,
    /// Flange-mounted sensors only.
    #[serde(rename = "T_flange_camera", skip_serializing_if = "Option::is_none")]
    pub t_flange_camera: Option<Pose>,
    /// At the current joints.
    #[serde(rename = "T_base_camera")]
    pub t_base_camera: Pose,
    pub intrinsics: cell_types::Intrinsics,
}

/// The ground truth of the world at one instant (poses in `frame`, the robot's `base_link`).
#[derive(Clone, Debug, Serialize)]
pub struct GroundTruth {
    pub frame: String,
    pub seed: u64,
    /// Simulation time (s).
    pub time: f64,
    /// Joint positions (rad), active joints in URDF order.
    pub joints: Vec<f64>,
    pub joint_names: Vec<String>,
    /// `T_base_link` of every robot link.
    pub links: BTreeMap<String, Pose>,
    #[serde(rename = "T_base_flange")]
    pub t_base_flange: Pose,
    /// `T_base_part` of every placed part.
    pub parts: BTreeMap<String, Pose>,
    /// The state of every placed part that has states.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub part_states: BTreeMap<String, String>,
    #[serde(rename = "T_base_target", skip_serializing_if = "Option::is_none")]
    pub t_base_target: Option<Pose>,
    /// `{ cols, rows, square }` of the calibration board.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub board: Option<serde_json::Value>,
    pub sensors: BTreeMap<String, SensorTruth>,
}

impl GroundTruth {
    /// Read everything from the world as it stands.
    pub fn of(world: &World) -> GroundTruth {
        let pose = |p: Isometry3<f64>| Pose::from_isometry(p);
        let robot = world.robot();
        let sensors = world
            .sensors()
            .iter()
            .map(|s| {
                let t_base_camera = world.t_base_camera(&s.name).unwrap_or(s.pose);
                (
                    s.name.clone(),
                    SensorTruth {
                        mount: match s.mount {
                            Mount::Flange => "flange",
                            Mount::World => "world",
                        },
                        t_flange_camera: (s.mount == Mount::Flange).then(|| pose(s.pose)),
                        t_base_camera: pose(t_base_camera),
                        intrinsics: s.intrinsics.clone(),
                    },
                )
            })
            .collect();
        GroundTruth {
            frame: world.base_link().to_string(),
            seed: world.seed,
            time: world.time(),
            joints: world.joints().to_vec(),
            joint_names: robot
                .active_joint_names()
                .into_iter()
                .map(String::from)
                .collect(),
            links: world
                .link_poses()
                .into_iter()
                .map(|(n, p)| (n, pose(p)))
                .collect(),
            t_base_flange: pose(world.t_base_flange()),
            parts: world
                .parts()
                .iter()
                .map(|p| (p.name.clone(), pose(p.t_base_part)))
                .collect(),
            part_states: world
                .parts()
                .iter()
                .filter_map(|p| Some((p.name.clone(), p.state.clone()?)))
                .collect(),
            t_base_target: world.t_base_target().map(pose),
            board: world
                .board()
                .map(|b| serde_json::json!({ "cols": b.cols, "rows": b.rows, "square": b.square })),
            sensors,
        }
    }
}

/// The controller's kinematics from the cell's robot URDF: the chain from the UR controller's
/// `base` frame (or `base_link` where the URDF has none) to the flange link.
pub fn controller_kinematics(desc: &CellDescription) -> Result<ChainKinematics, SimCellError> {
    let file = desc.robot.urdf.display().to_string();
    let err = |message: String| SimCellError::Kinematics {
        file: file.clone(),
        message,
    };
    let robot = Robot::from_urdf_file(
        &desc.robot.urdf,
        &UrdfOptions {
            package_root: desc.robot.package_root.clone(),
            ..Default::default()
        },
    )
    .map_err(|e| err(e.to_string()))?;
    let base = if robot.link_id("base").is_some() {
        "base"
    } else {
        desc.robot.base_link.as_str()
    };
    let chain = robot
        .chain(base, &desc.robot.flange_link)
        .map_err(|e| err(e.to_string()))?;
    ChainKinematics::new(chain).map_err(err)
}

/// A running simulated cell.
pub struct SimCell {
    world: SharedWorld,
    emulator: Arc<EmulatorHandle>,
    sensor_names: Vec<String>,
}

impl SimCell {
    /// Build the world (`seed` overrides `[sim] seed`), put its robot at the controller's
    /// initial joints and start the emulator on `cfg`'s addresses. Must be called inside a
    /// tokio runtime (the emulator's servers run on it).
    pub async fn start(
        desc: &CellDescription,
        seed: Option<u64>,
        cfg: EmulatorConfig,
    ) -> Result<SimCell, SimCellError> {
        let mut world = World::new(desc, seed)?;
        if world.joints().len() != 6 {
            return Err(SimCellError::Kinematics {
                file: desc.robot.urdf.display().to_string(),
                message: format!(
                    "the UR emulator drives 6 joints, the robot has {}",
                    world.joints().len()
                ),
            });
        }
        world.set_joint_targets(&cfg.controller.initial_q)?;
        world.step(0.0);
        let kin = controller_kinematics(desc)?;
        let sensor_names = world.sensors().iter().map(|s| s.name.clone()).collect();
        let world: SharedWorld = Arc::new(Mutex::new(world));
        let bind = cfg.bind.to_string();
        let handle = Emulator::start(
            cfg,
            Box::new(kin),
            Some(Box::new(WorldContacts(world.clone()))),
        )
        .await
        .map_err(|source| SimCellError::Emulator { bind, source })?;
        Ok(SimCell {
            world,
            emulator: Arc::new(handle),
            sensor_names,
        })
    }

    /// The world, shared with the emulator's contact monitor and the sensors.
    pub fn world(&self) -> SharedWorld {
        self.world.clone()
    }

    /// The running emulator (addresses, ground-truth controller state).
    pub fn emulator(&self) -> &EmulatorHandle {
        &self.emulator
    }

    /// Names of the simulated sensors, in `cell.toml` order.
    pub fn sensor_names(&self) -> &[String] {
        &self.sensor_names
    }

    /// The robot state as the sensors see it: the emulator's time and `actual_q`. Holds the
    /// emulator weakly, so sensors do not keep a shut-down controller alive.
    fn robot_source(&self) -> RobotStateSource {
        let weak: Weak<EmulatorHandle> = Arc::downgrade(&self.emulator);
        Arc::new(move || {
            let e = weak.upgrade()?;
            let st = e.state();
            Some(RobotSample {
                time: st.timestamp,
                q: st.actual_q.to_vec(),
            })
        })
    }

    /// A sensor device of the cell (each call opens a new one, as a driver would).
    pub fn sensor(&self, name: &str) -> Result<SimSensorDevice, SensorError> {
        SimSensorDevice::new(self.world.clone(), name, Some(self.robot_source()))
    }

    /// Every sensor of the cell.
    pub fn sensors(&self) -> Result<Vec<SimSensorDevice>, SensorError> {
        self.sensor_names.iter().map(|n| self.sensor(n)).collect()
    }

    /// Ground truth now (after moving the world's robot to the emulator's joints).
    pub fn ground_truth(&self) -> GroundTruth {
        let st = self.emulator().state();
        let mut w = match self.world.lock() {
            Ok(w) => w,
            Err(p) => p.into_inner(),
        };
        if w.set_joint_targets(&st.actual_q).is_ok() {
            w.step(0.0);
        }
        let mut gt = GroundTruth::of(&w);
        gt.time = st.timestamp;
        gt
    }

    /// Stop the controller and its servers. Sensors still render the world at the last joints
    /// and report degraded health.
    pub fn shutdown(self) {
        match Arc::try_unwrap(self.emulator) {
            Ok(h) => h.shutdown(),
            // A capture in flight holds the handle for a moment; the emulator stops when it
            // lets go (`EmulatorHandle` stops everything on drop).
            Err(e) => drop(e),
        }
    }
}
