//! Universal Robots interfaces: RTDE, dashboard server, script port, the cell's control program.

pub mod control;
pub mod dashboard;
pub mod enums;
pub mod rtde;
pub mod script;
pub mod stream;

pub use enums::{RobotMode, RuntimeState, SafetyMode};
