//! Why streamed programs are timed at `JobLimits::max_stream_joint_speed`: when the PC misses
//! servo cycles, `servoj` holds the last setpoint and the arm brakes toward it, each joint at
//! its own acceleration limit, so the faster joints stop late and the arm leaves its path. On
//! the emulator's controller cycle (no sockets, no host timing: deterministic), a hold of any
//! length at the stream speed keeps the arm within 0.5 mrad of its path; at the arm's full
//! speed the same hold puts it several mrad off (what stopped demo jobs on the 5 mrad tracking
//! limit).

use cell::jobs::JobLimits;
use sim::controller::{robot_mode, ChainKinematics, Controller, ControllerConfig, DT};

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/robots/ur5e/ur5e.urdf"
);

/// Joint direction of the test line: every joint moves, at different speeds (the fastest at 1).
const DIRECTION: [f64; 6] = [1.0, 0.3, -0.6, 0.9, 0.0, 0.5];

/// Streams a straight joint-space line at `speed` (rad/s on the fastest joint) with the job
/// limits' servo parameters, holds the setpoint for `hold` cycles at full speed, and
/// returns the largest distance (rad, any joint) of the arm from the line.
fn deviation_after_hold(speed: f64, hold: usize) -> f64 {
    let limits = JobLimits::default();
    let kin = ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).expect("UR5e URDF");
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        unlock_delay_s: 0.0,
        ..Default::default()
    };
    let mut c = Controller::new(cfg, Box::new(kin), None);
    let q0 = c.st.actual_q;
    let samples = 1000;
    // The path speeds up and slows down at the timing's joint acceleration, as a timed program
    // does, reaching `speed` after `ramp` samples. The script writes one setpoint per cycle, as
    // the streaming loop does, and sleeps through the hold, as a stalled PC does (servoj keeps
    // its last target meanwhile; the samples then go on where they stopped, as
    // `LatePolicy::Delay`). The last setpoint is held 100 cycles, so the arm settles on it
    // before the program ends.
    let ramp = (speed / limits.amax / DT).ceil();
    let n = samples as f64;
    let length = speed * (n - ramp) * DT;
    let src = format!(
        "def p():\n  q0 = {q0:?}\n  d = {DIRECTION:?}\n  q = q0\n  i = 0.0\n  while i < {n:.1}:\n    i = i + 1.0\n    s = {speed:.6} * (i - {ramp:.1} / 2.0) * {DT}\n    if i < {ramp:.1}:\n      s = {speed:.6} * i * i / (2.0 * {ramp:.1}) * {DT}\n    end\n    if i > {n:.1} - {ramp:.1}:\n      s = {length:.12} - {speed:.6} * ({n:.1} - i) * ({n:.1} - i) / (2.0 * {ramp:.1}) * {DT}\n    end\n    j = 0\n    while j < 6:\n      q[j] = q0[j] + d[j] * s\n      j = j + 1\n    end\n    servoj(q, t={DT}, lookahead_time={look}, gain={gain})\n    if i == 400.0 and {hold} > 0:\n      sleep({hold} * {DT})\n    end\n  end\n  k = 0\n  while k < 100:\n    servoj(q, t={DT}, lookahead_time={look}, gain={gain})\n    k = k + 1\n  end\nend\n",
        look = limits.servo_lookahead,
        gain = limits.servo_gain,
    );
    c.submit_script(&src).expect("script accepted");
    let norm = DIRECTION.iter().map(|x| x * x).sum::<f64>().sqrt();
    let u: Vec<f64> = DIRECTION.iter().map(|x| x / norm).collect();
    let mut worst = 0.0f64;
    for _ in 0..(samples + hold + 150) {
        c.step();
        let p: Vec<f64> = (0..6).map(|k| c.st.actual_q[k] - q0[k]).collect();
        let along: f64 = p.iter().zip(&u).map(|(a, b)| a * b).sum();
        let off = (0..6)
            .map(|k| (p[k] - along * u[k]).abs())
            .fold(0.0, f64::max);
        worst = worst.max(off);
    }
    // the arm travelled the whole line and came to rest at its end
    let travelled = c.st.actual_q[0] - q0[0];
    assert!(
        (travelled - length).abs() < 1e-6,
        "joint 0 moved {travelled} rad, the line is {length} rad long"
    );
    eprintln!("speed {speed} hold {hold}: {worst:.6} rad");
    worst
}

#[test]
fn a_held_setpoint_at_the_stream_speed_keeps_the_arm_on_its_path() {
    let speed = JobLimits::default().max_stream_joint_speed;
    assert!(speed > 0.0 && speed <= 0.6, "{speed}");
    // no hold: the line is followed exactly
    let none = deviation_after_hold(speed, 0);
    assert!(none < 1e-6, "no hold: {none} rad off the line");
    for hold in [1, 3, 7, 15, 50] {
        let off = deviation_after_hold(speed, hold);
        assert!(
            off < 0.5e-3,
            "{hold} cycles held at {speed} rad/s: {off} rad off the line"
        );
    }
}

#[test]
fn the_same_hold_at_full_speed_leaves_the_path() {
    // 1.9 rad/s is what the demo's transit moves reached when timed at the arm's limits
    let off = deviation_after_hold(1.9, 15);
    assert!(
        off > 3e-3,
        "15 cycles held at 1.9 rad/s: only {off} rad off the line"
    );
}
