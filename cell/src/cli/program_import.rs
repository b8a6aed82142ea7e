//! `cell program import FILE --frame part:door [--out PROG.toml]`: import a URScript program
//! (`.script`, `.urscript`, `.txt` with `def`) or a CSV pose list (`.csv`) into the program
//! format (docs/programs.md). Prints the program (TOML, or JSON with `--json`) or writes it to
//! `--out` (`.json` → JSON, else TOML). Errors name the file and line.

use anyhow::{bail, Context};
use programs::program::import_csv::{import_csv, CsvImport};
use programs::program::import_urscript::import_urscript;
use programs::program::{Frame, MoveKind};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct ImportArgs {
    /// URScript or CSV (x,y,z,rx,ry,rz per line) file.
    pub file: PathBuf,
    /// Frame the poses are in: `base` or `part:NAME`.
    #[arg(long, default_value = "base")]
    pub frame: String,
    /// Write the program here instead of printing it.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Name of the program (default: the script's `def` name or the file stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Tool of the cell the program runs with.
    #[arg(long)]
    pub tool: Option<String>,
    /// CSV only: `movep` (constant TCP speed) or `movel` between the poses.
    #[arg(long, default_value = "movep")]
    pub motion: String,
    /// CSV only: TCP speed (m/s).
    #[arg(long, default_value_t = 0.25)]
    pub speed: f64,
}

pub fn run(args: &ImportArgs, json: bool) -> anyhow::Result<()> {
    let frame = Frame::parse(&args.frame).map_err(|e| anyhow::anyhow!("--frame: {e}"))?;
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("{}: cannot read", args.file.display()))?;
    let is_csv = args
        .file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let mut program = if is_csv {
        let kind = match args.motion.as_str() {
            "movep" => MoveKind::P,
            "movel" => MoveKind::L,
            m => bail!("--motion {m}: expected movep or movel"),
        };
        if !(args.speed.is_finite() && args.speed > 0.0) {
            bail!("--speed {}: must be finite and > 0 (m/s)", args.speed);
        }
        import_csv(
            &text,
            &args.file,
            frame,
            &CsvImport {
                kind,
                speed: Some(args.speed),
            },
        )
    } else {
        import_urscript(&text, &args.file, frame)
    }
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    if let Some(n) = &args.name {
        program.name = n.clone();
    }
    if args.tool.is_some() {
        program.tool = args.tool.clone();
    }
    let moves = program.moves().count();
    match &args.out {
        Some(out) => {
            let body = if out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("json"))
            {
                program.to_json_string()
            } else {
                program.to_toml_string()
            };
            std::fs::write(out, body)
                .with_context(|| format!("{}: cannot write", out.display()))?;
            let doc = serde_json::json!({
                "name": program.name,
                "frame": program.frame.to_string(),
                "steps": program.steps.len(),
                "moves": moves,
                "out": out.display().to_string(),
            });
            crate::cli::emit(json, &doc, || {
                format!(
                    "imported {} ({} steps, {moves} motions, frame {}) into {}",
                    program.name,
                    program.steps.len(),
                    program.frame,
                    out.display()
                )
            });
        }
        None => {
            if json {
                println!("{}", program.to_json_string());
            } else {
                print!("{}", program.to_toml_string());
            }
        }
    }
    Ok(())
}
