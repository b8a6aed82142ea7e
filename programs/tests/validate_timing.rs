//! Time parameterization of a planned program with the TCP speed of process moves.

mod common;

use common::{arm, planned, tcp, HOME};
use nalgebra::Vector3;
use programs::plan::{tcp_velocity, time_plan};
use programs::program::{Move, MoveKind, Step, Target};
use programs::timing::{JointLimits, TimingOptions};
use programs::validate::limits::{check_timed, SAMPLED_TOLERANCE};

#[test]
fn process_moves_keep_their_tcp_speed_and_every_sampled_limit() {
    let arm = arm();
    let tcp = tcp();
    let at = |dx: f64, dy: f64| common::at(&arm, Vector3::new(dx, dy, 0.0));
    let mv = |kind, target, speed| {
        Step::Move(Move {
            kind,
            target,
            speed,
            acceleration: None,
            blend: 0.0,
            time: None,
        })
    };
    let v_process = 0.05;
    let steps = vec![
        mv(MoveKind::J, Target::Joints(HOME.to_vec()), None),
        mv(MoveKind::L, at(0.0, 0.1), None),
        mv(MoveKind::P, at(0.15, 0.1), Some(v_process)),
        mv(MoveKind::P, at(0.15, -0.05), Some(v_process)),
    ];
    let p = planned(&arm, steps);
    let limits = JointLimits {
        vmax: vec![1.0; 6],
        amax: vec![2.0; 6],
    };
    let tp = time_plan(&p, &arm, &tcp, &limits, &TimingOptions::default()).unwrap();
    let samples = tp.timed.sample();
    assert!(check_timed(&p, &arm, &tcp, &samples, &tp.sample_times, &limits).is_empty());
    for k in 0..samples.q.len() {
        for j in 0..6 {
            assert!(samples.qd[k][j].abs() <= limits.vmax[j] * SAMPLED_TOLERANCE);
            assert!(samples.qdd[k][j].abs() <= limits.amax[j] * SAMPLED_TOLERANCE);
        }
    }
    // Inside the process segments the TCP speed is at most v, and reaches it (the constraint
    // is active: unconstrained, the 15 cm moves would run far faster).
    let mut vmax_seen: f64 = 0.0;
    for seg in p.segments.iter().filter(|s| s.kind == MoveKind::P) {
        let (t0, t1) = (tp.sample_times[seg.first], tp.sample_times[seg.last]);
        for k in (t0 / samples.dt).ceil() as usize..=(t1 / samples.dt).floor() as usize {
            let v = tcp_velocity(&arm, &tcp, &samples.q[k], &samples.qd[k]).norm();
            assert!(v <= v_process * SAMPLED_TOLERANCE, "{v} at sample {k}");
            vmax_seen = vmax_seen.max(v);
        }
    }
    assert!(vmax_seen > 0.98 * v_process, "{vmax_seen}");
    // The movel without a speed is faster than the process speed somewhere.
    let seg = &p.segments[1];
    let k = ((tp.sample_times[seg.first] + tp.sample_times[seg.last]) / 2.0 / samples.dt) as usize;
    assert!(tcp_velocity(&arm, &tcp, &samples.q[k], &samples.qd[k]).norm() > 2.0 * v_process);
    // The sample times grow along the path and end at the duration.
    assert!(tp.sample_times.windows(2).all(|w| w[1] >= w[0]));
    assert!((tp.sample_times.last().unwrap() - tp.timed.duration).abs() < 1e-9);
}
