//! `cell check CELL.toml --program NAME --part-pose POSE.json` on the demo cell and broken
//! variants of it.

mod support;

use std::path::{Path, PathBuf};
use support::run;

const ASSETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets");

/// A copy of the demo cell in its own folder, with the program text and cell text edited.
fn cell_variant(name: &str, edit_cell: &str, edit_program: impl Fn(String) -> String) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cli-check-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let cell = std::fs::read_to_string(format!("{ASSETS}/cell/cell.toml"))
        .unwrap()
        .replace("\"../programs/door_spray.toml\"", "\"door_spray.toml\"")
        .replace("\"../", &format!("\"{ASSETS}/"));
    std::fs::write(d.join("cell.toml"), format!("{cell}\n{edit_cell}")).unwrap();
    let prog = std::fs::read_to_string(format!("{ASSETS}/programs/door_spray.toml")).unwrap();
    std::fs::write(d.join("door_spray.toml"), edit_program(prog)).unwrap();
    d.join("cell.toml")
}

fn pose_file(dir: &Path, translation: [f64; 3]) -> PathBuf {
    let p = dir.join("pose.json");
    std::fs::write(
        &p,
        format!(
            r#"{{ "translation": {translation:?}, "rotation": [0.0, 0.0, 0.7071067811865476, 0.7071067811865476] }}"#
        ),
    )
    .unwrap();
    p
}

fn check(cell: &Path, pose: &Path, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec![
        "check",
        cell.to_str().unwrap(),
        "--program",
        "door_spray",
        "--part-pose",
        pose.to_str().unwrap(),
        "--acm-samples",
        "2000",
    ];
    args.extend_from_slice(extra);
    run(&args)
}

#[test]
fn the_demo_door_program_passes_with_report_and_plot() {
    let cell = PathBuf::from(format!("{ASSETS}/cell/cell.toml"));
    let pose = PathBuf::from(format!("{ASSETS}/programs/door_pose.json"));
    let svg = std::env::temp_dir().join(format!("cli-check-{}.svg", std::process::id()));
    let (code, out, err) = check(&cell, &pose, &["--json", "--svg", svg.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}\n{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(doc["pass"], true);
    assert!(doc["first_violation"].is_null());
    assert!(
        doc["min_clearance_m"].as_f64().unwrap() > 0.01,
        "{}",
        doc["min_clearance_m"]
    );
    assert!(doc["duration"].as_f64().unwrap() > 1.0);
    let n = doc["samples"].as_u64().unwrap() as usize;
    assert_eq!(doc["clearance"]["clearance_m"].as_array().unwrap().len(), n);
    assert_eq!(doc["clearance"]["time"].as_array().unwrap().len(), n);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<polyline"));
    let (code, text, _) = check(&cell, &pose, &[]);
    assert_eq!(code, 0);
    assert!(text.contains("program door_spray: PASS"), "{text}");
}

#[test]
fn a_colliding_program_fails_naming_step_sample_time_pair_and_depth() {
    // A block standing on the door in the middle of the spray raster.
    let cell = cell_variant(
        "collide",
        "[[obstacles]]\nname = \"blocker\"\nbox = [0.05, 0.05, 0.3]\npose = { translation = [0.56, 0.0, 0.2], rotation = [0, 0, 0, 1] }\n",
        |p| p,
    );
    let pose = pose_file(cell.parent().unwrap(), [0.56, 0.0, 0.111]);
    let (code, out, err) = check(&cell, &pose, &["--json"]);
    assert_eq!(code, 1, "{out}\n{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(doc["pass"], false);
    let v = &doc["first_violation"];
    assert_eq!(v["kind"], "collision", "{v}");
    assert_eq!(v["pair"][1], "blocker", "{v}");
    assert!(v["step"].as_u64().is_some() && v["sample"].as_u64().is_some());
    assert!(v["time"].as_f64().is_some(), "{v}");
    assert!(v["depth"].as_f64().unwrap() >= 0.0);
    assert!(
        err.contains("failed validation") && err.contains("nothing may be executed"),
        "{err}"
    );
}

#[test]
fn an_unreachable_part_pose_fails_with_exit_1() {
    let cell = cell_variant("far", "", |p| p);
    let pose = pose_file(cell.parent().unwrap(), [1.6, 0.0, 0.111]);
    let (code, out, err) = check(&cell, &pose, &[]);
    assert_eq!(code, 1, "{out}\n{err}");
    assert!(
        out.contains("FAIL") && out.contains("out of reach"),
        "{out}"
    );
}

/// An edit of the program text.
type Edit = Box<dyn Fn(String) -> String>;

#[test]
fn bad_programs_are_refused_naming_file_field_and_problem() {
    let cases: [(&str, Edit, &str); 4] = [
        (
            "tool",
            Box::new(|p: String| p.replace("tool = \"spray_gun\"", "tool = \"nozzle\"")),
            "tool: unknown tool `nozzle`",
        ),
        (
            "frame",
            Box::new(|p: String| p.replace("frame = \"part:door\"", "frame = \"part:hood\"")),
            "frame: unknown part `hood`",
        ),
        (
            "badframe",
            Box::new(|p: String| p.replace("frame = \"part:door\"", "frame = \"world\"")),
            "door_spray.toml:4:9: frame: unknown frame `world`",
        ),
        (
            "nan",
            Box::new(|p: String| p.replacen("-1.5708, 0.0]", "-1.5708, nan]", 1)),
            "door_spray.toml:9:",
        ),
    ];
    for (name, edit, want) in cases {
        let cell = cell_variant(name, "", edit);
        let pose = pose_file(cell.parent().unwrap(), [0.56, 0.0, 0.111]);
        let (code, out, err) = check(&cell, &pose, &[]);
        assert_eq!(code, 1, "{name}: {out}\n{err}");
        assert!(err.contains(want), "{name}: {err}");
    }
    let cell = cell_variant("nopose", "", |p| p);
    let (code, _, err) = run(&["check", cell.to_str().unwrap(), "--program", "door_spray"]);
    assert_eq!(code, 1);
    assert!(err.contains("--part-pose"), "{err}");
    let (code, _, err) = run(&["check", cell.to_str().unwrap(), "--program", "hood_spray"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("no such program") && err.contains("door_spray"),
        "{err}"
    );
    let bad = cell.parent().unwrap().join("bad_pose.json");
    std::fs::write(
        &bad,
        r#"{ "translation": [0.5, 0.0], "rotation": [0, 0, 0, 1] }"#,
    )
    .unwrap();
    let (code, _, err) = check(&cell, &bad, &[]);
    assert_eq!(code, 1);
    assert!(
        err.contains("bad_pose.json: ") && err.contains("translation: expected 3 numbers"),
        "{err}"
    );
}
