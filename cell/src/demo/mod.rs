//! `cell demo`: the whole cell in-process against the simulated cell (`sim::cell::SimCell`:
//! the rapier world and the UR emulator on ephemeral loopback ports, driven over real TCP; the
//! simulated sensors follow the emulated robot). Startup, the hand-eye calibration routine of the
//! flange camera, then one job per demo part through [`crate::jobs::run_job`] (capture,
//! localize, transform, validate, time, execute, monitor, record), and a report measured
//! against the simulated ground truth:
//!
//! - calibration error: the estimated `T_flange_camera` against the true mounting;
//! - localization error per part: the located `T_base_part` against the true one (it includes
//!   the calibration error, as it would in a real cell);
//! - path error per part: every TCP position the emulated robot actually reached (RTDE
//!   `actual_q` through the robot model and the tool's `T_flange_tcp`) against the program's
//!   path on the TRUE part pose (the same program planned on the ground-truth `T_base_part`),
//!   and the other way round (the whole true path was covered), the larger of the two.
//!
//! Where the robot captures each part from is not in `cell.toml` (an integrator teaches it): the
//! demo computes it from the nominal part placement of `[sim]`, looking at the part from above
//! and from the robot's side, and takes the first such view that the IK reaches and that the
//! joint motion to it clears.

pub mod artifacts;

use crate::calibrate::ur_motion::UrMotion;
use crate::calibrate::{execute, CellContext, PlanOptions};
use crate::jobs::execute::path_error_euclidean;
use crate::jobs::pipeline::{joint_motion_collision, resolve_program};
use crate::jobs::startup::{connect_controller_with, ControllerAddrs, SIM_WATCHDOG};
use crate::jobs::{
    run_job, CellRuntime, JobLimits, JobOutcome, JobRequest, Journal, Progress, SensorCalibration,
    SharedSensor,
};
use anyhow::{anyhow, bail, Context};
use calib::se3::pose_error;
use cell_types::cell::{CellDescription, Mount};
use cell_types::Pose;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use programs::plan::{ArmKinematics, PlanOptions as ProgramPlanOptions};
use programs::robot::{Robot, Turns, UrdfOptions};
use programs::validate::{cell_scene, CellSceneOptions, Scene};
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// The demo cell shipped with the sources.
pub fn default_cell_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml")
}

/// The bars of issue 11.
pub const BAR_CALIBRATION_MM: f64 = 0.5;
pub const BAR_CALIBRATION_DEG: f64 = 0.05;
pub const BAR_LOCALIZATION_MM: f64 = 0.5;
pub const BAR_LOCALIZATION_DEG: f64 = 0.1;
pub const BAR_PATH_MM: f64 = 1.0;
pub const BAR_SECONDS: f64 = 300.0;

/// Demo settings.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    pub cell: PathBuf,
    /// World seed (default: `[sim] seed`).
    pub seed: Option<u64>,
    /// Where the artifacts go.
    pub out: PathBuf,
    /// Calibration views (12-20).
    pub views: usize,
    /// Parts to run (default: every part with a program).
    pub parts: Vec<String>,
    /// Write the pictures and plots (off in tests that only need the numbers).
    pub artifacts: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            cell: default_cell_path(),
            seed: None,
            out: PathBuf::from("out/demo"),
            views: 15,
            parts: Vec::new(),
            artifacts: true,
        }
    }
}

/// One part's result.
#[derive(Clone, Debug, Serialize)]
pub struct PartResult {
    pub name: String,
    pub program: String,
    pub localization_error_mm: Option<f64>,
    pub localization_error_deg: Option<f64>,
    pub path_error_mm: Option<f64>,
    /// TCP positions of the robot against the true path, and the true path against them (mm).
    pub path_error_actual_mm: Option<f64>,
    pub path_error_coverage_mm: Option<f64>,
    pub executed: bool,
    pub tracking_error_rad: Option<f64>,
    pub program_duration_s: Option<f64>,
    pub min_clearance_m: Option<f64>,
    #[serde(rename = "T_base_part_estimated")]
    pub t_base_part_estimated: Option<Pose>,
    #[serde(rename = "T_base_part_true")]
    pub t_base_part_true: Pose,
    /// For a part with states: the state the localize stage found, and the one it was spawned
    /// in (the part only passes when they agree).
    pub state: Option<String>,
    pub state_true: Option<String>,
    pub stages: BTreeMap<String, f64>,
    pub error: Option<String>,
    pub pass: bool,
}

impl PartResult {
    /// Nothing measured yet.
    fn new(name: &str, program: &str, truth: Pose, state_true: Option<String>) -> Self {
        PartResult {
            name: name.to_string(),
            program: program.to_string(),
            localization_error_mm: None,
            localization_error_deg: None,
            path_error_mm: None,
            path_error_actual_mm: None,
            path_error_coverage_mm: None,
            executed: false,
            tracking_error_rad: None,
            program_duration_s: None,
            min_clearance_m: None,
            t_base_part_estimated: None,
            t_base_part_true: truth,
            state: None,
            state_true,
            stages: BTreeMap::new(),
            error: None,
            pass: false,
        }
    }
}

/// The demo's report (DESIGN §5 keys first).
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    pub calibration_error_mm: f64,
    pub calibration_error_deg: f64,
    pub parts: Vec<PartResult>,
    /// Every part's program was streamed to the robot.
    pub executed: bool,
    pub seconds: f64,
    pub seed: u64,
    /// Seconds per stage: startup, calibration, and each job stage summed over the parts.
    pub stages: BTreeMap<String, f64>,
    pub calibration: Value,
    pub bars: Value,
    pub pass: bool,
    pub failures: Vec<String>,
    pub artifacts: Vec<String>,
}

fn say(msg: impl AsRef<str>) {
    eprintln!("[demo] {}", msg.as_ref());
}

/// Runs the demo. Must be called inside a multi-threaded tokio runtime.
pub async fn run(opts: &DemoOptions) -> anyhow::Result<DemoReport> {
    let t_all = Instant::now();
    let mut stages: BTreeMap<String, f64> = BTreeMap::new();
    let cell = CellDescription::load(&opts.cell).map_err(|e| anyhow!("{e}"))?;
    if !(12..=20).contains(&opts.views) {
        bail!("--views {}: the routine plans 12 to 20 views", opts.views);
    }
    let flange_sensor = cell
        .sensors
        .iter()
        .find(|s| s.mount == Mount::Flange)
        .map(|s| s.name.clone())
        .ok_or_else(|| {
            anyhow!(
                "{}: the demo needs a flange-mounted sensor",
                cell.path.display()
            )
        })?;
    let jobs: Vec<(String, String)> = programs_per_part(&cell, &opts.parts)?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create the output folder", opts.out.display()))?;

    // startup
    let t = Instant::now();
    say(format!(
        "startup: simulated cell {} (seed {}), UR emulator on loopback",
        cell.path.display(),
        opts.seed
            .or(cell.sim.as_ref().map(|s| s.seed))
            .unwrap_or_default()
    ));
    let cfg = sim::controller::EmulatorConfig::ephemeral(std::net::IpAddr::V4(
        std::net::Ipv4Addr::LOCALHOST,
    ));
    let sim_cell = sim::cell::SimCell::start(&cell, opts.seed, cfg)
        .await
        .map_err(|e| anyhow!("{}: {e}", cell.path.display()))?;
    let seed = sim_cell.ground_truth().seed;
    let e = sim_cell.emulator();
    let addrs = ControllerAddrs {
        dashboard: e.dashboard_addr.to_string(),
        rtde: e.rtde_addr.to_string(),
        script: e.script_addrs[1].to_string(),
    };
    say(format!(
        "startup: dashboard {} power on + brake release, RTDE {}, control script via {}",
        addrs.dashboard, addrs.rtde, addrs.script
    ));
    let (control, _dashboard) = connect_controller_with(&addrs, SIM_WATCHDOG)
        .await
        .map_err(|e| anyhow!("startup: {e}"))?;
    let control = Arc::new(control);
    stages.insert("startup".into(), t.elapsed().as_secs_f64());
    say(format!(
        "startup: ready in {:.2} s",
        t.elapsed().as_secs_f64()
    ));

    // calibration
    let t = Instant::now();
    say(format!(
        "calibration: eye-in-hand `{flange_sensor}`, {} views",
        opts.views
    ));
    let ctx = CellContext::new(&cell, Some(&flange_sensor), 1000)?;
    let sensor = sim_cell
        .sensor(&flange_sensor)
        .map_err(|e| anyhow!("sensor {flange_sensor}: {e}"))?;
    let q0 = control.status().actual_q.to_vec();
    let views = opts.views;
    let motion = UrMotion::new(control.clone(), tokio::runtime::Handle::current());
    let (doc, ctx, sensor) = tokio::task::spawn_blocking(move || {
        let mut motion = motion;
        let mut sensor = sensor;
        let k = drivers::sensor::Sensor::intrinsics(&sensor);
        let popts = PlanOptions {
            views,
            ..Default::default()
        };
        let (plan, _rejected) = ctx.plan_views(&k, &q0, &popts)?;
        let opts = ctx.routine_options();
        let fk = |q: &[f64]| ctx.fk(q);
        let doc = execute(&mut motion, &mut sensor, &fk, &plan, &opts, &mut |p| {
            say(format!("calibration: {p}"))
        })?;
        anyhow::Ok((doc, ctx, sensor))
    })
    .await
    .context("calibration task")??;
    let calib_path = opts
        .out
        .join("calibration")
        .join(format!("{flange_sensor}.json"));
    if let Some(d) = calib_path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("{}", d.display()))?;
    }
    std::fs::write(&calib_path, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("{}: cannot write", calib_path.display()))?;
    let calibration = SensorCalibration::from_document(
        &flange_sensor,
        Mount::Flange,
        &doc,
        &calib_path.display().to_string(),
    )
    .map_err(|e| anyhow!("{e}"))?;
    let gt = sim_cell.ground_truth();
    let true_mount = gt
        .sensors
        .get(&flange_sensor)
        .and_then(|s| s.t_flange_camera)
        .ok_or_else(|| anyhow!("ground truth has no T_flange_camera of {flange_sensor}"))?;
    let (cmm, crad) = pose_error(calibration.pose.iso(), true_mount.iso());
    let (calibration_error_mm, calibration_error_deg) = (cmm * 1e3, crad.to_degrees());
    stages.insert("calibration".into(), t.elapsed().as_secs_f64());
    say(format!(
        "calibration: T_flange_camera off the truth by {calibration_error_mm:.4} mm / {calibration_error_deg:.5}° ({:.3} px RMS), {:.1} s",
        calibration.rms_px,
        t.elapsed().as_secs_f64()
    ));
    drop(ctx);

    // the runtime the jobs run on
    let shared: SharedSensor = Arc::new(tokio::sync::Mutex::new(Box::new(sensor)));
    let rt = CellRuntime::new(
        cell.clone(),
        control.clone(),
        BTreeMap::from([(flange_sensor.clone(), shared)]),
        BTreeMap::from([(flange_sensor.clone(), calibration.clone())]),
        JobLimits::default(),
    );
    let journal_path = opts.out.join("journal.jsonl");
    let _ = std::fs::remove_file(&journal_path);
    let (journal, _) = Journal::open(&journal_path).map_err(|e| anyhow!("{e}"))?;
    let journal = Mutex::new(journal);
    let (_abort_tx, abort) = tokio::sync::watch::channel(false);

    // where the robot looks at each part from: planned against the cell (tool on, no part)
    let t = Instant::now();
    let tool = cell.programs.iter().find_map(|p| p.tool.clone());
    let cell2 = cell.clone();
    let planning: (Scene, ArmKinematics, Isometry3<f64>) = tokio::task::spawn_blocking(move || {
        cell_scene(
            &cell2,
            &CellSceneOptions {
                tool,
                part: None,
                part_state: None,
                acm_samples: 1000,
                seed: 1,
            },
        )
    })
    .await
    .context("planning scene")?
    .map_err(|e| anyhow!("{e}"))?;
    stages.insert("capture_planning".into(), t.elapsed().as_secs_f64());

    let mut parts = Vec::new();
    let mut artifacts_written = Vec::new();
    let mut failures = Vec::new();
    let mut q_from = control.status().actual_q;
    for (part, program) in &jobs {
        let truth = *gt
            .parts
            .get(part)
            .ok_or_else(|| anyhow!("ground truth has no part `{part}`"))?;
        let sim_placement = cell
            .sim
            .as_ref()
            .and_then(|s| s.part_placement.iter().find(|p| &p.part == part));
        let placement = sim_placement.map_or(*truth.iso(), |p| *p.around.iso());
        let spread = sim_placement.map(|p| p.spread.clone()).unwrap_or_default();
        let crop = work_volume(&cell, part, &placement, &spread)?;
        let view = capture_view(
            &planning.0,
            &ctx_ik(&cell)?,
            &placement,
            calibration.pose.iso(),
            &q_from,
        );
        let mut result = PartResult::new(part, program, truth, gt.part_states.get(part).cloned());
        let q_capture = match view {
            Ok(v) => v,
            Err(e) => {
                result.error = Some(format!("no capture view: {e}"));
                failures.push(format!("{part}: {}", result.error.as_deref().unwrap_or("")));
                parts.push(result);
                continue;
            }
        };
        say(format!("job {part}: program `{program}`"));
        let req = JobRequest {
            id: Some(format!("demo-{seed}-{part}")),
            program: program.clone(),
            sensor: Some(flange_sensor.clone()),
            capture_joints: Some(q_capture.to_vec()),
            crop: Some(crop),
            dry_run: false,
            previous_state: None,
        };
        // the localize stage's record: the pose is known from there on, even when a later
        // stage stops the job
        let mut localized: Option<Value> = None;
        let outcome = run_job(&rt, &req, &journal, &abort, |p: &Progress| match p {
            Progress::Started(_) => {}
            Progress::Finished {
                stage,
                seconds,
                data,
            } => {
                if *stage == crate::jobs::Stage::Localize {
                    localized = Some(data.clone());
                }
                say(format!(
                    "job {part}: {stage} {seconds:.2} s{}",
                    stage_note(*stage, data)
                ))
            }
        })
        .await;
        match outcome {
            Ok(o) => {
                evaluate_part(&cell, &o, &truth, &mut result)?;
                if opts.artifacts {
                    artifacts_written
                        .extend(artifacts::write_part(&opts.out, part, &rt, &o, &truth)?);
                }
            }
            Err(e) => {
                say(format!("job {part}: FAILED: {e}"));
                if let crate::jobs::JobError::ValidationFailed { report, .. } = &e {
                    if opts.artifacts {
                        let p = opts.out.join(format!("clearance_{part}.svg"));
                        std::fs::write(&p, programs::validate::plot::clearance_svg(report, 0.0))?;
                        artifacts_written.push(p.display().to_string());
                    }
                }
                if let Some(data) = &localized {
                    localization_from_record(data, &truth, &mut result);
                }
                result.error = Some(e.to_string());
            }
        }
        q_from = control.status().actual_q;
        for (k, v) in &result.stages {
            *stages.entry(k.clone()).or_default() += v;
        }
        result.pass = result.error.is_none()
            && result.executed
            && result.state == result.state_true
            && result
                .localization_error_mm
                .is_some_and(|v| v <= BAR_LOCALIZATION_MM)
            && result
                .localization_error_deg
                .is_some_and(|v| v <= BAR_LOCALIZATION_DEG)
            && result.path_error_mm.is_some_and(|v| v <= BAR_PATH_MM);
        if !result.pass {
            failures.push(format!(
                "{part}: localization {} mm / {} deg, path {} mm{}",
                fmt_opt(result.localization_error_mm),
                fmt_opt(result.localization_error_deg),
                fmt_opt(result.path_error_mm),
                result
                    .error
                    .as_ref()
                    .map_or(String::new(), |e| format!(", error: {e}"))
            ));
        }
        say(format!(
            "job {part}: localization {} mm / {} deg, path {} mm, {}",
            fmt_opt(result.localization_error_mm),
            fmt_opt(result.localization_error_deg),
            fmt_opt(result.path_error_mm),
            if result.pass { "ok" } else { "BAR NOT MET" }
        ));
        parts.push(result);
    }

    // shut down: robot at rest, connections closed
    drop(rt);
    if let Ok(c) = Arc::try_unwrap(control) {
        c.close().await;
    }
    sim_cell.shutdown();

    let seconds = t_all.elapsed().as_secs_f64();
    if !(calibration_error_mm <= BAR_CALIBRATION_MM && calibration_error_deg <= BAR_CALIBRATION_DEG)
    {
        failures.push(format!(
            "calibration {calibration_error_mm:.4} mm / {calibration_error_deg:.5} deg (bar {BAR_CALIBRATION_MM} mm / {BAR_CALIBRATION_DEG} deg)"
        ));
    }
    if seconds > BAR_SECONDS {
        failures.push(format!("took {seconds:.0} s (bar {BAR_SECONDS} s)"));
    }
    let executed = !parts.is_empty() && parts.iter().all(|p| p.executed);
    let mut report = DemoReport {
        calibration_error_mm,
        calibration_error_deg,
        parts,
        executed,
        seconds,
        seed,
        stages,
        calibration: json!({
            "sensor": flange_sensor,
            "file": calib_path.display().to_string(),
            "rms_px": calibration.rms_px,
            "verification_max_mm": calibration.verification_max_mm,
            "verification_max_deg": calibration.verification_max_deg,
            "T_flange_camera": calibration.pose,
            "T_flange_camera_true": true_mount,
        }),
        bars: json!({
            "calibration_mm": BAR_CALIBRATION_MM,
            "calibration_deg": BAR_CALIBRATION_DEG,
            "localization_mm": BAR_LOCALIZATION_MM,
            "localization_deg": BAR_LOCALIZATION_DEG,
            "path_mm": BAR_PATH_MM,
            "seconds": BAR_SECONDS,
        }),
        pass: false,
        failures,
        artifacts: artifacts_written,
    };
    report.pass = report.failures.is_empty() && report.executed;
    let report_path = opts.out.join("report.json");
    report.artifacts.push(report_path.display().to_string());
    report.artifacts.push(journal_path.display().to_string());
    report.artifacts.push(calib_path.display().to_string());
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("{}: cannot write", report_path.display()))?;
    Ok(report)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.4}"))
}

fn stage_note(stage: crate::jobs::Stage, data: &Value) -> String {
    use crate::jobs::Stage;
    match stage {
        Stage::Capture => format!(", {} valid points", data["valid_points"]),
        Stage::Localize => {
            let state = &data["state"];
            format!(
                ", fitness {:.3}, RMSE {:.3} mm{}",
                data["fitness"].as_f64().unwrap_or(f64::NAN),
                data["rmse_m"].as_f64().unwrap_or(f64::NAN) * 1e3,
                match state["status"].as_str() {
                    Some("found") => format!(
                        ", state {} (confidence {:.2})",
                        state["state"].as_str().unwrap_or("?"),
                        state["confidence"].as_f64().unwrap_or(f64::NAN)
                    ),
                    Some(other) => format!(", state {other}"),
                    None => String::new(),
                }
            )
        }
        Stage::Validate => format!(
            ", pass {}, min clearance {:.1} mm",
            data["pass"],
            data["min_clearance_m"].as_f64().unwrap_or(f64::NAN) * 1e3
        ),
        Stage::Time => format!(
            ", program {:.2} s",
            data["duration_s"].as_f64().unwrap_or(f64::NAN)
        ),
        Stage::Monitor => format!(
            ", tracking {:.5} rad",
            data["tracking_error_rad"].as_f64().unwrap_or(f64::NAN)
        ),
        _ => String::new(),
    }
}

/// (part, program) of every part to run: the first `[[programs]]` entry on that part.
fn programs_per_part(
    cell: &CellDescription,
    only: &[String],
) -> anyhow::Result<Vec<(String, String)>> {
    let mut out = Vec::new();
    for p in &cell.parts {
        if !only.is_empty() && !only.contains(&p.name) {
            continue;
        }
        let prog = cell.programs.iter().find(|g| {
            g.part.as_deref() == Some(p.name.as_str())
                || resolve_program(cell, &g.name)
                    .map(|(_, _, part)| part.as_deref() == Some(p.name.as_str()))
                    .unwrap_or(false)
        });
        match prog {
            Some(g) => out.push((p.name.clone(), g.name.clone())),
            None if only.contains(&p.name) => {
                bail!(
                    "--parts {}: no program of {} runs on it",
                    p.name,
                    cell.path.display()
                )
            }
            None => {}
        }
    }
    for o in only {
        if cell.part(o).is_none() {
            bail!(
                "--parts {o}: no such part in {} (parts: {})",
                cell.path.display(),
                cell.parts
                    .iter()
                    .map(|p| p.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    if out.is_empty() {
        bail!("{}: no part has a program to run", cell.path.display());
    }
    Ok(out)
}

fn ctx_ik(cell: &CellDescription) -> anyhow::Result<programs::robot::UrIk> {
    let robot = robot_of(cell)?;
    let chain = robot
        .chain(&cell.robot.base_link, &cell.robot.flange_link)
        .map_err(|e| anyhow!("{e}"))?;
    programs::robot::UrIk::from_chain(&chain, cell.robot.kinematics.as_deref())
        .map_err(|e| anyhow!("{}: robot.kinematics: {e}", cell.path.display()))
}

fn robot_of(cell: &CellDescription) -> anyhow::Result<Robot> {
    Robot::from_urdf_file(
        &cell.robot.urdf,
        &UrdfOptions {
            package_root: cell.robot.package_root.clone(),
            ..Default::default()
        },
    )
    .map_err(|e| anyhow!("{}: robot.urdf: {e}", cell.path.display()))
}

/// A camera pose looking at `target` from `eye`, rolled by `roll` about the optical axis.
fn look_at(eye: Vector3<f64>, target: Vector3<f64>, roll: f64) -> Option<Isometry3<f64>> {
    let z = (target - eye).try_normalize(1e-9)?;
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x0 = helper.cross(&z).try_normalize(1e-9)?;
    let y0 = z.cross(&x0);
    let x = x0 * roll.cos() + y0 * roll.sin();
    let y = z.cross(&x);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    let r = cell_types::pose::rotation_from_matrix(&m);
    Some(Isometry3::from_parts(Translation3::from(eye), r))
}

/// The work volume (`base_link` min and max corners) the part can occupy: its mesh bounds at the
/// nominal placement turned through the placement's yaw spread, widened by the translation
/// spread and 20 mm, from 4 mm above its lowest point (the deck it rests on, and anything lying
/// on it, stays out) to 30 mm above its highest. A neighbouring part on the same cart stays out
/// of the volume, where a crop of fixed size would hand global registration the wrong part.
fn work_volume(
    cell: &CellDescription,
    part: &str,
    placement: &Isometry3<f64>,
    spread: &cell_types::cell::Spread,
) -> anyhow::Result<[f64; 6]> {
    let p = cell
        .part(part)
        .ok_or_else(|| anyhow!("{}: no part `{part}`", cell.path.display()))?;
    let mesh = crate::pose::io::read_mesh(&p.mesh, 1.0)
        .map_err(|e| anyhow!("{}: {e}", p.mesh.display()))?;
    if mesh.vertices.is_empty() {
        bail!("{}: the mesh has no vertices", p.mesh.display());
    }
    let (lo, hi) = mesh.bounds();
    let (mut wlo, mut whi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for step in 0..=8 {
        let yaw = spread.yaw * (step as f64 / 4.0 - 1.0);
        let turned = Isometry3::from_parts(
            placement.translation,
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * placement.rotation,
        );
        for c in 0..8 {
            let corner = Point3::new(
                if c & 1 == 0 { lo[0] } else { hi[0] },
                if c & 2 == 0 { lo[1] } else { hi[1] },
                if c & 4 == 0 { lo[2] } else { hi[2] },
            );
            let w = turned * corner;
            for k in 0..3 {
                wlo[k] = wlo[k].min(w[k]);
                whi[k] = whi[k].max(w[k]);
            }
        }
    }
    let margin = |k: usize| spread.translation[k] + 0.02;
    Ok([
        wlo[0] - margin(0),
        wlo[1] - margin(1),
        wlo[2] - spread.translation[2] + 0.004,
        whi[0] + margin(0),
        whi[1] + margin(1),
        whi[2] + spread.translation[2] + 0.03,
    ])
}

/// Joints to capture `placement` (nominal `T_base_part`) from.
fn capture_view(
    scene: &Scene,
    ik: &programs::robot::UrIk,
    placement: &Isometry3<f64>,
    t_flange_camera: &Isometry3<f64>,
    q_from: &[f64; 6],
) -> anyhow::Result<[f64; 6]> {
    let p = placement.translation.vector;
    let target = p + Vector3::new(0.0, 0.0, 0.05);
    let horizontal = Vector3::new(-p.x, -p.y, 0.0);
    let toward_robot = horizontal.try_normalize(1e-9).unwrap_or(Vector3::x());
    let mut why = Vec::new();
    // (back toward the robot, up) in metres: straight above first, then more and more oblique
    for (back, up) in [
        (0.1, 0.6),
        (0.25, 0.55),
        (0.4, 0.5),
        (0.55, 0.45),
        (0.65, 0.35),
    ] {
        let eye = target + toward_robot * back + Vector3::new(0.0, 0.0, up);
        for roll_deg in [0.0f64, 90.0, 180.0, 270.0, 45.0, 135.0, 225.0, 315.0] {
            let Some(t_base_camera) = look_at(eye, target, roll_deg.to_radians()) else {
                continue;
            };
            let t_base_flange = t_base_camera * t_flange_camera.inverse();
            let Ok(mut sols) = ik.solve_within_limits(&t_base_flange, Turns::Nearest) else {
                continue;
            };
            let dist = |q: &[f64; 6]| {
                q.iter()
                    .zip(q_from)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            };
            sols.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
            for q in sols.iter().take(4) {
                match joint_motion_collision(scene, q_from, q, 0.01) {
                    None => return Ok(*q),
                    Some(m) => why.push(format!("back {back} up {up} roll {roll_deg}: {m}")),
                }
            }
        }
    }
    bail!(
        "no reachable, collision-free view of the part at {:?}: {}",
        p.as_slice(),
        why.last()
            .cloned()
            .unwrap_or_else(|| "no IK solution".into())
    )
}

/// Records `t_base_part` as the part's located pose and its error against the truth.
fn set_localization(r: &mut PartResult, t_base_part: &Pose, truth: &Pose) {
    let (m, rad) = pose_error(t_base_part.iso(), truth.iso());
    r.localization_error_mm = Some(m * 1e3);
    r.localization_error_deg = Some(rad.to_degrees());
    r.t_base_part_estimated = Some(*t_base_part);
}

/// The localization of a job that stopped after its localize stage, from that stage's record
/// (a serialized `jobs::Located`).
fn localization_from_record(data: &Value, truth: &Pose, r: &mut PartResult) {
    if let Ok(t) = serde_json::from_value::<Pose>(data["T_base_part"].clone()) {
        set_localization(r, &t, truth);
    }
    let state = &data["state"];
    if state["status"].as_str() == Some("found") {
        r.state = state["state"].as_str().map(String::from);
    }
}

/// Localization and path errors of a finished job against the ground truth.
fn evaluate_part(
    cell: &CellDescription,
    o: &JobOutcome,
    truth: &Pose,
    r: &mut PartResult,
) -> anyhow::Result<()> {
    for s in &o.stages {
        r.stages.insert(s.stage.name().to_string(), s.seconds);
    }
    r.program_duration_s = Some(o.prepared.duration_s);
    r.min_clearance_m = Some(o.prepared.report.min_clearance_m);
    if let Some(l) = &o.located {
        set_localization(r, &l.t_base_part, truth);
        r.state = l.state.as_ref().and_then(|s| s.state()).map(String::from);
    }
    let Some(ex) = &o.execution else {
        return Ok(());
    };
    r.executed = o.executed;
    r.tracking_error_rad = Some(ex.tracking_error_rad);
    // the program on the TRUE part pose, planned as the job planned it
    let (program, tool, part) = resolve_program(cell, &o.program).map_err(|e| anyhow!("{e}"))?;
    let robot = robot_of(cell)?;
    let arm = ArmKinematics::new(
        &robot,
        &cell.robot.base_link,
        &cell.robot.flange_link,
        cell.robot.kinematics.as_deref(),
    )
    .map_err(|e| anyhow!("{e}"))?;
    let tool_tcp = tool
        .as_deref()
        .and_then(|t| cell.tool(t))
        .map_or(Isometry3::identity(), |t| *t.tcp.iso());
    let t_flange_tcp = program.tcp.as_ref().map_or(tool_tcp, |p| *p.iso());
    let part_ref = part.as_deref().map(|n| (n, truth.iso()));
    let steps = programs::transform::to_base(&program, part_ref, &t_flange_tcp)
        .map_err(|e| anyhow!("{e}"))?;
    let plan = programs::plan::plan(
        &arm,
        &steps,
        &t_flange_tcp,
        program.start_joints.as_deref(),
        &ProgramPlanOptions::default(),
    )
    .map_err(|e| anyhow!("{e}"))?;
    let true_path: Vec<[f64; 3]> = plan
        .samples
        .iter()
        .map(|s| {
            let v = s.t_base_tcp.translation.vector;
            [v.x, v.y, v.z]
        })
        .collect();
    let actual: Vec<[f64; 3]> = ex
        .recorded
        .iter()
        .map(|s| {
            let p = arm.fk(&s.actual_q) * t_flange_tcp * Point3::origin();
            [p.x, p.y, p.z]
        })
        .collect();
    let a = path_error_euclidean(&actual, &true_path, 2000);
    let c = path_error_euclidean(&true_path, &actual, 2000);
    r.path_error_actual_mm = Some(a * 1e3);
    r.path_error_coverage_mm = Some(c * 1e3);
    r.path_error_mm = Some(a.max(c) * 1e3);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::jobs::localize::Located;

    /// A job stopped after its localize stage (a tracking error, say) still reports how far the
    /// located pose was from the truth, read back from the stage's record.
    #[test]
    fn a_job_stopped_after_localizing_still_reports_its_localization_error() {
        let truth = Pose(Isometry3::from_parts(
            Translation3::new(0.8, -0.2, 0.1),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        ));
        // 0.3 mm along y and 0.02° about z off the truth, in the base frame
        let located = Pose(
            Isometry3::from_parts(
                Translation3::new(0.0, 0.0003, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.02f64.to_radians()),
            ) * truth.0,
        );
        let record = serde_json::to_value(Located {
            part: "box".into(),
            t_base_part: located,
            fitness: 0.99,
            rmse_m: 1e-4,
            coverage: 0.8,
            hypotheses: 1,
            scene_points: 1000,
            state: None,
            initial: crate::jobs::localize::Initial::global(),
        })
        .unwrap();
        let mut r = PartResult::new("box", "p", truth, None);
        localization_from_record(&record, &truth, &mut r);
        assert_eq!(r.t_base_part_estimated, Some(located));
        let deg = r.localization_error_deg.unwrap();
        assert!((deg - 0.02).abs() < 1e-9, "{deg}");
        // the turn about z moves the part's origin too: the error is at the part's origin
        let (m, _) = pose_error(located.iso(), truth.iso());
        assert!((r.localization_error_mm.unwrap() - m * 1e3).abs() < 1e-12);
        assert!(m > 0.0003 - 1e-9);
        assert_eq!(r.state, None);
    }
}
