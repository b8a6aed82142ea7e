//! Hand-eye calibration: closed-form solvers (AX=XB and AX=ZB), PnP, joint refinement over
//! target observations, a global-optimality certificate, checkerboard detection and intrinsic
//! calibration.
//!
//! Frames follow DESIGN §3: `T_a_b` maps frame `b` to frame `a`. The camera frame is OpenCV's
//! (x right, y down, z forward); the target frame has the board's inner corners in its z = 0
//! plane, corner k at ((k % cols)·square, (k / cols)·square, 0).

pub mod certificate;
pub mod cloud_corners;
pub mod detect;
pub mod epnp;
pub mod handeye;
pub mod intrinsics;
pub mod lm;
pub mod pnp;
pub mod refine;
pub mod registration;
pub mod render;
pub mod se3;
pub mod sqpnp;
pub mod synth;

pub use handeye::{solve_pairs, HandEyeOptions, HandEyeSolution, Method, PosePair, Setup};

/// Why a calibration step failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    /// The input is malformed (counts, non-finite values, sizes).
    #[error("invalid input: {0}")]
    Input(String),
    /// The data cannot determine the answer (e.g. motions about one axis only).
    #[error("degenerate data: {0}")]
    Degenerate(String),
    /// The calibration target was not found (or only partly).
    #[error("target not found: {0}")]
    NotFound(String),
    /// A numerical solver failed.
    #[error("solver failed: {0}")]
    Solver(String),
}

// Link the system OpenBLAS that clarabel's SDP cone uses.
use openblas_src as _;
