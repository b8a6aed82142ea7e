//! The RTDE connection drops mid-stream (a proxy between the cell and the emulated UR5e cuts
//! it): the control program's watchdog stops the robot, the client reports the broken link
//! and the failed stream, reconnects on its own, and the robot takes commands again.

use cell_e2e::*;
use drivers::ur::control::{ScriptState, ServoParams};
use drivers::ur::rtde::LinkState;
use drivers::ur::stream::{stream_trajectory, JointTrajectory, StreamOptions};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dropped_connection_mid_stream_stops_reports_and_reconnects() {
    let h = start_emulator(EmuOptions::new(61)).await;
    let proxy = CutProxy::start(loopback(61), h.rtde_addr).await;
    let watchdog = Duration::from_millis(250);
    let mut cfg = control_config(&h, watchdog);
    cfg.rtde.addr = proxy.addr.to_string();
    let (ctl, _d) = bring_up(&h, cfg).await;

    // every link state the client publishes
    let links: Arc<Mutex<Vec<LinkState>>> = Arc::default();
    {
        let (links, mut rx) = (links.clone(), ctl.rtde().link());
        tokio::spawn(async move {
            while rx.changed().await.is_ok() {
                let l = rx.borrow_and_update().clone();
                links.lock().unwrap().push(l);
            }
        });
    }

    // joint 0 ramps smoothly to 0.5 rad/s and keeps going for 6 s
    let q0 = ctl.rtde().latest().data.target_q;
    let dt = 0.002;
    let q: Vec<[f64; 6]> = (0..=3000)
        .map(|i| {
            let t = i as f64 * dt;
            let mut q = q0;
            q[0] += if t < 1.0 {
                0.25 * t * t
            } else {
                0.25 + 0.5 * (t - 1.0)
            };
            q
        })
        .collect();
    let traj = JointTrajectory::new(dt, q).unwrap();
    let servo = ctl.servo(ServoParams::default()).await.unwrap();
    let stream = tokio::spawn(stream_trajectory(servo, traj, StreamOptions::default()));
    wait_state(
        &h,
        Duration::from_secs(4),
        "joint 0 moving at 0.5 rad/s",
        |s| s.actual_qd[0] > 0.45,
    )
    .await;

    proxy.cut();
    let cut = Instant::now();
    // the robot stops by itself: watchdog 250 ms + deceleration 0.5/4 s + 300 ms margin
    let took = wait_state(&h, Duration::from_secs(3), "robot at rest", |s| {
        s.actual_qd.iter().all(|v| v.abs() < 1e-9)
    })
    .await;
    assert!(
        took < Duration::from_millis(250 + 125 + 300),
        "stopped {took:?} after the cut"
    );
    assert!(
        took > Duration::from_millis(100),
        "stopped {took:?} after the cut: not the watchdog?"
    );
    // the ground truth shows why: the script stopped the robot itself, by its watchdog (state
    // WATCHDOG_STOPPED, error 2) or by the servo setpoint freshness check (error 3), whichever
    // ran out first (both use the watchdog time)
    wait_state(
        &h,
        Duration::from_millis(500),
        "script watchdog or servo-timeout stop",
        |s| (s.output_int[26] == 4 && s.output_int[29] == 2) || s.output_int[29] == 3,
    )
    .await;

    // the stream reports the failure
    let (servo, res) = tokio::time::timeout(Duration::from_secs(3), stream)
        .await
        .expect("stream ends")
        .unwrap();
    let (err, report) = res.expect_err("a stream over a cut link must fail");
    eprintln!("stream error: {err}; report: {report:?}");
    assert!(report.error.is_some());
    assert!(report.cycles < 3000);
    drop(servo);

    // the client reconnects by itself (backoff) and resumes streaming state
    let t0 = Instant::now();
    loop {
        let l = links.lock().unwrap().clone();
        let rec = l
            .iter()
            .position(|s| matches!(s, LinkState::Reconnecting { .. }));
        if let Some(i) = rec {
            if l[i..]
                .iter()
                .any(|s| matches!(s, LinkState::Connected { .. }))
                && ctl.rtde().is_connected()
            {
                break;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "no reconnect: {l:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(ctl.rtde().stats().reconnects >= 1);
    eprintln!("reconnected {:?} after the cut", cut.elapsed());
    let seq = ctl.rtde().latest().seq;
    let fresh = ctl
        .rtde()
        .wait_newer(seq, Duration::from_secs(1))
        .await
        .unwrap();
    let st = drivers::ur::control::ControlStatus::from_state(&fresh.data);
    assert!(st.program_running, "{st:?}");
    assert!(
        matches!(
            st.script_state,
            ScriptState::WatchdogStopped | ScriptState::Idle
        ) && st.error_code != 0,
        "the stop is reported after the reconnect: {st:?}"
    );

    // a new command clears the latch and moves the robot exactly
    tokio::time::sleep(Duration::from_millis(50)).await;
    let m = ctl.reset().await.expect("reset after reconnect");
    ctl.wait(&m, Duration::from_secs(1)).await.unwrap();
    let goal = [0.3, -1.4, 1.5, -1.6, -1.5, 0.2];
    let m = ctl.move_j(goal, 3.0, 1.5).await.unwrap();
    ctl.wait(&m, Duration::from_secs(10)).await.unwrap();
    assert!(max_abs_diff(&h.state().actual_q, &goal) < 1e-4);
    ctl.close().await;
    h.shutdown();
}
