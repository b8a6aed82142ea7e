//! Jobs through `cell serve` against the simulated cell over its TCP interfaces: a job runs to
//! success while a second is rejected; abort stops the robot; the RTDE connection dropped
//! mid-stream (robot stopped by the control program's watchdog, job failed, reconnect, the
//! next job runs); a protective stop mid-job; a program that collides (never sent); a part the
//! sensor cannot find.
//!
//! The motion jobs run base-frame programs (no capture, so they take seconds, not minutes);
//! the part-not-found job runs the demo's door program on a cell whose door is not there.

use cell::serve::{ServeConfig, Service};
use cell_e2e::*;
use std::path::Path;
use std::time::{Duration, Instant};

const TOKEN: &str = "jobs-token";
const HOME: [f64; 6] = SWING_HOME;
/// The control program's watchdog in these tests.
const WATCHDOG: Duration = Duration::from_millis(100);

/// The upper arm swung down into the table.
fn colliding_program() -> String {
    format!("name = \"into_table\"\nframe = \"base\"\ntool = \"spray_gun\"\n\n[[steps]]\ntype = \"movej\"\njoints = {HOME:?}\nspeed = 1.0\n\n[[steps]]\ntype = \"movej\"\njoints = [0.0, 0.6, 0.0, -1.5708, -1.5708, 0.0]\nspeed = 0.5\n")
}

/// The demo cell plus the test programs, calibrated (ground-truth fixture).
fn cell_with_programs(dir: &Path, edit: impl FnOnce(String) -> String) -> std::path::PathBuf {
    std::fs::write(dir.join("swing.toml"), swing_program("swing", 0.5, 6, 0.4)).unwrap();
    std::fs::write(dir.join("short.toml"), swing_program("short", 0.1, 1, 1.0)).unwrap();
    std::fs::write(dir.join("into_table.toml"), colliding_program()).unwrap();
    let cell = demo_cell_in(dir, |t| {
        let mut t = t;
        for p in ["swing", "short", "into_table"] {
            let f = dir.join(format!("{p}.toml"));
            t += &format!(
                "\n[[programs]]\nname = \"{p}\"\nfile = \"{}\"\ntool = \"spray_gun\"\n",
                f.display()
            );
        }
        edit(t)
    });
    write_truth_calibration(&cell, None, 0.05);
    cell
}

fn config(cell: &Path) -> ServeConfig {
    let mut c = ServeConfig::new(cell.to_path_buf(), TOKEN.into());
    c.api_bind = "127.0.0.1:0".parse().unwrap();
    c.journal = cell.parent().unwrap().join("journal/jobs.jsonl");
    c.watchdog = WATCHDOG;
    c.connect_timeout = Duration::from_secs(10);
    c
}

fn speed(h: &sim::controller::EmulatorHandle) -> f64 {
    h.state().actual_qd.iter().fold(0.0, |m, v| m.max(v.abs()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_succeeds_a_second_at_once_is_rejected_abort_stops_the_robot() {
    let dir = scratch("serve-jobs");
    let cell = cell_with_programs(&dir, |t| t);
    let s = Service::start_sim(config(&cell), None)
        .await
        .expect("serve starts");
    assert!(s.ready_after().is_some(), "{:#}", s.status());
    let emu = s.sim().unwrap().emulator();

    let id = start_job(&s, TOKEN, "short").await;
    // two jobs at once: the second is rejected, naming the first
    let (code, e) = post_job(s.api_addr(), TOKEN, "short").await;
    assert_eq!(code, 409, "{e}");
    assert!(e["error"].as_str().unwrap().contains(&id), "{e}");
    let j = wait_job_end(&s, &id, Duration::from_secs(60), || {}).await;
    assert_eq!(j["state"], "succeeded", "{j:#}");
    let stages: Vec<&str> = j["stages"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["stage"].as_str())
        .collect();
    for want in ["validate", "time", "execute"] {
        assert!(stages.contains(&want), "{stages:?}");
    }
    // the robot really went there and back: it ends at home, at rest
    assert!(
        max_abs_diff(&emu.state().actual_q, &HOME) < 1e-3,
        "{:?}",
        emu.state().actual_q
    );
    assert_eq!(speed(emu), 0.0);

    // abort mid-motion: the robot stops, the job is journaled aborted
    let id = start_job(&s, TOKEN, "swing").await;
    wait_state(emu, Duration::from_secs(30), "the swing moving", |st| {
        st.actual_qd[0].abs() > 0.2
    })
    .await;
    let (code, r) = http(
        s.api_addr(),
        "POST",
        &format!("/api/jobs/{id}/abort"),
        Some(TOKEN),
        "",
    )
    .await;
    assert_eq!(code, 202, "{r}");
    let took = wait_state(emu, Duration::from_secs(5), "robot at rest", |st| {
        st.actual_qd.iter().all(|v| v.abs() < 1e-9)
    })
    .await;
    eprintln!("at rest {took:?} after the abort (loaded machine)");
    let j = wait_job_end(&s, &id, Duration::from_secs(10), || {}).await;
    assert_eq!(j["state"], "aborted", "{j:#}");
    // a new job may start once the robot is back
    let id = start_job(&s, TOKEN, "short").await;
    let j = wait_job_end(&s, &id, Duration::from_secs(60), || {}).await;
    assert_eq!(j["state"], "succeeded", "{j:#}");
    s.shutdown("test").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtde_dropped_mid_stream_stops_the_robot_fails_the_job_and_reconnects() {
    let dir = scratch("serve-jobs-cut");
    let cell = cell_with_programs(&dir, |t| t);
    let (sim, proxy, s) = serve_through_rtde_proxy(&cell, config(&cell), 81).await;
    let emu = sim.emulator();

    let id = start_job(&s, TOKEN, "swing").await;
    wait_state(emu, Duration::from_secs(30), "the swing moving", |st| {
        st.actual_qd[0].abs() > 0.2
    })
    .await;
    let v = speed(emu);
    proxy.cut();
    // watchdog + deceleration from v at the stop deceleration (4 rad/s²) + 300 ms margin
    let bound = WATCHDOG + Duration::from_secs_f64(v / 4.0) + Duration::from_millis(300);
    let took = wait_state(emu, Duration::from_secs(3), "robot at rest", |st| {
        st.actual_qd.iter().all(|x| x.abs() < 1e-9)
    })
    .await;
    eprintln!("at rest {took:?} after the cut (bound {bound:?}, loaded machine)");
    assert!(
        took < bound,
        "stopped {took:?} after the cut, bound {bound:?}"
    );
    let j = wait_job_end(&s, &id, Duration::from_secs(10), || {}).await;
    assert_eq!(j["state"], "failed", "{j:#}");
    // reconnected by itself, ready again, and the next job runs
    let t0 = Instant::now();
    while s.status()["state"] != "ready" {
        assert!(t0.elapsed() < Duration::from_secs(10), "{:#}", s.status());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(s.status()["connections"]["rtde"]["reconnects"].as_u64() >= Some(1));
    let id = start_job(&s, TOKEN, "short").await;
    let j = wait_job_end(&s, &id, Duration::from_secs(60), || {}).await;
    assert_eq!(j["state"], "succeeded", "{j:#}");
    s.shutdown("test").await;
    sim.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn protective_stop_mid_job_fails_it_and_the_cell_refuses_jobs_until_cleared() {
    let dir = scratch("serve-jobs-pstop");
    let cell = cell_with_programs(&dir, |t| t);
    let s = Service::start_sim(config(&cell), None)
        .await
        .expect("serve starts");
    let emu = s.sim().unwrap().emulator();
    let id = start_job(&s, TOKEN, "swing").await;
    wait_state(emu, Duration::from_secs(30), "the swing moving", |st| {
        st.actual_qd[0].abs() > 0.2
    })
    .await;
    // a contact the world does not model (a person pushing the arm): the controller stops it
    emu.with_controller(|c| c.protective_stop(vec![("forearm_link".into(), "operator".into())]));
    let j = wait_job_end(&s, &id, Duration::from_secs(10), || {}).await;
    assert_eq!(j["state"], "failed", "{j:#}");
    assert!(j["outcome"].to_string().contains("protective"), "{j:#}");
    wait_state(emu, Duration::from_secs(2), "robot at rest", |st| {
        st.actual_qd.iter().all(|x| x.abs() < 1e-9)
    })
    .await;
    let t0 = Instant::now();
    while s.status()["state"] != "fault" {
        assert!(t0.elapsed() < Duration::from_secs(5), "{:#}", s.status());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(s.status()["detail"]
        .as_str()
        .unwrap()
        .contains("protective stop"));
    let (code, e) = post_job(s.api_addr(), TOKEN, "short").await;
    assert_eq!(code, 503, "{e}");
    assert!(
        e["error"].as_str().unwrap().contains("protective stop"),
        "{e}"
    );
    s.shutdown("test").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_colliding_program_is_never_sent_and_a_missing_part_fails_the_job() {
    let dir = scratch("serve-jobs-refused");
    // the door is not placed in the simulated cell: the sensor sees an empty cart
    let cell = cell_with_programs(&dir, |t| {
        let start = t.find("  { part = \"door\"").unwrap();
        let end = start + t[start..].find('\n').unwrap() + 1;
        format!("{}{}", &t[..start], &t[end..])
    });
    let s = Service::start_sim(config(&cell), None)
        .await
        .expect("serve starts");
    assert!(s.ready_after().is_some(), "{:#}", s.status());
    let emu = s.sim().unwrap().emulator();
    let q0 = emu.state().actual_q;

    let id = start_job(&s, TOKEN, "into_table").await;
    let j = wait_job_end(&s, &id, Duration::from_secs(60), || {}).await;
    assert_eq!(j["state"], "failed", "{j:#}");
    let outcome = j["outcome"].to_string();
    assert!(
        outcome.contains("nothing was sent to the robot"),
        "{outcome}"
    );
    assert!(outcome.contains("table"), "{outcome}");
    assert!(
        max_abs_diff(&q0, &emu.state().actual_q) < 1e-9,
        "the robot moved"
    );

    let id = start_job(&s, TOKEN, "door_spray").await;
    let j = wait_job_end(&s, &id, Duration::from_secs(240), || {}).await;
    assert_eq!(j["state"], "failed", "{j:#}");
    assert_eq!(j["outcome"]["kind"], "part_not_found", "{j:#}");
    assert!(
        max_abs_diff(&q0, &emu.state().actual_q) < 1e-9,
        "the robot moved"
    );
    s.shutdown("test").await;
}
