//! The simulated cell: a rapier3d world built from a `cell.toml` description.
//!
//! - the robot from its URDF (rapier3d-urdf, kinematic multibody joints driven to the commanded
//!   joint positions every step), fixed root at the robot's `base_link`;
//! - the obstacles, the parts (CAD mesh colliders) at seeded random poses around their
//!   `[sim] part_placement`, the calibration board, the world-mounted sensors' housings;
//! - ground truth in f64 from the project's robot model (every `T_base_link`), `T_base_part`,
//!   `T_base_target`, `T_flange_camera` / `T_base_camera`;
//! - contacts between robot links and anything else, by name.
//!
//! The rapier world frame is the robot's `base_link` frame (called `base` below, as in every
//! pose of `cell.toml`). Same description and seed ⇒ same world, bit for bit.

pub mod monitor;
pub mod shapes;

use crate::sensors::{self, Capture, Checker, Instance, Material, MeshBvh, Model, Scene};
use cell_types::cell::{CellDescription, Mount, SensorKind, Shape};
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use programs::mesh::TriMesh;
use programs::robot::{GeometrySpec, Robot, UrdfOptions};
use rand::{Rng, SeedableRng};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};
use std::collections::HashMap;
use std::sync::Arc;

/// Thickness of the simulated calibration board (m); its printed face is the target frame's
/// `z = 0` plane, the board body lies on `z ∈ [0, BOARD_THICKNESS]`, so it is seen from −z.
pub const BOARD_THICKNESS: f64 = 0.005;

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("{0}")]
    Robot(String),
    #[error("{file}: {message}")]
    Mesh { file: String, message: String },
    #[error("{field}: {message}")]
    Description { field: String, message: String },
}

/// A part as placed in the simulated cell.
#[derive(Clone)]
pub struct PlacedPart {
    pub name: String,
    pub t_base_part: Isometry3<f64>,
    /// The base mesh (frame `part`); the fitted components are further static objects.
    pub mesh: Arc<TriMesh>,
    /// The state it was spawned in (`[sim] part_placement.state`, else the part's first
    /// state); `None` for a part without states.
    pub state: Option<String>,
}

/// A sensor of the simulated cell (its true mounting pose).
#[derive(Clone, Debug)]
pub struct SimSensor {
    pub name: String,
    pub kind: SensorKind,
    pub mount: Mount,
    /// `T_flange_camera` (flange mount) or `T_base_camera` (world mount).
    pub pose: Isometry3<f64>,
    pub intrinsics: Intrinsics,
    pub model: Model,
}

struct StaticObject {
    name: String,
    pose: Isometry3<f64>,
    mesh: Arc<MeshBvh>,
    material: Material,
    checker: Option<Checker>,
}

pub struct World {
    pub seed: u64,
    robot: Robot,
    base_link_name: String,
    flange_link: usize,
    /// `T_base_root` of the URDF root link.
    t_base_root: Isometry3<f64>,
    q: Vec<f64>,
    q_cmd: Vec<f64>,
    time: f64,
    parts: Vec<PlacedPart>,
    t_base_target: Option<Isometry3<f64>>,
    board: Option<Checker>,
    sensors: Vec<SimSensor>,
    statics: Vec<StaticObject>,
    /// Per robot link: meshes of its visuals, `T_link_visual`.
    link_visuals: Vec<Vec<(Isometry3<f64>, Arc<MeshBvh>)>>,
    // rapier
    physics: PhysicsWorld,
    /// Per active joint (q order): the multibody joint handle.
    joint_handles: Vec<MultibodyJointHandle>,
    /// Collider → (name, is a robot link).
    collider_names: HashMap<ColliderHandle, (String, bool)>,
    link_bodies: Vec<(String, RigidBodyHandle)>,
}

fn iso32(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.coords;
    let t = p.translation.vector;
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32).normalize(),
    )
}

fn mesh_shape(m: &TriMesh) -> Result<SharedShape, String> {
    let v: Vec<Vector> = m
        .vertices
        .iter()
        .map(|p| Vector::new(p[0] as f32, p[1] as f32, p[2] as f32))
        .collect();
    SharedShape::trimesh(v, m.triangles.clone()).map_err(|e| format!("{e:?}"))
}

pub(crate) fn shape_mesh(shape: &Shape) -> Result<TriMesh, WorldError> {
    Ok(match shape {
        Shape::Box { size } => shapes::box_mesh(*size),
        Shape::Sphere { radius } => shapes::sphere_mesh(*radius, 24, 12),
        Shape::Cylinder { radius, length } => shapes::cylinder_mesh(*radius, *length, 32),
        Shape::Mesh { path, scale } => {
            programs::mesh::load_mesh(path, *scale).map_err(|e| WorldError::Mesh {
                file: path.display().to_string(),
                message: e.to_string(),
            })?
        }
    })
}

fn geometry_mesh(g: &GeometrySpec) -> Result<TriMesh, WorldError> {
    Ok(match g {
        GeometrySpec::Box { size } => shapes::box_mesh(*size),
        GeometrySpec::Sphere { radius } => shapes::sphere_mesh(*radius, 24, 12),
        GeometrySpec::Cylinder { radius, length } => shapes::cylinder_mesh(*radius, *length, 32),
        GeometrySpec::Mesh { path, scale } => {
            programs::mesh::load_mesh(path, *scale).map_err(|e| WorldError::Mesh {
                file: path.display().to_string(),
                message: e.to_string(),
            })?
        }
    })
}

/// Default intrinsics of a simulated sensor kind, with the model and image size from the
/// sensor's `settings` (`model = "d415" | "d435"`, `width`, `height`).
fn sensor_model(s: &cell_types::cell::Sensor) -> (Intrinsics, Model) {
    let get = |k: &str| {
        s.settings
            .as_ref()
            .and_then(|t| t.get(k))
            .and_then(|v| v.as_integer())
    };
    match s.kind {
        SensorKind::Realsense => {
            let m = s
                .settings
                .as_ref()
                .and_then(|t| t.get("model"))
                .and_then(|v| v.as_str());
            let rs = if m == Some("d415") {
                sensors::Realsense::d415()
            } else {
                sensors::Realsense::d435()
            };
            let (w, h) = (
                get("width").unwrap_or(1280) as u32,
                get("height").unwrap_or(720) as u32,
            );
            let k = s.intrinsics.clone().unwrap_or_else(|| rs.intrinsics(w, h));
            (k, Model::Realsense(rs))
        }
        kind => {
            let (w, h) = (
                get("width").unwrap_or(1280) as u32,
                get("height").unwrap_or(1024) as u32,
            );
            let k = s.intrinsics.clone().unwrap_or(Intrinsics {
                width: Some(w),
                height: Some(h),
                ..Intrinsics::pinhole(
                    1250.0,
                    1250.0,
                    (w as f64 - 1.0) / 2.0,
                    (h as f64 - 1.0) / 2.0,
                )
            });
            let model = if kind == SensorKind::StructuredLight {
                Model::StructuredLight(sensors::StructuredLight::default())
            } else {
                Model::Ideal
            };
            (k, model)
        }
    }
}

impl World {
    /// Build the world; `seed` overrides `[sim] seed`.
    pub fn new(desc: &CellDescription, seed: Option<u64>) -> Result<World, WorldError> {
        let seed = seed.or(desc.sim.as_ref().map(|s| s.seed)).unwrap_or(0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let opts = UrdfOptions {
            package_root: desc.robot.package_root.clone(),
            ..Default::default()
        };
        let robot = Robot::from_urdf_file(&desc.robot.urdf, &opts)
            .map_err(|e| WorldError::Robot(e.to_string()))?;
        let base_link =
            robot
                .link_id(&desc.robot.base_link)
                .ok_or_else(|| WorldError::Description {
                    field: "robot.base_link".into(),
                    message: format!(
                        "no link `{}` in {}",
                        desc.robot.base_link,
                        desc.robot.urdf.display()
                    ),
                })?;
        let flange_link =
            robot
                .link_id(&desc.robot.flange_link)
                .ok_or_else(|| WorldError::Description {
                    field: "robot.flange_link".into(),
                    message: format!(
                        "no link `{}` in {}",
                        desc.robot.flange_link,
                        desc.robot.urdf.display()
                    ),
                })?;
        let q = vec![0.0; robot.dof()];
        let poses = robot
            .link_poses(&q)
            .map_err(|e| WorldError::Robot(e.to_string()))?;
        let t_base_root = poses[base_link].inverse();

        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        let mut collider_names = HashMap::new();

        // Robot.
        let loader = UrdfLoaderOptions {
            make_roots_fixed: true,
            shift: iso32(&t_base_root),
            squeeze_empty_fixed_links: false,
            ..Default::default()
        };
        let (urdf_robot, urdf) = UrdfRobot::from_file(&desc.robot.urdf, loader, None)
            .map_err(|e| WorldError::Robot(format!("{}: {e}", desc.robot.urdf.display())))?;
        let link_names: Vec<String> = urdf_robot
            .links
            .iter()
            .map(|l| urdf.links[l.urdf_link_index].name.clone())
            .collect();
        let joint_names: Vec<String> = urdf_robot
            .joints
            .iter()
            .map(|j| urdf.joints[j.urdf_joint_index].name.clone())
            .collect();
        let handles = urdf_robot.insert_using_multibody_joints(
            &mut physics.bodies,
            &mut physics.colliders,
            &mut physics.multibody_joints,
            UrdfMultibodyOptions::JOINTS_ARE_KINEMATIC,
        );
        let mut link_bodies = Vec::new();
        for (name, lh) in link_names.iter().zip(&handles.links) {
            link_bodies.push((name.clone(), lh.body));
            for c in &lh.colliders {
                collider_names.insert(c.handle, (name.clone(), true));
            }
        }
        let mut joint_handles = Vec::new();
        for &j in &robot.active_joints {
            let name = &robot.joints[j].name;
            let h = joint_names
                .iter()
                .position(|n| n == name)
                .and_then(|k| handles.joints[k].joint)
                .ok_or_else(|| {
                    WorldError::Robot(format!("joint `{name}` has no rapier multibody joint"))
                })?;
            joint_handles.push(h);
        }
        let mut link_visuals = Vec::new();
        for link in &robot.links {
            let geoms = if link.visuals.is_empty() {
                &link.collisions
            } else {
                &link.visuals
            };
            let mut v = Vec::new();
            for g in geoms {
                v.push((g.origin, Arc::new(MeshBvh::new(&geometry_mesh(&g.spec)?))));
            }
            link_visuals.push(v);
        }

        let mut statics = Vec::new();
        let add_fixed = |physics: &mut PhysicsWorld,
                         names: &mut HashMap<ColliderHandle, (String, bool)>,
                         name: &str,
                         pose: &Isometry3<f64>,
                         mesh: &TriMesh|
         -> Result<(), WorldError> {
            let shape = mesh_shape(mesh).map_err(|m| WorldError::Mesh {
                file: name.into(),
                message: m,
            })?;
            let h = physics
                .colliders
                .insert(ColliderBuilder::new(shape).position(iso32(pose)).build());
            names.insert(h, (name.to_string(), false));
            Ok(())
        };
        for ob in &desc.obstacles {
            let mesh = shape_mesh(&ob.shape)?;
            add_fixed(
                &mut physics,
                &mut collider_names,
                &ob.name,
                &ob.pose.0,
                &mesh,
            )?;
            statics.push(StaticObject {
                name: ob.name.clone(),
                pose: ob.pose.0,
                mesh: Arc::new(MeshBvh::new(&mesh)),
                material: Material::default(),
                checker: None,
            });
        }
        // Parts at seeded poses.
        let mut parts = Vec::new();
        let placements = desc
            .sim
            .as_ref()
            .map(|s| s.part_placement.clone())
            .unwrap_or_default();
        for pl in &placements {
            let part = desc.part(&pl.part).ok_or_else(|| WorldError::Description {
                field: "sim.part_placement.part".into(),
                message: format!("no part named `{}`", pl.part),
            })?;
            let mesh =
                programs::mesh::load_mesh(&part.mesh, [1.0; 3]).map_err(|e| WorldError::Mesh {
                    file: part.mesh.display().to_string(),
                    message: e.to_string(),
                })?;
            let mut u = |s: f64| {
                if s > 0.0 {
                    rng.random_range(-s..=s)
                } else {
                    0.0
                }
            };
            let dt = Vector3::new(
                u(pl.spread.translation[0]),
                u(pl.spread.translation[1]),
                u(pl.spread.translation[2]),
            );
            let yaw = u(pl.spread.yaw);
            let a = pl.around.0;
            let t_base_part = Isometry3::from_parts(
                Translation3::from(a.translation.vector + dt),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * a.rotation,
            );
            add_fixed(
                &mut physics,
                &mut collider_names,
                &part.name,
                &t_base_part,
                &mesh,
            )?;
            statics.push(StaticObject {
                name: part.name.clone(),
                pose: t_base_part,
                mesh: Arc::new(MeshBvh::new(&mesh)),
                material: Material {
                    albedo: 0.7,
                    specular: false,
                },
                checker: None,
            });
            let state = pl
                .state
                .as_deref()
                .or(part.states.first().map(|s| s.name.as_str()));
            if let Some(state) = state {
                let st = part
                    .require_state(state)
                    .map_err(|message| WorldError::Description {
                        field: "sim.part_placement.state".into(),
                        message,
                    })?;
                for c in &st.components {
                    let comp = part.component(c).ok_or_else(|| WorldError::Description {
                        field: format!("parts.{}.states.{state}", part.name),
                        message: format!("no component named `{c}`"),
                    })?;
                    let cmesh = programs::mesh::load_mesh(&comp.mesh, [1.0; 3]).map_err(|e| {
                        WorldError::Mesh {
                            file: comp.mesh.display().to_string(),
                            message: e.to_string(),
                        }
                    })?;
                    let name = format!("{}/{}", part.name, comp.name);
                    let pose = t_base_part * comp.pose.0;
                    add_fixed(&mut physics, &mut collider_names, &name, &pose, &cmesh)?;
                    statics.push(StaticObject {
                        name,
                        pose,
                        mesh: Arc::new(MeshBvh::new(&cmesh)),
                        material: Material {
                            albedo: 0.7,
                            specular: false,
                        },
                        checker: None,
                    });
                }
            }
            parts.push(PlacedPart {
                name: part.name.clone(),
                t_base_part,
                mesh: Arc::new(mesh),
                state: state.map(String::from),
            });
        }
        // Calibration board.
        let (mut t_base_target, mut board) = (None, None);
        if let Some(ct) = &desc.calibration_target {
            let b = ct.board;
            let s = b.square;
            let pose = ct
                .pose
                .map(|p| p.0)
                .unwrap_or_else(|| Isometry3::translation(0.4, -0.4, 0.0));
            let mesh = shapes::cuboid_mesh(
                [-2.0 * s, -2.0 * s, 0.0],
                [
                    (b.cols as f64 + 1.0) * s,
                    (b.rows as f64 + 1.0) * s,
                    BOARD_THICKNESS,
                ],
            );
            add_fixed(
                &mut physics,
                &mut collider_names,
                "calibration_target",
                &pose,
                &mesh,
            )?;
            let checker = Checker {
                cols: b.cols,
                rows: b.rows,
                square: s,
            };
            statics.push(StaticObject {
                name: "calibration_target".into(),
                pose,
                mesh: Arc::new(MeshBvh::new(&mesh)),
                material: Material {
                    albedo: 0.9,
                    specular: false,
                },
                checker: Some(checker),
            });
            t_base_target = Some(pose);
            board = Some(checker);
        }
        // Sensors.
        let mut sensors = Vec::new();
        for s in &desc.sensors {
            let (intrinsics, model) = sensor_model(s);
            let pose = s.pose.map(|p| p.0).unwrap_or_else(|| match s.mount {
                Mount::Flange => Isometry3::translation(0.0, 0.08, 0.05),
                Mount::World => {
                    Isometry3::translation(0.5, 0.0, 1.5)
                        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                }
            });
            if intrinsics.width.is_none() || intrinsics.height.is_none() {
                return Err(WorldError::Description {
                    field: format!("sensors.{}.intrinsics", s.name),
                    message: "the simulated sensor needs `width` and `height` in its intrinsics"
                        .into(),
                });
            }
            sensors.push(SimSensor {
                name: s.name.clone(),
                kind: s.kind,
                mount: s.mount,
                pose,
                intrinsics,
                model,
            });
        }

        let mut world = World {
            seed,
            q: q.clone(),
            q_cmd: q,
            robot,
            base_link_name: desc.robot.base_link.clone(),
            flange_link,
            t_base_root,
            time: 0.0,
            parts,
            t_base_target,
            board,
            sensors,
            statics,
            link_visuals,
            physics,
            joint_handles,
            collider_names,
            link_bodies,
        };
        world.step(0.0);
        Ok(world)
    }

    /// Name of the frame every pose of the world is in (the robot's `base_link`).
    pub fn base_link(&self) -> &str {
        &self.base_link_name
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Joint positions (rad), active joints in URDF order.
    pub fn joints(&self) -> &[f64] {
        &self.q
    }

    /// Command joint positions; the next [`World::step`] drives the robot there.
    pub fn set_joint_targets(&mut self, q: &[f64]) -> Result<(), WorldError> {
        if q.len() != self.q.len() || q.iter().any(|v| !v.is_finite()) {
            return Err(WorldError::Description {
                field: "joints".into(),
                message: format!("expected {} finite joint values, got {q:?}", self.q.len()),
            });
        }
        self.q_cmd = q.to_vec();
        Ok(())
    }

    /// Advance by `dt` seconds: drive the multibody joints to the commanded positions, then run
    /// rapier's collision pipeline (contacts).
    pub fn step(&mut self, dt: f64) {
        for (i, h) in self.joint_handles.iter().enumerate() {
            if let Some((mb, link_id)) = self.physics.multibody_joints.get_mut(*h) {
                let Some(link) = mb.link(link_id) else {
                    continue;
                };
                let joint = link.joint();
                let locked = joint.data.locked_axes.bits();
                let ang = ((!(locked >> 3)) & 0b111).trailing_zeros() as usize;
                let lin = ((!locked) & 0b111).trailing_zeros() as usize;
                let prismatic = lin < 3;
                let cur = if prismatic {
                    joint.coords()[lin]
                } else {
                    joint.coords()[3 + ang.min(2)]
                };
                let mut disp = vec![0.0; mb.ndofs()];
                if let Some(d) = disp.get_mut(link.assembly_id()) {
                    *d = self.q_cmd[i] as f32 - cur;
                }
                mb.apply_displacements(&disp);
            }
        }
        // Forward kinematics of the multibody, then move the link bodies with `set_position`
        // so that rapier flags them and the collision pipeline moves their colliders.
        let mut new_poses = Vec::new();
        let mut done = std::collections::HashSet::new();
        for h in self.joint_handles.clone() {
            if let Some((mb, _)) = self.physics.multibody_joints.get_mut(h) {
                let root = mb.root().rigid_body_handle();
                if !done.insert(root) {
                    continue;
                }
                mb.forward_kinematics(&self.physics.bodies, false);
                new_poses.extend(
                    mb.links()
                        .map(|l| (l.rigid_body_handle(), *l.local_to_world())),
                );
            }
        }
        for (b, p) in new_poses {
            if let Some(body) = self.physics.bodies.get_mut(b) {
                body.set_position(p, false);
            }
        }
        self.q = self.q_cmd.clone();
        // Everything but the robot is fixed and the robot's joints are kinematic, so a step is
        // the joint drive above plus rapier's collision detection (broad and narrow phase).
        // (rapier 0.36's dynamics step panics on a multibody whose joints are all kinematic.)
        self.physics.detect_collisions(&(), &());
        self.time += dt.max(0.0);
    }

    /// `T_base_link` of every robot link (f64 ground truth from the robot model), by name.
    pub fn link_poses(&self) -> Vec<(String, Isometry3<f64>)> {
        let poses = self.robot.link_poses(&self.q).unwrap_or_default();
        self.robot
            .links
            .iter()
            .zip(poses)
            .map(|(l, p)| (l.name.clone(), self.t_base_root * p))
            .collect()
    }

    /// `T_base_link` of one link.
    pub fn t_base_link(&self, name: &str) -> Option<Isometry3<f64>> {
        let id = self.robot.link_id(name)?;
        let poses = self.robot.link_poses(&self.q).ok()?;
        Some(self.t_base_root * poses[id])
    }

    /// `T_base_link` as rapier holds it (f32), for cross-checks.
    pub fn rapier_link_pose(&self, name: &str) -> Option<Isometry3<f64>> {
        let (_, h) = self.link_bodies.iter().find(|(n, _)| n == name)?;
        let p = self.physics.bodies.get(*h)?.position();
        let t = p.translation;
        let r = p.rotation;
        Some(Isometry3::from_parts(
            Translation3::new(t.x as f64, t.y as f64, t.z as f64),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                r.w as f64, r.x as f64, r.y as f64, r.z as f64,
            )),
        ))
    }

    pub fn t_base_flange(&self) -> Isometry3<f64> {
        let poses = self.robot.link_poses(&self.q).unwrap_or_default();
        poses
            .get(self.flange_link)
            .map(|p| self.t_base_root * p)
            .unwrap_or_else(Isometry3::identity)
    }

    pub fn parts(&self) -> &[PlacedPart] {
        &self.parts
    }

    pub fn t_base_part(&self, name: &str) -> Option<Isometry3<f64>> {
        self.parts
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.t_base_part)
    }

    pub fn t_base_target(&self) -> Option<Isometry3<f64>> {
        self.t_base_target
    }

    pub fn board(&self) -> Option<Checker> {
        self.board
    }

    pub fn sensors(&self) -> &[SimSensor] {
        &self.sensors
    }

    pub fn sensor(&self, name: &str) -> Option<&SimSensor> {
        self.sensors.iter().find(|s| s.name == name)
    }

    /// `T_flange_camera` of a flange-mounted sensor.
    pub fn t_flange_camera(&self, name: &str) -> Option<Isometry3<f64>> {
        self.sensor(name)
            .filter(|s| s.mount == Mount::Flange)
            .map(|s| s.pose)
    }

    /// `T_base_camera` of any sensor (through the current flange pose for eye-in-hand).
    pub fn t_base_camera(&self, name: &str) -> Option<Isometry3<f64>> {
        let s = self.sensor(name)?;
        Some(match s.mount {
            Mount::Flange => self.t_base_flange() * s.pose,
            Mount::World => s.pose,
        })
    }

    /// Number of movable joints on the tree path between two links.
    fn movable_joints_between(&self, a: &str, b: &str) -> usize {
        let path = |name: &str| {
            let mut p = Vec::new();
            let mut l = self.robot.link_id(name);
            while let Some(id) = l {
                p.push(id);
                l = self.robot.links[id]
                    .parent_joint
                    .map(|j| self.robot.joints[j].parent);
            }
            p
        };
        let (pa, pb) = (path(a), path(b));
        let Some(&common) = pa.iter().find(|l| pb.contains(l)) else {
            return usize::MAX;
        };
        let count = |p: &[usize]| {
            p.iter()
                .take_while(|&&l| l != common)
                .filter(|&&l| {
                    self.robot.links[l]
                        .parent_joint
                        .is_some_and(|j| self.robot.joints[j].kind.is_movable())
                })
                .count()
        };
        count(&pa) + count(&pb)
    }

    /// Pairs (robot link, other object) in contact (penetration ≥ 0), sorted, deduplicated.
    /// Self contacts are included between links at least three movable joints apart (nearer
    /// links overlap by design at their joints).
    pub fn robot_contacts(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        for pair in self.physics.narrow_phase.contact_pairs() {
            let touching = pair
                .manifolds()
                .iter()
                .any(|m| m.points.iter().any(|p| p.dist <= 0.0));
            if !touching {
                continue;
            }
            let (Some(a), Some(b)) = (
                self.collider_names.get(&pair.collider1),
                self.collider_names.get(&pair.collider2),
            ) else {
                continue;
            };
            match (a.1, b.1) {
                (true, true) if self.movable_joints_between(&a.0, &b.0) < 3 => {}
                (true, _) => out.push((a.0.clone(), b.0.clone())),
                (false, true) => out.push((b.0.clone(), a.0.clone())),
                _ => {}
            }
        }
        out.sort();
        out.dedup();
        out
    }

    /// The scene as the sensors see it now (frame `base`).
    pub fn scene(&self) -> Scene {
        let mut labels = vec!["none".to_string()];
        let mut instances = Vec::new();
        for s in &self.statics {
            labels.push(s.name.clone());
            instances.push(Instance {
                mesh: s.mesh.clone(),
                pose: s.pose,
                label: (labels.len() - 1) as u16,
                material: s.material,
                checker: s.checker,
            });
        }
        for (link, pose) in self.robot.links.iter().zip(self.link_poses()) {
            if self.link_visuals[self.robot.link_id(&link.name).unwrap_or(0)].is_empty() {
                continue;
            }
            labels.push(link.name.clone());
            let label = (labels.len() - 1) as u16;
            for (origin, mesh) in &self.link_visuals[self.robot.link_id(&link.name).unwrap_or(0)] {
                instances.push(Instance {
                    mesh: mesh.clone(),
                    pose: pose.1 * origin,
                    label,
                    material: Material {
                        albedo: 0.5,
                        specular: true,
                    },
                    checker: None,
                });
            }
        }
        Scene::new(instances, labels)
    }

    /// Render one capture of a sensor at the current state.
    pub fn capture(&self, sensor: &str, frame_seed: u64) -> Option<Capture> {
        let s = self.sensor(sensor)?;
        let t = self.t_base_camera(sensor)?;
        let (w, h) = (s.intrinsics.width?, s.intrinsics.height?);
        Some(sensors::render(
            &self.scene(),
            &t,
            &s.intrinsics,
            w,
            h,
            &s.model,
            self.seed ^ frame_seed,
        ))
    }
}
