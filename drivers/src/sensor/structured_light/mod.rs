//! Structured light: the projected pattern sequence (Gray code plus phase shift), its decoding
//! into projector columns with shadow and low-contrast masks, and camera–projector
//! triangulation into an ordered cloud.
//!
//! The flow is `PatternSequence` → the projector shows each frame while the camera captures it
//! → [`decode`] → [`Triangulator::cloud`]. On hardware the frames come from
//! [`ProjectorCameraSource`] (a projector/trigger controller on a serial line plus a triggered
//! camera, e.g. [`FolderCamera`]); the simulated cell renders the frames a real camera would see
//! (`sim::structured_light`), so the chain is exercised end to end without hardware.

pub mod camera;
pub mod decode;
pub mod patterns;
pub mod projector_camera;
pub mod sensor;
pub mod triangulate;

pub use camera::{CameraImage, FolderCamera, FolderCameraOptions, TriggeredCamera};
pub use decode::{decode, DecodeError, DecodeOptions, Decoded, PixelStatus, Sample};
pub use patterns::{Pattern, PatternError, PatternSequence};
pub use projector_camera::ProjectorCameraSource;
pub use sensor::{Acquisition, PatternSource, StructuredLightSensor};
pub use triangulate::{ProjectorModel, TriangulateError, Triangulator};
