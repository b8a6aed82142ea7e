//! Drivers: the sensor trait and backends, the UR interfaces, serial peripherals.

pub mod ur;
