//! Drivers: the sensor trait and backends, point-cloud files, the UR interfaces, serial
//! peripherals.

pub mod cloud_file;
pub mod sensor;
pub mod serial;
pub mod ur;
