//! Import of CSV pose lists: one `x,y,z,rx,ry,rz` pose per line (metres, rotation vector in
//! radians, UR's convention), `T_frame_tcp`. A first line that is not numeric is a header;
//! empty lines and lines starting with `#` are skipped. Separators: comma, semicolon or tab.
//!
//! Written by hand: the format is six numbers a line, and the errors must name the line.

use super::{Frame, Move, MoveKind, Program, ProgramError, Step, Target};
use cell_types::Pose;
use std::path::Path;

/// How the imported poses are moved through.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CsvImport {
    /// `movel` or `movep` between the poses (the first pose is approached with `movej`).
    pub kind: MoveKind,
    /// TCP speed (m/s); needed for `movep`.
    pub speed: Option<f64>,
}

impl Default for CsvImport {
    fn default() -> Self {
        CsvImport {
            kind: MoveKind::P,
            speed: Some(0.25),
        }
    }
}

/// Import a CSV pose list; `path` names it in errors and its file stem names the program.
pub fn import_csv(
    text: &str,
    path: &Path,
    frame: Frame,
    options: &CsvImport,
) -> Result<Program, ProgramError> {
    if options.kind == MoveKind::P && options.speed.is_none() {
        return Err(ProgramError::new(path, "a movep import needs a TCP speed"));
    }
    let mut steps = Vec::new();
    let mut seen_data = false;
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = raw.trim().trim_start_matches('\u{feff}');
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split([',', ';', '\t']).map(str::trim).collect();
        let nums: Result<Vec<f64>, _> = fields.iter().map(|f| f.parse::<f64>()).collect();
        let nums = match nums {
            Ok(v) => v,
            Err(_) if !seen_data && steps.is_empty() => {
                seen_data = true; // the header
                continue;
            }
            Err(_) => {
                let bad = fields
                    .iter()
                    .position(|f| f.parse::<f64>().is_err())
                    .unwrap_or(0);
                return Err(ProgramError::at_line(
                    path,
                    line_no,
                    format!("column {}: `{}` is not a number", bad + 1, fields[bad]),
                ));
            }
        };
        seen_data = true;
        let p: [f64; 6] = nums.as_slice().try_into().map_err(|_| {
            ProgramError::at_line(
                path,
                line_no,
                format!("expected 6 values x,y,z,rx,ry,rz, got {}", nums.len()),
            )
        })?;
        let pose = Pose::from_ur(p)
            .map_err(|e| ProgramError::at_line(path, line_no, format!("pose: {e}")))?;
        let kind = if steps.is_empty() {
            MoveKind::J
        } else {
            options.kind
        };
        steps.push(Step::Move(Move {
            kind,
            target: Target::Pose(pose),
            speed: if kind == MoveKind::J {
                None
            } else {
                options.speed
            },
            acceleration: None,
            blend: 0.0,
            time: None,
        }));
    }
    if steps.is_empty() {
        return Err(ProgramError::new(path, "no pose lines"));
    }
    Ok(Program {
        name: path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "program".into()),
        frame,
        tool: None,
        tcp: None,
        start_joints: None,
        steps,
    })
}
