//! One job through the job pipeline (`crate::jobs::pipeline::run_job`), which journals the
//! job's `started` record, every stage and the outcome. The runtime is built per job from the
//! calibration files as they are now (the runner has just checked them), the service's control
//! interface and its sensors.

use super::api::JobRequest;
use super::runner::RunnerContext;
use super::service::event;
use crate::jobs::{run_job, CellRuntime, JobError, SensorCalibration, SharedSensor};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::sync::Arc;
use tokio::sync::watch;

/// Why a job did not succeed.
#[derive(Debug, Clone, PartialEq)]
pub enum JobFailure {
    Aborted(String),
    Failed { stage: String, error: String },
}

/// The runtime for this job: the calibrations as they are on disk now (the runner checked
/// them), the service's control interface and sensors.
fn runtime(ctx: &RunnerContext) -> Result<CellRuntime, JobFailure> {
    let desc = (*ctx.desc).clone();
    let mut calibration = BTreeMap::new();
    for s in &desc.sensors {
        let path = super::calibration::calibration_path(&desc, s);
        let c =
            SensorCalibration::load(&path, &s.name, s.mount).map_err(|e| JobFailure::Failed {
                stage: "refused".into(),
                error: e,
            })?;
        calibration.insert(s.name.clone(), c);
    }
    let sensors: BTreeMap<String, SharedSensor> = ctx
        .sensors
        .iter()
        .map(|s| (s.name.clone(), s.device.clone()))
        .collect();
    Ok(CellRuntime::new(
        desc,
        ctx.control.clone(),
        sensors,
        calibration,
        ctx.job_limits.clone(),
    ))
}

/// Runs job `id`; `abort` turning `Some` stops it at the next stage boundary or mid-stream.
pub async fn execute(
    ctx: &RunnerContext,
    id: &str,
    request: &JobRequest,
    abort: watch::Receiver<Option<String>>,
) -> Result<Value, JobFailure> {
    let rt = Arc::new(runtime(ctx)?);
    let req = crate::jobs::JobRequest {
        id: Some(id.to_string()),
        program: request.program.clone(),
        sensor: None,
        capture_joints: None,
        crop: None,
        dry_run: false,
        previous_state: request.previous_state.clone(),
    };
    let (tx, rx) = watch::channel(false);
    let mut ab = abort.clone();
    let fwd = tokio::spawn(async move {
        if ab.wait_for(|a| a.is_some()).await.is_ok() {
            let _ = tx.send(true);
        }
    });
    let events = ctx.events.clone();
    let job = id.to_string();
    let r = run_job(&rt, &req, &ctx.journal, &rx, |p| {
        let _ = events.send(event(
            "job",
            json!({ "id": job, "progress": p.to_string() }),
        ));
    })
    .await;
    fwd.abort();
    match r {
        Ok(o) => Ok(json!({ "executed": o.executed, "stages": o.stages })),
        Err(JobError::Aborted(stage)) => Err(JobFailure::Aborted(format!("during {stage}"))),
        Err(e) => Err(JobFailure::Failed {
            stage: e.kind().into(),
            error: e.to_string(),
        }),
    }
}
