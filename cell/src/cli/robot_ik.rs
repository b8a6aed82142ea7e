//! `cell robot ik URDF --pose POSE.json [--link L] [--base B] [--kinematics ur5e]`: all
//! inverse-kinematics solutions for `T_base_link` (base default: the URDF root).
//!
//! Analytic for UR-type chains (found from the chain, or named with `--kinematics`), numeric
//! (damped least squares, multi-start) otherwise. Solutions respect the joint limits.

use super::robot_fk::load_robot;
use anyhow::Context;
use cell_types::Pose;
use programs::robot::{NumericIk, NumericIkOptions, Turns, UrIk};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct IkArgs {
    /// The robot's URDF file.
    pub urdf: PathBuf,
    /// Target pose file (`T_base_link`; any of the three pose forms).
    #[arg(long)]
    pub pose: PathBuf,
    /// The link to place (default: the chain tip).
    #[arg(long)]
    pub link: Option<String>,
    /// The frame the pose is given in (default: the URDF root).
    #[arg(long)]
    pub base: Option<String>,
    /// Analytic IK family (ur3, ur5, ur10, ur3e, ur5e, ur10e, ur16e); found from the chain if
    /// it has the UR structure, numeric IK otherwise.
    #[arg(long)]
    pub kinematics: Option<String>,
    /// Every ±2π copy of each solution inside the limits, not only the one nearest zero.
    #[arg(long)]
    pub all_turns: bool,
    /// Folder that `package://NAME/...` mesh paths are resolved against.
    #[arg(long)]
    pub package_root: Option<PathBuf>,
}

pub fn run(args: &IkArgs, json: bool) -> anyhow::Result<()> {
    let robot = load_robot(&args.urdf, args.package_root.as_deref())?;
    let text = std::fs::read_to_string(&args.pose)
        .with_context(|| format!("{}: cannot read the pose file", args.pose.display()))?;
    let pose: Pose =
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", args.pose.display()))?;
    let tip = match &args.link {
        Some(l) => robot.require_link(l)?,
        None => robot
            .default_tip()
            .with_context(|| format!("{}: --link", args.urdf.display()))?,
    };
    let base = match &args.base {
        Some(b) => robot.require_link(b)?,
        None => robot.root,
    };
    let chain = programs::robot::Chain::new(&robot, base, tip)?;
    let target = *pose.iso();
    let (method, solutions): (&str, Vec<Vec<f64>>) =
        match UrIk::from_chain(&chain, args.kinematics.as_deref()) {
            Ok(ik) => {
                let turns = if args.all_turns {
                    Turns::All
                } else {
                    Turns::Nearest
                };
                (
                    "analytic",
                    ik.solve_within_limits(&target, turns)?
                        .into_iter()
                        .map(|s| s.to_vec())
                        .collect(),
                )
            }
            Err(e) if args.kinematics.is_some() => {
                return Err(anyhow::anyhow!("--kinematics: {e}"))
            }
            Err(e) => {
                tracing::info!("numeric IK ({e})");
                let ik = NumericIk::new(&chain, NumericIkOptions::default());
                ("numeric", ik.solve_many(&target, 64)?)
            }
        };
    let doc = serde_json::json!({
        "solutions": solutions,
        "joints": chain.joint_names,
        "base": chain.base_name,
        "link": chain.tip_name,
        "method": method,
    });
    crate::cli::emit(json, &doc, || {
        let mut s = format!(
            "{} {method} IK solution(s) for T_{}_{} (joints: {}):",
            solutions.len(),
            chain.base_name,
            chain.tip_name,
            chain.joint_names.join(", ")
        );
        for q in &solutions {
            let v: Vec<String> = q.iter().map(|x| format!("{x:.6}")).collect();
            s.push_str(&format!("\n  [{}]", v.join(", ")));
        }
        s
    });
    Ok(())
}
