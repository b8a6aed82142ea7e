//! The `cell serve` binary: `--sim` to READY, the API on the printed address, SIGTERM stops it
//! cleanly; bad arguments and files are clear errors with exit code 1.

#[path = "../../tests/src/serve.rs"]
mod serve_support;

use serve_support::{demo_cell_in, http, scratch, write_truth_calibration};
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cell runs")
}

/// Reads stdout until the READY line; returns the API address.
fn wait_ready(child: &mut Child, timeout: Duration) -> SocketAddr {
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let t0 = Instant::now();
    loop {
        let left = timeout.saturating_sub(t0.elapsed());
        let line = rx.recv_timeout(left).unwrap_or_else(|_| {
            let _ = child.kill();
            let mut err = String::new();
            use std::io::Read;
            let _ = child.stderr.take().unwrap().read_to_string(&mut err);
            panic!("no READY line within {timeout:?}; stderr:\n{err}")
        });
        if let Some(rest) = line.strip_prefix("READY: operator API on http://") {
            let addr = rest.split('/').next().unwrap();
            return addr.parse().unwrap();
        }
        assert!(!line.starts_with("NOT READY"), "{line}");
    }
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_sim_to_ready_then_sigterm_stops_cleanly() {
    let dir = scratch("serve-cli-ready");
    let cell = demo_cell_in(&dir, |t| t);
    write_truth_calibration(&cell, None, 0.05);
    let token = dir.join("token");
    std::fs::write(&token, "cli-token\n").unwrap();
    let journal = dir.join("journal");
    let mut child = spawn(&[
        "serve",
        cell.to_str().unwrap(),
        "--sim",
        "--bind",
        "127.0.0.1:0",
        "--token-file",
        token.to_str().unwrap(),
        "--journal",
        journal.to_str().unwrap(),
    ]);
    let addr = wait_ready(&mut child, Duration::from_secs(60));
    let (code, st) = http(addr, "GET", "/api/status", None, "").await;
    assert_eq!((code, st["state"].as_str()), (200, Some("ready")), "{st:#}");
    let (code, page) = http(addr, "GET", "/", None, "").await;
    assert_eq!(code, 200);
    assert!(page
        .as_str()
        .unwrap()
        .contains("<title>cell: operator</title>"));
    // the token from the file is the one the API wants
    let (code, e) = http(addr, "POST", "/api/jobs", Some("cli-token"), "{").await;
    assert_eq!(code, 400, "{e}");
    let (code, _) = http(addr, "POST", "/api/jobs", Some("other"), "{").await;
    assert_eq!(code, 401);

    signal(&child, "-TERM");
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(err.contains("SIGTERM: stopped (robot at rest"), "{err}");
    assert!(journal.join("jobs.jsonl").exists());
}

#[test]
fn bad_arguments_and_files_exit_1_with_the_reason() {
    let dir = scratch("serve-cli-bad");
    let cell = demo_cell_in(&dir, |t| t);
    let empty = dir.join("empty-token");
    std::fs::write(&empty, "\n").unwrap();
    let spaced = dir.join("spaced-token");
    std::fs::write(&spaced, "two words\n").unwrap();
    let c = cell.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["serve", "/nonexistent/cell.toml", "--sim"],
            "/nonexistent/cell.toml",
        ),
        (
            vec!["serve", c, "--sim", "--token-file", "/nonexistent/token"],
            "--token-file /nonexistent/token: cannot read",
        ),
        (
            vec!["serve", c, "--sim", "--token-file", empty.to_str().unwrap()],
            "the file is empty",
        ),
        (
            vec![
                "serve",
                c,
                "--sim",
                "--token-file",
                spaced.to_str().unwrap(),
            ],
            "one line without spaces",
        ),
        (
            vec!["serve", c, "--sim", "--watchdog-ms", "5"],
            "--watchdog-ms 5",
        ),
        (
            vec!["serve", c, "--sim", "--connect-timeout", "nan"],
            "--connect-timeout NaN",
        ),
        (
            vec!["serve", c, "--bind", "localhost"],
            "invalid socket address",
        ),
        (vec!["serve", c, "--seed", "3"], "--sim"),
    ];
    for (args, want) in cases {
        let o = Command::new(env!("CARGO_BIN_EXE_cell"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_ne!(o.status.code(), Some(0), "{args:?}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?}");
    }
}
