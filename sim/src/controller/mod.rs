//! Emulated UR e-Series controller: URScript interpreter, 500 Hz kinematic UR5e,
//! dashboard, script and RTDE servers.
//!
//! Start one in-process with [`Emulator::start`]; it speaks the real UR interfaces
//! (`../shared/reference/ur-interfaces.md`) on loopback.

pub mod blend;
pub mod client_interface;
pub mod collision_monitor;
pub mod core;
pub mod dashboard;
pub mod kinematics;
pub mod motion;
pub mod rtde;
pub mod script;
pub mod server;
pub mod state;

pub use self::core::{ContactEvent, Controller, ControllerConfig, TextMsg, DT};
pub use collision_monitor::CollisionMonitor;
pub use kinematics::{ArmKinematics, BoxContactMonitor, ChainKinematics, ContactMonitor};
pub use server::{Emulator, EmulatorConfig, EmulatorHandle, LoopStats};
pub use state::{robot_mode, runtime_state, safety_mode, RobotState};
