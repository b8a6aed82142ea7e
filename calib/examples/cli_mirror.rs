//! Minimal stand-in for `cell calib handeye|detect ... --json`, used by bench/opencv_handeye.py
//! when the full `cell` binary is not built: same arguments, same JSON keys for the poses and
//! corners. Usage: cli_mirror calib handeye INPUT.json --method M --json
//!                 cli_mirror calib detect IMAGE --pattern 9x6 --json

use calib::detect::{detect_checkerboard, Gray};
use calib::refine::{refine_pairs, solve_views, RefineOptions, View};
use calib::synth::Board;
use calib::{solve_pairs, HandEyeOptions, Method, PosePair, Setup};
use cell_types::{Intrinsics, Pose};
use serde_json::json;

#[derive(serde::Deserialize)]
struct Input {
    setup: Setup,
    pairs: Option<Vec<PosePair>>,
    views: Option<Vec<View>>,
    board: Option<Board>,
    intrinsics: Option<Intrinsics>,
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let opt = |name: &str| {
        a.iter()
            .position(|s| s == name)
            .and_then(|i| a.get(i + 1))
            .cloned()
    };
    let r = match a.get(2).map(|s| s.as_str()) {
        Some("handeye") => handeye(&a[3], opt("--method").unwrap_or_else(|| "refine".into())),
        Some("detect") => detect(&a[3], &opt("--pattern").unwrap_or_default()),
        _ => Err("usage: cli_mirror calib handeye|detect ...".into()),
    };
    if let Err(e) = r {
        eprintln!("{e}");
        std::process::exit(1);
    }
}

fn handeye(path: &str, method: String) -> Result<(), String> {
    let input: Input =
        serde_json::from_str(&std::fs::read_to_string(path).map_err(|e| e.to_string())?)
            .map_err(|e| e.to_string())?;
    let m = if method == "refine" {
        None
    } else {
        Some(Method::parse(&method).ok_or("bad method")?)
    };
    let opts = HandEyeOptions::default();
    let x = if let Some(pairs) = &input.pairs {
        let init = solve_pairs(input.setup, pairs, m.unwrap_or(Method::Park), &opts)
            .map_err(|e| e.to_string())?;
        match m {
            Some(_) => init.camera,
            None => refine_pairs(input.setup, pairs, (&init.camera, &init.target)).camera,
        }
    } else {
        let views = input.views.ok_or("no views")?;
        let ro = RefineOptions {
            init_method: m.unwrap_or(Method::Park),
            ..Default::default()
        };
        let r = solve_views(
            input.setup,
            &views,
            &input.board.ok_or("no board")?,
            &input.intrinsics.ok_or("no intrinsics")?,
            &ro,
        )
        .map_err(|e| e.to_string())?;
        if m.is_some() {
            r.initial.0
        } else {
            r.camera
        }
    };
    println!("{}", json!({ input.setup.camera_key(): Pose(x) }));
    Ok(())
}

fn detect(path: &str, pattern: &str) -> Result<(), String> {
    let (c, r) = pattern.split_once('x').ok_or("bad pattern")?;
    let (c, r): (usize, usize) = (
        c.parse().map_err(|_| "bad pattern")?,
        r.parse().map_err(|_| "bad pattern")?,
    );
    let img = Gray::load(std::path::Path::new(path)).map_err(|e| e.to_string())?;
    let corners = detect_checkerboard(&img, c, r).map_err(|e| e.to_string())?;
    println!("{}", json!({ "corners": corners }));
    Ok(())
}
