//! Random multi-joint paths: every sample respects the limits as a streaming client measures
//! them (finite differences of the positions), the motion starts and ends at rest exactly at the
//! first and last waypoint, and bad input gives a clear error instead of a panic.

// Joint loops index several arrays in step; an index reads clearer than zips here.
#![allow(clippy::needless_range_loop)]

use programs::timing::{time_waypoints, JointLimits, JointSpline, TimingError, TimingOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Largest |v|/vmax and |a|/amax of the first and second differences of the samples, with the
/// robot resting at the first sample before and at the last sample after the stream.
fn client_ratios(q: &[Vec<f64>], dt: f64, vmax: &[f64], amax: &[f64]) -> (f64, f64) {
    let n = q.len() as isize;
    let at = |k: isize| -> &Vec<f64> { &q[k.clamp(0, n - 1) as usize] };
    let (mut rv, mut ra) = (0.0f64, 0.0f64);
    for k in -1..=n {
        for j in 0..vmax.len() {
            rv = rv.max(((at(k + 1)[j] - at(k)[j]) / dt).abs() / vmax[j]);
            ra = ra
                .max(((at(k + 1)[j] - 2.0 * at(k)[j] + at(k - 1)[j]) / (dt * dt)).abs() / amax[j]);
        }
    }
    (rv, ra)
}

fn random_case(rng: &mut ChaCha8Rng) -> (Vec<Vec<f64>>, JointLimits) {
    let dof = rng.random_range(1..=7);
    let n = rng.random_range(2..=40);
    let step = rng.random_range(0.01..0.8);
    let mut q: Vec<f64> = (0..dof).map(|_| rng.random_range(-3.0..3.0)).collect();
    let mut w = vec![q.clone()];
    for _ in 1..n {
        for v in q.iter_mut() {
            *v += rng.random_range(-step..step);
        }
        w.push(q.clone());
    }
    let vmax = (0..dof).map(|_| rng.random_range(0.2..3.5)).collect();
    let amax = (0..dof).map(|_| rng.random_range(0.5..20.0)).collect();
    (w, JointLimits { vmax, amax })
}

#[test]
fn random_paths_respect_sampled_limits_and_end_at_rest() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut near_limit = 0usize;
    let mut total = 0usize;
    for case in 0..300 {
        let (w, limits) = random_case(&mut rng);
        // Coarse grids too: the between-grid check and refinement must still hold the limits.
        let grid_segments = [20, 100, 1000][case % 3];
        let opts = TimingOptions {
            grid_segments,
            ..Default::default()
        };
        let timed =
            time_waypoints(&w, &limits, &opts).unwrap_or_else(|e| panic!("case {case}: {e}"));
        let s = timed.sample();
        let periods = timed.duration / s.dt;
        assert!(
            (periods - periods.round()).abs() < 1e-6,
            "case {case}: duration is whole periods"
        );
        assert_eq!(s.q.len(), periods.round() as usize + 1);
        assert_eq!(
            s.q[0], w[0],
            "case {case}: first sample is the first waypoint"
        );
        assert_eq!(
            s.q.last().unwrap(),
            w.last().unwrap(),
            "case {case}: last sample is the last waypoint"
        );
        assert!(
            s.qd[0]
                .iter()
                .chain(s.qd.last().unwrap())
                .all(|v| *v == 0.0),
            "case {case}: at rest"
        );
        let (rv, ra) = client_ratios(&s.q, s.dt, &limits.vmax, &limits.amax);
        assert!(
            rv <= 1.0005 && ra <= 1.0005,
            "case {case} (grid {grid_segments}): rv={rv} ra={ra}"
        );
        // The reported velocities and accelerations respect the limits too.
        for k in 0..s.q.len() {
            for j in 0..limits.vmax.len() {
                assert!(
                    s.qd[k][j].abs() <= 1.0005 * limits.vmax[j],
                    "case {case} sample {k} joint {j}"
                );
                assert!(
                    s.qdd[k][j].abs() <= 1.0005 * limits.amax[j],
                    "case {case} sample {k} joint {j}"
                );
            }
        }
        // The samples lie on the spline through the waypoints.
        let path = JointSpline::through(&w).unwrap();
        let mid = s.q.len() / 2;
        let t = mid as f64 * s.dt;
        let (sp, _, _) = timed.path_state(t);
        let on = path.position(sp);
        for j in 0..on.len() {
            assert!((on[j] - s.q[mid][j]).abs() < 1e-9);
        }
        // Time-optimal: almost everywhere some joint rides a velocity or acceleration limit.
        if grid_segments == 1000 {
            for k in 0..s.q.len() {
                let r = (0..limits.vmax.len())
                    .map(|j| {
                        (s.qd[k][j].abs() / limits.vmax[j]).max(s.qdd[k][j].abs() / limits.amax[j])
                    })
                    .fold(0.0, f64::max);
                total += 1;
                if r > 0.97 {
                    near_limit += 1;
                }
            }
        }
    }
    let frac = near_limit as f64 / total as f64;
    assert!(
        frac > 0.9,
        "only {:.1} % of the samples have an active limit",
        100.0 * frac
    );
}

#[test]
fn bad_input_is_rejected_with_the_field_named() {
    let ok = JointLimits {
        vmax: vec![1.0, 1.0],
        amax: vec![1.0, 1.0],
    };
    let o = TimingOptions::default();
    let w2 = vec![vec![0.0, 0.0], vec![1.0, 1.0]];
    let e = time_waypoints(&w2[..1], &ok, &o).unwrap_err();
    assert_eq!(e, TimingError::TooFewWaypoints { got: 1 });
    assert!(e.to_string().contains("waypoints"));
    let e = time_waypoints(&[vec![0.0, 0.0], vec![1.0]], &ok, &o).unwrap_err();
    assert!(e.to_string().starts_with("waypoints[1]"), "{e}");
    let e = time_waypoints(&[vec![0.0, f64::NAN], vec![1.0, 1.0]], &ok, &o).unwrap_err();
    assert!(e.to_string().starts_with("waypoints[0][1]"), "{e}");
    for (vmax, amax, field) in [
        (vec![1.0], vec![1.0, 1.0], "vmax"),
        (vec![1.0, 0.0], vec![1.0, 1.0], "vmax[1]"),
        (vec![1.0, 1.0], vec![-1.0, 1.0], "amax[0]"),
        (vec![1.0, 1.0], vec![1.0, f64::NAN], "amax[1]"),
        (vec![f64::INFINITY, 1.0], vec![1.0, 1.0], "vmax[0]"),
    ] {
        let e = time_waypoints(&w2, &JointLimits { vmax, amax }, &o).unwrap_err();
        assert!(e.to_string().starts_with(field), "{e} should name {field}");
    }
    let e = time_waypoints(&[vec![0.5, 0.5], vec![0.5, 0.5]], &ok, &o).unwrap_err();
    assert_eq!(e, TimingError::ZeroLengthPath);
    let e = time_waypoints(
        &w2,
        &ok,
        &TimingOptions {
            dt: 0.0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(e, TimingError::BadOption(_)));
    // Tiny limits: the duration would need too many samples, an error rather than an OOM.
    let tiny = JointLimits {
        vmax: vec![1e-9, 1e-9],
        amax: vec![1.0, 1.0],
    };
    assert!(matches!(
        time_waypoints(&w2, &tiny, &o).unwrap_err(),
        TimingError::TooManySamples { .. }
    ));
}

#[test]
fn duplicated_consecutive_waypoints_are_merged() {
    let limits = JointLimits {
        vmax: vec![1.0, 2.0],
        amax: vec![3.0, 3.0],
    };
    let w = vec![vec![0.0, 0.0], vec![0.5, 0.3], vec![1.0, -0.2]];
    let mut dup = w.clone();
    dup.insert(1, w[1].clone());
    dup.insert(0, w[0].clone());
    dup.push(w[2].clone());
    let a = time_waypoints(&w, &limits, &TimingOptions::default()).unwrap();
    let b = time_waypoints(&dup, &limits, &TimingOptions::default()).unwrap();
    assert_eq!(b.path.merged_duplicates(), 3);
    assert_eq!(a.duration, b.duration);
    assert_eq!(a.sample().q, b.sample().q);
}
