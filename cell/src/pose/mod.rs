//! The pose pipeline: point clouds, layered ICP, global registration, verification, metrics.
//!
//! Flow: a part's CAD mesh is sampled into a model cloud with normals ([`sample`]); the captured
//! scene is cropped, downsampled and given normals ([`filter`], [`normals`]); an initial pose
//! comes from a caller or from global registration ([`global`]); ICP layers refine it ([`icp`]);
//! the result is verified against per-part thresholds ([`verify`]); a part that arrives in several
//! states (components fitted or not) is told apart at that pose ([`state`]). [`localize`] ties it together,
//! for several parts and instances. Every pose is named `T_a_b` (DESIGN §3); the main result is
//! `T_scene_model`, mapping model (part) coordinates into the scene cloud's frame.

pub mod estimator;
pub mod eval;
pub mod filter;
pub mod frames;
pub mod freespace;
pub mod global;
pub mod icp;
pub mod io;
pub mod kdtree;
pub mod localize;
pub mod mesh;
pub mod metrics;
pub mod normals;
pub mod outline;
pub mod planar;
pub mod ppf;
pub mod sample;
pub mod slide;
pub mod state;
pub mod surface_end;
pub mod synth;
pub mod verify;
pub mod visibility;
pub mod voxel_index;
pub mod warm_nn;
