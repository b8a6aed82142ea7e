//! placeholder
pub mod parts;
pub mod controller;
pub mod sensors;
pub mod world;
