//! Blended corners in the planned path: the arc's geometry on the real arm, which corners are
//! blended and which stop, and where I/O between blended motions happens.

// Joint values such as 1.5708 are the literal values of UR programs, not approximations of π/2.
#![allow(clippy::approx_constant)]

mod common;

use common::{arm, at, corner, mv, planned, tcp, HOME};
use nalgebra::Vector3;
use programs::plan::{ArmKinematics, EventKind, Plan};
use programs::program::{MoveKind, Step, Target};
use rand::{Rng, SeedableRng};

/// [`corner`], planned.
fn corner_plan(arm: &ArmKinematics, r: f64) -> Plan {
    planned(arm, corner(arm, r))
}

fn dist(p: &Plan, k: usize, c: &Vector3<f64>) -> f64 {
    (p.samples[k].t_base_tcp.translation.vector - c).norm()
}

#[test]
fn a_20mm_blend_deviates_from_the_corner_by_the_arc_and_stays_within_r() {
    let arm = arm();
    let r = 0.02;
    let p = corner_plan(&arm, r);
    let c = (arm.fk(&HOME) * tcp()).translation.vector + Vector3::new(0.1, 0.0, 0.0);
    assert_eq!(p.blends.len(), 1);
    let b = &p.blends[0];
    assert_eq!((b.step_in, b.step_out), (1, 2));
    assert_eq!(b.distance, r);
    assert!((b.corner_tcp.translation.vector - c).norm() < 1e-12);
    // The arm reaches every sample exactly, and the samples are 1 mm or less apart.
    for (k, s) in p.samples.iter().enumerate() {
        let fk = arm.fk(&s.q) * tcp();
        assert!(
            (fk.translation.vector - s.t_base_tcp.translation.vector).norm() < 1e-9,
            "{k}"
        );
        if k > 0 {
            assert!(dist(&p, k - 1, &s.t_base_tcp.translation.vector) <= 0.001 + 1e-12);
        }
    }
    // The arc leaves the line r before the corner and joins the next one r after it.
    assert!((dist(&p, b.first, &c) - r).abs() < 1e-12);
    assert!((dist(&p, b.last, &c) - r).abs() < 1e-12);
    // 90°: the arc's radius is r, it passes r (√2 − 1) = 8.28 mm from the corner (its middle is
    // a sample: 32 arc samples), and every arc sample is within r of the corner and on the arc.
    let closest = (0..p.samples.len())
        .map(|k| dist(&p, k, &c))
        .fold(f64::INFINITY, f64::min);
    assert!(
        (closest - r * (2f64.sqrt() - 1.0)).abs() < 1e-9,
        "{closest}"
    );
    let centre = c + Vector3::new(-r, r, 0.0);
    for k in b.first..=b.last {
        assert!(dist(&p, k, &c) <= r + 1e-12);
        assert!((dist(&p, k, &centre) - r).abs() < 1e-9);
    }
    // Outside the arc the path is the two lines.
    for k in (0..b.first).chain(b.last..p.samples.len()) {
        let x = p.samples[k].t_base_tcp.translation.vector - c;
        assert!(x.y.abs() < 1e-9 || x.x.abs() < 1e-9, "{k}: {x:?}");
    }
    // The corner is not a stop; the start and the end are.
    assert_eq!(p.stops, vec![0, p.samples.len() - 1]);
    // The arc belongs to the motion it leads into.
    assert_eq!(p.segments[1].last, b.first);
    assert_eq!(p.segments[2].first, b.first);
    assert!(p.samples[b.first + 1..=b.last].iter().all(|s| s.step == 2));
}

#[test]
fn without_a_blend_the_path_goes_through_the_corner_and_stops_there() {
    let arm = arm();
    let p = corner_plan(&arm, 0.0);
    let c = (arm.fk(&HOME) * tcp()).translation.vector + Vector3::new(0.1, 0.0, 0.0);
    assert!(p.blends.is_empty());
    let k = p.segments[1].last;
    assert!(dist(&p, k, &c) < 1e-12);
    assert_eq!(p.stops, vec![0, k, p.samples.len() - 1]);
}

#[test]
fn random_corners_keep_every_arc_sample_within_the_blend_distance() {
    let arm = arm();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for _ in 0..20 {
        let turn: f64 = rng.random_range(20f64..150.0).to_radians();
        let (l1, l2): (f64, f64) = (rng.random_range(0.03..0.12), rng.random_range(0.03..0.12));
        let r: f64 = rng.random_range(0.003..0.04);
        let a = Vector3::new(l1, 0.0, 0.0);
        let b = a + Vector3::new(turn.cos(), turn.sin(), 0.0) * l2;
        let p = planned(
            &arm,
            vec![
                mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
                mv(MoveKind::P, at(&arm, a), r),
                mv(MoveKind::P, at(&arm, b), 0.0),
            ],
        );
        let c = (arm.fk(&HOME) * tcp()).translation.vector + a;
        let bl = &p.blends[0];
        // UR's rule: r, but at most the incoming line and half the outgoing one.
        let d = r.min(l1.min(l2 / 2.0) * 0.999);
        assert!((bl.distance - d).abs() < 1e-12, "{} {d}", bl.distance);
        let half = (std::f64::consts::PI - turn) / 2.0;
        let nearest = d * (1.0 - half.sin()) / half.cos();
        let closest = (0..p.samples.len())
            .map(|k| dist(&p, k, &c))
            .fold(f64::INFINITY, f64::min);
        // The samples are ≤ 1 mm apart on the arc: the nearest one is at most 1 mm further.
        assert!(
            closest >= nearest - 1e-9 && closest <= nearest + 1e-3,
            "{closest} {nearest}"
        );
        for k in bl.first..=bl.last {
            assert!(dist(&p, k, &c) <= d + 1e-12);
        }
        assert_eq!(p.stops.len(), 2);
    }
}

#[test]
fn a_movej_blend_keeps_the_tcp_within_r_of_the_via_point() {
    let arm = arm();
    let r = 0.05;
    let via = [0.4, -1.4, 1.4, -1.5708, -1.5708, 0.0];
    let p = planned(
        &arm,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
            mv(MoveKind::J, Target::Joints(via.to_vec()), r),
            mv(
                MoveKind::J,
                Target::Joints(vec![0.4, -1.8, 1.9, -1.5708, -1.5708, 0.3]),
                0.0,
            ),
        ],
    );
    assert_eq!(p.blends.len(), 1);
    let b = &p.blends[0];
    assert!(b.distance > 0.01, "{}", b.distance);
    let c = (arm.fk(&via) * tcp()).translation.vector;
    let mut farthest: f64 = 0.0;
    for k in b.first..=b.last {
        farthest = farthest.max(dist(&p, k, &c));
    }
    assert!(farthest <= r, "{farthest}");
    // The largest distance that fits: the arc reaches out to about 0.9 r (checked at 25 points).
    assert!(farthest > 0.8 * r, "{farthest}");
    // The via point itself is not on the path, and the joint steps stay ≤ 0.5°.
    assert!(p
        .samples
        .iter()
        .all(|s| s.q.iter().zip(&via).any(|(a, b)| (a - b).abs() > 1e-6)));
    for w in p.samples.windows(2) {
        let step = w[0]
            .q
            .iter()
            .zip(&w[1].q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(step <= 0.5f64.to_radians() + 1e-12);
    }
    assert_eq!(p.stops, vec![0, p.samples.len() - 1]);
}

#[test]
fn a_dwell_or_a_change_of_space_cancels_the_blend() {
    let arm = arm();
    let a = at(&arm, Vector3::new(0.1, 0.0, 0.0));
    let b = at(&arm, Vector3::new(0.1, 0.1, 0.0));
    let p = planned(
        &arm,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
            mv(MoveKind::L, a.clone(), 0.02),
            Step::Dwell { seconds: 0.5 },
            mv(MoveKind::L, b.clone(), 0.0),
        ],
    );
    assert!(p.blends.is_empty());
    let k = p.segments[1].last;
    assert_eq!(p.stops, vec![0, k, p.samples.len() - 1]);
    assert_eq!(p.events.len(), 1);
    assert_eq!(p.events[0].sample, k);
    let p = planned(
        &arm,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
            mv(MoveKind::L, a, 0.02),
            mv(MoveKind::J, b, 0.0),
        ],
    );
    assert!(p.blends.is_empty());
    assert_eq!(p.stops.len(), 3);
}

#[test]
fn io_between_blended_motions_sits_at_the_arc_sample_nearest_the_via_point() {
    let arm = arm();
    let p = planned(
        &arm,
        vec![
            mv(MoveKind::J, Target::Joints(HOME.to_vec()), 0.0),
            Step::SetDigitalOut {
                pin: 0,
                value: true,
            },
            mv(MoveKind::L, at(&arm, Vector3::new(0.1, 0.0, 0.0)), 0.02),
            Step::SetDigitalOut {
                pin: 0,
                value: false,
            },
            mv(MoveKind::L, at(&arm, Vector3::new(0.1, 0.1, 0.0)), 0.0),
        ],
    );
    let c = (arm.fk(&HOME) * tcp()).translation.vector + Vector3::new(0.1, 0.0, 0.0);
    assert_eq!(p.blends.len(), 1);
    let b = &p.blends[0];
    assert_eq!(p.events.len(), 2);
    // Spray on at the start (a rest point), spray off at the middle of the arc.
    assert_eq!(p.events[0].sample, 0);
    let off = &p.events[1];
    assert_eq!(off.step, 3);
    assert_eq!(
        off.kind,
        EventKind::SetDigitalOut {
            pin: 0,
            value: false
        }
    );
    assert_eq!(off.sample, (b.first + b.last) / 2);
    assert!((dist(&p, off.sample, &c) - 0.02 * (2f64.sqrt() - 1.0)).abs() < 1e-9);
}
