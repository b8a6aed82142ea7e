//! The program file: TOML or JSON with the same fields (see `docs/programs.md`).
//!
//! ```toml
//! name = "door_spray"
//! frame = "part:door"          # or "base"
//! tool = "spray_gun"           # a [[tools]] entry of the cell; or tcp = POSE (T_flange_tcp)
//!
//! [[steps]]
//! type = "movej"
//! joints = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
//!
//! [[steps]]
//! type = "movep"
//! pose = { translation = [0.1, 0.0, 0.15], rotation = [1, 0, 0, 0] }
//! speed = 0.2
//! ```
//!
//! Unknown keys are errors; every error names the file, the line and column where they can be
//! located, and the field (`door.toml:14:8: steps[2].speed: must be finite and > 0, got -1`).

use super::{Frame, Move, MoveKind, Program, ProgramError, Step, Target};
use cell_types::Pose;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
enum StepType {
    Movej,
    Movel,
    Movep,
    SetDigitalOut,
    Dwell,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct StepFile {
    #[serde(rename = "type")]
    kind: StepType,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    joints: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pose: Option<Pose>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    speed: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    acceleration: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    blend: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    time: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pin: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    value: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seconds: Option<f64>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct ProgramFile {
    name: String,
    frame: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tool: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tcp: Option<Pose>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    start_joints: Option<Vec<f64>>,
    #[serde(default)]
    steps: Vec<StepFile>,
}

/// Where a semantic error points: a field path, located in the text afterwards.
struct FieldError {
    field: String,
    message: String,
}

fn ferr(field: String, message: impl Into<String>) -> FieldError {
    FieldError {
        field,
        message: message.into(),
    }
}

fn positive(field: String, v: Option<f64>) -> Result<Option<f64>, FieldError> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => {
            Err(ferr(field, format!("must be finite and > 0, got {x}")))
        }
        v => Ok(v),
    }
}

fn finite_joints(field: String, q: &[f64]) -> Result<(), FieldError> {
    if q.is_empty() {
        return Err(ferr(field, "needs at least one joint value"));
    }
    if let Some(j) = q.iter().position(|v| !v.is_finite()) {
        return Err(ferr(
            format!("{field}[{j}]"),
            format!("joint value must be finite, got {}", q[j]),
        ));
    }
    Ok(())
}

impl ProgramFile {
    fn into_program(self) -> Result<Program, FieldError> {
        if self.name.trim().is_empty() {
            return Err(ferr("name".into(), "must not be empty"));
        }
        let frame = Frame::parse(&self.frame).map_err(|m| ferr("frame".into(), m))?;
        if let Some(q) = &self.start_joints {
            finite_joints("start_joints".into(), q)?;
        }
        let mut steps = Vec::with_capacity(self.steps.len());
        for (i, s) in self.steps.into_iter().enumerate() {
            let f = |name: &str| format!("steps[{i}].{name}");
            let allowed: &[&str] = match s.kind {
                StepType::Movej | StepType::Movel | StepType::Movep => {
                    &["joints", "pose", "speed", "acceleration", "blend", "time"]
                }
                StepType::SetDigitalOut => &["pin", "value"],
                StepType::Dwell => &["seconds"],
            };
            let given = [
                ("joints", s.joints.is_some()),
                ("pose", s.pose.is_some()),
                ("speed", s.speed.is_some()),
                ("acceleration", s.acceleration.is_some()),
                ("blend", s.blend.is_some()),
                ("time", s.time.is_some()),
                ("pin", s.pin.is_some()),
                ("value", s.value.is_some()),
                ("seconds", s.seconds.is_some()),
            ];
            if let Some((name, _)) = given.iter().find(|(n, g)| *g && !allowed.contains(n)) {
                return Err(ferr(
                    f(name),
                    format!(
                        "`{name}` does not apply to a `{}` step (allowed: {})",
                        serde_json::to_value(s.kind)
                            .ok()
                            .and_then(|v| v.as_str().map(str::to_string))
                            .unwrap_or_default(),
                        allowed.join(", ")
                    ),
                ));
            }
            let step = match s.kind {
                StepType::Movej | StepType::Movel | StepType::Movep => {
                    let kind = match s.kind {
                        StepType::Movej => MoveKind::J,
                        StepType::Movel => MoveKind::L,
                        _ => MoveKind::P,
                    };
                    let target = match (s.joints, s.pose) {
                        (Some(q), None) => {
                            finite_joints(f("joints"), &q)?;
                            Target::Joints(q)
                        }
                        (None, Some(p)) => Target::Pose(p),
                        (Some(_), Some(_)) => {
                            return Err(ferr(f("pose"), "give `joints` or `pose`, not both"))
                        }
                        (None, None) => {
                            return Err(ferr(
                                format!("steps[{i}]"),
                                "a motion needs a target: `joints` or `pose`",
                            ))
                        }
                    };
                    let speed = positive(f("speed"), s.speed)?;
                    if kind == MoveKind::P && speed.is_none() {
                        return Err(ferr(
                            f("speed"),
                            "a `movep` (process move) needs its constant TCP `speed` (m/s)",
                        ));
                    }
                    let blend = match s.blend {
                        Some(b) if !(b.is_finite() && b >= 0.0) => {
                            return Err(ferr(
                                f("blend"),
                                format!("must be finite and >= 0, got {b}"),
                            ))
                        }
                        b => b.unwrap_or(0.0),
                    };
                    Step::Move(Move {
                        kind,
                        target,
                        speed,
                        acceleration: positive(f("acceleration"), s.acceleration)?,
                        blend,
                        time: positive(f("time"), s.time)?,
                    })
                }
                StepType::SetDigitalOut => Step::SetDigitalOut {
                    pin: s
                        .pin
                        .ok_or_else(|| ferr(f("pin"), "missing the output `pin`"))?,
                    value: s
                        .value
                        .ok_or_else(|| ferr(f("value"), "missing `value` (true/false)"))?,
                },
                StepType::Dwell => {
                    let seconds = s
                        .seconds
                        .ok_or_else(|| ferr(f("seconds"), "missing `seconds`"))?;
                    if !(seconds.is_finite() && seconds >= 0.0) {
                        return Err(ferr(
                            f("seconds"),
                            format!("must be finite and >= 0, got {seconds}"),
                        ));
                    }
                    Step::Dwell { seconds }
                }
            };
            steps.push(step);
        }
        Ok(Program {
            name: self.name,
            frame,
            tool: self.tool,
            tcp: self.tcp,
            start_joints: self.start_joints,
            steps,
        })
    }

    fn from_program(p: &Program) -> ProgramFile {
        let steps = p
            .steps
            .iter()
            .map(|s| {
                let mut f = StepFile {
                    kind: StepType::Dwell,
                    joints: None,
                    pose: None,
                    speed: None,
                    acceleration: None,
                    blend: None,
                    time: None,
                    pin: None,
                    value: None,
                    seconds: None,
                };
                match s {
                    Step::Move(m) => {
                        f.kind = match m.kind {
                            MoveKind::J => StepType::Movej,
                            MoveKind::L => StepType::Movel,
                            MoveKind::P => StepType::Movep,
                        };
                        match &m.target {
                            Target::Joints(q) => f.joints = Some(q.clone()),
                            Target::Pose(p) => f.pose = Some(*p),
                        }
                        f.speed = m.speed;
                        f.acceleration = m.acceleration;
                        f.blend = (m.blend > 0.0).then_some(m.blend);
                        f.time = m.time;
                    }
                    Step::SetDigitalOut { pin, value } => {
                        f.kind = StepType::SetDigitalOut;
                        f.pin = Some(*pin);
                        f.value = Some(*value);
                    }
                    Step::Dwell { seconds } => f.seconds = Some(*seconds),
                }
                f
            })
            .collect();
        ProgramFile {
            name: p.name.clone(),
            frame: p.frame.to_string(),
            tool: p.tool.clone(),
            tcp: p.tcp,
            start_joints: p.start_joints.clone(),
            steps,
        }
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rfind('\n')
        .map_or(before.len(), |nl| before.len() - nl - 1)
        + 1;
    (line, col)
}

/// Span start of the value at a dotted path such as `steps[3].pose` in a TOML document.
fn toml_find(text: &str, field: &str) -> Option<(usize, usize)> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut table: &DeTable = root.get_ref();
    let mut span = root.span();
    let mut segs = field.split('.').filter(|s| !s.is_empty()).peekable();
    while let Some(seg) = segs.next() {
        let (key, index) = match seg.find('[') {
            Some(b) => (&seg[..b], seg[b + 1..seg.len() - 1].parse::<usize>().ok()),
            None => (seg, None),
        };
        let value = table.get(key)?;
        span = value.span();
        let mut v = value.get_ref();
        if let (Some(i), DeValue::Array(items)) = (index, v) {
            let item = items.get(i)?;
            span = item.span();
            v = item.get_ref();
        }
        match v {
            DeValue::Table(t) => table = t,
            _ if segs.peek().is_some() => break,
            _ => {}
        }
    }
    Some(line_col(text, span.start))
}

impl Program {
    /// Read a program file: `.json` is JSON, anything else TOML.
    pub fn load(path: &Path) -> Result<Program, ProgramError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ProgramError::new(path, format!("cannot read: {e}")))?;
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        {
            Program::from_json_str(&text, path)
        } else {
            Program::from_toml_str(&text, path)
        }
    }

    /// Parse TOML; `path` names the document in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Program, ProgramError> {
        let de = toml::Deserializer::parse(text).map_err(|e| ProgramError {
            file: path.to_path_buf(),
            location: e.span().map(|s| line_col(text, s.start)),
            field: String::new(),
            message: e.message().trim().to_string(),
        })?;
        let file: ProgramFile = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let field = if field == "." { String::new() } else { field };
            let location = e
                .inner()
                .span()
                .map(|s| line_col(text, s.start))
                .or_else(|| toml_find(text, &field));
            ProgramError {
                file: path.to_path_buf(),
                location,
                field,
                message: e.inner().message().trim().to_string(),
            }
        })?;
        file.into_program().map_err(|e| ProgramError {
            file: path.to_path_buf(),
            location: toml_find(text, &e.field),
            field: e.field,
            message: e.message,
        })
    }

    /// Parse JSON; `path` names the document in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Program, ProgramError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let file: ProgramFile = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let field = e.path().to_string();
            ProgramError {
                file: path.to_path_buf(),
                location: Some((e.inner().line(), e.inner().column())),
                field: if field == "." { String::new() } else { field },
                message: e.inner().to_string(),
            }
        })?;
        file.into_program().map_err(|e| ProgramError {
            file: path.to_path_buf(),
            location: None,
            field: e.field,
            message: e.message,
        })
    }

    /// The TOML form (what [`Program::from_toml_str`] reads back).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(&ProgramFile::from_program(self))
            .expect("a program of finite values always serializes")
    }

    /// The JSON form.
    pub fn to_json_string(&self) -> String {
        serde_json::to_string_pretty(&ProgramFile::from_program(self))
            .expect("a program always serializes")
    }
}
