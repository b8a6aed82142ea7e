//! `from_description` for `kind = "realsense"`: every field is checked whether or not the
//! RealSense backend is built in; without the `realsense` feature a valid entry is refused with
//! how to build it. (With the feature, sensor_realsense.rs opens a `.bag` from cell.toml.)

use cell_types::cell::{Mount, Sensor as SensorDesc, SensorKind};
use cell_types::Intrinsics;
use drivers::sensor::{from_description, DescriptionError};
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sensor_describe_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn realsense(serial: Option<&str>, source: Option<&str>, settings: &str) -> SensorDesc {
    SensorDesc {
        name: "rs".into(),
        kind: SensorKind::Realsense,
        mount: Mount::World,
        pose: None,
        calibration: None,
        intrinsics: None,
        intrinsics_file: None,
        serial: serial.map(String::from),
        source: source.map(PathBuf::from),
        settings: Some(settings.parse::<toml::Table>().unwrap()),
        collision_box: None,
    }
}

#[test]
fn every_realsense_field_is_validated() {
    let dir = tmp("rs_fields");
    std::fs::write(
        dir.join("rec.bag"),
        b"not opened before the fields are checked",
    )
    .unwrap();
    let mut bad_k = realsense(Some("123"), None, "");
    bad_k.intrinsics = Some(Intrinsics::pinhole(f64::NAN, 600.0, 320.0, 240.0));
    let cases = [
        (
            realsense(Some("123"), None, "width = 0"),
            "settings.width",
            "1..=8192",
        ),
        (
            realsense(Some("123"), None, "height = 1.5"),
            "settings.height",
            "whole number",
        ),
        (
            realsense(Some("123"), None, "fps = -30"),
            "settings.fps",
            "whole number",
        ),
        (
            realsense(Some("123"), None, "model = 435"),
            "settings.model",
            "string",
        ),
        (
            realsense(Some("123"), None, "exposure = 1"),
            "settings.exposure",
            "unknown setting",
        ),
        (
            realsense(Some("123"), None, "loop = true"),
            "settings.loop",
            "only a .bag",
        ),
        (
            realsense(None, Some("rec.bag"), "loop = 1"),
            "settings.loop",
            "true or false",
        ),
        (
            realsense(Some("123"), Some("rec.bag"), ""),
            "`source`",
            "not both",
        ),
        (
            realsense(None, Some("missing.bag"), ""),
            "`source`",
            "no such .bag",
        ),
        (
            realsense(Some(""), None, ""),
            "`serial`",
            "not a device serial",
        ),
        (
            realsense(None, None, "camera_frame = \"\""),
            "settings.camera_frame",
            "non-empty",
        ),
        (bad_k, "`intrinsics`", "focal lengths"),
    ];
    for (i, (desc, field, problem)) in cases.into_iter().enumerate() {
        let e = from_description(&desc, &dir)
            .err()
            .unwrap_or_else(|| panic!("case {i} built"));
        let s = e.to_string();
        assert!(
            matches!(e, DescriptionError::Field { .. }),
            "case {i}: not a field error: {s}"
        );
        assert!(
            s.starts_with("sensor \"rs\"") && s.contains(field) && s.contains(problem),
            "case {i}: want {field} / {problem}, got {s}"
        );
    }
}

/// Without the feature a valid entry says the binary lacks RealSense support and how to build
/// it; the settings of the example cell (assets/cell/cell.toml) are valid.
#[cfg(not(feature = "realsense"))]
#[test]
fn without_the_feature_a_valid_entry_says_how_to_build_it() {
    let dir = tmp("rs_nofeature");
    std::fs::write(dir.join("rec.bag"), b"").unwrap();
    for desc in [
        realsense(
            Some("123456789012"),
            None,
            "model = \"d435\"\nwidth = 1280\nheight = 720\nfps = 30",
        ),
        realsense(
            None,
            Some("rec.bag"),
            "loop = true\ncamera_frame = \"rs_color\"",
        ),
        realsense(None, None, ""),
    ] {
        let e = from_description(&desc, &dir).err().unwrap();
        assert!(matches!(e, DescriptionError::NotBuilt { .. }), "{e}");
        let s = e.to_string();
        assert!(s.contains("built without RealSense support"), "{s}");
        assert!(
            s.contains("./scripts/realsense-sdk") && s.contains("--features drivers/realsense"),
            "{s}"
        );
    }
    // the example cell's RealSense entry
    let cell = cell_types::cell::CellDescription::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/cell/cell.toml"
    )))
    .unwrap();
    let e = from_description(cell.sensor("realsense").unwrap(), &dir)
        .err()
        .unwrap();
    assert!(matches!(e, DescriptionError::NotBuilt { .. }), "{e}");
}
