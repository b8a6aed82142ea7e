//! What the routine needs from `cell.toml`: the robot's IK and collision model, the sensor's
//! nominal mounting, the board and its nominal pose, the calibration file path.

use super::plan::{plan_views, Nominal, PlanOptions, PlannedView};
use super::routine::RoutineOptions;
use crate::cli::robot_check::{build_model, CheckArgs};
use anyhow::{anyhow, bail, Context};
use calib::synth::Board;
use calib::Setup;
use cell_types::cell::{CellDescription, Mount};
use cell_types::Intrinsics;
use nalgebra::Isometry3;
use programs::collision::CollisionModel;
use programs::robot::UrIk;
use std::path::PathBuf;
use std::time::Duration;

/// The cell as the routine sees it.
pub struct CellContext {
    pub model: CollisionModel,
    pub ik: UrIk,
    pub nominal: Nominal,
    pub board: Board,
    pub sensor: String,
    /// Where the calibration is written.
    pub calibration_path: PathBuf,
    /// `robot.urdf` name, for the calibration file.
    pub robot_id: String,
    flange: usize,
    /// `T_base_root`: the cell's `base_link` frame against the URDF root.
    t_base_root: Isometry3<f64>,
}

impl CellContext {
    /// `acm_samples`: random configurations for the allowed-collision matrix.
    pub fn new(
        cell: &CellDescription,
        sensor: Option<&str>,
        acm_samples: usize,
    ) -> anyhow::Result<CellContext> {
        let file = cell.path.display().to_string();
        let s = match sensor {
            Some(n) => cell.sensors.iter().find(|s| s.name == n).ok_or_else(|| {
                let known: Vec<&str> = cell.sensors.iter().map(|s| s.name.as_str()).collect();
                anyhow!(
                    "--sensor {n}: no such sensor in {file} (sensors: {})",
                    known.join(", ")
                )
            })?,
            None => match cell.sensors.as_slice() {
                [one] => one,
                [] => bail!("{file}: sensors: the cell has no sensor to calibrate"),
                many => bail!(
                    "{file}: the cell has {} sensors ({}); pick one with --sensor",
                    many.len(),
                    many.iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            },
        };
        let target = cell
            .calibration_target
            .as_ref()
            .ok_or_else(|| anyhow!("{file}: calibration_target: missing (board = {{ cols, rows, square }} and its nominal pose)"))?;
        let board = Board {
            cols: target.board.cols as usize,
            rows: target.board.rows as usize,
            square: target.board.square,
        };
        board
            .validate()
            .map_err(|e| anyhow!("{file}: calibration_target.board: {e}"))?;
        let setup = match s.mount {
            Mount::Flange => Setup::EyeInHand,
            Mount::World => Setup::EyeToHand,
        };
        let camera = s.pose.map(|p| p.0).ok_or_else(|| {
            anyhow!(
                "{file}: sensors.{}.pose: the nominal mounting pose is needed to plan the views",
                s.name
            )
        })?;
        let target_pose = target.pose.map(|p| p.0).ok_or_else(|| {
            anyhow!("{file}: calibration_target.pose: the nominal board pose is needed to plan the views")
        })?;
        let calibration_path = match &s.calibration {
            Some(p) => p.clone(),
            None => cell
                .path
                .parent()
                .unwrap_or(std::path::Path::new("."))
                .join("calibration")
                .join(format!("{}.json", s.name)),
        };
        let args = CheckArgs {
            cell: cell.path.clone(),
            configs: PathBuf::new(),
            margin: 0.0,
            max_distance: 1.0,
            tool: None,
            srdf: None,
            acm: None,
            acm_samples,
            seed: 1,
        };
        let model = build_model(cell, &args)?;
        let robot = model.robot();
        let chain = robot
            .chain(&cell.robot.base_link, &cell.robot.flange_link)
            .map_err(|e| anyhow!("{file}: robot: {e}"))?;
        let ik = UrIk::from_chain(&chain, cell.robot.kinematics.as_deref()).map_err(|e| {
            anyhow!("{file}: robot.kinematics: the routine needs the analytic UR IK: {e}")
        })?;
        let flange = robot
            .require_link(&cell.robot.flange_link)
            .map_err(|e| anyhow!("{e}"))?;
        let base = robot
            .require_link(&cell.robot.base_link)
            .map_err(|e| anyhow!("{e}"))?;
        let t_root_base = robot
            .link_poses(&vec![0.0; robot.dof()])
            .map_err(|e| anyhow!("{e}"))?[base];
        let robot_id = cell
            .robot
            .urdf
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| robot.name.clone());
        Ok(CellContext {
            model,
            ik,
            nominal: Nominal {
                setup,
                camera,
                target: target_pose,
            },
            board,
            sensor: s.name.clone(),
            calibration_path,
            robot_id,
            flange,
            t_base_root: t_root_base.inverse(),
        })
    }

    /// [`plan_views`] for this cell's robot, sensor mounting and board: the views and the
    /// reasons candidates were rejected.
    pub fn plan_views(
        &self,
        intrinsics: &Intrinsics,
        q_start: &[f64],
        opts: &PlanOptions,
    ) -> anyhow::Result<(Vec<PlannedView>, Vec<String>)> {
        plan_views(
            &self.ik,
            &self.model,
            &self.nominal,
            &self.board,
            intrinsics,
            q_start,
            opts,
        )
    }

    /// The routine's options for this cell: every 5th view held back for verification, 10 s
    /// for each capture, the robot's and the sensor's names for the calibration file.
    pub fn routine_options(&self) -> RoutineOptions {
        RoutineOptions {
            setup: self.nominal.setup,
            board: self.board,
            holdout_every: 5,
            capture_timeout: Duration::from_secs(10),
            robot_id: self.robot_id.clone(),
            sensor_name: self.sensor.clone(),
        }
    }

    /// `T_base_flange` of joint values (from the robot model).
    pub fn fk(&self, q: &[f64]) -> anyhow::Result<Isometry3<f64>> {
        let poses = self
            .model
            .robot()
            .link_poses(q)
            .context("forward kinematics")?;
        Ok(self.t_base_root * poses[self.flange])
    }
}
