//! Command-line interface: one module per command, each with its own arguments and `run`.
//!
//! Every command prints human-readable text by default and exactly one JSON document on stdout
//! with `--json`. Logs go to stderr. Errors are returned to `main`, which prints them and exits 1.

use clap::{Parser, Subcommand};

pub mod calib_cmd;
pub mod calibrate;
pub mod check;
pub mod demo;
pub mod pose_eval;
pub mod pose_localize;
pub mod program_import;
pub mod program_time;
pub mod robot_check;
pub mod robot_fk;
pub mod robot_ik;
pub mod serve;
pub mod sim_cmd;

#[derive(Parser, Debug)]
#[command(name = "cell", version, about = "Robot-cell integration controller")]
pub struct Cli {
    /// Print exactly one JSON document on stdout instead of human-readable text.
    #[arg(long, global = true)]
    pub json: bool,
    /// More log output on stderr (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Robot model: forward/inverse kinematics and collision checks.
    #[command(subcommand)]
    Robot(RobotCommand),
    /// Hand-eye calibration and calibration-target detection.
    #[command(subcommand)]
    Calib(calib_cmd::CalibCommand),
    /// The hand-eye calibration routine: plan views, move, capture, solve, verify, write.
    Calibrate(calibrate::CalibrateArgs),
    /// Pose estimation of parts in point clouds.
    #[command(subcommand)]
    Pose(PoseCommand),
    /// The simulated cell: world, sensors and the UR controller emulator.
    Sim(sim_cmd::SimArgs),
    /// Offline programs and joint paths.
    #[command(subcommand)]
    Program(ProgramCommand),
    /// Validate a program of the cell on the located part, without moving the robot.
    Check(check::CheckArgs),
    /// The startup service: connect and supervise the cell, run jobs, serve the operator API.
    Serve(serve::ServeArgs),
    /// The whole cell in-process against the simulated cell: startup, calibration, capture,
    /// localization, validation, execution, and a report against the ground truth.
    Demo(demo::DemoArgs),
}

#[derive(Subcommand, Debug)]
pub enum RobotCommand {
    /// Pose of a link in the URDF root frame.
    Fk(robot_fk::FkArgs),
    /// All inverse-kinematics solutions for a pose.
    Ik(robot_ik::IkArgs),
    /// Collision and clearance for joint configurations in a cell.
    Check(robot_check::CheckArgs),
}

#[derive(Subcommand, Debug)]
pub enum PoseCommand {
    /// Pose of a model (mesh or cloud) in a scene cloud.
    Localize(pose_localize::LocalizeArgs),
    /// Localization accuracy, success rates and timings over simulated scenes of the demo parts.
    Eval(pose_eval::EvalArgs),
}

#[derive(Subcommand, Debug)]
pub enum ProgramCommand {
    /// Time-parameterize a joint path under velocity and acceleration limits.
    Time(program_time::TimeArgs),
    /// Import a URScript program or a CSV pose list into the program format.
    Import(program_import::ImportArgs),
}

pub fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let json = cli.json;
    match cli.command {
        Command::Robot(RobotCommand::Fk(a)) => robot_fk::run(&a, json),
        Command::Robot(RobotCommand::Ik(a)) => robot_ik::run(&a, json),
        Command::Robot(RobotCommand::Check(a)) => robot_check::run(&a, json),
        Command::Calib(c) => calib_cmd::run(&c, json),
        Command::Calibrate(a) => calibrate::run(&a, json),
        Command::Pose(PoseCommand::Localize(a)) => pose_localize::run(&a, json),
        Command::Pose(PoseCommand::Eval(a)) => pose_eval::run(&a, json),
        Command::Program(ProgramCommand::Time(a)) => program_time::run(&a, json),
        Command::Sim(a) => sim_cmd::run(&a, json),
        Command::Check(a) => check::run(&a, json),
        Command::Demo(a) => demo::run(&a, json),
        Command::Program(ProgramCommand::Import(a)) => program_import::run(&a, json),
        Command::Serve(a) => serve::run(&a, json),
    }
}

/// Print a JSON document (with `--json`) or the human-readable text.
pub fn emit(json: bool, doc: &serde_json::Value, text: impl FnOnce() -> String) {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(doc).expect("a JSON value always serializes")
        );
    } else {
        println!("{}", text());
    }
}
