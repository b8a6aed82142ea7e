//! Arm kinematics used by the emulator, and contact monitoring.

use nalgebra::{Isometry3, Matrix6, Vector6};
use programs::robot::{Chain, Robot};

/// Forward/inverse kinematics of a 6-axis arm in the controller's `base` frame.
pub trait ArmKinematics: Send {
    /// `T_base_flange(q)` (flange = `tool0`, zero TCP).
    fn fk(&self, q: &[f64; 6]) -> Isometry3<f64>;
    /// The joint vector closest to `seed` with `fk(q) = T_base_flange`, if one is found
    /// by a local (Newton) search started at `seed`.
    fn ik_near(&self, t_base_flange: &Isometry3<f64>, seed: &[f64; 6]) -> Option<[f64; 6]>;
    /// Position limits per joint.
    fn limits(&self) -> [(f64, f64); 6];
}

/// [`ArmKinematics`] over a `programs::robot::Chain` from `base` to `tool0`.
pub struct ChainKinematics {
    chain: Chain,
    limits: [(f64, f64); 6],
}

impl ChainKinematics {
    /// `chain` must have 6 joints.
    pub fn new(chain: Chain) -> Result<Self, String> {
        if chain.dof() != 6 {
            return Err(format!(
                "the controller needs a 6-joint chain, '{}'→'{}' has {}",
                chain.base_name,
                chain.tip_name,
                chain.dof()
            ));
        }
        let mut limits = [(f64::NEG_INFINITY, f64::INFINITY); 6];
        for (l, c) in limits.iter_mut().zip(&chain.limits) {
            *l = *c;
        }
        Ok(ChainKinematics { chain, limits })
    }

    /// Loads the chain `base`→`tool0` from a UR URDF file.
    pub fn from_urdf_file(path: &std::path::Path) -> Result<Self, String> {
        let robot = Robot::from_urdf_file(path, &Default::default()).map_err(|e| e.to_string())?;
        let chain = robot.chain("base", "tool0").map_err(|e| e.to_string())?;
        Self::new(chain)
    }
}

/// Pose error `[dp; dθ]` taking `a` to `b` (both in the base frame).
fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector6<f64> {
    let dp = b.translation.vector - a.translation.vector;
    let dr = (b.rotation * a.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

impl ArmKinematics for ChainKinematics {
    fn fk(&self, q: &[f64; 6]) -> Isometry3<f64> {
        self.chain.fk(q)
    }

    fn ik_near(&self, target: &Isometry3<f64>, seed: &[f64; 6]) -> Option<[f64; 6]> {
        // Damped Newton on the geometric error, Jacobian by central differences of fk
        // (allocation-free).
        let mut q = *seed;
        for _ in 0..50 {
            let t = self.chain.fk(&q);
            let e = pose_error(&t, target);
            if e.fixed_rows::<3>(0).norm() < 1e-10 && e.fixed_rows::<3>(3).norm() < 1e-10 {
                return Some(q);
            }
            let mut jac = Matrix6::zeros();
            let h = 1e-6;
            for k in 0..6 {
                let (mut qp, mut qm) = (q, q);
                qp[k] += h;
                qm[k] -= h;
                let d = pose_error(&self.chain.fk(&qm), &self.chain.fk(&qp)) / (2.0 * h);
                jac.set_column(k, &d);
            }
            let lambda = 1e-6;
            let a = jac.transpose() * jac + Matrix6::identity() * lambda;
            let dq = a.lu().solve(&(jac.transpose() * e))?;
            let step = dq.amax();
            let scale = if step > 0.5 { 0.5 / step } else { 1.0 };
            for k in 0..6 {
                q[k] += dq[k] * scale;
            }
        }
        None
    }

    fn limits(&self) -> [(f64, f64); 6] {
        self.limits
    }
}

/// Reports robot contacts for a joint configuration; called every control cycle.
pub trait ContactMonitor: Send {
    /// Pairs `(robot_link, other)` in contact at `q`; empty when free.
    fn contacts(&self, q: &[f64; 6]) -> Vec<(String, String)>;
}

/// A simple contact check: every link origin and the midpoint of every joint-to-joint
/// segment, inflated by `radius`, against axis-aligned boxes. Boxes and link poses are in
/// the URDF root frame. Meant for tests and demos; the rapier cell provides exact contacts.
pub struct BoxContactMonitor {
    robot: Robot,
    /// (name, min corner, max corner) in the URDF root frame.
    pub boxes: Vec<(String, [f64; 3], [f64; 3])>,
    pub radius: f64,
}

impl BoxContactMonitor {
    pub fn new(robot: Robot, radius: f64) -> Self {
        BoxContactMonitor {
            robot,
            boxes: Vec::new(),
            radius,
        }
    }

    /// Adds a box by centre and full side lengths.
    pub fn with_box(mut self, name: &str, centre: [f64; 3], size: [f64; 3]) -> Self {
        let lo = [
            centre[0] - size[0] / 2.0,
            centre[1] - size[1] / 2.0,
            centre[2] - size[2] / 2.0,
        ];
        let hi = [
            centre[0] + size[0] / 2.0,
            centre[1] + size[1] / 2.0,
            centre[2] + size[2] / 2.0,
        ];
        self.boxes.push((name.to_string(), lo, hi));
        self
    }

    fn hits(&self, p: &nalgebra::Vector3<f64>) -> Option<usize> {
        self.boxes.iter().position(|(_, lo, hi)| {
            let mut d2 = 0.0;
            for k in 0..3 {
                let c = p[k].clamp(lo[k], hi[k]);
                d2 += (p[k] - c).powi(2);
            }
            d2 <= self.radius * self.radius
        })
    }
}

impl ContactMonitor for BoxContactMonitor {
    fn contacts(&self, q: &[f64; 6]) -> Vec<(String, String)> {
        let Ok(poses) = self.robot.link_poses(q) else {
            return Vec::new();
        };
        let mut out: Vec<(String, String)> = Vec::new();
        for (id, link) in self.robot.links.iter().enumerate() {
            let p = poses[id].translation.vector;
            let mut pts = vec![p];
            if let Some(j) = link.parent_joint {
                let parent = self.robot.joints[j].parent;
                pts.push((p + poses[parent].translation.vector) / 2.0);
            }
            for pt in pts {
                if let Some(b) = self.hits(&pt) {
                    let pair = (link.name.clone(), self.boxes[b].0.clone());
                    if !out.contains(&pair) {
                        out.push(pair);
                    }
                }
            }
        }
        out
    }
}
