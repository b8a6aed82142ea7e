//! Jobs: capture → localize → transform program → validate → time → execute → monitor →
//! record, each journaled durably.
//!
//! [`runtime`] holds what a job runs on (cell, controller, sensors, calibrations, limits),
//! [`pipeline`] the stages and [`run_job`], [`localize`] and [`execute`] the stages that talk to
//! the sensor and the robot, [`journal`] the durable record.

pub mod execute;
pub mod journal;
pub mod localize;
pub mod pipeline;
pub mod runtime;
pub mod startup;

pub use journal::{Event, JobSummary, Journal, JournalError, Record};
pub use pipeline::{run_job, JobError, JobOutcome, JobRequest, Progress, Stage, StageTime};
pub use runtime::{CellRuntime, JobLimits, SensorCalibration, SharedSensor};
