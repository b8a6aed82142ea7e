//! `cell pose eval --scenes N [--seed S] [--parts box,plate,door] [--init-error 0.12,20]
//! [--global] [--global-only]`: localize the demo parts in N simulated structured-light scenes
//! and report the errors (translation, rotation, ADD, ADD-S, MSSD, MSPD), the success rates
//! against the quality bars (≤ 0.5 mm and ≤ 0.1° in ≥ 99 % from an initial pose, ≥ 95 % with
//! global registration alone) and the timings.

use crate::pose::eval::{evaluate, EvalConfig, ModeSummary};
use crate::pose::io;
use crate::pose::localize::{Part, PartConfig};
use anyhow::{bail, Context};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Number of scenes (scene i shows part i mod the number of parts).
    #[arg(long, default_value_t = 200)]
    pub scenes: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Parts to use: names of meshes `<assets>/<name>.stl`.
    #[arg(long, value_delimiter = ',', default_value = "box,plate,door")]
    pub parts: Vec<String>,
    /// Folder of the part meshes (metres).
    #[arg(long, default_value = "assets/parts")]
    pub assets: PathBuf,
    /// Initial error ball: translation radius (m), rotation radius (degrees).
    #[arg(long, value_delimiter = ',', default_value = "0.12,20")]
    pub init_error: Vec<f64>,
    /// Also localize each scene with global registration alone.
    #[arg(long)]
    pub global: bool,
    /// Only global registration (no refinement from a perturbed initial pose).
    #[arg(long, conflicts_with = "global")]
    pub global_only: bool,
    /// Depth noise σ (m).
    #[arg(long, default_value_t = 0.0002)]
    pub noise: f64,
    /// Number of clutter boxes on the table.
    #[arg(long, default_value_t = 0)]
    pub clutter: usize,
    /// Model sample spacing and scene voxel (m).
    #[arg(long, default_value_t = 0.0015)]
    pub spacing: f64,
    /// Print every scene's result too (with --json they are always included).
    #[arg(long)]
    pub per_scene: bool,
}

fn line(name: &str, s: &ModeSummary) -> String {
    format!(
        "{name}: {}/{} within the bar ({:.1} %, need {:.0} %: {}), median error {:.3} mm / \
         {:.3} deg, localize median {:.0} ms, max {:.0} ms\n",
        s.successes,
        s.trials,
        100.0 * s.success_rate,
        100.0 * s.required_rate,
        if s.meets_bar { "met" } else { "NOT met" },
        s.median_translation_error * 1e3,
        s.median_rotation_error_deg,
        1e3 * s.median_localize_seconds,
        1e3 * s.max_localize_seconds
    )
}

pub fn run(args: &EvalArgs, json: bool) -> anyhow::Result<()> {
    if args.scenes == 0 {
        bail!("--scenes must be at least 1");
    }
    let [t, r] = args.init_error[..] else {
        bail!(
            "--init-error: need two values, metres,degrees (e.g. 0.12,20), got {:?}",
            args.init_error
        );
    };
    if !(t.is_finite() && r.is_finite() && t >= 0.0 && r >= 0.0) {
        bail!("--init-error: need non-negative metres,degrees, got {t},{r}");
    }
    if !(args.spacing.is_finite() && args.spacing > 0.0) {
        bail!("--spacing must be positive, got {}", args.spacing);
    }
    let config = PartConfig {
        spacing: args.spacing,
        ..Default::default()
    };
    let mut parts = Vec::new();
    for name in &args.parts {
        let path = args.assets.join(format!("{name}.stl"));
        let mesh = io::read_mesh(&path, 1.0)
            .with_context(|| format!("part {name}: {}", path.display()))?;
        // Large parts are sampled coarser (diagonal / 250, at least --spacing): a 1 m door at
        // 1.5 mm would be 400 k model points.
        let (lo, hi) = mesh.vertices.iter().fold(
            ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
            |(mut lo, mut hi), v| {
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
                (lo, hi)
            },
        );
        let diagonal = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f64>().sqrt();
        let config = PartConfig {
            spacing: config.spacing.max(diagonal / 250.0),
            ..config.clone()
        };
        let part = Part::from_mesh(name, &mesh, Vec::new(), config)
            .with_context(|| format!("part {name}: {}", path.display()))?;
        parts.push((part, mesh));
    }
    let cfg = EvalConfig {
        scenes: args.scenes,
        seed: args.seed,
        init_translation: t,
        init_rotation: r.to_radians(),
        refine: !args.global_only,
        global: args.global || args.global_only,
        noise: args.noise,
        clutter: args.clutter,
        voxel: args.spacing,
        ..Default::default()
    };
    let report = evaluate(&parts, &cfg)?;
    let doc = serde_json::to_value(&report)?;
    crate::cli::emit(json, &doc, || {
        let mut s = format!(
            "{} scenes of {}, initial error ≤ {:.0} mm / {:.0} deg, bar {:.1} mm / {:.2} deg, \
             wall {:.1} s\n",
            report.scenes,
            report.parts.join(","),
            report.init_translation * 1e3,
            report.init_rotation_deg,
            report.bar_translation * 1e3,
            report.bar_rotation_deg,
            report.wall_seconds
        );
        if let Some(m) = &report.refine {
            s += &line("refine from initial pose", m);
        }
        if let Some(m) = &report.global {
            s += &line("global registration", m);
        }
        if args.per_scene {
            for r in &report.results {
                for (mode, t) in [("refine", &r.refine), ("global", &r.global)] {
                    if let Some(t) = t {
                        s += &format!(
                            "scene {} {} {mode}: {} {:.3} mm {:.3} deg ADD {:.3} mm MSSD {:.3} \
                             mm MSPD {:.2} px {:.0} ms\n",
                            r.index,
                            r.part,
                            t.status,
                            t.translation_error * 1e3,
                            t.rotation_error_deg,
                            t.add * 1e3,
                            t.mssd * 1e3,
                            t.mspd,
                            t.localize_seconds * 1e3
                        );
                    }
                }
            }
        }
        s
    });
    Ok(())
}
