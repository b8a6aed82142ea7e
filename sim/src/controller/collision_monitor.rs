//! Contact monitoring through the project's collision model (`programs::collision`): robot
//! self-collision and the cell's obstacles, checked in the 500 Hz loop.
//!
//! A full check computes the colliding pairs and the clearance (minimum distance over the
//! checked pairs, searched up to [`CollisionMonitor::search_distance`]). Between full checks
//! the monitor bounds how far any point of any link has moved since the last full check; while
//! twice that bound (both bodies of a self pair may move) stays below the clearance, no pair
//! can have closed its gap and the check is skipped. Near obstacles it checks every cycle.

use super::kinematics::ContactMonitor;
use cell_types::cell::CellDescription;
use nalgebra::Isometry3;
use programs::collision::{Acm, AcmSampling, BodyFrame, CollisionModel, Obstacle, QueryOptions};
use programs::robot::{GeometrySpec, Robot, UrdfOptions};
use std::sync::Mutex;

/// The state carried from one cycle to the next (behind a mutex: `contacts` takes `&self`).
struct Swept {
    /// `T_root_link` at the last full check, per link.
    poses_at_check: Vec<Isometry3<f64>>,
    /// Clearance (m) at the last full check; 0 when in contact, NaN before the first check.
    clearance: f64,
    /// Scratch for the current link poses.
    poses: Vec<Isometry3<f64>>,
    full_checks: u64,
    calls: u64,
}

/// [`ContactMonitor`] over a [`CollisionModel`] (self-collision and fixed obstacles).
pub struct CollisionMonitor {
    model: CollisionModel,
    /// Per link: radius (m) around the link origin that holds all its collision geometry
    /// (0 for links without geometry).
    link_reach: Vec<f64>,
    /// Clearances are searched up to this distance (m); larger gaps count as this.
    pub search_distance: f64,
    swept: Mutex<Swept>,
}

impl CollisionMonitor {
    /// Monitor for `model`, whose robot must have the controller's 6 joints (URDF order).
    pub fn new(model: CollisionModel) -> Result<CollisionMonitor, String> {
        let robot = model.robot();
        if robot.dof() != 6 {
            return Err(format!(
                "collision monitor: robot '{}' has {} joints, the controller drives 6",
                robot.name,
                robot.dof()
            ));
        }
        let mut link_reach = vec![0.0f64; robot.links.len()];
        for b in model.bodies() {
            let BodyFrame::Link(l) = b.frame else {
                continue;
            };
            for p in &b.parts {
                let aabb = p.shape.compute_local_aabb();
                let (c, h) = (aabb.center(), aabb.half_extents());
                let centre =
                    p.t_frame_shape * nalgebra::Point3::new(c.x as f64, c.y as f64, c.z as f64);
                let r = (h.x as f64).hypot(h.y as f64).hypot(h.z as f64);
                // f32 boxes: widen a little so the bound stays conservative
                let reach = centre.coords.norm() + r * (1.0 + 1e-5) + 1e-5;
                link_reach[l] = link_reach[l].max(reach);
            }
        }
        let n = robot.links.len();
        Ok(CollisionMonitor {
            model,
            link_reach,
            search_distance: 0.05,
            swept: Mutex::new(Swept {
                poses_at_check: vec![Isometry3::identity(); n],
                clearance: f64::NAN,
                poses: vec![Isometry3::identity(); n],
                full_checks: 0,
                calls: 0,
            }),
        })
    }

    /// Monitor for the cell's robot and obstacles (`pose` in `base_link`, moved to the URDF
    /// root). Allowed pairs: adjacent links, the cell's SRDF when it names one, else pairs
    /// found never or always colliding over `acm_samples` random configurations.
    pub fn from_cell(
        cell: &CellDescription,
        acm_samples: usize,
    ) -> Result<CollisionMonitor, String> {
        let file = cell.path.display();
        let opts = UrdfOptions {
            package_root: cell.robot.package_root.clone(),
            ..Default::default()
        };
        let robot = Robot::from_urdf_file(&cell.robot.urdf, &opts)
            .map_err(|e| format!("{file}: robot.urdf: {e}"))?;
        let base = robot
            .require_link(&cell.robot.base_link)
            .map_err(|e| format!("{file}: robot.base_link: {e}"))?;
        let t_root_base = robot
            .link_poses(&vec![0.0; robot.dof()])
            .map_err(|e| format!("{file}: robot.urdf: {e}"))?[base];
        let obstacles: Vec<Obstacle> = cell
            .obstacles
            .iter()
            .map(|o| Obstacle {
                name: o.name.clone(),
                geometry: GeometrySpec::from(&o.shape),
                pose: t_root_base * o.pose.iso(),
            })
            .collect();
        let mut model = CollisionModel::new(&robot, &obstacles, &[])
            .map_err(|e| format!("{file}: collision model: {e}"))?;
        let known_owned: Vec<String> = model.known_names().iter().map(|s| s.to_string()).collect();
        let known: Vec<&str> = known_owned.iter().map(String::as_str).collect();
        let acm = match &cell.robot.srdf {
            Some(srdf) => {
                Acm::from_srdf_file(srdf, &known).map_err(|e| format!("{file}: robot.srdf: {e}"))?
            }
            None if acm_samples > 0 => model.sample_acm(&AcmSampling {
                samples: acm_samples,
                ..Default::default()
            }),
            None => Acm::new(),
        };
        model.allow(&acm);
        Self::new(model)
    }

    /// The collision model checked.
    pub fn model(&self) -> &CollisionModel {
        &self.model
    }

    /// The contact pairs at `q` by a full check, without the swept bound (and without
    /// changing its state).
    pub fn contacts_exact(&self, q: &[f64; 6]) -> Vec<(String, String)> {
        match self.model.check(q, &self.options()) {
            Ok(r) => r.pairs.into_iter().map(|[a, b]| (a, b)).collect(),
            Err(_) => Vec::new(),
        }
    }

    fn options(&self) -> QueryOptions {
        QueryOptions {
            margin: 0.0,
            max_distance: self.search_distance,
            self_collision: true,
            environment: true,
        }
    }

    /// `(full checks, calls)` so far: how often the swept bound let a cycle skip the check.
    pub fn check_counts(&self) -> (u64, u64) {
        self.swept
            .lock()
            .map(|s| (s.full_checks, s.calls))
            .unwrap_or((0, 0))
    }
}

/// Upper bound on how far any point within `reach` of the link origin moved from `a` to `b`:
/// |Δt| + θ·reach, θ the rotation angle between the two orientations.
fn displacement_bound(a: &Isometry3<f64>, b: &Isometry3<f64>, reach: f64) -> f64 {
    let dt = (b.translation.vector - a.translation.vector).norm();
    let angle = (b.rotation * a.rotation.inverse()).angle();
    dt + angle * reach
}

impl ContactMonitor for CollisionMonitor {
    fn contacts(&self, q: &[f64; 6]) -> Vec<(String, String)> {
        let Ok(mut guard) = self.swept.lock() else {
            return Vec::new();
        };
        let s = &mut *guard;
        s.calls += 1;
        let robot = self.model.robot();
        if robot.link_poses_into(q, &mut s.poses).is_err() {
            // non-finite q: nothing sensible to check (the joint-limit check faults first)
            return Vec::new();
        }
        if s.clearance.is_finite() && s.clearance > 0.0 {
            let moved = s
                .poses
                .iter()
                .zip(&s.poses_at_check)
                .zip(&self.link_reach)
                .filter(|(_, r)| **r > 0.0)
                .map(|((b, a), r)| displacement_bound(a, b, *r))
                .fold(0.0f64, f64::max);
            if 2.0 * moved < s.clearance {
                return Vec::new();
            }
        }
        let r = self.model.check_poses(&s.poses, &self.options());
        s.full_checks += 1;
        s.poses_at_check.copy_from_slice(&s.poses);
        s.clearance = if r.collision { 0.0 } else { r.min_distance };
        r.pairs.into_iter().map(|[a, b]| (a, b)).collect()
    }
}
