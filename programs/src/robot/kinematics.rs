//! Forward kinematics of the whole tree, serial chains between two links, and the geometric
//! Jacobian.
//!
//! Frames: [`Robot::link_poses`] gives `T_root_link` for every link. A [`Chain`] from link
//! `base` to link `tip` gives `T_base_tip(q)`; its Jacobian maps `q̇` to the tip's linear
//! velocity (of the tip origin) and angular velocity, both expressed in the `base` frame.

use super::model::*;
use super::RobotError;
use nalgebra::{Isometry3, Matrix6xX, Translation3, Unit, UnitQuaternion, Vector3};

/// The motion of a joint at value `v` (`T_joint_child`), for movable joints; identity otherwise.
#[inline]
pub fn joint_motion(kind: JointKind, axis: &Unit<Vector3<f64>>, v: f64) -> Isometry3<f64> {
    match kind {
        JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(axis, v),
        ),
        JointKind::Prismatic => Isometry3::from_parts(
            Translation3::from(axis.into_inner() * v),
            UnitQuaternion::identity(),
        ),
        _ => Isometry3::identity(),
    }
}

fn check_q(names: impl Fn(usize) -> String, n: usize, q: &[f64]) -> Result<(), RobotError> {
    if q.len() != n {
        return Err(RobotError::JointCount {
            expected: n,
            got: q.len(),
            names: (0..n).map(&names).collect::<Vec<_>>().join(", "),
        });
    }
    for (index, &value) in q.iter().enumerate() {
        if !value.is_finite() {
            return Err(RobotError::NotFinite {
                index,
                name: names(index),
                value,
            });
        }
    }
    Ok(())
}

impl Robot {
    /// The value of every joint (mimic joints from their master, 0 for the others) for `q`.
    #[inline]
    fn joint_value(&self, j: JointId, q: &[f64]) -> f64 {
        if let Some(i) = self.q_index[j] {
            return q[i];
        }
        match &self.joints[j].mimic {
            Some(m) => match self.q_index[m.joint] {
                Some(i) => m.multiplier * q[i] + m.offset,
                None => m.offset,
            },
            None => 0.0,
        }
    }

    /// Check a joint vector: length [`Robot::dof`] and finite values.
    pub fn check_q(&self, q: &[f64]) -> Result<(), RobotError> {
        check_q(
            |i| self.joints[self.active_joints[i]].name.clone(),
            self.dof(),
            q,
        )
    }

    /// `T_root_link` for every link, indexed by [`LinkId`].
    pub fn link_poses(&self, q: &[f64]) -> Result<Vec<Isometry3<f64>>, RobotError> {
        let mut out = vec![Isometry3::identity(); self.links.len()];
        self.link_poses_into(q, &mut out)?;
        Ok(out)
    }

    /// Allocation-free [`Robot::link_poses`]: `out` must hold one pose per link.
    pub fn link_poses_into(&self, q: &[f64], out: &mut [Isometry3<f64>]) -> Result<(), RobotError> {
        self.check_q(q)?;
        assert_eq!(
            out.len(),
            self.links.len(),
            "link_poses_into: out must hold one pose per link"
        );
        out[self.root] = Isometry3::identity();
        for &l in &self.topo_order[1..] {
            let j = &self.joints[self.links[l]
                .parent_joint
                .expect("non-root links have a parent")];
            let v = self.joint_value(self.links[l].parent_joint.unwrap_or(0), q);
            out[l] = out[j.parent] * j.origin * joint_motion(j.kind, &j.axis, v);
        }
        Ok(())
    }

    /// The serial chain from link `base` to link `tip` (names).
    pub fn chain(&self, base: &str, tip: &str) -> Result<Chain, RobotError> {
        Chain::new(self, self.require_link(base)?, self.require_link(tip)?)
    }
}

/// One joint motion along a chain: rotation about (or translation along) `axis` by
/// `multiplier · q[var] + offset`.
#[derive(Clone, Debug)]
pub struct ChainMotion {
    pub prismatic: bool,
    pub axis: Unit<Vector3<f64>>,
    /// Index into the chain's joint vector.
    pub var: usize,
    pub multiplier: f64,
    pub offset: f64,
    /// The URDF joint.
    pub joint: JointId,
}

/// A serial chain between two links of a robot, possibly through their common ancestor
/// (e.g. from `base` to `tool0` in the ROS UR description, where `base` hangs off `base_link`).
///
/// `T_base_tip(q) = F₀ · M₁(q) · F₁ · … · Mₙ(q) · Fₙ` with fixed transforms `F` and joint
/// motions `M`. The joint vector holds the active joints met along the path, base to tip.
#[derive(Clone, Debug)]
pub struct Chain {
    pub base: LinkId,
    pub tip: LinkId,
    pub base_name: String,
    pub tip_name: String,
    /// The active URDF joints that make up the joint vector, in order.
    pub joints: Vec<JointId>,
    pub joint_names: Vec<String>,
    /// Position limits per chain joint (`±inf` where none).
    pub limits: Vec<(f64, f64)>,
    /// `fixed.len() == motions.len() + 1`.
    pub fixed: Vec<Isometry3<f64>>,
    pub motions: Vec<ChainMotion>,
}

impl Chain {
    pub fn new(robot: &Robot, base: LinkId, tip: LinkId) -> Result<Chain, RobotError> {
        // Path from each link up to the root.
        let up = |mut l: LinkId| {
            let mut v = vec![l];
            while let Some(j) = robot.links[l].parent_joint {
                l = robot.joints[j].parent;
                v.push(l);
            }
            v
        };
        let from_base = up(base);
        let from_tip = up(tip);
        let common = *from_base
            .iter()
            .find(|l| from_tip.contains(l))
            .expect("all links share the root");
        // Steps: (joint, upward?)
        let mut steps: Vec<(JointId, bool)> = Vec::new();
        for &l in from_base.iter().take_while(|&&l| l != common) {
            steps.push((robot.links[l].parent_joint.expect("below common"), true));
        }
        let mut down: Vec<JointId> = from_tip
            .iter()
            .take_while(|&&l| l != common)
            .map(|&l| robot.links[l].parent_joint.expect("below common"))
            .collect();
        down.reverse();
        steps.extend(down.into_iter().map(|j| (j, false)));

        let mut fixed = vec![Isometry3::identity()];
        let mut motions = Vec::new();
        let mut joints: Vec<JointId> = Vec::new();
        for (j, upward) in steps {
            let joint = &robot.joints[j];
            let movable = joint.kind.is_movable();
            // The active joint that drives it, with multiplier/offset.
            let driver = if movable {
                match &joint.mimic {
                    Some(m) => Some((m.joint, m.multiplier, m.offset)),
                    None => Some((j, 1.0, 0.0)),
                }
            } else {
                None
            };
            let var = driver.map(|(a, _, _)| match joints.iter().position(|&x| x == a) {
                Some(i) => i,
                None => {
                    joints.push(a);
                    joints.len() - 1
                }
            });
            let last = fixed.len() - 1;
            match (driver, var) {
                (Some((_, mul, off)), Some(var)) => {
                    let sign = if upward { -1.0 } else { 1.0 };
                    let motion = ChainMotion {
                        prismatic: joint.kind == JointKind::Prismatic,
                        axis: joint.axis,
                        var,
                        multiplier: sign * mul,
                        offset: sign * off,
                        joint: j,
                    };
                    if upward {
                        // T_child_parent = M(-v) · origin⁻¹
                        motions.push(motion);
                        fixed.push(joint.origin.inverse());
                    } else {
                        fixed[last] *= joint.origin;
                        motions.push(motion);
                        fixed.push(Isometry3::identity());
                    }
                }
                _ => {
                    if upward {
                        fixed[last] *= joint.origin.inverse();
                    } else {
                        fixed[last] *= joint.origin;
                    }
                }
            }
        }
        let limits = joints
            .iter()
            .map(|&j| robot.joints[j].position_limits())
            .collect();
        Ok(Chain {
            base,
            tip,
            base_name: robot.links[base].name.clone(),
            tip_name: robot.links[tip].name.clone(),
            joint_names: joints
                .iter()
                .map(|&j| robot.joints[j].name.clone())
                .collect(),
            joints,
            limits,
            fixed,
            motions,
        })
    }

    /// Number of joint values.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Check a joint vector: length [`Chain::dof`] and finite values.
    pub fn check_q(&self, q: &[f64]) -> Result<(), RobotError> {
        check_q(|i| self.joint_names[i].clone(), self.dof(), q)
    }

    #[inline]
    fn motion(&self, m: &ChainMotion, q: &[f64]) -> Isometry3<f64> {
        let v = m.multiplier * q[m.var] + m.offset;
        if m.prismatic {
            Isometry3::from_parts(
                Translation3::from(m.axis.into_inner() * v),
                UnitQuaternion::identity(),
            )
        } else {
            Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&m.axis, v),
            )
        }
    }

    /// `T_base_tip(q)`. Panics if `q` is shorter than [`Chain::dof`]; use [`Chain::check_q`]
    /// (or [`Chain::try_fk`]) on untrusted input.
    #[inline]
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = self.fixed[0];
        for (k, m) in self.motions.iter().enumerate() {
            t = t * self.motion(m, q) * self.fixed[k + 1];
        }
        t
    }

    /// [`Chain::fk`] with the joint vector checked.
    pub fn try_fk(&self, q: &[f64]) -> Result<Isometry3<f64>, RobotError> {
        self.check_q(q)?;
        Ok(self.fk(q))
    }

    /// The pose and the geometric Jacobian (6 × dof; rows: linear velocity of the tip origin,
    /// then angular velocity, both in the base frame) written into `jac`.
    pub fn fk_jacobian_into(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Isometry3<f64> {
        // Joint frames (axis origin and world axis) on the way.
        let n = self.motions.len();
        let mut frames: smallframes::Frames = smallframes::Frames::with_capacity(n);
        let mut t = self.fixed[0];
        for (k, m) in self.motions.iter().enumerate() {
            frames.push((t.translation.vector, t.rotation * m.axis.into_inner()));
            t = t * self.motion(m, q) * self.fixed[k + 1];
        }
        let p = t.translation.vector;
        if jac.ncols() != self.dof() {
            *jac = Matrix6xX::zeros(self.dof());
        } else {
            jac.fill(0.0);
        }
        for (m, (o, w)) in self.motions.iter().zip(frames.iter()) {
            let (lin, ang) = if m.prismatic {
                (*w, Vector3::zeros())
            } else {
                (w.cross(&(p - o)), *w)
            };
            let mut col = jac.column_mut(m.var);
            for r in 0..3 {
                col[r] += m.multiplier * lin[r];
                col[r + 3] += m.multiplier * ang[r];
            }
        }
        t
    }

    /// The geometric Jacobian at `q` (see [`Chain::fk_jacobian_into`]).
    pub fn jacobian(&self, q: &[f64]) -> Matrix6xX<f64> {
        let mut j = Matrix6xX::zeros(self.dof());
        self.fk_jacobian_into(q, &mut j);
        j
    }

    /// Whether every value is within its joint's limits (with tolerance `tol`).
    pub fn within_limits(&self, q: &[f64], tol: f64) -> bool {
        q.iter()
            .zip(&self.limits)
            .all(|(&v, &(lo, hi))| v >= lo - tol && v <= hi + tol)
    }
}

mod smallframes {
    use nalgebra::Vector3;
    /// Axis origins and directions of a chain's joints (a plain Vec; chains are short).
    pub type Frames = Vec<(Vector3<f64>, Vector3<f64>)>;
}
