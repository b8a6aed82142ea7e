//! Time parameterization of a planned path: the cubic spline through its samples, timed by
//! TOPP-RA ([`crate::timing`]) under the joint limits and, on process (`movep`) and `movel`
//! segments with a speed, the TCP speed as a velocity constraint along the path:
//! `|J_v,tcp(q) · q'(s)| · ṡ ≤ v` with `J_v,tcp` the linear rows of the Jacobian moved from
//! the flange to the TCP.

use super::{ArmKinematics, Plan};
use crate::timing::{
    parameterize, JointLimits, JointSpline, PathVelocityConstraint, TimedPath, TimingError,
    TimingOptions,
};
use nalgebra::{Isometry3, Matrix6xX, Vector3};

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

/// The timed plan: the TOPP-RA result and the time of every plan sample.
pub struct TimedPlan {
    pub timed: TimedPath,
    pub sample_times: Vec<f64>,
}

/// Time `plan` under `limits` and the TCP speeds of its segments.
pub fn time_plan(
    plan: &Plan,
    arm: &ArmKinematics,
    t_flange_tcp: &Isometry3<f64>,
    limits: &JointLimits,
    options: &TimingOptions,
) -> Result<TimedPlan, TimingError> {
    // Unique consecutive samples (the spline merges duplicates; keep the index map).
    let mut waypoints: Vec<Vec<f64>> = Vec::with_capacity(plan.samples.len());
    let mut knot_of = Vec::with_capacity(plan.samples.len());
    for s in &plan.samples {
        let dup = waypoints.last().is_some_and(|w: &Vec<f64>| {
            w.iter()
                .zip(&s.q)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
                <= crate::timing::DUPLICATE_TOLERANCE
        });
        if !dup {
            waypoints.push(s.q.clone());
        }
        knot_of.push(waypoints.len().saturating_sub(1));
    }
    let path = JointSpline::through(&waypoints)?;
    let knots = path.knots().to_vec();
    if knots.len() != waypoints.len() {
        return Err(TimingError::BadOption(format!(
            "the spline kept {} of {} waypoints",
            knots.len(),
            waypoints.len()
        )));
    }
    let ranges: Vec<(f64, f64, f64)> = plan
        .segments
        .iter()
        .filter_map(|seg| {
            seg.tcp_speed
                .map(|v| (knots[knot_of[seg.first]], knots[knot_of[seg.last]], v))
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
    let timed = parameterize(path, limits, &extra, options)?;
    // Time at each knot: knots are grid points.
    let sample_times = knot_of
        .iter()
        .map(|&k| {
            let s = knots[k];
            let g = timed
                .grid
                .partition_point(|&x| x < s - 1e-12)
                .min(timed.grid.len() - 1);
            timed.times[g]
        })
        .collect();
    Ok(TimedPlan {
        timed,
        sample_times,
    })
}
