//! Blend radius `r` on movel/movep/movej: consecutive moves blend (no stop at the via point,
//! the path stays within r of the corner), and the sequence ends exactly at the last target.

// Joint loops index several arrays in step.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Point3, Vector3};
use sim::controller::script::builtins::pose_to_iso;
use sim::controller::{
    robot_mode, runtime_state, ArmKinematics, ChainKinematics, Controller, ControllerConfig,
};

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

fn kin() -> ChainKinematics {
    ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).expect("UR5e URDF")
}

fn controller() -> Controller {
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        initial_q: [0.3, -1.7, 1.6, -1.5, -1.57, 0.2],
        ..Default::default()
    };
    Controller::new(cfg, Box::new(kin()), None)
}

/// Runs until the program stops and the robot is at rest; the TCP pose of every cycle.
fn run(c: &mut Controller, script: &str) -> Vec<Isometry3<f64>> {
    c.submit_script(script).unwrap();
    let mut poses = vec![pose_to_iso(&c.st.actual_tcp_pose)];
    for _ in 0..20_000 {
        c.step();
        poses.push(pose_to_iso(&c.st.actual_tcp_pose));
        let at_rest = c.st.actual_qd.iter().all(|v| *v == 0.0);
        if c.st.runtime_state == runtime_state::STOPPED && at_rest {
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
        !c.messages.iter().any(|m| m.level <= 1),
        "errors: {:?}",
        c.messages
    );
    poses
}

fn dist_to_segment(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

/// Cycle speeds (m/s) from the start of the motion to its end.
fn speeds(poses: &[Isometry3<f64>]) -> Vec<f64> {
    let v: Vec<f64> = poses
        .windows(2)
        .map(|w| (w[1].translation.vector - w[0].translation.vector).norm() / 0.002)
        .collect();
    let first = v.iter().position(|x| *x > 0.0).expect("moved");
    let last = v.iter().rposition(|x| *x > 0.0).expect("moved");
    v[first..=last].to_vec()
}

const TWO_MOVES: &str = "def two():
  x0 = get_actual_tcp_pose()
  x1 = pose_trans(x0, p[0.15, 0, 0, 0, 0, 0])
  x2 = pose_trans(x0, p[0.15, 0.15, 0, 0, 0, 0])
  MOVE(x1, a=1.2, v=0.25, r=R)
  MOVE(x2, a=1.2, v=0.25, r=0)
end
";

fn corners(c: &Controller) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let x0 = pose_to_iso(&c.st.actual_tcp_pose);
    let p = |x: f64, y: f64| (x0 * Point3::new(x, y, 0.0)).coords;
    (p(0.0, 0.0), p(0.15, 0.0), p(0.15, 0.15))
}

#[test]
fn two_segment_movel_blends_within_r_without_stopping_and_ends_on_target() {
    let r = 0.05;
    let mut c = controller();
    let (a, corner, b) = corners(&c);
    let rot0 = pose_to_iso(&c.st.actual_tcp_pose).rotation;
    let poses = run(
        &mut c,
        &TWO_MOVES
            .replace("MOVE", "movel")
            .replace("R", &r.to_string()),
    );
    let closest = poses
        .iter()
        .map(|x| (x.translation.vector - corner).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(closest <= r, "closest approach to the via point {closest}");
    // it cut the corner: the robot never reached the via point
    assert!(
        closest > 0.01,
        "no blend: passed at {closest} from the corner"
    );
    for x in &poses {
        let p = x.translation.vector;
        let off = dist_to_segment(&p, &a, &corner).min(dist_to_segment(&p, &corner, &b));
        assert!(off <= r + 1e-6, "left the polyline by {off}");
        if off > 1e-5 {
            assert!(
                (p - corner).norm() <= r + 1e-6,
                "deviation away from the corner"
            );
        }
    }
    let v = speeds(&poses);
    let min_inner = v[1..v.len() - 1]
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    assert!(min_inner > 0.0, "stopped in between");
    let vmax = v.iter().cloned().fold(0.0, f64::max);
    assert!(vmax <= 0.25 * 1.01, "speed {vmax}");
    // the speed in the blend stays high: at least half the programmed speed
    let blend_speeds: Vec<f64> = poses
        .windows(2)
        .filter(|w| (w[0].translation.vector - corner).norm() < r)
        .map(|w| (w[1].translation.vector - w[0].translation.vector).norm() / 0.002)
        .collect();
    assert!(!blend_speeds.is_empty());
    let min_blend = blend_speeds.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(min_blend > 0.125, "blend speed dropped to {min_blend}");
    // exactly at the last target, orientation kept
    let end = poses.last().unwrap();
    assert!(
        (end.translation.vector - b).norm() < 1e-6,
        "{:?}",
        end.translation.vector - b
    );
    assert!(end.rotation.angle_to(&rot0) < 1e-6);
}

#[test]
fn without_blend_radius_the_robot_stops_at_the_via_point() {
    let mut c = controller();
    let (_, corner, _) = corners(&c);
    let poses = run(
        &mut c,
        &TWO_MOVES.replace("MOVE", "movel").replace("R", "0"),
    );
    let closest = poses
        .iter()
        .map(|x| (x.translation.vector - corner).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(closest < 1e-6, "{closest}");
    let v = speeds(&poses);
    assert!(v.iter().any(|x| *x < 1e-3), "no stop at the via point");
}

#[test]
fn movep_keeps_a_constant_tcp_speed_through_circular_blends() {
    let mut c = controller();
    let x0 = pose_to_iso(&c.st.actual_tcp_pose);
    let poses = run(
        &mut c,
        "def square():
  x0 = get_actual_tcp_pose()
  movep(pose_trans(x0, p[0.15, 0, 0, 0, 0, 0]), a=1.2, v=0.2, r=0.04)
  movep(pose_trans(x0, p[0.15, 0.15, 0, 0, 0, 0]), a=1.2, v=0.2, r=0.04)
  movep(pose_trans(x0, p[0, 0.15, 0, 0, 0, 0]), a=1.2, v=0.2, r=0.04)
  movep(pose_trans(x0, p[0, 0, 0, 0, 0, 0]), a=1.2, v=0.2, r=0)
end
",
    );
    let v = speeds(&poses);
    // after the 1/6 s acceleration and before the final deceleration: 0.2 m/s everywhere
    let ramp = (0.2 / 1.2 / 0.002) as usize + 3;
    let cruise = &v[ramp..v.len() - ramp];
    assert!(cruise.len() > 500);
    for s in cruise {
        assert!((s - 0.2).abs() < 0.2 * 0.01, "speed {s} in cruise");
    }
    // circular blends: inside a corner's r the path is an arc (no point at the corner)
    for (x, y) in [(0.15, 0.0), (0.15, 0.15), (0.0, 0.15)] {
        let corner = (x0 * Point3::new(x, y, 0.0)).coords;
        let closest = poses
            .iter()
            .map(|p| (p.translation.vector - corner).norm())
            .fold(f64::INFINITY, f64::min);
        // 90° arc tangent at 0.04 from the corner: closest 0.04 (√2 − 1)
        assert!(
            (closest - 0.04 * (2f64.sqrt() - 1.0)).abs() < 1e-3,
            "{closest}"
        );
    }
    let end = poses.last().unwrap();
    assert!((end.translation.vector - x0.translation.vector).norm() < 1e-6);
}

#[test]
fn two_movej_blend_near_the_via_tcp_and_end_on_the_joint_target() {
    let r = 0.05;
    let mut c = controller();
    let via = [0.8, -1.5, 1.4, -1.5, -1.57, 0.2];
    let goal = [0.8, -1.2, 1.0, -1.3, -1.57, 0.6];
    let k = kin();
    let via_tcp = k.fk(&via).translation.vector;
    let script = format!(
        "def j():\n  movej({via:?}, a=1.4, v=1.05, r={r})\n  movej({goal:?}, a=1.4, v=1.05)\nend\n"
    );
    let mut qds = Vec::new();
    c.submit_script(&script).unwrap();
    let mut closest = f64::INFINITY;
    let mut in_blend = Vec::new();
    for _ in 0..20_000 {
        c.step();
        let qd = c.st.actual_qd.iter().map(|x| x * x).sum::<f64>().sqrt();
        qds.push(qd);
        let tcp = k.fk(&c.st.actual_q).translation.vector;
        closest = closest.min((tcp - via_tcp).norm());
        if (tcp - via_tcp).norm() < r {
            in_blend.push(qd);
        }
        if c.st.runtime_state == runtime_state::STOPPED && c.st.actual_qd == [0.0; 6] {
            break;
        }
    }
    assert!(closest <= r && closest > 1e-3, "closest {closest}");
    let first = qds.iter().position(|x| *x > 0.0).unwrap();
    let last = qds.iter().rposition(|x| *x > 0.0).unwrap();
    let min_inner = qds[first + 1..last]
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    assert!(min_inner > 0.0, "stopped in between");
    let peak = qds.iter().cloned().fold(0.0, f64::max);
    let min_blend = in_blend.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(
        min_blend > 0.3 * peak,
        "joint speed in the blend {min_blend}, peak {peak}"
    );
    for j in 0..6 {
        assert!((c.st.actual_q[j] - goal[j]).abs() < 1e-9, "joint {j}");
        assert!(c.st.actual_qd[j].abs() <= std::f64::consts::PI);
    }
}

#[test]
fn negative_blend_radius_is_a_runtime_error() {
    let mut c = controller();
    c.submit_script("def bad():\n  movej(get_actual_joint_positions(), r=-0.1)\nend\n")
        .unwrap();
    for _ in 0..10 {
        c.step();
    }
    assert_eq!(c.st.runtime_state, runtime_state::STOPPED);
    assert!(
        c.messages
            .iter()
            .any(|m| m.level == 1 && m.message.contains("blend radius r = -0.1")),
        "{:?}",
        c.messages
    );
}

#[test]
fn an_endless_loop_of_blended_moves_runs_one_move_ahead() {
    let mut c = controller();
    c.submit_script(
        "def loop():\n  x = get_actual_tcp_pose()\n  while True:\n    movel(pose_trans(x, p[0.1, 0, 0, 0, 0, 0]), a=1.2, v=0.25, r=0.03)\n    movel(x, a=1.2, v=0.25, r=0.03)\n  end\nend\n",
    )
    .unwrap();
    let mut min_speed = f64::INFINITY;
    for i in 0..5000 {
        c.step();
        let v = c.st.actual_qd.iter().map(|x| x.abs()).fold(0.0, f64::max);
        if i > 200 {
            min_speed = min_speed.min(v);
        }
    }
    assert_eq!(
        c.st.runtime_state,
        runtime_state::PLAYING,
        "{:?}",
        c.messages
    );
    // back-and-forth reverses direction: each reversal is a stop (path speed 0 at the turning
    // point, a·dt in the cycles around it), and the program keeps going
    assert!(min_speed < 0.01, "{min_speed}");
    assert!(c.messages.iter().all(|m| m.level > 1), "{:?}", c.messages);
}
