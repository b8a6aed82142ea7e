//! RTDE (Real-Time Data Exchange, port 30004): codec, variable table, typed recipes, client.
//!
//! The codec is server-side capable (the emulator in `sim` reuses it): every package encodes and
//! decodes in both directions for protocol versions 1 and 2.

pub mod client;
pub mod codec;
pub mod recipe;
pub mod types;
pub mod vars;

pub use codec::{
    read_package, split_frame, ClientPackage, CodecError, ControllerVersion, Frame, MessageLevel,
    ProtocolVersion, ReadError, RobotPackage, SetupField, TextMessage,
};
pub use recipe::{validate_fields, Direction, Recipe, RecipeError};
pub use types::{RtdeType, Value, VarType};

/// The RTDE TCP port.
pub const RTDE_PORT: u16 = 30004;
pub use client::{
    Backoff, InputSpec, InputWriter, LinkState, RtdeClient, RtdeConfig, RtdeError, RtdeStats,
    Snapshot,
};
