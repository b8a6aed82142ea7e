//! `cell serve` killed mid-job and restarted (issue 11), with real processes: `cell sim` runs
//! the simulated cell (UR emulator on ephemeral loopback ports), `cell serve` connects to it
//! through `[robot.controller]` as to a real controller. A long motion job is started; once
//! the robot moves, serve is SIGKILLed. The control program's watchdog must stop the robot
//! (nobody else is left to); the restarted serve journals the job `interrupted` and does not
//! move the robot.
//!
//! The served cell is the demo cell without its `[[sensors]]`: a sensor of the description is
//! a real device (`drivers::sensor::from_description`: a structured-light camera on a serial
//! projector, a RealSense) that a separate `cell sim` process cannot stand in for, and the
//! base-frame program this test runs needs no capture. `cell sim` runs the full demo cell.

#[path = "../../tests/src/serve.rs"]
mod serve_support;

use drivers::ur::control::error_code;
use drivers::ur::rtde::{RtdeClient, RtdeConfig};
use serde_json::Value;
use serve_support::{demo_cell_in, http, post_job, scratch, swing_program};
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const TOKEN: &str = "kill-token";
/// The control program's watchdog (`--watchdog-ms`). Not the default 50 ms: on this shared
/// 2-core machine serve itself is sometimes not scheduled for 50 ms, and the watchdog then
/// (rightly) stops the job before the test kills anything.
const WATCHDOG: Duration = Duration::from_millis(200);
/// Deceleration of the control program's watchdog stop (`ControlConfig::stop_acc_j`), rad/s².
const STOP_ACC: f64 = 4.0;

drivers::rtde_recipe! {
    /// What the test watches of the robot, on its own RTDE connection.
    struct Motion {
        actual_q: [f64; 6] = "actual_q",
        actual_qd: [f64; 6] = "actual_qd",
        /// The control program's error code (`drivers::ur::control::error_code`).
        script_error: i32 = "output_int_register_29",
    }
}

/// A child process, killed if the test fails before it ends it; stderr goes to a file (a
/// pipe nobody reads would fill and block the process).
struct Proc {
    child: Child,
    name: &'static str,
    stderr: PathBuf,
    lines: mpsc::Receiver<String>,
}

impl Proc {
    fn spawn(name: &'static str, dir: &Path, args: &[&str]) -> Proc {
        let stderr = dir.join(format!("{name}.stderr"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_cell"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .expect("cell runs");
        let out = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        Proc {
            child,
            name,
            stderr,
            lines,
        }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// The next stdout line matching `f` within `timeout`.
    fn line<T>(&mut self, timeout: Duration, what: &str, f: impl Fn(&str) -> Option<T>) -> T {
        let t0 = Instant::now();
        loop {
            let left = timeout.saturating_sub(t0.elapsed());
            // blocking: tell the runtime, so the test's RTDE reader keeps its worker
            match tokio::task::block_in_place(|| self.lines.recv_timeout(left)) {
                Ok(l) => {
                    if let Some(v) = f(&l) {
                        return v;
                    }
                    assert!(
                        !l.starts_with("NOT READY"),
                        "{}: {l}\nstderr:\n{}",
                        self.name,
                        self.stderr()
                    );
                }
                Err(_) => panic!(
                    "{}: no {what} within {timeout:?}; stderr:\n{}",
                    self.name,
                    self.stderr()
                ),
            }
        }
    }

    /// SIGTERM, then the exit code and stderr.
    fn terminate(mut self) -> (Option<i32>, String) {
        let ok = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "{}: kill -TERM", self.name);
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return (st.code(), self.stderr());
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "{}: still running 20 s after SIGTERM; stderr:\n{}",
                self.name,
                self.stderr()
            );
            tokio::task::block_in_place(|| std::thread::sleep(Duration::from_millis(20)));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `host:port` after `prefix` on a line of `cell sim`'s banner.
fn addr_after(line: &str, prefix: &str) -> Option<SocketAddr> {
    line.trim_start()
        .strip_prefix(prefix)?
        .split(',')
        .map(str::trim)
        .map(|a| a.parse().ok())
        .collect::<Option<Vec<SocketAddr>>>()
        .and_then(|v| v.get(if prefix == "script" { 1 } else { 0 }).copied())
}

/// The demo cell without its `[[sensors]]`, with the swing program, its controller at the
/// given ports of `cell sim`.
fn served_cell(dir: &Path, dashboard: u16, script: u16, rtde: u16) -> PathBuf {
    std::fs::write(dir.join("swing.toml"), swing_program("swing", 0.5, 6, 0.4)).unwrap();
    demo_cell_in(dir, |t| {
        let mut out = String::new();
        let mut in_sensor = false;
        for line in t.lines() {
            let l = line.trim();
            if l.starts_with('[') {
                in_sensor = l == "[[sensors]]";
            }
            if !in_sensor {
                out += line;
                out += "\n";
            }
        }
        assert!(!out.contains("[[sensors]]"));
        let controller = format!(
            "[robot.controller]\ndashboard_port = {dashboard}\nscript_port = {script}\nrtde_port = {rtde}\n"
        );
        assert!(out.contains("[robot.controller]\n"));
        out.replace("[robot.controller]\n", &controller)
            + &format!(
                "\n[[programs]]\nname = \"swing\"\nfile = \"{}\"\ntool = \"spray_gun\"\n",
                dir.join("swing.toml").display()
            )
    })
}

fn serve(
    name: &'static str,
    dir: &Path,
    cell: &Path,
    token: &Path,
    journal: &Path,
) -> (Proc, SocketAddr) {
    let mut p = Proc::spawn(
        name,
        dir,
        &[
            "serve",
            cell.to_str().unwrap(),
            "--bind",
            "127.0.0.1:0",
            "--token-file",
            token.to_str().unwrap(),
            "--journal",
            journal.to_str().unwrap(),
            "--watchdog-ms",
            &WATCHDOG.as_millis().to_string(),
            "--connect-timeout",
            "20",
        ],
    );
    let api = p.line(Duration::from_secs(90), "READY line", |l| {
        l.strip_prefix("READY: operator API on http://")?
            .split('/')
            .next()?
            .parse()
            .ok()
    });
    (p, api)
}

fn speed(m: &Motion) -> f64 {
    m.actual_qd.iter().fold(0.0, |a, v| a.max(v.abs()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_killed_mid_job_the_watchdog_stops_the_robot_and_the_restart_journals_it_interrupted()
{
    let dir = scratch("serve-kill");
    let sim_dir = dir.join("sim");
    std::fs::create_dir_all(&sim_dir).unwrap();
    let sim_cell = demo_cell_in(&sim_dir, |t| t);
    let mut sim = Proc::spawn(
        "sim",
        &dir,
        &[
            "sim",
            sim_cell.to_str().unwrap(),
            "--bind",
            "127.0.0.1",
            "--ephemeral-ports",
        ],
    );
    let banner = Duration::from_secs(60);
    let dashboard = sim.line(banner, "dashboard address", |l| addr_after(l, "dashboard"));
    let script = sim.line(banner, "script addresses", |l| addr_after(l, "script"));
    let rtde = sim.line(banner, "RTDE address", |l| addr_after(l, "RTDE"));

    let serve_dir = dir.join("serve");
    std::fs::create_dir_all(&serve_dir).unwrap();
    let cell = served_cell(&serve_dir, dashboard.port(), script.port(), rtde.port());
    let token = serve_dir.join("token");
    std::fs::write(&token, format!("{TOKEN}\n")).unwrap();
    let journal = serve_dir.join("journal");

    // the test's own view of the robot
    let robot = RtdeClient::<Motion>::connect(RtdeConfig::new(rtde.to_string()), &[])
        .await
        .expect("RTDE of cell sim");
    let mut motion = robot.subscribe();

    let (serve1, api) = serve("serve-1", &serve_dir, &cell, &token, &journal);
    let (code, r) = post_job(api, TOKEN, "swing").await;
    assert_eq!(code, 202, "{r}");
    let id = r["id"].as_str().unwrap().to_string();
    tokio::time::timeout(
        Duration::from_secs(60),
        motion.wait_for(|s| s.data.actual_qd[0].abs() > 0.3),
    )
    .await
    .unwrap_or_else(|_| {
        panic!(
            "the swing never moved; journal:\n{}\nserve stderr:\n{}",
            std::fs::read_to_string(journal.join("jobs.jsonl")).unwrap_or_default(),
            serve1.stderr()
        )
    })
    .unwrap();
    let j = http(api, "GET", &format!("/api/jobs/{id}"), None, "")
        .await
        .1;
    assert!(
        matches!(j["state"].as_str(), Some("started" | "stage")),
        "the job ended before the kill: {j:#}"
    );

    // SIGKILL: no shutdown code runs, the RTDE writes (and the watchdog register) just stop
    let before = robot.latest().data;
    assert_eq!(before.script_error, error_code::NONE, "{before:?}");
    let v = speed(&before);
    let mut serve1 = serve1;
    serve1.child.kill().unwrap();
    let killed = Instant::now();
    serve1.child.wait().unwrap();
    drop(serve1);
    // watchdog + deceleration from v + 1 s for this loaded machine (RTDE at 500 Hz, the test's
    // own reading included)
    let bound = WATCHDOG + Duration::from_secs_f64(v / STOP_ACC) + Duration::from_secs(1);
    tokio::time::timeout(
        Duration::from_secs(10),
        motion.wait_for(|s| s.seq > 0 && speed(&s.data) < 1e-6),
    )
    .await
    .expect("the robot never stopped after serve was killed")
    .unwrap();
    let took = killed.elapsed();
    eprintln!("at rest {took:?} after SIGKILL from {v:.3} rad/s (bound {bound:?})");
    assert!(
        took < bound,
        "stopped {took:?} after the kill, bound {bound:?}"
    );
    // The emulated servoj settles on the last setpoint by itself within a few cycles; what
    // makes the stop safe is the control program noticing the PC is gone: its watchdog (or
    // its servo-setpoint freshness check, the same timeout, whichever the cycle sees first)
    // kills the motion with stopj. Not before about the watchdog time (the last write may
    // have gone out a few ms before the kill).
    tokio::time::timeout(
        Duration::from_secs(10),
        motion.wait_for(|s| {
            [error_code::WATCHDOG, error_code::SERVO_TIMEOUT].contains(&s.data.script_error)
        }),
    )
    .await
    .expect("the control program never reported the PC gone")
    .unwrap();
    let noticed = killed.elapsed();
    eprintln!("the control program stopped the motion {noticed:?} after SIGKILL");
    assert!(
        noticed >= WATCHDOG / 2 && noticed < bound,
        "noticed {noticed:?} after the kill, watchdog {WATCHDOG:?}, bound {bound:?}"
    );
    // ... and stays at rest: nothing else drives it
    let rest = robot.latest().data;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let later = robot.latest().data;
    assert!(speed(&later) < 1e-6, "{later:?}");
    let moved = rest
        .actual_q
        .iter()
        .zip(later.actual_q)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(moved < 1e-6, "moved {moved} rad while at rest");

    // restart on the same journal
    let (serve2, api) = serve("serve-2", &serve_dir, &cell, &token, &journal);
    let (code, list) = http(api, "GET", "/api/jobs", None, "").await;
    assert_eq!(code, 200, "{list}");
    let listed: Vec<&Value> = list["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["id"] == id.as_str())
        .collect();
    assert_eq!(listed.len(), 1, "{list:#}");
    assert_eq!(listed[0]["state"], "interrupted", "{list:#}");
    let (code, j) = http(api, "GET", &format!("/api/jobs/{id}"), None, "").await;
    assert_eq!(code, 200, "{j}");
    assert_eq!(j["state"], "interrupted", "{j:#}");
    assert!(j["ended"].is_number(), "{j:#}");
    // the journal tells how far it got: planned, validated and timed, the stream not finished
    let stages: Vec<&str> = j["stages"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["stage"].as_str())
        .collect();
    for want in ["validate", "time"] {
        assert!(stages.contains(&want), "{stages:?}");
    }
    assert!(!stages.contains(&"execute"), "{stages:?}");
    // the restart did not move the robot
    let now = robot.latest().data;
    assert!(speed(&now) < 1e-6, "{now:?}");
    let moved = rest
        .actual_q
        .iter()
        .zip(now.actual_q)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(moved < 1e-6, "the restart moved the robot {moved} rad");
    let (code, st) = http(api, "GET", "/api/status", None, "").await;
    assert_eq!((code, st["state"].as_str()), (200, Some("ready")), "{st:#}");

    let (code, err) = serve2.terminate();
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains(&format!(
            "job `{id}` was running when the service last stopped: journaled as interrupted"
        )),
        "{err}"
    );
    assert!(err.contains("SIGTERM: stopped (robot at rest"), "{err}");
    robot.close().await;
    let (code, err) = sim.terminate();
    assert_eq!(code, Some(0), "{err}");
}
