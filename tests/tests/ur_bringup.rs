//! Full startup and every control command of `drivers::ur::control` against the emulated UR5e
//! (`sim::controller`) over real TCP on loopback: dashboard `startup()`, the project's control
//! script sent to the script port, RTDE, then move_j / move_l / set_digital_out / stop_j, each
//! checked against the emulator's ground truth.

use cell_e2e::*;
use drivers::ur::control::ScriptState;
use drivers::ur::dashboard::StartupOptions;
use drivers::ur::enums::{RobotMode, RuntimeState, SafetyMode};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use sim::controller::{robot_mode, runtime_state, safety_mode};
use std::time::Duration;

const WATCHDOG: Duration = Duration::from_millis(250);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_startup_from_power_off() {
    let h = start_emulator(EmuOptions::new(41)).await;
    assert_eq!(h.state().robot_mode, robot_mode::POWER_OFF);
    let mut d = dashboard(&h).await;
    assert_eq!(d.robot_mode().await.unwrap(), RobotMode::PowerOff);
    d.startup(&StartupOptions {
        poll_interval: Duration::from_millis(20),
        ..Default::default()
    })
    .await
    .expect("startup");
    // ground truth and the dashboard agree: powered, brakes released, safety normal
    let s = h.state();
    assert_eq!(s.robot_mode, robot_mode::RUNNING);
    assert_eq!(s.safety_mode, safety_mode::NORMAL);
    assert_eq!(d.robot_mode().await.unwrap(), RobotMode::Running);
    assert_eq!(d.safety_mode().await.unwrap(), SafetyMode::Normal);
    assert!(d.is_in_remote_control().await.unwrap());
    // startup on a running robot only checks
    d.startup(&StartupOptions::default()).await.unwrap();

    // the control program: sent to the script port, running, heartbeat advancing
    let ctl = drivers::ur::control::UrControl::connect(control_config(&h, WATCHDOG))
        .await
        .expect("RTDE control connection");
    assert!(!ctl.status().program_running);
    ctl.start_program().await.expect("control program starts");
    let st = ctl.status();
    assert!(st.program_running, "{st:?}");
    assert_eq!(st.robot_mode, RobotMode::Running);
    assert_eq!(st.safety_mode, SafetyMode::Normal);
    assert_eq!(st.runtime_state, RuntimeState::Playing);
    assert_eq!(st.script_state, ScriptState::Idle);
    assert_eq!(h.state().runtime_state, runtime_state::PLAYING);
    let hb = st.heartbeat;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(ctl.status().heartbeat > hb, "heartbeat advances");
    assert!(
        d.running().await.unwrap(),
        "dashboard sees the program running"
    );
    // no script errors were reported by the interpreter
    let errors: Vec<_> = h.messages().into_iter().filter(|m| m.level <= 1).collect();
    assert!(errors.is_empty(), "script errors: {errors:?}");
    ctl.close().await;
    h.shutdown();
}

/// Rotation vector → unit quaternion.
fn rot(r: &[f64]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2]))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_control_command_against_the_emulator() {
    let h = start_emulator(EmuOptions::new(42)).await;
    let (ctl, _d) = bring_up(&h, control_config(&h, WATCHDOG)).await;

    // ---- move_j: ground truth joints within 1e-4 rad
    let goal = [0.4, -1.3, 1.4, -1.6, -1.4, 0.3];
    let m = ctl
        .move_j(goal, 3.0, 1.5)
        .await
        .expect("move_j acknowledged");
    assert!(matches!(
        ctl.status().script_state,
        ScriptState::Moving | ScriptState::Idle
    ));
    ctl.wait(&m, Duration::from_secs(10))
        .await
        .expect("move_j completes");
    let truth = h.state();
    let err = max_abs_diff(&truth.actual_q, &goal);
    assert!(err < 1e-4, "move_j: |q - goal| = {err:e} rad");
    assert!(truth.actual_qd.iter().all(|v| v.abs() < 1e-9));
    // the RTDE view agrees with the ground truth
    let snap = ctl
        .rtde()
        .wait_newer(ctl.rtde().latest().seq, Duration::from_secs(1))
        .await
        .unwrap();
    assert!(max_abs_diff(&snap.data.actual_q, &goal) < 1e-4);

    // ---- move_l: the TCP moves on a straight line in `base`, orientation constant
    let p0 = ctl.rtde().latest().data.actual_tcp_pose;
    let t_base_tcp0 = h.state().actual_tcp_pose;
    assert!(max_abs_diff(&p0, &t_base_tcp0) < 1e-6);
    let start = Vector3::new(p0[0], p0[1], p0[2]);
    let delta = Vector3::new(0.10, 0.05, -0.08);
    let end = start + delta;
    let target = [end.x, end.y, end.z, p0[3], p0[4], p0[5]];
    let r0 = rot(&p0[3..]);
    // record the ground-truth TCP during the move
    let mut rx = ctl.subscribe();
    let m = ctl
        .move_l(target, 1.0, 0.1)
        .await
        .expect("move_l acknowledged");
    let rec = async {
        let mut samples = Vec::new();
        loop {
            if rx.changed().await.is_err() {
                break;
            }
            let s = rx.borrow_and_update().data;
            samples.push(s.actual_tcp_pose);
            if drivers::ur::control::seq_reached(s.done_seq, m.seq) {
                break;
            }
        }
        samples
    };
    let samples = tokio::time::timeout(Duration::from_secs(10), rec)
        .await
        .expect("move_l completes");
    ctl.wait(&m, Duration::from_secs(1)).await.unwrap();
    assert!(samples.len() > 100, "{} samples", samples.len());
    let dir = delta.normalize();
    let (mut max_off, mut max_rot, mut last_s) = (0.0f64, 0.0f64, -1.0f64);
    for p in &samples {
        let x = Vector3::new(p[0], p[1], p[2]) - start;
        let s = x.dot(&dir);
        let off = (x - dir * s).norm();
        max_off = max_off.max(off);
        max_rot = max_rot.max(rot(&p[3..]).angle_to(&r0));
        // monotonic progress along the line (no overshoot back and forth)
        assert!(s >= last_s - 1e-6, "TCP went backwards along the line");
        last_s = s;
    }
    // a straight line: at most 0.1 mm off the segment, orientation held to 1e-4 rad
    assert!(max_off < 1e-4, "move_l: {max_off:e} m off the line");
    assert!(
        max_rot < 1e-4,
        "move_l: orientation changed by {max_rot:e} rad"
    );
    let fin = h.state().actual_tcp_pose;
    let pos_err = (Vector3::new(fin[0], fin[1], fin[2]) - end).norm();
    assert!(pos_err < 1e-5, "move_l end: {pos_err:e} m from the target");
    assert!(rot(&fin[3..]).angle_to(&r0) < 1e-5);
    // cross-check the pose with the robot model: T_base_tool0 = FK(q) of the chain base→tool0
    let kin = ur5e_kinematics();
    let t_base_tool0 = sim::controller::ArmKinematics::fk(&kin, &h.state().actual_q);
    let want = Translation3::new(end.x, end.y, end.z);
    assert!((t_base_tool0.translation.vector - want.vector).norm() < 1e-5);

    // ---- set_digital_out: read back through RTDE (actual_digital_output_bits)
    for (pin, value) in [(3u8, true), (0, true), (3, false)] {
        let m = ctl.set_digital_out(pin, value).await.unwrap();
        ctl.wait(&m, Duration::from_secs(1)).await.unwrap();
        let s = ctl
            .rtde()
            .wait_newer(ctl.rtde().latest().seq, Duration::from_secs(1))
            .await
            .unwrap();
        assert_eq!(
            s.data.digital_outputs >> pin & 1 == 1,
            value,
            "DO{pin} via RTDE: bits {:#b}",
            s.data.digital_outputs
        );
        assert_eq!(h.state().digital_outputs >> pin & 1 == 1, value);
    }
    assert_eq!(h.state().digital_outputs & 0xff, 0b1);
    assert!(ctl.set_digital_out(8, true).await.is_err(), "pin 8 refused");

    // ---- stop_j: stop a long move half-way; the robot decelerates at the given rate
    let q_now = h.state().actual_q;
    let mut far = q_now;
    far[0] += 2.0;
    let m = ctl.move_j(far, 2.0, 1.0).await.unwrap();
    wait_state(&h, Duration::from_secs(3), "joint 0 at 1 rad/s", |s| {
        s.actual_qd[0] > 0.999
    })
    .await;
    assert!(
        !drivers::ur::control::seq_reached(ctl.rtde().latest().data.done_seq, m.seq),
        "the long move is still running when the stop is sent"
    );
    let stop_acc = 5.0;
    let stop = ctl.stop_j(stop_acc).await.expect("stop_j acknowledged");
    let took = wait_state(&h, Duration::from_secs(2), "robot at rest", |s| {
        s.actual_qd.iter().all(|v| v.abs() < 1e-9)
    })
    .await;
    ctl.wait(&stop, Duration::from_secs(1)).await.unwrap();
    // v/a = 0.2 s of deceleration; 150 ms allowed for acknowledgement and scheduling
    assert!(took < Duration::from_millis(350), "stop_j took {took:?}");
    let q_stop = h.state().actual_q;
    // braking distance v²/2a = 0.1 rad; it stopped well short of the target
    assert!(far[0] - q_stop[0] > 0.5, "stopped at {:?}", q_stop);
    // the interrupted move never completes
    assert_eq!(ctl.status().script_state, ScriptState::Idle);
    // and the robot takes new commands afterwards
    let m = ctl.move_j(goal, 3.0, 1.5).await.unwrap();
    ctl.wait(&m, Duration::from_secs(10)).await.unwrap();
    assert!(max_abs_diff(&h.state().actual_q, &goal) < 1e-4);
    ctl.close().await;
    h.shutdown();
}
