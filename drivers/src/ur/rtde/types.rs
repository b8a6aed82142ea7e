//! RTDE field types (reference §3) and typed values.
//!
//! Every field is big-endian on the wire. The reference lists exactly ten types; it has no
//! STRING type (neither UR's Python client `serialize.py` nor urcl's `data_package.cpp` know
//! one), so none is offered here.

use super::codec::CodecError;

/// An RTDE field type, as named in setup replies (`"DOUBLE"`, `"VECTOR6D"`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VarType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl VarType {
    /// All types, in the reference's order.
    pub const ALL: [VarType; 10] = [
        VarType::Bool,
        VarType::Uint8,
        VarType::Uint32,
        VarType::Uint64,
        VarType::Int32,
        VarType::Double,
        VarType::Vector3d,
        VarType::Vector6d,
        VarType::Vector6Int32,
        VarType::Vector6Uint32,
    ];

    /// The type string used on the wire.
    pub const fn name(self) -> &'static str {
        match self {
            VarType::Bool => "BOOL",
            VarType::Uint8 => "UINT8",
            VarType::Uint32 => "UINT32",
            VarType::Uint64 => "UINT64",
            VarType::Int32 => "INT32",
            VarType::Double => "DOUBLE",
            VarType::Vector3d => "VECTOR3D",
            VarType::Vector6d => "VECTOR6D",
            VarType::Vector6Int32 => "VECTOR6INT32",
            VarType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Encoded size in bytes.
    pub const fn size(self) -> usize {
        match self {
            VarType::Bool | VarType::Uint8 => 1,
            VarType::Uint32 | VarType::Int32 => 4,
            VarType::Uint64 | VarType::Double => 8,
            VarType::Vector3d | VarType::Vector6Int32 | VarType::Vector6Uint32 => 24,
            VarType::Vector6d => 48,
        }
    }

    /// Parses a wire type string (exact, case-sensitive as the controller sends it).
    pub fn from_name(s: &str) -> Option<VarType> {
        VarType::ALL.into_iter().find(|t| t.name() == s)
    }
}

impl std::fmt::Display for VarType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A dynamically typed RTDE value (for generic tools, the emulator and tests; typed recipes
/// use [`RtdeType`] directly and never build these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    pub fn var_type(&self) -> VarType {
        match self {
            Value::Bool(_) => VarType::Bool,
            Value::Uint8(_) => VarType::Uint8,
            Value::Uint32(_) => VarType::Uint32,
            Value::Uint64(_) => VarType::Uint64,
            Value::Int32(_) => VarType::Int32,
            Value::Double(_) => VarType::Double,
            Value::Vector3d(_) => VarType::Vector3d,
            Value::Vector6d(_) => VarType::Vector6d,
            Value::Vector6Int32(_) => VarType::Vector6Int32,
            Value::Vector6Uint32(_) => VarType::Vector6Uint32,
        }
    }

    /// The zero value of a type.
    pub fn zero(t: VarType) -> Value {
        match t {
            VarType::Bool => Value::Bool(false),
            VarType::Uint8 => Value::Uint8(0),
            VarType::Uint32 => Value::Uint32(0),
            VarType::Uint64 => Value::Uint64(0),
            VarType::Int32 => Value::Int32(0),
            VarType::Double => Value::Double(0.0),
            VarType::Vector3d => Value::Vector3d([0.0; 3]),
            VarType::Vector6d => Value::Vector6d([0.0; 6]),
            VarType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            VarType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Value::Bool(v) => v.write(out),
            Value::Uint8(v) => v.write(out),
            Value::Uint32(v) => v.write(out),
            Value::Uint64(v) => v.write(out),
            Value::Int32(v) => v.write(out),
            Value::Double(v) => v.write(out),
            Value::Vector3d(v) => v.write(out),
            Value::Vector6d(v) => v.write(out),
            Value::Vector6Int32(v) => v.write(out),
            Value::Vector6Uint32(v) => v.write(out),
        }
    }

    /// Decodes one value of type `t` from the front of `buf`, advancing it.
    pub fn decode(t: VarType, buf: &mut &[u8]) -> Result<Value, CodecError> {
        Ok(match t {
            VarType::Bool => Value::Bool(bool::read(buf)?),
            VarType::Uint8 => Value::Uint8(u8::read(buf)?),
            VarType::Uint32 => Value::Uint32(u32::read(buf)?),
            VarType::Uint64 => Value::Uint64(u64::read(buf)?),
            VarType::Int32 => Value::Int32(i32::read(buf)?),
            VarType::Double => Value::Double(f64::read(buf)?),
            VarType::Vector3d => Value::Vector3d(<[f64; 3]>::read(buf)?),
            VarType::Vector6d => Value::Vector6d(<[f64; 6]>::read(buf)?),
            VarType::Vector6Int32 => Value::Vector6Int32(<[i32; 6]>::read(buf)?),
            VarType::Vector6Uint32 => Value::Vector6Uint32(<[u32; 6]>::read(buf)?),
        })
    }
}

/// Decodes a whole data payload (after the recipe id) of the given field types; the payload
/// must be exactly as long as the types say.
pub fn decode_values(types: &[VarType], mut payload: &[u8]) -> Result<Vec<Value>, CodecError> {
    let expected: usize = types.iter().map(|t| t.size()).sum();
    if payload.len() != expected {
        return Err(CodecError::DataLength {
            expected,
            got: payload.len(),
        });
    }
    types
        .iter()
        .map(|&t| Value::decode(t, &mut payload))
        .collect()
}

/// Encodes values in order (no recipe id).
pub fn encode_values(values: &[Value], out: &mut Vec<u8>) {
    for v in values {
        v.encode(out);
    }
}

/// A Rust type that maps onto one RTDE field type. Used by typed recipes.
pub trait RtdeType: Sized + Copy + Default {
    const VAR_TYPE: VarType;
    /// Appends the big-endian encoding.
    fn write(&self, out: &mut Vec<u8>);
    /// Reads from the front of `buf`, advancing it.
    fn read(buf: &mut &[u8]) -> Result<Self, CodecError>;
}

fn take<const N: usize>(buf: &mut &[u8]) -> Result<[u8; N], CodecError> {
    if buf.len() < N {
        return Err(CodecError::Truncated {
            needed: N,
            got: buf.len(),
        });
    }
    let (head, rest) = buf.split_at(N);
    *buf = rest;
    let mut a = [0u8; N];
    a.copy_from_slice(head);
    Ok(a)
}

macro_rules! impl_num {
    ($t:ty, $vt:expr, $n:expr) => {
        impl RtdeType for $t {
            const VAR_TYPE: VarType = $vt;
            fn write(&self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_be_bytes());
            }
            fn read(buf: &mut &[u8]) -> Result<Self, CodecError> {
                Ok(<$t>::from_be_bytes(take::<$n>(buf)?))
            }
        }
    };
}
impl_num!(u8, VarType::Uint8, 1);
impl_num!(u32, VarType::Uint32, 4);
impl_num!(u64, VarType::Uint64, 8);
impl_num!(i32, VarType::Int32, 4);
impl_num!(f64, VarType::Double, 8);

impl RtdeType for bool {
    const VAR_TYPE: VarType = VarType::Bool;
    fn write(&self, out: &mut Vec<u8>) {
        out.push(u8::from(*self));
    }
    fn read(buf: &mut &[u8]) -> Result<Self, CodecError> {
        match take::<1>(buf)?[0] {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(CodecError::BadBool(b)),
        }
    }
}

macro_rules! impl_arr {
    ($t:ty, $n:expr, $vt:expr) => {
        impl RtdeType for [$t; $n] {
            const VAR_TYPE: VarType = $vt;
            fn write(&self, out: &mut Vec<u8>) {
                for x in self {
                    x.write(out);
                }
            }
            fn read(buf: &mut &[u8]) -> Result<Self, CodecError> {
                let mut a = [<$t>::default(); $n];
                for x in a.iter_mut() {
                    *x = <$t>::read(buf)?;
                }
                Ok(a)
            }
        }
    };
}
impl_arr!(f64, 3, VarType::Vector3d);
impl_arr!(f64, 6, VarType::Vector6d);
impl_arr!(i32, 6, VarType::Vector6Int32);
impl_arr!(u32, 6, VarType::Vector6Uint32);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_sizes_match_reference_table() {
        let table = [
            ("BOOL", 1),
            ("UINT8", 1),
            ("UINT32", 4),
            ("UINT64", 8),
            ("INT32", 4),
            ("DOUBLE", 8),
            ("VECTOR3D", 24),
            ("VECTOR6D", 48),
            ("VECTOR6INT32", 24),
            ("VECTOR6UINT32", 24),
        ];
        for (name, size) in table {
            let t = VarType::from_name(name).unwrap();
            assert_eq!(t.name(), name);
            assert_eq!(t.size(), size, "{name}");
        }
        assert_eq!(VarType::from_name("double"), None);
        assert_eq!(VarType::from_name("STRING"), None);
    }

    #[test]
    fn every_type_round_trips_with_exact_size() {
        let vals = [
            Value::Bool(true),
            Value::Uint8(200),
            Value::Uint32(0xDEAD_BEEF),
            Value::Uint64(0x0123_4567_89AB_CDEF),
            Value::Int32(-123_456),
            Value::Double(-1.5e-3),
            Value::Vector3d([1.0, -2.0, 3.5]),
            Value::Vector6d([0.1, 0.2, 0.3, -0.4, 0.5, 6.0]),
            Value::Vector6Int32([-1, 2, -3, 4, i32::MIN, i32::MAX]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
        ];
        for v in vals {
            let mut out = Vec::new();
            v.encode(&mut out);
            assert_eq!(out.len(), v.var_type().size());
            let mut s = &out[..];
            assert_eq!(Value::decode(v.var_type(), &mut s).unwrap(), v);
            assert!(s.is_empty());
            // every truncation is an error, never a panic
            for cut in 0..out.len() {
                let mut s = &out[..cut];
                assert!(Value::decode(v.var_type(), &mut s).is_err());
            }
        }
    }

    #[test]
    fn big_endian_layout() {
        let mut out = Vec::new();
        Value::Int32(1).encode(&mut out);
        Value::Double(1.0).encode(&mut out);
        assert_eq!(out, [0, 0, 0, 1, 0x3f, 0xf0, 0, 0, 0, 0, 0, 0]);
        let mut s: &[u8] = &[2];
        assert!(matches!(bool::read(&mut s), Err(CodecError::BadBool(2))));
    }
}
