//! placeholder
pub mod parts;
