//! `cell pose eval` end to end through the binary: three simulated scenes of the demo parts,
//! the JSON report's shape and consistency, and bad arguments.

use serde_json::Value;
use std::process::Command;

fn run(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn eval_three_scenes_reports_errors_and_rates() {
    // Small initial errors so the three scenes converge; the bar itself is measured by the
    // N = 200 run (BENCHMARKS.md), not here.
    let (rc, out, err) = run(&[
        "--json",
        "pose",
        "eval",
        "--scenes",
        "3",
        "--seed",
        "5",
        "--parts",
        "box,plate,door",
        "--init-error",
        "0.01,3",
        // Coarser sampling keeps the test short; the door is sampled at its own coarser spacing.
        "--spacing",
        "0.003",
    ]);
    assert_eq!(rc, 0, "{err}");
    let doc: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(doc["scenes"], 3);
    let results = doc["results"].as_array().unwrap();
    assert_eq!(results.len(), 3);
    let parts: Vec<&str> = results
        .iter()
        .map(|r| r["part"].as_str().unwrap())
        .collect();
    assert_eq!(parts, ["box", "plate", "door"]);
    let mut successes = 0;
    for r in results {
        let t = &r["refine"];
        let init_t = t["init_translation_error"].as_f64().unwrap();
        let init_r = t["init_rotation_error_deg"].as_f64().unwrap();
        assert!(init_t <= 0.01 && init_r <= 3.0, "{r}");
        for k in [
            "translation_error",
            "rotation_error_deg",
            "add",
            "add_s",
            "mssd",
            "mspd",
        ] {
            assert!(t[k].as_f64().is_some(), "{k} missing: {r}");
        }
        // Without symmetries ADD-S ≤ ADD ≤ MSSD.
        let (add, adds, mssd) = (
            t["add"].as_f64().unwrap(),
            t["add_s"].as_f64().unwrap(),
            t["mssd"].as_f64().unwrap(),
        );
        assert!(adds <= add + 1e-9 && add <= mssd + 1e-9, "{r}");
        if t["success"].as_bool().unwrap() {
            successes += 1;
            assert_eq!(t["status"], "found");
            assert!(t["translation_error"].as_f64().unwrap() <= 0.0005);
            assert!(t["rotation_error_deg"].as_f64().unwrap() <= 0.1);
        }
    }
    let s = &doc["refine"];
    assert_eq!(s["trials"], 3);
    assert_eq!(s["successes"].as_u64().unwrap(), successes);
    assert!(successes >= 2, "{out}");
    assert!(doc["global"].is_null());
}

#[test]
fn bad_arguments_are_clear_errors() {
    let (rc, _, err) = run(&["pose", "eval", "--scenes", "0"]);
    assert_ne!(rc, 0);
    assert!(err.contains("--scenes"), "{err}");
    let (rc, _, err) = run(&["pose", "eval", "--scenes", "1", "--parts", "nosuchpart"]);
    assert_ne!(rc, 0);
    assert!(err.contains("nosuchpart"), "{err}");
    let (rc, _, err) = run(&["pose", "eval", "--scenes", "1", "--init-error=-1,3"]);
    assert_ne!(rc, 0);
    assert!(err.contains("init-error"), "{err}");
}
