//! `cell program time PATH.json` end to end: JSON output shape, limits on the samples, errors.

use std::path::PathBuf;
use std::process::Command;

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cell_program_time_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn cell(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn times_a_path_and_prints_one_json_document() {
    // Joint 0 moves 2 rad in a straight line (vmax 1, amax 2): trapezoid of 2/1 + 1/2 = 2.5 s.
    let p = write(
        "line.json",
        r#"{ "waypoints": [[0, 0.5], [1, 0.5], [2, 0.5]], "vmax": [1, 1], "amax": [2, 2] }"#,
    );
    let out = cell(&["program", "time", p.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let duration = doc["duration"].as_f64().unwrap();
    assert!((duration - 2.5).abs() <= 0.0021, "duration {duration}");
    let dt = doc["samples"]["dt"].as_f64().unwrap();
    assert_eq!(dt, 0.002);
    let q: Vec<Vec<f64>> = serde_json::from_value(doc["samples"]["q"].clone()).unwrap();
    assert_eq!(q.len(), (duration / dt).round() as usize + 1);
    assert_eq!(q[0], vec![0.0, 0.5]);
    assert_eq!(q[q.len() - 1], vec![2.0, 0.5]);
    for k in 1..q.len() - 1 {
        let v = (q[k + 1][0] - q[k][0]) / dt;
        let a = (q[k + 1][0] - 2.0 * q[k][0] + q[k - 1][0]) / (dt * dt);
        assert!(
            v.abs() <= 1.0005 && a.abs() <= 2.0 * 1.0005,
            "sample {k}: v={v} a={a}"
        );
        assert_eq!(q[k][1], 0.5);
    }
    let qd: Vec<Vec<f64>> = serde_json::from_value(doc["samples"]["qd"].clone()).unwrap();
    assert_eq!(qd.len(), q.len());
    assert_eq!(qd[0], vec![0.0, 0.0]);

    let text = cell(&["program", "time", p.to_str().unwrap()]);
    assert!(text.status.success());
    assert!(String::from_utf8_lossy(&text.stdout).contains("duration: 2.50"));
}

#[test]
fn bad_input_exits_1_naming_file_and_field() {
    let cases = [
        (
            "one.json",
            r#"{ "waypoints": [[0]], "vmax": [1], "amax": [1] }"#,
            "waypoints",
        ),
        (
            "len.json",
            r#"{ "waypoints": [[0, 1], [1]], "vmax": [1, 1], "amax": [1, 1] }"#,
            "waypoints[1]",
        ),
        (
            "vneg.json",
            r#"{ "waypoints": [[0], [1]], "vmax": [-1], "amax": [1] }"#,
            "vmax[0]",
        ),
        (
            "alen.json",
            r#"{ "waypoints": [[0], [1]], "vmax": [1], "amax": [1, 2] }"#,
            "amax",
        ),
        (
            "str.json",
            r#"{ "waypoints": [[0], ["a"]], "vmax": [1], "amax": [1] }"#,
            "waypoints[1][0]",
        ),
        (
            "nan.json",
            r#"{ "waypoints": [[0], [NaN]], "vmax": [1], "amax": [1] }"#,
            "not valid JSON",
        ),
        (
            "same.json",
            r#"{ "waypoints": [[1], [1]], "vmax": [1], "amax": [1] }"#,
            "zero length",
        ),
    ];
    for (name, text, field) in cases {
        let p = write(name, text);
        let out = cell(&["program", "time", p.to_str().unwrap(), "--json"]);
        assert_eq!(out.status.code(), Some(1), "{name}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(name) && err.contains(field),
            "{name}: stderr '{err}' should name {field}"
        );
        assert!(out.stdout.is_empty(), "{name}: nothing on stdout");
    }
    let out = cell(&["program", "time", "/nonexistent/path.json"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/path.json"));
}
