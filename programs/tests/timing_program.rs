//! The timed program: rests at unblended via points and for dwells, no stop at blended
//! corners, and I/O actions at their servo samples.

mod common;

use common::{arm, at, corner, mv, planned, tcp, HOME, V};
use nalgebra::Vector3;
use programs::plan::{tcp_velocity, time_plan, ArmKinematics, EventKind, Plan, TimedPlan};
use programs::program::{MoveKind, Step, Target};
use programs::timing::{JointLimits, Samples, TimingOptions};
use programs::validate::limits::{check_timed, SAMPLED_TOLERANCE};

fn limits() -> JointLimits {
    JointLimits {
        vmax: vec![1.0; 6],
        amax: vec![2.0; 6],
    }
}

fn timed(arm: &ArmKinematics, steps: Vec<Step>) -> (Plan, TimedPlan, Samples) {
    let p = planned(arm, steps);
    let tp = time_plan(&p, arm, &tcp(), &limits(), &TimingOptions::default()).unwrap();
    let s = tp.timed.sample();
    assert_eq!(s.q.len(), tp.timed.sample_count());
    // Every sampled limit holds, the TCP speed of the motions included.
    assert!(check_timed(&p, arm, &tcp(), &s, &tp.sample_times, &limits()).is_empty());
    // Positions and velocities are continuous: no sample jumps by more than the limits allow.
    for k in 1..s.q.len() {
        for j in 0..6 {
            let dv = (s.qd[k][j] - s.qd[k - 1][j]).abs();
            assert!(dv <= 2.0 * s.dt * SAMPLED_TOLERANCE + 1e-9, "{k} {j}: {dv}");
            let dq = (s.q[k][j] - s.q[k - 1][j]).abs();
            assert!(dq <= 1.0 * s.dt * SAMPLED_TOLERANCE + 1e-9, "{k} {j}: {dq}");
        }
    }
    (p, tp, s)
}

fn tick(tp: &TimedPlan, sample: usize) -> usize {
    let t = tp.sample_times[sample] / tp.timed.dt;
    assert!(
        (t - t.round()).abs() < 1e-6,
        "sample {sample} at t/dt = {t}"
    );
    t.round() as usize
}

#[test]
fn a_blended_corner_is_not_a_stop_and_an_unblended_one_is() {
    let arm = arm();
    // Unblended: the arm arrives at the corner, exactly at rest, on a servo sample.
    let (p0, tp0, s0) = timed(&arm, corner(&arm, 0.0));
    let k_corner = p0.segments[1].last;
    assert_eq!(tp0.timed.pieces.len(), 2);
    let k = tick(&tp0, k_corner);
    assert_eq!(s0.q[k], p0.samples[k_corner].q);
    assert!(s0.qd[k].iter().all(|v| *v == 0.0));
    // Blended: one motion through the arc; the TCP keeps at least half the programmed speed all
    // along the arc, and the whole corner is faster.
    let (p, tp, s) = timed(&arm, corner(&arm, 0.02));
    assert_eq!(tp.timed.pieces.len(), 1);
    let b = &p.blends[0];
    let (k0, k1) = (
        (tp.sample_times[b.first] / s.dt).floor() as usize,
        (tp.sample_times[b.last] / s.dt).ceil() as usize,
    );
    assert!(k1 > k0 + 10, "{k0} {k1}");
    let slowest = (k0..=k1)
        .map(|k| tcp_velocity(&arm, &tcp(), &s.q[k], &s.qd[k]).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(slowest > 0.5 * V, "{slowest}");
    assert!(
        tp.timed.duration < tp0.timed.duration - 0.1,
        "{} vs {}",
        tp.timed.duration,
        tp0.timed.duration
    );
    // The path speed is zero only at the two ends.
    let moving = |k: usize| s.qd[k].iter().any(|v| v.abs() > 1e-9);
    assert!((1..s.q.len() - 1).all(moving));
}

#[test]
fn a_dwell_is_a_rest_of_exactly_its_length_at_its_waypoint() {
    let arm = arm();
    let a = at(&arm, Vector3::new(0.1, 0.0, 0.0));
    let b = at(&arm, Vector3::new(0.1, 0.1, 0.0));
    let with = vec![
        mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
        mv(MoveKind::L, a.clone(), 0.0),
        Step::Dwell { seconds: 0.5 },
        Step::SetDigitalOut {
            pin: 3,
            value: true,
        },
        mv(MoveKind::L, b.clone(), 0.0),
    ];
    let (p, tp, s) = timed(&arm, with);
    let (_, tp0, _) = timed(&arm, corner(&arm, 0.0));
    let k_via = p.segments[1].last;
    assert_eq!(tp.timed.rests.len(), 1);
    let rest = &tp.timed.rests[0];
    assert_eq!((rest.step, rest.sample, rest.seconds), (2, k_via, 0.5));
    // The dwell adds exactly its length to the same motions.
    assert!(
        (tp.timed.duration - tp0.timed.duration - 0.5).abs() < 1e-9,
        "{} {}",
        tp.timed.duration,
        tp0.timed.duration
    );
    // Arrival at the via point, 250 servo samples at rest there, then it moves on.
    let k = tick(&tp, k_via);
    assert!((rest.start - tp.sample_times[k_via]).abs() < 1e-12);
    for i in k..=k + 250 {
        assert_eq!(s.q[i], p.samples[k_via].q, "{i}");
        assert!(s.qd[i].iter().all(|v| *v == 0.0), "{i}");
        // On arrival the acceleration is still the braking one; then it is zero.
        if i > k {
            assert!(s.qdd[i].iter().all(|v| *v == 0.0), "{i}");
        }
    }
    assert!(s.qd[k + 251].iter().any(|v| v.abs() > 0.0));
    assert!(s.qd[k - 1].iter().any(|v| v.abs() > 0.0));
    // The dwell and then the output, at their servo samples.
    assert_eq!(tp.events.len(), 2);
    let (dw, io) = (&tp.events[0], &tp.events[1]);
    assert_eq!(dw.kind, EventKind::Dwell { seconds: 0.5 });
    assert_eq!((dw.tick, dw.sample), (k, k_via));
    assert_eq!(
        io.kind,
        EventKind::SetDigitalOut {
            pin: 3,
            value: true
        }
    );
    assert_eq!((io.step, io.tick, io.sample), (3, k + 250, k_via));
    assert!((io.time - (dw.time + 0.5)).abs() < 1e-12);
    // The next motion's samples come after the rest.
    assert!(tp.sample_times[k_via + 1] > io.time);
}

#[test]
fn a_dwell_that_is_not_a_whole_number_of_periods_is_rounded_up() {
    let arm = arm();
    let (_, tp, _) = timed(
        &arm,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
            mv(MoveKind::L, at(&arm, Vector3::new(0.05, 0.0, 0.0)), 0.0),
            Step::Dwell { seconds: 0.0031 },
        ],
    );
    assert_eq!(tp.timed.rests.len(), 1);
    assert!((tp.timed.rests[0].seconds - 0.004).abs() < 1e-15);
    assert_eq!(tp.timed.sample_count() - 1, tp.events[0].tick + 2);
}

#[test]
fn io_at_a_blended_via_point_fires_where_the_tcp_passes_nearest_it() {
    let arm = arm();
    let mut steps = corner(&arm, 0.02);
    steps.insert(
        2,
        Step::SetDigitalOut {
            pin: 0,
            value: false,
        },
    );
    let (p, tp, s) = timed(&arm, steps);
    assert_eq!(tp.events.len(), 1);
    let e = &tp.events[0];
    assert_eq!(e.sample, (p.blends[0].first + p.blends[0].last) / 2);
    assert!((e.time - tp.sample_times[e.sample]).abs() < 1e-12);
    assert_eq!(e.tick, (e.time / s.dt).round() as usize);
    // The TCP at that servo sample is the nearest to the via point, to one period of travel.
    let c = (arm.fk(&HOME) * tcp()).translation.vector + Vector3::new(0.1, 0.0, 0.0);
    let d = |k: usize| ((arm.fk(&s.q[k]) * tcp()).translation.vector - c).norm();
    let nearest = (0..s.q.len()).map(d).fold(f64::INFINITY, f64::min);
    assert!(d(e.tick) <= nearest + V * s.dt, "{} {nearest}", d(e.tick));
    assert!(
        (nearest - 0.02 * (2f64.sqrt() - 1.0)).abs() < 1e-3,
        "{nearest}"
    );
}
