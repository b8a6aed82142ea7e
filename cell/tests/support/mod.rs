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
