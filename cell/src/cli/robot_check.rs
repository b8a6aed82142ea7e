//! `cell robot check CELL.toml --configs CONFIGS.json`: collision and clearance for each joint
//! configuration of the cell's robot against itself (with the allowed-collision matrix), the
//! cell's obstacles and the mounted tool.
//!
//! `CONFIGS.json`: `{ "joints": [[q1, ...], ...] }` (radians, the robot's active joints in URDF
//! order) → `{ "results": [{ "collision", "min_distance", "pairs": [["link", "other"], ...] }],
//! "seconds" }`.

use anyhow::{bail, Context};
use cell_types::cell::CellDescription;
use nalgebra::Isometry3;
use programs::collision::{Acm, AcmSampling, Attachment, CollisionModel, Obstacle, QueryOptions};
use programs::robot::{GeometrySpec, Robot, UrdfOptions};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// The cell description (cell.toml).
    pub cell: PathBuf,
    /// Joint configurations: `{ "joints": [[q1, ...], ...] }` in radians.
    #[arg(long)]
    pub configs: PathBuf,
    /// Safety margin (m): closer pairs count as colliding.
    #[arg(long, default_value_t = 0.0)]
    pub margin: f64,
    /// Clearances are searched up to this distance (m); farther ones report it.
    #[arg(long, default_value_t = 1.0)]
    pub max_distance: f64,
    /// Mount this tool of the cell on the flange (default: the only tool, if there is one).
    #[arg(long)]
    pub tool: Option<String>,
    /// SRDF whose `<disable_collisions>` pairs are not checked (default: `robot.srdf` of the cell).
    #[arg(long)]
    pub srdf: Option<PathBuf>,
    /// Allowed-collision matrix cache (JSON): loaded if it exists, else sampled and written.
    #[arg(long)]
    pub acm: Option<PathBuf>,
    /// Random configurations sampled for the never/always-colliding pairs (0: adjacency only).
    #[arg(long, default_value_t = 10_000)]
    pub acm_samples: usize,
    /// Seed of the ACM sampling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Configs {
    joints: Vec<Vec<f64>>,
}

fn read_configs(path: &Path, dof: usize, names: &[&str]) -> anyhow::Result<Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let c: Configs = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
    for (i, q) in c.joints.iter().enumerate() {
        if q.len() != dof {
            bail!(
                "{}: joints[{i}]: expected {dof} joint values ({}), got {}",
                path.display(),
                names.join(", "),
                q.len()
            );
        }
    }
    Ok(c.joints)
}

/// Build the cell's collision model: robot, obstacles (moved from `base_link` to the URDF root)
/// and the mounted tool's geometry on the flange link.
pub fn build_model(cell: &CellDescription, args: &CheckArgs) -> anyhow::Result<CollisionModel> {
    let opts = UrdfOptions {
        package_root: cell.robot.package_root.clone(),
        ..Default::default()
    };
    let robot =
        Robot::from_urdf_file(&cell.robot.urdf, &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
    let base = robot
        .require_link(&cell.robot.base_link)
        .map_err(|e| anyhow::anyhow!("{}: robot.base_link: {e}", cell.path.display()))?;
    robot
        .require_link(&cell.robot.flange_link)
        .map_err(|e| anyhow::anyhow!("{}: robot.flange_link: {e}", cell.path.display()))?;
    // T_root_baselink (base_link is fixed to the root in any sane cell; taken at q = 0).
    let t_root_base = robot
        .link_poses(&vec![0.0; robot.dof()])
        .map_err(|e| anyhow::anyhow!("{e}"))?[base];
    let obstacles: Vec<Obstacle> = cell
        .obstacles
        .iter()
        .map(|o| Obstacle {
            name: o.name.clone(),
            geometry: GeometrySpec::from(&o.shape),
            pose: t_root_base * o.pose.iso(),
        })
        .collect();
    let tool = match &args.tool {
        Some(name) => Some(cell.tools.iter().find(|t| &t.name == name).ok_or_else(|| {
            let known: Vec<&str> = cell.tools.iter().map(|t| t.name.as_str()).collect();
            anyhow::anyhow!(
                "--tool {name}: no such tool in {} (tools: {})",
                cell.path.display(),
                known.join(", ")
            )
        })?),
        None if cell.tools.len() == 1 => cell.tools.first(),
        None => None,
    };
    let mut attachments = Vec::new();
    if let Some(t) = tool {
        let mut add = |name: String, geometry: GeometrySpec, origin: Isometry3<f64>| {
            attachments.push(Attachment {
                name,
                link: cell.robot.flange_link.clone(),
                geometry,
                origin,
                touch_links: vec![],
            })
        };
        if let Some(mesh) = &t.mesh {
            add(
                t.name.clone(),
                GeometrySpec::Mesh {
                    path: mesh.clone(),
                    scale: [1.0; 3],
                },
                Isometry3::identity(),
            );
        }
        for s in &t.shapes {
            add(
                format!("{}/{}", t.name, s.name),
                GeometrySpec::from(&s.shape),
                *s.pose.iso(),
            );
        }
    }
    // The tool sits on the flange: it may touch the link the flange is fixed to.
    let flange = robot
        .require_link(&cell.robot.flange_link)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut carrier = flange;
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
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let known_owned: Vec<String> = model.known_names().iter().map(|s| s.to_string()).collect();
    let known: Vec<&str> = known_owned.iter().map(String::as_str).collect();
    if let Some(srdf) = args.srdf.as_ref().or(cell.robot.srdf.as_ref()) {
        let a = Acm::from_srdf_file(srdf, &known).map_err(|e| anyhow::anyhow!("{e}"))?;
        model.allow(&a);
    }
    let sampled = match &args.acm {
        Some(p) if p.exists() => Some(Acm::load(p, &known).map_err(|e| anyhow::anyhow!("{e}"))?),
        _ if args.acm_samples > 0 => {
            let a = model.sample_acm(&AcmSampling {
                samples: args.acm_samples,
                seed: args.seed,
                ..Default::default()
            });
            if let Some(p) = &args.acm {
                a.save(p, &robot.name).map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            Some(a)
        }
        _ => None,
    };
    if let Some(a) = sampled {
        model.allow(&a);
    }
    Ok(model)
}

pub fn run(args: &CheckArgs, json: bool) -> anyhow::Result<()> {
    if !(args.margin.is_finite() && args.margin >= 0.0) {
        bail!(
            "--margin {}: must be a finite distance >= 0 (m)",
            args.margin
        );
    }
    if !(args.max_distance.is_finite() && args.max_distance > 0.0) {
        bail!(
            "--max-distance {}: must be a finite distance > 0 (m)",
            args.max_distance
        );
    }
    let cell = CellDescription::load(&args.cell).map_err(|e| anyhow::anyhow!("{e}"))?;
    let model = build_model(&cell, args)?;
    let names = model.robot().active_joint_names();
    let configs = read_configs(&args.configs, model.robot().dof(), &names)?;
    let q_opts = QueryOptions {
        margin: args.margin,
        max_distance: args.max_distance,
        ..Default::default()
    };
    let start = std::time::Instant::now();
    let mut results = Vec::with_capacity(configs.len());
    for (i, q) in configs.iter().enumerate() {
        let r = model
            .check(q, &q_opts)
            .map_err(|e| anyhow::anyhow!("{}: joints[{i}]: {e}", args.configs.display()))?;
        results.push(r);
    }
    let seconds = start.elapsed().as_secs_f64();
    let doc = serde_json::json!({
        "results": results.iter().map(|r| serde_json::json!({
            "collision": r.collision,
            "min_distance": r.min_distance,
            "pairs": r.pairs,
        })).collect::<Vec<_>>(),
        "seconds": seconds,
    });
    crate::cli::emit(json, &doc, || {
        let mut s = String::new();
        for (i, r) in results.iter().enumerate() {
            if r.collision {
                let pairs: Vec<String> = r
                    .pairs
                    .iter()
                    .map(|p| format!("{} / {}", p[0], p[1]))
                    .collect();
                s += &format!("config {i}: COLLISION: {}\n", pairs.join(", "));
            } else {
                s += &format!(
                    "config {i}: free, clearance {:.1} mm{}\n",
                    r.min_distance * 1000.0,
                    r.closest
                        .as_ref()
                        .map_or(String::new(), |p| format!(" ({} / {})", p[0], p[1]))
                );
            }
        }
        let n = results.iter().filter(|r| r.collision).count();
        s += &format!(
            "{n} of {} configurations in collision; checked in {:.3} ms",
            results.len(),
            seconds * 1e3
        );
        s
    });
    if results.iter().any(|r| r.collision) {
        tracing::info!("some configurations collide");
    }
    Ok(())
}
