//! `cell check CELL.toml --program NAME --part-pose POSE.json [--part-state STATE] [--json]`:
//! validate a program of the cell, moved onto the located part (with the components fitted in
//! its state), without moving the robot.
//!
//! The program is found by name in the cell's `[[programs]]`; its frame's part is placed at
//! `T_base_part` from POSE.json (DESIGN §3 pose form), its tool (the program's `tool`/`tcp`, else
//! the `[[programs]] tool`) mounted on the flange. Planned (1 mm / 0.5° Cartesian samples, one
//! arm configuration per segment), timed (joint velocity limits of the URDF, `--amax`, the TCP
//! speed of process moves) and checked at every sample and between samples against the
//! obstacles, the part (`--part-margin`) and the robot itself. Prints the report (text, or JSON
//! with `--json`), writes the clearance plot with `--svg`, exits 1 when the program fails.

use anyhow::{bail, Context};
use cell_types::cell::CellDescription;
use cell_types::Pose;
use programs::plan::PlanOptions;
use programs::program::{Frame, Program};
use programs::timing::{JointLimits, TimingOptions};
use programs::validate::{
    cell_scene, check_program, plot, CellSceneOptions, CheckOptions, ValidateOptions,
};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// The cell description (cell.toml).
    pub cell: PathBuf,
    /// Name of the program in the cell's [[programs]].
    #[arg(long)]
    pub program: String,
    /// T_base_part of the program's part (JSON pose); needed for programs in a part frame.
    #[arg(long)]
    pub part_pose: Option<PathBuf>,
    /// The state of a part with `states`: its fitted components are obstacles too. It must be
    /// one the program is valid for; default: the first of them (the part's first state when
    /// the program lists none).
    #[arg(long)]
    pub part_state: Option<String>,
    /// Safety margin (m) against obstacles and between the robot's own links.
    #[arg(long, default_value_t = 0.0)]
    pub margin: f64,
    /// Safety margin (m) against the located part.
    #[arg(long, default_value_t = 0.01)]
    pub part_margin: f64,
    /// Joint acceleration limit (rad/s²) for every joint when timing the path.
    #[arg(long, default_value_t = 2.5)]
    pub amax: f64,
    /// Write the clearance profile as an SVG plot here.
    #[arg(long)]
    pub svg: Option<PathBuf>,
    /// Check the samples only (no sweep between them).
    #[arg(long)]
    pub no_continuous: bool,
    /// Random configurations for the never/always-colliding self pairs (0: adjacency only).
    #[arg(long, default_value_t = 5_000)]
    pub acm_samples: usize,
    /// Seed of the ACM sampling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn finite_nonneg(name: &str, v: f64) -> anyhow::Result<()> {
    if !(v.is_finite() && v >= 0.0) {
        bail!("{name} {v}: must be a finite distance >= 0 (m)");
    }
    Ok(())
}

pub fn run(args: &CheckArgs, json: bool) -> anyhow::Result<()> {
    finite_nonneg("--margin", args.margin)?;
    finite_nonneg("--part-margin", args.part_margin)?;
    if !(args.amax.is_finite() && args.amax > 0.0) {
        bail!("--amax {}: must be finite and > 0 (rad/s²)", args.amax);
    }
    let cell = CellDescription::load(&args.cell).map_err(|e| anyhow::anyhow!("{e}"))?;
    let cell_file = cell.path.display().to_string();
    let pref = cell.program(&args.program).ok_or_else(|| {
        let known: Vec<&str> = cell.programs.iter().map(|p| p.name.as_str()).collect();
        anyhow::anyhow!(
            "--program {}: no such program in {cell_file} (programs: {})",
            args.program,
            if known.is_empty() {
                "none".into()
            } else {
                known.join(", ")
            }
        )
    })?;
    let program = Program::load(&pref.file).map_err(|e| anyhow::anyhow!("{e}"))?;
    let pfile = pref.file.display().to_string();
    // The tool: the program's own, else the cell's reference; it must be a tool of the cell.
    for t in program.tool.iter().chain(&pref.tool) {
        if cell.tool(t).is_none() {
            let known: Vec<&str> = cell.tools.iter().map(|t| t.name.as_str()).collect();
            bail!(
                "{pfile}: tool: unknown tool `{t}` (tools of {cell_file}: {})",
                if known.is_empty() {
                    "none".into()
                } else {
                    known.join(", ")
                }
            );
        }
    }
    let tool = match (&program.tool, &pref.tool) {
        (Some(a), Some(b)) if a != b => {
            bail!("{pfile}: tool: the program names tool `{a}` but {cell_file} runs it with `{b}`")
        }
        (Some(a), _) => Some(a.clone()),
        (None, b) => b.clone(),
    };
    // The part of the program's frame and its pose.
    let part = match &program.frame {
        Frame::Base => None,
        Frame::Part(name) => {
            if cell.part(name).is_none() {
                let known: Vec<&str> = cell.parts.iter().map(|p| p.name.as_str()).collect();
                bail!(
                    "{pfile}: frame: unknown part `{name}` (parts of {cell_file}: {})",
                    known.join(", ")
                );
            }
            if let Some(p) = &pref.part {
                if p != name {
                    bail!("{pfile}: frame: the program is taught on part `{name}` but {cell_file} runs it on `{p}`");
                }
            }
            let Some(path) = &args.part_pose else {
                bail!("{pfile}: frame `part:{name}`: give the located part's pose with --part-pose POSE.json");
            };
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read", path.display()))?;
            let pose: Pose = serde_json::from_str(&text).map_err(|e| match e.line() {
                0 => anyhow::anyhow!("{}: {e}", path.display()),
                l => anyhow::anyhow!("{}:{l}:{}: {e}", path.display(), e.column()),
            })?;
            Some((name.clone(), *pose.iso()))
        }
    };
    let part_state = match part.as_ref().and_then(|(n, _)| cell.part(n)) {
        Some(p) if !p.states.is_empty() => {
            let state = match &args.part_state {
                Some(s) => s.clone(),
                None => pref
                    .states
                    .first()
                    .cloned()
                    .unwrap_or_else(|| p.states[0].name.clone()),
            };
            p.require_state(&state)
                .map_err(|e| anyhow::anyhow!("--part-state {state}: {e}"))?;
            if !pref.valid_for(&state) {
                bail!(
                    "--part-state {state}: program `{}` is only valid for state(s) {} of part `{}` ({cell_file})",
                    pref.name,
                    pref.states.join(", "),
                    p.name
                );
            }
            Some(state)
        }
        _ => {
            if let Some(s) = &args.part_state {
                bail!("--part-state {s}: the program's part has no states");
            }
            None
        }
    };
    let (scene, arm, tool_tcp) = cell_scene(
        &cell,
        &CellSceneOptions {
            tool: tool.clone(),
            part: part.clone(),
            part_state,
            acm_samples: args.acm_samples,
            seed: args.seed,
        },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let t_flange_tcp = program.tcp.as_ref().map_or(tool_tcp, |p| *p.iso());
    let options = CheckOptions {
        plan: PlanOptions::default(),
        validate: ValidateOptions {
            margin: args.margin,
            part_margin: args.part_margin,
            continuous: !args.no_continuous,
            ..Default::default()
        },
        timing: Some((
            JointLimits::from_robot(scene.model.robot(), &arm.chain.joints, args.amax),
            TimingOptions::default(),
        )),
    };
    let part_ref = part.as_ref().map(|(n, t)| (n.as_str(), t));
    let report = check_program(&program, &scene, &arm, &t_flange_tcp, part_ref, &options)
        .map_err(|e| anyhow::anyhow!("{pfile}: {e}"))?;
    if let Some(svg) = &args.svg {
        std::fs::write(svg, plot::clearance_svg(&report, args.margin))
            .with_context(|| format!("{}: cannot write", svg.display()))?;
    }
    let doc = serde_json::to_value(&report).context("report to JSON")?;
    crate::cli::emit(json, &doc, || report.text());
    if !report.pass {
        let why = report
            .first_violation
            .as_ref()
            .map_or(String::new(), |v| format!(": {}", v.message));
        bail!(
            "program `{}` failed validation ({} violations){why}; nothing may be executed",
            program.name,
            report.violations.len()
        );
    }
    Ok(())
}
