//! Time parameterization of a planned path: the motions between its rest points, each the cubic
//! spline through its samples, timed by TOPP-RA ([`crate::timing`]) under the joint limits and,
//! on process (`movep`) and `movel` segments with a speed, the TCP speed as a velocity constraint along the path:
//! `|J_v,tcp(q) · q'(s)| · ṡ ≤ v` with `J_v,tcp` the linear rows of the Jacobian moved from
//! the flange to the TCP.

use super::trajectory::{periods, Rest, TimedEvent, TimedPiece, Trajectory};
use super::{ArmKinematics, EventKind, Plan};
use crate::timing::{
    parameterize, JointLimits, JointSpline, PathVelocityConstraint, TimedPath, TimingError,
    TimingOptions,
};
use nalgebra::{Isometry3, Matrix6xX, Vector3};
use rayon::prelude::*;

/// Linear TCP velocity (m/s) at joints `q` moving with `qd` (rad/s).
pub fn tcp_velocity(
    arm: &ArmKinematics,
    t_flange_tcp: &Isometry3<f64>,
    q: &[f64],
    qd: &[f64],
) -> Vector3<f64> {
    let mut j = Matrix6xX::zeros(arm.dof());
    let t_base_flange = arm.chain.fk_jacobian_into(q, &mut j);
    let r = t_base_flange.rotation * t_flange_tcp.translation.vector;
    let mut v = Vector3::zeros();
    let mut w = Vector3::zeros();
    for (c, &d) in qd.iter().enumerate() {
        v += Vector3::new(j[(0, c)], j[(1, c)], j[(2, c)]) * d;
        w += Vector3::new(j[(3, c)], j[(4, c)], j[(5, c)]) * d;
    }
    v + w.cross(&r)
}

/// TCP speed limits on ranges of the path parameter `s`.
pub struct TcpSpeedConstraint<'a> {
    pub arm: &'a ArmKinematics,
    pub t_flange_tcp: Isometry3<f64>,
    /// `(s_start, s_end, v_max)`, sorted by `s_start`.
    pub ranges: Vec<(f64, f64, f64)>,
}

impl PathVelocityConstraint for TcpSpeedConstraint<'_> {
    fn bounds(&self, s: f64, q: &[f64], dq_ds: &[f64], out: &mut Vec<(f64, f64)>) {
        const EPS: f64 = 1e-12;
        for &(a, b, v) in &self.ranges {
            if s >= a - EPS && s <= b + EPS {
                let a = tcp_velocity(self.arm, &self.t_flange_tcp, q, dq_ds).norm();
                out.push((a, v));
            }
        }
    }
}

/// The timed plan: the trajectory (motions between rest points and the rests of dwells), the
/// time of every plan sample (at a rest point: when the arm arrives), and the I/O actions and
/// dwells at their times, in time order.
pub struct TimedPlan {
    pub timed: Trajectory,
    pub sample_times: Vec<f64>,
    pub events: Vec<TimedEvent>,
}

/// Time `plan` under `limits` and the TCP speeds of its segments.
///
/// The arm stops at every rest point of the plan ([`Plan::stops`]: the ends and the via points
/// that are not blended), stays there for the dwells at that point, and goes on; each motion
/// between two rest points is the cubic spline through its samples, timed time-optimally and at
/// rest at both ends. Blended corners are inside one motion: the speed does not drop to zero
/// there. `options.grid_segments` is shared out over the motions by their length.
pub fn time_plan(
    plan: &Plan,
    arm: &ArmKinematics,
    t_flange_tcp: &Isometry3<f64>,
    limits: &JointLimits,
    options: &TimingOptions,
) -> Result<TimedPlan, TimingError> {
    let n = plan.samples.len();
    if n < 2 {
        return Err(TimingError::TooFewWaypoints { got: n });
    }
    let dt = options.dt;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(TimingError::BadOption(format!(
            "dt must be finite and > 0, got {dt}"
        )));
    }
    // Rest points: the plan's, with both ends.
    let mut stops: Vec<usize> = plan.stops.iter().copied().filter(|&s| s < n).collect();
    stops.push(0);
    stops.push(n - 1);
    stops.sort_unstable();
    stops.dedup();
    // The motions between consecutive rest points, as unique consecutive waypoints (the spline
    // merges duplicates; keep the index map from samples to knots).
    struct Motion {
        first: usize,
        last: usize,
        waypoints: Vec<Vec<f64>>,
        knot_of: Vec<usize>,
    }
    let motions: Vec<Motion> = stops
        .windows(2)
        .map(|w| {
            let (first, last) = (w[0], w[1]);
            let mut waypoints: Vec<Vec<f64>> = Vec::with_capacity(last - first + 1);
            let mut knot_of = Vec::with_capacity(last - first + 1);
            for s in &plan.samples[first..=last] {
                let dup = waypoints.last().is_some_and(|w: &Vec<f64>| {
                    w.iter()
                        .zip(&s.q)
                        .map(|(a, b)| (a - b).powi(2))
                        .sum::<f64>()
                        .sqrt()
                        <= crate::timing::DUPLICATE_TOLERANCE
                });
                if !dup {
                    waypoints.push(s.q.clone());
                }
                knot_of.push(waypoints.len() - 1);
            }
            Motion {
                first,
                last,
                waypoints,
                knot_of,
            }
        })
        .collect();
    let length = |m: &Motion| -> f64 {
        m.waypoints
            .windows(2)
            .map(|w| {
                w[0].iter()
                    .zip(&w[1])
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .sum()
    };
    let total: f64 = motions.iter().map(length).sum();
    if total <= 0.0
        && plan
            .events
            .iter()
            .all(|e| !matches!(e.kind, EventKind::Dwell { .. }))
    {
        return Err(TimingError::ZeroLengthPath);
    }
    // Time every motion that moves (in parallel: they are independent).
    let timed: Vec<Option<TimedPath>> = motions
        .par_iter()
        .map(|m| -> Result<Option<TimedPath>, TimingError> {
            if m.waypoints.len() < 2 {
                return Ok(None);
            }
            let path = JointSpline::through(&m.waypoints)?;
            let knots = path.knots().to_vec();
            if knots.len() != m.waypoints.len() {
                return Err(TimingError::BadOption(format!(
                    "the spline kept {} of {} waypoints",
                    knots.len(),
                    m.waypoints.len()
                )));
            }
            let ranges: Vec<(f64, f64, f64)> = plan
                .segments
                .iter()
                .filter(|seg| seg.last > m.first && seg.first < m.last)
                .filter_map(|seg| {
                    let a = seg.first.max(m.first) - m.first;
                    let b = seg.last.min(m.last) - m.first;
                    seg.tcp_speed
                        .map(|v| (knots[m.knot_of[a]], knots[m.knot_of[b]], v))
                })
                .collect();
            let c = TcpSpeedConstraint {
                arm,
                t_flange_tcp: *t_flange_tcp,
                ranges,
            };
            let extra: Vec<&dyn PathVelocityConstraint> = if c.ranges.is_empty() {
                vec![]
            } else {
                vec![&c]
            };
            let share = (options.grid_segments as f64 * length(m) / total).round() as usize;
            let opts = TimingOptions {
                grid_segments: share.max(1),
                ..options.clone()
            };
            parameterize(path, limits, &extra, &opts).map(Some)
        })
        .collect::<Result<_, _>>()?;
    // Put them end to end with the rests of the dwells at the rest points.
    let is_stop = |s: usize| stops.binary_search(&s).is_ok();
    let mut timed = timed.into_iter();
    let mut sample_times = vec![0.0; n];
    let mut events = Vec::with_capacity(plan.events.len());
    let mut pieces = Vec::new();
    let mut rests = Vec::new();
    let mut t = 0.0;
    let (mut vr, mut ar) = (0.0f64, 0.0f64);
    for (k, &stop) in stops.iter().enumerate() {
        sample_times[stop] = t;
        for e in plan.events.iter().filter(|e| e.sample == stop) {
            events.push(TimedEvent {
                step: e.step,
                sample: stop,
                time: t,
                tick: super::trajectory::periods(t, dt),
                kind: e.kind.clone(),
            });
            if let EventKind::Dwell { seconds } = e.kind {
                // Whole periods, rounded up; a multiple of the period stays exact.
                let p = (seconds / dt * (1.0 - 1e-9)).ceil().max(0.0);
                if p > 0.0 {
                    rests.push(Rest {
                        step: e.step,
                        sample: stop,
                        start: t,
                        seconds: p * dt,
                    });
                    t += p * dt;
                }
            }
        }
        let (Some(m), Some(tp)) = (motions.get(k), timed.next()) else {
            continue;
        };
        // The rest point's own time is its arrival (set above).
        match tp {
            None => {
                for st in &mut sample_times[m.first + 1..=m.last] {
                    *st = t;
                }
            }
            Some(tp) => {
                let knots = tp.path.knots();
                for (i, &kn) in m.knot_of.iter().enumerate().skip(1) {
                    // Knots are grid points.
                    let g = tp
                        .grid
                        .partition_point(|&x| x < knots[kn] - 1e-12)
                        .min(tp.grid.len() - 1);
                    sample_times[m.first + i] = t + tp.times[g];
                }
                vr = vr.max(tp.max_velocity_ratio);
                ar = ar.max(tp.max_acceleration_ratio);
                let start = t;
                t += tp.duration;
                pieces.push(TimedPiece {
                    timed: tp,
                    first: m.first,
                    last: m.last,
                    start,
                });
            }
        }
    }
    // Actions at blended via points: at the time of their arc sample.
    for e in plan.events.iter().filter(|e| !is_stop(e.sample)) {
        let time = sample_times[e.sample.min(n - 1)];
        events.push(TimedEvent {
            step: e.step,
            sample: e.sample,
            time,
            tick: super::trajectory::periods(time, dt),
            kind: e.kind.clone(),
        });
    }
    events.sort_by(|a, b| a.time.total_cmp(&b.time).then(a.step.cmp(&b.step)));
    let start_q = plan.samples[0].q.clone();
    Ok(TimedPlan {
        timed: Trajectory {
            pieces,
            rests,
            duration: periods(t, dt) as f64 * dt,
            dt,
            max_velocity_ratio: vr,
            max_acceleration_ratio: ar,
            start_q,
        },
        sample_times,
        events,
    })
}
