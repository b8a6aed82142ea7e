//! RTDE package codec (reference §2), both directions, protocol versions 1 and 2.
//!
//! Every package is `u16 package_size` (whole package, header included) + `u8 package_type` +
//! payload, big-endian. [`ClientPackage`] is what a client sends (the emulator decodes it),
//! [`RobotPackage`] is what the controller sends (the client decodes it); both encode and decode.

use super::types::VarType;
use tokio::io::{AsyncRead, AsyncReadExt};

/// Header length: u16 size + u8 type.
pub const HEADER_LEN: usize = 3;
/// Largest package the u16 size field can describe.
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;
/// The manual's limit on a recipe's comma-separated name list.
pub const MAX_RECIPE_NAMES_LEN: usize = 2048;

/// Package type letters.
pub mod ptype {
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    pub const TEXT_MESSAGE: u8 = b'M';
    pub const DATA_PACKAGE: u8 = b'U';
    pub const CONTROL_PACKAGE_SETUP_OUTPUTS: u8 = b'O';
    pub const CONTROL_PACKAGE_SETUP_INPUTS: u8 = b'I';
    pub const CONTROL_PACKAGE_START: u8 = b'S';
    pub const CONTROL_PACKAGE_PAUSE: u8 = b'P';
    pub const ALL: [u8; 8] = [b'V', b'v', b'M', b'U', b'O', b'I', b'S', b'P'];
}

/// Malformed or short input, or a value that cannot be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("short package: needed {needed} more bytes, got {got}")]
    Truncated { needed: usize, got: usize },
    #[error("bad package_size {0}: must be at least 3 (the header)")]
    BadSize(u16),
    #[error("unknown package type 0x{0:02x}")]
    UnknownPackageType(u8),
    #[error("package '{package}': payload of {got} bytes, expected {expected}")]
    PayloadLength {
        package: char,
        expected: usize,
        got: usize,
    },
    #[error("data package: {got} value bytes, the recipe needs {expected}")]
    DataLength { expected: usize, got: usize },
    #[error("BOOL field with byte value {0} (must be 0 or 1)")]
    BadBool(u8),
    #[error("unknown RTDE type name {0:?} in setup reply")]
    UnknownTypeName(String),
    #[error("package '{package}': {what} is not ASCII text")]
    NotAscii { package: char, what: &'static str },
    #[error("{what} is {len} bytes, the limit is {max}")]
    TooLong {
        what: &'static str,
        len: usize,
        max: usize,
    },
    #[error("package '{package}': {extra} unexpected trailing bytes")]
    Trailing { package: char, extra: usize },
    #[error("protocol version {0} is not supported (only 1 and 2)")]
    BadProtocolVersion(u16),
}

/// RTDE protocol version negotiated with `V`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ProtocolVersion {
    V1 = 1,
    V2 = 2,
}

impl ProtocolVersion {
    pub fn from_u16(v: u16) -> Result<Self, CodecError> {
        match v {
            1 => Ok(ProtocolVersion::V1),
            2 => Ok(ProtocolVersion::V2),
            _ => Err(CodecError::BadProtocolVersion(v)),
        }
    }
    pub fn as_u16(self) -> u16 {
        self as u16
    }
}

/// URControl version from `v`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl ControllerVersion {
    /// e-Series (major ≥ 5) streams up to 500 Hz, CB3 up to 125 Hz.
    pub fn max_frequency(&self) -> f64 {
        if self.major >= 5 {
            500.0
        } else {
            125.0
        }
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// Text message level (0 EXCEPTION, 1 ERROR, 2 WARNING, 3 INFO).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageLevel {
    Exception,
    Error,
    Warning,
    Info,
    Other(u8),
}

impl MessageLevel {
    pub fn from_u8(b: u8) -> Self {
        match b {
            0 => MessageLevel::Exception,
            1 => MessageLevel::Error,
            2 => MessageLevel::Warning,
            3 => MessageLevel::Info,
            o => MessageLevel::Other(o),
        }
    }
    pub fn as_u8(self) -> u8 {
        match self {
            MessageLevel::Exception => 0,
            MessageLevel::Error => 1,
            MessageLevel::Warning => 2,
            MessageLevel::Info => 3,
            MessageLevel::Other(o) => o,
        }
    }
}

/// `M` text message. In protocol v1 there is no source (decoded as empty, not encoded).
#[derive(Debug, Clone, PartialEq)]
pub struct TextMessage {
    pub level: MessageLevel,
    pub message: String,
    pub source: String,
}

/// One entry of a setup reply's types string.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetupField {
    Type(VarType),
    /// The controller does not know the variable name.
    NotFound,
    /// Another RTDE client owns this input.
    InUse,
}

impl SetupField {
    pub fn name(&self) -> &'static str {
        match self {
            SetupField::Type(t) => t.name(),
            SetupField::NotFound => "NOT_FOUND",
            SetupField::InUse => "IN_USE",
        }
    }
    pub fn parse(s: &str) -> Result<Self, CodecError> {
        match s {
            "NOT_FOUND" => Ok(SetupField::NotFound),
            "IN_USE" => Ok(SetupField::InUse),
            _ => VarType::from_name(s)
                .map(SetupField::Type)
                .ok_or_else(|| CodecError::UnknownTypeName(s.to_string())),
        }
    }
}

/// A package sent by the client (PC) to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientPackage {
    /// `V`: the version the client asks for.
    RequestProtocolVersion(u16),
    /// `v`
    GetUrControlVersion,
    /// `M`
    TextMessage(TextMessage),
    /// `O`: the frequency is present in v2 (Some) and absent in v1 (None).
    SetupOutputs {
        frequency: Option<f64>,
        variables: Vec<String>,
    },
    /// `I`
    SetupInputs { variables: Vec<String> },
    /// `S`
    Start,
    /// `P`
    Pause,
    /// `U`: input recipe id, then the encoded values.
    Data { recipe_id: u8, payload: Vec<u8> },
}

/// A package sent by the controller to the client.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotPackage {
    /// `V` reply.
    ProtocolVersionAccepted(bool),
    /// `v` reply.
    UrControlVersion(ControllerVersion),
    /// `M`
    TextMessage(TextMessage),
    /// `O` reply: recipe id in v2 (Some), none in v1.
    SetupOutputs {
        recipe_id: Option<u8>,
        fields: Vec<SetupField>,
    },
    /// `I` reply.
    SetupInputs {
        recipe_id: u8,
        fields: Vec<SetupField>,
    },
    /// `S` reply.
    Start(bool),
    /// `P` reply.
    Pause(bool),
    /// `U`: output recipe id in v2 (Some), none in v1, then the encoded values.
    Data {
        recipe_id: Option<u8>,
        payload: Vec<u8>,
    },
}

/// Starts a package in `out` (clears it) and returns the position of the size field.
fn begin(out: &mut Vec<u8>, t: u8) {
    out.clear();
    out.extend_from_slice(&[0, 0, t]);
}

/// Writes the final size into the header.
fn finish(out: &mut [u8]) -> Result<(), CodecError> {
    let len = out.len();
    if len > MAX_PACKAGE_LEN {
        return Err(CodecError::TooLong {
            what: "package",
            len,
            max: MAX_PACKAGE_LEN,
        });
    }
    out[0..2].copy_from_slice(&(len as u16).to_be_bytes());
    Ok(())
}

/// Writes the header and the recipe id of a data package into `out` (cleared first); append the
/// values and call [`finish_data`]. Used by allocation-free writers with a reused buffer.
pub fn begin_data(out: &mut Vec<u8>, recipe_id: Option<u8>) {
    begin(out, ptype::DATA_PACKAGE);
    if let Some(id) = recipe_id {
        out.push(id);
    }
}

/// Completes a package begun with [`begin_data`].
pub fn finish_data(out: &mut [u8]) -> Result<(), CodecError> {
    finish(out)
}

fn short_text(out: &mut Vec<u8>, s: &str, what: &'static str) -> Result<(), CodecError> {
    if s.len() > 255 {
        return Err(CodecError::TooLong {
            what,
            len: s.len(),
            max: 255,
        });
    }
    out.push(s.len() as u8);
    out.extend_from_slice(s.as_bytes());
    Ok(())
}

fn encode_text(out: &mut Vec<u8>, m: &TextMessage, v: ProtocolVersion) -> Result<(), CodecError> {
    match v {
        ProtocolVersion::V2 => {
            short_text(out, &m.message, "text message")?;
            short_text(out, &m.source, "text message source")?;
            out.push(m.level.as_u8());
        }
        ProtocolVersion::V1 => {
            out.push(m.level.as_u8());
            out.extend_from_slice(m.message.as_bytes());
        }
    }
    Ok(())
}

fn names(out: &mut Vec<u8>, vars: &[String]) -> Result<(), CodecError> {
    let start = out.len();
    for (i, n) in vars.iter().enumerate() {
        if !n.is_ascii() || n.contains(',') {
            return Err(CodecError::NotAscii {
                package: 'O',
                what: "variable name",
            });
        }
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(n.as_bytes());
    }
    let len = out.len() - start;
    if len > MAX_RECIPE_NAMES_LEN {
        return Err(CodecError::TooLong {
            what: "recipe variable list",
            len,
            max: MAX_RECIPE_NAMES_LEN,
        });
    }
    Ok(())
}

fn types_string(out: &mut Vec<u8>, fields: &[SetupField]) {
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(f.name().as_bytes());
    }
}

impl ClientPackage {
    pub fn package_type(&self) -> u8 {
        match self {
            ClientPackage::RequestProtocolVersion(_) => ptype::REQUEST_PROTOCOL_VERSION,
            ClientPackage::GetUrControlVersion => ptype::GET_URCONTROL_VERSION,
            ClientPackage::TextMessage(_) => ptype::TEXT_MESSAGE,
            ClientPackage::SetupOutputs { .. } => ptype::CONTROL_PACKAGE_SETUP_OUTPUTS,
            ClientPackage::SetupInputs { .. } => ptype::CONTROL_PACKAGE_SETUP_INPUTS,
            ClientPackage::Start => ptype::CONTROL_PACKAGE_START,
            ClientPackage::Pause => ptype::CONTROL_PACKAGE_PAUSE,
            ClientPackage::Data { .. } => ptype::DATA_PACKAGE,
        }
    }

    /// Encodes the whole package (header included) into `out`, which is cleared first.
    /// `O` must carry a frequency in v2 and none in v1.
    pub fn encode_into(&self, v: ProtocolVersion, out: &mut Vec<u8>) -> Result<(), CodecError> {
        begin(out, self.package_type());
        match self {
            ClientPackage::RequestProtocolVersion(p) => out.extend_from_slice(&p.to_be_bytes()),
            ClientPackage::GetUrControlVersion | ClientPackage::Start | ClientPackage::Pause => {}
            ClientPackage::TextMessage(m) => encode_text(out, m, v)?,
            ClientPackage::SetupOutputs {
                frequency,
                variables,
            } => {
                match (v, frequency) {
                    (ProtocolVersion::V2, Some(f)) => out.extend_from_slice(&f.to_be_bytes()),
                    (ProtocolVersion::V1, None) => {}
                    (ProtocolVersion::V2, None) => {
                        return Err(CodecError::PayloadLength {
                            package: 'O',
                            expected: 8,
                            got: 0,
                        })
                    }
                    (ProtocolVersion::V1, Some(_)) => {
                        return Err(CodecError::BadProtocolVersion(1));
                    }
                }
                names(out, variables)?;
            }
            ClientPackage::SetupInputs { variables } => names(out, variables)?,
            ClientPackage::Data { recipe_id, payload } => {
                out.push(*recipe_id);
                out.extend_from_slice(payload);
            }
        }
        finish(out)
    }

    pub fn encode(&self, v: ProtocolVersion) -> Result<Vec<u8>, CodecError> {
        let mut out = Vec::new();
        self.encode_into(v, &mut out)?;
        Ok(out)
    }

    /// Decodes a payload of the given type (as the controller/emulator does).
    pub fn decode(t: u8, p: &[u8], v: ProtocolVersion) -> Result<Self, CodecError> {
        let c = t as char;
        Ok(match t {
            ptype::REQUEST_PROTOCOL_VERSION => {
                exact(c, p, 2)?;
                ClientPackage::RequestProtocolVersion(u16::from_be_bytes([p[0], p[1]]))
            }
            ptype::GET_URCONTROL_VERSION => {
                exact(c, p, 0)?;
                ClientPackage::GetUrControlVersion
            }
            ptype::CONTROL_PACKAGE_START => {
                exact(c, p, 0)?;
                ClientPackage::Start
            }
            ptype::CONTROL_PACKAGE_PAUSE => {
                exact(c, p, 0)?;
                ClientPackage::Pause
            }
            ptype::TEXT_MESSAGE => ClientPackage::TextMessage(decode_text(p, v)?),
            ptype::CONTROL_PACKAGE_SETUP_OUTPUTS => {
                let (frequency, rest) = match v {
                    ProtocolVersion::V2 => {
                        at_least(c, p, 8)?;
                        let mut f = [0u8; 8];
                        f.copy_from_slice(&p[..8]);
                        (Some(f64::from_be_bytes(f)), &p[8..])
                    }
                    ProtocolVersion::V1 => (None, p),
                };
                ClientPackage::SetupOutputs {
                    frequency,
                    variables: split_names(c, rest)?,
                }
            }
            ptype::CONTROL_PACKAGE_SETUP_INPUTS => ClientPackage::SetupInputs {
                variables: split_names(c, p)?,
            },
            ptype::DATA_PACKAGE => {
                at_least(c, p, 1)?;
                ClientPackage::Data {
                    recipe_id: p[0],
                    payload: p[1..].to_vec(),
                }
            }
            other => return Err(CodecError::UnknownPackageType(other)),
        })
    }
}

impl RobotPackage {
    pub fn package_type(&self) -> u8 {
        match self {
            RobotPackage::ProtocolVersionAccepted(_) => ptype::REQUEST_PROTOCOL_VERSION,
            RobotPackage::UrControlVersion(_) => ptype::GET_URCONTROL_VERSION,
            RobotPackage::TextMessage(_) => ptype::TEXT_MESSAGE,
            RobotPackage::SetupOutputs { .. } => ptype::CONTROL_PACKAGE_SETUP_OUTPUTS,
            RobotPackage::SetupInputs { .. } => ptype::CONTROL_PACKAGE_SETUP_INPUTS,
            RobotPackage::Start(_) => ptype::CONTROL_PACKAGE_START,
            RobotPackage::Pause(_) => ptype::CONTROL_PACKAGE_PAUSE,
            RobotPackage::Data { .. } => ptype::DATA_PACKAGE,
        }
    }

    /// Encodes the whole package into `out` (cleared first). In v1, `O` replies and `U` packages
    /// have no recipe id (`None`); in v2 they must have one.
    pub fn encode_into(&self, v: ProtocolVersion, out: &mut Vec<u8>) -> Result<(), CodecError> {
        begin(out, self.package_type());
        let id_for = |id: &Option<u8>, c: char| -> Result<Option<u8>, CodecError> {
            match (v, id) {
                (ProtocolVersion::V2, Some(i)) => Ok(Some(*i)),
                (ProtocolVersion::V1, None) => Ok(None),
                (ProtocolVersion::V2, None) => Err(CodecError::PayloadLength {
                    package: c,
                    expected: 1,
                    got: 0,
                }),
                (ProtocolVersion::V1, Some(_)) => Err(CodecError::BadProtocolVersion(1)),
            }
        };
        match self {
            RobotPackage::ProtocolVersionAccepted(a)
            | RobotPackage::Start(a)
            | RobotPackage::Pause(a) => out.push(u8::from(*a)),
            RobotPackage::UrControlVersion(cv) => {
                for x in [cv.major, cv.minor, cv.bugfix, cv.build] {
                    out.extend_from_slice(&x.to_be_bytes());
                }
            }
            RobotPackage::TextMessage(m) => encode_text(out, m, v)?,
            RobotPackage::SetupOutputs { recipe_id, fields } => {
                if let Some(id) = id_for(recipe_id, 'O')? {
                    out.push(id);
                }
                types_string(out, fields);
            }
            RobotPackage::SetupInputs { recipe_id, fields } => {
                out.push(*recipe_id);
                types_string(out, fields);
            }
            RobotPackage::Data { recipe_id, payload } => {
                if let Some(id) = id_for(recipe_id, 'U')? {
                    out.push(id);
                }
                out.extend_from_slice(payload);
            }
        }
        finish(out)
    }

    pub fn encode(&self, v: ProtocolVersion) -> Result<Vec<u8>, CodecError> {
        let mut out = Vec::new();
        self.encode_into(v, &mut out)?;
        Ok(out)
    }

    /// Decodes a payload of the given type (as the client does).
    pub fn decode(t: u8, p: &[u8], v: ProtocolVersion) -> Result<Self, CodecError> {
        let c = t as char;
        Ok(match t {
            ptype::REQUEST_PROTOCOL_VERSION => {
                RobotPackage::ProtocolVersionAccepted(decode_accepted(c, p)?)
            }
            ptype::CONTROL_PACKAGE_START => RobotPackage::Start(decode_accepted(c, p)?),
            ptype::CONTROL_PACKAGE_PAUSE => RobotPackage::Pause(decode_accepted(c, p)?),
            ptype::GET_URCONTROL_VERSION => {
                exact(c, p, 16)?;
                let w = |i: usize| u32::from_be_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
                RobotPackage::UrControlVersion(ControllerVersion {
                    major: w(0),
                    minor: w(4),
                    bugfix: w(8),
                    build: w(12),
                })
            }
            ptype::TEXT_MESSAGE => RobotPackage::TextMessage(decode_text(p, v)?),
            ptype::CONTROL_PACKAGE_SETUP_OUTPUTS => match v {
                ProtocolVersion::V2 => {
                    at_least(c, p, 1)?;
                    RobotPackage::SetupOutputs {
                        recipe_id: Some(p[0]),
                        fields: split_types(c, &p[1..])?,
                    }
                }
                ProtocolVersion::V1 => RobotPackage::SetupOutputs {
                    recipe_id: None,
                    fields: split_types(c, p)?,
                },
            },
            ptype::CONTROL_PACKAGE_SETUP_INPUTS => {
                at_least(c, p, 1)?;
                RobotPackage::SetupInputs {
                    recipe_id: p[0],
                    fields: split_types(c, &p[1..])?,
                }
            }
            ptype::DATA_PACKAGE => match v {
                ProtocolVersion::V2 => {
                    at_least(c, p, 1)?;
                    RobotPackage::Data {
                        recipe_id: Some(p[0]),
                        payload: p[1..].to_vec(),
                    }
                }
                ProtocolVersion::V1 => RobotPackage::Data {
                    recipe_id: None,
                    payload: p.to_vec(),
                },
            },
            other => return Err(CodecError::UnknownPackageType(other)),
        })
    }
}

fn exact(c: char, p: &[u8], n: usize) -> Result<(), CodecError> {
    if p.len() < n {
        return Err(CodecError::PayloadLength {
            package: c,
            expected: n,
            got: p.len(),
        });
    }
    if p.len() > n {
        return Err(CodecError::Trailing {
            package: c,
            extra: p.len() - n,
        });
    }
    Ok(())
}

fn at_least(c: char, p: &[u8], n: usize) -> Result<(), CodecError> {
    if p.len() < n {
        return Err(CodecError::PayloadLength {
            package: c,
            expected: n,
            got: p.len(),
        });
    }
    Ok(())
}

fn decode_accepted(c: char, p: &[u8]) -> Result<bool, CodecError> {
    exact(c, p, 1)?;
    match p[0] {
        0 => Ok(false),
        1 => Ok(true),
        b => Err(CodecError::BadBool(b)),
    }
}

fn ascii<'a>(c: char, p: &'a [u8], what: &'static str) -> Result<&'a str, CodecError> {
    if !p.is_ascii() {
        return Err(CodecError::NotAscii { package: c, what });
    }
    // ASCII is valid UTF-8
    std::str::from_utf8(p).map_err(|_| CodecError::NotAscii { package: c, what })
}

fn split_names(c: char, p: &[u8]) -> Result<Vec<String>, CodecError> {
    let s = ascii(c, p, "variable list")?;
    if s.is_empty() {
        return Ok(Vec::new());
    }
    Ok(s.split(',').map(|n| n.trim().to_string()).collect())
}

fn split_types(c: char, p: &[u8]) -> Result<Vec<SetupField>, CodecError> {
    let s = ascii(c, p, "types string")?;
    if s.is_empty() {
        return Ok(Vec::new());
    }
    s.split(',').map(|n| SetupField::parse(n.trim())).collect()
}

fn decode_text(p: &[u8], v: ProtocolVersion) -> Result<TextMessage, CodecError> {
    let c = 'M';
    match v {
        ProtocolVersion::V2 => {
            at_least(c, p, 1)?;
            let ml = p[0] as usize;
            at_least(c, p, 1 + ml + 1)?;
            let message = String::from_utf8_lossy(&p[1..1 + ml]).into_owned();
            let sl = p[1 + ml] as usize;
            let rest = &p[2 + ml..];
            exact(c, rest, sl + 1)?;
            let source = String::from_utf8_lossy(&rest[..sl]).into_owned();
            Ok(TextMessage {
                level: MessageLevel::from_u8(rest[sl]),
                message,
                source,
            })
        }
        ProtocolVersion::V1 => {
            at_least(c, p, 1)?;
            Ok(TextMessage {
                level: MessageLevel::from_u8(p[0]),
                message: String::from_utf8_lossy(&p[1..]).into_owned(),
                source: String::new(),
            })
        }
    }
}

/// A package found at the front of a byte buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub package_type: u8,
    pub payload: &'a [u8],
    /// Bytes the whole package occupies.
    pub len: usize,
}

/// Splits one package off the front of `buf`: `Ok(None)` if more bytes are needed, an error if
/// the header is invalid (size < 3 or unknown type letter).
pub fn split_frame(buf: &[u8]) -> Result<Option<Frame<'_>>, CodecError> {
    if buf.len() < HEADER_LEN {
        return Ok(None);
    }
    let size = u16::from_be_bytes([buf[0], buf[1]]);
    let t = buf[2];
    check_header(size, t)?;
    let size = size as usize;
    if buf.len() < size {
        return Ok(None);
    }
    Ok(Some(Frame {
        package_type: t,
        payload: &buf[HEADER_LEN..size],
        len: size,
    }))
}

fn check_header(size: u16, t: u8) -> Result<(), CodecError> {
    if (size as usize) < HEADER_LEN {
        return Err(CodecError::BadSize(size));
    }
    if !ptype::ALL.contains(&t) {
        return Err(CodecError::UnknownPackageType(t));
    }
    Ok(())
}

/// Error reading a package from a stream.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("connection closed by peer")]
    Closed,
    #[error("connection closed in the middle of a package ({got} of {needed} bytes)")]
    ClosedMidPackage { needed: usize, got: usize },
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

async fn fill<R: AsyncRead + Unpin>(
    r: &mut R,
    buf: &mut [u8],
    total: usize,
) -> Result<(), ReadError> {
    let mut got = 0;
    while got < buf.len() {
        let n = r.read(&mut buf[got..]).await?;
        if n == 0 {
            return Err(if got == 0 && total == buf.len() {
                ReadError::Closed
            } else {
                ReadError::ClosedMidPackage {
                    needed: total,
                    got: total - buf.len() + got,
                }
            });
        }
        got += n;
    }
    Ok(())
}

/// Reads one whole package from `r` into `buf` (reused; it grows only to the largest package)
/// and returns its type; the payload is `buf[..]` afterwards.
pub async fn read_package<R: AsyncRead + Unpin>(
    r: &mut R,
    buf: &mut Vec<u8>,
) -> Result<u8, ReadError> {
    let mut h = [0u8; HEADER_LEN];
    fill(r, &mut h, HEADER_LEN).await?;
    let size = u16::from_be_bytes([h[0], h[1]]);
    check_header(size, h[2])?;
    let n = size as usize - HEADER_LEN;
    buf.clear();
    buf.resize(n, 0);
    if n > 0 {
        let res = fill(r, &mut buf[..], n).await;
        if let Err(ReadError::Closed) | Err(ReadError::ClosedMidPackage { .. }) = res {
            return Err(ReadError::ClosedMidPackage {
                needed: size as usize,
                got: HEADER_LEN,
            });
        }
        res?;
    }
    Ok(h[2])
}

#[cfg(test)]
mod tests {
    use super::super::types::{decode_values, encode_values, Value};
    use super::*;
    use ProtocolVersion::*;

    #[test]
    fn reference_example_data_package_is_64_bytes() {
        // reference §3: recipe timestamp,actual_q,robot_mode: 3 + 1 + 8 + 48 + 4 = 64 bytes.
        let vals = [
            Value::Double(12.5),
            Value::Vector6d([0.0, -1.57, 1.57, 0.0, 1.57, 0.0]),
            Value::Int32(7),
        ];
        let mut payload = Vec::new();
        encode_values(&vals, &mut payload);
        let pkg = RobotPackage::Data {
            recipe_id: Some(1),
            payload,
        };
        let bytes = pkg.encode(V2).unwrap();
        assert_eq!(bytes.len(), 64);
        assert_eq!(&bytes[..4], &[0x00, 0x40, 0x55, 0x01]);
        assert_eq!(&bytes[4..12], &12.5f64.to_be_bytes());
        assert_eq!(&bytes[60..64], &[0, 0, 0, 7]);
        let f = split_frame(&bytes).unwrap().unwrap();
        assert_eq!(f.len, 64);
        let back = RobotPackage::decode(f.package_type, f.payload, V2).unwrap();
        assert_eq!(back, pkg);
        let RobotPackage::Data { payload, .. } = back else {
            unreachable!()
        };
        let types = [VarType::Double, VarType::Vector6d, VarType::Int32];
        assert_eq!(decode_values(&types, &payload).unwrap(), vals);
        // one byte short / long is a clear error
        assert!(matches!(
            decode_values(&types, &payload[..payload.len() - 1]),
            Err(CodecError::DataLength {
                expected: 60,
                got: 59
            })
        ));
    }

    #[test]
    fn handshake_byte_layouts() {
        assert_eq!(
            ClientPackage::RequestProtocolVersion(2).encode(V2).unwrap(),
            [0, 5, b'V', 0, 2]
        );
        assert_eq!(
            ClientPackage::GetUrControlVersion.encode(V2).unwrap(),
            [0, 3, b'v']
        );
        assert_eq!(ClientPackage::Start.encode(V1).unwrap(), [0, 3, b'S']);
        assert_eq!(ClientPackage::Pause.encode(V2).unwrap(), [0, 3, b'P']);
        assert_eq!(
            RobotPackage::ProtocolVersionAccepted(true)
                .encode(V2)
                .unwrap(),
            [0, 4, b'V', 1]
        );
        let v = RobotPackage::UrControlVersion(ControllerVersion {
            major: 5,
            minor: 11,
            bugfix: 2,
            build: 108_000,
        })
        .encode(V2)
        .unwrap();
        assert_eq!(v.len(), 19);
        assert_eq!(&v[..7], &[0, 19, b'v', 0, 0, 0, 5]);
        assert_eq!(&v[15..], &108_000u32.to_be_bytes());

        let o2 = ClientPackage::SetupOutputs {
            frequency: Some(500.0),
            variables: vec!["timestamp".into(), "actual_q".into()],
        }
        .encode(V2)
        .unwrap();
        let names = b"timestamp,actual_q";
        assert_eq!(o2.len(), 3 + 8 + names.len());
        assert_eq!(&o2[3..11], &500.0f64.to_be_bytes());
        assert_eq!(&o2[11..], names);
        let o1 = ClientPackage::SetupOutputs {
            frequency: None,
            variables: vec!["timestamp".into(), "actual_q".into()],
        }
        .encode(V1)
        .unwrap();
        assert_eq!(&o1[3..], names);
        // v2 without a frequency and v1 with one are refused
        assert!(ClientPackage::SetupOutputs {
            frequency: None,
            variables: vec![]
        }
        .encode(V2)
        .is_err());

        let r2 = RobotPackage::SetupOutputs {
            recipe_id: Some(1),
            fields: vec![SetupField::Type(VarType::Double), SetupField::NotFound],
        }
        .encode(V2)
        .unwrap();
        assert_eq!(&r2[3..], b"\x01DOUBLE,NOT_FOUND");
        let r1 = RobotPackage::SetupOutputs {
            recipe_id: None,
            fields: vec![SetupField::Type(VarType::Double)],
        }
        .encode(V1)
        .unwrap();
        assert_eq!(&r1[3..], b"DOUBLE");
        let ri = RobotPackage::SetupInputs {
            recipe_id: 2,
            fields: vec![SetupField::InUse, SetupField::Type(VarType::Int32)],
        }
        .encode(V2)
        .unwrap();
        assert_eq!(&ri[3..], b"\x02IN_USE,INT32");
    }

    #[test]
    fn text_message_v1_v2() {
        let m = TextMessage {
            level: MessageLevel::Warning,
            message: "hello".into(),
            source: "rtde".into(),
        };
        let b2 = RobotPackage::TextMessage(m.clone()).encode(V2).unwrap();
        assert_eq!(&b2[3..], b"\x05hello\x04rtde\x02");
        let b1 = RobotPackage::TextMessage(m.clone()).encode(V1).unwrap();
        assert_eq!(&b1[3..], b"\x02hello");
        let back1 = RobotPackage::decode(b'M', &b1[3..], V1).unwrap();
        assert_eq!(
            back1,
            RobotPackage::TextMessage(TextMessage {
                source: String::new(),
                ..m.clone()
            })
        );
        assert_eq!(
            ClientPackage::decode(b'M', &b2[3..], V2).unwrap(),
            ClientPackage::TextMessage(m)
        );
        // length byte pointing past the end
        assert!(RobotPackage::decode(b'M', b"\x09hello\x04rtde\x02", V2).is_err());
        assert!(RobotPackage::decode(b'M', b"\x05hello\x04rtde\x02xx", V2).is_err());
        assert!(RobotPackage::decode(b'M', b"", V1).is_err());
    }

    fn all_client() -> Vec<(ClientPackage, ProtocolVersion)> {
        let mut v = Vec::new();
        for pv in [V1, V2] {
            v.push((ClientPackage::RequestProtocolVersion(2), pv));
            v.push((ClientPackage::GetUrControlVersion, pv));
            v.push((ClientPackage::Start, pv));
            v.push((ClientPackage::Pause, pv));
            v.push((
                ClientPackage::TextMessage(TextMessage {
                    level: MessageLevel::Info,
                    message: "m".into(),
                    source: if pv == V2 { "s".into() } else { String::new() },
                }),
                pv,
            ));
            v.push((
                ClientPackage::SetupOutputs {
                    frequency: (pv == V2).then_some(125.0),
                    variables: vec!["actual_q".into(), "output_int_register_24".into()],
                },
                pv,
            ));
            v.push((
                ClientPackage::SetupInputs {
                    variables: vec!["input_int_register_24".into()],
                },
                pv,
            ));
            v.push((
                ClientPackage::Data {
                    recipe_id: 3,
                    payload: vec![0, 0, 0, 9],
                },
                pv,
            ));
        }
        v
    }

    fn all_robot() -> Vec<(RobotPackage, ProtocolVersion)> {
        let mut v = Vec::new();
        for pv in [V1, V2] {
            let id = (pv == V2).then_some(1);
            v.push((RobotPackage::ProtocolVersionAccepted(false), pv));
            v.push((
                RobotPackage::UrControlVersion(ControllerVersion {
                    major: 3,
                    minor: 15,
                    bugfix: 7,
                    build: 1,
                }),
                pv,
            ));
            v.push((RobotPackage::Start(true), pv));
            v.push((RobotPackage::Pause(false), pv));
            v.push((
                RobotPackage::TextMessage(TextMessage {
                    level: MessageLevel::Exception,
                    message: "boom".into(),
                    source: if pv == V2 {
                        "src".into()
                    } else {
                        String::new()
                    },
                }),
                pv,
            ));
            v.push((
                RobotPackage::SetupOutputs {
                    recipe_id: id,
                    fields: vec![SetupField::Type(VarType::Vector6d), SetupField::NotFound],
                },
                pv,
            ));
            v.push((
                RobotPackage::SetupInputs {
                    recipe_id: 4,
                    fields: vec![SetupField::Type(VarType::Int32), SetupField::InUse],
                },
                pv,
            ));
            v.push((
                RobotPackage::Data {
                    recipe_id: id,
                    payload: vec![1, 2, 3],
                },
                pv,
            ));
        }
        v
    }

    #[test]
    fn every_package_round_trips_both_directions_and_versions() {
        for (p, v) in all_client() {
            let b = p.encode(v).unwrap();
            assert_eq!(u16::from_be_bytes([b[0], b[1]]) as usize, b.len());
            let f = split_frame(&b).unwrap().unwrap();
            assert_eq!(
                ClientPackage::decode(f.package_type, f.payload, v).unwrap(),
                p
            );
        }
        for (p, v) in all_robot() {
            let b = p.encode(v).unwrap();
            let f = split_frame(&b).unwrap().unwrap();
            assert_eq!(
                RobotPackage::decode(f.package_type, f.payload, v).unwrap(),
                p,
                "{v:?}"
            );
        }
    }

    #[test]
    fn truncations_and_garbage_are_errors_not_panics() {
        for (p, v) in all_client() {
            let b = p.encode(v).unwrap();
            for cut in 0..b.len() {
                assert_eq!(split_frame(&b[..cut]).unwrap(), None);
            }
            let f = split_frame(&b).unwrap().unwrap();
            for cut in 0..f.payload.len() {
                let _ = ClientPackage::decode(f.package_type, &f.payload[..cut], v);
            }
        }
        for (p, v) in all_robot() {
            let b = p.encode(v).unwrap();
            let f = split_frame(&b).unwrap().unwrap();
            for cut in 0..f.payload.len() {
                let _ = RobotPackage::decode(f.package_type, &f.payload[..cut], v);
            }
        }
        assert_eq!(split_frame(&[0, 2, b'U']), Err(CodecError::BadSize(2)));
        assert_eq!(
            split_frame(&[0, 3, b'X']),
            Err(CodecError::UnknownPackageType(b'X'))
        );
        assert!(matches!(
            RobotPackage::decode(b'v', &[0; 15], V2),
            Err(CodecError::PayloadLength {
                expected: 16,
                got: 15,
                ..
            })
        ));
        assert!(matches!(
            RobotPackage::decode(b'V', &[1, 0], V2),
            Err(CodecError::Trailing { .. })
        ));
        assert!(matches!(
            RobotPackage::decode(b'S', &[7], V2),
            Err(CodecError::BadBool(7))
        ));
        assert!(matches!(
            RobotPackage::decode(b'O', b"\x01DOUBLE,FLOAT", V2),
            Err(CodecError::UnknownTypeName(n)) if n == "FLOAT"
        ));
        assert!(matches!(
            RobotPackage::decode(b'I', b"\x01\xffDOUBLE", V2),
            Err(CodecError::NotAscii { .. })
        ));
        assert!(matches!(
            RobotPackage::decode(b'U', b"", V2),
            Err(CodecError::PayloadLength { .. })
        ));
        assert!(matches!(
            ClientPackage::decode(b'O', &[0; 7], V2),
            Err(CodecError::PayloadLength { .. })
        ));
        // recipe name list limit
        let long = ClientPackage::SetupInputs {
            variables: vec!["x".repeat(2049)],
        };
        assert!(matches!(long.encode(V2), Err(CodecError::TooLong { .. })));
    }

    #[tokio::test]
    async fn read_package_from_stream() {
        let mut bytes = Vec::new();
        bytes.extend(RobotPackage::Start(true).encode(V2).unwrap());
        bytes.extend(
            RobotPackage::Data {
                recipe_id: Some(1),
                payload: vec![9; 10],
            }
            .encode(V2)
            .unwrap(),
        );
        bytes.extend([0, 10, b'U', 1]); // truncated
        let mut r = &bytes[..];
        let mut buf = Vec::new();
        assert_eq!(read_package(&mut r, &mut buf).await.unwrap(), b'S');
        assert_eq!(buf, [1]);
        assert_eq!(read_package(&mut r, &mut buf).await.unwrap(), b'U');
        assert_eq!(buf.len(), 11);
        assert!(matches!(
            read_package(&mut r, &mut buf).await,
            Err(ReadError::ClosedMidPackage { .. })
        ));
        assert!(matches!(
            read_package(&mut r, &mut buf).await,
            Err(ReadError::Closed)
        ));
        let mut bad: &[u8] = &[0, 1, b'U'];
        assert!(matches!(
            read_package(&mut bad, &mut buf).await,
            Err(ReadError::Codec(CodecError::BadSize(1)))
        ));
    }
}
