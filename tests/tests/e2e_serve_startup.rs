//! `cell serve` against the simulated cell over its TCP interfaces (`sim::cell::SimCell` on
//! loopback ephemeral ports): startup to READY, supervision (RTDE cut and reconnected, the
//! control program stopped and restarted, the dashboard lost and reopened), a calibration
//! that is missing or has large residuals (NOT READY, jobs refused, nothing moves), bad input
//! at every place a user types, and graceful shutdown.

use cell::serve::api::{JobControl, JobControlError, JobRequest};
use cell::serve::{Environment, ServeConfig, Service};
use cell_e2e::*;
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

const TOKEN: &str = "e2e-token";

fn config(cell: &Path) -> ServeConfig {
    let mut c = ServeConfig::new(cell.to_path_buf(), TOKEN.into());
    c.api_bind = "127.0.0.1:0".parse().unwrap();
    c.journal = cell.parent().unwrap().join("journal/jobs.jsonl");
    c.watchdog = Duration::from_millis(100);
    c.connect_timeout = Duration::from_secs(10);
    c
}

async fn wait_status(s: &Service, timeout: Duration, what: &str, f: impl Fn(&Value) -> bool) {
    let t0 = Instant::now();
    loop {
        let st = s.status();
        if f(&st) {
            return;
        }
        assert!(
            t0.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}; status: {st:#}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn max_speed(s: &Service) -> f64 {
    let h = s.sim().expect("sim").emulator().state();
    h.actual_qd.iter().fold(0.0, |m, v| m.max(v.abs()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ready_supervised_reconnects_and_graceful_shutdown() {
    let dir = scratch("serve-ready");
    let cell = demo_cell_in(&dir, |t| t);
    write_truth_calibration(&cell, None, 0.05);
    let t0 = Instant::now();
    let s = Service::start_sim(config(&cell), None)
        .await
        .expect("serve starts");
    let ready = s.ready_after().expect("READY");
    eprintln!("READY after {ready:?} (loaded machine)");
    assert!(ready <= t0.elapsed());
    let st = s.status();
    assert_eq!(st["state"], "ready", "{st:#}");
    assert_eq!(st["robot"]["robot_mode"], "RUNNING");
    assert_eq!(st["robot"]["safety_mode"], "NORMAL");
    assert_eq!(st["robot"]["program_running"], true);
    for sensor in ["zivid", "realsense"] {
        assert_eq!(st["connections"]["sensors"][sensor]["up"], true, "{st:#}");
    }
    // the ground truth agrees: the emulated robot is powered, brakes released, program running
    let truth = s.sim().unwrap().emulator().state();
    assert_eq!(truth.robot_mode, sim::controller::robot_mode::RUNNING);
    assert_eq!(truth.runtime_state, sim::controller::runtime_state::PLAYING);

    // the same over HTTP, and the calibration endpoint shows both sensors
    let (code, api) = http(s.api_addr(), "GET", "/api/status", None, "").await;
    assert_eq!((code, api["state"].as_str()), (200, Some("ready")));
    let (code, cal) = http(s.api_addr(), "GET", "/api/calibration", None, "").await;
    assert_eq!(code, 200);
    assert_eq!(cal["zivid"]["key"], "T_flange_camera", "{cal:#}");
    assert_eq!(cal["realsense"]["key"], "T_base_camera", "{cal:#}");

    // someone stops the control program (pendant stop button): the supervisor restarts it
    let restarts = st["connections"]["control_program"]["reconnects"]
        .as_u64()
        .unwrap();
    s.sim().unwrap().emulator().dashboard("stop").await;
    wait_status(&s, Duration::from_secs(5), "program seen stopped", |st| {
        st["connections"]["control_program"]["up"] == false
            || st["connections"]["control_program"]["reconnects"].as_u64() > Some(restarts)
    })
    .await;
    wait_status(&s, Duration::from_secs(10), "program restarted", |st| {
        st["state"] == "ready"
            && st["connections"]["control_program"]["reconnects"].as_u64() > Some(restarts)
    })
    .await;
    assert_eq!(
        s.sim().unwrap().emulator().state().runtime_state,
        sim::controller::runtime_state::PLAYING
    );

    // graceful shutdown: robot at rest, nothing left running
    let report = s.shutdown("test").await;
    assert!(report.robot_stopped, "{report:?}");
    assert_eq!(report.aborted_job, None);
    assert!(report.seconds < 5.0, "{report:?}");
}

/// The operator API's event stream (`GET /api/events`, server-sent events), read in the
/// background from the moment it is open.
struct EventTap {
    text: std::sync::Arc<std::sync::Mutex<String>>,
    task: tokio::task::JoinHandle<()>,
}

impl EventTap {
    /// Opens the stream and waits for its first event (the current status), so that every
    /// event sent after this returns is seen.
    async fn open(api: std::net::SocketAddr) -> EventTap {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut s = tokio::net::TcpStream::connect(api)
            .await
            .expect("API connects");
        s.write_all(b"GET /api/events HTTP/1.1\r\nHost: x\r\nAccept: text/event-stream\r\n\r\n")
            .await
            .unwrap();
        let text = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let sink = text.clone();
        let task = tokio::spawn(async move {
            let mut buf = [0u8; 8192];
            while let Ok(n) = s.read(&mut buf).await {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        let tap = EventTap { text, task };
        tap.wait_for(
            "status",
            Duration::from_secs(5),
            "the first status event",
            |_| true,
        )
        .await;
        tap
    }

    /// The data of every `kind` event so far.
    fn events(&self, kind: &str) -> Vec<Value> {
        let text = self.text.lock().unwrap().clone();
        let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
        let tag = format!("event: {kind}");
        lines
            .windows(2)
            .filter(|w| w[0] == tag)
            .filter_map(|w| w[1].strip_prefix("data: "))
            .filter_map(|d| serde_json::from_str(d).ok())
            .collect()
    }

    /// How many `kind` events so far match `f`.
    fn count(&self, kind: &str, f: impl Fn(&Value) -> bool) -> usize {
        self.events(kind).iter().filter(|e| f(e)).count()
    }

    /// Waits for the first `kind` event matching `f`, returns it.
    async fn wait_for(
        &self,
        kind: &str,
        timeout: Duration,
        what: &str,
        f: impl Fn(&Value) -> bool,
    ) -> Value {
        self.wait_nth(kind, 1, timeout, what, f).await
    }

    /// Waits for the `n`-th (1-based) `kind` event matching `f`, returns it.
    async fn wait_nth(
        &self,
        kind: &str,
        n: usize,
        timeout: Duration,
        what: &str,
        f: impl Fn(&Value) -> bool,
    ) -> Value {
        let t0 = Instant::now();
        loop {
            if let Some(e) = self.events(kind).into_iter().filter(|e| f(e)).nth(n - 1) {
                return e;
            }
            assert!(
                t0.elapsed() < timeout,
                "timed out after {timeout:?} waiting for a `{kind}` event: {what}; events so far: {:?}",
                self.events(kind)
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

impl Drop for EventTap {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn rtde_reconnects(st: &Value) -> u64 {
    st["connections"]["rtde"]["reconnects"]
        .as_u64()
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtde_cut_while_idle_is_a_fault_then_reconnects_to_ready() {
    let dir = scratch("serve-rtde-cut");
    let cell = demo_cell_in(&dir, |t| t);
    write_truth_calibration(&cell, None, 0.05);
    let (sim, proxy, s) = serve_through_rtde_proxy(&cell, config(&cell), 71).await;
    assert_eq!(rtde_reconnects(&s.status()), 0);
    let tap = EventTap::open(s.api_addr()).await;

    // A short drop (a switch glitch): the client reconnects after its first backoff (50 ms),
    // often before the supervisor's next 100 ms look. It is still reported and counted.
    proxy.cut();
    wait_status(
        &s,
        Duration::from_secs(10),
        "short RTDE drop reported",
        |st| {
            st["state"] == "ready"
                && rtde_reconnects(st) >= 1
                && st["connections"]["rtde"]["last_loss"]["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("re-established"))
        },
    )
    .await;
    let short = rtde_reconnects(&s.status());
    let e = tap
        .wait_for("log", Duration::from_secs(5), "RTDE re-established", |e| {
            e["connection"] == "rtde"
                && e["message"]
                    .as_str()
                    .unwrap_or("")
                    .contains("re-established")
        })
        .await;
    assert!(e["reconnects"].as_u64() >= Some(1), "{e}");

    // A pulled cable, plugged back in after 1.5 s: new connections are closed unanswered
    // meanwhile, so the fault lasts and must be seen.
    let is_lost = |e: &Value| {
        e["connection"] == "rtde" && e["message"].as_str().unwrap_or("").contains("lost:")
    };
    let lost_before = tap.count("log", is_lost);
    proxy.cut_for(Duration::from_millis(1500));
    let t_cut = Instant::now();
    wait_status(&s, Duration::from_secs(5), "RTDE fault", |st| {
        st["state"] == "fault" && st["detail"].as_str().unwrap_or("").starts_with("RTDE")
    })
    .await;
    // a job is refused while the link is down, and nothing is journaled
    let r = s.jobs().start(JobRequest {
        program: "door_spray".into(),
        part: None,
        previous_state: None,
    });
    assert!(matches!(r, Err(JobControlError::NotReady(_))), "{r:?}");
    assert_eq!(s.journal().lock().unwrap().jobs().count(), 0);
    tap.wait_nth(
        "log",
        lost_before + 1,
        Duration::from_secs(5),
        "RTDE lost by the pulled cable",
        is_lost,
    )
    .await;
    // the RTDE client reconnects with backoff once the cable is back; the supervisor sees the
    // cell ready again
    wait_status(&s, Duration::from_secs(10), "ready after reconnect", |st| {
        st["state"] == "ready" && rtde_reconnects(st) > short
    })
    .await;
    assert!(
        t_cut.elapsed() >= Duration::from_millis(1400),
        "ready again {:?} after a 1.5 s outage",
        t_cut.elapsed()
    );
    assert!(
        proxy.refused() >= 1,
        "the client tried while the cable was out"
    );
    let st = s.status();
    assert_eq!(
        st["connections"]["rtde"]["last_loss"]["seen_down"], true,
        "{st:#}"
    );
    tap.wait_for(
        "log",
        Duration::from_secs(5),
        "RTDE re-established after the outage",
        |e| {
            e["connection"] == "rtde"
                && e["message"]
                    .as_str()
                    .unwrap_or("")
                    .contains("re-established (once) after: reconnecting")
        },
    )
    .await;
    let report = s.shutdown("test").await;
    assert!(report.robot_stopped);
    sim.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibration_missing_or_with_large_residuals_refuses_jobs_and_nothing_moves() {
    let dir = scratch("serve-calib");
    let cell = demo_cell_in(&dir, |t| t);
    // no calibration at all: up, NOT READY, the reason names the file and the command to run
    let s = Service::start_sim(config(&cell), None)
        .await
        .expect("serve starts");
    assert!(s.ready_after().is_none());
    let why = s.not_ready().unwrap();
    assert!(
        why.contains("calibration") && why.contains("zivid.json") && why.contains("cell calibrate"),
        "{why}"
    );
    assert_eq!(s.status()["state"], "not_ready");
    let q0 = s.sim().unwrap().emulator().state().actual_q;
    let (code, e) = post_job(s.api_addr(), TOKEN, "door_spray").await;
    assert_eq!(code, 503, "{e}");
    assert!(e["error"].as_str().unwrap().contains("zivid.json"), "{e}");

    // a calibration written while serving, but with 5 px residuals: still refused, and the
    // error says which file, which field and the limit
    write_truth_calibration(&cell, None, 5.0);
    let (code, e) = post_job(s.api_addr(), TOKEN, "door_spray").await;
    assert_eq!(code, 503, "{e}");
    let msg = e["error"].as_str().unwrap();
    assert!(
        msg.contains("residuals.rms_px")
            && msg.contains("5.0000 px exceeds the limit of 1.0000 px"),
        "{msg}"
    );
    let (_, cal) = http(s.api_addr(), "GET", "/api/calibration", None, "").await;
    assert!(
        cal["zivid"]["error"].as_str().unwrap().contains("rms_px"),
        "{cal:#}"
    );
    assert_eq!(s.journal().lock().unwrap().jobs().count(), 0);
    assert!(max_abs_diff(&q0, &s.sim().unwrap().emulator().state().actual_q) < 1e-12);
    assert!(max_speed(&s) == 0.0);
    s.shutdown("test").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_a_clear_error_and_nothing_moves() {
    // the cell description: errors name file, line and field
    let dir = scratch("serve-bad");
    let cell = demo_cell_in(&dir, |t| {
        t.replace("flange_link = \"tool0\"", "flange_link = 7")
    });
    let e = Service::start_sim(config(&cell), None)
        .await
        .err()
        .expect("a broken cell.toml is refused")
        .to_string();
    assert!(e.contains("cell.toml:") && e.contains("flange_link"), "{e}");
    let cell = demo_cell_in(&dir, |t| t.replace("host = \"127.0.0.1\"\n", ""));
    let e = Service::start(config(&cell), Environment::Description)
        .await
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("cell.toml") && e.contains("host"), "{e}");
    let cell = demo_cell_in(&dir, |t| {
        t + "\n[[peripherals]]\nname = \"valve\"\nkind = \"canbus\"\nport = \"/dev/null\"\n"
    });
    let e = Service::start_sim(config(&cell), None)
        .await
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("peripherals[0]") && e.contains("canbus"), "{e}");
    // an empty token is refused before anything connects
    let cell = demo_cell_in(&dir, |t| t);
    let mut c = config(&cell);
    c.token = " ".into();
    let e = Service::start_sim(c, None).await.err().unwrap().to_string();
    assert!(e.contains("token"), "{e}");
    // a controller that is not there: startup gives up after connect_timeout, naming it
    let mut c = config(&cell);
    c.connect_timeout = Duration::from_millis(500);
    let t0 = Instant::now();
    let e = Service::start(
        c,
        Environment::Given {
            controller: cell::serve::connections::ControllerAddrs {
                dashboard: "127.0.0.72:9".into(),
                rtde: "127.0.0.72:9".into(),
                script: "127.0.0.72:9".into(),
            },
            sensors: Vec::new(),
        },
    )
    .await
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("dashboard 127.0.0.72:9"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(5));

    // API bodies and tokens on a running service
    write_truth_calibration(&cell, None, 0.05);
    let s = Service::start_sim(config(&cell), None)
        .await
        .expect("serve starts");
    assert!(s.ready_after().is_some(), "{:#}", s.status());
    let q0 = s.sim().unwrap().emulator().state().actual_q;
    let a = s.api_addr();
    let cases: Vec<(Option<&str>, &str, u16, &str)> = vec![
        (
            None,
            r#"{"program": "door_spray"}"#,
            401,
            "Authorization: Bearer",
        ),
        (
            Some("wrong"),
            r#"{"program": "door_spray"}"#,
            401,
            "wrong token",
        ),
        (Some(""), r#"{"program": "door_spray"}"#, 401, "token"),
        (Some(TOKEN), "", 400, "request body"),
        (Some(TOKEN), "{", 400, "request body"),
        (Some(TOKEN), r#"{"program": 5}"#, 400, "invalid type"),
        (Some(TOKEN), r#"{"progrm": "door_spray"}"#, 400, "progrm"),
        (
            Some(TOKEN),
            r#"{"program": "door_spray", "speed": 9}"#,
            400,
            "speed",
        ),
        (
            Some(TOKEN),
            r#"{"program": "nope"}"#,
            400,
            "program `nope` is not in",
        ),
        (
            Some(TOKEN),
            r#"{"program": "door_spray", "part": "box"}"#,
            400,
            "taught on part `door`",
        ),
        (
            Some(TOKEN),
            r#"{"program": "door_spray", "part": "wheel"}"#,
            400,
            "part `wheel`",
        ),
    ];
    for (token, body, want, msg) in cases {
        let (code, e) = http(a, "POST", "/api/jobs", token, body).await;
        assert_eq!(code, want, "{body}: {e}");
        let text = e["error"].as_str().unwrap_or_default();
        assert!(
            text.to_lowercase().contains(&msg.to_lowercase()),
            "{body}: {text}"
        );
    }
    let (code, _) = http(a, "POST", "/api/jobs/job-1/abort", Some(TOKEN), "").await;
    assert_eq!(code, 404);
    let (code, _) = http(a, "POST", "/api/jobs/job-1/abort", None, "").await;
    assert_eq!(code, 401);
    let (code, _) = http(a, "GET", "/api/jobs/%00", None, "").await;
    assert_eq!(code, 404);
    // nothing was journaled and the robot never moved
    assert_eq!(s.journal().lock().unwrap().jobs().count(), 0);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(max_abs_diff(&q0, &s.sim().unwrap().emulator().state().actual_q) < 1e-12);
    s.shutdown("test").await;
}
