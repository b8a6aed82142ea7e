//! The controller cycle without sockets: movej accuracy and limits, movel straightness,
//! servoj tracking, speed slider, protective stop on contact, joint-limit fault.

// Joint loops index several arrays in step; an index reads clearer than zips here.
#![allow(clippy::needless_range_loop)]

use sim::controller::script::builtins::pose_to_iso;
use sim::controller::{
    robot_mode, runtime_state, safety_mode, ArmKinematics, BoxContactMonitor, ChainKinematics,
    ContactMonitor, Controller, ControllerConfig,
};
use std::f64::consts::PI;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

fn kin() -> Box<dyn ArmKinematics> {
    Box::new(ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).expect("UR5e URDF"))
}

fn controller(monitor: Option<Box<dyn ContactMonitor>>) -> Controller {
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        unlock_delay_s: 0.0,
        ..Default::default()
    };
    Controller::new(cfg, kin(), monitor)
}

fn run_until_stopped(c: &mut Controller, max_cycles: usize) -> usize {
    for i in 0..max_cycles {
        c.step();
        if c.st.runtime_state != runtime_state::PLAYING && c.st.robot_mode == robot_mode::RUNNING {
            return i + 1;
        }
    }
    max_cycles
}

#[test]
fn movej_reaches_target_within_limits() {
    let mut c = controller(None);
    let goal = [0.5, -1.2, 1.0, -1.9, -1.3, 0.4];
    c.submit_script(&format!(
        "def p():\n  movej({:?}, a=3.0, v=2.0)\nend\n",
        goal
    ))
    .unwrap();
    let mut max_qd: f64 = 0.0;
    let mut max_qdd: f64 = 0.0;
    let mut prev = c.st.actual_qd;
    let mut cycles = 0;
    for _ in 0..5000 {
        c.step();
        cycles += 1;
        for k in 0..6 {
            max_qd = max_qd.max(c.st.actual_qd[k].abs());
            max_qdd = max_qdd.max((c.st.actual_qd[k] - prev[k]).abs() / 0.002);
        }
        prev = c.st.actual_qd;
        if c.st.runtime_state == runtime_state::STOPPED {
            break;
        }
    }
    assert_eq!(
        c.st.runtime_state,
        runtime_state::STOPPED,
        "{:?}",
        c.messages
    );
    for k in 0..6 {
        assert!(
            (c.st.actual_q[k] - goal[k]).abs() < 1e-4,
            "joint {k}: {} vs {}",
            c.st.actual_q[k],
            goal[k]
        );
    }
    assert!(max_qd <= 2.0 + 1e-9, "leading joint speed {max_qd} > v");
    assert!(max_qdd <= 3.0 + 1e-6, "acceleration {max_qdd} > a");
    // leading joint (elbow) moves 0.5708 rad < v²/a: triangular profile, T = 2·sqrt(d/a)
    let d = (1.0f64 - PI / 2.0).abs();
    let expected = 2.0 * (d / 3.0).sqrt() / 0.002;
    assert!(
        (cycles as f64 - expected).abs() <= 2.0,
        "{cycles} cycles, expected {expected}"
    );
}

#[test]
fn movej_speed_is_capped_at_ur5e_joint_limit() {
    let mut c = controller(None);
    c.submit_script("movej([3.0, -1.5708, 1.5708, -1.5708, -1.5708, 0], a=100, v=10)\n")
        .unwrap();
    let mut max_qd: f64 = 0.0;
    for _ in 0..3000 {
        c.step();
        max_qd = max_qd.max(c.st.actual_qd.iter().fold(0.0f64, |m, v| m.max(v.abs())));
    }
    assert!((c.st.actual_q[0] - 3.0).abs() < 1e-9);
    assert!(max_qd <= PI + 1e-9 && max_qd > PI - 1e-3, "{max_qd}");
}

#[test]
fn speed_slider_scales_time() {
    let mut c = controller(None);
    c.st.speed_slider = 0.5;
    c.submit_script("movej([1.0, -1.5708, 1.5708, -1.5708, -1.5708, 0], a=1.0, v=1.0)\n")
        .unwrap();
    let n = run_until_stopped(&mut c, 10000);
    // T = 1/1 + 1/1 = 2 s at full speed → 4 s at half speed
    assert!((n as i64 - 2001).abs() <= 3, "{n}");
}

#[test]
fn movel_is_straight_in_cartesian_space() {
    let mut c = controller(None);
    let start = c.st.actual_tcp_pose;
    let goal = [
        start[0] + 0.15,
        start[1] - 0.1,
        start[2] + 0.05,
        start[3],
        start[4],
        start[5],
    ];
    c.submit_script(&format!("movel(p{:?}, a=0.5, v=0.2)\n", goal))
        .unwrap();
    let (p0, p1) = (
        nalgebra::Vector3::new(start[0], start[1], start[2]),
        nalgebra::Vector3::new(goal[0], goal[1], goal[2]),
    );
    let dir = (p1 - p0).normalize();
    let mut max_dev: f64 = 0.0;
    let mut max_v: f64 = 0.0;
    let mut last = p0;
    for _ in 0..5000 {
        c.step();
        let p = nalgebra::Vector3::new(
            c.st.actual_tcp_pose[0],
            c.st.actual_tcp_pose[1],
            c.st.actual_tcp_pose[2],
        );
        let d = p - p0;
        max_dev = max_dev.max((d - dir * d.dot(&dir)).norm());
        max_v = max_v.max((p - last).norm() / 0.002);
        let sp = c.st.actual_tcp_speed;
        assert!((nalgebra::Vector3::new(sp[0], sp[1], sp[2]) - (p - last) / 0.002).norm() < 1e-9);
        last = p;
        if c.st.runtime_state == runtime_state::STOPPED {
            break;
        }
    }
    assert_eq!(
        c.st.runtime_state,
        runtime_state::STOPPED,
        "{:?}",
        c.messages
    );
    assert!(
        (last - p1).norm() < 1e-6,
        "end error {}",
        (last - p1).norm()
    );
    assert!(max_dev < 1e-6, "deviation from the line {max_dev} m");
    assert!(max_v <= 0.2 + 1e-4, "tcp speed {max_v}");
    // orientation held
    let r0 = pose_to_iso(&start).rotation;
    let r = pose_to_iso(&c.st.actual_tcp_pose).rotation;
    assert!(r0.angle_to(&r) < 1e-6);
}

#[test]
fn servoj_tracks_with_lag_set_by_gain_and_lookahead() {
    // a ramp target at 0.5 rad/s on joint 0: steady-state lag ≈ v · lookahead · 300/gain
    for (look, gain) in [(0.1, 300.0), (0.03, 1000.0)] {
        let mut c = controller(None);
        let q0 = c.st.actual_q;
        let src = format!(
            "def p():\n  q = get_actual_joint_positions()\n  i = 0\n  while i < 1000:\n    i = i + 1\n    q[0] = {} + 0.5 * i * 0.002\n    servoj(q, t=0.002, lookahead_time={look}, gain={gain})\n  end\nend\n",
            q0[0]
        );
        c.submit_script(&src).unwrap();
        for _ in 0..1000 {
            c.step();
        }
        let target = q0[0] + 0.5 * 1000.0 * 0.002;
        let lag = target - c.st.actual_q[0];
        let expected = 0.5 * look * 300.0 / gain;
        assert!(
            (lag - expected).abs() < 0.1 * expected + 2e-3,
            "look {look} gain {gain}: lag {lag}, expected ≈ {expected}"
        );
    }
}

#[test]
fn contact_raises_protective_stop_and_pauses_the_program() {
    let robot =
        programs::robot::Robot::from_urdf_file(std::path::Path::new(URDF), &Default::default())
            .unwrap();
    let k = kin();
    // a box just past where the tool will be when joint 0 turns by 0.5 rad
    let q_hit = [0.5, -PI / 2.0, PI / 2.0, -PI / 2.0, -PI / 2.0, 0.0];
    let poses = robot.link_poses(&q_hit).unwrap();
    let tool = poses[robot.link_id("tool0").unwrap()].translation.vector;
    let monitor = BoxContactMonitor::new(robot, 0.01).with_box(
        "pillar",
        [tool.x, tool.y, tool.z],
        [0.05, 0.05, 0.05],
    );
    drop(k);
    let mut c = controller(Some(Box::new(monitor)));
    c.submit_script("def p():\n  movej([1.0, -1.5708, 1.5708, -1.5708, -1.5708, 0], a=2, v=1)\n  textmsg(\"done\")\nend\n").unwrap();
    for _ in 0..3000 {
        c.step();
        if c.st.safety_mode != safety_mode::NORMAL {
            break;
        }
    }
    assert_eq!(c.st.safety_mode, safety_mode::PROTECTIVE_STOP);
    assert_eq!(c.st.safety_status_bits() & (1 << 2), 1 << 2);
    assert_eq!(c.st.safety_status_bits() & 1, 0);
    assert_eq!(c.st.runtime_state, runtime_state::PAUSED);
    assert!(
        c.st.actual_q[0] > 0.3 && c.st.actual_q[0] < 0.6,
        "{}",
        c.st.actual_q[0]
    );
    let ev = c.contact_log.last().expect("contact logged");
    assert!(
        ev.pairs.iter().any(|(a, b)| b == "pillar" && !a.is_empty()),
        "{:?}",
        ev.pairs
    );
    assert!(c
        .messages
        .iter()
        .any(|m| m.message.contains("PROTECTIVE STOP") && m.message.contains("pillar")));
    // motion halted: the robot stays put while stopped
    let q = c.st.actual_q;
    for _ in 0..100 {
        c.step();
    }
    assert_eq!(c.st.actual_q, q);
    assert_eq!(c.st.actual_qd, [0.0; 6]);
    // unlock; the pairs touching now are tolerated until they separate, so the robot can back off
    c.unlock_protective_stop().unwrap();
    assert_eq!(c.st.safety_mode, safety_mode::NORMAL);
    assert_eq!(c.st.runtime_state, runtime_state::PAUSED);
    // the unlock does not resume the program's move: while the program stays paused the robot
    // stays put (it used to carry on along the interrupted movej, back into the pillar)
    for _ in 0..500 {
        c.step();
    }
    assert_eq!(
        c.st.actual_q, q,
        "the robot moved while the program was paused"
    );
    assert_eq!(c.st.actual_qd, [0.0; 6]);
    assert_eq!(c.st.safety_mode, safety_mode::NORMAL, "{:?}", c.messages);
    assert_eq!(c.st.runtime_state, runtime_state::PAUSED);
    assert!(c.stop());
    c.submit_script("movej([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0], a=2, v=1)\n")
        .unwrap();
    run_until_stopped(&mut c, 3000);
    assert_eq!(c.st.safety_mode, safety_mode::NORMAL, "{:?}", c.messages);
    assert!(c.st.actual_q[0].abs() < 1e-9);
    assert_eq!(c.contact_log.len(), 1);
}

#[test]
fn joint_limit_violation_faults() {
    let mut c = controller(None);
    // elbow limit is ±π
    c.submit_script("speedj([0, 0, 1.0, 0, 0, 0], a=5.0, t=10)\n")
        .unwrap();
    for _ in 0..5000 {
        c.step();
        if c.st.safety_mode != safety_mode::NORMAL {
            break;
        }
    }
    assert_eq!(c.st.safety_mode, safety_mode::FAULT);
    assert_eq!(c.st.runtime_state, runtime_state::STOPPED);
    assert!(c.st.actual_q[2] <= PI + 1e-9);
    assert!(
        c.messages
            .iter()
            .any(|m| m.message.contains("joint limit violation: joint 2")),
        "{:?}",
        c.messages
    );
    // a fault needs `restart safety`
    assert!(!c.play());
    c.restart_safety();
    assert_eq!(
        (c.st.safety_mode, c.st.robot_mode),
        (safety_mode::NORMAL, robot_mode::POWER_OFF)
    );
}

#[test]
fn registers_io_and_tcp() {
    let mut c = controller(None);
    c.st.input_int[24] = 7;
    c.st.input_double[3] = 1.25;
    c.st.input_bits = 1 << 65;
    c.submit_script(
        "def p():\n  write_output_integer_register(24, read_input_integer_register(24) * 2)\n  write_output_float_register(0, read_input_float_register(3) + 1)\n  write_output_boolean_register(64, read_input_boolean_register(65))\n  set_standard_digital_out(3, True)\n  set_tcp(p[0, 0, 0.1, 0, 0, 0])\n  textmsg(get_actual_tcp_pose())\nend\n",
    )
    .unwrap();
    for _ in 0..5 {
        c.step();
    }
    assert_eq!(c.st.output_int[24], 14);
    assert_eq!(c.st.output_double[0], 2.25);
    assert_eq!(c.st.output_bits, 1 << 64);
    assert_eq!(c.st.digital_outputs, 1 << 3);
    assert_eq!(c.st.tcp_offset[2], 0.1);
    // UR5e at q0 with a 0.1 m TCP along tool z
    let flange = kin().fk(&c.st.actual_q);
    let tcp = flange * pose_to_iso(&[0.0, 0.0, 0.1, 0.0, 0.0, 0.0]);
    assert!(
        (tcp.translation.vector - pose_to_iso(&c.st.actual_tcp_pose).translation.vector).norm()
            < 1e-12
    );
}

#[test]
fn syntax_error_is_reported_and_nothing_runs() {
    let mut c = controller(None);
    let e = c
        .submit_script("def p():\n  x = 1 +\n  movej([0,0,0,0,0,0])\nend\n")
        .unwrap_err();
    assert!(e.contains("line 2"), "{e}");
    assert_eq!(c.st.runtime_state, runtime_state::STOPPED);
    assert!(c
        .messages
        .iter()
        .any(|m| m.level == 1 && m.message.contains("line 2")));
}
