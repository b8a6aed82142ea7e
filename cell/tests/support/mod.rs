//! What the CLI tests share: running the `cell` binary.

#![allow(dead_code)] // each test file uses its own subset

use std::process::Command;

/// Runs the `cell` binary built for these tests: (exit code, stdout, stderr).
pub fn run(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .output()
        .expect("the cell binary runs");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

/// `name` inside this test process's scratch folder `<temp>/<folder>_<pid>` (created).
pub fn scratch(folder: &str, name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("{folder}_{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("scratch folder");
    d.join(name)
}

/// Writes `v` as pretty JSON to `path`; returns the path as a string for the command line.
pub fn write_json(path: std::path::PathBuf, v: &serde_json::Value) -> String {
    std::fs::write(&path, serde_json::to_string_pretty(v).unwrap()).expect("scratch file");
    path.display().to_string()
}
