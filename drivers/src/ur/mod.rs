//! Universal Robots interfaces: RTDE, dashboard server, script port, the cell's control program.

pub mod rtde;
