//! `cell calibrate CELL.toml [--sensor NAME] [--force]`: the hand-eye calibration routine
//! (see `crate::calibrate`). Progress goes to stderr, one line per view; the result (or, with
//! `--json`, one JSON document) to stdout.

use crate::calibrate::sim_adapter::{WorldMotion, WorldSensor};
use crate::calibrate::{
    execute, plan_views, write_calibration, CellContext, PlanOptions, RoutineOptions, WriteOutcome,
};
use anyhow::{anyhow, bail};
use cell_types::cell::CellDescription;
use serde_json::json;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    pub cell: PathBuf,
    /// The sensor to calibrate (default: the cell's only sensor).
    #[arg(long)]
    pub sensor: Option<String>,
    /// Replace an existing calibration even when the new one verifies worse.
    #[arg(long)]
    pub force: bool,
    /// Run against an in-process simulated cell built from CELL.toml instead of the controller.
    #[arg(long)]
    pub sim: bool,
    /// Views to plan (12-20 advised).
    #[arg(long, default_value_t = 15)]
    pub views: usize,
    /// Camera distance to the board centre (m).
    #[arg(long, default_value_t = 0.5)]
    pub distance: f64,
    /// Write the calibration here instead of the sensor's `calibration` path.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Random configurations sampled for the allowed-collision matrix.
    #[arg(long, default_value_t = 2000)]
    pub acm_samples: usize,
}

pub fn run(a: &CalibrateArgs, json_out: bool) -> anyhow::Result<()> {
    let cell = CellDescription::load(&a.cell).map_err(|e| anyhow!("{e}"))?;
    if !(12..=20).contains(&a.views) {
        bail!("--views {}: the routine plans 12 to 20 views", a.views);
    }
    if !(a.distance.is_finite() && a.distance > 0.0) {
        bail!(
            "--distance {}: must be a positive number of metres",
            a.distance
        );
    }
    let ctx = CellContext::new(&cell, a.sensor.as_deref(), a.acm_samples)?;
    if !a.sim {
        bail!(
            "{}: driving the UR controller from `cell calibrate` is not wired in yet; run it with --sim (in-process simulated cell) for now",
            a.cell.display()
        );
    }
    let world =
        sim::world::World::new(&cell, None).map_err(|e| anyhow!("{}: {e}", a.cell.display()))?;
    let q0 = world.joints().to_vec();
    let world = Arc::new(Mutex::new(world));
    let mut sensor = WorldSensor::new(world.clone(), &ctx.sensor)?;
    let mut motion = WorldMotion(world);
    let k = drivers::sensor::Sensor::intrinsics(&sensor);
    let popts = PlanOptions {
        views: a.views,
        distance: a.distance,
        ..Default::default()
    };
    let (plan, rejected) = plan_views(
        &ctx.ik,
        &ctx.model,
        &ctx.nominal,
        &ctx.board,
        &k,
        &q0,
        &popts,
    )?;
    eprintln!(
        "planned {} views ({} candidates rejected: unreachable, colliding or board out of view)",
        plan.len(),
        rejected.len()
    );
    let opts = RoutineOptions {
        setup: ctx.nominal.setup,
        board: ctx.board,
        holdout_every: 5,
        capture_timeout: Duration::from_secs(10),
        robot_id: ctx.robot_id.clone(),
        sensor_name: ctx.sensor.clone(),
    };
    let fk = |q: &[f64]| ctx.fk(q);
    let doc = execute(&mut motion, &mut sensor, &fk, &plan, &opts, &mut |p| {
        eprintln!("{p}")
    })?;
    let path = a
        .out
        .clone()
        .unwrap_or_else(|| ctx.calibration_path.clone());
    let outcome = write_calibration(&path, &doc, a.force)?;
    let key = ctx.nominal.setup.camera_key();
    let out = json!({
        "file": path.display().to_string(),
        "replaced": matches!(outcome, WriteOutcome::Replaced { .. }),
        "calibration": doc,
    });
    super::emit(json_out, &out, || {
        format!(
            "{key}: {}\nheld-back views: {} px RMS\nwritten to {}{}",
            serde_json::to_string(&doc[key]).unwrap_or_default(),
            doc["verification"]["rms_px"],
            path.display(),
            match outcome {
                WriteOutcome::Replaced { old_px } =>
                    format!(" (replaced one verified at {old_px:.4} px)"),
                WriteOutcome::Written => String::new(),
            }
        )
    });
    Ok(())
}
