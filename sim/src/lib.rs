//! placeholder
pub mod cell;
pub mod controller;
pub mod dataset;
pub mod parts;
pub mod peripherals;
pub mod sensors;
pub mod structured_light;
pub mod world;
