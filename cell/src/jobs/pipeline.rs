//! A job as one-way data flow: capture → localize → transform → validate → time → execute →
//! monitor → record. Each stage takes the previous stage's value and returns its own, which is
//! reported to `progress` and journaled (`Event::Stage` with the stage's data) before the next
//! stage starts, so a crash leaves a journal that says how far the job got.
//!
//! Safety order: nothing is sent to the robot before every motion of the job has been checked:
//! the move to the capture pose (collision along the joint motion) before capturing, and the
//! program on the located part (reach, limits, singularities, collisions, timing) plus the move
//! to its start before executing. A failed check ends the job with nothing sent.

use super::execute::{self, Execution};
use super::journal::{Event, Journal};
use super::localize::{intensity_of, locate, EstimateInput, Located, NotLocated};
use super::runtime::CellRuntime;
use crate::pose::state::StateVerdict;
use cell_types::cell::{CellDescription, Mount};
use cell_types::Pose;
use drivers::sensor::Frame;
use nalgebra::Isometry3;
use programs::plan::{ArmKinematics, PlanOptions};
use programs::program::{Frame as ProgramFrame, Program};
use programs::timing::{JointLimits, TimingOptions};
use programs::validate::{
    cell_scene, check_program, CellSceneOptions, CheckOptions, Report, Scene, ValidateOptions,
};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// What to run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    /// Journal id; generated (`job-<unix ms>`) when absent.
    #[serde(default)]
    pub id: Option<String>,
    /// A program of the cell's `[[programs]]`.
    pub program: String,
    /// The sensor that captures the part (default: the cell's only sensor, else the first
    /// flange-mounted one).
    #[serde(default)]
    pub sensor: Option<String>,
    /// Joints (rad) to capture from, for a flange-mounted sensor; absent: where the robot is.
    #[serde(default)]
    pub capture_joints: Option<Vec<f64>>,
    /// Work volume the part lies in, `base_link`: `[xmin, ymin, zmin, xmax, ymax, zmax]` (m).
    #[serde(default)]
    pub crop: Option<[f64; 6]>,
    /// Validate and time only; move nothing.
    #[serde(default)]
    pub dry_run: bool,
    /// For a part with states: the state it left the previous station in. The state found
    /// must be this one or one the part's state graph lets follow it.
    #[serde(default)]
    pub previous_state: Option<String>,
}

/// The stages, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Capture,
    Localize,
    Transform,
    Validate,
    Time,
    Execute,
    Monitor,
    Record,
}

impl Stage {
    pub const ALL: [Stage; 8] = [
        Stage::Capture,
        Stage::Localize,
        Stage::Transform,
        Stage::Validate,
        Stage::Time,
        Stage::Execute,
        Stage::Monitor,
        Stage::Record,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Capture => "capture",
            Stage::Localize => "localize",
            Stage::Transform => "transform",
            Stage::Validate => "validate",
            Stage::Time => "time",
            Stage::Execute => "execute",
            Stage::Monitor => "monitor",
            Stage::Record => "record",
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Progress of a job, reported as it happens.
#[derive(Clone, Debug)]
pub enum Progress {
    Started(Stage),
    /// The stage's result (the same data as its journal record).
    Finished {
        stage: Stage,
        seconds: f64,
        data: Value,
    },
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Progress::Started(s) => write!(f, "{s}: started"),
            Progress::Finished { stage, seconds, .. } => {
                write!(f, "{stage}: done in {seconds:.2} s")
            }
        }
    }
}

/// Time spent in one stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageTime {
    pub stage: Stage,
    pub seconds: f64,
}

/// The capture the job localized in.
#[derive(Clone, Debug, Serialize)]
pub struct Capture {
    pub sensor: String,
    /// Robot joints at the exposure (rad).
    pub joints: [f64; 6],
    #[serde(rename = "T_base_camera")]
    pub t_base_camera: Pose,
    pub valid_points: usize,
    /// The frame itself (not serialized: megabytes).
    #[serde(skip)]
    pub frame: Arc<Frame>,
}

/// The program on the part, planned, validated and timed.
#[derive(Clone, Debug, Serialize)]
pub struct Prepared {
    pub report: Report,
    /// Duration of the timed path (s).
    pub duration_s: f64,
    /// The timed joint path at `dt` (not serialized).
    #[serde(skip)]
    pub trajectory: Vec<[f64; 6]>,
    pub dt: f64,
    /// Digital-output and dwell events of the program (`step`, `sample`, what), which the servo
    /// stream does not execute (it owns the command channel): reported, not hidden.
    pub events_not_executed: Vec<String>,
}

/// A finished job.
#[derive(Clone, Debug, Serialize)]
pub struct JobOutcome {
    pub id: String,
    pub program: String,
    pub capture: Option<Capture>,
    pub located: Option<Located>,
    pub prepared: Prepared,
    /// Whether the program was streamed to the robot (false for a dry run).
    pub executed: bool,
    pub execution: Option<Execution>,
    pub stages: Vec<StageTime>,
}

/// Why a job did not complete. Every variant before `Motion` means nothing was sent to the
/// robot for the program (a capture move may have run).
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("job refused: {0}")]
    Refused(String),
    #[error("job request: {0}")]
    Request(String),
    #[error("capture: {0}")]
    Capture(String),
    #[error("part `{part}` not found: {reason}")]
    PartNotFound { part: String, reason: String },
    #[error("program: {0}")]
    Program(String),
    #[error(
        "part `{part}`: {message}; program `{program}` was not run, nothing was sent to the robot"
    )]
    WrongState {
        part: String,
        program: String,
        message: String,
    },
    #[error("program `{program}` failed validation ({violations} violations): {first}; nothing was sent to the robot")]
    ValidationFailed {
        program: String,
        violations: usize,
        first: String,
        report: Box<Report>,
    },
    #[error("{what} collides: {message}; nothing was sent to the robot")]
    Collision { what: String, message: String },
    #[error("motion: {0}")]
    Motion(String),
    #[error("protective stop during {stage}: {message}")]
    ProtectiveStop { stage: Stage, message: String },
    #[error("tracking error {error_rad:.5} rad exceeds the limit {limit_rad:.5} rad")]
    Tracking { error_rad: f64, limit_rad: f64 },
    #[error("aborted during {0}")]
    Aborted(Stage),
    #[error("journal: {0}")]
    Journal(String),
}

impl JobError {
    /// A short machine-readable kind (journal and API).
    pub fn kind(&self) -> &'static str {
        match self {
            JobError::Refused(_) => "refused",
            JobError::Request(_) => "request",
            JobError::Capture(_) => "capture",
            JobError::PartNotFound { .. } => "part_not_found",
            JobError::Program(_) => "program",
            JobError::WrongState { .. } => "wrong_state",
            JobError::ValidationFailed { .. } => "validation_failed",
            JobError::Collision { .. } => "collision",
            JobError::Motion(_) => "motion",
            JobError::ProtectiveStop { .. } => "protective_stop",
            JobError::Tracking { .. } => "tracking",
            JobError::Aborted(_) => "aborted",
            JobError::Journal(_) => "journal",
        }
    }
}

fn append(
    journal: &Mutex<Journal>,
    id: &str,
    event: Event,
    stage: Option<&str>,
    data: Value,
) -> Result<(), JobError> {
    let write = || {
        let mut j = journal
            .lock()
            .map_err(|_| JobError::Journal("journal lock poisoned".into()))?;
        j.append(id, event, stage, data)
            .map(|_| ())
            .map_err(|e| JobError::Journal(e.to_string()))
    };
    // Each record is synced to disk, which can take tens of milliseconds on a loaded host;
    // on a multi-thread runtime the other tasks of this worker move to another thread meanwhile.
    match tokio::runtime::Handle::try_current().map(|h| h.runtime_flavor()) {
        Ok(tokio::runtime::RuntimeFlavor::MultiThread) => tokio::task::block_in_place(write),
        _ => write(),
    }
}

/// The state of `part` found by the localize stage, if it has states, checked against what
/// program `program` is valid for and, with `previous`, against the part's state graph. An
/// ambiguous or unrecognised state refuses the job with the evidence that could not decide.
fn state_gate(
    cell: &CellDescription,
    program: &str,
    part: &str,
    previous: Option<&str>,
    loc: &Located,
) -> Result<Option<String>, JobError> {
    let Some(report) = &loc.state else {
        return Ok(None);
    };
    let refuse = |message: String| JobError::WrongState {
        part: part.to_string(),
        program: program.to_string(),
        message,
    };
    let state = match &report.verdict {
        StateVerdict::Found { state, .. } => state,
        StateVerdict::Ambiguous { reason, .. } => {
            return Err(refuse(format!("its state is ambiguous: {reason}")))
        }
        StateVerdict::Unrecognised { reason } => {
            return Err(refuse(format!("its state is not recognised: {reason}")))
        }
    };
    let (Some(desc), Some(pref)) = (cell.part(part), cell.program(program)) else {
        return Ok(Some(state.clone()));
    };
    if !pref.valid_for(state) {
        let found = desc
            .state(state)
            .map(|s| s.components.clone())
            .unwrap_or_default();
        let why: Vec<String> = pref
            .states
            .iter()
            .filter_map(|v| desc.state(v))
            .map(|v| {
                let missing: Vec<&str> = v
                    .components
                    .iter()
                    .filter(|c| !found.contains(c))
                    .map(String::as_str)
                    .collect();
                let unexpected: Vec<&str> = found
                    .iter()
                    .filter(|c| !v.components.contains(c))
                    .map(String::as_str)
                    .collect();
                let mut d = Vec::new();
                if !missing.is_empty() {
                    d.push(format!("missing {}", missing.join(", ")));
                }
                if !unexpected.is_empty() {
                    d.push(format!("unexpected {}", unexpected.join(", ")));
                }
                format!("against `{}`: {}", v.name, d.join(", "))
            })
            .collect();
        return Err(refuse(format!(
            "found in state `{state}`, but the program is valid for {} only ({})",
            pref.states.join(", "),
            why.join("; ")
        )));
    }
    if let Some(prev) = previous {
        if !desc.may_follow(prev, state) {
            return Err(refuse(format!(
                "found in state `{state}`, which cannot follow its previous state `{prev}` (transitions: {})",
                desc.transitions
                    .iter()
                    .map(|[a, b]| format!("{a} → {b}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    }
    Ok(Some(state.clone()))
}

/// The program named `name` with its tool and part, checked against the cell (as `cell check`
/// does): the tool must be the cell's, the frame's part must be the cell's and the one the
/// `[[programs]]` entry runs it on.
pub fn resolve_program(
    cell: &CellDescription,
    name: &str,
) -> Result<(Program, Option<String>, Option<String>), String> {
    let file = cell.path.display().to_string();
    let pref = cell.program(name).ok_or_else(|| {
        let known: Vec<&str> = cell.programs.iter().map(|p| p.name.as_str()).collect();
        format!(
            "no program `{name}` in {file} (programs: {})",
            if known.is_empty() {
                "none".into()
            } else {
                known.join(", ")
            }
        )
    })?;
    let program = Program::load(&pref.file).map_err(|e| e.to_string())?;
    let pfile = pref.file.display().to_string();
    for t in program.tool.iter().chain(&pref.tool) {
        if cell.tool(t).is_none() {
            return Err(format!("{pfile}: tool: unknown tool `{t}` in {file}"));
        }
    }
    let tool = match (&program.tool, &pref.tool) {
        (Some(a), Some(b)) if a != b => {
            return Err(format!(
                "{pfile}: tool: the program names tool `{a}` but {file} runs it with `{b}`"
            ))
        }
        (Some(a), _) => Some(a.clone()),
        (None, b) => b.clone(),
    };
    let part = match &program.frame {
        ProgramFrame::Base => None,
        ProgramFrame::Part(p) => {
            if cell.part(p).is_none() {
                return Err(format!("{pfile}: frame: unknown part `{p}` in {file}"));
            }
            if let Some(q) = &pref.part {
                if q != p {
                    return Err(format!(
                        "{pfile}: frame: the program is taught on part `{p}` but {file} runs it on `{q}`"
                    ));
                }
            }
            Some(p.clone())
        }
    };
    Ok((program, tool, part))
}

/// First collision along the straight joint motion `from → to` (checked every 0.05 rad of the
/// largest joint travel, the start included), as a message.
pub fn joint_motion_collision(
    scene: &Scene,
    from: &[f64],
    to: &[f64],
    margin: f64,
) -> Option<String> {
    crate::calibrate::plan::first_collision_on_joint_line(from, to, 0.05, true, margin, |q, o| {
        scene.model.check(&scene.robot_q(q), o)
    })
}

fn pick_sensor(rt: &CellRuntime, req: &JobRequest) -> Result<String, JobError> {
    if let Some(s) = &req.sensor {
        if !rt.sensors.contains_key(s) {
            return Err(JobError::Request(format!(
                "sensor `{s}` is not connected (sensors: {})",
                rt.sensors.keys().cloned().collect::<Vec<_>>().join(", ")
            )));
        }
        return Ok(s.clone());
    }
    if rt.sensors.len() == 1 {
        return Ok(rt.sensors.keys().next().cloned().unwrap_or_default());
    }
    rt.cell
        .sensors
        .iter()
        .find(|s| s.mount == Mount::Flange && rt.sensors.contains_key(&s.name))
        .map(|s| s.name.clone())
        .ok_or_else(|| {
            JobError::Request("no sensor given and no flange-mounted sensor connected".into())
        })
}

/// Runs CPU-bound `f` on the blocking pool.
async fn blocking<T: Send + 'static>(
    what: &str,
    f: impl FnOnce() -> Result<T, JobError> + Send + 'static,
) -> Result<T, JobError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| JobError::Program(format!("{what} task: {e}")))?
}

/// Extra time a driver gets past the capture timeout to report it itself (its own error says
/// more than ours) before the pipeline gives up on it.
const CAPTURE_GRACE: Duration = Duration::from_millis(250);

/// A task cancelled when its handle is dropped.
struct AbortOnDrop<T>(tokio::task::JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// One capture of `sensor`, held to `timeout` whether or not the driver honours it: waiting
/// for the sensor (an earlier capture may hold it) and the capture itself both count. An
/// abort ends the wait at once. The capture runs on its own task, so a driver that blocks
/// its thread inside `capture` holds up that worker, not the timer; on a timeout or an abort
/// the task is cancelled, which drops the driver's future and releases the sensor for the
/// next job (a driver blocked inside its poll releases it when that poll returns).
async fn capture_frame(
    sensor: super::runtime::SharedSensor,
    sensor_name: &str,
    timeout: Duration,
    abort: &watch::Receiver<bool>,
) -> Result<Frame, JobError> {
    let got_sensor = Arc::new(AtomicBool::new(false));
    // Cancelled however this function ends, also when the job itself is dropped (the runner
    // drops a job that does not stop in time after an abort): a detached capture would keep
    // the sensor locked.
    let mut task = AbortOnDrop({
        let got_sensor = got_sensor.clone();
        tokio::spawn(async move {
            let mut s = sensor.lock().await;
            got_sensor.store(true, Ordering::SeqCst);
            s.capture(timeout).await
        })
    });
    let mut abort = abort.clone();
    let aborted = async move {
        // a dropped sender is no abort
        if abort.wait_for(|a| *a).await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    let waited = tokio::select! {
        r = tokio::time::timeout(timeout + CAPTURE_GRACE, &mut task.0) => r,
        _ = aborted => return Err(JobError::Aborted(Stage::Capture)),
    };
    let seconds = timeout.as_secs_f64();
    match waited {
        Ok(Ok(Ok(frame))) => Ok(frame),
        Ok(Ok(Err(e))) => Err(JobError::Capture(format!(
            "sensor `{sensor_name}` (capture timeout {seconds} s): {e}; the program was not sent to the robot"
        ))),
        Ok(Err(e)) => Err(JobError::Capture(format!(
            "sensor `{sensor_name}`: the capture task ended abnormally: {e}"
        ))),
        Err(_) => {
            let what = if got_sensor.load(Ordering::SeqCst) {
                "delivered no frame within the capture timeout"
            } else {
                "was still in use (an earlier capture had not returned) past the capture timeout"
            };
            Err(JobError::Capture(format!(
                "sensor `{sensor_name}` {what} of {seconds} s; the program was not sent to the robot"
            )))
        }
    }
}

/// Build the collision scene of the cell (with the part where located) off the async threads.
async fn scene_of(
    rt: &CellRuntime,
    tool: Option<String>,
    part: Option<(String, Isometry3<f64>)>,
    part_state: Option<String>,
) -> Result<(Scene, ArmKinematics, Isometry3<f64>), JobError> {
    let cell = rt.cell.clone();
    let acm_samples = rt.limits.acm_samples;
    tokio::task::spawn_blocking(move || {
        cell_scene(
            &cell,
            &CellSceneOptions {
                tool,
                part,
                part_state,
                acm_samples,
                seed: 1,
            },
        )
    })
    .await
    .map_err(|e| JobError::Program(format!("scene task: {e}")))?
    .map_err(JobError::Program)
}

/// Runs one job on `rt`; see the module documentation. `abort` ends the job at the next stage
/// boundary (or within a second while streaming, the robot brought to a stop) when it turns
/// true. Only one job runs at a time on a runtime: a second one is refused.
pub async fn run_job(
    rt: &CellRuntime,
    req: &JobRequest,
    journal: &Mutex<Journal>,
    abort: &watch::Receiver<bool>,
    mut progress: impl FnMut(&Progress),
) -> Result<JobOutcome, JobError> {
    let Ok(_motion) = rt.motion_lock.try_lock() else {
        return Err(JobError::Refused(
            "another job is running on this cell (one motion job at a time)".into(),
        ));
    };
    let id = req.id.clone().unwrap_or_else(|| {
        format!(
            "job-{}",
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis())
                .unwrap_or(0)
        )
    });
    append(
        journal,
        &id,
        Event::Started,
        None,
        json!({ "request": req, "cell": rt.cell.path.display().to_string() }),
    )?;
    let result = stages(rt, req, &id, journal, abort, &mut progress).await;
    let t = Instant::now();
    progress(&Progress::Started(Stage::Record));
    match result {
        Ok(mut outcome) => {
            let summary = json!({
                "executed": outcome.executed,
                "T_base_part": outcome.located.as_ref().map(|l| l.t_base_part),
                "duration_s": outcome.prepared.duration_s,
                "min_clearance_m": outcome.prepared.report.min_clearance_m,
                "execution": outcome.execution,
                "stages": outcome.stages,
            });
            append(journal, &id, Event::Succeeded, None, summary)?;
            let seconds = t.elapsed().as_secs_f64();
            outcome.stages.push(StageTime {
                stage: Stage::Record,
                seconds,
            });
            progress(&Progress::Finished {
                stage: Stage::Record,
                seconds,
                data: json!({ "event": "succeeded" }),
            });
            Ok(outcome)
        }
        Err(e) => {
            let event = if matches!(e, JobError::Aborted(_)) {
                Event::Aborted
            } else {
                Event::Failed
            };
            let mut data = json!({ "kind": e.kind(), "error": e.to_string() });
            if let JobError::ValidationFailed { report, .. } = &e {
                data["report"] = serde_json::to_value(report).unwrap_or(Value::Null);
            }
            // A journal failure is reported over the job's own error only when it is the error.
            if !matches!(e, JobError::Journal(_)) {
                append(journal, &id, event, None, data)?;
            }
            progress(&Progress::Finished {
                stage: Stage::Record,
                seconds: t.elapsed().as_secs_f64(),
                data: json!({ "event": e.kind() }),
            });
            Err(e)
        }
    }
}

/// Stage bookkeeping: start, finish (journal + progress + timing), abort check.
struct Run<'a, P: FnMut(&Progress)> {
    id: &'a str,
    journal: &'a Mutex<Journal>,
    abort: &'a watch::Receiver<bool>,
    progress: &'a mut P,
    stages: Vec<StageTime>,
    t: Instant,
    stage: Stage,
}

impl<P: FnMut(&Progress)> Run<'_, P> {
    fn start(&mut self, stage: Stage) -> Result<(), JobError> {
        if *self.abort.borrow() {
            return Err(JobError::Aborted(stage));
        }
        self.stage = stage;
        self.t = Instant::now();
        (self.progress)(&Progress::Started(stage));
        Ok(())
    }

    fn finish(&mut self, data: Value) -> Result<(), JobError> {
        let seconds = self.t.elapsed().as_secs_f64();
        let name = self.stage.name();
        let mut record = data.clone();
        if let Value::Object(m) = &mut record {
            m.insert("seconds".into(), json!(seconds));
        }
        append(self.journal, self.id, Event::Stage, Some(name), record)?;
        self.stages.push(StageTime {
            stage: self.stage,
            seconds,
        });
        (self.progress)(&Progress::Finished {
            stage: self.stage,
            seconds,
            data,
        });
        Ok(())
    }
}

async fn stages<P: FnMut(&Progress)>(
    rt: &CellRuntime,
    req: &JobRequest,
    id: &str,
    journal: &Mutex<Journal>,
    abort: &watch::Receiver<bool>,
    progress: &mut P,
) -> Result<JobOutcome, JobError> {
    let (program, tool, part_name) =
        resolve_program(&rt.cell, &req.program).map_err(JobError::Program)?;
    let mut run = Run {
        id,
        journal,
        abort,
        progress,
        stages: Vec::new(),
        t: Instant::now(),
        stage: Stage::Capture,
    };
    let status = rt.control.status();
    if status.protective_stop {
        return Err(JobError::Refused(format!(
            "the robot is in a protective stop (safety mode {})",
            status.safety_mode
        )));
    }

    // capture + localize (programs in a part frame only)
    let mut capture = None;
    let mut located = None;
    let mut part_state = None;
    if let (Some(prev), Some(part)) = (&req.previous_state, &part_name) {
        // resolve_program checked that the part is the cell's
        if let Some(Err(e)) = rt.cell.part(part).map(|p| p.require_state(prev)) {
            return Err(JobError::Request(format!("previous_state `{prev}`: {e}")));
        }
    }
    if let Some(part) = &part_name {
        let sensor_name = pick_sensor(rt, req)?;
        let calib = rt.calibration.get(&sensor_name).ok_or_else(|| {
            JobError::Refused(format!(
                "sensor `{sensor_name}` has no calibration: run `cell calibrate` first"
            ))
        })?;
        let l = &rt.limits;
        // A NaN residual is as bad as a large one.
        let too_big = |v: f64, max: f64| v.is_nan() || v > max;
        if too_big(calib.rms_px, l.max_calibration_rms_px)
            || calib
                .verification_max_mm
                .is_some_and(|mm| too_big(mm, l.max_calibration_verification_mm))
        {
            return Err(JobError::Refused(format!(
                "the calibration of `{sensor_name}` ({}) is not good enough: {:.3} px RMS (limit {:.3}), held-back views off by up to {} mm (limit {:.3}); recalibrate",
                calib.source,
                calib.rms_px,
                l.max_calibration_rms_px,
                calib.verification_max_mm.map_or("?".into(), |v| format!("{v:.3}")),
                l.max_calibration_verification_mm
            )));
        }
        run.start(Stage::Capture)?;
        let (scene0, arm0, _) = scene_of(rt, tool.clone(), None, None).await?;
        if let Some(qc) = &req.capture_joints {
            if calib.mount != Mount::Flange {
                return Err(JobError::Request(format!(
                    "capture_joints given but sensor `{sensor_name}` is world-mounted"
                )));
            }
            let qc: [f64; 6] = qc
                .as_slice()
                .try_into()
                .ok()
                .filter(|q: &[f64; 6]| q.iter().all(|v| v.is_finite()))
                .ok_or_else(|| {
                    JobError::Request(format!(
                        "capture_joints: need 6 finite joint values (rad), got {qc:?}"
                    ))
                })?;
            let q_now = rt.control.status().actual_q;
            if let Some(m) = joint_motion_collision(&scene0, &q_now, &qc, l.margin.max(0.005)) {
                return Err(JobError::Collision {
                    what: "the move to the capture pose".into(),
                    message: m,
                });
            }
            execute::move_joints(rt, &qc, Stage::Capture).await?;
        }
        let joints = rt.control.status().actual_q;
        let t_base_camera = calib.t_base_camera(&arm0.fk(&joints));
        let sensor = rt.sensors[&sensor_name].clone();
        let frame = capture_frame(sensor, &sensor_name, rt.limits.capture_timeout, abort).await?;
        let valid_points = frame
            .cloud
            .points
            .iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .count();
        let cap = Capture {
            sensor: sensor_name.clone(),
            joints,
            t_base_camera: Pose(t_base_camera),
            valid_points,
            frame: Arc::new(frame),
        };
        run.finish(serde_json::to_value(&cap).unwrap_or(Value::Null))?;

        run.start(Stage::Localize)?;
        let model = rt.part_model(part).map_err(JobError::Program)?;
        let estimator = rt.part_estimator(part).map_err(JobError::Program)?;
        let frame = cap.frame.clone();
        let crop = req.crop.map(|c| ([c[0], c[1], c[2]], [c[3], c[4], c[5]]));
        let res = tokio::task::spawn_blocking(move || {
            let intensity = match &estimator {
                Some(_) => Some(
                    intensity_of(frame.image.channels, &frame.image.data)
                        .map_err(NotLocated::Error)?,
                ),
                None => None,
            };
            let estimate =
                estimator
                    .as_deref()
                    .zip(intensity.as_deref())
                    .map(|(estimator, intensity)| EstimateInput {
                        estimator,
                        intensity,
                    });
            locate(
                &model,
                &frame.cloud,
                Some(&frame.intrinsics),
                &t_base_camera,
                crop,
                estimate,
            )
        })
        .await
        .map_err(|e| JobError::Program(format!("localize task: {e}")))?;
        let loc = res.map_err(|e| JobError::PartNotFound {
            part: part.clone(),
            reason: match e {
                NotLocated::EmptyScene(m) => format!("nothing in the work volume: {m}"),
                NotLocated::NotFound(m) => m,
                NotLocated::Ambiguous(m) => format!("ambiguous: {m}"),
                NotLocated::Error(m) => m,
            },
        })?;
        run.finish(serde_json::to_value(&loc).unwrap_or(Value::Null))?;
        part_state = state_gate(
            &rt.cell,
            &req.program,
            part,
            req.previous_state.as_deref(),
            &loc,
        )?;
        capture = Some(cap);
        located = Some(loc);
    }

    // transform + validate + time (CPU-heavy work off the async threads, which also carry the
    // controller's RTDE link and watchdog)
    run.start(Stage::Transform)?;
    let part = part_name
        .clone()
        .zip(located.as_ref().map(|l| *l.t_base_part.iso()));
    let (scene, arm, tool_tcp) = scene_of(rt, tool.clone(), part.clone(), part_state).await?;
    let (scene, arm) = (Arc::new(scene), Arc::new(arm));
    let program = Arc::new(program);
    let t_flange_tcp = program.tcp.as_ref().map_or(tool_tcp, |p| *p.iso());
    let plan_options = PlanOptions::default();
    let plan = {
        let (program, arm, part, plan_options) =
            (program.clone(), arm.clone(), part.clone(), plan_options);
        blocking("transform", move || {
            let part_ref = part.as_ref().map(|(n, t)| (n.as_str(), t));
            let steps = programs::transform::to_base(&program, part_ref, &t_flange_tcp)
                .map_err(|e| JobError::Program(e.to_string()))?;
            programs::plan::plan(
                &arm,
                &steps,
                &t_flange_tcp,
                program.start_joints.as_deref(),
                &plan_options,
            )
            .map_err(|e| JobError::Program(e.to_string()))
        })
        .await?
    };
    run.finish(json!({
        "samples": plan.samples.len(),
        "segments": plan.segments.len(),
        "T_flange_tcp": Pose(t_flange_tcp),
    }))?;

    run.start(Stage::Validate)?;
    let limits = JointLimits::from_robot(scene.model.robot(), &arm.chain.joints, rt.limits.amax)
        .with_max_velocity(rt.limits.max_stream_joint_speed);
    let options = CheckOptions {
        plan: plan_options,
        validate: ValidateOptions {
            margin: rt.limits.margin,
            part_margin: rt.limits.part_margin,
            ..Default::default()
        },
        timing: Some((limits.clone(), TimingOptions::default())),
    };
    let report = {
        let (program, scene, arm, part) =
            (program.clone(), scene.clone(), arm.clone(), part.clone());
        blocking("validate", move || {
            let part_ref = part.as_ref().map(|(n, t)| (n.as_str(), t));
            check_program(&program, &scene, &arm, &t_flange_tcp, part_ref, &options)
                .map_err(JobError::Program)
        })
        .await?
    };
    if !report.pass {
        let first = report
            .first_violation
            .as_ref()
            .map_or(String::new(), |v| v.message.clone());
        run.finish(json!({
            "pass": false,
            "report": serde_json::to_value(&report).unwrap_or(Value::Null),
        }))?;
        return Err(JobError::ValidationFailed {
            program: program.name.clone(),
            violations: report.violations.len(),
            first,
            report: Box::new(report),
        });
    }
    let q_start: Vec<f64> = plan
        .samples
        .first()
        .map(|s| s.q.clone())
        .unwrap_or_default();
    let q_now = rt.control.status().actual_q;
    if let Some(m) = joint_motion_collision(&scene, &q_now, &q_start, rt.limits.margin.max(0.005)) {
        run.finish(json!({ "pass": false, "approach": m }))?;
        return Err(JobError::Collision {
            what: "the move to the program's start".into(),
            message: m,
        });
    }
    run.finish(json!({
        "pass": true,
        "violations": 0,
        "min_clearance_m": report.min_clearance_m,
        "duration_s": report.duration,
    }))?;
    drop(scene);

    run.start(Stage::Time)?;
    let plan = Arc::new(plan);
    let (duration_s, dt, trajectory) = {
        let (plan, arm) = (plan.clone(), arm.clone());
        blocking("time", move || {
            let timed = programs::plan::time_plan(
                &plan,
                &arm,
                &t_flange_tcp,
                &limits,
                &TimingOptions::default(),
            )
            .map_err(|e| JobError::Program(format!("timing: {e}")))?;
            let samples = timed.timed.sample();
            let trajectory: Vec<[f64; 6]> = samples
                .q
                .iter()
                .map(|q| {
                    <[f64; 6]>::try_from(q.as_slice()).map_err(|_| {
                        JobError::Program(format!(
                            "the arm has {} joints, the UR controller drives 6",
                            q.len()
                        ))
                    })
                })
                .collect::<Result<_, _>>()?;
            Ok((timed.timed.duration, samples.dt, trajectory))
        })
        .await?
    };
    let events_not_executed: Vec<String> = plan
        .events
        .iter()
        .map(|e| format!("step {} (sample {}): {:?}", e.step, e.sample, e.kind))
        .collect();
    let prepared = Prepared {
        report,
        duration_s,
        trajectory,
        dt,
        events_not_executed,
    };
    run.finish(json!({
        "duration_s": prepared.duration_s,
        "dt": prepared.dt,
        "samples": prepared.trajectory.len(),
        "events_not_executed": prepared.events_not_executed,
    }))?;

    let mut execution = None;
    if !req.dry_run {
        run.start(Stage::Execute)?;
        let streamed = execute::stream(rt, &prepared.trajectory, prepared.dt, abort).await?;
        run.finish(json!({ "stream": streamed.report, "approach_s": streamed.approach_s }))?;

        run.start(Stage::Monitor)?;
        let ex = execute::monitor(streamed, &prepared.trajectory, &rt.limits)?;
        run.finish(serde_json::to_value(&ex).unwrap_or(Value::Null))?;
        execution = Some(ex);
    }
    Ok(JobOutcome {
        id: id.to_string(),
        program: program.name.clone(),
        capture,
        located,
        executed: execution.is_some(),
        prepared,
        execution,
        stages: run.stages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::sensor::{BoxFuture, Health, Sensor, SensorError, SensorInfo, SensorSettings};

    /// A sensor that never delivers: it ignores the timeout (`honours: false`, a hung device)
    /// or reports it after waiting it out (`honours: true`, a well-behaved driver).
    struct Stalled {
        honours: bool,
        dropped: Arc<AtomicBool>,
    }

    struct SetOnDrop(Arc<AtomicBool>);
    impl Drop for SetOnDrop {
        fn drop(&mut self) {
            self.0.store(true, Ordering::SeqCst);
        }
    }

    impl Sensor for Stalled {
        fn info(&self) -> SensorInfo {
            SensorInfo {
                name: "cam".into(),
                model: "stalled (test)".into(),
                serial: "0".into(),
                firmware: None,
            }
        }
        fn intrinsics(&self) -> cell_types::Intrinsics {
            cell_types::Intrinsics::pinhole(500.0, 500.0, 320.0, 240.0)
        }
        fn settings(&self) -> SensorSettings {
            SensorSettings::default()
        }
        fn set_settings(&mut self, _: SensorSettings) -> Result<(), SensorError> {
            Ok(())
        }
        fn health(&self) -> Health {
            Health::Ok
        }
        fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
            let guard = SetOnDrop(self.dropped.clone());
            let honours = self.honours;
            Box::pin(async move {
                let _guard = guard;
                if honours {
                    tokio::time::sleep(timeout).await;
                    return Err(SensorError::Timeout(timeout));
                }
                std::future::pending().await
            })
        }
    }

    fn stalled(honours: bool) -> (super::super::runtime::SharedSensor, Arc<AtomicBool>) {
        let dropped = Arc::new(AtomicBool::new(false));
        let s: Box<dyn Sensor> = Box::new(Stalled {
            honours,
            dropped: dropped.clone(),
        });
        (Arc::new(tokio::sync::Mutex::new(s)), dropped)
    }

    const T: Duration = Duration::from_millis(200);

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_hung_capture_times_out_names_the_sensor_and_frees_it() {
        let (sensor, dropped) = stalled(false);
        let (_tx, abort) = watch::channel(false);
        let t0 = Instant::now();
        let e = capture_frame(sensor.clone(), "cam", T, &abort)
            .await
            .unwrap_err();
        let took = t0.elapsed();
        assert_eq!(e.kind(), "capture");
        assert_eq!(
            e.to_string(),
            "capture: sensor `cam` delivered no frame within the capture timeout of 0.2 s; the program was not sent to the robot"
        );
        assert!(took >= T + CAPTURE_GRACE, "{took:?}");
        assert!(took < Duration::from_secs(5), "{took:?}");
        // cancelled: the driver's future is dropped and the sensor unlocked
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(dropped.load(Ordering::SeqCst));
        assert!(sensor.try_lock().is_ok());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_driver_reporting_its_own_timeout_keeps_its_error_and_a_busy_sensor_times_out() {
        let (sensor, _) = stalled(true);
        let (_tx, abort) = watch::channel(false);
        let e = capture_frame(sensor.clone(), "cam", T, &abort)
            .await
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "capture: sensor `cam` (capture timeout 0.2 s): capture timed out after 200ms; the program was not sent to the robot"
        );
        // someone else holds the sensor for longer than the timeout
        let held = sensor.clone().lock_owned().await;
        let e = capture_frame(sensor.clone(), "cam", T, &abort)
            .await
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("capture: sensor `cam` was still in use (an earlier capture had not returned) past the capture timeout of 0.2 s"),
            "{e}"
        );
        drop(held);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_abort_ends_a_hung_capture_at_once() {
        let (sensor, dropped) = stalled(false);
        let (tx, abort) = watch::channel(false);
        let long = Duration::from_secs(3600);
        let job = tokio::spawn({
            let sensor = sensor.clone();
            async move { capture_frame(sensor, "cam", long, &abort).await }
        });
        tokio::time::sleep(Duration::from_millis(100)).await;
        let t0 = Instant::now();
        tx.send(true).unwrap();
        let r = tokio::time::timeout(Duration::from_secs(5), job)
            .await
            .expect("the abort ends the capture")
            .unwrap();
        assert!(matches!(r, Err(JobError::Aborted(Stage::Capture))), "{r:?}");
        assert!(t0.elapsed() < Duration::from_secs(2));
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(dropped.load(Ordering::SeqCst));
        assert!(sensor.try_lock().is_ok());
    }
}
