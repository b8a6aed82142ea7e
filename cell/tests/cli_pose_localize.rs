//! `cell pose localize` end to end through the binary: a sampled block model in a synthetic
//! structured-light scene, with and without --init, and bad files.

mod support;

use cell::pose::io;
use cell::pose::metrics::pose_error;
use cell::pose::sample::sample_surface_spacing;
use cell::pose::synth;
use cell_types::Pose;
use nalgebra::{Isometry3, Vector3};
use serde_json::Value;
use std::path::PathBuf;
use support::run;

fn tmp(name: &str) -> PathBuf {
    support::scratch("cell_cli_pose", name)
}

/// Writes `{test}-model.ply` (block samples with normals, part frame) and `{test}-scene.ply`
/// (the block on no table, seen obliquely; camera frame). Returns the true T_scene_model.
/// Each test names its own files: the tests run at once in one process, and one rewriting a
/// file another's `cell` is reading made that one read an empty file.
fn fixture(test: &str) -> (String, String, Isometry3<f64>) {
    let block = synth::featured_block();
    let model = sample_surface_spacing(&block, 0.0015, 400_000, 1, "part").unwrap();
    let t_camera_table = synth::camera_oblique(0.6, 0.5, -1.2);
    let t_camera_part =
        t_camera_table * Isometry3::new(Vector3::new(0.02, -0.01, 0.0), Vector3::z() * 0.7);
    let opts = synth::SceneOptions {
        noise: 0.0002,
        table: false,
        seed: 3,
        ..Default::default()
    };
    let scene = synth::scene(&[(&block, t_camera_part)], &t_camera_table, &opts);
    let (m, s) = (
        tmp(&format!("{test}-model.ply")),
        tmp(&format!("{test}-scene.ply")),
    );
    io::write_cloud(&m, &model).unwrap();
    io::write_cloud(&s, &scene).unwrap();
    (
        m.to_string_lossy().into(),
        s.to_string_lossy().into(),
        t_camera_part,
    )
}

fn pose_of(doc: &Value) -> Isometry3<f64> {
    serde_json::from_value::<Pose>(doc["pose"].clone())
        .expect("pose field is a pose")
        .0
}

fn check_shape(doc: &Value) {
    for k in ["pose", "fitness", "rmse", "layers"] {
        assert!(doc.get(k).is_some(), "missing {k}: {doc}");
    }
    assert!(doc["fitness"].as_f64().unwrap() > 0.6, "{doc}");
    assert!(doc["rmse"].as_f64().unwrap() < 0.0015, "{doc}");
    let layers = doc["layers"].as_array().unwrap();
    assert_eq!(layers.len(), 3, "{doc}");
    assert!(layers.iter().all(|l| l.get("max_distance").is_some()));
    assert_eq!(doc["status"], "found", "{doc}");
}

/// `cell pose localize --json` of `model` in `scene` at a 1.5 mm voxel and model spacing, from
/// the pose file `init` if given, with `extra` arguments.
fn localize_args<'a>(
    model: &'a str,
    scene: &'a str,
    init: Option<&'a str>,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        "pose",
        "localize",
        "--model",
        model,
        "--scene",
        scene,
        "--voxel",
        "0.0015",
        "--spacing",
        "0.0015",
        "--json",
    ];
    if let Some(init) = init {
        args.extend(["--init", init]);
    }
    args.extend(extra);
    args
}

/// Writes `pose` to the scratch file `name`; returns its path.
fn pose_file(name: &str, pose: &Isometry3<f64>) -> String {
    let path = tmp(name);
    std::fs::write(&path, serde_json::to_string(&Pose(*pose)).unwrap()).unwrap();
    path.to_string_lossy().into()
}

/// Runs `args`, which must succeed; returns the document and its pose error against `truth`
/// (m, rad).
fn localized(args: &[&str], truth: &Isometry3<f64>) -> (Value, f64, f64) {
    let (code, out, err) = run(args);
    assert_eq!(code, 0, "{err}");
    let doc: Value = serde_json::from_str(&out).unwrap();
    let (dt, dr) = pose_error(&pose_of(&doc), truth);
    (doc, dt, dr)
}

#[test]
fn localizes_with_and_without_init() {
    let (model, scene, truth) = fixture("init");
    // With an initial pose 40 mm / 10° off.
    let init = truth * Isometry3::new(Vector3::new(0.03, -0.02, 0.015), Vector3::z() * 0.17);
    let init = pose_file("init.json", &init);
    let (doc, dt, dr) = localized(&localize_args(&model, &scene, Some(&init), &[]), &truth);
    check_shape(&doc);
    assert!(dt < 0.0005 && dr < 0.1f64.to_radians(), "{dt} {dr}");
    // From the model alone (global registration).
    let (doc, dt, dr) = localized(&localize_args(&model, &scene, None, &[]), &truth);
    check_shape(&doc);
    assert!(dt < 0.0005 && dr < 0.1f64.to_radians(), "{dt} {dr}");
}

#[test]
fn bad_files_exit_1_naming_file_and_problem() {
    let bad = tmp("bad.ply");
    std::fs::write(
        &bad,
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n",
    )
    .unwrap();
    let missing = tmp("missing.ply");
    let (model, _, _) = fixture("bad_files");
    for (m, s, what) in [
        (model.as_str(), bad.to_str().unwrap(), "bad.ply"),
        (model.as_str(), missing.to_str().unwrap(), "missing.ply"),
        (bad.to_str().unwrap(), model.as_str(), "bad.ply"),
    ] {
        let (code, _, err) = run(&["pose", "localize", "--model", m, "--scene", s]);
        assert_eq!(code, 1, "{err}");
        assert!(err.contains(what), "{err}");
    }
}

#[test]
fn crop_takes_negative_comma_separated_corners_and_rejects_bad_boxes() {
    let (model, scene, truth) = fixture("crop");
    let init = truth * Isometry3::new(Vector3::new(0.01, -0.01, 0.005), Vector3::z() * 0.05);
    let init = pose_file("init_crop.json", &init);
    // a 0.5 m box around the part (camera frame: x and y of the part are small, some negative)
    let c = truth.translation.vector;
    let crop = format!(
        "--crop={},{},{},{},{},{}",
        c.x - 0.25,
        c.y - 0.25,
        c.z - 0.25,
        c.x + 0.25,
        c.y + 0.25,
        c.z + 0.25
    );
    assert!(crop.contains("=-") || crop.contains(",-"), "{crop}");
    let (_, dt, _) = localized(
        &localize_args(&model, &scene, Some(&init), &[&crop]),
        &truth,
    );
    assert!(dt < 0.0005, "{dt}");
    for bad in ["--crop=-0.1,0,0,0.1,0.1", "--crop=0.1,0,0,-0.1,0.1,0.1"] {
        let (code, _, err) = run(&localize_args(&model, &scene, Some(&init), &[bad]));
        assert_ne!(code, 0, "{bad}");
        assert!(err.contains("--crop"), "{bad}: {err}");
    }
}

#[test]
fn intrinsics_bound_the_view_and_bad_ones_are_refused() {
    let (model, scene, truth) = fixture("intrinsics");
    // The fixture's camera, as `cell sim render` writes intrinsics.json; the scene cloud is
    // ordered, so the image size may be left out.
    let k = synth::SceneOptions::default().intrinsics;
    let good = tmp("intrinsics-good.json");
    std::fs::write(&good, serde_json::to_string(&k).unwrap()).unwrap();
    let good = good.to_string_lossy().to_string();
    let (doc, dt, dr) = localized(
        &localize_args(&model, &scene, None, &["--intrinsics", &good]),
        &truth,
    );
    check_shape(&doc);
    assert!(dt < 0.0005 && dr < 0.1f64.to_radians(), "{dt} {dr}");
    for (name, text, what) in [
        (
            "intrinsics-fx.json",
            r#"{"fx":0,"fy":600,"cx":319.5,"cy":239.5}"#,
            "focal lengths must be positive",
        ),
        (
            "intrinsics-field.json",
            r#"{"fx":600,"cy":239.5}"#,
            "not intrinsics",
        ),
        (
            "intrinsics-size.json",
            r#"{"fx":600,"fy":600,"cx":319.5,"cy":239.5,"width":0,"height":480}"#,
            "needs the image size",
        ),
    ] {
        let path = tmp(name);
        std::fs::write(&path, text).unwrap();
        let path = path.to_string_lossy().to_string();
        let (code, _, err) = run(&localize_args(
            &model,
            &scene,
            None,
            &["--intrinsics", &path],
        ));
        assert_eq!(code, 1, "{name}: {err}");
        assert!(err.contains(name) && err.contains(what), "{name}: {err}");
    }
}
