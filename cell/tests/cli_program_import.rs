//! `cell program import FILE --frame part:door [--out PROG.toml]`.

mod support;

use std::path::PathBuf;
use support::run;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cli-import-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

const SCRIPT: &str = "def spray():\n  # from the OLP tool\n  movej([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0], a=1.4, v=1.05)\n  movel(p[0.1, 0.0, 0.1, 3.14159, 0.0, 0.0], a=1.2, v=0.25)\n  set_standard_digital_out(0, True)\n  movep(p[0.2, 0.0, 0.1, 3.14159, 0.0, 0.0], a=1.2, v=0.2, r=0.005)\n  set_standard_digital_out(0, False)\n  sleep(0.5)\nend\n";

#[test]
fn urscript_imports_into_a_program_file_that_loads() {
    let d = dir("script");
    let src = d.join("spray.script");
    std::fs::write(&src, SCRIPT).unwrap();
    let out = d.join("spray.toml");
    let (code, stdout, err) = run(&[
        "program",
        "import",
        src.to_str().unwrap(),
        "--frame",
        "part:door",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{stdout}\n{err}");
    let doc: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(doc["name"], "spray");
    assert_eq!(doc["frame"], "part:door");
    assert_eq!(doc["steps"], 6);
    assert_eq!(doc["moves"], 3);
    let p = programs::program::Program::load(&out).unwrap();
    assert_eq!(p.steps.len(), 6);
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.contains("type = \"movep\"") && text.contains("type = \"set_digital_out\""),
        "{text}"
    );
}

#[test]
fn csv_imports_and_prints_toml() {
    let d = dir("csv");
    let src = d.join("path.csv");
    std::fs::write(
        &src,
        "x,y,z,rx,ry,rz\n0.1,0,0.1,3.14159,0,0\n0.2,0,0.1,3.14159,0,0\n",
    )
    .unwrap();
    let (code, stdout, err) = run(&[
        "program",
        "import",
        src.to_str().unwrap(),
        "--frame",
        "part:door",
        "--speed",
        "0.15",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.contains("frame = \"part:door\"") && stdout.contains("speed = 0.15"),
        "{stdout}"
    );
}

#[test]
fn bad_input_is_refused_with_file_and_line() {
    let d = dir("bad");
    let src = d.join("bad.script");
    std::fs::write(&src, SCRIPT.replace("  sleep(0.5)", "  sleep(0.5\n")).unwrap();
    let (code, _, err) = run(&[
        "program",
        "import",
        src.to_str().unwrap(),
        "--frame",
        "part:door",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("bad.script:8: sleep: missing `)`"), "{err}");
    let csv = d.join("bad.csv");
    std::fs::write(&csv, "0.1,0,0.1,3.14159,0,0\n0.2,0,0.1,3.14159,0\n").unwrap();
    let (code, _, err) = run(&["program", "import", csv.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("bad.csv:2: expected 6 values"), "{err}");
    let (code, _, err) = run(&[
        "program",
        "import",
        csv.to_str().unwrap(),
        "--frame",
        "door",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("--frame: unknown frame `door`"), "{err}");
}
