//! The operator API over real HTTP on loopback: read endpoints, token on mutating ones, one
//! job at a time, the event stream, and the operator page rendered by headless Chromium.
//!
//! The job runner behind the API is a small journal-backed stand-in (the API's contract with the
//! runner is the `JobControl` trait); the journal is the real one.

use cell::jobs::{Event, Journal};
use cell::serve::api::{ApiEvent, ApiState, JobControl, JobControlError, JobRequest};
use cell::serve::serve_api;
use serde_json::{json, Value};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{broadcast, watch};

struct JournalJobs {
    journal: Arc<Mutex<Journal>>,
    events: broadcast::Sender<ApiEvent>,
    next: AtomicU64,
}

impl JobControl for JournalJobs {
    fn start(&self, r: JobRequest) -> Result<String, JobControlError> {
        if r.program != "door_spray" {
            return Err(JobControlError::BadRequest(format!(
                "program `{}` is not in the cell description",
                r.program
            )));
        }
        let mut j = self.journal.lock().unwrap();
        if let Some(run) = j.running() {
            return Err(JobControlError::Busy(run.id.clone()));
        }
        let id = format!("job-{}", self.next.fetch_add(1, Ordering::SeqCst));
        j.append(&id, Event::Started, None, json!({ "program": r.program }))
            .map_err(|e| JobControlError::BadRequest(e.to_string()))?;
        let _ = self.events.send(ApiEvent {
            kind: "job".into(),
            data: json!({ "id": id, "event": "started" }),
        });
        Ok(id)
    }
    fn abort(&self, id: &str) -> Result<(), JobControlError> {
        let mut j = self.journal.lock().unwrap();
        let job = j.job(id).map_err(|_| JobControlError::Unknown(id.into()))?;
        if !job.running() {
            return Err(JobControlError::NotRunning(id.into()));
        }
        j.append(id, Event::Aborted, None, json!({ "by": "operator" }))
            .map_err(|e| JobControlError::BadRequest(e.to_string()))?;
        Ok(())
    }
}

async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, Value) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut out))
        .await
        .expect("response in time")
        .unwrap();
    let text = String::from_utf8_lossy(&out).to_string();
    let code: u16 = text[9..12].parse().unwrap();
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("");
    (
        code,
        serde_json::from_str(body).unwrap_or(Value::String(body.to_string())),
    )
}

struct Server {
    addr: SocketAddr,
    status: watch::Sender<Value>,
    journal: Arc<Mutex<Journal>>,
    _dir: std::path::PathBuf,
}

async fn start(name: &str) -> Server {
    let dir = std::env::temp_dir().join(format!("cell-serve-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (journal, _) = Journal::open(&dir.join("journal.jsonl")).unwrap();
    let journal = Arc::new(Mutex::new(journal));
    let (status, status_rx) = watch::channel(
        json!({ "state": "ready", "robot": { "robot_mode": "RUNNING", "safety_mode": "NORMAL" } }),
    );
    let (_cal, cal_rx) = watch::channel(
        json!({ "T_flange_camera": [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0], "rms_px": 0.12 }),
    );
    let (events, _) = broadcast::channel(64);
    let jobs = Arc::new(JournalJobs {
        journal: journal.clone(),
        events: events.clone(),
        next: AtomicU64::new(1),
    });
    let state = Arc::new(ApiState {
        status: status_rx,
        calibration: cal_rx,
        journal: journal.clone(),
        jobs,
        events,
        token: "s3cret".into(),
    });
    let (addr, _task) = serve_api(
        "127.0.0.1:0".parse().unwrap(),
        state,
        std::future::pending(),
    )
    .await
    .unwrap();
    std::mem::forget(_cal);
    Server {
        addr,
        status,
        journal,
        _dir: dir,
    }
}

#[tokio::test]
async fn endpoints_token_and_one_job_at_a_time() {
    let s = start("api").await;
    let (code, st) = http(s.addr, "GET", "/api/status", None, "").await;
    assert_eq!((code, st["state"].as_str()), (200, Some("ready")));
    let (code, cal) = http(s.addr, "GET", "/api/calibration", None, "").await;
    assert_eq!(code, 200);
    assert_eq!(cal["rms_px"], 0.12);

    // mutating without or with a wrong token: refused, nothing journaled
    let body = r#"{"program": "door_spray"}"#;
    let (code, e) = http(s.addr, "POST", "/api/jobs", None, body).await;
    assert_eq!(code, 401, "{e}");
    let (code, _) = http(s.addr, "POST", "/api/jobs", Some("guess"), body).await;
    assert_eq!(code, 401);
    assert_eq!(s.journal.lock().unwrap().jobs().count(), 0);

    // bad bodies: 400 naming the problem
    let (code, e) = http(
        s.addr,
        "POST",
        "/api/jobs",
        Some("s3cret"),
        r#"{"progrm": "x"}"#,
    )
    .await;
    assert_eq!(code, 400);
    assert!(e["error"].as_str().unwrap().contains("progrm"), "{e}");
    let (code, e) = http(
        s.addr,
        "POST",
        "/api/jobs",
        Some("s3cret"),
        r#"{"program": "nope"}"#,
    )
    .await;
    assert_eq!(code, 400);
    assert!(e["error"].as_str().unwrap().contains("nope"));

    let (code, r) = http(s.addr, "POST", "/api/jobs", Some("s3cret"), body).await;
    assert_eq!(code, 202, "{r}");
    let id = r["id"].as_str().unwrap().to_string();
    // a second job while the first runs: rejected
    let (code, e) = http(s.addr, "POST", "/api/jobs", Some("s3cret"), body).await;
    assert_eq!(code, 409);
    assert!(e["error"].as_str().unwrap().contains(&id));

    let (code, j) = http(s.addr, "GET", &format!("/api/jobs/{id}"), None, "").await;
    assert_eq!((code, j["state"].as_str()), (200, Some("started")));
    let (code, _) = http(s.addr, "POST", &format!("/api/jobs/{id}/abort"), None, "").await;
    assert_eq!(code, 401);
    let (code, _) = http(
        s.addr,
        "POST",
        &format!("/api/jobs/{id}/abort"),
        Some("s3cret"),
        "",
    )
    .await;
    assert_eq!(code, 202);
    let (code, _) = http(
        s.addr,
        "POST",
        &format!("/api/jobs/{id}/abort"),
        Some("s3cret"),
        "",
    )
    .await;
    assert_eq!(code, 409);
    let (code, _) = http(s.addr, "GET", "/api/jobs/job-99", None, "").await;
    assert_eq!(code, 404);
    let (code, list) = http(s.addr, "GET", "/api/jobs", None, "").await;
    assert_eq!(code, 200);
    assert_eq!(list["jobs"][0]["state"], "aborted");
    let (code, _) = http(s.addr, "GET", "/api/nothing", None, "").await;
    assert_eq!(code, 404);
}

#[tokio::test]
async fn event_stream_sends_status_then_changes() {
    let s = start("sse").await;
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /api/events HTTP/1.1\r\nHost: x\r\nAccept: text/event-stream\r\n\r\n")
        .await
        .unwrap();
    let mut seen = String::new();
    let mut buf = [0u8; 4096];
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while !seen.contains("\"state\":\"ready\"") {
        let n = tokio::time::timeout_at(deadline, c.read(&mut buf))
            .await
            .expect("first status event")
            .unwrap();
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    assert!(seen.contains("text/event-stream"), "{seen}");
    assert!(seen.contains("event: status"), "{seen}");
    s.status
        .send(json!({ "state": "fault", "detail": "protective stop" }))
        .unwrap();
    // status changes reach the stream through the service's event channel; here the test
    // publishes a job event the way the runner does
    let (code, _) = http(
        s.addr,
        "POST",
        "/api/jobs",
        Some("s3cret"),
        r#"{"program": "door_spray"}"#,
    )
    .await;
    assert_eq!(code, 202);
    while !seen.contains("event: job") {
        let n = tokio::time::timeout_at(deadline, c.read(&mut buf))
            .await
            .expect("job event")
            .unwrap();
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
}

/// The page in a real browser: Debian's `chromium`, headless, after its scripts ran.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_page_renders_status_and_last_job_in_headless_chromium() {
    let s = start("page").await;
    {
        let mut j = s.journal.lock().unwrap();
        j.append(
            "job-7",
            Event::Started,
            None,
            json!({ "program": "door_spray" }),
        )
        .unwrap();
        j.append(
            "job-7",
            Event::Stage,
            Some("localize"),
            json!({ "fitness": 0.93, "rmse_mm": 0.21 }),
        )
        .unwrap();
        j.append(
            "job-7",
            Event::Stage,
            Some("validate"),
            json!({ "pass": true, "margin": 0.01, "clearance": [0.05, 0.03, 0.02, 0.04] }),
        )
        .unwrap();
        j.append("job-7", Event::Succeeded, None, json!({ "seconds": 41.0 }))
            .unwrap();
    }
    let url = format!("http://{}/", s.addr);
    // The page opens its event stream 2 s after the first render; a virtual-time budget below
    // that lets Chromium finish the page's fetches and dump the DOM without waiting on the
    // stream. A browser that still hangs is killed and fails the test.
    let out = tokio::task::spawn_blocking(move || {
        let mut child = std::process::Command::new("chromium")
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--virtual-time-budget=1500",
                "--dump-dom",
                &url,
            ])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("Debian's chromium is installed (scripts/setup installs it)");
        let t0 = std::time::Instant::now();
        while child.try_wait().unwrap().is_none() {
            if t0.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                panic!("chromium did not finish within 60 s");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        child.wait_with_output().unwrap()
    })
    .await
    .unwrap();
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        dom.contains(r#"<span id="cell-state" class="state ok">ready</span>"#),
        "{dom}"
    );
    assert!(dom.contains("RUNNING"), "robot state shown: {dom}");
    assert!(dom.contains("job-7"), "{dom}");
    assert!(dom.contains("succeeded"));
    assert!(
        dom.contains("0.930000") || dom.contains("0.93"),
        "localization shown"
    );
    assert!(
        dom.contains(r#"id="clearance-plot""#),
        "clearance picture drawn: {dom}"
    );
}
