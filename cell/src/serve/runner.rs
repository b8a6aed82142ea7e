//! The job runner behind the API's job endpoints: one motion job at a time, each journaled
//! durably from the request to its outcome, executed by the job pipeline
//! (`crate::jobs::pipeline`), abortable.
//!
//! A job is refused before anything is journaled when the request names no program of the cell
//! or a part the program is not for, when the cell is not ready (connection down, protective
//! stop) or when the calibration is missing or not plausible (re-checked for every job: the
//! file may have been replaced while serving). Accepted, the pipeline journals it `started`
//! with its inputs, then each stage and the terminal record (`succeeded`, `failed` with the
//! error, `aborted`); the runner journals the end only of a job the pipeline could not finish
//! (dropped after an abort it did not honour in time). After a failure or an
//! abort the robot is stopped (`stopj`) and the runner waits until it is at rest.

use super::api::{ApiEvent, JobControl, JobControlError, JobRequest};
use super::calibration::{check_all, CalibrationLimits};
use super::connections::SensorHandle;
use super::service::{event, stop_robot};
use super::supervise::Health;
use crate::jobs::{Event, Journal};
use cell_types::cell::CellDescription;
use drivers::ur::control::{ScriptState, UrControl};
use serde_json::{json, Value};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, watch};

/// What the runner works with.
pub struct RunnerContext {
    pub desc: Arc<CellDescription>,
    pub control: Arc<UrControl>,
    pub sensors: Arc<Vec<SensorHandle>>,
    pub journal: Arc<Mutex<Journal>>,
    pub events: broadcast::Sender<ApiEvent>,
    pub health: Arc<Mutex<Health>>,
    pub limits: CalibrationLimits,
    /// What every job is held to.
    pub job_limits: crate::jobs::JobLimits,
    /// The calibration document the API shows, refreshed by every job's check.
    pub calibration: watch::Sender<Value>,
}

struct Current {
    id: String,
    /// `Some(reason)` asks the job to stop.
    abort: watch::Sender<Option<String>>,
    task: tokio::task::JoinHandle<()>,
}

/// How long a job may take to wind down after an abort before the runner drops it (dropping
/// the stream stops the setpoints; the control program's watchdog then stops the robot).
const ABORT_GRACE: Duration = Duration::from_secs(2);

/// The service's job runner.
pub struct JobRunner {
    ctx: Arc<RunnerContext>,
    current: Arc<Mutex<Option<Current>>>,
    next: AtomicU64,
    handle: tokio::runtime::Handle,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // every critical section below leaves the data consistent; a panic elsewhere does not
    // make it unusable
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl JobRunner {
    /// Must be created inside a tokio runtime (jobs run on it).
    pub fn new(ctx: RunnerContext) -> JobRunner {
        // ids continue after the journal's highest `job-N`, so they stay unique over restarts
        let next = lock(&ctx.journal)
            .jobs()
            .filter_map(|j| j.id.strip_prefix("job-")?.parse::<u64>().ok())
            .max()
            .unwrap_or(0)
            + 1;
        JobRunner {
            ctx: Arc::new(ctx),
            current: Arc::new(Mutex::new(None)),
            next: AtomicU64::new(next),
            handle: tokio::runtime::Handle::current(),
        }
    }

    /// The id of the job running now.
    pub fn running(&self) -> Option<String> {
        lock(&self.current)
            .as_ref()
            .filter(|c| !c.task.is_finished())
            .map(|c| c.id.clone())
    }

    /// Why a job cannot start now (connections, robot, calibration), `None` when it can.
    pub fn not_ready(&self) -> Option<String> {
        lock(&self.ctx.health).not_ready()
    }

    fn check_request(&self, r: &JobRequest) -> Result<(), JobControlError> {
        let desc = &self.ctx.desc;
        let file = desc.path.display();
        let Some(p) = desc.program(&r.program) else {
            let known: Vec<&str> = desc.programs.iter().map(|p| p.name.as_str()).collect();
            return Err(JobControlError::BadRequest(format!(
                "program `{}` is not in {file} (programs: {})",
                r.program,
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            )));
        };
        if let Some(part) = &r.part {
            if desc.part(part).is_none() {
                return Err(JobControlError::BadRequest(format!(
                    "part `{part}` is not in {file}"
                )));
            }
            if let Some(want) = &p.part {
                if want != part {
                    return Err(JobControlError::BadRequest(format!(
                        "program `{}` is taught on part `{want}`, not `{part}`",
                        r.program
                    )));
                }
            }
            if p.part.is_none() {
                return Err(JobControlError::BadRequest(format!(
                    "program `{}` runs in the robot's base frame, on no part; leave `part` out",
                    r.program
                )));
            }
        }
        Ok(())
    }

    /// Re-reads every calibration; updates the API's document and the health.
    fn check_calibration(&self) -> Option<String> {
        let (doc, err) = check_all(&self.ctx.desc, &self.ctx.limits);
        self.ctx.calibration.send_replace(doc);
        let err = err.map(|e| e.to_string());
        lock(&self.ctx.health).calibration = err.clone();
        err
    }

    /// Aborts the running job (if any) for a shutdown and waits for it to end; returns its id.
    pub async fn shutdown(&self, reason: &str) -> Option<String> {
        let current = lock(&self.current).take();
        let c = current?;
        if c.task.is_finished() {
            return None;
        }
        let _ = c.abort.send(Some(reason.to_string()));
        let mut task = c.task;
        if tokio::time::timeout(ABORT_GRACE * 2, &mut task)
            .await
            .is_err()
        {
            task.abort();
        }
        Some(c.id)
    }
}

impl JobControl for JobRunner {
    fn start(&self, request: JobRequest) -> Result<String, JobControlError> {
        self.check_request(&request)?;
        let mut current = lock(&self.current);
        if let Some(c) = current.as_ref().filter(|c| !c.task.is_finished()) {
            return Err(JobControlError::Busy(c.id.clone()));
        }
        if let Some(j) = lock(&self.ctx.journal).running() {
            return Err(JobControlError::Busy(j.id.clone()));
        }
        if let Some(why) = self.not_ready() {
            if !why.starts_with("calibration:") {
                return Err(JobControlError::NotReady(why));
            }
        }
        if let Some(why) = self.check_calibration() {
            return Err(JobControlError::NotReady(format!(
                "calibration: {why}; the job was not started"
            )));
        }
        let id = format!("job-{}", self.next.fetch_add(1, Ordering::SeqCst));
        let inputs = json!({
            "program": request.program,
            "part": request.part,
            "cell": self.ctx.desc.path.display().to_string(),
        });
        let _ = self.ctx.events.send(event(
            "job",
            json!({ "id": id, "event": "started", "inputs": inputs }),
        ));
        let (abort, abort_rx) = watch::channel(None);
        let ctx = self.ctx.clone();
        let job_id = id.clone();
        let task = self.handle.spawn(async move {
            run_one(ctx, job_id, request, abort_rx).await;
        });
        *current = Some(Current {
            id: id.clone(),
            abort,
            task,
        });
        Ok(id)
    }

    fn abort(&self, id: &str) -> Result<(), JobControlError> {
        let current = lock(&self.current);
        if let Some(c) = current
            .as_ref()
            .filter(|c| c.id == id && !c.task.is_finished())
        {
            let _ = c.abort.send(Some("aborted by the operator".into()));
            return Ok(());
        }
        match lock(&self.ctx.journal).job(id) {
            Ok(_) => Err(JobControlError::NotRunning(id.to_string())),
            Err(_) => Err(JobControlError::Unknown(id.to_string())),
        }
    }
}

/// Runs one job to its terminal journal record.
async fn run_one(
    ctx: Arc<RunnerContext>,
    id: String,
    request: JobRequest,
    mut abort: watch::Receiver<Option<String>>,
) {
    let t0 = Instant::now();
    // A watchdog stop or a script error stays latched until a command clears it.
    let st = ctx.control.status();
    if matches!(
        st.script_state,
        ScriptState::WatchdogStopped | ScriptState::Error
    ) {
        if let Err(e) = ctx.control.reset().await {
            tracing::warn!(target: "serve", "job {id}: reset of the control program: {e}");
        }
    }
    let job = super::execute::execute(&ctx, &id, &request, abort.clone());
    tokio::pin!(job);
    let result = tokio::select! {
        r = &mut job => r,
        _ = async { let _ = abort.wait_for(|a| a.is_some()).await; } => {
            // the pipeline sees the same signal; give it time to stop the stream cleanly
            match tokio::time::timeout(ABORT_GRACE, &mut job).await {
                Ok(r) => r,
                Err(_) => Err(super::execute::JobFailure::Aborted("did not stop in time; dropped".into())),
            }
        }
    };
    let aborted = abort.borrow().clone();
    let seconds = t0.elapsed().as_secs_f64();
    let (event_kind, data) = match (result, aborted) {
        (Ok(outcome), None) => (
            Event::Succeeded,
            json!({ "seconds": seconds, "outcome": outcome }),
        ),
        (Ok(outcome), Some(why)) => (
            Event::Aborted,
            json!({ "seconds": seconds, "reason": why, "outcome": outcome }),
        ),
        (Err(super::execute::JobFailure::Aborted(detail)), why) => (
            Event::Aborted,
            json!({ "seconds": seconds, "reason": why.unwrap_or_else(|| detail.clone()), "detail": detail }),
        ),
        (Err(super::execute::JobFailure::Failed { stage, error }), why) => match why {
            Some(why) => (
                Event::Aborted,
                json!({ "seconds": seconds, "reason": why, "stage": stage, "error": error }),
            ),
            None => (
                Event::Failed,
                json!({ "seconds": seconds, "stage": stage, "error": error }),
            ),
        },
    };
    if event_kind != Event::Succeeded {
        let stopped = stop_robot(&ctx.control).await;
        if !stopped {
            tracing::warn!(target: "serve", "job {id}: the robot was not seen at rest after the job ended");
        }
    }
    let kind = format!("{event_kind:?}").to_lowercase();
    {
        // The pipeline journals the outcome itself; the runner does where it could not: the
        // job was dropped after an abort, or refused before its `started` record.
        let mut j = lock(&ctx.journal);
        let state = j.job(&id).map(|s| s.running()).ok();
        let res = match state {
            Some(false) => Ok(()),
            Some(true) => j.append(&id, event_kind, None, data.clone()).map(|_| ()),
            None => j
                .append(&id, Event::Started, None, json!({ "request": request }))
                .and_then(|_| j.append(&id, event_kind, None, data.clone()))
                .map(|_| ()),
        };
        if let Err(e) = res {
            tracing::error!(target: "serve", "job {id}: journal: {e}");
        }
    }
    tracing::info!(target: "serve", "job {id} {kind} after {seconds:.2} s");
    let _ = ctx.events.send(event(
        "job",
        json!({ "id": id, "event": kind, "data": data }),
    ));
}
