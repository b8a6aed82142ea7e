//! Universal Robots interfaces: RTDE, dashboard server, script port, the cell's control program.

pub mod dashboard;
pub mod enums;
pub mod rtde;

pub use enums::{RobotMode, RuntimeState, SafetyMode};
