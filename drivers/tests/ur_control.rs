//! Control interface against a fake cell (fake RTDE server + a Rust model of the control
//! program's register protocol + fake script port and dashboard).

mod ur_support;

use drivers::ur::control::{
    ControlConfig, ControlError, ScriptState, ServoParams, UrControl, Waypoint,
};
use drivers::ur::dashboard::DashboardClient;
use drivers::ur::rtde::{Backoff, LinkState};
use drivers::ur::stream::{stream_trajectory, JointTrajectory, StreamOptions};
use drivers::ur::{RobotMode, RuntimeState, SafetyMode};
use std::time::Duration;
use ur_support::{fake_cell, FakeCell, FakeConfig};

fn config(cell: &FakeCell) -> ControlConfig {
    let mut c = ControlConfig::new("unused");
    c.rtde.addr = cell.rtde.addr.clone();
    c.rtde.frequency = 500.0;
    c.rtde.stall_timeout = Duration::from_millis(500);
    c.rtde.reconnect = Backoff {
        initial: Duration::from_millis(20),
        max: Duration::from_millis(100),
        max_attempts: Some(50),
    };
    c.script_addr = cell.script_addr.clone();
    c.start_timeout = Duration::from_secs(3);
    // the default is 50 ms; the tests run on a loaded 2-core machine where a test thread can
    // be descheduled for tens of ms, so they use 250 ms to stay deterministic
    assert_eq!(c.watchdog_timeout, Duration::from_millis(50));
    c.watchdog_timeout = Duration::from_millis(250);
    c
}

async fn started(host: &str, fc: FakeConfig) -> (FakeCell, UrControl) {
    let cell = fake_cell(host, fc).await;
    let ctl = UrControl::connect(config(&cell)).await.unwrap();
    assert!(!ctl.status().program_running);
    ctl.start_program().await.unwrap();
    (cell, ctl)
}

const T: Duration = Duration::from_secs(5);

#[tokio::test]
async fn script_is_rendered_and_complete() {
    let mut c = ControlConfig::new("127.0.0.1");
    c.watchdog_timeout = Duration::from_millis(80);
    let s = c.script().unwrap();
    assert!(s.contains("global WATCHDOG_TIMEOUT = 0.0800"));
    assert!(!s.contains("{{"));
    assert!(s.starts_with('#') && s.trim_end().ends_with("end"));
    // only registers 24..47 are used
    for l in s.lines().filter(|l| !l.trim_start().starts_with('#')) {
        for pat in ["_register(", "_register_"] {
            let mut rest = l;
            while let Some(i) = rest.find(pat) {
                rest = &rest[i + pat.len()..];
                let n: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
                if !n.is_empty() {
                    let n: u32 = n.parse().unwrap();
                    assert!((24..=47).contains(&n), "register {n} in: {l}");
                }
            }
        }
    }
}

#[tokio::test]
async fn each_command_and_status() {
    let (cell, ctl) = started("127.0.0.51", FakeConfig::default()).await;
    let st = ctl.status();
    assert_eq!(st.robot_mode, RobotMode::Running);
    assert_eq!(st.safety_mode, SafetyMode::Normal);
    assert_eq!(st.runtime_state, RuntimeState::Playing);
    assert!(st.program_running);
    assert_eq!(st.script_state, ScriptState::Idle);
    assert_eq!(cell.prog.lock().unwrap().watchdog_timeout, 0.25);

    let q = [0.1, -1.4, 1.5, -1.6, -1.5, 0.2];
    let m = ctl.move_j(q, 1.4, 1.0).await.unwrap();
    assert!(m.ack_latency < Duration::from_millis(100));
    ctl.wait(&m, T).await.unwrap();
    let aq = ctl.status().actual_q;
    for i in 0..6 {
        assert!((aq[i] - q[i]).abs() < 1e-9, "{aq:?}");
    }

    let pose = [0.45, 0.1, 0.35, 0.0, 3.1, 0.0];
    let m = ctl.move_l(pose, 1.0, 0.5).await.unwrap();
    ctl.wait(&m, T).await.unwrap();
    let p = ctl.rtde().latest().data.actual_tcp_pose;
    assert!((p[0] - 0.45).abs() < 1e-9 && (p[2] - 0.35).abs() < 1e-9);

    let m = ctl.set_digital_out(3, true).await.unwrap();
    ctl.wait(&m, T).await.unwrap();
    let s = ctl
        .rtde()
        .wait_newer(ctl.rtde().latest().seq, T)
        .await
        .unwrap();
    assert_eq!(s.data.digital_outputs & (1 << 3), 1 << 3);
    assert!(matches!(
        ctl.set_digital_out(8, true).await,
        Err(ControlError::InvalidArgument(_))
    ));
    assert!(matches!(
        ctl.move_j([f64::NAN; 6], 1.0, 1.0).await,
        Err(ControlError::InvalidArgument(_))
    ));

    // speed_j moves, stop_j stops
    let q0 = ctl.status().actual_q;
    ctl.speed_j([0.2, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(ctl.status().script_state, ScriptState::Speed);
    assert!(ctl.status().actual_q[0] > q0[0] + 0.005);
    let m = ctl.stop_j(2.0).await.unwrap();
    ctl.wait(&m, T).await.unwrap();
    let q1 = ctl
        .rtde()
        .wait_newer(ctl.rtde().latest().seq, T)
        .await
        .unwrap()
        .data
        .actual_q;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(ctl.status().actual_q, q1);
    assert_eq!(ctl.status().script_state, ScriptState::Idle);
    ctl.stop_l(1.0).await.unwrap();
    ctl.reset().await.unwrap();

    // blended path: every point is taken in order and the last is reached exactly
    let pts = [
        [0.3, -1.4, 1.5, -1.6, -1.5, 0.2],
        [0.5, -1.3, 1.4, -1.6, -1.5, 0.2],
        [0.6, -1.2, 1.3, -1.5, -1.4, 0.1],
    ];
    let path: Vec<_> = pts
        .iter()
        .map(|q| Waypoint::Joint {
            q: *q,
            a: 1.0,
            v: 1.5,
            r: 0.02,
        })
        .collect();
    let m = ctl.move_path(&path, T).await.unwrap();
    ctl.wait(&m, T).await.unwrap();
    let aq = ctl.status().actual_q;
    for i in 0..6 {
        assert!((aq[i] - pts[2][i]).abs() < 1e-9);
    }
    assert!(ctl.move_path(&[], T).await.is_err());
}

#[tokio::test]
async fn watchdog_stops_the_robot_when_the_pc_stops_writing() {
    let (cell, ctl) = started("127.0.0.52", FakeConfig::default()).await;
    // a long, slow move
    let m = ctl
        .move_j([1.5, -1.57, 1.57, -1.57, -1.57, 0.0], 1.0, 0.2)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    ctl.pause_watchdog(true);
    let paused = std::time::Instant::now();
    let e = ctl.wait(&m, T).await.unwrap_err();
    // stopped after the watchdog time, not before
    assert!(
        paused.elapsed() >= Duration::from_millis(240),
        "{:?}",
        paused.elapsed()
    );
    assert!(matches!(e, ControlError::WatchdogStopped(_)), "{e}");
    assert_eq!(ctl.status().script_state, ScriptState::WatchdogStopped);
    let q = ctl.status().actual_q;
    tokio::time::sleep(Duration::from_millis(60)).await;
    assert_eq!(
        ctl.status().actual_q,
        q,
        "robot still moving after watchdog stop"
    );
    assert!(cell.prog.lock().unwrap().q[0] < 1.0);
    // while the watchdog is stale, commands are not taken
    assert!(matches!(
        ctl.move_j([0.0; 6], 1.0, 1.0).await,
        Err(ControlError::NotAcknowledged { .. })
    ));
    // writing again + a new command recovers
    ctl.pause_watchdog(false);
    tokio::time::sleep(Duration::from_millis(50)).await;
    let m = ctl.reset().await.unwrap();
    ctl.wait(&m, T).await.unwrap();
    let m = ctl
        .move_j([0.2, -1.57, 1.57, -1.57, -1.57, 0.0], 1.0, 2.0)
        .await
        .unwrap();
    ctl.wait(&m, T).await.unwrap();
}

#[tokio::test]
async fn protective_stop_is_reported_and_recovered() {
    let (cell, ctl) = started("127.0.0.53", FakeConfig::default()).await;
    let m = ctl
        .move_j([1.5, -1.57, 1.57, -1.57, -1.57, 0.0], 1.0, 0.2)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    cell.prog.lock().unwrap().protective_stop = true;
    let e = ctl.wait(&m, T).await.unwrap_err();
    assert!(
        matches!(e, ControlError::ProtectiveStop(SafetyMode::ProtectiveStop)),
        "{e}"
    );
    let st = ctl.status();
    assert!(st.protective_stop);
    assert_eq!(st.runtime_state, RuntimeState::Paused);
    assert!(matches!(
        ctl.move_j([0.0; 6], 1.0, 1.0).await,
        Err(ControlError::ProtectiveStop(_))
    ));
    let mut dash = DashboardClient::connect(&cell.dashboard_addr, Duration::from_secs(1))
        .await
        .unwrap();
    ctl.recover_protective_stop(&mut dash, T).await.unwrap();
    assert!(!ctl.status().protective_stop);
    assert!(ctl.status().program_running);
    assert_eq!(cell.prog.lock().unwrap().uploads, 2);
    let m = ctl
        .move_j([0.2, -1.57, 1.57, -1.57, -1.57, 0.0], 1.0, 2.0)
        .await
        .unwrap();
    ctl.wait(&m, T).await.unwrap();
}

fn sine(seconds: f64, dt: f64, q0: [f64; 6]) -> JointTrajectory {
    let n = (seconds / dt).round() as usize + 1;
    let q = (0..n)
        .map(|i| {
            let t = i as f64 * dt;
            let s = 0.2 * (1.0 - (std::f64::consts::PI * t / seconds * 2.0).cos()) / 2.0;
            std::array::from_fn(|k| q0[k] + if k < 3 { s } else { 0.0 })
        })
        .collect();
    JointTrajectory::new(dt, q).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn servo_stream_follows_the_commanded_path() {
    let (cell, ctl) = started("127.0.0.54", FakeConfig::default()).await;
    let q0 = ctl.status().actual_q;
    let traj = sine(2.0, 0.01, q0);
    let servo = ctl.servo(ServoParams::default()).await.unwrap();
    assert_eq!(ctl.status().script_state, ScriptState::Servo);
    let (servo, rep) = stream_trajectory(servo, traj.clone(), StreamOptions::default()).await;
    let rep = rep.unwrap();
    servo.stop(2.0).await.unwrap();
    eprintln!("{rep:#?}");
    // every sample is written, late ones included (LatePolicy::Delay)
    assert_eq!(rep.cycles, 1000 + 10 + 1);
    assert!(rep.ack_latency_us.count > 100);
    assert!(rep.period_error_us.count as u64 >= rep.cycles - 1);
    // every applied setpoint lies on the commanded path, in time order, and the end is reached
    let log = cell.prog.lock().unwrap().servo_log.clone();
    assert!(log.len() > 500, "{}", log.len());
    let mut last_t = -1.0;
    for (_, q) in &log {
        // find the trajectory time of this setpoint on the rising/falling sine of joint 0
        let best = (0..=2000)
            .map(|i| i as f64 * 0.001)
            .filter(|t| *t >= last_t - 1e-9)
            .map(|t| {
                let s = traj.sample(t);
                let d = (0..6).map(|k| (s[k] - q[k]).abs()).fold(0.0, f64::max);
                (d, t)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        assert!(best.0 < 2e-4, "setpoint {q:?} off the path by {}", best.0);
        last_t = best.1;
    }
    let end = log.last().unwrap().1;
    let want = traj.sample(traj.duration());
    for k in 0..6 {
        assert!((end[k] - want[k]).abs() < 1e-12);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connection_drop_mid_stream_stops_reports_and_reconnects() {
    let (cell, ctl) = started(
        "127.0.0.55",
        FakeConfig {
            drop_after: Some(600),
            drops: 1,
            ..Default::default()
        },
    )
    .await;
    let q0 = ctl.status().actual_q;
    let traj = sine(4.0, 0.01, q0);
    let servo = ctl.servo(ServoParams::default()).await.unwrap();
    let (servo, rep) = stream_trajectory(servo, traj, StreamOptions::default()).await;
    let (err, rep) = rep.unwrap_err();
    // while the stream owns the command channel, other commands fail fast
    assert!(matches!(ctl.reset().await, Err(ControlError::Busy(_))));
    drop(servo);
    eprintln!("{err}: {rep:?}");
    assert!(rep.error.is_some());
    assert!(rep.cycles < 2000);
    // the robot stopped: the watchdog saw no writes while the link was down
    let mut link = ctl.rtde().link();
    tokio::time::timeout(
        T,
        link.wait_for(|l| matches!(l, LinkState::Connected { .. })),
    )
    .await
    .unwrap()
    .unwrap();
    assert!(ctl.rtde().stats().reconnects >= 1);
    // the stream's setpoints stopped: within the watchdog time the script stops servoing
    let mut rx = ctl.subscribe();
    tokio::time::timeout(
        Duration::from_millis(1500),
        rx.wait_for(|s| {
            matches!(
                ScriptState::from_raw(s.data.script_state),
                ScriptState::WatchdogStopped | ScriptState::Idle
            )
        }),
    )
    .await
    .expect("robot stopped within 1.5 s")
    .unwrap();
    let q = cell.prog.lock().unwrap().q;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(cell.prog.lock().unwrap().q, q);
    // and the control interface works again
    let m = ctl.reset().await.unwrap();
    ctl.wait(&m, T).await.unwrap();
    let m = ctl.move_j(q0, 1.0, 2.0).await.unwrap();
    ctl.wait(&m, T).await.unwrap();
}
