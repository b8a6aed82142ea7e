//! The hand-eye calibration routine (`cell calibrate`): plan views of the board that the robot
//! can reach without collision ([`plan`]), drive there, capture, detect, solve and verify on
//! held-back views ([`routine`]), and keep the calibration file only if it is not worse than
//! the one it would replace ([`record`]).

pub mod context;
pub mod plan;
pub mod record;
pub mod routine;
pub mod sim_adapter;
pub mod ur_motion;

pub use context::CellContext;
pub use plan::{plan_views, Nominal, PlanOptions, PlannedView};
pub use record::{write_calibration, WriteOutcome};
pub use routine::{execute, Motion, Progress, RoutineOptions};
