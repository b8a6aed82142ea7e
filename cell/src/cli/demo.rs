//! `cell demo [--seed N] [--json] [--out DIR]`: the whole cell in-process against the simulated
//! cell (see `crate::demo`), with progress on stderr and the report on stdout (DESIGN §5 with
//! `--json`). Exits 1 when a bar is not met.

use crate::demo::{run as run_demo, DemoOptions, DemoReport};
use anyhow::Context;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// World seed (part placements, sensor noise); default: the cell's `[sim] seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Folder for report.json, the calibration, the journal, plots and pictures.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Calibration views (12-20).
    #[arg(long, default_value_t = 15)]
    pub views: usize,
    /// Only these parts (default: every part with a program).
    #[arg(long, value_delimiter = ',')]
    pub parts: Vec<String>,
    /// Another cell description instead of the embedded demo cell.
    #[arg(long)]
    pub cell: Option<PathBuf>,
}

fn text(r: &DemoReport) -> String {
    let mut s = format!(
        "calibration error: {:.4} mm, {:.5}° (bar {} mm, {}°)\n",
        r.calibration_error_mm,
        r.calibration_error_deg,
        crate::demo::BAR_CALIBRATION_MM,
        crate::demo::BAR_CALIBRATION_DEG
    );
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    for p in &r.parts {
        s += &format!(
            "{}: {}localization {} mm, {}°; path {} mm; {}{}\n",
            p.name,
            match (&p.state, &p.state_true) {
                (_, None) => String::new(),
                (Some(a), Some(b)) if a == b => format!("state {a} (right); "),
                (a, Some(b)) => format!(
                    "state {} (spawned {b}); ",
                    a.as_deref().unwrap_or("not decided")
                ),
            },
            f(p.localization_error_mm),
            f(p.localization_error_deg),
            f(p.path_error_mm),
            if p.executed {
                "executed"
            } else {
                "not executed"
            },
            p.error
                .as_ref()
                .map_or(String::new(), |e| format!(" ({e})"))
        );
    }
    s += "cycle time by stage:";
    for (k, v) in &r.stages {
        s += &format!(" {k} {v:.2} s,");
    }
    s.pop();
    s += &format!(
        "\ntotal {:.1} s (bar {} s)\nartifacts: {}\n{}",
        r.seconds,
        crate::demo::BAR_SECONDS,
        r.artifacts.join(", "),
        if r.pass {
            "every bar met".to_string()
        } else {
            format!("BARS NOT MET: {}", r.failures.join("; "))
        }
    );
    s
}

pub fn run(a: &DemoArgs, json: bool) -> anyhow::Result<()> {
    let mut opts = DemoOptions {
        seed: a.seed,
        out: a.out.clone(),
        views: a.views,
        parts: a.parts.clone(),
        ..Default::default()
    };
    if let Some(c) = &a.cell {
        opts.cell = c.clone();
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = rt.block_on(run_demo(&opts))?;
    let doc = serde_json::to_value(&report).context("report to JSON")?;
    super::emit(json, &doc, || text(&report));
    if !report.pass {
        anyhow::bail!("demo: bars not met: {}", report.failures.join("; "));
    }
    Ok(())
}
