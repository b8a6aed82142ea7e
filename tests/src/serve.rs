//! `cell serve` end-to-end helpers: a scratch copy of the demo cell, a calibration fixture
//! and a one-shot HTTP client. Also compiled into `cell/tests/serve_cli.rs` (`#[path]`), which
//! needs the `cell` binary only that package's tests get.

#![allow(dead_code)] // each including test uses its own subset

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;
use tokio::net::TcpStream;

/// The project's demo cell description (`assets/cell/cell.toml`).
pub const DEMO_CELL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cell/cell.toml");

/// A fresh scratch folder under the system temp dir.
pub fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cell-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch folder");
    d
}

/// Writes `dir/cell.toml`: the demo cell with its relative asset paths made absolute (so the
/// calibration and journal land in `dir`, not in the checkout), passed through `edit`.
pub fn demo_cell_in(dir: &Path, edit: impl FnOnce(String) -> String) -> std::path::PathBuf {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let text = std::fs::read_to_string(DEMO_CELL).expect("demo cell");
    let text = text.replace("\"../", &format!("\"{}/", assets.display()));
    let path = dir.join("cell.toml");
    std::fs::write(&path, edit(text)).expect("write cell.toml");
    path
}

/// Writes `calibration/<sensor>.json` beside `cell` for every sensor, with the simulated
/// cell's true mounting (`T_flange_camera` or `T_base_camera` at `seed`) and the given
/// residuals: a stand-in for a run of `cell calibrate` (whose accuracy
/// `cell/tests/cli_calib_routine.rs` checks), so these tests do not spend minutes calibrating.
pub fn write_truth_calibration(cell: &Path, seed: Option<u64>, rms_px: f64) {
    let desc = cell_types::cell::CellDescription::load(cell).expect("cell loads");
    let world = sim::world::World::new(&desc, seed).expect("world builds");
    let gt = sim::cell::GroundTruth::of(&world);
    let dir = cell.parent().unwrap().join("calibration");
    std::fs::create_dir_all(&dir).unwrap();
    for (name, s) in &gt.sensors {
        let (key, pose) = match &s.t_flange_camera {
            Some(f) => ("T_flange_camera", *f),
            None => ("T_base_camera", s.t_base_camera),
        };
        let doc = serde_json::json!({
            key: pose,
            "intrinsics": s.intrinsics,
            "method": "ground truth of the simulated cell (e2e test fixture)",
            "sensor": { "name": name },
            "residuals": { "rms_px": rms_px },
            "verification": { "rms_px": rms_px, "max_mm": 0.01, "max_deg": 0.002 },
        });
        std::fs::write(
            dir.join(format!("{name}.json")),
            serde_json::to_string_pretty(&doc).unwrap(),
        )
        .unwrap();
    }
}

/// One HTTP/1.1 request over a fresh connection; returns the status code and the JSON body
/// (a JSON string holding the raw body when it is not JSON).
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, serde_json::Value) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = TcpStream::connect(addr).await.expect("API connects");
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(20), s.read_to_end(&mut out))
        .await
        .expect("response in time")
        .unwrap();
    let text = String::from_utf8_lossy(&out).to_string();
    let code: u16 = text.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("");
    (
        code,
        serde_json::from_str(body).unwrap_or(serde_json::Value::String(body.to_string())),
    )
}

/// `POST /api/jobs` for the cell's program `program`, with `token`: the status code and the
/// answer.
pub async fn post_job(api: SocketAddr, token: &str, program: &str) -> (u16, serde_json::Value) {
    let body = serde_json::json!({ "program": program }).to_string();
    http(api, "POST", "/api/jobs", Some(token), &body).await
}

/// The UR home pose the serve tests' programs start from (rad).
pub const SWING_HOME: [f64; 6] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// A base-frame program of joint moves (no part, so no capture): joint 0 swings ±`swing` rad
/// around [`SWING_HOME`] `n` times at `speed` rad/s.
pub fn swing_program(name: &str, swing: f64, n: usize, speed: f64) -> String {
    let home = SWING_HOME;
    let mut s = format!("name = \"{name}\"\nframe = \"base\"\ntool = \"spray_gun\"\n\n[[steps]]\ntype = \"movej\"\njoints = {home:?}\nspeed = 1.0\n");
    for i in 0..n {
        let mut q = home;
        q[0] += if i % 2 == 0 { swing } else { -swing };
        s += &format!(
            "\n[[steps]]\ntype = \"movej\"\njoints = {q:?}\nspeed = {speed}\nacceleration = 2.0\n"
        );
    }
    s + &format!("\n[[steps]]\ntype = \"movej\"\njoints = {home:?}\nspeed = {speed}\n")
}
