//! Import of URScript programs as exported by offline-programming tools and PolyScope.
//!
//! Understood: an optional `def NAME():` … `end` around the body; `movej`, `movel`, `movep`
//! with a `p[x, y, z, rx, ry, rz]` pose (m, rotation vector in rad) or a joint list, the
//! arguments `a=`, `v=`, `r=`, `t=` (named or positional, URScript's order); variables assigned
//! a pose or joint list (`global Waypoint_1_p = p[…]`) and used as targets; `set_tcp(p[…])` (the
//! tool's TCP); `set_standard_digital_out(n, True)` / `set_digital_out(n, False)`; `sleep(t)`;
//! `#` comments and PolyScope's `$ …` step labels. Setup calls that do not change the path
//! (`set_payload`, `set_gravity`, `textmsg`, …) are skipped. Anything else is an error naming
//! the line: an importer that silently dropped a statement could change the program's meaning.
//!
//! No crate parses URScript; this is a small hand-written parser for the statement forms above.

use super::{Frame, Move, MoveKind, Program, ProgramError, Step, Target};
use cell_types::Pose;
use std::collections::HashMap;
use std::path::Path;

/// Calls that configure the controller but do not change the path or the I/O sequence.
const SKIPPED_CALLS: &[&str] = &[
    "set_payload",
    "set_target_payload",
    "set_payload_cog",
    "set_payload_mass",
    "set_gravity",
    "set_tool_voltage",
    "set_safety_mode_transition_hardness",
    "set_standard_analog_input_domain",
    "set_tool_analog_input_domain",
    "set_analog_outputdomain",
    "set_input_actions_to_default",
    "set_tool_communication",
    "set_tool_output_mode",
    "set_tool_digital_output_mode",
    "set_tool_digital_out",
    "textmsg",
    "sync",
    "stopj",
    "stopl",
];

#[derive(Debug, Clone, PartialEq)]
enum Value {
    Num(f64),
    Bool(bool),
    List(Vec<f64>),
    Pose([f64; 6]),
}

/// Positional and named arguments of a call.
type Args = (Vec<Value>, Vec<(String, Value)>);

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Ident(String),
    Sym(char),
    Str,
}

fn tokenize(s: &str) -> Result<Vec<Tok>, String> {
    let c: Vec<char> = s.chars().collect();
    let mut i = 0;
    let mut out = Vec::new();
    while i < c.len() {
        let ch = c[i];
        if ch.is_whitespace() {
            i += 1;
        } else if ch == '"' || ch == '\'' {
            let q = ch;
            i += 1;
            while i < c.len() && c[i] != q {
                i += 1;
            }
            if i == c.len() {
                return Err("unterminated string".into());
            }
            i += 1;
            out.push(Tok::Str);
        } else if ch.is_ascii_digit() || ch == '.' {
            let start = i;
            while i < c.len()
                && (c[i].is_ascii_digit()
                    || c[i] == '.'
                    || c[i] == 'e'
                    || c[i] == 'E'
                    || ((c[i] == '-' || c[i] == '+') && (c[i - 1] == 'e' || c[i - 1] == 'E')))
            {
                i += 1;
            }
            let t: String = c[start..i].iter().collect();
            let v: f64 = t.parse().map_err(|_| format!("bad number `{t}`"))?;
            out.push(Tok::Num(v));
        } else if ch.is_alphabetic() || ch == '_' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            out.push(Tok::Ident(c[start..i].iter().collect()));
        } else if "[](),=-+:".contains(ch) {
            out.push(Tok::Sym(ch));
            i += 1;
        } else {
            return Err(format!("unexpected character `{ch}`"));
        }
    }
    Ok(out)
}

struct Parser<'a> {
    toks: Vec<Tok>,
    pos: usize,
    vars: &'a HashMap<String, Value>,
}

impl Parser<'_> {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos)
    }

    fn next(&mut self) -> Option<Tok> {
        let t = self.toks.get(self.pos).cloned();
        self.pos += 1;
        t
    }

    fn expect(&mut self, ch: char) -> Result<(), String> {
        match self.next() {
            Some(Tok::Sym(c)) if c == ch => Ok(()),
            Some(t) => Err(format!("expected `{ch}`, found {}", show(&t))),
            None => Err(format!("expected `{ch}`, found the end of the line")),
        }
    }

    fn number(&mut self) -> Result<f64, String> {
        match self.value()? {
            Value::Num(v) => Ok(v),
            v => Err(format!("expected a number, found {v:?}")),
        }
    }

    fn list(&mut self) -> Result<Vec<f64>, String> {
        self.expect('[')?;
        let mut v = Vec::new();
        if self.peek() == Some(&Tok::Sym(']')) {
            self.pos += 1;
            return Ok(v);
        }
        loop {
            v.push(self.number()?);
            match self.next() {
                Some(Tok::Sym(',')) => continue,
                Some(Tok::Sym(']')) => return Ok(v),
                Some(t) => {
                    return Err(format!("expected `,` or `]` in a list, found {}", show(&t)))
                }
                None => return Err("unterminated list".into()),
            }
        }
    }

    fn value(&mut self) -> Result<Value, String> {
        match self.peek().cloned() {
            Some(Tok::Sym('-')) => {
                self.pos += 1;
                Ok(Value::Num(-self.number()?))
            }
            Some(Tok::Sym('+')) => {
                self.pos += 1;
                Ok(Value::Num(self.number()?))
            }
            Some(Tok::Num(v)) => {
                self.pos += 1;
                Ok(Value::Num(v))
            }
            Some(Tok::Sym('[')) => Ok(Value::List(self.list()?)),
            Some(Tok::Ident(id)) => {
                self.pos += 1;
                match id.as_str() {
                    "p" if self.peek() == Some(&Tok::Sym('[')) => {
                        let v = self.list()?;
                        let p: [f64; 6] = v.as_slice().try_into().map_err(|_| {
                            format!(
                                "a pose p[…] needs 6 values (x, y, z, rx, ry, rz), got {}",
                                v.len()
                            )
                        })?;
                        Ok(Value::Pose(p))
                    }
                    "True" | "true" => Ok(Value::Bool(true)),
                    "False" | "false" => Ok(Value::Bool(false)),
                    "pi" => Ok(Value::Num(std::f64::consts::PI)),
                    "d2r" => {
                        self.expect('(')?;
                        let v = self.number()?;
                        self.expect(')')?;
                        Ok(Value::Num(v.to_radians()))
                    }
                    _ => self
                        .vars
                        .get(&id)
                        .cloned()
                        .ok_or_else(|| format!("unknown variable `{id}`")),
                }
            }
            Some(t) => Err(format!("expected a value, found {}", show(&t))),
            None => Err("expected a value, found the end of the line".into()),
        }
    }

    /// `(arg, name=arg, …)` → positional and named arguments.
    fn args(&mut self) -> Result<Args, String> {
        self.expect('(')?;
        let (mut pos, mut named) = (Vec::new(), Vec::new());
        if self.peek() == Some(&Tok::Sym(')')) {
            self.pos += 1;
            return Ok((pos, named));
        }
        loop {
            if let (Some(Tok::Ident(n)), Some(Tok::Sym('='))) = (
                self.toks.get(self.pos).cloned(),
                self.toks.get(self.pos + 1),
            ) {
                self.pos += 2;
                named.push((n, self.value()?));
            } else if !named.is_empty() {
                return Err("a positional argument after a named one".into());
            } else {
                pos.push(self.value()?);
            }
            match self.next() {
                Some(Tok::Sym(',')) => continue,
                Some(Tok::Sym(')')) => break,
                Some(t) => return Err(format!("expected `,` or `)`, found {}", show(&t))),
                None => return Err("missing `)`".into()),
            }
        }
        if let Some(t) = self.peek() {
            return Err(format!("unexpected {} after the call", show(t)));
        }
        Ok((pos, named))
    }
}

fn show(t: &Tok) -> String {
    match t {
        Tok::Num(v) => format!("number {v}"),
        Tok::Ident(s) => format!("`{s}`"),
        Tok::Sym(c) => format!("`{c}`"),
        Tok::Str => "a string".into(),
    }
}

fn pose_of(p: &[f64; 6]) -> Result<Pose, String> {
    Pose::from_ur(*p).map_err(|e| format!("pose p{p:?}: {e}"))
}

/// Strip a `#` comment outside quotes.
fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    for (i, ch) in line.char_indices() {
        match (quote, ch) {
            (None, '#') => return &line[..i],
            (None, '"' | '\'') => quote = Some(ch),
            (Some(q), c) if c == q => quote = None,
            _ => {}
        }
    }
    line
}

fn motion(kind: MoveKind, pos: Vec<Value>, named: Vec<(String, Value)>) -> Result<Move, String> {
    // URScript's positional order: movej/movel(target, a, v, t, r), movep(target, a, v, r).
    let order: &[&str] = match kind {
        MoveKind::P => &["a", "v", "r"],
        _ => &["a", "v", "t", "r"],
    };
    let mut it = pos.into_iter();
    let target = match it.next() {
        Some(Value::Pose(p)) => Target::Pose(pose_of(&p)?),
        Some(Value::List(q)) if kind == MoveKind::J => {
            if let Some(v) = q.iter().find(|v| !v.is_finite()) {
                return Err(format!("joint value {v} is not finite"));
            }
            Target::Joints(q)
        }
        Some(Value::List(_)) => {
            return Err(format!(
                "{} needs a pose p[…]; a joint list is only valid for movej",
                kind.name()
            ))
        }
        Some(v) => {
            return Err(format!(
                "the target must be a pose or joint list, got {v:?}"
            ))
        }
        None => return Err(format!("{} needs a target", kind.name())),
    };
    let mut vals: HashMap<String, f64> = HashMap::new();
    let rest: Vec<Value> = it.collect();
    if rest.len() > order.len() {
        return Err(format!(
            "{} takes at most {} arguments",
            kind.name(),
            order.len() + 1
        ));
    }
    for (name, v) in order.iter().map(|s| s.to_string()).zip(rest).chain(named) {
        if !order.contains(&name.as_str()) {
            return Err(format!("{}: unknown argument `{name}=`", kind.name()));
        }
        let Value::Num(x) = v else {
            return Err(format!("{}: `{name}` must be a number", kind.name()));
        };
        if !x.is_finite() || x < 0.0 {
            return Err(format!(
                "{}: `{name}={x}` must be finite and >= 0",
                kind.name()
            ));
        }
        vals.insert(name, x);
    }
    let nz = |k: &str| vals.get(k).copied().filter(|v| *v > 0.0);
    let speed = nz("v").or(if kind == MoveKind::P {
        Some(0.25)
    } else {
        None
    });
    Ok(Move {
        kind,
        target,
        speed,
        acceleration: nz("a"),
        blend: vals.get("r").copied().unwrap_or(0.0),
        time: nz("t"),
    })
}

/// Import URScript text; poses are taken to be `T_frame_tcp` in `frame`. `path` names the
/// source in errors and its file stem names the program when the script has no `def`.
pub fn import_urscript(text: &str, path: &Path, frame: Frame) -> Result<Program, ProgramError> {
    let mut name: Option<String> = None;
    let mut depth = 0usize;
    let mut ended = false;
    let mut vars: HashMap<String, Value> = HashMap::new();
    let mut steps = Vec::new();
    let mut tcp = None;
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let err = |m: String| ProgramError::at_line(path, line_no, m);
        let line = strip_comment(raw).trim();
        if line.is_empty() || line.starts_with('$') {
            continue;
        }
        if ended {
            return Err(err(format!("`{line}` after the program's `end`")));
        }
        if let Some(rest) = line.strip_prefix("def ") {
            if depth > 0 {
                return Err(err(
                    "nested `def` (functions inside the program) is not supported".into(),
                ));
            }
            let nm = rest.split('(').next().unwrap_or("").trim();
            if nm.is_empty() || !rest.trim_end().ends_with(':') {
                return Err(err(format!("expected `def NAME():`, found `{line}`")));
            }
            name = Some(nm.to_string());
            depth = 1;
            continue;
        }
        if line == "end" {
            if depth == 0 {
                return Err(err("`end` without `def`".into()));
            }
            depth = 0;
            ended = true;
            continue;
        }
        let toks = tokenize(line).map_err(err)?;
        let mut body = &toks[..];
        if body.first() == Some(&Tok::Ident("global".into()))
            || body.first() == Some(&Tok::Ident("local".into()))
        {
            body = &body[1..];
        }
        // Assignment: NAME = value
        if let (Some(Tok::Ident(var)), Some(Tok::Sym('='))) = (body.first(), body.get(1)) {
            let mut p = Parser {
                toks: body[2..].to_vec(),
                pos: 0,
                vars: &vars,
            };
            let v = p.value().map_err(|m| err(format!("`{var}`: {m}")))?;
            if p.peek().is_some() {
                return Err(err(format!(
                    "`{var}`: only a number, a joint list or a pose p[…] can be assigned here"
                )));
            }
            vars.insert(var.clone(), v);
            continue;
        }
        let Some(Tok::Ident(func)) = body.first().cloned() else {
            return Err(err(format!("unsupported statement `{line}`")));
        };
        let mut p = Parser {
            toks: body[1..].to_vec(),
            pos: 0,
            vars: &vars,
        };
        let call = |p: &mut Parser| p.args().map_err(|m| err(format!("{func}: {m}")));
        match func.as_str() {
            "movej" | "movel" | "movep" => {
                let kind = match func.as_str() {
                    "movej" => MoveKind::J,
                    "movel" => MoveKind::L,
                    _ => MoveKind::P,
                };
                let (pos, named) = call(&mut p)?;
                steps.push(Step::Move(motion(kind, pos, named).map_err(err)?));
            }
            "set_standard_digital_out" | "set_digital_out" | "set_configurable_digital_out" => {
                let (pos, named) = call(&mut p)?;
                match (pos.as_slice(), named.is_empty()) {
                    ([Value::Num(pin), Value::Bool(value)], true)
                        if pin.fract() == 0.0 && *pin >= 0.0 && *pin < 64.0 =>
                    {
                        steps.push(Step::SetDigitalOut {
                            pin: *pin as u32,
                            value: *value,
                        })
                    }
                    _ => {
                        return Err(err(format!(
                            "{func}: expected (PIN, True|False) with an integer pin 0..63"
                        )))
                    }
                }
            }
            "sleep" => {
                let (pos, named) = call(&mut p)?;
                match (pos.as_slice(), named.is_empty()) {
                    ([Value::Num(t)], true) if t.is_finite() && *t >= 0.0 => {
                        steps.push(Step::Dwell { seconds: *t })
                    }
                    _ => return Err(err("sleep: expected one duration >= 0 (s)".into())),
                }
            }
            "set_tcp" => {
                let (pos, _) = call(&mut p)?;
                match pos.as_slice() {
                    [Value::Pose(pp)] => tcp = Some(pose_of(pp).map_err(err)?),
                    _ => return Err(err("set_tcp: expected one pose p[…]".into())),
                }
            }
            f if SKIPPED_CALLS.contains(&f) => {
                // Validated as a call so a malformed line is still reported.
                call(&mut p)?;
            }
            _ => return Err(err(format!("unsupported statement `{line}`"))),
        }
    }
    if depth > 0 {
        return Err(ProgramError::at_line(
            path,
            text.lines().count().max(1),
            "missing `end` of the program's `def`",
        ));
    }
    if steps.is_empty() {
        return Err(ProgramError::new(
            path,
            "the script has no motion or I/O statement",
        ));
    }
    let name = name.unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "program".into())
    });
    Ok(Program {
        name,
        frame,
        tool: None,
        tcp,
        start_joints: None,
        steps,
    })
}
