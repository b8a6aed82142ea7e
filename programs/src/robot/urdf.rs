//! Reading a [`Robot`] from URDF (with `urdf-rs`), validating it, and resolving mesh paths.
//!
//! Every error names the file, the line of the element where one is known, the element
//! (`joint 'elbow_joint'`, `link 'base_link' collision 2`) and what is wrong.

use super::model::*;
use super::RobotError;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// How to read a URDF.
#[derive(Clone, Debug)]
pub struct UrdfOptions {
    /// Where `package://NAME/rest` mesh paths are looked up: `<root>/NAME/rest`, then
    /// `<root>/rest`. Without it, such paths are an error.
    pub package_root: Option<PathBuf>,
    /// Check that every mesh file exists (default true).
    pub check_meshes: bool,
}

impl Default for UrdfOptions {
    fn default() -> Self {
        UrdfOptions {
            package_root: None,
            check_meshes: true,
        }
    }
}

const JOINT_TYPES: [&str; 6] = [
    "fixed",
    "revolute",
    "continuous",
    "prismatic",
    "floating",
    "planar",
];

/// Line numbers of the `<link>` and `<joint>` elements, by name, from a first XML pass.
struct Lines {
    links: HashMap<String, u32>,
    joints: HashMap<String, u32>,
}

impl Robot {
    /// Read a URDF file. Relative mesh paths are resolved against the file's folder.
    pub fn from_urdf_file(path: &Path, options: &UrdfOptions) -> Result<Robot, RobotError> {
        let text = std::fs::read_to_string(path).map_err(|e| RobotError::Urdf {
            location: path.display().to_string(),
            element: "file".into(),
            message: format!("cannot read: {e}"),
        })?;
        Robot::from_urdf_str(&text, path, options)
    }

    /// Read a URDF from a string; `path` names the source in errors and its folder is where
    /// relative mesh paths are resolved.
    pub fn from_urdf_str(
        text: &str,
        path: &Path,
        options: &UrdfOptions,
    ) -> Result<Robot, RobotError> {
        let file = path.display().to_string();
        let lines = prepass(text, &file)?;
        let parsed = urdf_rs::read_from_string(text).map_err(|e| RobotError::Urdf {
            location: file.clone(),
            element: "robot".into(),
            message: format!("invalid URDF: {e}"),
        })?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        build(parsed, path, &file, &lines, &base_dir, options)
    }
}

fn prepass(text: &str, file: &str) -> Result<Lines, RobotError> {
    let doc = roxmltree::Document::parse(text).map_err(|e| RobotError::Urdf {
        location: file.to_string(),
        element: "XML".into(),
        message: e.to_string(),
    })?;
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(RobotError::Urdf {
            location: file.to_string(),
            element: format!("<{}>", root.tag_name().name()),
            message: "the root element must be <robot>".into(),
        });
    }
    let mut lines = Lines {
        links: HashMap::new(),
        joints: HashMap::new(),
    };
    for node in root.children().filter(|n| n.is_element()) {
        let line = doc.text_pos_at(node.range().start).row;
        let loc = format!("{file}:{line}");
        match node.tag_name().name() {
            "link" => {
                let Some(name) = node.attribute("name") else {
                    return Err(RobotError::Urdf {
                        location: loc,
                        element: "link".into(),
                        message: "missing attribute 'name'".into(),
                    });
                };
                if lines.links.insert(name.to_string(), line).is_some() {
                    return Err(RobotError::Urdf {
                        location: loc,
                        element: format!("link '{name}'"),
                        message: "defined twice".into(),
                    });
                }
                for g in node.descendants().filter(|n| n.has_tag_name("geometry")) {
                    let shapes: Vec<_> = g.children().filter(|n| n.is_element()).collect();
                    let gline = doc.text_pos_at(g.range().start).row;
                    if shapes.len() != 1 {
                        return Err(RobotError::Urdf {
                            location: format!("{file}:{gline}"),
                            element: format!("link '{name}' geometry"),
                            message: format!("expected exactly one shape, got {}", shapes.len()),
                        });
                    }
                    let shape = shapes[0].tag_name().name();
                    if !["box", "cylinder", "sphere", "mesh"].contains(&shape) {
                        return Err(RobotError::Urdf {
                            location: format!("{file}:{gline}"),
                            element: format!("link '{name}' geometry"),
                            message: format!(
                                "unknown shape <{shape}> (expected box, cylinder, sphere or mesh)"
                            ),
                        });
                    }
                }
            }
            "joint" => {
                let Some(name) = node.attribute("name") else {
                    return Err(RobotError::Urdf {
                        location: loc,
                        element: "joint".into(),
                        message: "missing attribute 'name'".into(),
                    });
                };
                let element = format!("joint '{name}'");
                if lines.joints.insert(name.to_string(), line).is_some() {
                    return Err(RobotError::Urdf {
                        location: loc,
                        element,
                        message: "defined twice".into(),
                    });
                }
                let kind = node.attribute("type").unwrap_or("");
                if !JOINT_TYPES.contains(&kind) {
                    return Err(RobotError::Urdf {
                        location: loc,
                        element,
                        message: format!(
                            "unknown joint type '{kind}' (expected fixed, revolute, continuous, prismatic, floating or planar)"
                        ),
                    });
                }
                for tag in ["parent", "child"] {
                    let link = node
                        .children()
                        .find(|n| n.has_tag_name(tag))
                        .and_then(|n| n.attribute("link"));
                    if link.is_none() {
                        return Err(RobotError::Urdf {
                            location: loc,
                            element,
                            message: format!("missing <{tag} link=\"...\"/>"),
                        });
                    }
                }
                if (kind == "revolute" || kind == "prismatic")
                    && !node.children().any(|n| n.has_tag_name("limit"))
                {
                    return Err(RobotError::Urdf {
                        location: loc,
                        element,
                        message: format!(
                            "a {kind} joint needs a <limit lower upper effort velocity/>"
                        ),
                    });
                }
            }
            _ => {}
        }
    }
    Ok(lines)
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn pose_to_iso(p: &urdf_rs::Pose) -> Option<Isometry3<f64>> {
    if !finite3(&p.xyz) || !finite3(&p.rpy) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    ))
}

fn origin_error(p: &urdf_rs::Pose) -> String {
    format!(
        "origin is not finite (xyz = [{} {} {}], rpy = [{} {} {}])",
        p.xyz[0], p.xyz[1], p.xyz[2], p.rpy[0], p.rpy[1], p.rpy[2]
    )
}

/// Resolve a URDF mesh filename to a path on disk.
pub fn resolve_mesh_path(
    filename: &str,
    base_dir: &Path,
    options: &UrdfOptions,
) -> Result<PathBuf, String> {
    if let Some(rest) = filename.strip_prefix("package://") {
        let Some(root) = &options.package_root else {
            return Err(format!(
                "mesh '{filename}' uses package:// but no package root is set"
            ));
        };
        let (package, inner) = rest.split_once('/').unwrap_or((rest, ""));
        let first = root.join(package).join(inner);
        if !options.check_meshes || first.is_file() {
            return Ok(first);
        }
        let second = root.join(inner);
        if second.is_file() {
            return Ok(second);
        }
        return Err(format!(
            "mesh '{filename}' not found (tried {} and {})",
            first.display(),
            second.display()
        ));
    }
    let path = if let Some(p) = filename.strip_prefix("file://") {
        PathBuf::from(p)
    } else {
        let p = Path::new(filename);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            base_dir.join(p)
        }
    };
    if options.check_meshes && !path.is_file() {
        return Err(format!(
            "mesh file '{filename}' not found (looked at {})",
            path.display()
        ));
    }
    Ok(path)
}

fn geometry(
    g: &urdf_rs::Geometry,
    origin: &urdf_rs::Pose,
    base_dir: &Path,
    options: &UrdfOptions,
) -> Result<Geometry, String> {
    let origin = pose_to_iso(origin).ok_or_else(|| origin_error(origin))?;
    let positive = |what: &str, v: f64| -> Result<f64, String> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(format!("{what} must be a positive finite number, got {v}"))
        }
    };
    let spec = match g {
        urdf_rs::Geometry::Box { size } => {
            for (i, &s) in size.iter().enumerate() {
                positive(&format!("box size[{i}]"), s)?;
            }
            GeometrySpec::Box { size: size.0 }
        }
        urdf_rs::Geometry::Cylinder { radius, length } => GeometrySpec::Cylinder {
            radius: positive("cylinder radius", *radius)?,
            length: positive("cylinder length", *length)?,
        },
        urdf_rs::Geometry::Sphere { radius } => GeometrySpec::Sphere {
            radius: positive("sphere radius", *radius)?,
        },
        urdf_rs::Geometry::Capsule { .. } => {
            return Err("capsule is not a URDF 1.0 shape (use a cylinder and two spheres)".into())
        }
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
            if !finite3(&scale) || scale.contains(&0.0) {
                return Err(format!(
                    "mesh scale must be finite and non-zero, got {scale:?}"
                ));
            }
            GeometrySpec::Mesh {
                path: resolve_mesh_path(filename, base_dir, options)?,
                scale,
            }
        }
    };
    Ok(Geometry { origin, spec })
}

fn build(
    parsed: urdf_rs::Robot,
    path: &Path,
    file: &str,
    lines: &Lines,
    base_dir: &Path,
    options: &UrdfOptions,
) -> Result<Robot, RobotError> {
    let link_loc = |name: &str| match lines.links.get(name) {
        Some(l) => format!("{file}:{l}"),
        None => file.to_string(),
    };
    let joint_loc = |name: &str| match lines.joints.get(name) {
        Some(l) => format!("{file}:{l}"),
        None => file.to_string(),
    };
    if parsed.links.is_empty() {
        return Err(RobotError::Urdf {
            location: file.to_string(),
            element: "robot".into(),
            message: "has no <link>".into(),
        });
    }

    let mut links = Vec::with_capacity(parsed.links.len());
    let mut link_ids: HashMap<&str, LinkId> = HashMap::new();
    for (id, l) in parsed.links.iter().enumerate() {
        link_ids.insert(l.name.as_str(), id);
        let mut collisions = Vec::new();
        for (k, c) in l.collision.iter().enumerate() {
            collisions.push(geometry(&c.geometry, &c.origin, base_dir, options).map_err(
                |message| RobotError::Urdf {
                    location: link_loc(&l.name),
                    element: format!("link '{}' collision {}", l.name, k + 1),
                    message,
                },
            )?);
        }
        let mut visuals = Vec::new();
        for (k, v) in l.visual.iter().enumerate() {
            visuals.push(geometry(&v.geometry, &v.origin, base_dir, options).map_err(
                |message| RobotError::Urdf {
                    location: link_loc(&l.name),
                    element: format!("link '{}' visual {}", l.name, k + 1),
                    message,
                },
            )?);
        }
        links.push(Link {
            name: l.name.clone(),
            collisions,
            visuals,
            parent_joint: None,
        });
    }

    let joint_ids: HashMap<&str, JointId> = parsed
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| (j.name.as_str(), i))
        .collect();
    let mut joints = Vec::with_capacity(parsed.joints.len());
    for (id, j) in parsed.joints.iter().enumerate() {
        let err = |message: String| RobotError::Urdf {
            location: joint_loc(&j.name),
            element: format!("joint '{}'", j.name),
            message,
        };
        let kind = match j.joint_type {
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            urdf_rs::JointType::Floating => JointKind::Floating,
            urdf_rs::JointType::Planar => JointKind::Planar,
            urdf_rs::JointType::Spherical => {
                return Err(err(
                    "unknown joint type 'spherical' (not a URDF joint type)".into(),
                ))
            }
        };
        let parent = *link_ids
            .get(j.parent.link.as_str())
            .ok_or_else(|| err(format!("parent link '{}' is not defined", j.parent.link)))?;
        let child = *link_ids
            .get(j.child.link.as_str())
            .ok_or_else(|| err(format!("child link '{}' is not defined", j.child.link)))?;
        if parent == child {
            return Err(err(format!("link '{}' is its own parent", j.parent.link)));
        }
        let origin = pose_to_iso(&j.origin).ok_or_else(|| err(origin_error(&j.origin)))?;
        let a = j.axis.xyz;
        if !finite3(&a) {
            return Err(err(format!(
                "axis is not finite ({} {} {})",
                a[0], a[1], a[2]
            )));
        }
        let av = Vector3::new(a[0], a[1], a[2]);
        let axis = if kind.is_movable() || kind == JointKind::Planar {
            if av.norm() < 1e-9 {
                return Err(err("axis is zero".into()));
            }
            Unit::new_normalize(av)
        } else {
            Unit::try_new(av, 1e-9).unwrap_or(Vector3::x_axis())
        };
        let limits = match kind {
            JointKind::Revolute | JointKind::Prismatic | JointKind::Continuous => {
                let l = &j.limit;
                for (what, v) in [
                    ("lower", l.lower),
                    ("upper", l.upper),
                    ("velocity", l.velocity),
                    ("effort", l.effort),
                ] {
                    if !v.is_finite() {
                        return Err(err(format!("limit {what} is not finite ({v})")));
                    }
                }
                if kind != JointKind::Continuous && l.lower > l.upper {
                    return Err(err(format!(
                        "limit lower ({}) is above upper ({})",
                        l.lower, l.upper
                    )));
                }
                if l.velocity < 0.0 || l.effort < 0.0 {
                    return Err(err("limit velocity and effort must not be negative".into()));
                }
                if kind == JointKind::Continuous
                    && l.lower == 0.0
                    && l.upper == 0.0
                    && l.velocity == 0.0
                {
                    None
                } else {
                    Some(JointLimits {
                        lower: l.lower,
                        upper: l.upper,
                        velocity: l.velocity,
                        effort: l.effort,
                    })
                }
            }
            _ => None,
        };
        let mimic = match &j.mimic {
            None => None,
            Some(m) => {
                let master = *joint_ids
                    .get(m.joint.as_str())
                    .ok_or_else(|| err(format!("mimic joint '{}' is not defined", m.joint)))?;
                let multiplier = m.multiplier.unwrap_or(1.0);
                let offset = m.offset.unwrap_or(0.0);
                if !multiplier.is_finite() || !offset.is_finite() {
                    return Err(err("mimic multiplier/offset is not finite".into()));
                }
                if master == id {
                    return Err(err("mimics itself".into()));
                }
                Some(Mimic {
                    joint: master,
                    multiplier,
                    offset,
                })
            }
        };
        if links[child].parent_joint.is_some() {
            let other = &parsed.joints[links[child].parent_joint.unwrap_or(0)].name;
            return Err(err(format!(
                "link '{}' has two parents (also the child of joint '{other}')",
                j.child.link
            )));
        }
        links[child].parent_joint = Some(id);
        joints.push(Joint {
            name: j.name.clone(),
            kind,
            parent,
            child,
            origin,
            axis,
            limits,
            mimic,
        });
    }

    // Mimic masters must be movable joints that are not mimics themselves.
    for j in &joints {
        if let Some(m) = &j.mimic {
            let master = &joints[m.joint];
            if !j.kind.is_movable() {
                return Err(RobotError::Urdf {
                    location: joint_loc(&j.name),
                    element: format!("joint '{}'", j.name),
                    message: format!("a {} joint cannot mimic", j.kind.urdf_name()),
                });
            }
            if !master.kind.is_movable() || master.mimic.is_some() {
                return Err(RobotError::Urdf {
                    location: joint_loc(&j.name),
                    element: format!("joint '{}'", j.name),
                    message: format!(
                        "mimics '{}', which is not a movable, non-mimic joint",
                        master.name
                    ),
                });
            }
        }
    }

    let roots: Vec<LinkId> = (0..links.len())
        .filter(|&l| links[l].parent_joint.is_none())
        .collect();
    if roots.is_empty() {
        return Err(RobotError::Urdf {
            location: file.to_string(),
            element: "robot".into(),
            message: "the joints form a cycle: every link has a parent, so there is no root link"
                .into(),
        });
    }
    if roots.len() > 1 {
        let names: Vec<&str> = roots.iter().map(|&l| links[l].name.as_str()).collect();
        return Err(RobotError::Urdf {
            location: link_loc(names[1]),
            element: "robot".into(),
            message: format!(
                "several root links (links without a parent joint): {}",
                names.join(", ")
            ),
        });
    }
    let root = roots[0];
    let mut children = vec![Vec::new(); links.len()];
    for (id, j) in joints.iter().enumerate() {
        children[j.parent].push(id);
    }
    let mut topo_order = Vec::with_capacity(links.len());
    topo_order.push(root);
    let mut k = 0;
    while k < topo_order.len() {
        let l = topo_order[k];
        for &j in &children[l] {
            topo_order.push(joints[j].child);
        }
        k += 1;
    }
    if topo_order.len() != links.len() {
        let mut seen = vec![false; links.len()];
        for &l in &topo_order {
            seen[l] = true;
        }
        let cyc: Vec<&str> = (0..links.len())
            .filter(|&l| !seen[l])
            .map(|l| links[l].name.as_str())
            .collect();
        return Err(RobotError::Urdf {
            location: link_loc(cyc[0]),
            element: format!("link '{}'", cyc[0]),
            message: format!(
                "the joints form a cycle through links {} (not reachable from the root '{}')",
                cyc.join(", "),
                links[root].name
            ),
        });
    }

    let mut active_joints = Vec::new();
    let mut q_index = vec![None; joints.len()];
    for (id, j) in joints.iter().enumerate() {
        if j.kind.is_movable() && j.mimic.is_none() {
            q_index[id] = Some(active_joints.len());
            active_joints.push(id);
        }
    }
    Ok(Robot {
        name: parsed.name,
        source: path.to_path_buf(),
        links,
        joints,
        root,
        active_joints,
        q_index,
        topo_order,
        children,
    })
}
