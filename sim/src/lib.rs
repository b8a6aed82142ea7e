//! placeholder
pub mod parts;
pub mod controller;
