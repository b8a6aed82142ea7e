//! `cell robot fk URDF --joints q1,q2,… [--link L] [--package-root DIR]`: the pose of link L
//! (default: the chain tip) in the URDF root frame.

use anyhow::Context;
use cell_types::Pose;
use programs::robot::{Robot, UrdfOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct FkArgs {
    /// The robot's URDF file.
    pub urdf: PathBuf,
    /// Joint values (rad or m), comma separated, in URDF order of the chain root → link.
    #[arg(long, allow_hyphen_values = true)]
    pub joints: String,
    /// The link whose pose is wanted (default: the leaf with the most movable joints above it).
    #[arg(long)]
    pub link: Option<String>,
    /// Folder that `package://NAME/...` mesh paths are resolved against.
    #[arg(long)]
    pub package_root: Option<PathBuf>,
}

/// Parse `q1,q2,…` into numbers; every value must be finite.
pub fn parse_joints(text: &str) -> anyhow::Result<Vec<f64>> {
    let mut q = Vec::new();
    for (i, part) in text.split(',').enumerate() {
        let part = part.trim();
        let v: f64 = part
            .parse()
            .map_err(|_| anyhow::anyhow!("--joints: value {} ('{part}') is not a number", i + 1))?;
        if !v.is_finite() {
            anyhow::bail!("--joints: value {} ('{part}') is not finite", i + 1);
        }
        q.push(v);
    }
    Ok(q)
}

/// Load a URDF for a CLI command.
pub fn load_robot(
    urdf: &std::path::Path,
    package_root: Option<&std::path::Path>,
) -> anyhow::Result<Robot> {
    let options = UrdfOptions {
        package_root: package_root.map(PathBuf::from),
        ..Default::default()
    };
    Ok(Robot::from_urdf_file(urdf, &options)?)
}

pub fn run(args: &FkArgs, json: bool) -> anyhow::Result<()> {
    let robot = load_robot(&args.urdf, args.package_root.as_deref())?;
    let q = parse_joints(&args.joints)?;
    let tip = match &args.link {
        Some(l) => robot.require_link(l)?,
        None => robot
            .default_tip()
            .with_context(|| format!("{}: --link", args.urdf.display()))?,
    };
    let root = robot.links[robot.root].name.clone();
    let link = robot.links[tip].name.clone();
    let chain = robot.chain(&root, &link)?;
    let t_root_link = chain
        .try_fk(&q)
        .map_err(|e| anyhow::anyhow!("--joints: {e}"))?;
    let pose = Pose::from_isometry(t_root_link);
    let doc = serde_json::json!({ "pose": pose, "link": link, "frame": root });
    crate::cli::emit(json, &doc, || {
        format!(
            "T_{root}_{link}: {pose}\n(joints: {})",
            chain.joint_names.join(", ")
        )
    });
    Ok(())
}
