//! `cell calib handeye | detect | intrinsics` end to end through the binary.

mod support;

use calib::render::{render, RenderOptions};
use calib::synth::{default_intrinsics, scene, Board};
use calib::Setup;
use cell_types::{Intrinsics, Pose};
use serde_json::{json, Value};
use std::path::PathBuf;
use support::run;

const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.025,
};

fn tmp(name: &str) -> PathBuf {
    support::scratch("cell_cli_calib", name)
}

fn write(name: &str, v: &Value) -> String {
    support::write_json(tmp(name), v)
}

fn pose(v: &Value) -> Pose {
    serde_json::from_value(v.clone()).unwrap()
}

#[test]
fn handeye_pairs_every_method_exact() {
    for (setup, name, xk, yk) in [
        (
            Setup::EyeInHand,
            "eye_in_hand",
            "T_flange_camera",
            "T_base_target",
        ),
        (
            Setup::EyeToHand,
            "eye_to_hand",
            "T_base_camera",
            "T_flange_target",
        ),
    ] {
        let s = scene(setup, &BOARD, 10, 0.5, 3);
        let pairs = s.pairs(0.0, 0.0, 0);
        let f = write(
            &format!("pairs_{name}.json"),
            &json!({ "setup": name, "pairs": pairs }),
        );
        for m in [
            "tsai",
            "park",
            "horaud",
            "andreff",
            "daniilidis",
            "shah",
            "li",
            "refine",
        ] {
            let (code, out, err) = run(&["calib", "handeye", &f, "--method", m, "--json"]);
            assert_eq!(code, 0, "{m}: {err}");
            let v: Value = serde_json::from_str(&out).unwrap();
            let (t, r) = pose(&v[xk]).error_to(&Pose(s.camera));
            assert!(t < 1e-9 && r < 1e-9, "{name} {m}: {t:e} {r:e}");
            let (t, _) = pose(&v[yk]).error_to(&Pose(s.target));
            assert!(t < 1e-9, "{name} {m}");
            assert_eq!(v["certificate"]["tight"], json!(true), "{out}");
            assert!(v["residuals"]["views"].as_array().unwrap().len() == 10);
        }
    }
}

#[test]
fn handeye_views_refine() {
    let k = default_intrinsics();
    let s = scene(Setup::EyeInHand, &BOARD, 12, 0.5, 5);
    let corners = s.corners(&BOARD, &k, 0.3, 1);
    let views: Vec<Value> = corners
        .iter()
        .zip(&s.t_base_flange)
        .map(|(c, f)| json!({ "T_base_flange": Pose(*f), "corners": c }))
        .collect();
    let f = write(
        "views.json",
        &json!({ "setup": "eye_in_hand", "views": views, "board": BOARD, "intrinsics": k }),
    );
    let (code, out, err) = run(&["calib", "handeye", &f, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let (t, r) = pose(&v["T_flange_camera"]).error_to(&Pose(s.camera));
    assert!(t < 1e-3 && r < 0.1f64.to_radians(), "{t} {r}");
    let res = v["residuals"]["views"].as_array().unwrap();
    assert_eq!(res.len(), 12);
    for key in ["mm", "deg", "rms_px"] {
        assert!(res[0][key].is_number(), "{key}");
    }
    assert!(
        v["std"]["T_flange_camera"]["translation_mm"][0]
            .as_f64()
            .unwrap()
            > 0.0
    );
    // Human-readable output.
    let (code, out, _) = run(&["calib", "handeye", &f]);
    assert_eq!(code, 0);
    assert!(
        out.contains("T_flange_camera") && out.contains("certificate"),
        "{out}"
    );
}

#[test]
fn handeye_bad_input() {
    let s = scene(Setup::EyeInHand, &BOARD, 4, 0.5, 3);
    let pairs = s.pairs(0.0, 0.0, 0);
    let cases = [
        (
            json!({ "setup": "eye_in_hand", "pairs": &pairs[..2] }),
            "at least 3",
        ),
        (
            json!({ "setup": "eye_on_hand", "pairs": pairs }),
            "unknown variant",
        ),
        (
            json!({ "setup": "eye_in_hand", "pairs": pairs, "views": [] }),
            "not both",
        ),
        (
            json!({ "setup": "eye_in_hand", "views": [], "board": BOARD }),
            "intrinsics",
        ),
    ];
    for (n, (doc, needle)) in cases.iter().enumerate() {
        let f = write(&format!("bad{n}.json"), doc);
        let (code, _, err) = run(&["calib", "handeye", &f, "--json"]);
        assert_eq!(code, 1, "case {n}");
        assert!(
            err.contains(needle) && err.contains("bad"),
            "case {n}: {err}"
        );
    }
    // A number out of range: the parser's message names the line.
    let p = tmp("bad_number.json");
    std::fs::write(
        &p,
        r#"{ "setup": "eye_in_hand", "pairs": [{ "T_base_flange": { "translation": [0, 0, 0], "rotation": [0, 0, 0, 1] },
            "T_camera_target": { "translation": [1e400, 0, 0], "rotation": [0, 0, 0, 1] } }] }"#,
    )
    .unwrap();
    let (code, _, err) = run(&["calib", "handeye", &p.display().to_string()]);
    assert_eq!(code, 1);
    assert!(err.contains("line") && err.contains("bad_number"), "{err}");
    // Wrong board size in views mode.
    let k = default_intrinsics();
    let corners = s.corners(&BOARD, &k, 0.0, 0);
    let views: Vec<Value> = corners
        .iter()
        .zip(&s.t_base_flange)
        .map(|(c, f)| json!({ "T_base_flange": Pose(*f), "corners": c }))
        .collect();
    let f = write(
        "badboard.json",
        &json!({ "setup": "eye_in_hand", "views": views, "board": { "cols": 8, "rows": 6, "square": 0.025 }, "intrinsics": k }),
    );
    let (code, _, err) = run(&["calib", "handeye", &f]);
    assert_eq!(code, 1);
    assert!(
        err.contains("views[0].corners") && err.contains("8x6"),
        "{err}"
    );
    let (code, _, err) = run(&["calib", "handeye", &f, "--method", "magic"]);
    assert_eq!(code, 1);
    assert!(err.contains("--method"), "{err}");
}

#[test]
fn detect_and_intrinsics_on_renders() {
    let k = Intrinsics::pinhole(600.0, 600.0, 319.5, 239.5);
    let s = scene(Setup::EyeInHand, &BOARD, 6, 0.45, 9);
    let mut files = Vec::new();
    let mut truths = Vec::new();
    for (i, c) in s.t_camera_target.iter().enumerate() {
        let (img, truth) = render(
            &BOARD,
            &k,
            c,
            &RenderOptions {
                blur: 0.7,
                noise: 0.005,
                seed: i as u64,
                ..Default::default()
            },
        );
        let p = tmp(&format!("board{i}.png"));
        img.to_image().save(&p).unwrap();
        files.push(p.display().to_string());
        truths.push(truth);
    }
    let (code, out, err) = run(&[
        "calib",
        "detect",
        &files[0],
        "--pattern",
        "9x6",
        "--square",
        "0.025",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let c: Vec<[f64; 2]> = serde_json::from_value(v["corners"].clone()).unwrap();
    assert_eq!(c.len(), 54);
    let e: f64 = c
        .iter()
        .zip(&truths[0])
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .sum::<f64>()
        / 54.0;
    assert!(e < 0.1, "{e}");
    // The refinement window (for a peer's cornerSubPix) and the measured edge blur.
    let half = v["window_half"].as_u64().unwrap();
    assert!((2..=11).contains(&half), "{v}");
    let blur = v["edge_blur_px"].as_f64().unwrap();
    assert!(blur > 0.2 && blur < 3.0, "{v}");
    let (code, _, err) = run(&["calib", "detect", &files[0], "--pattern", "9x7"]);
    assert_eq!(code, 1);
    assert!(err.contains("9x7") || err.contains("partial"), "{err}");
    let (code, _, err) = run(&["calib", "detect", &files[0], "--pattern", "nine"]);
    assert_eq!(code, 1);
    assert!(err.contains("COLSxROWS"), "{err}");
    let mut args = vec!["calib", "intrinsics"];
    args.extend(files.iter().map(|s| s.as_str()));
    args.extend(["--pattern", "9x6", "--square", "0.025", "--json"]);
    let (code, out, err) = run(&args);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let fx = v["intrinsics"]["fx"].as_f64().unwrap();
    assert!((fx - 600.0).abs() < 10.0, "{out}");
    assert!(v["rms_px"].as_f64().unwrap() < 0.2, "{out}");
}
