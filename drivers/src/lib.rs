//! Drivers: the sensor trait and backends, the UR interfaces, serial peripherals.

pub mod sensor;
pub mod serial;
pub mod ur;
