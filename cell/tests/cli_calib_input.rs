//! `cell calib handeye` and `cell calibrate` refuse bad input with messages that name the file,
//! the field and the problem; `cell calibrate --sim` runs the routine end to end.

mod support;

use calib::synth::{default_intrinsics, scene, Board};
use calib::Setup;
use cell_types::Pose;
use serde_json::{json, Value};
use std::path::PathBuf;
use support::run;

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

fn tmp(name: &str) -> PathBuf {
    support::scratch("cell_cli_calib_input", name)
}

fn write(name: &str, v: &Value) -> String {
    support::write_json(tmp(name), v)
}

fn demo_cell() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/cell/cell.toml")
        .display()
        .to_string()
}

/// The demo cell with its relative paths made absolute and `edit` applied to the text.
fn cell_variant(name: &str, edit: impl Fn(String) -> String) -> String {
    let assets = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/");
    let text = std::fs::read_to_string(demo_cell()).unwrap();
    let text = text.replace("\"../", &format!("\"{}", assets.display()));
    let p = tmp(name);
    std::fs::write(&p, edit(text)).unwrap();
    p.display().to_string()
}

#[test]
fn handeye_views_and_poses_bad_input() {
    let s = scene(Setup::EyeInHand, &BOARD, 4, 0.5, 3);
    let k = default_intrinsics();
    let corners = s.corners(&BOARD, &k, 0.0, 0);
    let views: Vec<Value> = corners
        .iter()
        .zip(&s.t_base_flange)
        .map(|(c, f)| json!({ "T_base_flange": Pose(*f), "corners": c }))
        .collect();
    // Fewer than 3 views.
    let f = write(
        "two_views.json",
        &json!({ "setup": "eye_in_hand", "views": &views[..2], "board": BOARD, "intrinsics": k }),
    );
    let (code, _, err) = run(&["calib", "handeye", &f]);
    assert_eq!(code, 1);
    assert!(
        err.contains("two_views.json") && err.contains("at least 3"),
        "{err}"
    );
    // A non-finite pose: a zero quaternion cannot be a rotation.
    let mut bad = views.clone();
    bad[1]["T_base_flange"] = json!({ "translation": [0.1, 0.2, 0.3], "rotation": [0, 0, 0, 0] });
    let f = write(
        "zero_quat.json",
        &json!({ "setup": "eye_in_hand", "views": bad, "board": BOARD, "intrinsics": k }),
    );
    let (code, _, err) = run(&["calib", "handeye", &f]);
    assert_eq!(code, 1);
    assert!(
        err.contains("zero_quat.json") && err.contains("rotation"),
        "{err}"
    );
    // A pose given as a matrix with a non-finite entry (1e400 overflows).
    let text = r#"{ "setup": "eye_in_hand", "pairs": [{ "T_base_flange": { "matrix": [[1,0,0,1e400],[0,1,0,0],[0,0,1,0],[0,0,0,1]] },
        "T_camera_target": { "translation": [0, 0, 0.5], "rotation": [0, 0, 0, 1] } }] }"#;
    let p = tmp("inf_matrix.json");
    std::fs::write(&p, text).unwrap();
    let (code, _, err) = run(&["calib", "handeye", &p.display().to_string()]);
    assert_eq!(code, 1);
    assert!(
        err.contains("inf_matrix.json") && err.contains("line"),
        "{err}"
    );
}

/// Eye-to-hand data labelled eye-in-hand: refused with the setup named, not a wrong answer.
#[test]
fn handeye_mixed_up_setup_is_refused() {
    let s = scene(Setup::EyeToHand, &BOARD, 12, 0.5, 5);
    let pairs = s.pairs(0.0, 0.0, 0);
    let f = write(
        "mixed.json",
        &json!({ "setup": "eye_in_hand", "pairs": pairs }),
    );
    let (code, _, err) = run(&["calib", "handeye", &f, "--method", "tsai"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("mixed.json") && err.contains("setup") && err.contains("eye_to_hand"),
        "{err}"
    );
    let f = write(
        "right.json",
        &json!({ "setup": "eye_to_hand", "pairs": pairs }),
    );
    let (code, out, err) = run(&["calib", "handeye", &f, "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("T_base_camera"));
}

#[test]
fn calibrate_bad_input() {
    let cell = demo_cell();
    let (code, _, err) = run(&["calibrate", &cell, "--sim", "--sensor", "kinect"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("--sensor kinect") && err.contains("zivid"),
        "{err}"
    );
    let (code, _, err) = run(&["calibrate", &cell, "--sim"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("2 sensors") && err.contains("--sensor"),
        "{err}"
    );
    let (code, _, err) = run(&[
        "calibrate",
        &cell,
        "--sim",
        "--sensor",
        "zivid",
        "--views",
        "5",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("--views 5"), "{err}");
    let no_target = cell_variant("no_target.toml", |t| {
        let a = t.find("[calibration_target]").unwrap();
        let b = t[a..].find("[[parts]]").unwrap() + a;
        format!("{}{}", &t[..a], &t[b..])
    });
    let (code, _, err) = run(&["calibrate", &no_target, "--sim", "--sensor", "zivid"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("no_target.toml") && err.contains("calibration_target"),
        "{err}"
    );
    let (code, _, err) = run(&["calibrate", "/nonexistent/cell.toml"]);
    assert_eq!(code, 1);
    assert!(err.contains("/nonexistent/cell.toml"), "{err}");
}

/// `cell calibrate --sim` against an existing, better calibration: the routine runs (progress
/// per view on stderr) and then refuses to replace it without `--force`.
#[test]
fn calibrate_sim_keeps_a_better_calibration_without_force() {
    let out = tmp("zivid_existing.json");
    let better = json!({ "method": "earlier", "verification": { "rms_px": 1e-6 } });
    std::fs::write(&out, better.to_string()).unwrap();
    let o = out.display().to_string();
    let (code, stdout, err) = run(&[
        "calibrate",
        &demo_cell(),
        "--sim",
        "--sensor",
        "zivid",
        "--out",
        &o,
        "--json",
        "--acm-samples",
        "300",
    ]);
    assert_eq!(code, 1, "{stdout}");
    assert!(err.contains("view 15/15: captured"), "{err}");
    assert!(
        err.contains("not replaced") && err.contains("--force"),
        "{err}"
    );
    let kept: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(kept, better);
}

#[test]
fn calibrate_sim_writes_the_calibration_file() {
    let out = tmp("zivid_new.json");
    let _ = std::fs::remove_file(&out);
    let o = out.display().to_string();
    let (code, stdout, err) = run(&[
        "calibrate",
        &demo_cell(),
        "--sim",
        "--sensor",
        "zivid",
        "--out",
        &o,
        "--json",
        "--acm-samples",
        "300",
    ]);
    assert_eq!(code, 0, "{err}");
    let doc: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(doc["replaced"], json!(false));
    let file: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for key in [
        "T_flange_camera",
        "T_base_target",
        "date",
        "method",
        "robot",
        "sensor",
        "residuals",
        "verification",
    ] {
        assert!(!file[key].is_null(), "{key} missing: {file}");
    }
    assert!(file["verification"]["rms_px"].as_f64().unwrap() < 0.5);
}

/// `cell calib pnp`: exact on noise-free board corners with either method; a bad method named.
#[test]
fn pnp_command_exact_and_bad_method() {
    let s = scene(Setup::EyeInHand, &BOARD, 1, 0.5, 8);
    let k = default_intrinsics();
    let px = &s.corners(&BOARD, &k, 0.0, 0)[0];
    let obj: Vec<[f64; 3]> = BOARD.corners().iter().map(|p| [p.x, p.y, p.z]).collect();
    let f = write(
        "pnp.json",
        &json!({ "object": obj, "pixels": px, "intrinsics": k }),
    );
    for m in ["sqpnp", "epnp"] {
        let (code, out, err) = run(&["calib", "pnp", &f, "--method", m, "--json"]);
        assert_eq!(code, 0, "{err}");
        let doc: Value = serde_json::from_str(&out).unwrap();
        let p: Pose = serde_json::from_value(doc["T_camera_target"].clone()).unwrap();
        let (t, a) = calib::se3::pose_error(&p.0, &s.t_camera_target[0]);
        assert!(t < 1e-9 && a < 1e-9, "{m}: {t:e} {a:e}");
    }
    let (code, _, err) = run(&["calib", "pnp", &f, "--method", "p3p"]);
    assert_eq!(code, 1);
    assert!(err.contains("--method") && err.contains("sqpnp"), "{err}");
}
