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
//!
//! A motion with a blend radius is cut short of its target and joined to the next motion by
//! the tangent arc of [`super::blend`]: in TCP position for Cartesian motions (`r` and the
//! distance `d` in metres, the orientation turned along the arc from the cut point's to that of
//! the point `d` into the next motion), in joint space for `movej` (`d` the largest joint-space
//! distance whose arc keeps the TCP within 0.9 `r` of the via point, as the controller
//! emulator does). Arc samples are spaced like the lines (1 mm / 0.5°, or `joint_step`) and
//! solved on the segment's configuration, so they are validated like every other sample.

use super::blend::{blend_distance, corner_shape, joint_blend_distance, CornerArc, CornerShape};
use super::{Blend, Event, EventKind, Plan, Sample, Segment};
use crate::program::MoveKind;
use crate::robot::{Chain, NumericIk, NumericIkOptions, Robot, RobotError, UrIk};
use crate::transform::{BaseMove, BaseStep, BaseTarget};
use crate::validate::report::{Problem, SingularityKind, Violation};
use nalgebra::{DVector, Isometry3, Matrix6xX, Translation3, UnitQuaternion};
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
///
/// Corners: a motion with a blend radius joins the next motion of the same space (Cartesian
/// `movel`/`movep` after one another, or `movej` after `movej`) by a tangent arc ([`blend`]
/// module docs; [`Plan::blends`]). Everywhere else the arm comes to rest ([`Plan::stops`]): at a
/// motion without blend, before a dwell (a dwell needs the arm at rest, so it cancels the blend
/// of the motion before it), between a joint and a Cartesian motion, and at a reversal. An I/O
/// action between two blended motions happens at the arc sample nearest the via point.
///
/// [`blend`]: super::blend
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
    out.stops.push(0);
    let mut planner = Planner {
        arm,
        t_flange_tcp,
        options,
        steps,
        out,
        pending: None,
    };
    for (i, s) in steps.iter().enumerate() {
        let last = planner.out.samples.len() - 1;
        match s {
            BaseStep::SetDigitalOut { step, pin, value } => {
                let kind = EventKind::SetDigitalOut {
                    pin: *pin,
                    value: *value,
                };
                match planner.pending.as_mut() {
                    // Between two blended motions: placed on the arc once it is planned.
                    Some(p) => p.events.push((*step, kind)),
                    None => planner.out.events.push(Event {
                        step: *step,
                        sample: last,
                        kind,
                    }),
                }
            }
            BaseStep::Dwell { step, seconds } => planner.out.events.push(Event {
                step: *step,
                sample: last,
                kind: EventKind::Dwell { seconds: *seconds },
            }),
            BaseStep::Move(m) => {
                let arc = planner.pending.take();
                let ok = match m.kind {
                    MoveKind::J => planner.joint_move(i, m, arc)?,
                    MoveKind::L | MoveKind::P => planner.cartesian_move(i, m, arc),
                };
                if !ok {
                    // The path cannot go on from an unreachable sample.
                    return Ok(planner.out);
                }
                if planner.pending.is_none() && !planner.straight_on(i, m) {
                    if m.blend > 0.0 {
                        if let Some(why) = planner.no_blend_reason(i) {
                            tracing::warn!(
                                "step {}: blend radius {} m not used, the arm stops at the target: {why}",
                                m.step,
                                m.blend
                            );
                        }
                    }
                    let end = planner.out.samples.len() - 1;
                    if planner.out.stops.last() != Some(&end) {
                        planner.out.stops.push(end);
                    }
                }
            }
        }
    }
    let mut out = planner.out;
    let end = out.samples.len() - 1;
    if out.stops.last() != Some(&end) {
        out.stops.push(end);
    }
    Ok(out)
}

/// An arc planned at the end of one motion, waiting for the motion it leads into.
struct PendingArc {
    step_in: usize,
    corner_tcp: Isometry3<f64>,
    distance: f64,
    path: ArcPath,
    /// I/O actions between the two motions: (step, action).
    events: Vec<(usize, EventKind)>,
}

enum ArcPath {
    /// TCP poses of the arc after its start point.
    Poses(Vec<Isometry3<f64>>),
    /// Joint values of the arc after its start point, and the next motion's joint target
    /// (solved once, when the arc was planned).
    Joints { qs: Vec<Vec<f64>>, target: Vec<f64> },
}

impl ArcPath {
    fn len(&self) -> usize {
        match self {
            ArcPath::Poses(p) => p.len(),
            ArcPath::Joints { qs, .. } => qs.len(),
        }
    }
}

struct Planner<'a> {
    arm: &'a ArmKinematics,
    t_flange_tcp: &'a Isometry3<f64>,
    options: &'a PlanOptions,
    steps: &'a [BaseStep],
    out: Plan,
    pending: Option<PendingArc>,
}

/// `a` moved towards `b` by the fraction `f`: position linear, orientation slerp.
fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, f: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, f);
    let r: UnitQuaternion<f64> = a
        .rotation
        .try_slerp(&b.rotation, f, 1e-12)
        .unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(t), r)
}

impl<'a> Planner<'a> {
    /// The motion that the motion at `steps[i]` may blend into: the next motion, unless a
    /// dwell comes first (I/O actions in between do not stop the arm).
    fn partner(&self, i: usize) -> Option<&'a BaseMove> {
        let steps: &'a [BaseStep] = self.steps;
        for s in &steps[i + 1..] {
            match s {
                BaseStep::Move(m) => return Some(m),
                BaseStep::Dwell { .. } => return None,
                BaseStep::SetDigitalOut { .. } => {}
            }
        }
        None
    }

    /// Why the motion at `steps[i]` with a blend radius stops at its target anyway (`None` at
    /// the end of the program, where every motion stops).
    fn no_blend_reason(&self, i: usize) -> Option<String> {
        let BaseStep::Move(m) = &self.steps[i] else {
            return None;
        };
        for s in &self.steps[i + 1..] {
            match s {
                BaseStep::Move(n) if (n.kind == MoveKind::J) != (m.kind == MoveKind::J) => {
                    return Some(format!(
                        "the next motion (step {}, {}) moves in another space than this {}",
                        n.step,
                        n.kind.name(),
                        m.kind.name()
                    ))
                }
                BaseStep::Move(n) => {
                    return Some(format!(
                        "the corner into step {} turns back on itself or leaves no room for an arc",
                        n.step
                    ))
                }
                BaseStep::Dwell { step, .. } => {
                    return Some(format!("the dwell at step {step} needs the arm at rest"))
                }
                BaseStep::SetDigitalOut { .. } => {}
            }
        }
        None
    }

    /// The motion at `steps[i]` has a blend radius and the next one goes straight on (no arc,
    /// no stop).
    fn straight_on(&self, i: usize, m: &BaseMove) -> bool {
        if m.blend <= 0.0 {
            return false;
        }
        let Some(next) = self.partner(i) else {
            return false;
        };
        let n = self.out.samples.len();
        if n < 2 {
            return false;
        }
        let (a, c) = (&self.out.samples[n - 2], &self.out.samples[n - 1]);
        let cartesian = |k: MoveKind| k != MoveKind::J;
        if cartesian(m.kind) != cartesian(next.kind) {
            return false;
        }
        if cartesian(m.kind) {
            let Some(b) = self.cartesian_target(next) else {
                return false;
            };
            corner_shape(
                &a.t_base_tcp.translation.vector,
                &c.t_base_tcp.translation.vector,
                &b.translation.vector,
            ) == CornerShape::Straight
        } else {
            let BaseTarget::Joints(b) = &next.target else {
                return false;
            };
            b.len() == c.q.len()
                && corner_shape(
                    &DVector::from_column_slice(&a.q),
                    &DVector::from_column_slice(&c.q),
                    &DVector::from_column_slice(b),
                ) == CornerShape::Straight
        }
    }

    /// `T_base_tcp` of a Cartesian motion's target (the FK of a joint target); `None` for a
    /// joint target of the wrong length or with NaN.
    fn cartesian_target(&self, m: &BaseMove) -> Option<Isometry3<f64>> {
        match &m.target {
            BaseTarget::Pose { t_base_tcp, .. } => Some(*t_base_tcp),
            BaseTarget::Joints(q) => check_joints(self.arm, String::new(), q)
                .ok()
                .map(|_| self.arm.fk(q) * self.t_flange_tcp),
        }
    }

    /// Record an arc that was just planned into the segment starting at sample `first`, and
    /// put the I/O actions that were waiting for it at its sample nearest the via point.
    fn finish_arc(&mut self, step_out: usize, first: usize, arc: PendingArc) {
        let last = (first + arc.path.len()).min(self.out.samples.len() - 1);
        let corner = arc.corner_tcp.translation.vector;
        let nearest = (first..=last)
            .min_by(|&a, &b| {
                let da = (self.out.samples[a].t_base_tcp.translation.vector - corner).norm();
                let db = (self.out.samples[b].t_base_tcp.translation.vector - corner).norm();
                da.total_cmp(&db)
            })
            .unwrap_or(first);
        for (step, kind) in arc.events {
            self.out.events.push(Event {
                step,
                sample: nearest,
                kind,
            });
        }
        self.out.blends.push(Blend {
            step_in: arc.step_in,
            step_out,
            corner_tcp: arc.corner_tcp,
            distance: arc.distance,
            first,
            last,
        });
    }

    fn joint_move(
        &mut self,
        i: usize,
        m: &BaseMove,
        arc: Option<PendingArc>,
    ) -> Result<bool, PlanError> {
        let (arm, options) = (self.arm, self.options);
        let first = self.out.samples.len() - 1;
        let mut qs: Vec<Vec<f64>> = Vec::new();
        let target = match &arc {
            Some(PendingArc {
                path: ArcPath::Joints { qs: arc_qs, target },
                ..
            }) => {
                qs.extend(arc_qs.iter().cloned());
                target.clone()
            }
            _ => match &m.target {
                BaseTarget::Joints(q) => {
                    check_joints(arm, format!("steps[{}].joints", m.step), q)?;
                    q.clone()
                }
                BaseTarget::Pose { t_base_flange, .. } => {
                    let prev = &self.out.samples[first].q;
                    match arm.solve_nearest(t_base_flange, prev) {
                        Some(q) => q,
                        None => {
                            self.out.violations.push(violation(
                                m.step,
                                first,
                                Problem::Unreachable,
                                format!("step {} (movej): the target pose is out of reach", m.step),
                            ));
                            return Ok(false);
                        }
                    }
                }
            },
        };
        let line_start = qs
            .last()
            .cloned()
            .unwrap_or_else(|| self.out.samples[first].q.clone());
        // The blend into the next movej: the arc and where this line ends.
        let mut line_end = target.clone();
        if let Some(next) = self
            .partner(i)
            .filter(|n| m.blend > 0.0 && n.kind == MoveKind::J)
        {
            let next_q = match &next.target {
                BaseTarget::Joints(q) => {
                    check_joints(arm, String::new(), q).ok().map(|_| q.clone())
                }
                BaseTarget::Pose { t_base_flange, .. } => arm.solve_nearest(t_base_flange, &target),
            };
            if let Some(next_q) = next_q {
                let (a, c, b) = (
                    DVector::from_column_slice(&line_start),
                    DVector::from_column_slice(&target),
                    DVector::from_column_slice(&next_q),
                );
                let max_d = blend_distance(f64::INFINITY, (&c - &a).norm(), (&b - &c).norm());
                let tcp = |q: &DVector<f64>| {
                    (arm.fk(q.as_slice()) * self.t_flange_tcp)
                        .translation
                        .vector
                };
                let d = joint_blend_distance(&a, &c, &b, m.blend, max_d, tcp);
                if let Some(ca) = CornerArc::new(&a, &c, &b, d) {
                    let n = steps_for(ca.len / options.joint_step).max(1);
                    let mut arc_qs: Vec<Vec<f64>> = (1..n)
                        .map(|k| ca.point(ca.len * k as f64 / n as f64).as_slice().to_vec())
                        .collect();
                    arc_qs.push(ca.end.as_slice().to_vec());
                    line_end = ca.start.as_slice().to_vec();
                    self.pending = Some(PendingArc {
                        step_in: m.step,
                        corner_tcp: arm.fk(&target) * self.t_flange_tcp,
                        distance: d,
                        path: ArcPath::Joints {
                            qs: arc_qs,
                            target: next_q,
                        },
                        events: Vec::new(),
                    });
                }
            }
        }
        let dmax = line_end
            .iter()
            .zip(&line_start)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // Whole steps, with a little slack so 0.1 / 0.01 is 10 and not 11; none for no motion.
        let n = steps_for(dmax / options.joint_step);
        for k in 1..=n {
            let f = k as f64 / n as f64;
            qs.push(
                line_start
                    .iter()
                    .zip(&line_end)
                    .map(|(a, b)| a + (b - a) * f)
                    .collect(),
            );
        }
        for q in qs {
            let idx = self.out.samples.len();
            if let Some((j, v, lo, hi)) = arm.limit_violation(&q) {
                limit(arm, m.step, idx, j, v, lo, hi, &mut self.out);
            }
            self.out.samples.push(Sample {
                step: m.step,
                t_base_tcp: arm.fk(&q) * self.t_flange_tcp,
                q,
            });
        }
        self.out.segments.push(Segment {
            step: m.step,
            kind: m.kind,
            first,
            last: self.out.samples.len() - 1,
            tcp_speed: None,
        });
        if let Some(a) = arc {
            self.finish_arc(m.step, first, a);
        }
        Ok(true)
    }

    fn cartesian_move(&mut self, i: usize, m: &BaseMove, arc: Option<PendingArc>) -> bool {
        let options = self.options;
        let first = self.out.samples.len() - 1;
        let Some(target) = self.cartesian_target(m) else {
            self.out.violations.push(violation(
                m.step,
                first,
                Problem::Unreachable,
                format!(
                    "step {}: joint target has the wrong length or is not finite",
                    m.step
                ),
            ));
            return false;
        };
        let mut poses: Vec<Isometry3<f64>> = match &arc {
            Some(PendingArc {
                path: ArcPath::Poses(p),
                ..
            }) => p.clone(),
            _ => Vec::new(),
        };
        let line_start = poses
            .last()
            .copied()
            .unwrap_or(self.out.samples[first].t_base_tcp);
        // The blend into the next Cartesian motion: the arc and where this line ends.
        let mut line_end = target;
        let next = self
            .partner(i)
            .filter(|n| m.blend > 0.0 && n.kind != MoveKind::J);
        if let Some(next_tcp) = next.and_then(|n| self.cartesian_target(n)) {
            let (a, c, b) = (
                line_start.translation.vector,
                target.translation.vector,
                next_tcp.translation.vector,
            );
            let (incoming, outgoing) = ((c - a).norm(), (b - c).norm());
            let d = blend_distance(m.blend, incoming, outgoing);
            if let Some(ca) = CornerArc::new(&a, &c, &b, d) {
                line_end = interpolate(&line_start, &target, (incoming - d) / incoming);
                line_end.translation.vector = ca.start;
                // The arc turns the orientation from the cut point's to that of the point
                // `d` into the next motion (as the emulated controller does).
                let mut rot_end = interpolate(&target, &next_tcp, d / outgoing);
                rot_end.translation.vector = ca.end;
                let ang = line_end.rotation.angle_to(&rot_end.rotation);
                let n = steps_for((ca.len / options.linear_step).max(ang / options.angular_step))
                    .max(1);
                let mut arc_poses: Vec<Isometry3<f64>> = (1..n)
                    .map(|k| {
                        let f = k as f64 / n as f64;
                        let mut p = interpolate(&line_end, &rot_end, f);
                        p.translation.vector = ca.point(ca.len * f);
                        p
                    })
                    .collect();
                arc_poses.push(rot_end);
                self.pending = Some(PendingArc {
                    step_in: m.step,
                    corner_tcp: target,
                    distance: d,
                    path: ArcPath::Poses(arc_poses),
                    events: Vec::new(),
                });
            }
        }
        let dist = (line_end.translation.vector - line_start.translation.vector).norm();
        let ang = line_start.rotation.angle_to(&line_end.rotation);
        let n = steps_for((dist / options.linear_step).max(ang / options.angular_step));
        poses.extend((1..=n).map(|k| interpolate(&line_start, &line_end, k as f64 / n as f64)));
        let ok = self.solve_cartesian(m, first, poses);
        if !ok {
            self.pending = None;
        }
        if let Some(a) = arc {
            self.finish_arc(m.step, first, a);
        }
        ok
    }

    /// Solve the TCP `poses` of a Cartesian segment after sample `first` on the arm
    /// configuration the segment starts in, and check its samples for singularities.
    fn solve_cartesian(&mut self, m: &BaseMove, first: usize, poses: Vec<Isometry3<f64>>) -> bool {
        let (arm, options) = (self.arm, self.options);
        let out = &mut self.out;
        let prev = out.samples[first].q.clone();
        let t_tcp_flange = self.t_flange_tcp.inverse();
        let n = poses.len();
        // The configuration of the segment: that of its start, unless the start is exactly
        // singular (an indicator at zero has no sign); then that of the nearest first solution.
        let mut branch = arm.branch(&prev);
        if let Some(ind) = arm.indicators(&prev) {
            if ind.iter().any(|v| v.abs() < 1e-9) {
                branch = None;
            }
        }
        if branch.is_none() && arm.ur.is_some() && n > 0 {
            if let Solve::Ok(q) = arm.solve_on_branch(&(poses[0] * t_tcp_flange), None, &prev) {
                branch = arm.branch(&q);
            }
        }
        let solved: Vec<(Isometry3<f64>, Solve)> = poses
            .into_par_iter()
            .map(|tcp| {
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
