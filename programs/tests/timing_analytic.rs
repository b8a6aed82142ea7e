//! Time parameterization against closed-form answers: straight joint-space moves are the
//! classic rest-to-rest trapezoid (or triangle) of the limiting joint.

use programs::timing::{
    parameterize, time_waypoints, JointLimits, JointSpline, PathVelocityConstraint, TimingOptions,
};

/// Rest-to-rest time-optimal duration of a distance `d` under speed `v` and acceleration `a`.
fn trapezoid(d: f64, v: f64, a: f64) -> f64 {
    if d * a <= v * v {
        2.0 * (d / a).sqrt()
    } else {
        d / v + v / a
    }
}

/// Finite differences exactly as a streaming client sees them: the robot rests at the first
/// sample before the stream and at the last one after it.
fn client_ratios(q: &[Vec<f64>], dt: f64, vmax: &[f64], amax: &[f64]) -> (f64, f64) {
    let n = q.len();
    let at = |k: isize| -> &Vec<f64> { &q[k.clamp(0, n as isize - 1) as usize] };
    let (mut rv, mut ra) = (0.0f64, 0.0f64);
    for k in -1..=(n as isize) {
        for j in 0..vmax.len() {
            let v = (at(k + 1)[j] - at(k)[j]) / dt;
            let a = (at(k + 1)[j] - 2.0 * at(k)[j] + at(k - 1)[j]) / (dt * dt);
            rv = rv.max(v.abs() / vmax[j]);
            ra = ra.max(a.abs() / amax[j]);
        }
    }
    (rv, ra)
}

#[test]
fn single_joint_trapezoid_and_triangle() {
    for &(d, v, a) in &[
        (2.0, 1.0, 2.0),
        (1.0, 3.25, 1.0),
        (0.3, 2.0, 5.0),
        (3.0, 0.5, 10.0),
    ] {
        let limits = JointLimits {
            vmax: vec![v],
            amax: vec![a],
        };
        let opts = TimingOptions {
            grid_segments: 4000,
            ..Default::default()
        };
        let timed = time_waypoints(&[vec![0.1], vec![0.1 + d]], &limits, &opts).unwrap();
        let exact = trapezoid(d, v, a);
        let rel = (timed.duration - exact) / exact;
        // Discretization (O(grid step)) plus rounding up to a whole 2 ms period.
        assert!(
            rel > -1e-6,
            "d={d} v={v} a={a}: {} faster than the optimum {exact}",
            timed.duration
        );
        assert!(
            rel < 1e-4 + 0.002 / exact,
            "d={d} v={v} a={a}: {} vs exact {exact}",
            timed.duration
        );
        let s = timed.sample();
        let (rv, ra) = client_ratios(&s.q, s.dt, &limits.vmax, &limits.amax);
        assert!(rv <= 1.0005 && ra <= 1.0005, "rv={rv} ra={ra}");
        // Bang-bang: the fastest joint actually reaches its speed limit when it can.
        if d * a > v * v * 1.05 {
            assert!(rv > 0.995, "cruise speed not reached: {rv}");
        }
    }
}

#[test]
fn straight_line_is_exact_and_curved_path_converges_with_the_grid() {
    // A straight line has q'' = 0: the discretized problem holds the exact optimum (the grid
    // only has to resolve the switch points), so the error is at the sampling-period level.
    let limits = JointLimits {
        vmax: vec![1.0],
        amax: vec![2.0],
    };
    let exact = trapezoid(2.0, 1.0, 2.0);
    for segs in [400, 1600] {
        let opts = TimingOptions {
            grid_segments: segs,
            dt: 1e-6,
            ..Default::default()
        };
        let timed = time_waypoints(&[vec![0.0], vec![2.0]], &limits, &opts).unwrap();
        assert!(
            (timed.duration - exact).abs() < 1e-5,
            "grid {segs}: {} vs {exact}",
            timed.duration
        );
    }
    // A curved path: first-order convergence towards a very fine grid.
    let w = vec![
        vec![0.0, 0.0],
        vec![1.0, 0.8],
        vec![2.0, -0.4],
        vec![2.5, 0.5],
    ];
    let limits = JointLimits {
        vmax: vec![1.0, 1.2],
        amax: vec![2.0, 3.0],
    };
    let fine = time_waypoints(
        &w,
        &limits,
        &TimingOptions {
            grid_segments: 51200,
            dt: 1e-6,
            ..Default::default()
        },
    )
    .unwrap()
    .duration;
    let mut last = f64::INFINITY;
    for segs in [100, 400, 1600, 6400] {
        let opts = TimingOptions {
            grid_segments: segs,
            dt: 1e-6,
            ..Default::default()
        };
        let err = (time_waypoints(&w, &limits, &opts).unwrap().duration - fine).abs();
        assert!(err < last, "grid {segs}: err {err} (previous {last})");
        last = err;
    }
    assert!(last / fine < 1e-3, "grid 6400 still {last} s off");
}

#[test]
fn multi_joint_straight_line_is_limited_by_the_slowest_joint() {
    // Collinear, evenly spaced waypoints: the natural chord-length spline of collinear points
    // is the straight line itself, so the optimum is the trapezoid in the line coordinate.
    let dir = [0.6, -0.3, 0.2, 0.0, 1.0, -0.5];
    let len = dir.iter().map(|d| d * d).sum::<f64>().sqrt();
    let q0 = [0.1, -1.2, 0.8, 0.0, 0.3, 2.0];
    let waypoints: Vec<Vec<f64>> = (0..3)
        .map(|k| (0..6).map(|j| q0[j] + dir[j] * k as f64).collect())
        .collect();
    let vmax = vec![1.0, 1.0, 1.5, 1.0, 1.2, 2.0];
    let amax = vec![3.0, 2.0, 4.0, 1.0, 2.5, 1.0];
    // Along the unit line coordinate r (|dq/dr| = |dir_j| / len): limits in r.
    let vr = (0..6)
        .filter(|&j| dir[j] != 0.0)
        .map(|j| vmax[j] * len / dir[j].abs())
        .fold(f64::INFINITY, f64::min);
    let ar = (0..6)
        .filter(|&j| dir[j] != 0.0)
        .map(|j| amax[j] * len / dir[j].abs())
        .fold(f64::INFINITY, f64::min);
    let exact = trapezoid(2.0 * len, vr, ar);
    let limits = JointLimits { vmax, amax };
    let opts = TimingOptions {
        grid_segments: 4000,
        ..Default::default()
    };
    let timed = time_waypoints(&waypoints, &limits, &opts).unwrap();
    let rel = (timed.duration - exact) / exact;
    assert!(
        rel > -1e-6 && rel < 0.005,
        "duration {} vs exact {exact}",
        timed.duration
    );
    let s = timed.sample();
    // On the line: every sample is q0 + r dir.
    for q in &s.q {
        let r = (q[4] - q0[4]) / dir[4];
        for j in 0..6 {
            assert!((q[j] - (q0[j] + r * dir[j])).abs() < 1e-9);
        }
    }
    let (rv, ra) = client_ratios(&s.q, s.dt, &limits.vmax, &limits.amax);
    assert!(rv <= 1.0005 && ra <= 1.0005, "rv={rv} ra={ra}");
}

#[test]
fn noisy_straight_line_stays_close_to_the_trapezoid() {
    // Waypoints of a straight single-joint-pair move with 1e-4 rad of deterministic "noise": the
    // spline wiggles a little, which may only slow the motion; stated bound: within 3 %.
    let n = 11;
    let mut waypoints = Vec::new();
    for k in 0..n {
        let r = 2.0 * k as f64 / (n - 1) as f64;
        let noise = if k == 0 || k == n - 1 {
            0.0
        } else {
            1e-4 * ((k * 7919) % 13) as f64 / 13.0 - 0.5e-4
        };
        waypoints.push(vec![r + noise, 0.5 * r - noise]);
    }
    let limits = JointLimits {
        vmax: vec![1.0, 1.0],
        amax: vec![2.0, 2.0],
    };
    let timed = time_waypoints(&waypoints, &limits, &TimingOptions::default()).unwrap();
    let exact = trapezoid(2.0, 1.0, 2.0);
    let rel = (timed.duration - exact) / exact;
    assert!(
        rel > -1e-3 && rel < 0.03,
        "duration {} vs noise-free optimum {exact}",
        timed.duration
    );
    let s = timed.sample();
    let (rv, ra) = client_ratios(&s.q, s.dt, &limits.vmax, &limits.amax);
    assert!(rv <= 1.0005 && ra <= 1.0005, "rv={rv} ra={ra}");
}

#[test]
fn extra_velocity_constraint_acts_like_a_lower_speed_limit() {
    // |q'(s)| s_dot <= 0.5 is the joint speed itself: same answer as vmax = 0.5.
    let w = vec![vec![0.0], vec![3.0]];
    let opts = TimingOptions {
        grid_segments: 2000,
        ..Default::default()
    };
    let slow = time_waypoints(
        &w,
        &JointLimits {
            vmax: vec![0.5],
            amax: vec![2.0],
        },
        &opts,
    )
    .unwrap();
    let tcp = |_s: f64, _q: &[f64], dq: &[f64], out: &mut Vec<(f64, f64)>| out.push((dq[0], 0.5));
    let extra: [&dyn PathVelocityConstraint; 1] = [&tcp];
    let limited = parameterize(
        JointSpline::through(&w).unwrap(),
        &JointLimits {
            vmax: vec![1.0],
            amax: vec![2.0],
        },
        &extra,
        &opts,
    )
    .unwrap();
    assert!(
        (limited.duration - slow.duration).abs() <= 0.0021,
        "{} vs {}",
        limited.duration,
        slow.duration
    );
    let s = limited.sample();
    let (rv, _) = client_ratios(&s.q, s.dt, &[0.5], &[2.0]);
    assert!(rv <= 1.0005, "speed ratio to 0.5 rad/s: {rv}");

    // A "process segment" only on the middle third of the path: only that part is slow.
    let mid = |s: f64, _q: &[f64], dq: &[f64], out: &mut Vec<(f64, f64)>| {
        if (1.0..=2.0).contains(&s) {
            out.push((dq[0], 0.2));
        }
    };
    let extra: [&dyn PathVelocityConstraint; 1] = [&mid];
    let seg = parameterize(
        JointSpline::through(&w).unwrap(),
        &JointLimits {
            vmax: vec![1.0],
            amax: vec![2.0],
        },
        &extra,
        &opts,
    )
    .unwrap();
    let samples = seg.sample();
    for (k, q) in samples.q.iter().enumerate() {
        if q[0] > 1.05 && q[0] < 1.95 {
            assert!(
                samples.qd[k][0].abs() <= 0.2 * 1.0005,
                "sample {k} at q={} too fast",
                q[0]
            );
        }
    }
    assert!(
        samples.qd.iter().any(|v| v[0] > 0.9),
        "outside the segment the joint is still fast"
    );
}
