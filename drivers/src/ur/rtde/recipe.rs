//! Typed recipes: a recipe is declared once as a Rust struct whose fields carry their RTDE names;
//! the struct encodes/decodes itself with no lookups and no allocation.
//!
//! ```
//! drivers::rtde_recipe! {
//!     /// What the cell reads at 500 Hz.
//!     pub struct JointState {
//!         pub timestamp: f64 = "timestamp",
//!         pub actual_q: [f64; 6] = "actual_q",
//!         pub robot_mode: i32 = "robot_mode",
//!     }
//! }
//! use drivers::ur::rtde::Recipe;
//! assert_eq!(JointState::FIELDS[1].0, "actual_q");
//! assert_eq!(JointState::encoded_len(), 8 + 48 + 4);
//! ```

use super::codec::CodecError;
use super::types::VarType;
use super::vars;

/// A typed recipe (output or input). Implement it with [`rtde_recipe!`](crate::rtde_recipe).
pub trait Recipe: Copy + Default + Send + Sync + std::fmt::Debug + 'static {
    /// RTDE variable names and the type the Rust field encodes, in recipe order.
    const FIELDS: &'static [(&'static str, VarType)];
    /// Appends the values in recipe order (no header, no recipe id).
    fn encode_values(&self, out: &mut Vec<u8>);
    /// Decodes a value payload (after the recipe id) that must be exactly
    /// [`encoded_len`](Recipe::encoded_len) bytes.
    fn decode_values(buf: &[u8]) -> Result<Self, CodecError>;
    /// Bytes of the encoded values.
    fn encoded_len() -> usize {
        Self::FIELDS.iter().map(|(_, t)| t.size()).sum()
    }
    /// The variable names, for a setup package.
    fn names() -> Vec<String> {
        Self::FIELDS.iter().map(|(n, _)| n.to_string()).collect()
    }
}

/// Which direction a recipe is used in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    Output,
    Input,
}

/// A recipe that cannot work, found before anything is sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecipeError {
    #[error("{direction:?} recipe: unknown RTDE variable {name:?}")]
    UnknownVariable { direction: Direction, name: String },
    #[error("{direction:?} recipe: variable {name:?} is {expected} on the controller, the Rust field encodes {declared}")]
    TypeMismatch {
        direction: Direction,
        name: String,
        expected: VarType,
        declared: VarType,
    },
    #[error("{direction:?} recipe: variable {name:?} appears twice")]
    Duplicate { direction: Direction, name: String },
    #[error("{direction:?} recipe is empty")]
    Empty { direction: Direction },
}

/// Checks a field list against the reference variable table.
pub fn validate_fields(
    fields: &[(&str, VarType)],
    direction: Direction,
) -> Result<(), RecipeError> {
    if fields.is_empty() {
        return Err(RecipeError::Empty { direction });
    }
    for (i, &(name, declared)) in fields.iter().enumerate() {
        if fields[..i].iter().any(|(n, _)| *n == name) {
            return Err(RecipeError::Duplicate {
                direction,
                name: name.into(),
            });
        }
        let expected = match direction {
            Direction::Output => vars::output_type(name),
            Direction::Input => vars::input_type(name),
        }
        .ok_or_else(|| RecipeError::UnknownVariable {
            direction,
            name: name.into(),
        })?;
        if expected != declared {
            return Err(RecipeError::TypeMismatch {
                direction,
                name: name.into(),
                expected,
                declared,
            });
        }
    }
    Ok(())
}

/// Declares a typed RTDE recipe struct: `field: RustType = "rtde_name"`. Rust types: `bool`,
/// `u8`, `u32`, `u64`, `i32`, `f64`, `[f64; 3]`, `[f64; 6]`, `[i32; 6]`, `[u32; 6]`.
#[macro_export]
macro_rules! rtde_recipe {
    (
        $(#[$m:meta])*
        $vis:vis struct $name:ident {
            $( $(#[$fm:meta])* $fvis:vis $field:ident : $ty:ty = $rtde:literal ),* $(,)?
        }
    ) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        $vis struct $name { $( $(#[$fm])* $fvis $field: $ty ),* }

        impl $crate::ur::rtde::Recipe for $name {
            const FIELDS: &'static [(&'static str, $crate::ur::rtde::VarType)] = &[
                $( ($rtde, <$ty as $crate::ur::rtde::RtdeType>::VAR_TYPE) ),*
            ];
            fn encode_values(&self, out: &mut ::std::vec::Vec<u8>) {
                $( <$ty as $crate::ur::rtde::RtdeType>::write(&self.$field, out); )*
            }
            fn decode_values(buf: &[u8]) -> ::std::result::Result<Self, $crate::ur::rtde::CodecError> {
                let expected = <Self as $crate::ur::rtde::Recipe>::encoded_len();
                if buf.len() != expected {
                    return Err($crate::ur::rtde::CodecError::DataLength { expected, got: buf.len() });
                }
                #[allow(unused_mut)]
                let mut buf = buf;
                Ok(Self { $( $field: <$ty as $crate::ur::rtde::RtdeType>::read(&mut buf)? ),* })
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ur::rtde::types::{decode_values, Value};

    crate::rtde_recipe! {
        struct Out {
            timestamp: f64 = "timestamp",
            q: [f64; 6] = "actual_q",
            mode: i32 = "robot_mode",
            bits: u64 = "actual_digital_input_bits",
            flag: bool = "output_bit_register_64",
            rs: u32 = "runtime_state",
        }
    }
    crate::rtde_recipe! {
        struct BadType { q: [f64; 3] = "actual_q" }
    }
    crate::rtde_recipe! {
        struct BadName { q: f64 = "actual_qq" }
    }
    crate::rtde_recipe! {
        struct In { cmd: i32 = "input_int_register_24", x: f64 = "input_double_register_24" }
    }

    #[test]
    fn typed_recipe_matches_dynamic_codec() {
        let o = Out {
            timestamp: 1.25,
            q: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            mode: 7,
            bits: 0x8001,
            flag: true,
            rs: 2,
        };
        let mut b = Vec::new();
        o.encode_values(&mut b);
        assert_eq!(b.len(), Out::encoded_len());
        assert_eq!(Out::encoded_len(), 8 + 48 + 4 + 8 + 1 + 4);
        let types: Vec<_> = Out::FIELDS.iter().map(|f| f.1).collect();
        let dynv = decode_values(&types, &b).unwrap();
        assert_eq!(dynv[2], Value::Int32(7));
        assert_eq!(dynv[4], Value::Bool(true));
        assert_eq!(Out::decode_values(&b).unwrap(), o);
        assert!(matches!(
            Out::decode_values(&b[1..]),
            Err(CodecError::DataLength { .. })
        ));
    }

    #[test]
    fn validation_against_table() {
        validate_fields(Out::FIELDS, Direction::Output).unwrap();
        validate_fields(In::FIELDS, Direction::Input).unwrap();
        assert!(matches!(
            validate_fields(In::FIELDS, Direction::Input),
            Ok(())
        ));
        assert!(matches!(
            validate_fields(Out::FIELDS, Direction::Input),
            Err(RecipeError::UnknownVariable { .. })
        ));
        assert!(matches!(
            validate_fields(BadType::FIELDS, Direction::Output),
            Err(RecipeError::TypeMismatch {
                expected: VarType::Vector6d,
                declared: VarType::Vector3d,
                ..
            })
        ));
        assert!(matches!(
            validate_fields(BadName::FIELDS, Direction::Output),
            Err(RecipeError::UnknownVariable { .. })
        ));
        assert!(matches!(
            validate_fields(
                &[
                    ("actual_q", VarType::Vector6d),
                    ("actual_q", VarType::Vector6d)
                ],
                Direction::Output
            ),
            Err(RecipeError::Duplicate { .. })
        ));
    }
}
