//! Limits of the timed path: the sampled joint velocities and accelerations and the TCP speed
//! of process segments against their limits (with the 1.0005 sampling tolerance).

use super::report::{Problem, Violation};
use crate::plan::{ArmKinematics, Plan};
use crate::timing::{JointLimits, Samples};
use nalgebra::Isometry3;

/// Relative tolerance of sampled values over their limits.
pub const SAMPLED_TOLERANCE: f64 = 1.0005;

/// Check the 500 Hz samples; `sample_times` are the times of the plan's samples, used to find
/// which plan segment a servo sample is in.
pub fn check_timed(
    plan: &Plan,
    arm: &ArmKinematics,
    t_flange_tcp: &Isometry3<f64>,
    samples: &Samples,
    sample_times: &[f64],
    limits: &JointLimits,
) -> Vec<Violation> {
    let mut out = Vec::new();
    let seg_of = |t: f64| -> (usize, usize) {
        let i = sample_times.partition_point(|&x| x <= t).saturating_sub(1);
        let i = i.min(plan.samples.len().saturating_sub(1));
        (plan.samples.get(i).map_or(0, |s| s.step), i)
    };
    let mut push = |k: usize, quantity: String, value: f64, limit: f64| {
        let t = k as f64 * samples.dt;
        let (step, sample) = seg_of(t);
        out.push(Violation {
            step,
            sample,
            time: Some(t),
            problem: Problem::TimingLimit {
                quantity: quantity.clone(),
                value,
                limit,
            },
            message: format!(
                "{quantity} = {value:.4} exceeds its limit {limit:.4} at t = {t:.3} s"
            ),
        });
    };
    let names = &arm.chain.joint_names;
    #[allow(clippy::needless_range_loop)]
    'joints: for j in 0..limits.vmax.len() {
        for k in 0..samples.q.len() {
            if samples.qd[k][j].abs() > limits.vmax[j] * SAMPLED_TOLERANCE {
                push(
                    k,
                    format!("velocity of {}", names[j]),
                    samples.qd[k][j].abs(),
                    limits.vmax[j],
                );
                continue 'joints;
            }
            if samples.qdd[k][j].abs() > limits.amax[j] * SAMPLED_TOLERANCE {
                push(
                    k,
                    format!("acceleration of {}", names[j]),
                    samples.qdd[k][j].abs(),
                    limits.amax[j],
                );
                continue 'joints;
            }
        }
    }
    // TCP speed: |J_tcp · q̇| at every servo sample inside a segment with a TCP speed.
    for seg in &plan.segments {
        let Some(v) = seg.tcp_speed else { continue };
        let (t0, t1) = (sample_times[seg.first], sample_times[seg.last]);
        let k0 = (t0 / samples.dt).ceil() as usize;
        let k1 = ((t1 / samples.dt).floor() as usize).min(samples.q.len().saturating_sub(1));
        for k in k0..=k1 {
            let speed =
                crate::plan::tcp_velocity(arm, t_flange_tcp, &samples.q[k], &samples.qd[k]).norm();
            if speed > v * SAMPLED_TOLERANCE {
                push(k, format!("TCP speed of step {}", seg.step), speed, v);
                break;
            }
        }
    }
    out
}
