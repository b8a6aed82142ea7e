//! The simulated cell: world + UR emulator + sensors behind the drivers' `Sensor` trait.

use cell_types::cell::CellDescription;
use drivers::sensor::{Health, Sensor, SensorError, SensorSettings};
use nalgebra::{Isometry3, Point3, Vector3};
use programs::robot::UrIk;
use sim::cell::{GroundTruth, SimCell};
use sim::controller::{robot_mode, EmulatorConfig};
use sim::sensors::SimSensorDevice;
use sim::world::World;
use std::net::{IpAddr, Ipv4Addr};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

fn demo() -> CellDescription {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    CellDescription::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Joints that put the flange camera `zivid` 0.45 m above the board, looking at it.
fn joints_viewing_the_board(desc: &CellDescription, world: &World) -> [f64; 6] {
    let t_base_target = world.t_base_target().unwrap();
    let b = world.board().unwrap();
    let centre = t_base_target
        * Point3::new(
            (b.cols - 1) as f64 * b.square / 2.0,
            (b.rows - 1) as f64 * b.square / 2.0,
            0.0,
        );
    let eye = centre + Vector3::new(0.0, 0.0, 0.45);
    let t_base_camera = Isometry3::face_towards(&eye, &centre, &Vector3::y());
    let t_base_flange = t_base_camera * world.t_flange_camera("zivid").unwrap().inverse();
    let chain = world
        .robot()
        .chain(&desc.robot.base_link, &desc.robot.flange_link)
        .unwrap();
    let ik = UrIk::from_chain(&chain, Some("ur5e")).unwrap();
    let home = sim::controller::ControllerConfig::default().initial_q;
    ik.solve(&t_base_flange)
        .into_iter()
        .map(|mut q| {
            for k in 0..6 {
                let d = q[k] - home[k];
                q[k] -= (d / std::f64::consts::TAU).round() * std::f64::consts::TAU;
            }
            q
        })
        .min_by(|a, b| {
            let d = |q: &[f64; 6]| {
                q.iter()
                    .zip(home)
                    .map(|(x, h)| (x - h).powi(2))
                    .sum::<f64>()
            };
            d(a).total_cmp(&d(b))
        })
        .unwrap()
}

fn board_pixels(dev: &mut SimSensorDevice) -> usize {
    let (c, _) = dev.render_capture().unwrap();
    let board = c
        .label_names
        .iter()
        .position(|n| n == "calibration_target")
        .unwrap() as u16;
    c.labels.iter().filter(|&&l| l == board).count()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sensors_follow_the_emulated_robot() {
    let desc = demo();
    let mut cfg = EmulatorConfig::ephemeral(IpAddr::V4(Ipv4Addr::LOCALHOST));
    cfg.controller.start_mode = robot_mode::RUNNING;
    let home = cfg.controller.initial_q;
    let cell = SimCell::start(&desc, Some(2), cfg).await.unwrap();
    let world = cell.world();
    assert!(close(world.lock().unwrap().joints(), &home, 1e-12));
    assert_eq!(cell.sensor_names(), ["zivid", "realsense"]);

    // A movej: the emulator's contact monitor moves the world's robot with it.
    let goal = [home[0] - 1.2, home[1], home[2], home[3], home[4], home[5]];
    cell.emulator().submit_script(&format!(
        "movej([{}], a=3.0, v=2.0)\n",
        goal.map(|v| v.to_string()).join(", ")
    ));
    let start = Instant::now();
    while !close(&cell.emulator().state().actual_q, &goal, 1e-9) {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "movej did not finish"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(cell.emulator().contact_log().is_empty());
    assert!(close(world.lock().unwrap().joints(), &goal, 1e-12));
    let gt = cell.ground_truth();
    assert!(close(&gt.joints, &goal, 1e-12));

    // The eye-in-hand camera: the board fills the view once the robot is over it (teleported inside the controller: only the sensor's own read of actual_q can
    // bring the world there).
    let mut zivid = cell.sensor("zivid").unwrap();
    assert_eq!(zivid.health(), Health::Ok);
    let before = board_pixels(&mut zivid);
    let q_board = {
        let w = world.lock().unwrap();
        joints_viewing_the_board(&desc, &w)
    };
    cell.emulator().with_controller(move |c| {
        c.st.actual_q = q_board;
        c.st.target_q = q_board;
    });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let after = board_pixels(&mut zivid);
    eprintln!("board pixels: {before} before, {after} over the board");
    assert!(after > 200_000 && after > 2 * before, "{before} → {after}");
    let gt: GroundTruth = cell.ground_truth();
    let t_base_camera = gt.sensors["zivid"].t_base_camera.0;
    let want = gt.t_base_flange.0 * gt.sensors["zivid"].t_flange_camera.unwrap().0;
    assert!((t_base_camera.to_homogeneous() - want.to_homogeneous()).norm() < 1e-12);

    // Frames through the trait: sizes, simulation-clock timestamps, increasing.
    let f1 = zivid.capture(Duration::from_secs(60)).await.unwrap();
    let f2 = zivid.capture(Duration::from_secs(60)).await.unwrap();
    f1.check().unwrap();
    assert_eq!((f1.cloud.width, f1.cloud.height), (1280, 1024));
    assert_eq!(f1.camera_frame, "zivid");
    assert_eq!(f1.intrinsics, zivid.intrinsics());
    let t1 = f1.timestamp.duration_since(SystemTime::UNIX_EPOCH).unwrap();
    let now = cell.emulator().state().timestamp;
    assert!(
        t1.as_secs_f64() > 0.0 && t1.as_secs_f64() <= now,
        "{t1:?} vs {now}"
    );
    assert!(f2.timestamp > f1.timestamp);
    // Noise differs frame to frame.
    assert_ne!(f1.cloud.points, f2.cloud.points);

    // Settings: the range is honoured, impossible ranges are refused by field.
    let e = zivid
        .set_settings(SensorSettings {
            max_range: 5.0,
            ..zivid.settings()
        })
        .unwrap_err();
    assert!(
        matches!(
            e,
            SensorError::Settings {
                field: "max_range",
                ..
            }
        ),
        "{e}"
    );
    zivid
        .set_settings(SensorSettings {
            min_range: 0.3,
            max_range: 0.452,
            normals: false,
            ..zivid.settings()
        })
        .unwrap();
    let f = zivid.capture(Duration::from_secs(60)).await.unwrap();
    assert!(f.cloud.normals.is_none());
    let z: Vec<f32> = f.depth().into_iter().filter(|z| z.is_finite()).collect();
    assert!(z.len() > 1000 && z.len() < f1.depth().iter().filter(|z| z.is_finite()).count());
    assert!(z.iter().all(|&z| (0.3..=0.452).contains(&z)));

    // Timeout.
    let e = zivid.capture(Duration::from_micros(1)).await.unwrap_err();
    assert_eq!(e, SensorError::Timeout(Duration::from_micros(1)));

    // Info: stable per name and seed.
    let info = zivid.info();
    assert_eq!(info.name, "zivid");
    assert_eq!(info.serial, cell.sensor("zivid").unwrap().info().serial);
    assert_ne!(info.serial, cell.sensor("realsense").unwrap().info().serial);

    // After the controller stops, sensors still render the last joints, health degraded.
    cell.shutdown();
    assert!(matches!(zivid.health(), Health::Degraded(_)));
    assert!(zivid.capture(Duration::from_secs(60)).await.is_ok());
}

#[test]
fn same_seed_same_frames_and_unknown_sensors_are_refused() {
    let desc = demo();
    let frame = |seed: u64| {
        let w = Arc::new(Mutex::new(World::new(&desc, Some(seed)).unwrap()));
        let mut dev = SimSensorDevice::new(w, "realsense", None).unwrap();
        let (a, _) = dev.render_capture().unwrap();
        a
    };
    let (a, b, c) = (frame(4), frame(4), frame(5));
    let bits = |c: &sim::sensors::Capture| c.depth.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.intensity, b.intensity);
    assert_eq!(a.labels, b.labels);
    assert_ne!(bits(&a), bits(&c));
    let w = Arc::new(Mutex::new(World::new(&desc, None).unwrap()));
    let e = SimSensorDevice::new(w, "kinect", None).err().unwrap();
    assert!(
        e.to_string().contains("kinect") && e.to_string().contains("zivid"),
        "{e}"
    );
}
