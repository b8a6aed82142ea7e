//! `cell sim render` and `cell sim` end to end on the project's demo cell.

use cell_types::{Intrinsics, Pose};
use nalgebra::{Isometry3, Point3, Vector3};
use programs::robot::{Robot, UrIk};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CELL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cell/cell.toml");
const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/robots/ur5e/ur5e.urdf"
);

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cli-sim-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn pose(v: &serde_json::Value) -> Isometry3<f64> {
    serde_json::from_value::<Pose>(v.clone()).unwrap().0
}

/// Joints that put the flange camera `zivid` 0.45 m above the board, looking down at it with a
/// slight tilt, from the nominal mounting pose and the analytic IK of the project's UR5e.
fn joints_viewing_the_board() -> Vec<f64> {
    let desc = cell_types::cell::CellDescription::load(Path::new(CELL)).unwrap();
    let target = desc.calibration_target.as_ref().unwrap();
    let t_base_target = target.pose.unwrap().0;
    let b = target.board;
    let centre = t_base_target
        * Point3::new(
            (b.cols - 1) as f64 * b.square / 2.0,
            (b.rows - 1) as f64 * b.square / 2.0,
            0.0,
        );
    let eye = centre + Vector3::new(0.06, -0.04, 0.45);
    let t_base_camera = Isometry3::face_towards(&eye, &centre, &Vector3::new(0.3, 1.0, 0.0));
    let t_flange_camera = desc.sensor("zivid").unwrap().pose.unwrap().0;
    let t_base_flange = t_base_camera * t_flange_camera.inverse();
    let robot = Robot::from_urdf_file(Path::new(URDF), &Default::default()).unwrap();
    let chain = robot.chain("base_link", "tool0").unwrap();
    let ik = UrIk::from_chain(&chain, Some("ur5e")).unwrap();
    let h = std::f64::consts::FRAC_PI_2;
    let home = [0.0, -h, h, -h, -h, 0.0];
    let best = ik
        .solve(&t_base_flange)
        .into_iter()
        .map(|q| {
            // Nearest 2π copy of every joint to home.
            let mut q = q;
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
        .expect("the board view is reachable");
    best.to_vec()
}

#[test]
fn render_writes_every_file_and_the_intensity_png_shows_the_board() {
    let out = dir("render");
    let q = joints_viewing_the_board();
    let qs = q
        .iter()
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(",");
    let (code, stdout, stderr) = run(&[
        "sim",
        "render",
        CELL,
        "--out",
        out.to_str().unwrap(),
        "--sensor",
        "zivid",
        "--seed",
        "3",
        "--joints",
        &qs,
        "--json",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let doc: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(doc["sensor"], "zivid");

    // Cloud: ordered, binary, 1280×1024, NaN where invalid, finite and in range elsewhere.
    let cloud = cell::pose::io::read_cloud(out.join("cloud.ply")).unwrap();
    assert_eq!((cloud.width, cloud.height), (1280, 1024));
    let head = std::fs::read(out.join("cloud.ply")).unwrap();
    assert!(String::from_utf8_lossy(&head[..200]).contains("binary_little_endian"));
    let valid: Vec<_> = cloud.points.iter().filter(|p| p[2].is_finite()).collect();
    assert!(valid.len() > cloud.len() / 2, "{} valid", valid.len());
    assert!(valid.iter().all(|p| p[2] > 0.2 && p[2] < 2.0));

    // PNGs: sizes and bit depths.
    let intensity = image::open(out.join("intensity.png")).unwrap();
    assert_eq!((intensity.width(), intensity.height()), (1280, 1024));
    let depth = image::open(out.join("depth.png")).unwrap();
    assert_eq!(depth.color(), image::ColorType::L16);
    let labels = image::open(out.join("labels.png")).unwrap().to_luma8();
    let capture = read_json(&out.join("capture.json"));
    let scale = capture["depth_scale"].as_f64().unwrap();
    assert_eq!(doc["depth_scale"].as_f64(), Some(scale));
    // depth.png agrees with the cloud to the quantisation step.
    let d16 = depth.to_luma16();
    for (i, p) in cloud.points.iter().enumerate().step_by(997) {
        let d = d16.as_raw()[i];
        if p[2].is_finite() {
            assert!((d as f64 * scale - p[2] as f64).abs() <= scale, "pixel {i}");
        } else {
            assert_eq!(d, 0);
        }
    }
    let names: Vec<String> = serde_json::from_value(capture["labels"].clone()).unwrap();
    let board_label = names
        .iter()
        .position(|n| n == "calibration_target")
        .unwrap() as u8;
    assert!(labels.pixels().filter(|p| p.0[0] == board_label).count() > 100_000);

    // Intrinsics (DESIGN §5 shape) and ground truth.
    let k: Intrinsics =
        serde_json::from_str(&std::fs::read_to_string(out.join("intrinsics.json")).unwrap())
            .unwrap();
    assert_eq!((k.width, k.height), (Some(1280), Some(1024)));
    let gt = read_json(&out.join("ground_truth.json"));
    assert_eq!(gt["frame"], "base_link");
    for part in ["box", "plate", "door"] {
        pose(&gt["parts"][part]);
    }
    assert!(gt["links"]["tool0"].is_object());
    let t_base_camera = pose(&gt["T_base_camera"]);
    let t_flange_camera = pose(&gt["T_flange_camera"]);
    let t_base_flange = pose(&gt["links"]["tool0"]);
    assert!(
        ((t_base_flange * t_flange_camera).to_homogeneous() - t_base_camera.to_homogeneous())
            .norm()
            < 1e-9
    );
    let gq: Vec<f64> = serde_json::from_value(gt["joints"].clone()).unwrap();
    assert_eq!(gq, q);

    // The board in the PNG: every inner corner found, each within 0.3 px of the projection of
    // the ground-truth corner.
    let t_base_target = pose(&gt["T_base_target"]);
    let (cols, rows) = (
        gt["board"]["cols"].as_u64().unwrap() as usize,
        gt["board"]["rows"].as_u64().unwrap() as usize,
    );
    let square = gt["board"]["square"].as_f64().unwrap();
    let t_camera_target = t_base_camera.inverse() * t_base_target;
    let truth: Vec<[f64; 2]> = (0..cols * rows)
        .map(|i| {
            let p = t_camera_target
                * Point3::new((i % cols) as f64 * square, (i / cols) as f64 * square, 0.0);
            k.project([p.x, p.y, p.z]).unwrap()
        })
        .collect();
    let gray = calib::detect::Gray::from_dynamic(&intensity);
    let found = calib::detect::detect_checkerboard(&gray, cols, rows).unwrap();
    assert_eq!(found.len(), cols * rows);
    let max = found
        .iter()
        .zip(&truth)
        .map(|(f, t)| ((f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    eprintln!("max corner error {max:.4} px");
    assert!(max < 0.3, "max corner error {max} px");
}

#[test]
fn bad_cell_file_exits_1_with_file_and_line() {
    let d = dir("bad");
    let p = d.join("cell.toml");
    std::fs::write(
        &p,
        "[robot]\nurdf = \"x.urdf\"\nbase_link = \"base_link\"\nflange_link = 7\n",
    )
    .unwrap();
    for args in [
        vec![
            "sim",
            "render",
            p.to_str().unwrap(),
            "--out",
            d.to_str().unwrap(),
        ],
        vec!["sim", p.to_str().unwrap()],
    ] {
        let (code, _, stderr) = run(&args);
        assert_eq!(code, 1, "{stderr}");
        assert!(stderr.contains("cell.toml:4:"), "{stderr}");
        assert!(stderr.contains("flange_link"), "{stderr}");
    }
    // An unknown sensor is named.
    let (code, _, stderr) = run(&[
        "sim",
        "render",
        CELL,
        "--out",
        d.to_str().unwrap(),
        "--sensor",
        "kinect",
    ]);
    assert_eq!(code, 1);
    assert!(stderr.contains("kinect"), "{stderr}");
    let (code, _, stderr) = run(&[
        "sim",
        "render",
        CELL,
        "--out",
        d.to_str().unwrap(),
        "--joints",
        "1,2,nan,4,5,6",
    ]);
    assert_eq!(code, 1);
    assert!(stderr.contains("--joints"), "{stderr}");
}

fn read_exact_timeout(s: &mut std::net::TcpStream, n: usize) -> Vec<u8> {
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut buf = vec![0; n];
    s.read_exact(&mut buf).unwrap();
    buf
}

#[test]
fn sim_serves_dashboard_and_rtde_then_stops_on_sigterm() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["sim", CELL, "--ephemeral-ports", "--seed", "5", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let doc: serde_json::Value = serde_json::Deserializer::from_reader(stdout)
        .into_iter()
        .next()
        .expect("one JSON document")
        .unwrap();
    assert_eq!(doc["ground_truth"]["seed"], 5);
    assert!(doc["ground_truth"]["parts"]["door"]["translation"].is_array());
    assert!(doc["ground_truth"]["T_base_target"].is_object());
    assert!(doc["ground_truth"]["sensors"]["zivid"]["T_flange_camera"].is_object());
    assert_eq!(doc["script"].as_array().unwrap().len(), 3);

    // Dashboard greeting.
    let addr: std::net::SocketAddr = doc["dashboard"].as_str().unwrap().parse().unwrap();
    let mut dash = std::net::TcpStream::connect(addr).unwrap();
    dash.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut line = Vec::new();
    let mut b = [0u8; 1];
    while dash.read(&mut b).unwrap() == 1 && b[0] != b'\n' {
        line.push(b[0]);
    }
    assert_eq!(
        String::from_utf8_lossy(&line).trim_end(),
        "Connected: Universal Robots Dashboard Server"
    );

    // RTDE: protocol version 2 accepted, then the URControl version.
    let addr: std::net::SocketAddr = doc["rtde"].as_str().unwrap().parse().unwrap();
    let mut rtde = std::net::TcpStream::connect(addr).unwrap();
    rtde.write_all(&[0, 5, b'V', 0, 2]).unwrap();
    assert_eq!(read_exact_timeout(&mut rtde, 4), vec![0, 4, b'V', 1]);
    rtde.write_all(&[0, 3, b'v']).unwrap();
    let reply = read_exact_timeout(&mut rtde, 19);
    assert_eq!(&reply[..3], &[0, 19, b'v']);
    assert_eq!(u32::from_be_bytes(reply[3..7].try_into().unwrap()), 5);

    // SIGTERM: clean exit, status 0.
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("cell sim did not stop on SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(status.code(), Some(0), "{err}");
    assert!(err.contains("SIGTERM"), "{err}");
}

#[test]
fn sim_dataset_writes_a_bop_dataset_and_reports_it() {
    let d = dir("dataset");
    let out = d.join("ds");
    let out_s = out.to_str().unwrap();
    let (code, stdout, stderr) = run(&[
        "--json", "sim", "dataset", CELL, "--scenes", "3", "--out", out_s, "--seed", "5",
        "--scale", "0.2",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let doc: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(doc["dataset"]["images"], 3);
    assert_eq!(doc["dataset"]["width"], 256);
    for f in [
        "camera.json",
        "dataset_info.json",
        "models/models_info.json",
        "models/obj_000001.ply",
        "train/000000/scene_gt.json",
        "train/000000/scene_camera.json",
        "train/000000/scene_gt_info.json",
        "train/000000/rgb/000002.png",
        "train/000000/depth/000002.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let info = read_json(&out.join("dataset_info.json"));
    assert_eq!(info["objects"][2]["name"], "door");
    // A second run into the same folder is refused and leaves it as it was.
    let (code, _, stderr) = run(&["sim", "dataset", CELL, "--scenes", "1", "--out", out_s]);
    assert_ne!(code, 0);
    assert!(stderr.contains("not empty"), "{stderr}");
    let (code, _, stderr) = run(&[
        "sim", "dataset", CELL, "--scenes", "1", "--out", out_s, "--scale", "1.5",
    ]);
    assert_ne!(code, 0);
    assert!(stderr.contains("--scale"), "{stderr}");
    let _ = std::fs::remove_dir_all(&d);
}
