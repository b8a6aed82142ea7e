//! The calibration routine end to end on the simulated world (structured-light sensor on the
//! flange, the demo cell's board): plan, move, capture, detect, solve, verify, write.

use calib::se3::pose_error;
use cell::calibrate::sim_adapter::{WorldMotion, WorldSensor};
use cell::calibrate::{execute, write_calibration, CellContext, PlanOptions, WriteOutcome};
use cell_types::cell::CellDescription;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use sim::world::World;
use std::path::Path;
use std::sync::{Arc, Mutex};

fn demo_cell() -> CellDescription {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    CellDescription::load(&p).unwrap()
}

#[test]
fn routine_on_the_simulated_cell_meets_the_quality_bar() {
    let desc = demo_cell();
    let mut ctx = CellContext::new(&desc, Some("zivid"), 500).unwrap();
    // The planner only needs the nominal mounting roughly: plan from one that is 4 mm and 1° off.
    ctx.nominal.camera *= Isometry3::from_parts(
        Translation3::new(0.004, -0.002, 0.001),
        UnitQuaternion::from_euler_angles(0.01, -0.012, 0.008),
    );
    let world = Arc::new(Mutex::new(World::new(&desc, None).unwrap()));
    let q0 = world.lock().unwrap().joints().to_vec();
    let mut sensor = WorldSensor::new(world.clone(), "zivid").unwrap();
    let k = drivers::sensor::Sensor::intrinsics(&sensor);
    let (plan, rejected) = ctx.plan_views(&k, &q0, &PlanOptions::default()).unwrap();
    assert_eq!(plan.len(), 15, "rejected: {rejected:#?}");
    // Tilts about both in-plane axes.
    let span = |i: usize| {
        let v: Vec<f64> = plan.iter().map(|p| p.tilt[i]).collect();
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    assert!(
        span(0) > 0.5 && span(1) > 0.5,
        "tilt spans {} {}",
        span(0),
        span(1)
    );

    let mut motion = WorldMotion(world.clone());
    let mut log = Vec::new();
    let opts = ctx.routine_options();
    let fk = |q: &[f64]| ctx.fk(q);
    let doc = execute(&mut motion, &mut sensor, &fk, &plan, &opts, &mut |p| {
        log.push(p.to_string())
    })
    .unwrap();
    eprintln!("{}", log.join("\n"));
    assert!(
        log.iter().filter(|l| l.contains("captured")).count() == 15,
        "{log:#?}"
    );
    assert!(
        log.iter()
            .any(|l| l.starts_with("verified on 3 held-back views")),
        "{log:#?}"
    );

    let est: cell_types::Pose = serde_json::from_value(doc["T_flange_camera"].clone()).unwrap();
    let truth = world.lock().unwrap().t_flange_camera("zivid").unwrap();
    let (mm, rad) = pose_error(&est.0, &truth);
    eprintln!(
        "T_flange_camera error: {:.4} mm, {:.5} deg",
        mm * 1e3,
        rad.to_degrees()
    );
    assert!(
        mm <= 0.2e-3 && rad.to_degrees() <= 0.02,
        "{} mm {} deg",
        mm * 1e3,
        rad.to_degrees()
    );
    let target: cell_types::Pose = serde_json::from_value(doc["T_base_target"].clone()).unwrap();
    let (tmm, _) = pose_error(&target.0, &world.lock().unwrap().t_base_target().unwrap());
    assert!(tmm < 1e-3, "T_base_target {} mm", tmm * 1e3);
    for key in [
        "date",
        "method",
        "robot",
        "sensor",
        "residuals",
        "verification",
    ] {
        assert!(!doc[key].is_null(), "calibration file lacks {key}");
    }
    assert!(doc["verification"]["rms_px"].as_f64().unwrap() < 0.5);

    // Written, and not replaced by a worse one without force.
    let dir = std::env::temp_dir().join(format!("cell-calibrate-{}", std::process::id()));
    let path = dir.join("zivid.json");
    let _ = std::fs::remove_file(&path);
    assert_eq!(
        write_calibration(&path, &doc, false).unwrap(),
        WriteOutcome::Written
    );
    let mut worse = doc.clone();
    worse["verification"]["rms_px"] = serde_json::json!(5.0);
    assert!(write_calibration(&path, &worse, false)
        .unwrap_err()
        .to_string()
        .contains("--force"));
    assert!(write_calibration(&path, &worse, true).is_ok());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The routine driving the UR controller over TCP (`UrMotion` over `UrControl`: dashboard
/// startup, RTDE, control script, one `movej` per view) on a simulated cell whose emulator
/// listens on ephemeral loopback ports, the sensor following the emulated robot: the issue-6
/// bar (15 views, ≤ 0.2 mm and ≤ 0.02°) holds, and the robot really went to every view.
#[test]
fn routine_over_the_ur_controller_meets_the_quality_bar() {
    use cell::calibrate::ur_motion::UrMotion;
    use cell::jobs::startup::{connect_controller_with, ControllerAddrs, SIM_WATCHDOG};
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let desc = demo_cell();
    let cfg = sim::controller::EmulatorConfig::ephemeral(std::net::IpAddr::V4(
        std::net::Ipv4Addr::new(127, 0, 0, 61),
    ));
    let sc = rt
        .block_on(sim::cell::SimCell::start(&desc, Some(5), cfg))
        .unwrap();
    let e = sc.emulator();
    let addrs = ControllerAddrs {
        dashboard: e.dashboard_addr.to_string(),
        rtde: e.rtde_addr.to_string(),
        script: e.script_addrs[1].to_string(),
    };
    let (control, _dashboard) = rt
        .block_on(connect_controller_with(&addrs, SIM_WATCHDOG))
        .unwrap();
    let control = Arc::new(control);
    let ctx = CellContext::new(&desc, Some("zivid"), 500).unwrap();
    let mut sensor = sc.sensor("zivid").unwrap();
    let k = drivers::sensor::Sensor::intrinsics(&sensor);
    let q0 = control.status().actual_q.to_vec();
    let (plan, rejected) = ctx.plan_views(&k, &q0, &PlanOptions::default()).unwrap();
    assert_eq!(plan.len(), 15, "rejected: {rejected:#?}");
    let mut motion = UrMotion::new(control.clone(), rt.handle().clone());
    let opts = ctx.routine_options();
    let fk = |q: &[f64]| ctx.fk(q);
    let mut log = Vec::new();
    let doc = execute(&mut motion, &mut sensor, &fk, &plan, &opts, &mut |p| {
        log.push(p.to_string())
    })
    .unwrap();
    eprintln!("{}", log.join("\n"));
    assert_eq!(
        log.iter().filter(|l| l.contains("captured")).count(),
        15,
        "{log:#?}"
    );
    // the emulated robot stands at the last view (it was moved there over TCP)
    let q_end = sc.emulator().state().actual_q;
    let last = &plan.last().unwrap().q;
    let off = q_end
        .iter()
        .zip(last)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(off < 1e-4, "robot at {q_end:?}, last view {last:?}");
    let est: cell_types::Pose = serde_json::from_value(doc["T_flange_camera"].clone()).unwrap();
    let truth = sc.ground_truth().sensors["zivid"].t_flange_camera.unwrap();
    let (mm, rad) = pose_error(&est.0, truth.iso());
    eprintln!(
        "T_flange_camera error over the controller: {:.4} mm, {:.5} deg",
        mm * 1e3,
        rad.to_degrees()
    );
    assert!(
        mm <= 0.2e-3 && rad.to_degrees() <= 0.02,
        "{} mm {} deg",
        mm * 1e3,
        rad.to_degrees()
    );
    drop(motion);
    if let Ok(c) = Arc::try_unwrap(control) {
        rt.block_on(c.close());
    }
    sc.shutdown();
}

/// Without `--sim`, `cell calibrate` connects the controller of `[robot.controller]`; nothing
/// listening there is a clear error naming the address, and nothing is written.
#[test]
fn calibrate_without_a_controller_names_the_address() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let text = std::fs::read_to_string(assets.join("cell/cell.toml"))
        .unwrap()
        .replace("\"../", &format!("\"{}/", assets.display()))
        .replace(
            "host = \"127.0.0.1\"",
            &format!("host = \"127.0.0.1\"\ndashboard_port = {port}"),
        );
    let dir = std::env::temp_dir().join(format!("cell-calibrate-noctl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cell = dir.join("cell.toml");
    std::fs::write(&cell, text).unwrap();
    let out = dir.join("zivid.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_cell"))
        .args([
            "calibrate",
            cell.to_str().unwrap(),
            "--sensor",
            "zivid",
            "--acm-samples",
            "0",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(&format!("127.0.0.1:{port}")), "{err}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
