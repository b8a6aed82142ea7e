//! Interpolation and IK along a program's motions.
//!
//! A `movel`/`movep` segment is cut so that consecutive TCP poses are at most `linear_step`
//! apart and turn at most `angular_step` (position linear, orientation slerp, both of the TCP);
//! each sample is solved on the arm configuration (shoulder, elbow and wrist branch) the segment
//! starts in, so the arm never changes configuration inside a Cartesian move: a sample that the
//! start branch cannot reach is reported, never silently replaced by another branch. Each
//! solution is unwrapped by whole turns to the copy nearest the previous sample (the seed).
//! A `movej` is linear in joint space (a pose target takes the IK solution nearest the previous
//! joints), cut so that no joint moves more than `joint_step` between samples.
//!
//! For a UR arm (analytic IK) the configuration is the sign of three indicators that also
//! measure the distance to the three singularities: `shoulder` = the wrist centre's offset from
//! the plane of joints 1 and 2 (m), `elbow` = sin θ3, `wrist` = sin θ5. Singular samples are
//! found by the manipulability `sqrt(det(J Jᵀ))` of the flange Jacobian falling below a
//! threshold and named after the indicator nearest zero. Other arms use the damped-least-squares
//! IK seeded with the previous joints and the same manipulability test.

use super::{Event, EventKind, Plan, Sample, Segment};
use crate::program::MoveKind;
use crate::robot::{Chain, NumericIk, NumericIkOptions, Robot, RobotError, UrIk};
use crate::transform::{BaseMove, BaseStep, BaseTarget};
use crate::validate::report::{Problem, SingularityKind, Violation};
use nalgebra::{Isometry3, Matrix6xX, Translation3, UnitQuaternion};
use rayon::prelude::*;
use std::f64::consts::TAU;

/// Interpolation and IK settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Largest TCP translation between samples of a Cartesian move (m).
    pub linear_step: f64,
    /// Largest TCP rotation between samples of a Cartesian move (rad).
    pub angular_step: f64,
    /// Largest joint motion between samples of a `movej` (rad).
    pub joint_step: f64,
    /// Samples of Cartesian moves with `sqrt(det(J Jᵀ))` below this are singular.
    pub manipulability_threshold: f64,
    /// A joint moving more than this between two samples of a Cartesian move is a
    /// configuration change (the path crosses a singularity or leaves the branch).
    pub max_joint_step: f64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            linear_step: 0.001,
            angular_step: 0.5f64.to_radians(),
            joint_step: 0.5f64.to_radians(),
            manipulability_threshold: 0.002,
            max_joint_step: 0.1,
        }
    }
}

/// A UR arm configuration: +1/−1 per indicator (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Branch {
    pub shoulder: i8,
    pub elbow: i8,
    pub wrist: i8,
}

impl std::fmt::Display for Branch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = |v: i8| if v > 0 { '+' } else { '-' };
        write!(
            f,
            "shoulder {}, elbow {}, wrist {}",
            s(self.shoulder),
            s(self.elbow),
            s(self.wrist)
        )
    }
}

fn sgn(v: f64) -> i8 {
    if v >= 0.0 {
        1
    } else {
        -1
    }
}

/// The arm: the chain from the base frame to the flange and its IK.
pub struct ArmKinematics {
    pub chain: Chain,
    /// The analytic solver when the chain has the UR structure.
    pub ur: Option<UrIk>,
}

/// Why planning could not start (problems along the path are [`Violation`]s instead).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("the first motion (step {step}) is a {kind}: start with a movej or give start_joints, so the arm configuration is known")]
    NoStart { step: usize, kind: &'static str },
    #[error("{what}: expected {expected} joint values ({names}), got {got}")]
    JointCount {
        what: String,
        expected: usize,
        got: usize,
        names: String,
    },
    #[error("{what}: joint {joint} is not finite ({value})")]
    NotFinite {
        what: String,
        joint: usize,
        value: f64,
    },
}

enum Solve {
    Ok(Vec<f64>),
    Unreachable,
    OtherBranch,
}

impl ArmKinematics {
    /// The chain `base → flange` of `robot`; analytic IK when it is a UR arm (with `family`, the
    /// named model's lengths are checked), damped least squares otherwise.
    pub fn new(
        robot: &Robot,
        base: &str,
        flange: &str,
        family: Option<&str>,
    ) -> Result<ArmKinematics, RobotError> {
        let chain = robot.chain(base, flange)?;
        let ur = match UrIk::from_chain(&chain, family) {
            Ok(ik) => Some(ik),
            Err(e) if family.is_some() => return Err(e),
            Err(_) => None,
        };
        Ok(ArmKinematics { chain, ur })
    }

    pub fn dof(&self) -> usize {
        self.chain.dof()
    }

    /// `T_base_flange(q)`.
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        self.chain.fk(q)
    }

    /// `sqrt(det(J Jᵀ))` of the flange Jacobian (for 6 joints: |det J|).
    pub fn manipulability(&self, q: &[f64]) -> f64 {
        let mut j = Matrix6xX::zeros(self.dof());
        self.chain.fk_jacobian_into(q, &mut j);
        let jjt = &j * j.transpose();
        jjt.determinant().max(0.0).sqrt()
    }

    /// UR only: the singularity indicators `[shoulder (m), elbow, wrist]` at `q`.
    pub fn indicators(&self, q: &[f64]) -> Option<[f64; 3]> {
        let ur = self.ur.as_ref()?;
        let theta: [f64; 6] = std::array::from_fn(|i| ur.sign[i] * q[i] + ur.offset[i]);
        let t06 = ur.params.fk_dh(&theta);
        let z6 = t06.rotation * nalgebra::Vector3::z();
        let p5 = t06.translation.vector - z6 * ur.params.d6;
        let (s1, c1) = theta[0].sin_cos();
        Some([p5.x * c1 + p5.y * s1, theta[2].sin(), theta[4].sin()])
    }

    /// UR only: the arm configuration at `q`.
    pub fn branch(&self, q: &[f64]) -> Option<Branch> {
        self.indicators(q).map(|[s, e, w]| Branch {
            shoulder: sgn(s),
            elbow: sgn(e),
            wrist: sgn(w),
        })
    }

    /// Name the singularity nearest at `q` (UR), with the shoulder offset scaled by the arm's
    /// reach so the three indicators compare.
    pub fn singularity_kind(&self, q: &[f64]) -> SingularityKind {
        match (self.indicators(q), self.ur.as_ref()) {
            (Some([s, e, w]), Some(ur)) => {
                let reach = ur.params.a2.abs() + ur.params.a3.abs();
                let v = [(s / reach).abs(), e.abs(), w.abs()];
                let k = (0..3).min_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap_or(2);
                [
                    SingularityKind::Shoulder,
                    SingularityKind::Elbow,
                    SingularityKind::Wrist,
                ][k]
            }
            _ => SingularityKind::Unclassified,
        }
    }

    fn unwrap_near(&self, q: &mut [f64], prev: &[f64]) {
        for (v, p) in q.iter_mut().zip(prev) {
            *v += ((*p - *v) / TAU).round() * TAU;
        }
    }

    /// The solution on `branch` (UR) or from the seed `prev` (numeric), unwrapped near `prev`.
    fn solve_on_branch(
        &self,
        t_base_flange: &Isometry3<f64>,
        branch: Option<Branch>,
        prev: &[f64],
    ) -> Solve {
        match &self.ur {
            Some(ur) => {
                let mut out = [[0.0; 6]; 8];
                let n = ur.solve_into_q6(t_base_flange, prev[5], &mut out);
                if n == 0 {
                    return Solve::Unreachable;
                }
                let mut best: Option<(f64, Vec<f64>)> = None;
                for s in &out[..n] {
                    let mut q = s.to_vec();
                    if let Some(b) = branch {
                        if self.branch(&q) != Some(b) {
                            continue;
                        }
                    }
                    self.unwrap_near(&mut q, prev);
                    let d = q
                        .iter()
                        .zip(prev)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                        best = Some((d, q));
                    }
                }
                match best {
                    Some((_, q)) => Solve::Ok(q),
                    None => Solve::OtherBranch,
                }
            }
            None => {
                let ik = NumericIk::new(&self.chain, NumericIkOptions::default());
                match ik.solve(t_base_flange, Some(prev)) {
                    Ok(Some(s)) => {
                        let mut q = s.q;
                        self.unwrap_near(&mut q, prev);
                        Solve::Ok(q)
                    }
                    _ => Solve::Unreachable,
                }
            }
        }
    }

    /// The solution nearest `prev` on any branch, preferring solutions within the limits.
    fn solve_nearest(&self, t_base_flange: &Isometry3<f64>, prev: &[f64]) -> Option<Vec<f64>> {
        match &self.ur {
            Some(ur) => {
                let mut out = [[0.0; 6]; 8];
                let n = ur.solve_into_q6(t_base_flange, prev[5], &mut out);
                out[..n]
                    .iter()
                    .map(|s| {
                        let mut q = s.to_vec();
                        self.unwrap_near(&mut q, prev);
                        self.shift_into_limits(&mut q);
                        let inside = self.chain.within_limits(&q, 1e-9);
                        let d: f64 = q.iter().zip(prev).map(|(a, b)| (a - b).powi(2)).sum();
                        (!inside, d, q)
                    })
                    .min_by(|a, b| {
                        (a.0, a.1)
                            .partial_cmp(&(b.0, b.1))
                            .unwrap_or(std::cmp::Ordering::Equal)
                    })
                    .map(|(_, _, q)| q)
            }
            None => match self.solve_on_branch(t_base_flange, None, prev) {
                Solve::Ok(q) => Some(q),
                _ => None,
            },
        }
    }

    /// Shift values outside their limits by whole turns into them where that is possible.
    fn shift_into_limits(&self, q: &mut [f64]) {
        for (v, &(lo, hi)) in q.iter_mut().zip(&self.chain.limits) {
            for k in [-1.0, 1.0, -2.0, 2.0] {
                if *v >= lo && *v <= hi {
                    break;
                }
                let c = *v + k * TAU;
                if c >= lo && c <= hi {
                    *v = c;
                }
            }
        }
    }

    fn limit_violation(&self, q: &[f64]) -> Option<(usize, f64, f64, f64)> {
        q.iter()
            .zip(&self.chain.limits)
            .enumerate()
            .find(|(_, (&v, &(lo, hi)))| v < lo - 1e-9 || v > hi + 1e-9)
            .map(|(j, (&v, &(lo, hi)))| (j, v, lo, hi))
    }
}

/// Number of samples for a motion that needs `ratio` steps: `ceil(ratio)` within 1e-9.
fn steps_for(ratio: f64) -> usize {
    if ratio <= 1e-9 {
        0
    } else {
        (ratio - 1e-9).ceil().max(1.0) as usize
    }
}

fn check_joints(arm: &ArmKinematics, what: String, q: &[f64]) -> Result<(), PlanError> {
    if q.len() != arm.dof() {
        return Err(PlanError::JointCount {
            what,
            expected: arm.dof(),
            got: q.len(),
            names: arm.chain.joint_names.join(", "),
        });
    }
    if let Some(j) = q.iter().position(|v| !v.is_finite()) {
        return Err(PlanError::NotFinite {
            what,
            joint: j,
            value: q[j],
        });
    }
    Ok(())
}

fn violation(step: usize, sample: usize, problem: Problem, message: String) -> Violation {
    Violation {
        step,
        sample,
        time: None,
        problem,
        message,
    }
}

/// Interpolate and solve the program `steps` (in the base frame, see
/// [`crate::transform::to_base`]) for the arm carrying a tool with `T_flange_tcp`; `start` is
/// the configuration before the first motion.
pub fn plan(
    arm: &ArmKinematics,
    steps: &[BaseStep],
    t_flange_tcp: &Isometry3<f64>,
    start: Option<&[f64]>,
    options: &PlanOptions,
) -> Result<Plan, PlanError> {
    let mut out = Plan::default();
    let first_move = steps.iter().find_map(|s| match s {
        BaseStep::Move(m) => Some(m),
        _ => None,
    });
    let Some(first) = first_move else {
        return Ok(out);
    };
    let tcp_of = |q: &[f64]| arm.fk(q) * t_flange_tcp;
    // The start configuration.
    let q0: Vec<f64> = match (start, &first.target, first.kind) {
        (Some(q), _, _) => {
            check_joints(arm, "start_joints".into(), q)?;
            q.to_vec()
        }
        (None, BaseTarget::Joints(q), MoveKind::J) => {
            check_joints(arm, format!("steps[{}].joints", first.step), q)?;
            q.clone()
        }
        (None, BaseTarget::Pose { t_base_flange, .. }, MoveKind::J) => {
            let mid: Vec<f64> = vec![0.0; arm.dof()];
            match arm.solve_nearest(t_base_flange, &mid) {
                Some(q) => q,
                None => {
                    out.violations.push(violation(
                        first.step,
                        0,
                        Problem::Unreachable,
                        format!("step {}: movej target pose is out of reach", first.step),
                    ));
                    return Ok(out);
                }
            }
        }
        (None, _, kind) => {
            return Err(PlanError::NoStart {
                step: first.step,
                kind: kind.name(),
            })
        }
    };
    out.samples.push(Sample {
        step: first.step,
        t_base_tcp: tcp_of(&q0),
        q: q0,
    });
    for s in steps {
        let last = out.samples.len() - 1;
        match s {
            BaseStep::SetDigitalOut { step, pin, value } => out.events.push(Event {
                step: *step,
                sample: last,
                kind: EventKind::SetDigitalOut {
                    pin: *pin,
                    value: *value,
                },
            }),
            BaseStep::Dwell { step, seconds } => out.events.push(Event {
                step: *step,
                sample: last,
                kind: EventKind::Dwell { seconds: *seconds },
            }),
            BaseStep::Move(m) => {
                let ok = match m.kind {
                    MoveKind::J => joint_move(arm, m, t_flange_tcp, options, &mut out)?,
                    MoveKind::L | MoveKind::P => {
                        cartesian_move(arm, m, t_flange_tcp, options, &mut out)
                    }
                };
                if !ok {
                    // The path cannot go on from an unreachable sample.
                    return Ok(out);
                }
            }
        }
    }
    Ok(out)
}

fn joint_move(
    arm: &ArmKinematics,
    m: &BaseMove,
    t_flange_tcp: &Isometry3<f64>,
    options: &PlanOptions,
    out: &mut Plan,
) -> Result<bool, PlanError> {
    let first = out.samples.len() - 1;
    let prev = out.samples[first].q.clone();
    let target = match &m.target {
        BaseTarget::Joints(q) => {
            check_joints(arm, format!("steps[{}].joints", m.step), q)?;
            q.clone()
        }
        BaseTarget::Pose { t_base_flange, .. } => match arm.solve_nearest(t_base_flange, &prev) {
            Some(q) => q,
            None => {
                out.violations.push(violation(
                    m.step,
                    first,
                    Problem::Unreachable,
                    format!("step {} (movej): the target pose is out of reach", m.step),
                ));
                return Ok(false);
            }
        },
    };
    let dmax = target
        .iter()
        .zip(&prev)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // Whole steps, with a little slack so 0.1 / 0.01 is 10 and not 11; none for no motion.
    let n = steps_for(dmax / options.joint_step);
    for k in 1..=n {
        let f = k as f64 / n as f64;
        let q: Vec<f64> = prev
            .iter()
            .zip(&target)
            .map(|(a, b)| a + (b - a) * f)
            .collect();
        let idx = out.samples.len();
        if let Some((j, v, lo, hi)) = arm.limit_violation(&q) {
            limit(arm, m.step, idx, j, v, lo, hi, out);
        }
        out.samples.push(Sample {
            step: m.step,
            t_base_tcp: arm.fk(&q) * t_flange_tcp,
            q,
        });
    }
    out.segments.push(Segment {
        step: m.step,
        kind: m.kind,
        first,
        last: out.samples.len() - 1,
        tcp_speed: None,
    });
    Ok(true)
}

#[allow(clippy::too_many_arguments)]
fn limit(
    arm: &ArmKinematics,
    step: usize,
    sample: usize,
    j: usize,
    v: f64,
    lo: f64,
    hi: f64,
    out: &mut Plan,
) {
    // One report per joint and segment is enough to say where it starts.
    let name = arm.chain.joint_names[j].clone();
    if out.violations.iter().any(|x| {
        x.step == step && matches!(&x.problem, Problem::JointLimit { joint, .. } if *joint == name)
    }) {
        return;
    }
    out.violations.push(violation(
        step,
        sample,
        Problem::JointLimit {
            joint: name.clone(),
            value: v,
            lower: lo,
            upper: hi,
        },
        format!("step {step}: joint {name} = {v:.4} rad is outside its limits [{lo:.4}, {hi:.4}]"),
    ));
}

fn cartesian_move(
    arm: &ArmKinematics,
    m: &BaseMove,
    t_flange_tcp: &Isometry3<f64>,
    options: &PlanOptions,
    out: &mut Plan,
) -> bool {
    let first = out.samples.len() - 1;
    let prev = out.samples[first].q.clone();
    let a = out.samples[first].t_base_tcp;
    let BaseTarget::Pose { t_base_tcp: b, .. } = m.target.clone() else {
        // A joint target of a Cartesian move: its pose is the FK of the joints.
        let BaseTarget::Joints(q) = &m.target else {
            unreachable!()
        };
        if check_joints(arm, String::new(), q).is_err() {
            out.violations.push(violation(
                m.step,
                first,
                Problem::Unreachable,
                format!(
                    "step {}: joint target has the wrong length or is not finite",
                    m.step
                ),
            ));
            return false;
        }
        let t = arm.fk(q) * t_flange_tcp;
        let mm = BaseMove {
            target: BaseTarget::Pose {
                t_base_tcp: t,
                t_base_flange: arm.fk(q),
            },
            ..m.clone()
        };
        return cartesian_move(arm, &mm, t_flange_tcp, options, out);
    };
    let t_tcp_flange = t_flange_tcp.inverse();
    let dist = (b.translation.vector - a.translation.vector).norm();
    let ang = a.rotation.angle_to(&b.rotation);
    let n = steps_for((dist / options.linear_step).max(ang / options.angular_step));
    // The configuration of the segment: that of its start, unless the start is exactly
    // singular (an indicator at zero has no sign); then that of the nearest first solution.
    let mut branch = arm.branch(&prev);
    if let Some(ind) = arm.indicators(&prev) {
        if ind.iter().any(|v| v.abs() < 1e-9) {
            branch = None;
        }
    }
    let pose_at = |k: usize| -> Isometry3<f64> {
        let f = k as f64 / n as f64;
        let t = a.translation.vector.lerp(&b.translation.vector, f);
        let r: UnitQuaternion<f64> = a
            .rotation
            .try_slerp(&b.rotation, f, 1e-12)
            .unwrap_or(b.rotation);
        Isometry3::from_parts(Translation3::from(t), r)
    };
    if branch.is_none() && arm.ur.is_some() && n > 0 {
        if let Solve::Ok(q) = arm.solve_on_branch(&(pose_at(1) * t_tcp_flange), None, &prev) {
            branch = arm.branch(&q);
        }
    }
    let solved: Vec<(Isometry3<f64>, Solve)> = (1..=n)
        .into_par_iter()
        .map(|k| {
            let tcp = pose_at(k);
            let s = arm.solve_on_branch(&(tcp * t_tcp_flange), branch, &prev);
            (tcp, s)
        })
        .collect();
    let mut q_prev = prev;
    for (k, (tcp, s)) in solved.into_iter().enumerate() {
        let idx = out.samples.len();
        let mut q = match s {
            Solve::Ok(q) => q,
            Solve::Unreachable => {
                out.violations.push(violation(
                    m.step,
                    idx,
                    Problem::Unreachable,
                    format!(
                        "step {} ({}): sample {} of {} at TCP [{:.4}, {:.4}, {:.4}] m is out of reach",
                        m.step,
                        m.kind.name(),
                        k + 1,
                        n,
                        tcp.translation.x,
                        tcp.translation.y,
                        tcp.translation.z
                    ),
                ));
                return false;
            }
            Solve::OtherBranch => {
                out.violations.push(violation(
                    m.step,
                    idx,
                    Problem::BranchFlip,
                    format!(
                        "step {} ({}): sample {} of {} is reachable only in another arm configuration than the segment's ({})",
                        m.step,
                        m.kind.name(),
                        k + 1,
                        n,
                        branch.map_or("numeric".into(), |b| b.to_string())
                    ),
                ));
                return false;
            }
        };
        arm.unwrap_near(&mut q, &q_prev);
        let jump = q
            .iter()
            .zip(&q_prev)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if jump > options.max_joint_step {
            out.violations.push(violation(
                m.step,
                idx,
                Problem::BranchFlip,
                format!(
                    "step {} ({}): joints jump by {jump:.3} rad between samples {} and {} (configuration change)",
                    m.step,
                    m.kind.name(),
                    idx - 1,
                    idx
                ),
            ));
        }
        if let Some((j, v, lo, hi)) = arm.limit_violation(&q) {
            limit(arm, m.step, idx, j, v, lo, hi, out);
        }
        q_prev = q.clone();
        out.samples.push(Sample {
            step: m.step,
            q,
            t_base_tcp: tcp,
        });
    }
    // Singularities: the manipulability of every sample of the segment.
    let last = out.samples.len() - 1;
    let w: Vec<f64> = out.samples[first..=last]
        .par_iter()
        .map(|s| arm.manipulability(&s.q))
        .collect();
    if let Some(k) = (0..w.len()).find(|&k| w[k] < options.manipulability_threshold) {
        let idx = first + k;
        let kind = arm.singularity_kind(&out.samples[idx].q);
        out.violations.push(violation(
            m.step,
            idx,
            Problem::Singularity {
                singularity: kind,
                manipulability: w[k],
                threshold: options.manipulability_threshold,
            },
            format!(
                "step {} ({}): {} singularity at sample {idx}: manipulability {:.2e} < {:.2e}",
                m.step,
                m.kind.name(),
                kind.name(),
                w[k],
                options.manipulability_threshold
            ),
        ));
    }
    out.segments.push(Segment {
        step: m.step,
        kind: m.kind,
        first,
        last,
        tcp_speed: m
            .speed
            .filter(|_| m.kind == MoveKind::P || m.kind == MoveKind::L),
    });
    true
}
