//! Safety behaviour of the control interface against the emulated UR5e over loopback TCP:
//! the watchdog stops the robot when the PC stops writing, and a protective stop caused by a
//! contact (the emulator's contact monitor) is detected through the API and recovered.

use cell_e2e::*;
use drivers::ur::control::{error_code, ControlError, ScriptState};
use drivers::ur::enums::SafetyMode;
use sim::controller::{safety_mode, BoxContactMonitor, ContactMonitor};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watchdog_stops_the_robot_when_the_writer_pauses() {
    let h = start_emulator(EmuOptions::new(51)).await;
    let mut cfg = control_config(&h, Duration::from_millis(50));
    cfg.stop_acc_j = 8.0;
    // the default the issue asks for
    assert_eq!(
        drivers::ur::control::ControlConfig::new("x").watchdog_timeout,
        Duration::from_millis(50)
    );
    let (ctl, _d) = bring_up(&h, cfg).await;
    let v = 0.8;
    let m = ctl
        .speed_j([v, 0.0, 0.0, 0.0, 0.0, 0.0], 4.0)
        .await
        .unwrap();
    ctl.wait(&m, Duration::from_secs(1)).await.unwrap();
    wait_state(&h, Duration::from_secs(2), "speed_j at speed", |s| {
        (s.actual_qd[0] - v).abs() < 1e-6
    })
    .await;
    assert_eq!(ctl.status().script_state, ScriptState::Speed);

    ctl.pause_watchdog(true);
    let took = wait_state(&h, Duration::from_secs(2), "robot at rest", |s| {
        s.actual_qd.iter().all(|x| x.abs() < 1e-9)
    })
    .await;
    // watchdog 50 ms + one writer period (8 ms) + deceleration v/a = 100 ms; margin 100 ms
    let bound = Duration::from_millis(50 + 8 + 100 + 100);
    assert!(
        took <= bound,
        "robot stopped {took:?} after the pause (bound {bound:?})"
    );
    // it decelerated (v/a = 100 ms), it did not stop dead
    assert!(
        took >= Duration::from_millis(90),
        "stopped too early: {took:?}"
    );
    // the script reports the stop once its `stopj` has returned
    let mut rx = ctl.subscribe();
    tokio::time::timeout(
        Duration::from_millis(500),
        rx.wait_for(|s| s.data.script_state == 4),
    )
    .await
    .expect("script state WATCHDOG_STOPPED on RTDE")
    .unwrap();
    let st = ctl.status();
    assert_eq!(st.script_state, ScriptState::WatchdogStopped);
    assert_eq!(st.error_code, error_code::WATCHDOG);
    assert!(
        st.program_running,
        "the program keeps running, only motion stops"
    );
    // no command is taken while the watchdog is stale
    let q_rest = h.state().actual_q;
    let mut stale_target = q_rest;
    stale_target[0] -= 0.3;
    match ctl.move_j(stale_target, 1.0, 0.5).await {
        Err(ControlError::NotAcknowledged { .. }) | Err(ControlError::WatchdogStopped(_)) => {}
        other => panic!("command taken with a stale watchdog: {other:?}"),
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(max_abs_diff(&h.state().actual_q, &q_rest) < 1e-12);

    // writes resume: the refused command is never executed later
    ctl.pause_watchdog(false);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        max_abs_diff(&h.state().actual_q, &q_rest) < 1e-12,
        "a refused command ran after the watchdog resumed: {:?}",
        h.state().actual_q
    );
    // reset clears the latch and the robot moves again
    let m = ctl.reset().await.expect("reset after the watchdog stop");
    ctl.wait(&m, Duration::from_secs(1)).await.unwrap();
    assert_eq!(ctl.status().script_state, ScriptState::Idle);
    assert_eq!(ctl.status().error_code, error_code::NONE);
    let goal = [0.2, -1.4, 1.5, -1.6, -1.5, 0.1];
    let m = ctl.move_j(goal, 3.0, 1.5).await.unwrap();
    ctl.wait(&m, Duration::from_secs(10)).await.unwrap();
    assert!(max_abs_diff(&h.state().actual_q, &goal) < 1e-4);
    ctl.close().await;
    h.shutdown();
}

/// A box obstacle at the wrist position the arm passes through when joint 0 turns by 0.6 rad
/// from the start configuration (link poses in the URDF root frame `base_link`).
fn obstacle_monitor(q_start: &[f64; 6]) -> BoxContactMonitor {
    let robot = ur5e_robot();
    let mut q_mid = *q_start;
    q_mid[0] += 0.6;
    let poses = robot.link_poses(&q_mid).unwrap();
    let wrist = robot
        .links
        .iter()
        .position(|l| l.name == "wrist_2_link")
        .expect("wrist_2_link");
    let c = poses[wrist].translation.vector;
    BoxContactMonitor::new(robot, 0.05).with_box("pillar", [c.x, c.y, c.z], [0.1, 0.1, 0.1])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn protective_stop_on_contact_is_reported_and_recovered() {
    let q_start = [0.0, -1.2, 1.4, -1.6, -1.57, 0.0];
    let monitor = obstacle_monitor(&q_start);
    assert!(monitor.contacts(&q_start).is_empty(), "free at the start");
    let mut q_goal = q_start;
    q_goal[0] += 1.2;
    assert!(monitor.contacts(&q_goal).is_empty(), "free at the goal");
    let mut opts = EmuOptions::new(52);
    opts.initial_q = Some(q_start);
    opts.unlock_delay_s = 1.0;
    opts.monitor = Some(Box::new(monitor));
    let h = start_emulator(opts).await;
    let (ctl, mut d) = bring_up(&h, control_config(&h, Duration::from_millis(250))).await;

    let m = ctl.move_j(q_goal, 2.0, 0.5).await.unwrap();
    match ctl.wait(&m, Duration::from_secs(10)).await {
        Err(ControlError::ProtectiveStop(SafetyMode::ProtectiveStop)) => {}
        other => panic!("expected a protective stop, got {other:?}"),
    }
    let st = ctl.status();
    assert!(st.protective_stop, "{st:?}");
    assert_eq!(h.state().safety_mode, safety_mode::PROTECTIVE_STOP);
    assert_eq!(d.safety_mode().await.unwrap(), SafetyMode::ProtectiveStop);
    // the contact is logged with the pair
    let log = h.contact_log();
    assert_eq!(log.len(), 1, "{log:?}");
    assert!(
        log[0].pairs.iter().any(|(_, o)| o == "pillar"),
        "{:?}",
        log[0].pairs
    );
    // motion halted before the goal, past the start
    wait_state(&h, Duration::from_secs(1), "robot at rest", |s| {
        s.actual_qd.iter().all(|x| x.abs() < 1e-9)
    })
    .await;
    let q_hit = h.state().actual_q;
    assert!(
        q_hit[0] > q_start[0] + 0.2 && q_hit[0] < q_goal[0] - 0.2,
        "{q_hit:?}"
    );
    // commands fail fast while stopped
    assert!(matches!(
        ctl.move_j(q_start, 1.0, 0.5).await,
        Err(ControlError::ProtectiveStop(_))
    ));

    // recovery through the API: the unlock is refused until 1 s after the stop, retried
    ctl.recover_protective_stop(&mut d, Duration::from_secs(10))
        .await
        .expect("recovered");
    let st = ctl.status();
    assert!(!st.protective_stop && st.program_running, "{st:?}");
    assert_eq!(h.state().safety_mode, safety_mode::NORMAL);
    // back away from the obstacle: allowed, and exact
    let m = ctl.move_j(q_start, 2.0, 0.5).await.unwrap();
    ctl.wait(&m, Duration::from_secs(10))
        .await
        .expect("moves again after recovery");
    assert!(max_abs_diff(&h.state().actual_q, &q_start) < 1e-4);
    assert_eq!(h.contact_log().len(), 1, "no new contact backing off");
    ctl.close().await;
    h.shutdown();
}
