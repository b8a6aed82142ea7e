//! placeholder
pub mod controller;
pub mod parts;
pub mod sensors;
pub mod structured_light;
pub mod world;
