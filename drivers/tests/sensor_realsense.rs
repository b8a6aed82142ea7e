//! Plays back a `.bag` that librealsense itself wrote (bench/realsense_bag.py, pyrealsense2
//! software_device + recorder) through the RealSense backend and checks it against the scene the
//! script drew: plane at 0.7 m, box over columns 16..48, rows 12..36 with its top at
//! 0.600 + 0.002 i m and colour (20, 180 + 10 i, 40) in frame i, a hole at (0, 0), 64×48 pixels,
//! fx 60, fy 61, ppx 31.5, ppy 23.5, 5 frames written 1/30 s apart.
#![cfg(feature = "realsense")]

use cell_types::cell::{Mount, Sensor as SensorDesc, SensorKind};
use drivers::sensor::realsense::{RealSenseOptions, RealSenseSensor, RealSenseSource};
use drivers::sensor::{from_description, DescriptionError, Frame, Sensor, SensorError};
use std::path::PathBuf;
use std::time::Duration;

const W: usize = 64;
const H: usize = 48;
const FX: f64 = 60.0;
const FY: f64 = 61.0;
const PPX: f64 = 31.5;
const PPY: f64 = 23.5;

fn bag() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/realsense/synthetic_scene.bag")
}

fn open() -> RealSenseSensor {
    RealSenseSensor::open(
        "rs",
        RealSenseSource::Bag {
            path: bag(),
            looping: false,
        },
        RealSenseOptions::default(),
    )
    .expect("open bag")
}

fn in_box(c: usize, r: usize) -> bool {
    (16..48).contains(&c) && (12..36).contains(&r)
}

/// Which recorded frame the colour image is, read from the box's green channel.
fn colour_index(frame: &Frame) -> usize {
    let g = frame.image.data[(24 * W + 32) * 3 + 1] as usize;
    assert!(
        g >= 180 && (g - 180).is_multiple_of(10) && (g - 180) / 10 < 5,
        "box green {g}"
    );
    (g - 180) / 10
}

fn box_top(i: usize) -> f64 {
    0.6 + 0.002 * i as f64
}

#[tokio::test]
async fn playback_matches_the_recorded_scene() {
    let mut sensor = open();
    assert_eq!(sensor.info().serial, "RS-SYNTH-0001");
    let k = sensor.intrinsics();
    assert_eq!((k.width, k.height), (Some(W as u32), Some(H as u32)));
    for (got, want) in [(k.fx, FX), (k.fy, FY), (k.cx, PPX), (k.cy, PPY)] {
        assert!((got - want).abs() < 1e-4, "intrinsic {got} vs {want}");
    }

    let frame = sensor.capture(Duration::from_secs(5)).await.expect("frame");
    frame.check().unwrap();
    assert_eq!((frame.cloud.width, frame.cloud.height), (W, H));
    assert_eq!(frame.camera_frame, "camera");
    let i = colour_index(&frame);
    let mut checked = 0;
    for r in 0..H {
        for c in 0..W {
            let p = frame.cloud.points[r * W + c];
            if (c, r) == (0, 0) {
                assert!(p.iter().all(|v| v.is_nan()), "hole must be NaN, got {p:?}");
                continue;
            }
            let z = if in_box(c, r) { box_top(i) } else { 0.7 };
            // exact up to z16 quantisation (1 mm units, values are whole mm) and f32
            assert!((p[2] as f64 - z).abs() < 1e-5, "z at ({c},{r}) = {}", p[2]);
            let x = (c as f64 - PPX) / FX * z;
            let y = (r as f64 - PPY) / FY * z;
            assert!(
                (p[0] as f64 - x).abs() < 1e-5,
                "x at ({c},{r}) = {} vs {x}",
                p[0]
            );
            assert!(
                (p[1] as f64 - y).abs() < 1e-5,
                "y at ({c},{r}) = {} vs {y}",
                p[1]
            );
            let rgb = &frame.image.data[(r * W + c) * 3..][..3];
            let want: [u8; 3] = if in_box(c, r) {
                [20, 180 + 10 * i as u8, 40]
            } else {
                [200, 0, 0]
            };
            assert_eq!(rgb, want, "colour at ({c},{r})");
            checked += 1;
        }
    }
    assert_eq!(checked, W * H - 1);
}

#[tokio::test]
async fn range_limits_mask_points() {
    let mut sensor = open();
    let mut s = sensor.settings();
    s.max_range = 0.65;
    sensor.set_settings(s).unwrap();
    let frame = sensor.capture(Duration::from_secs(5)).await.expect("frame");
    let valid = frame.cloud.points.iter().filter(|p| !p[2].is_nan()).count();
    assert_eq!(
        valid,
        32 * 24,
        "only the box top (0.600-0.608 m) is nearer than 0.65 m"
    );
}

/// Every capture is a recorded frame not handed out before, its depth paired with its own colour
/// (librealsense's pipeline also hands out sets that pair a new frame of one stream with the
/// other's previous one, and repeats); after the last one, a capture times out.
#[tokio::test]
async fn captures_are_new_paired_frames_until_the_recording_ends() {
    let mut sensor = open();
    let mut seen = Vec::new();
    let err = loop {
        match sensor.capture(Duration::from_millis(1500)).await {
            Ok(frame) => {
                let i = colour_index(&frame);
                let z = frame.cloud.points[24 * W + 32][2] as f64;
                assert!((z - box_top(i)).abs() < 1e-5, "colour {i} on depth {z}");
                seen.push(i);
            }
            Err(e) => break e,
        }
        assert!(seen.len() <= 5, "recording holds 5 frames: {seen:?}");
    };
    assert!(!seen.is_empty());
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    assert!(matches!(err, SensorError::Timeout(_)), "{err}");
}

#[test]
fn missing_and_corrupt_files_are_clear_errors() {
    let missing = RealSenseSensor::open(
        "rs",
        RealSenseSource::Bag {
            path: "/nonexistent/x.bag".into(),
            looping: false,
        },
        RealSenseOptions::default(),
    );
    let err = missing.err().expect("missing file must fail");
    assert!(err.to_string().contains("/nonexistent/x.bag"), "{err}");

    let dir = std::env::temp_dir().join(format!("rs-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("corrupt.bag");
    std::fs::write(&path, b"#ROSBAG V2.0\nnot really a bag").unwrap();
    let corrupt = RealSenseSensor::open(
        "rs",
        RealSenseSource::Bag {
            path: path.clone(),
            looping: false,
        },
        RealSenseOptions::default(),
    );
    let err = corrupt.err().expect("corrupt file must fail");
    assert!(err.to_string().contains("corrupt.bag"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

fn described(serial: Option<&str>, source: Option<PathBuf>, settings: &str) -> SensorDesc {
    SensorDesc {
        name: "rs_cell".into(),
        kind: SensorKind::Realsense,
        mount: Mount::World,
        pose: None,
        calibration: None,
        intrinsics: None,
        intrinsics_file: None,
        serial: serial.map(String::from),
        source,
        settings: Some(settings.parse::<toml::Table>().unwrap()),
        collision_box: None,
    }
}

/// A cell.toml `[[sensors]]` entry with `kind = "realsense"` builds this backend: `source` plays
/// a `.bag`, `serial` asks for a camera (none is connected here: a clear error).
#[tokio::test]
async fn a_cell_description_entry_builds_the_realsense_backend() {
    let desc = described(
        None,
        Some(bag()),
        "loop = false\ncamera_frame = \"rs_color\"",
    );
    let mut sensor =
        from_description(&desc, std::path::Path::new("/")).expect("bag from cell.toml");
    assert_eq!(sensor.info().name, "rs_cell");
    assert_eq!(sensor.info().serial, "RS-SYNTH-0001");
    let frame = sensor.capture(Duration::from_secs(5)).await.expect("frame");
    frame.check().unwrap();
    assert_eq!((frame.cloud.width, frame.cloud.height), (W, H));
    assert_eq!(frame.camera_frame, "rs_color");
    assert!((frame.cloud.points[W * 24 + 8][2] - 0.7).abs() < 1e-5);

    let desc = described(
        Some("000000000000"),
        None,
        "width = 640\nheight = 480\nfps = 30",
    );
    let e = from_description(&desc, std::path::Path::new("/"))
        .err()
        .unwrap();
    assert!(matches!(e, DescriptionError::Device { .. }), "{e}");
    assert!(e.to_string().contains("000000000000"), "{e}");
}
