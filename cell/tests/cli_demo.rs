//! `cell demo --json --seed S --out DIR`: the whole cell against the simulated cell; every bar of
//! issue 11 checked on the report, and the artifacts on disk.

mod support;

use serde_json::Value;
use support::{run, scratch};

#[test]
fn demo_meets_every_bar_and_writes_its_artifacts() {
    let out = scratch("cli_demo", "out");
    let _ = std::fs::remove_dir_all(&out);
    let o = out.display().to_string();
    let t = std::time::Instant::now();
    let (code, stdout, stderr) = run(&["demo", "--json", "--seed", "3", "--out", &o]);
    let wall = t.elapsed().as_secs_f64();
    eprintln!("{stderr}");
    assert_eq!(code, 0, "stdout: {stdout}\nstderr: {stderr}");
    let r: Value = serde_json::from_str(&stdout).expect("one JSON document on stdout");
    // the DESIGN §5 keys
    for k in [
        "calibration_error_mm",
        "calibration_error_deg",
        "parts",
        "executed",
        "seconds",
    ] {
        assert!(!r[k].is_null(), "report lacks {k}: {r}");
    }
    let num = |v: &Value, k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("{k} is not a number in {v}"))
    };
    assert!(num(&r, "calibration_error_mm") <= 0.5, "{r}");
    assert!(num(&r, "calibration_error_deg") <= 0.05, "{r}");
    assert_eq!(r["executed"], Value::Bool(true), "{r}");
    assert!(num(&r, "seconds") < 300.0 && wall < 300.0, "{wall} s");
    let parts = r["parts"].as_array().unwrap();
    let names: Vec<&str> = parts.iter().map(|p| p["name"].as_str().unwrap()).collect();
    for want in ["box", "plate"] {
        assert!(names.contains(&want), "{names:?}");
    }
    for p in parts {
        assert!(num(p, "localization_error_mm") <= 0.5, "{p}");
        assert!(num(p, "localization_error_deg") <= 0.1, "{p}");
        assert!(num(p, "path_error_mm") <= 1.0, "{p}");
        // the path error is measured, not zero by construction
        assert!(num(p, "path_error_mm") > 0.0, "{p}");
        let name = p["name"].as_str().unwrap();
        for f in [
            format!("clearance_{name}.svg"),
            format!("localization_{name}.png"),
        ] {
            let meta = std::fs::metadata(out.join(&f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert!(meta.len() > 1000, "{f} is {} bytes", meta.len());
        }
        let svg = std::fs::read_to_string(out.join(format!("clearance_{name}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") || svg.starts_with("<?xml"),
            "{name} svg"
        );
        let png = image::open(out.join(format!("localization_{name}.png"))).unwrap();
        assert_eq!((png.width(), png.height()), (1280, 1024));
    }
    // report.json is the printed report; the journal has every job, each succeeded
    let file: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(file["parts"], r["parts"]);
    let journal = std::fs::read_to_string(out.join("journal.jsonl")).unwrap();
    let succeeded = journal
        .lines()
        .filter(|l| l.contains("\"event\":\"succeeded\""))
        .count();
    assert_eq!(succeeded, parts.len(), "{journal}");
    assert!(out.join("calibration/zivid.json").exists());
    // progress on stderr, by step
    for step in [
        "startup",
        "calibration",
        "capture",
        "localize",
        "validate",
        "execute",
    ] {
        assert!(stderr.contains(step), "no `{step}` progress in stderr");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn demo_bad_input_is_a_clear_error() {
    let (code, stdout, err) = run(&["demo", "--parts", "wheel"]);
    assert_eq!(code, 1);
    assert!(stdout.is_empty());
    assert!(
        err.contains("--parts wheel") && err.contains("box"),
        "{err}"
    );
    let (code, _, err) = run(&["demo", "--views", "3"]);
    assert_eq!(code, 1);
    assert!(err.contains("--views 3"), "{err}");
    let (code, _, err) = run(&["demo", "--cell", "/nonexistent/cell.toml"]);
    assert_eq!(code, 1);
    assert!(err.contains("/nonexistent/cell.toml"), "{err}");
}
