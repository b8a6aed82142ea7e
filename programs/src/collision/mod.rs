//! Collision model (parry shapes), allowed-collision matrix, distance queries.
//!
//! A [`CollisionModel`] holds the robot's link bodies (the URDF collision geometry), shapes
//! attached to links (tools, sensors), and fixed environment obstacles given as `T_root_obstacle`
//! (the URDF root link's frame). For one joint configuration it answers: is anything in
//! collision (closer than the safety margin), the minimum distance over all checked pairs (up to
//! a maximum search distance), and the colliding pairs by name. Pairs in the
//! allowed-collision matrix ([`Acm`]) are skipped. A bounding-sphere broad phase skips far
//! pairs; the minimum distance is found branch-and-bound (pairs nearest by their bounding
//! spheres first, stopping once no remaining pair can be closer).
//!
//! Shapes are in parry's `f32`, so distances carry ~1e-6 m of rounding.

pub mod acm;
pub mod shapes;

pub use acm::{Acm, AcmEntry, AcmFile, Reason};
pub use shapes::{BuiltShape, MeshRepr, ShapeCache};

use crate::robot::{GeometrySpec, JointKind, LinkId, Robot, RobotError};
use nalgebra::{Isometry3, Point3};
use parry3d::math::Pose as PPose;
use parry3d::shape::SharedShape;
use rand::{Rng, SeedableRng};

/// Why a collision model could not be built or queried.
#[derive(Debug, thiserror::Error)]
pub enum CollisionError {
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    #[error(transparent)]
    Robot(#[from] RobotError),
    #[error("{0}")]
    Geometry(String),
    #[error("{0}")]
    Acm(String),
    #[error("{0}")]
    Model(String),
}

/// A fixed obstacle: `pose` is `T_root_obstacle`.
#[derive(Clone, Debug)]
pub struct Obstacle {
    pub name: String,
    pub geometry: GeometrySpec,
    pub pose: Isometry3<f64>,
}

/// Extra geometry carried by a link (tool, sensor): `origin` is `T_link_geometry`. It is not
/// checked against its link nor against the `touch_links`.
#[derive(Clone, Debug)]
pub struct Attachment {
    pub name: String,
    pub link: String,
    pub geometry: GeometrySpec,
    pub origin: Isometry3<f64>,
    pub touch_links: Vec<String>,
}

/// Query settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QueryOptions {
    /// Pairs closer than this (m) count as colliding. 0: only touching/penetrating pairs.
    pub margin: f64,
    /// The minimum distance is searched up to this (m); farther clearances report this value.
    pub max_distance: f64,
    pub self_collision: bool,
    pub environment: bool,
}

impl Default for QueryOptions {
    fn default() -> Self {
        QueryOptions {
            margin: 0.0,
            max_distance: 1.0,
            self_collision: true,
            environment: true,
        }
    }
}

/// The answer for one configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CheckResult {
    /// Some checked pair is closer than the margin (touching or penetrating with margin 0).
    pub collision: bool,
    /// Minimum distance (m) over the checked pairs, 0 for touching/penetrating shapes, capped
    /// at `max_distance`.
    pub min_distance: f64,
    /// The colliding pairs: `[robot body, other body]` (other = link, attachment or obstacle).
    pub pairs: Vec<[String; 2]>,
    /// The pair at `min_distance`, if any pair is within `max_distance`.
    pub closest: Option<[String; 2]>,
}

/// Sampling settings for [`CollisionModel::sample_acm`].
#[derive(Clone, Copy, Debug)]
pub struct AcmSampling {
    pub samples: usize,
    pub seed: u64,
    /// A pair colliding in at least this fraction of the samples is "always" in collision.
    pub always_fraction: f64,
}

impl Default for AcmSampling {
    fn default() -> Self {
        AcmSampling {
            samples: 10_000,
            seed: 1,
            always_fraction: 0.95,
        }
    }
}

/// One shape of a body: `t_frame_shape` maps the parry shape's frame to the body frame (link
/// or root); the bounding sphere is in the body frame.
#[derive(Clone)]
pub struct Part {
    pub shape: SharedShape,
    pub t_frame_shape: Isometry3<f64>,
    pub built: BuiltShape,
    center: Point3<f64>,
    radius: f64,
}

/// Where a body is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BodyFrame {
    /// Moves with the link.
    Link(LinkId),
    /// Fixed: `T_root_body`.
    Fixed(Isometry3<f64>),
}

#[derive(Clone)]
pub struct Body {
    pub name: String,
    pub frame: BodyFrame,
    pub parts: Vec<Part>,
    pub is_obstacle: bool,
    center: Point3<f64>,
    radius: f64,
}

/// The collision model of a robot in its cell.
pub struct CollisionModel {
    robot: Robot,
    bodies: Vec<Body>,
    acm: Acm,
    /// Checked pairs: (robot body, robot body) and (robot body, obstacle).
    self_pairs: Vec<(usize, usize)>,
    env_pairs: Vec<(usize, usize)>,
}

/// The world poses of every part for one configuration.
struct Placed {
    /// Per body: first part index into `poses` / `centers`.
    offsets: Vec<usize>,
    poses: Vec<PPose>,
    centers: Vec<Point3<f64>>,
    body_centers: Vec<Point3<f64>>,
}

fn part_of(built: BuiltShape, t_frame_geometry: &Isometry3<f64>) -> Part {
    let t_frame_shape = t_frame_geometry * built.t_geometry_shape;
    let aabb = built.shape.compute_local_aabb();
    let c = aabb.center();
    let h = aabb.half_extents();
    let center = t_frame_shape * Point3::new(c.x as f64, c.y as f64, c.z as f64);
    // f32 AABB, widened slightly so the sphere is conservative.
    let radius = (h.x as f64).hypot(h.y as f64).hypot(h.z as f64) * (1.0 + 1e-6) + 1e-6;
    Part {
        shape: built.shape.clone(),
        t_frame_shape,
        built,
        center,
        radius,
    }
}

fn body_of(name: String, frame: BodyFrame, parts: Vec<Part>, is_obstacle: bool) -> Body {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in &parts {
        for k in 0..3 {
            lo[k] = lo[k].min(p.center[k] - p.radius);
            hi[k] = hi[k].max(p.center[k] + p.radius);
        }
    }
    let center = Point3::new(
        (lo[0] + hi[0]) / 2.0,
        (lo[1] + hi[1]) / 2.0,
        (lo[2] + hi[2]) / 2.0,
    );
    let radius = parts
        .iter()
        .map(|p| (p.center - center).norm() + p.radius)
        .fold(0.0, f64::max);
    Body {
        name,
        frame,
        parts,
        is_obstacle,
        center,
        radius,
    }
}

fn to_pose(iso: &Isometry3<f64>) -> PPose {
    let t = &iso.translation.vector;
    let q = iso.rotation.coords; // x, y, z, w
    PPose::from_parts(
        parry3d::math::Vector::new(t.x as f32, t.y as f32, t.z as f32),
        parry3d::math::Rotation::from_xyzw(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32),
    )
}

impl CollisionModel {
    /// Build the model. The allowed-collision matrix starts with the adjacent links and each
    /// attachment with its link and touch links; extend it with [`CollisionModel::sample_acm`],
    /// an SRDF or a saved matrix via [`CollisionModel::allow`].
    pub fn new(
        robot: &Robot,
        obstacles: &[Obstacle],
        attachments: &[Attachment],
    ) -> Result<CollisionModel, CollisionError> {
        let mut cache = ShapeCache::default();
        let mut bodies = Vec::new();
        let mut names = std::collections::HashSet::new();
        for (id, link) in robot.links.iter().enumerate() {
            if link.collisions.is_empty() {
                continue;
            }
            let mut parts = Vec::new();
            for (k, g) in link.collisions.iter().enumerate() {
                let b = cache.build(&g.spec).map_err(|e| {
                    CollisionError::Geometry(format!("link '{}' collision {k}: {e}", link.name))
                })?;
                parts.push(part_of(b, &g.origin));
            }
            names.insert(link.name.clone());
            bodies.push(body_of(
                link.name.clone(),
                BodyFrame::Link(id),
                parts,
                false,
            ));
        }
        let mut acm = Acm::new();
        for a in attachments {
            let id = robot.link_id(&a.link).ok_or_else(|| {
                CollisionError::Model(format!(
                    "attachment '{}': link '{}' is not in the robot",
                    a.name, a.link
                ))
            })?;
            if !names.insert(a.name.clone()) {
                return Err(CollisionError::Model(format!(
                    "attachment '{}': the name is already used",
                    a.name
                )));
            }
            let b = cache
                .build(&a.geometry)
                .map_err(|e| CollisionError::Geometry(format!("attachment '{}': {e}", a.name)))?;
            acm.allow(&a.name, &a.link, Reason::Attached);
            for t in &a.touch_links {
                if robot.link_id(t).is_none() {
                    return Err(CollisionError::Model(format!(
                        "attachment '{}': touch link '{t}' is not in the robot",
                        a.name
                    )));
                }
                acm.allow(&a.name, t, Reason::Attached);
            }
            bodies.push(body_of(
                a.name.clone(),
                BodyFrame::Link(id),
                vec![part_of(b, &a.origin)],
                false,
            ));
        }
        for o in obstacles {
            if !names.insert(o.name.clone()) {
                return Err(CollisionError::Model(format!(
                    "obstacle '{}': the name is already used by a link, attachment or obstacle",
                    o.name
                )));
            }
            if !o
                .pose
                .translation
                .vector
                .iter()
                .chain(o.pose.rotation.coords.iter())
                .all(|v| v.is_finite())
            {
                return Err(CollisionError::Model(format!(
                    "obstacle '{}': pose is not finite",
                    o.name
                )));
            }
            let b = cache
                .build(&o.geometry)
                .map_err(|e| CollisionError::Geometry(format!("obstacle '{}': {e}", o.name)))?;
            bodies.push(body_of(
                o.name.clone(),
                BodyFrame::Fixed(o.pose),
                vec![part_of(b, &Isometry3::identity())],
                true,
            ));
        }
        for (a, b) in adjacent_geometric_links(robot) {
            acm.allow(&robot.links[a].name, &robot.links[b].name, Reason::Adjacent);
        }
        let mut m = CollisionModel {
            robot: robot.clone(),
            bodies,
            acm,
            self_pairs: vec![],
            env_pairs: vec![],
        };
        m.rebuild_pairs();
        Ok(m)
    }

    fn rebuild_pairs(&mut self) {
        self.self_pairs.clear();
        self.env_pairs.clear();
        let n = self.bodies.len();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.bodies[i], &self.bodies[j]);
                if a.is_obstacle && b.is_obstacle || self.acm.is_allowed(&a.name, &b.name) {
                    continue;
                }
                match (a.is_obstacle, b.is_obstacle) {
                    (false, false) => {
                        // Shapes on the same link never move relative to each other.
                        if a.frame != b.frame {
                            self.self_pairs.push((i, j));
                        }
                    }
                    (false, true) => self.env_pairs.push((i, j)),
                    (true, false) => self.env_pairs.push((j, i)),
                    (true, true) => {}
                }
            }
        }
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    pub fn acm(&self) -> &Acm {
        &self.acm
    }

    /// Names of every body (links with geometry, attachments, obstacles) and every link.
    pub fn known_names(&self) -> Vec<&str> {
        let mut v: Vec<&str> = self.robot.links.iter().map(|l| l.name.as_str()).collect();
        v.extend(self.bodies.iter().map(|b| b.name.as_str()));
        v.sort();
        v.dedup();
        v
    }

    /// Add allowed pairs (from an SRDF, a saved matrix, sampling, the user).
    pub fn allow(&mut self, acm: &Acm) {
        self.acm.extend(acm);
        self.rebuild_pairs();
    }

    /// The checked pairs by name: self pairs first, then environment pairs.
    pub fn checked_pairs(&self) -> Vec<[String; 2]> {
        self.self_pairs
            .iter()
            .chain(&self.env_pairs)
            .map(|&(a, b)| [self.bodies[a].name.clone(), self.bodies[b].name.clone()])
            .collect()
    }

    fn place(&self, link_poses: &[Isometry3<f64>], out: &mut Placed) {
        out.offsets.clear();
        out.poses.clear();
        out.centers.clear();
        out.body_centers.clear();
        for b in &self.bodies {
            let t = match b.frame {
                BodyFrame::Link(l) => link_poses[l],
                BodyFrame::Fixed(t) => t,
            };
            out.offsets.push(out.poses.len());
            out.body_centers.push(t * b.center);
            for p in &b.parts {
                out.poses.push(to_pose(&(t * p.t_frame_shape)));
                out.centers.push(t * p.center);
            }
        }
    }

    /// World poses `T_root_shape` of every part of every body (for exporting the scene).
    pub fn part_poses(&self, link_poses: &[Isometry3<f64>]) -> Vec<Vec<Isometry3<f64>>> {
        self.bodies
            .iter()
            .map(|b| {
                let t = match b.frame {
                    BodyFrame::Link(l) => link_poses[l],
                    BodyFrame::Fixed(t) => t,
                };
                b.parts.iter().map(|p| t * p.t_frame_shape).collect()
            })
            .collect()
    }

    fn gap(&self, pl: &Placed, a: usize, b: usize) -> f64 {
        (pl.body_centers[a] - pl.body_centers[b]).norm()
            - self.bodies[a].radius
            - self.bodies[b].radius
    }

    /// Does the pair come closer than `margin` (touch or overlap when `margin <= 0`)?
    fn pair_collides(&self, pl: &Placed, a: usize, b: usize, margin: f64) -> bool {
        let (ba, bb) = (&self.bodies[a], &self.bodies[b]);
        for (i, pa) in ba.parts.iter().enumerate() {
            let ia = pl.offsets[a] + i;
            for (j, pb) in bb.parts.iter().enumerate() {
                let ib = pl.offsets[b] + j;
                if (pl.centers[ia] - pl.centers[ib]).norm() - pa.radius - pb.radius > margin {
                    continue;
                }
                let hit = if margin > 0.0 {
                    match parry3d::query::distance(
                        &pl.poses[ia],
                        &*pa.shape,
                        &pl.poses[ib],
                        &*pb.shape,
                    ) {
                        Ok(d) => (d.distance as f64) < margin,
                        Err(_) => true, // unsupported pair: conservative
                    }
                } else {
                    parry3d::query::intersection_test(
                        &pl.poses[ia],
                        &*pa.shape,
                        &pl.poses[ib],
                        &*pb.shape,
                    )
                    .map_or(true, |r| r.intersecting)
                };
                if hit {
                    return true;
                }
            }
        }
        false
    }

    /// Minimum part distance of the pair, searching only below `bound`.
    fn pair_distance(&self, pl: &Placed, a: usize, b: usize, bound: f64) -> f64 {
        let (ba, bb) = (&self.bodies[a], &self.bodies[b]);
        let mut best = bound;
        for (i, pa) in ba.parts.iter().enumerate() {
            let ia = pl.offsets[a] + i;
            for (j, pb) in bb.parts.iter().enumerate() {
                let ib = pl.offsets[b] + j;
                if (pl.centers[ia] - pl.centers[ib]).norm() - pa.radius - pb.radius >= best {
                    continue;
                }
                let d = match parry3d::query::distance(
                    &pl.poses[ia],
                    &*pa.shape,
                    &pl.poses[ib],
                    &*pb.shape,
                ) {
                    Ok(d) => d.distance as f64,
                    Err(_) => 0.0, // unsupported pair: conservative
                };
                best = best.min(d.max(0.0));
            }
        }
        best
    }

    /// Check one set of link poses (`T_root_link`, indexed by [`LinkId`]).
    pub fn check_poses(&self, link_poses: &[Isometry3<f64>], opts: &QueryOptions) -> CheckResult {
        let mut pl = Placed {
            offsets: vec![],
            poses: vec![],
            centers: vec![],
            body_centers: vec![],
        };
        self.place(link_poses, &mut pl);
        let margin = opts.margin.max(0.0);
        let max_d = opts.max_distance.max(margin);
        let pairs = self
            .self_pairs
            .iter()
            .filter(|_| opts.self_collision)
            .chain(self.env_pairs.iter().filter(|_| opts.environment));
        let mut cands: Vec<(f64, usize, usize)> = Vec::new();
        let mut hits = Vec::new();
        for &(a, b) in pairs {
            let g = self.gap(&pl, a, b);
            if g <= margin && self.pair_collides(&pl, a, b, margin) {
                hits.push([self.bodies[a].name.clone(), self.bodies[b].name.clone()]);
            }
            if g < max_d {
                cands.push((g, a, b));
            }
        }
        cands.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut best = max_d;
        let mut closest = None;
        for &(g, a, b) in &cands {
            if g >= best || best <= 0.0 {
                break;
            }
            let d = self.pair_distance(&pl, a, b, best);
            if d < best {
                best = d;
                closest = Some([self.bodies[a].name.clone(), self.bodies[b].name.clone()]);
            }
        }
        CheckResult {
            collision: !hits.is_empty(),
            min_distance: best,
            pairs: hits,
            closest,
        }
    }

    /// Check one joint configuration `q` (over the robot's active joints, URDF order).
    pub fn check(&self, q: &[f64], opts: &QueryOptions) -> Result<CheckResult, CollisionError> {
        let poses = self.robot.link_poses(q)?;
        Ok(self.check_poses(&poses, opts))
    }

    /// Collision only (no distance), stopping at the first colliding pair.
    pub fn in_collision_poses(&self, link_poses: &[Isometry3<f64>], opts: &QueryOptions) -> bool {
        let mut pl = Placed {
            offsets: vec![],
            poses: vec![],
            centers: vec![],
            body_centers: vec![],
        };
        self.place(link_poses, &mut pl);
        let margin = opts.margin.max(0.0);
        let s = self.self_pairs.iter().filter(|_| opts.self_collision);
        let e = self.env_pairs.iter().filter(|_| opts.environment);
        s.chain(e)
            .any(|&(a, b)| self.gap(&pl, a, b) <= margin && self.pair_collides(&pl, a, b, margin))
    }

    /// Find the robot self pairs that never, or nearly always (at least `always_fraction`),
    /// collide over random configurations within the joint limits (continuous or unlimited
    /// joints in [-π, π]), as MoveIt's setup assistant does. Deterministic for a seed.
    /// Whether any non-fixed joint lies between the root and link `l`.
    fn link_moves(&self, mut l: LinkId) -> bool {
        while let Some(j) = self.robot.links[l].parent_joint {
            let joint = &self.robot.joints[j];
            if joint.kind != JointKind::Fixed {
                return true;
            }
            l = joint.parent;
        }
        false
    }

    pub fn sample_acm(&self, s: &AcmSampling) -> Acm {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
        let limits: Vec<(f64, f64)> = self
            .robot
            .position_limits()
            .into_iter()
            .map(|(lo, hi)| {
                if lo.is_finite() && hi.is_finite() {
                    (lo, hi)
                } else {
                    (-std::f64::consts::PI, std::f64::consts::PI)
                }
            })
            .collect();
        let mut counts = vec![0usize; self.self_pairs.len()];
        let mut poses = vec![Isometry3::identity(); self.robot.links.len()];
        let mut pl = Placed {
            offsets: vec![],
            poses: vec![],
            centers: vec![],
            body_centers: vec![],
        };
        let mut q = vec![0.0; limits.len()];
        for _ in 0..s.samples {
            for (v, &(lo, hi)) in q.iter_mut().zip(&limits) {
                *v = if hi > lo {
                    rng.random_range(lo..=hi)
                } else {
                    lo
                };
            }
            if self.robot.link_poses_into(&q, &mut poses).is_err() {
                continue;
            }
            self.place(&poses, &mut pl);
            for (k, &(a, b)) in self.self_pairs.iter().enumerate() {
                if self.gap(&pl, a, b) <= 0.0 && self.pair_collides(&pl, a, b, 0.0) {
                    counts[k] += 1;
                }
            }
        }
        let mut acm = Acm::new();
        // A link that no joint moves (the base, bolted to its table) keeps one pose against the
        // fixed obstacles: if it touches one in any sample it touches it in every one, as the
        // setup assistant's "always in collision" pairs do for links among themselves.
        if s.samples > 0 && !pl.poses.is_empty() {
            for &(a, b) in &self.env_pairs {
                let moved = match self.bodies[a].frame {
                    BodyFrame::Link(l) => self.link_moves(l),
                    BodyFrame::Fixed(_) => false,
                };
                if !moved && self.gap(&pl, a, b) <= 0.0 && self.pair_collides(&pl, a, b, 0.0) {
                    acm.allow(&self.bodies[a].name, &self.bodies[b].name, Reason::Always);
                }
            }
        }
        for (k, &(a, b)) in self.self_pairs.iter().enumerate() {
            let (na, nb) = (&self.bodies[a].name, &self.bodies[b].name);
            if counts[k] == 0 {
                acm.allow(na, nb, Reason::Never);
            } else if counts[k] as f64 >= s.always_fraction * s.samples as f64 {
                acm.allow(na, nb, Reason::Always);
            }
        }
        acm
    }
}

/// Per-pair lower bounds on the distance, for sweeping checks between configurations.
///
/// The checked pairs are numbered self pairs first, then environment pairs, as in
/// [`CollisionModel::checked_pairs`].
impl CollisionModel {
    /// Number of checked pairs (self and environment).
    pub fn pair_count(&self) -> usize {
        self.self_pairs.len() + self.env_pairs.len()
    }

    /// The bodies `(robot body, other body)` of checked pair `k`, and whether it is an
    /// environment pair.
    pub fn pair_bodies(&self, k: usize) -> (usize, usize, bool) {
        if k < self.self_pairs.len() {
            let (a, b) = self.self_pairs[k];
            (a, b, false)
        } else {
            let (a, b) = self.env_pairs[k - self.self_pairs.len()];
            (a, b, true)
        }
    }

    /// The bounding sphere of a body in its own frame (link or root): centre and radius.
    pub fn body_sphere(&self, body: usize) -> (Point3<f64>, f64) {
        (self.bodies[body].center, self.bodies[body].radius)
    }

    fn placed(&self, link_poses: &[Isometry3<f64>]) -> Placed {
        let mut pl = Placed {
            offsets: vec![],
            poses: vec![],
            centers: vec![],
            body_centers: vec![],
        };
        self.place(link_poses, &mut pl);
        pl
    }

    fn lower_bound(&self, pl: &Placed, k: usize, exact_below: f64) -> f64 {
        let (a, b, _) = self.pair_bodies(k);
        let g = self.gap(pl, a, b);
        if g >= exact_below {
            return g;
        }
        // Only distances below `exact_below` are needed exactly: parry's contact query with
        // that prediction distance prunes its BVH beyond it (cheap against large meshes whose
        // bounding spheres overlap everything); a pair with nothing closer gets the bound.
        let bound = exact_below.max(g);
        let (ba, bb) = (&self.bodies[a], &self.bodies[b]);
        let mut best = bound;
        for (i, pa) in ba.parts.iter().enumerate() {
            let ia = pl.offsets[a] + i;
            for (j, pb) in bb.parts.iter().enumerate() {
                let ib = pl.offsets[b] + j;
                if (pl.centers[ia] - pl.centers[ib]).norm() - pa.radius - pb.radius >= best {
                    continue;
                }
                let d = match parry3d::query::contact(
                    &pl.poses[ia],
                    &*pa.shape,
                    &pl.poses[ib],
                    &*pb.shape,
                    best as f32,
                ) {
                    Ok(Some(c)) => (c.dist as f64).max(0.0),
                    Ok(None) => best,
                    Err(_) => match parry3d::query::distance(
                        &pl.poses[ia],
                        &*pa.shape,
                        &pl.poses[ib],
                        &*pb.shape,
                    ) {
                        Ok(d) => d.distance as f64,
                        Err(_) => 0.0, // unsupported pair: conservative
                    },
                };
                best = best.min(d);
            }
        }
        best
    }

    /// For every checked pair a lower bound on its distance at `link_poses`: the exact
    /// distance (f32 shapes) where the pair's bounding spheres are closer than `exact_below`,
    /// the bounding-sphere gap otherwise (negative gaps are clamped to 0 only when exact).
    pub fn pair_lower_bounds(
        &self,
        link_poses: &[Isometry3<f64>],
        exact_below: f64,
        out: &mut Vec<f64>,
    ) {
        let pl = self.placed(link_poses);
        out.clear();
        out.extend((0..self.pair_count()).map(|k| self.lower_bound(&pl, k, exact_below)));
    }

    /// Deepest penetration (m, ≥ 0) of pair `k` at `link_poses`: parry contact depth over the
    /// parts; 0 where the pair does not overlap or the shapes have no contact query.
    pub fn pair_penetration(&self, link_poses: &[Isometry3<f64>], k: usize) -> f64 {
        let pl = self.placed(link_poses);
        let (a, b, _) = self.pair_bodies(k);
        let (ba, bb) = (&self.bodies[a], &self.bodies[b]);
        let mut depth = 0.0f64;
        for (i, pa) in ba.parts.iter().enumerate() {
            let ia = pl.offsets[a] + i;
            for (j, pb) in bb.parts.iter().enumerate() {
                let ib = pl.offsets[b] + j;
                if (pl.centers[ia] - pl.centers[ib]).norm() - pa.radius - pb.radius > 0.0 {
                    continue;
                }
                if let Ok(Some(c)) = parry3d::query::contact(
                    &pl.poses[ia],
                    &*pa.shape,
                    &pl.poses[ib],
                    &*pb.shape,
                    0.0,
                ) {
                    depth = depth.max(-(c.dist as f64));
                }
            }
        }
        depth
    }

    /// [`CollisionModel::pair_lower_bounds`] for one pair.
    pub fn pair_lower_bound(
        &self,
        link_poses: &[Isometry3<f64>],
        k: usize,
        exact_below: f64,
    ) -> f64 {
        let pl = self.placed(link_poses);
        self.lower_bound(&pl, k, exact_below)
    }
}

/// Parent/child link pairs across a joint, where a link without collision geometry is skipped
/// over (so `wrist_3_link` and a tool link hanging off `tool0` count as adjacent).
pub fn adjacent_geometric_links(robot: &Robot) -> Vec<(LinkId, LinkId)> {
    let has_geom = |l: LinkId| !robot.links[l].collisions.is_empty();
    let parent = |l: LinkId| robot.links[l].parent_joint.map(|j| robot.joints[j].parent);
    let mut out = Vec::new();
    for l in 0..robot.links.len() {
        if let Some(p) = parent(l) {
            out.push((p, l));
        }
        if !has_geom(l) {
            continue;
        }
        let mut p = parent(l);
        let mut guard = 0;
        while let Some(pp) = p {
            if has_geom(pp) || guard > robot.links.len() {
                if has_geom(pp) {
                    out.push((pp, l));
                }
                break;
            }
            p = parent(pp);
            guard += 1;
        }
    }
    out.sort();
    out.dedup();
    out
}
