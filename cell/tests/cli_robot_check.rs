//! `cell robot check CELL.toml --configs CONFIGS.json` end to end with the project's UR5e.

mod support;

use std::path::{Path, PathBuf};
use support::run;

const UR5E: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/robots/ur5e/ur5e.urdf"
);

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cli-robot-check-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cell_toml(d: &Path) -> PathBuf {
    // At q = 0 the forearm runs along +x from x = 0.425 to 0.817 at z = 0.1625: the box sits on it.
    let text = format!(
        r#"[robot]
urdf = "{UR5E}"
base_link = "base_link"
flange_link = "tool0"

[[obstacles]]
name = "box"
box = [0.1, 0.1, 0.1]
pose = {{ translation = [0.6, 0.0, 0.17], rotation = [0, 0, 0, 1] }}

[[obstacles]]
name = "table"
box = [1.2, 1.2, 0.05]
pose = {{ translation = [0.0, 0.0, -0.03], rotation = [0, 0, 0, 1] }}
"#
    );
    let p = d.join("cell.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// `cell robot check CELL --configs CONFIGS --acm-samples 0` (allowed pairs: adjacent links only).
fn check_adjacency_only(cell: &Path, configs: &Path) -> (i32, String, String) {
    run(&[
        "robot",
        "check",
        cell.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
        "--acm-samples",
        "0",
    ])
}

#[test]
fn json_results_for_free_and_colliding_configs() {
    let d = dir("ok");
    let cell = cell_toml(&d);
    let configs = d.join("configs.json");
    std::fs::write(
        &configs,
        r#"{ "joints": [[0, -1.5707963, 0, -1.5707963, 0, 0], [0, 0, 0, 0, 0, 0], [0, -1.5707963, 2.9, 0, 0, 0]] }"#,
    )
    .unwrap();
    let acm = d.join("acm.json");
    let (code, out, err) = run(&[
        "robot",
        "check",
        cell.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
        "--json",
        "--acm-samples",
        "2000",
        "--acm",
        acm.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON document");
    let r = v["results"].as_array().unwrap();
    assert_eq!(r.len(), 3);
    assert!(v["seconds"].as_f64().unwrap() >= 0.0);
    // Upright: free, with a positive clearance.
    assert_eq!(r[0]["collision"], false);
    assert!(r[0]["min_distance"].as_f64().unwrap() > 0.0);
    assert_eq!(r[0]["pairs"].as_array().unwrap().len(), 0);
    // Stretched out: the forearm goes through the box.
    assert_eq!(r[1]["collision"], true);
    assert_eq!(r[1]["min_distance"], 0.0);
    assert_eq!(r[1]["pairs"], serde_json::json!([["forearm_link", "box"]]));
    // Folded elbow: self collision.
    assert_eq!(r[2]["collision"], true);
    assert!(r[2]["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .all(|p| p[1] != "box" && p[1] != "table"));
    // The sampled matrix was cached, and a second run loads it and answers the same.
    assert!(acm.exists());
    let (code2, out2, _) = run(&[
        "robot",
        "check",
        cell.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
        "--json",
        "--acm",
        acm.to_str().unwrap(),
    ]);
    assert_eq!(code2, 0);
    let v2: serde_json::Value = serde_json::from_str(&out2).unwrap();
    assert_eq!(v2["results"], v["results"]);

    // Human-readable form.
    let (code, out, _) = run(&[
        "robot",
        "check",
        cell.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
        "--acm",
        acm.to_str().unwrap(),
    ]);
    assert_eq!(code, 0);
    assert!(
        out.contains("config 1: COLLISION: forearm_link / box"),
        "{out}"
    );
    assert!(out.contains("config 0: free, clearance"), "{out}");
}

#[test]
fn bad_configs_are_clear_errors() {
    let d = dir("bad");
    let cell = cell_toml(&d);
    let configs = d.join("short.json");
    std::fs::write(&configs, r#"{ "joints": [[0, 0, 0, 0, 0, 0], [0, 0, 0]] }"#).unwrap();
    let (code, _, err) = check_adjacency_only(&cell, &configs);
    assert_eq!(code, 1);
    assert!(
        err.contains("short.json") && err.contains("joints[1]") && err.contains("expected 6"),
        "{err}"
    );

    std::fs::write(&configs, r#"{ "joints": [[0, 0, "x", 0, 0, 0]] }"#).unwrap();
    let (code, _, err) = check_adjacency_only(&cell, &configs);
    assert_eq!(code, 1);
    assert!(err.contains("short.json:1:"), "{err}");

    let (code, _, err) = check_adjacency_only(&cell, Path::new("/nonexistent/c.json"));
    assert_eq!(code, 1);
    assert!(err.contains("/nonexistent/c.json"), "{err}");

    let (code, _, err) = run(&[
        "robot",
        "check",
        cell.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
        "--tool",
        "gun",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("gun"), "{err}");
}

/// Each broken field of the cell description stops the command with exit code 1, a message
/// naming the file, line, column and field, and nothing on stdout.
#[test]
fn broken_cell_description_fields_exit_1() {
    let d = dir("badcell");
    let good = std::fs::read_to_string(cell_toml(&d)).unwrap();
    let configs = d.join("configs.json");
    std::fs::write(&configs, r#"{ "joints": [[0, 0, 0, 0, 0, 0]] }"#).unwrap();
    let cases: &[(&str, &str, &str)] = &[
        (
            "box = [0.1, 0.1, 0.1]",
            "box = [0.1, 0.1]",
            "cell.toml:8:7: obstacles[0].box: expected 3 numbers, got 2",
        ),
        (
            "box = [1.2, 1.2, 0.05]",
            "box = [1.2, 1.2, 0.0]",
            "obstacles[1].box: expected 3 positive numbers",
        ),
        (
            "rotation = [0, 0, 0, 1] }\n\n",
            "rotation = [0, 0, 0, 0] }\n\n",
            "obstacles[0].pose: rotation: quaternion has zero length",
        ),
        (
            "flange_link = \"tool0\"",
            "flange_link = \"tool0\"\nreach = 1.0",
            "cell.toml:5:1: robot.reach: unknown field `reach`",
        ),
        (
            "name = \"table\"",
            "name = \"box\"",
            "obstacles[1].name: duplicate name `box`",
        ),
        (
            "box = [0.1, 0.1, 0.1]",
            "sphere = \"big\"",
            "obstacles[0].sphere: invalid type: string \"big\"",
        ),
        (
            "urdf = \"",
            "urdf = \"/nonexistent",
            "cell.toml:2:8: robot.urdf: file not found",
        ),
    ];
    for (from, to, want) in cases {
        assert!(good.contains(from), "fixture lacks {from:?}");
        let path = d.join("cell.toml");
        std::fs::write(&path, good.replacen(from, to, 1)).unwrap();
        let (code, out, err) = check_adjacency_only(&path, &configs);
        assert_eq!(code, 1, "{to}: {err}");
        assert!(out.is_empty(), "{to}: printed {out}");
        assert!(err.contains(want), "{to}:\n  got  {err}\n  want {want}");
    }
}
