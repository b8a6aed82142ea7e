//! `cell calibrate CELL.toml [--sensor NAME] [--force] [--sim]`: the hand-eye calibration
//! routine (see `crate::calibrate`) on the UR controller of `[robot.controller]`: dashboard
//! startup, RTDE control connection and control script, then one `movej` per planned view.
//! With `--sim` the controller is an in-process simulated cell (`sim::cell::SimCell`: the UR
//! emulator on ephemeral loopback ports, driven over TCP exactly like a robot, and its
//! simulated sensors). Progress goes to stderr, one line per view; the result (or, with
//! `--json`, one JSON document) to stdout.

use crate::calibrate::ur_motion::UrMotion;
use crate::calibrate::{execute, write_calibration, CellContext, PlanOptions, WriteOutcome};
use crate::jobs::startup::{connect_controller_with, ControllerAddrs, SIM_WATCHDOG};
use anyhow::{anyhow, bail, Context};
use cell_types::cell::CellDescription;
use drivers::sensor::Sensor;
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;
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
    /// Run against an in-process simulated cell built from CELL.toml (UR emulator over
    /// loopback TCP, simulated sensors) instead of the cell's controller.
    #[arg(long)]
    pub sim: bool,
    /// Seed of the simulated cell (with --sim; default: `[sim] seed`).
    #[arg(long, requires = "sim")]
    pub seed: Option<u64>,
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
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    // The simulated cell (kept alive until the routine is done) or nothing.
    let (sim_cell, addrs) = if a.sim {
        let cfg = sim::controller::EmulatorConfig::ephemeral(std::net::IpAddr::V4(
            std::net::Ipv4Addr::LOCALHOST,
        ));
        let sc = rt
            .block_on(sim::cell::SimCell::start(&cell, a.seed, cfg))
            .map_err(|e| anyhow!("{}: {e}", a.cell.display()))?;
        let e = sc.emulator();
        let addrs = ControllerAddrs {
            dashboard: e.dashboard_addr.to_string(),
            rtde: e.rtde_addr.to_string(),
            script: e.script_addrs[1].to_string(),
        };
        (Some(sc), addrs)
    } else {
        (
            None,
            ControllerAddrs::of_cell(&cell).map_err(|e| anyhow!("{e}"))?,
        )
    };
    eprintln!(
        "connecting the controller: dashboard {}, RTDE {}, script {}",
        addrs.dashboard, addrs.rtde, addrs.script
    );
    let (control, _dashboard) = rt
        .block_on(connect_controller_with(
            &addrs,
            if a.sim {
                SIM_WATCHDOG
            } else {
                Duration::from_millis(50)
            },
        ))
        .map_err(|e| anyhow!("{e}"))?;
    eprintln!("controller ready (powered on, brakes released, control script running)");
    let control = Arc::new(control);
    let mut sensor: Box<dyn Sensor> = match &sim_cell {
        Some(sc) => Box::new(
            sc.sensor(&ctx.sensor)
                .map_err(|e| anyhow!("simulated sensor {}: {e}", ctx.sensor))?,
        ),
        None => {
            let desc = cell
                .sensors
                .iter()
                .find(|s| s.name == ctx.sensor)
                .ok_or_else(|| anyhow!("sensor {} vanished from the description", ctx.sensor))?;
            let dir = cell.path.parent().unwrap_or(std::path::Path::new("."));
            drivers::sensor::from_description(desc, dir)
                .map_err(|e| anyhow!("{}: sensors: {e}", a.cell.display()))?
        }
    };
    let mut motion = UrMotion::new(control.clone(), rt.handle().clone());
    let q0 = control.status().actual_q.to_vec();
    let result = run_routine(a, &ctx, &mut motion, sensor.as_mut(), &q0, json_out);
    drop(motion);
    if let Ok(c) = Arc::try_unwrap(control) {
        rt.block_on(c.close());
    }
    if let Some(sc) = sim_cell {
        sc.shutdown();
    }
    result
}

fn run_routine(
    a: &CalibrateArgs,
    ctx: &CellContext,
    motion: &mut UrMotion,
    sensor: &mut dyn Sensor,
    q0: &[f64],
    json_out: bool,
) -> anyhow::Result<()> {
    let k = sensor.intrinsics();
    let popts = PlanOptions {
        views: a.views,
        distance: a.distance,
        ..Default::default()
    };
    let (plan, rejected) = ctx.plan_views(&k, q0, &popts)?;
    eprintln!(
        "planned {} views ({} candidates rejected: unreachable, colliding or board out of view)",
        plan.len(),
        rejected.len()
    );
    let opts = ctx.routine_options();
    let fk = |q: &[f64]| ctx.fk(q);
    let doc = execute(motion, sensor, &fk, &plan, &opts, &mut |p| eprintln!("{p}"))?;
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
