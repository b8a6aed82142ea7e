//! Validation of a planned path: joint limits, reach, singularities and configuration changes
//! (found while planning, [`crate::plan`]), collisions of the robot's links, tool and mounted
//! sensor against the obstacles, the located part (with its own safety margin) and themselves
//! at every sample ([`discrete`]) and **continuously** between samples ([`continuous`]: a
//! conservative sweep bound from the joint deltas and the link radii, refined by bisection), the
//! timed path's limits ([`limits`]), and the report ([`report`]) with an SVG plot of the
//! clearance along the path ([`plot`]).

pub mod continuous;
pub mod discrete;
pub mod limits;
pub mod plot;
pub mod report;
pub mod scene;

pub use report::{ClearanceProfile, Problem, Report, SingularityKind, Violation};
pub use scene::{cell_scene, CellSceneOptions};

use crate::collision::{BodyFrame, CollisionModel};
use crate::plan::{ArmKinematics, Plan};
use crate::robot::{JointKind, Robot};
use nalgebra::Isometry3;

/// Collision settings of a validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidateOptions {
    /// Pairs closer than this (m) collide (robot vs obstacles, robot vs itself).
    pub margin: f64,
    /// Pairs with the located part closer than this (m) collide.
    pub part_margin: f64,
    /// Clearances are computed exactly up to this distance (m); the profile is capped there.
    pub clearance_cap: f64,
    /// Check between samples (the sweep bound); off = samples only.
    pub continuous: bool,
    /// Bisection stops when the sweep bound of an interval is below this (m): the clearance
    /// between samples is then guaranteed down to `margin − sweep_tolerance`.
    pub sweep_tolerance: f64,
}

impl Default for ValidateOptions {
    fn default() -> Self {
        ValidateOptions {
            margin: 0.0,
            part_margin: 0.01,
            clearance_cap: 0.05,
            continuous: true,
            sweep_tolerance: 1e-5,
        }
    }
}

/// The collision scene of a validation: the model, where the arm chain's joints go in the
/// robot's joint vector, and per body the sweep radii of [`continuous`].
pub struct Scene {
    pub model: CollisionModel,
    /// `T_root_base`: the arm chain's base frame in the URDF root (where the model lives).
    pub t_root_base: Isometry3<f64>,
    /// Name of the located part's obstacle body, checked with `part_margin` (as are its fitted
    /// components, `<part body>/<component>`).
    pub part_body: Option<String>,
    /// Robot joint-vector index of each arm chain joint.
    chain_to_robot: Vec<usize>,
    /// Per body: (robot q index, multiplier, radius bound) of each joint that moves it.
    sweep: Vec<Vec<(usize, f64, f64)>>,
    /// Per pair: whether the other body is the located part.
    pair_is_part: Vec<bool>,
}

impl Scene {
    /// A scene for `arm` (the chain's joints must be active joints of the model's robot).
    pub fn new(
        model: CollisionModel,
        arm: &ArmKinematics,
        part_body: Option<String>,
    ) -> Result<Scene, String> {
        let robot = model.robot();
        let mut chain_to_robot = Vec::with_capacity(arm.dof());
        for (&j, name) in arm.chain.joints.iter().zip(&arm.chain.joint_names) {
            let idx =
                robot.q_index.get(j).copied().flatten().ok_or_else(|| {
                    format!("arm joint `{name}` is not an active joint of the robot")
                })?;
            chain_to_robot.push(idx);
        }
        let poses0 = robot
            .link_poses(&vec![0.0; robot.dof()])
            .map_err(|e| e.to_string())?;
        let t_root_base = poses0[arm.chain.base];
        let sweep = (0..model.bodies().len())
            .map(|b| sweep_radii(robot, &model, b, &poses0))
            .collect();
        let pair_is_part = (0..model.pair_count())
            .map(|k| {
                let (_, b, _) = model.pair_bodies(k);
                let name = model.bodies()[b].name.as_str();
                part_body.as_deref().is_some_and(|p| {
                    name == p || name.strip_prefix(p).is_some_and(|r| r.starts_with('/'))
                })
            })
            .collect();
        Ok(Scene {
            model,
            t_root_base,
            part_body,
            chain_to_robot,
            sweep,
            pair_is_part,
        })
    }

    /// The robot's joint vector for arm joints `q` (other active joints at 0).
    pub fn robot_q(&self, q: &[f64]) -> Vec<f64> {
        let mut r = vec![0.0; self.model.robot().dof()];
        for (v, &i) in q.iter().zip(&self.chain_to_robot) {
            r[i] = *v;
        }
        r
    }

    /// `T_root_link` of every link for arm joints `q`.
    pub fn link_poses(&self, q: &[f64]) -> Vec<Isometry3<f64>> {
        self.model
            .robot()
            .link_poses(&self.robot_q(q))
            .unwrap_or_else(|_| vec![Isometry3::identity(); self.model.robot().links.len()])
    }

    /// Margin of pair `k`.
    pub fn margin(&self, k: usize, o: &ValidateOptions) -> f64 {
        if self.pair_is_part[k] {
            o.part_margin
        } else {
            o.margin
        }
    }

    /// Upper bound on how far any point of body `b` moves when the arm goes linearly in joint
    /// space from `qa` to `qb` (arm joint order).
    pub fn sweep_bound(&self, b: usize, qa: &[f64], qb: &[f64]) -> f64 {
        let ra = self.robot_q(qa);
        let rb = self.robot_q(qb);
        self.sweep[b]
            .iter()
            .map(|&(i, mult, r)| (rb[i] - ra[i]).abs() * mult.abs() * r)
            .sum()
    }
}

/// For body `b`: each joint on its path from the root with the robot q index, the mimic
/// multiplier and a bound on the distance of any point of the body from the joint's axis
/// (revolute; 1 for prismatic, whose motion moves every point by the joint delta).
///
/// The bound is configuration-independent: consecutive joint origins on the path are fixed in
/// one rigid link, so `|p − o_j| ≤ Σ_k |o_{k+1} − o_k| + |c − o_last| + r` by the triangle
/// inequality, with the lengths taken at q = 0.
fn sweep_radii(
    robot: &Robot,
    model: &CollisionModel,
    b: usize,
    poses0: &[Isometry3<f64>],
) -> Vec<(usize, f64, f64)> {
    let body = &model.bodies()[b];
    let BodyFrame::Link(link) = body.frame else {
        return vec![];
    };
    let (c_local, radius) = model.body_sphere(b);
    let c = poses0[link] * c_local;
    // Movable joints from the link up to the root.
    let mut path = Vec::new();
    let mut l = link;
    while let Some(j) = robot.links[l].parent_joint {
        let joint = &robot.joints[j];
        if joint.kind.is_movable() {
            let (idx, mult) = match (robot.q_index[j], &joint.mimic) {
                (Some(i), _) => (Some(i), 1.0),
                (None, Some(m)) => (robot.q_index[m.joint], m.multiplier),
                _ => (None, 0.0),
            };
            if let Some(i) = idx {
                path.push((i, mult, joint.kind, poses0[joint.child].translation.vector));
            }
        }
        l = joint.parent;
    }
    // path[0] is the joint nearest the body.
    let mut out = Vec::with_capacity(path.len());
    let mut acc = match path.first() {
        Some(&(_, _, _, o)) => (c.coords - o).norm() + radius,
        None => return vec![],
    };
    for (k, &(i, mult, kind, o)) in path.iter().enumerate() {
        if k > 0 {
            acc += (path[k - 1].3 - o).norm();
        }
        let r = if kind == JointKind::Prismatic {
            1.0
        } else {
            acc
        };
        out.push((i, mult, r));
    }
    out
}

/// Validate `plan`: collisions at every sample and between samples, added to the plan's own
/// violations; `times` (one per sample) when the path was timed. The violations come sorted
/// along the path.
pub fn validate(
    name: &str,
    plan: &Plan,
    scene: &Scene,
    times: Option<&[f64]>,
    duration: Option<f64>,
    extra: Vec<Violation>,
    options: &ValidateOptions,
) -> Report {
    let start = std::time::Instant::now();
    let disc = discrete::check_samples(plan, scene, options);
    let mut violations = plan.violations.clone();
    violations.extend(disc.violations.iter().cloned());
    if options.continuous {
        violations.extend(continuous::check_between(plan, scene, &disc, options));
    }
    violations.extend(extra);
    if let Some(t) = times {
        for v in &mut violations {
            if v.time.is_none() {
                let frac = match v.problem {
                    Problem::Collision { fraction, .. } => fraction,
                    _ => 0.0,
                };
                let t0 = t.get(v.sample).copied();
                let t1 = t.get(v.sample + 1).copied().or(t0);
                v.time = t0.zip(t1).map(|(a, b)| a + (b - a) * frac);
            }
        }
    }
    violations.sort_by(|a, b| {
        let fa = match a.problem {
            Problem::Collision { fraction, .. } => fraction,
            _ => 0.0,
        };
        let fb = match b.problem {
            Problem::Collision { fraction, .. } => fraction,
            _ => 0.0,
        };
        (a.sample as f64 + fa).total_cmp(&(b.sample as f64 + fb))
    });
    let mut arc = Vec::with_capacity(plan.samples.len());
    let mut acc = 0.0;
    for (i, s) in plan.samples.iter().enumerate() {
        if i > 0 {
            acc += (s.t_base_tcp.translation.vector
                - plan.samples[i - 1].t_base_tcp.translation.vector)
                .norm();
        }
        arc.push(acc);
    }
    let min_clearance = disc
        .clearance
        .iter()
        .copied()
        .fold(options.clearance_cap, f64::min);
    Report {
        program: name.to_string(),
        pass: violations.is_empty(),
        samples: plan.samples.len(),
        segments: plan.segments.len(),
        duration,
        first_violation: violations.first().cloned(),
        violations,
        min_clearance_m: min_clearance,
        clearance: ClearanceProfile {
            tcp_path_m: arc,
            time: times.map(<[f64]>::to_vec),
            clearance_m: disc.clearance,
            closest_pair: disc.closest,
            pairs: scene.model.checked_pairs(),
            cap: options.clearance_cap,
        },
        events: Vec::new(),
        seconds: start.elapsed().as_secs_f64(),
    }
}

/// Settings of [`check_program`].
#[derive(Debug, Clone, Default)]
pub struct CheckOptions {
    pub plan: crate::plan::PlanOptions,
    pub validate: ValidateOptions,
    /// Time the path under these limits (and the TCP speeds of its segments); `None`: untimed.
    pub timing: Option<(crate::timing::JointLimits, crate::timing::TimingOptions)>,
}

/// The whole check of a program: move it onto the part and the tool, interpolate and solve
/// it, time it, and validate it. `Err` for input that cannot be checked at all (an unknown
/// frame's part, joint lists of the wrong length, NaN); everything found along the path is in
/// the report.
pub fn check_program(
    program: &crate::program::Program,
    scene: &Scene,
    arm: &ArmKinematics,
    t_flange_tcp: &Isometry3<f64>,
    part: Option<(&str, &Isometry3<f64>)>,
    options: &CheckOptions,
) -> Result<Report, String> {
    let start = std::time::Instant::now();
    let steps =
        crate::transform::to_base(program, part, t_flange_tcp).map_err(|e| e.to_string())?;
    let plan = crate::plan::plan(
        arm,
        &steps,
        t_flange_tcp,
        program.start_joints.as_deref(),
        &options.plan,
    )
    .map_err(|e| e.to_string())?;
    let reachable = !plan
        .violations
        .iter()
        .any(|v| matches!(v.problem, Problem::Unreachable | Problem::BranchFlip));
    let mut extra = Vec::new();
    let mut events = Vec::new();
    let mut times = None;
    let mut duration = None;
    if let (Some((limits, topts)), true) = (&options.timing, reachable && plan.samples.len() > 1) {
        match crate::plan::time_plan(&plan, arm, t_flange_tcp, limits, topts) {
            Ok(tp) => {
                let samples = tp.timed.sample();
                extra.extend(limits::check_timed(
                    &plan,
                    arm,
                    t_flange_tcp,
                    &samples,
                    &tp.sample_times,
                    limits,
                ));
                duration = Some(tp.timed.duration);
                times = Some(tp.sample_times);
                events = tp.events;
            }
            Err(e) => extra.push(Violation {
                step: plan.samples.last().map_or(0, |s| s.step),
                sample: 0,
                time: None,
                problem: Problem::Timing,
                message: format!("the path cannot be timed: {e}"),
            }),
        }
    }
    let mut report = validate(
        &program.name,
        &plan,
        scene,
        times.as_deref(),
        duration,
        extra,
        &options.validate,
    );
    report.events = events;
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}
