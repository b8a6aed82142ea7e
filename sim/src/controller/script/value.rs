//! URScript runtime values.

use std::fmt;

#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    List(Vec<Value>),
    /// `p[x, y, z, rx, ry, rz]`: metres and a rotation vector (rad).
    Pose([f64; 6]),
    /// A handle returned by `run`.
    Thread(usize),
}

impl Value {
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::None => "none",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "string",
            Value::List(_) => "list",
            Value::Pose(_) => "pose",
            Value::Thread(_) => "thread",
        }
    }

    /// A number as f64 (ints and bools convert).
    pub fn as_f64(&self) -> Result<f64, String> {
        match self {
            Value::Int(i) => Ok(*i as f64),
            Value::Float(x) => Ok(*x),
            Value::Bool(b) => Ok(*b as i64 as f64),
            other => Err(format!("expected a number, got {}", other.type_name())),
        }
    }

    pub fn as_i64(&self) -> Result<i64, String> {
        match self {
            Value::Int(i) => Ok(*i),
            Value::Bool(b) => Ok(*b as i64),
            Value::Float(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(*x as i64),
            other => Err(format!("expected an integer, got {}", other.type_name())),
        }
    }

    pub fn truthy(&self) -> Result<bool, String> {
        match self {
            Value::Bool(b) => Ok(*b),
            Value::Int(i) => Ok(*i != 0),
            Value::Float(x) => Ok(*x != 0.0),
            other => Err(format!("expected a boolean, got {}", other.type_name())),
        }
    }

    /// Six numbers from a list or a pose (joint vectors, poses).
    pub fn as_vec6(&self) -> Result<[f64; 6], String> {
        match self {
            Value::Pose(p) => Ok(*p),
            Value::List(items) if items.len() == 6 => {
                let mut out = [0.0; 6];
                for (o, v) in out.iter_mut().zip(items) {
                    *o = v.as_f64()?;
                }
                Ok(out)
            }
            Value::List(items) => Err(format!(
                "expected a list of 6 numbers, got {} elements",
                items.len()
            )),
            other => Err(format!(
                "expected a list of 6 numbers or a pose, got {}",
                other.type_name()
            )),
        }
    }

    pub fn as_pose(&self) -> Result<[f64; 6], String> {
        match self {
            Value::Pose(p) => Ok(*p),
            other => Err(format!("expected a pose, got {}", other.type_name())),
        }
    }

    pub fn list6(v: &[f64; 6]) -> Value {
        Value::List(v.iter().map(|x| Value::Float(*x)).collect())
    }
}

fn fmt_num(f: &mut fmt::Formatter<'_>, x: f64) -> fmt::Result {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        write!(f, "{x:.1}")
    } else {
        write!(f, "{x}")
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::None => write!(f, "None"),
            Value::Bool(b) => write!(f, "{}", if *b { "True" } else { "False" }),
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => fmt_num(f, *x),
            Value::Str(s) => write!(f, "{s}"),
            Value::List(items) => {
                write!(f, "[")?;
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{v}")?;
                }
                write!(f, "]")
            }
            Value::Pose(p) => {
                write!(f, "p[")?;
                for (i, v) in p.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    fmt_num(f, *v)?;
                }
                write!(f, "]")
            }
            Value::Thread(id) => write!(f, "<thread {id}>"),
        }
    }
}
