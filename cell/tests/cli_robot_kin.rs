//! `cell robot fk` and `cell robot ik` end to end: JSON shapes, agreement with the reference
//! vectors, and clear errors with exit code 1.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn urdf() -> PathBuf {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/ur5e/ur5e.urdf"
    ))
    .to_path_buf()
}

fn cell(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .output()
        .expect("cell runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("exactly one JSON document")
}

fn fails(out: &Output, needle: &str) {
    assert_eq!(
        out.status.code(),
        Some(1),
        "stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "stderr lacks '{needle}': {err}");
    assert!(!err.contains("panicked"), "{err}");
}

fn tmp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cell-kin-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn fk_gives_the_tool0_pose_in_base_link() {
    let u = urdf();
    let out = cell(&[
        "--json",
        "robot",
        "fk",
        u.to_str().unwrap(),
        "--joints",
        "0,0,0,0,0,0",
    ]);
    let v = json(&out);
    assert_eq!(v["link"], "tool0");
    assert_eq!(v["frame"], "base_link");
    let t: Vec<f64> = v["pose"]["translation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    // base_link = base rotated by π about z: (0.8172, 0.2329, 0.0628).
    for (a, b) in t.iter().zip([0.8172, 0.2329, 0.0628]) {
        assert!((a - b).abs() < 1e-9, "{t:?}");
    }
    assert_eq!(v["pose"]["rotation"].as_array().unwrap().len(), 4);
    // Named link, negative values, human-readable text.
    let out = cell(&[
        "robot",
        "fk",
        u.to_str().unwrap(),
        "--joints",
        "-1.57,0",
        "--link",
        "upper_arm_link",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("T_base_link_upper_arm_link"));
}

#[test]
fn ik_returns_solutions_that_fk_confirms() {
    let u = urdf();
    let q = [0.5, -1.2, 1.4, -1.8, -1.57, 0.3];
    let qs: Vec<String> = q.iter().map(|x| x.to_string()).collect();
    let fk = json(&cell(&[
        "--json",
        "robot",
        "fk",
        u.to_str().unwrap(),
        "--joints",
        &qs.join(","),
    ]));
    let pose = tmp("target.json", &fk["pose"].to_string());
    for extra in [&[][..], &["--kinematics", "ur5e"][..]] {
        let mut args = vec![
            "--json",
            "robot",
            "ik",
            u.to_str().unwrap(),
            "--pose",
            pose.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let v = json(&cell(&args));
        let sols = v["solutions"].as_array().unwrap();
        assert_eq!(sols.len(), 8);
        assert_eq!(v["method"], "analytic");
        let mut has_source = false;
        for s in sols {
            let s: Vec<f64> = s
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            has_source |= s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-7);
            let ss: Vec<String> = s.iter().map(|x| x.to_string()).collect();
            let back = json(&cell(&[
                "--json",
                "robot",
                "fk",
                u.to_str().unwrap(),
                "--joints",
                &ss.join(","),
            ]));
            for k in 0..3 {
                let a = back["pose"]["translation"][k].as_f64().unwrap();
                let b = fk["pose"]["translation"][k].as_f64().unwrap();
                assert!((a - b).abs() < 1e-9);
            }
        }
        assert!(has_source);
    }
    // In the UR `base` frame, from a ur_pose file.
    let p = tmp(
        "ur.json",
        r#"{ "ur_pose": [-0.4985, -0.4243, 0.384, -1.98, -2.42, 0.043] }"#,
    );
    let v = json(&cell(&[
        "--json",
        "robot",
        "ik",
        u.to_str().unwrap(),
        "--pose",
        p.to_str().unwrap(),
        "--base",
        "base",
        "--link",
        "tool0",
    ]));
    assert_eq!(v["solutions"].as_array().unwrap().len(), 8);
}

#[test]
fn bad_input_gives_clear_errors_and_exit_1() {
    let u = urdf();
    let us = u.to_str().unwrap();
    fails(
        &cell(&["robot", "fk", us, "--joints", "0,0,0"]),
        "expected 6 joint values",
    );
    fails(
        &cell(&["robot", "fk", us, "--joints", "0,0,NaN,0,0,0"]),
        "value 3 ('NaN') is not finite",
    );
    fails(
        &cell(&["robot", "fk", us, "--joints", "0,0,x,0,0,0"]),
        "value 3 ('x') is not a number",
    );
    fails(
        &cell(&["robot", "fk", "/no/such/robot.urdf", "--joints", "0"]),
        "/no/such/robot.urdf",
    );
    fails(
        &cell(&["robot", "fk", us, "--joints", "0", "--link", "nope"]),
        "link 'nope' is not in the robot",
    );
    let bad = tmp("bad.urdf", "<robot name=\"b\">\n<link name=\"a\"/><link name=\"b\"/>\n<joint name=\"j\" type=\"hinge\"><parent link=\"a\"/><child link=\"b\"/></joint>\n</robot>");
    fails(
        &cell(&["robot", "fk", bad.to_str().unwrap(), "--joints", "0"]),
        "bad.urdf:3: joint 'j': unknown joint type 'hinge'",
    );
    fails(
        &cell(&["robot", "ik", us, "--pose", "/no/pose.json"]),
        "/no/pose.json",
    );
    let nanpose = tmp(
        "nan.json",
        r#"{ "translation": [0, 0, 0], "rotation": [0, 0, 0, 0] }"#,
    );
    fails(
        &cell(&["robot", "ik", us, "--pose", nanpose.to_str().unwrap()]),
        "nan.json",
    );
    let ok = tmp(
        "ok.json",
        r#"{ "translation": [0.3, 0.2, 0.4], "rotation": [1, 0, 0, 0] }"#,
    );
    fails(
        &cell(&[
            "robot",
            "ik",
            us,
            "--pose",
            ok.to_str().unwrap(),
            "--kinematics",
            "ur10e",
        ]),
        "differs from ur10e",
    );
}
