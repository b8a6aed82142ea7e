//! Serial process peripherals (RS-485/RS-232): Modbus RTU.

pub mod config;
pub mod modbus;
