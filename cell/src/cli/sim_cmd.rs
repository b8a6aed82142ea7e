//! `cell sim CELL.toml [--bind ADDR] [--seed N]`: run the simulated cell (rapier world, UR
//! controller emulator on the real UR ports, simulated sensors) until SIGINT/SIGTERM.
//!
//! `cell sim render CELL.toml --out DIR [--seed N] [--sensor NAME] [--joints q1,..,q6]`: write
//! one capture of a simulated sensor (cloud.ply, intensity.png, depth.png, labels.png,
//! intrinsics.json, capture.json, ground_truth.json) so a person can look at what it sees.
//!
//! `cell sim dataset CELL.toml --scenes N --out DIR [--seed S] [--sensor NAME] [--scale F]
//! [--split NAME]`: write N domain-randomized images of the cell's parts in the BOP format
//! (`sim::dataset`), in parallel, with a progress bar on stderr.

use super::robot_fk::parse_joints;
use crate::pose::io::ply;
use anyhow::Context;
use cell_types::cell::CellDescription;
use cell_types::Pose;
use serde_json::json;
use sim::cell::{GroundTruth, SimCell};
use sim::controller::{ControllerConfig, EmulatorConfig};
use sim::sensors::SimSensorDevice;
use sim::world::World;
use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Metres per unit of `depth.png` (0.1 mm; 0 = no measurement).
pub const DEPTH_SCALE: f64 = 1e-4;

#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SimArgs {
    #[command(subcommand)]
    pub command: Option<SimCommand>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(clap::Subcommand, Debug)]
pub enum SimCommand {
    /// Write one capture of a simulated sensor (PLY, PNGs, intrinsics and ground-truth JSON).
    Render(RenderArgs),
    /// Write a domain-randomized BOP dataset of the cell's parts (training data for the
    /// learned initial pose estimate).
    Dataset(DatasetArgs),
}

#[derive(clap::Args, Debug)]
pub struct DatasetArgs {
    /// The cell description.
    pub cell: PathBuf,
    /// Number of images, each its own randomized cell.
    #[arg(long)]
    pub scenes: usize,
    /// Output folder (new or empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the randomization; image i depends only on (seed, i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sensor whose measurement model and intrinsics are used (default: the first).
    #[arg(long)]
    pub sensor: Option<String>,
    /// Image scale against the sensor's resolution, in (0, 1].
    #[arg(long, default_value_t = 0.5)]
    pub scale: f64,
    /// BOP split folder (train, val, test).
    #[arg(long, default_value = "train")]
    pub split: String,
}

/// `cell sim CELL.toml`: run the simulated cell.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The cell description.
    pub cell: Option<PathBuf>,
    /// Address every server listens on.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: IpAddr,
    /// Seed of the part placement and the sensor noise (default: `[sim] seed`, else 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Added to every standard port (dashboard 29999, script 30001-30003, RTDE 30004), to run
    /// several simulated cells on one address.
    #[arg(long, default_value_t = 0, conflicts_with = "ephemeral_ports")]
    pub port_offset: u16,
    /// Let the OS pick free ports (printed at start): for tests.
    #[arg(long)]
    pub ephemeral_ports: bool,
}

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// The cell description.
    pub cell: PathBuf,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the part placement and the sensor noise (default: `[sim] seed`, else 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Sensor to render (default: the first in the cell description).
    #[arg(long)]
    pub sensor: Option<String>,
    /// Robot joints (rad, URDF order), comma separated (default: the UR home pose).
    #[arg(long, allow_hyphen_values = true)]
    pub joints: Option<String>,
}

pub fn run(args: &SimArgs, json: bool) -> anyhow::Result<()> {
    match &args.command {
        Some(SimCommand::Render(r)) => render(r, json),
        Some(SimCommand::Dataset(d)) => dataset(d, json),
        None => run_cell(&args.run, json),
    }
}

fn load(cell: &Path) -> anyhow::Result<CellDescription> {
    CellDescription::load(cell).map_err(|e| anyhow::anyhow!("{e}"))
}

fn pose_json(p: &Pose) -> serde_json::Value {
    serde_json::to_value(p).unwrap_or(serde_json::Value::Null)
}

fn fmt_pose(p: &Pose) -> String {
    let t = p.translation();
    let q = p.quaternion_xyzw();
    format!(
        "t = [{:.4}, {:.4}, {:.4}] m, q = [{:.4}, {:.4}, {:.4}, {:.4}]",
        t[0], t[1], t[2], q[0], q[1], q[2], q[3]
    )
}

fn ground_truth_text(gt: &GroundTruth) -> String {
    let mut s = format!("ground truth (frame {}, seed {}):\n", gt.frame, gt.seed);
    for (name, p) in &gt.parts {
        s += &format!("  T_base_part[{name}]: {}\n", fmt_pose(p));
        if let Some(state) = gt.part_states.get(name) {
            s += &format!("  state[{name}]: {state}\n");
        }
    }
    if let Some(t) = &gt.t_base_target {
        s += &format!("  T_base_target: {}\n", fmt_pose(t));
    }
    for (name, c) in &gt.sensors {
        if let Some(f) = &c.t_flange_camera {
            s += &format!("  T_flange_camera[{name}]: {}\n", fmt_pose(f));
        }
        s += &format!("  T_base_camera[{name}]: {}\n", fmt_pose(&c.t_base_camera));
    }
    s
}

fn emulator_config(args: &RunArgs) -> anyhow::Result<EmulatorConfig> {
    if args.ephemeral_ports {
        return Ok(EmulatorConfig::ephemeral(args.bind));
    }
    let port = |p: u16| {
        p.checked_add(args.port_offset).with_context(|| {
            format!(
                "--port-offset {}: port {p} + offset exceeds 65535",
                args.port_offset
            )
        })
    };
    Ok(EmulatorConfig {
        bind: args.bind,
        dashboard_port: port(29999)?,
        script_ports: vec![port(30001)?, port(30002)?, port(30003)?],
        rtde_port: port(30004)?,
        ..Default::default()
    })
}

fn run_cell(args: &RunArgs, json: bool) -> anyhow::Result<()> {
    let Some(path) = &args.cell else {
        anyhow::bail!("cell sim: missing CELL.toml (usage: cell sim CELL.toml [--bind ADDR] [--seed N], or cell sim render CELL.toml --out DIR)");
    };
    let desc = load(path)?;
    let cfg = emulator_config(args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async move {
        use tokio::signal::unix::{signal, SignalKind};
        // Install the handlers before announcing the addresses, so a supervisor that signals
        // as soon as it has read them never kills the process uncleanly.
        let mut term = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
        let mut int = signal(SignalKind::interrupt()).context("cannot watch SIGINT")?;
        let cell = SimCell::start(&desc, args.seed, cfg)
            .await
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let e = cell.emulator();
        let gt = cell.ground_truth();
        let doc = json!({
            "cell": path.display().to_string(),
            "dashboard": e.dashboard_addr.to_string(),
            "script": e.script_addrs.iter().map(|a| a.to_string()).collect::<Vec<_>>(),
            "rtde": e.rtde_addr.to_string(),
            "sensors": cell.sensor_names(),
            "ground_truth": serde_json::to_value(&gt)?,
        });
        super::emit(json, &doc, || {
            format!(
                "simulated cell {} running\n  dashboard {}\n  script    {}\n  RTDE      {}\n{}(Ctrl-C or SIGTERM stops it)",
                path.display(),
                e.dashboard_addr,
                e.script_addrs
                    .iter()
                    .map(|a| a.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                e.rtde_addr,
                ground_truth_text(&gt)
            )
        });
        let which = tokio::select! {
            _ = term.recv() => "SIGTERM",
            _ = int.recv() => "SIGINT",
        };
        tracing::info!("{which}: stopping the simulated cell");
        eprintln!("{which}: simulated cell stopped");
        cell.shutdown();
        Ok(())
    })
}

fn write_png(path: &Path, img: image::DynamicImage) -> anyhow::Result<()> {
    img.save(path)
        .with_context(|| format!("{}: cannot write", path.display()))
}

fn write_json(path: &Path, v: &serde_json::Value) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)? + "\n")
        .with_context(|| format!("{}: cannot write", path.display()))
}

fn dataset(args: &DatasetArgs, json: bool) -> anyhow::Result<()> {
    let desc = load(&args.cell)?;
    let cfg = sim::dataset::DatasetConfig {
        scenes: args.scenes,
        seed: args.seed,
        sensor: args.sensor.clone(),
        scale: args.scale,
        split: args.split.clone(),
    };
    let bar = indicatif::ProgressBar::new(args.scenes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} images (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("rendering");
    let started = std::time::Instant::now();
    let summary = sim::dataset::generate(&desc, &cfg, &args.out, &|| bar.inc(1))
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.cell.display()))?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    let doc = json!({ "dataset": serde_json::to_value(&summary)?, "seconds": seconds });
    super::emit(json, &doc, || {
        format!(
            "wrote {} images ({}×{}) to {}/{}: {} part instances, {} visible; objects: {} ({seconds:.1} s)",
            summary.images,
            summary.width,
            summary.height,
            summary.out.display(),
            summary.split,
            summary.instances,
            summary.visible_instances,
            summary
                .objects
                .iter()
                .map(|o| format!("{} = {}", o.obj_id, o.name))
                .collect::<Vec<_>>()
                .join(", ")
        )
    });
    Ok(())
}

fn render(args: &RenderArgs, json: bool) -> anyhow::Result<()> {
    let desc = load(&args.cell)?;
    let mut world = World::new(&desc, args.seed)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.cell.display()))?;
    let dof = world.joints().len();
    let q = match &args.joints {
        Some(text) => {
            let q = parse_joints(text)?;
            if q.len() != dof {
                anyhow::bail!(
                    "--joints: {} values given, the robot of {} has {dof} joints",
                    q.len(),
                    args.cell.display()
                );
            }
            q
        }
        None if dof == 6 => ControllerConfig::default().initial_q.to_vec(),
        None => vec![0.0; dof],
    };
    world.set_joint_targets(&q)?;
    world.step(0.0);
    let name = match &args.sensor {
        Some(n) => n.clone(),
        None => world
            .sensors()
            .first()
            .map(|s| s.name.clone())
            .with_context(|| format!("{}: no [[sensors]] to render", args.cell.display()))?,
    };
    let gt = GroundTruth::of(&world);
    let world = Arc::new(Mutex::new(world));
    let mut dev = SimSensorDevice::new(world, &name, None)
        .map_err(|e| anyhow::anyhow!("{}: --sensor: {e}", args.cell.display()))?;
    let (c, time) = dev.render_capture()?;

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let out = |f: &str| args.out.join(f);
    let (w, h) = (c.width, c.height);
    ply::write(
        out("cloud.ply"),
        &c.cloud,
        None,
        ply::Format::BinaryLittleEndian,
    )?;
    let gray =
        image::GrayImage::from_raw(w, h, c.intensity.clone()).context("intensity image size")?;
    write_png(&out("intensity.png"), gray.into())?;
    let depth: Vec<u16> = c
        .depth
        .iter()
        .map(|&z| {
            let d = (z as f64 / DEPTH_SCALE).round();
            if z.is_finite() && d >= 1.0 && d <= u16::MAX as f64 {
                d as u16
            } else {
                0
            }
        })
        .collect();
    let depth_img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, depth)
        .context("depth image size")?;
    write_png(&out("depth.png"), depth_img.into())?;
    if c.label_names.len() <= 256 {
        let l: Vec<u8> = c.labels.iter().map(|&l| l as u8).collect();
        let img = image::GrayImage::from_raw(w, h, l).context("label image size")?;
        write_png(&out("labels.png"), img.into())?;
    } else {
        let img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, c.labels.clone())
            .context("label image size")?;
        write_png(&out("labels.png"), img.into())?;
    }
    write_json(
        &out("intrinsics.json"),
        &serde_json::to_value(&c.intrinsics)?,
    )?;
    let valid = c.depth.iter().filter(|z| z.is_finite()).count();
    let info = drivers::sensor::Sensor::info(&dev);
    let capture = json!({
        "sensor": name,
        "info": info,
        "width": w,
        "height": h,
        "time": time,
        "seed": gt.seed,
        "depth_scale": DEPTH_SCALE,
        "depth_invalid": 0,
        "valid_pixels": valid,
        "labels": c.label_names,
        "camera_frame": name,
    });
    write_json(&out("capture.json"), &capture)?;
    let mut gt_doc = serde_json::to_value(&gt)?;
    if let Some(o) = gt_doc.as_object_mut() {
        o.insert("captured_sensor".into(), json!(name));
        if let Some(s) = gt.sensors.get(&name) {
            o.insert("T_base_camera".into(), pose_json(&s.t_base_camera));
            if let Some(f) = &s.t_flange_camera {
                o.insert("T_flange_camera".into(), pose_json(f));
            }
        }
    }
    write_json(&out("ground_truth.json"), &gt_doc)?;
    let files = [
        "cloud.ply",
        "intensity.png",
        "depth.png",
        "labels.png",
        "intrinsics.json",
        "capture.json",
        "ground_truth.json",
    ];
    let doc = json!({
        "out": args.out.display().to_string(),
        "sensor": name,
        "files": files,
        "width": w,
        "height": h,
        "valid_pixels": valid,
        "depth_scale": DEPTH_SCALE,
        "joints": q,
    });
    super::emit(json, &doc, || {
        format!(
            "rendered `{name}` ({w}×{h}, {valid} valid pixels, {:.1} %) into {}:\n  {}\n  depth.png: 16-bit, {} m per unit (0 = no measurement)",
            100.0 * valid as f64 / (w as f64 * h as f64),
            args.out.display(),
            files.join(", "),
            DEPTH_SCALE
        )
    });
    Ok(())
}
