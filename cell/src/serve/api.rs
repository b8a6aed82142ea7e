//! The operator API: HTTP + JSON over axum, a live event stream (server-sent events) and the
//! operator page, served by the `cell serve` process.
//!
//! | method | path | does |
//! |---|---|---|
//! | GET | `/` | the operator page |
//! | GET | `/api/status` | cell status (robot, sensors, calibration, the running job) |
//! | GET | `/api/calibration` | the calibration in use |
//! | GET | `/api/jobs` | every journaled job, newest first |
//! | GET | `/api/jobs/{id}` | one job with its stages (localization, validation, …) |
//! | POST | `/api/jobs` | start a job `{ "program": NAME, "part": NAME? }` (token) |
//! | POST | `/api/jobs/{id}/abort` | abort the running job (token) |
//! | GET | `/api/events` | server-sent events: status changes and job events |
//!
//! Mutating endpoints need `Authorization: Bearer TOKEN`; the service binds to loopback unless
//! the cell description says otherwise. Errors are `{ "error": message }` with a 4xx status.

use super::page::PAGE_HTML;
use crate::jobs::{JobSummary, Journal};
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use std::convert::Infallible;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// A request to start a job.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    pub program: String,
    #[serde(default)]
    pub part: Option<String>,
    /// For a part with states: the state it left the previous station in (the state found
    /// must be it or follow it in the part's state graph).
    #[serde(default)]
    pub previous_state: Option<String>,
}

/// Why a job was not started or aborted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobControlError {
    /// Another motion job runs (only one at a time).
    #[error("job `{0}` is running; only one motion job runs at a time")]
    Busy(String),
    #[error("{0}")]
    BadRequest(String),
    #[error("job `{0}` is unknown")]
    Unknown(String),
    #[error("job `{0}` is not running")]
    NotRunning(String),
    /// The cell cannot run jobs now (not ready, fault).
    #[error("the cell is not ready: {0}")]
    NotReady(String),
}

/// What starts and aborts jobs: the service's job runner.
pub trait JobControl: Send + Sync {
    /// Validates the request, journals the job and starts it; returns its id.
    fn start(&self, request: JobRequest) -> Result<String, JobControlError>;
    fn abort(&self, id: &str) -> Result<(), JobControlError>;
}

/// One message of the live event stream.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ApiEvent {
    /// `status`, `job`, `log`.
    pub kind: String,
    pub data: serde_json::Value,
}

/// Everything the API reads and drives.
pub struct ApiState {
    /// The newest cell status document.
    pub status: watch::Receiver<serde_json::Value>,
    pub calibration: watch::Receiver<serde_json::Value>,
    pub journal: Arc<Mutex<Journal>>,
    pub jobs: Arc<dyn JobControl>,
    pub events: broadcast::Sender<ApiEvent>,
    /// The bearer token mutating requests must carry.
    pub token: String,
}

type Shared = Arc<ApiState>;

struct ApiError(StatusCode, String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(serde_json::json!({ "error": self.1 }))).into_response()
    }
}

impl From<JobControlError> for ApiError {
    fn from(e: JobControlError) -> Self {
        let code = match &e {
            JobControlError::Busy(_) | JobControlError::NotRunning(_) => StatusCode::CONFLICT,
            JobControlError::BadRequest(_) => StatusCode::BAD_REQUEST,
            JobControlError::Unknown(_) => StatusCode::NOT_FOUND,
            JobControlError::NotReady(_) => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError(code, e.to_string())
    }
}

/// Constant-time comparison, so the token cannot be guessed byte by byte from response times.
fn token_matches(given: &[u8], want: &[u8]) -> bool {
    given.len() == want.len()
        && given
            .iter()
            .zip(want)
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

fn authorize(st: &ApiState, headers: &HeaderMap) -> Result<(), ApiError> {
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match given {
        Some(t) if token_matches(t.as_bytes(), st.token.as_bytes()) => Ok(()),
        Some(_) => Err(ApiError(StatusCode::UNAUTHORIZED, "wrong token".into())),
        None => Err(ApiError(
            StatusCode::UNAUTHORIZED,
            "this request changes the cell: send `Authorization: Bearer TOKEN`".into(),
        )),
    }
}

fn job_json(j: &JobSummary) -> serde_json::Value {
    serde_json::json!({
        "id": j.id,
        "state": j.state,
        "started": j.started,
        "ended": j.ended,
        "inputs": j.inputs,
        "stages": j.stages.iter().map(|(name, data)| serde_json::json!({ "stage": name, "data": data })).collect::<Vec<_>>(),
        "outcome": j.outcome,
    })
}

async fn page() -> Html<&'static str> {
    Html(PAGE_HTML)
}

async fn status(State(st): State<Shared>) -> Json<serde_json::Value> {
    Json(st.status.borrow().clone())
}

async fn calibration(State(st): State<Shared>) -> Json<serde_json::Value> {
    Json(st.calibration.borrow().clone())
}

fn lock(st: &ApiState) -> std::sync::MutexGuard<'_, Journal> {
    // A panic while holding the lock cannot leave the journal half-written (each append is
    // one write), so the data behind a poisoned lock is still good.
    st.journal.lock().unwrap_or_else(|p| p.into_inner())
}

async fn list_jobs(State(st): State<Shared>) -> Json<serde_json::Value> {
    let j = lock(&st);
    let mut jobs: Vec<_> = j.jobs().map(job_json).collect();
    jobs.reverse();
    Json(serde_json::json!({ "jobs": jobs }))
}

async fn get_job(
    State(st): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let j = lock(&st);
    let job = j
        .job(&id)
        .map_err(|e| ApiError(StatusCode::NOT_FOUND, e.to_string()))?;
    Ok(Json(job_json(job)))
}

async fn start_job(
    State(st): State<Shared>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    authorize(&st, &headers)?;
    let req: JobRequest = serde_json::from_slice(&body).map_err(|e| {
        ApiError(
            StatusCode::BAD_REQUEST,
            format!("request body: {e} (expected {{\"program\": NAME, \"part\": NAME}})"),
        )
    })?;
    let id = st.jobs.start(req)?;
    Ok((StatusCode::ACCEPTED, Json(serde_json::json!({ "id": id }))))
}

async fn abort_job(
    State(st): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    authorize(&st, &headers)?;
    st.jobs.abort(&id)?;
    Ok((
        StatusCode::ACCEPTED,
        Json(serde_json::json!({ "id": id, "abort": "requested" })),
    ))
}

async fn events(
    State(st): State<Shared>,
) -> Sse<impl futures_util::Stream<Item = Result<SseEvent, Infallible>>> {
    let rx = st.events.subscribe();
    let first = st.status.borrow().clone();
    let stream = futures_util::stream::unfold((rx, Some(first)), |(mut rx, first)| async move {
        if let Some(s) = first {
            let ev = SseEvent::default().event("status").data(s.to_string());
            return Some((Ok(ev), (rx, None)));
        }
        loop {
            match rx.recv().await {
                Ok(e) => {
                    let ev = SseEvent::default().event(e.kind).data(e.data.to_string());
                    return Some((Ok(ev), (rx, None)));
                }
                // A slow page missed events; it gets the next ones (the status is
                // re-sent whole on every change, so nothing stays stale).
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
}

async fn not_found() -> ApiError {
    ApiError(StatusCode::NOT_FOUND, "no such endpoint".into())
}

/// The API and page router over `state`.
pub fn router(state: Arc<ApiState>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/status", get(status))
        .route("/api/calibration", get(calibration))
        .route("/api/jobs", get(list_jobs).post(start_job))
        .route("/api/jobs/{id}", get(get_job))
        .route("/api/jobs/{id}/abort", post(abort_job))
        .route("/api/events", get(events))
        .fallback(not_found)
        .with_state(state)
}
