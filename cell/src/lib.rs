//! The cell controller: cell description, the pose pipeline, jobs, the calibration routine, the
//! startup service and the command-line interface.

pub mod calibrate;
pub mod cli;
pub mod demo;
pub mod jobs;
pub mod pose;
pub mod serve;
