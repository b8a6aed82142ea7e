//! The validation scene of a cell description: the robot with its tool and flange-mounted
//! sensors, the cell's obstacles and the located part, and the arm's kinematics.

use super::Scene;
use crate::collision::{Acm, AcmSampling, Attachment, CollisionModel, Obstacle};
use crate::plan::ArmKinematics;
use crate::robot::{GeometrySpec, Robot, UrdfOptions};
use cell_types::cell::{CellDescription, Mount};
use nalgebra::Isometry3;

/// What to put in the scene.
#[derive(Debug, Clone, Default)]
pub struct CellSceneOptions {
    /// The cell tool on the flange (`[[tools]] name`); none: the flange is the TCP.
    pub tool: Option<String>,
    /// The located part: its `[[parts]] name` and `T_base_part`.
    pub part: Option<(String, Isometry3<f64>)>,
    /// The state the part was found in (one of its `states`): its components join the part's
    /// body. `None`: the base mesh alone.
    pub part_state: Option<String>,
    /// Random configurations for the never/always-colliding self pairs (0: adjacency only).
    pub acm_samples: usize,
    pub seed: u64,
}

/// The body name of a located part in the collision model; its fitted components are
/// `part:<part>/<component>`, checked with the part's margin too.
pub fn part_body_name(part: &str) -> String {
    format!("part:{part}")
}

/// Build the scene, the arm and the tool's `T_flange_tcp` for a cell description.
pub fn cell_scene(
    cell: &CellDescription,
    options: &CellSceneOptions,
) -> Result<(Scene, ArmKinematics, Isometry3<f64>), String> {
    let file = cell.path.display().to_string();
    let robot = Robot::from_urdf_file(
        &cell.robot.urdf,
        &UrdfOptions {
            package_root: cell.robot.package_root.clone(),
            ..Default::default()
        },
    )
    .map_err(|e| format!("{file}: robot.urdf: {e}"))?;
    let arm = ArmKinematics::new(
        &robot,
        &cell.robot.base_link,
        &cell.robot.flange_link,
        cell.robot.kinematics.as_deref(),
    )
    .map_err(|e| format!("{file}: robot: {e}"))?;
    let poses0 = robot
        .link_poses(&vec![0.0; robot.dof()])
        .map_err(|e| e.to_string())?;
    let t_root_base = poses0[arm.chain.base];
    let mut obstacles: Vec<Obstacle> = cell
        .obstacles
        .iter()
        .map(|o| Obstacle {
            name: o.name.clone(),
            geometry: GeometrySpec::from(&o.shape),
            pose: t_root_base * o.pose.iso(),
        })
        .collect();
    let mut part_body = None;
    if let Some((name, t_base_part)) = &options.part {
        let part = cell.part(name).ok_or_else(|| {
            let known: Vec<&str> = cell.parts.iter().map(|p| p.name.as_str()).collect();
            format!(
                "part `{name}` is not in {file} (parts: {})",
                known.join(", ")
            )
        })?;
        let body = part_body_name(name);
        obstacles.push(Obstacle {
            name: body.clone(),
            geometry: GeometrySpec::Mesh {
                path: part.mesh.clone(),
                scale: [1.0; 3],
            },
            pose: t_root_base * t_base_part,
        });
        if let Some(state) = &options.part_state {
            let st = part.require_state(state)?;
            for c in &st.components {
                let comp = part
                    .component(c)
                    .ok_or_else(|| format!("{file}: parts.{name}: no component `{c}`"))?;
                obstacles.push(Obstacle {
                    name: format!("{body}/{c}"),
                    geometry: GeometrySpec::Mesh {
                        path: comp.mesh.clone(),
                        scale: [1.0; 3],
                    },
                    pose: t_root_base * t_base_part * comp.pose.iso(),
                });
            }
        }
        part_body = Some(body);
    }
    let flange = &cell.robot.flange_link;
    let mut attachments = Vec::new();
    let mut t_flange_tcp = Isometry3::identity();
    if let Some(name) = &options.tool {
        let tool = cell.tool(name).ok_or_else(|| {
            let known: Vec<&str> = cell.tools.iter().map(|t| t.name.as_str()).collect();
            format!(
                "tool `{name}` is not in {file} (tools: {})",
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            )
        })?;
        t_flange_tcp = *tool.tcp.iso();
        if let Some(mesh) = &tool.mesh {
            attachments.push(Attachment {
                name: tool.name.clone(),
                link: flange.clone(),
                geometry: GeometrySpec::Mesh {
                    path: mesh.clone(),
                    scale: [1.0; 3],
                },
                origin: Isometry3::identity(),
                touch_links: vec![],
            });
        }
        for s in &tool.shapes {
            attachments.push(Attachment {
                name: format!("{}/{}", tool.name, s.name),
                link: flange.clone(),
                geometry: GeometrySpec::from(&s.shape),
                origin: *s.pose.iso(),
                touch_links: vec![],
            });
        }
    }
    for s in &cell.sensors {
        if let (Mount::Flange, Some(size)) = (s.mount, s.collision_box) {
            attachments.push(Attachment {
                name: s.name.clone(),
                link: flange.clone(),
                geometry: GeometrySpec::from(&cell_types::cell::Shape::Box { size }),
                origin: s.pose.as_ref().map_or(Isometry3::identity(), |p| *p.iso()),
                touch_links: vec![],
            });
        }
    }
    // Tool and sensor sit on the flange: they may touch the link the flange is fixed to.
    let mut carrier = robot
        .require_link(flange)
        .map_err(|e| format!("{file}: robot.flange_link: {e}"))?;
    while robot.links[carrier].collisions.is_empty() {
        match robot.links[carrier].parent_joint {
            Some(j) => carrier = robot.joints[j].parent,
            None => break,
        }
    }
    for a in &mut attachments {
        a.touch_links.push(robot.links[carrier].name.clone());
    }
    let mut model = CollisionModel::new(&robot, &obstacles, &attachments)
        .map_err(|e| format!("{file}: {e}"))?;
    // Tool and sensor on one flange are one rigid assembly.
    let mut rigid = Acm::new();
    for (i, a) in attachments.iter().enumerate() {
        for b in &attachments[i + 1..] {
            rigid.allow(&a.name, &b.name, crate::collision::Reason::Attached);
        }
    }
    model.allow(&rigid);
    let known_owned: Vec<String> = model.known_names().iter().map(|s| s.to_string()).collect();
    let known: Vec<&str> = known_owned.iter().map(String::as_str).collect();
    if let Some(srdf) = &cell.robot.srdf {
        let a = Acm::from_srdf_file(srdf, &known).map_err(|e| e.to_string())?;
        model.allow(&a);
    }
    if options.acm_samples > 0 {
        let a = model.sample_acm(&AcmSampling {
            samples: options.acm_samples,
            seed: options.seed,
            ..Default::default()
        });
        model.allow(&a);
    }
    let scene = Scene::new(model, &arm, part_body)?;
    Ok((scene, arm, t_flange_tcp))
}
