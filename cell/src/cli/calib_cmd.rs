//! `cell calib ...`: hand-eye from pose pairs or board observations, checkerboard detection and
//! intrinsic calibration (the `calib` crate does the work; this file parses, checks and prints).

use anyhow::{bail, Context};
use calib::certificate::{certify, Certificate};
use calib::detect::{detect_checkerboard, Gray};
use calib::refine::{refine_pairs, solve_views, PoseStd, RefineOptions, View};
use calib::synth::Board;
use calib::{solve_pairs, HandEyeOptions, Method, PosePair, Setup};
use cell_types::{Intrinsics, Pose};
use nalgebra::Isometry3;
use serde::Deserialize;
use serde_json::{json, Value};
use std::path::PathBuf;

#[derive(clap::Subcommand, Debug)]
pub enum CalibCommand {
    /// Solve hand-eye from pose pairs or target observations (INPUT.json).
    Handeye(HandeyeArgs),
    /// Detect the inner corners of a checkerboard in an image.
    Detect(DetectArgs),
    /// Intrinsic calibration (Zhang + refinement) from checkerboard images.
    Intrinsics(IntrinsicsArgs),
    /// Camera pose from 2-D–3-D correspondences (EPnP, SQPnP or linear start, LM, RANSAC).
    Pnp(PnpArgs),
}

#[derive(clap::Args, Debug)]
pub struct PnpArgs {
    /// `{ "object": [[x, y, z], ...], "pixels": [[u, v], ...], "intrinsics": {...} }`.
    pub input: PathBuf,
    /// sqpnp | epnp | linear
    #[arg(long, default_value = "sqpnp")]
    pub method: String,
    /// RANSAC over points with this inlier threshold (px); all points otherwise.
    #[arg(long)]
    pub ransac: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PnpInput {
    object: Vec<[f64; 3]>,
    pixels: Vec<[f64; 2]>,
    intrinsics: Intrinsics,
}

fn pnp(a: &PnpArgs, json_out: bool) -> anyhow::Result<()> {
    use calib::pnp::{solve_pnp_ransac_with, solve_pnp_with, PnpMethod};
    let path = a.input.display().to_string();
    let method = PnpMethod::parse(&a.method).ok_or_else(|| {
        anyhow::anyhow!("--method {:?}: expected sqpnp, epnp or linear", a.method)
    })?;
    let text = std::fs::read_to_string(&a.input).with_context(|| format!("{path}: cannot read"))?;
    let input: PnpInput =
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
    let obj: Vec<nalgebra::Vector3<f64>> = input
        .object
        .iter()
        .map(|p| nalgebra::Vector3::new(p[0], p[1], p[2]))
        .collect();
    let k = &input.intrinsics;
    let r = match a.ransac {
        Some(th) => solve_pnp_ransac_with(k, &obj, &input.pixels, th, 500, 1, method),
        None => solve_pnp_with(k, &obj, &input.pixels, method),
    }
    .map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
    let doc = json!({
        "T_camera_target": Pose(r.t_camera_target),
        "rms_px": r.rms_px,
        "inliers": r.inliers,
        "method": a.method,
    });
    super::emit(json_out, &doc, || {
        format!(
            "T_camera_target: {}\nRMS reprojection {:.4} px over {} inliers",
            serde_json::to_string(&Pose(r.t_camera_target)).unwrap_or_default(),
            r.rms_px,
            r.inliers.len()
        )
    });
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct HandeyeArgs {
    /// `{ "setup", "pairs" }` or `{ "setup", "views", "board", "intrinsics" }`.
    pub input: PathBuf,
    /// tsai | park | horaud | andreff | daniilidis | shah | li | refine
    #[arg(long, default_value = "refine")]
    pub method: String,
    /// Views mode: also refine the camera intrinsics.
    #[arg(long)]
    pub refine_intrinsics: bool,
}

#[derive(clap::Args, Debug)]
pub struct DetectArgs {
    pub image: PathBuf,
    /// Inner corners, COLSxROWS (e.g. 9x6).
    #[arg(long)]
    pub pattern: String,
    /// Square size (m): also print each corner's position in the `target` frame.
    #[arg(long)]
    pub square: Option<f64>,
}

#[derive(clap::Args, Debug)]
pub struct IntrinsicsArgs {
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    #[arg(long)]
    pub pattern: String,
    #[arg(long)]
    pub square: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    setup: Setup,
    pairs: Option<Vec<PosePair>>,
    views: Option<Vec<View>>,
    board: Option<Board>,
    intrinsics: Option<Intrinsics>,
}

pub fn parse_pattern(s: &str) -> anyhow::Result<(usize, usize)> {
    let parts: Vec<&str> = s.split(['x', 'X']).collect();
    if parts.len() == 2 {
        if let (Ok(c), Ok(r)) = (
            parts[0].trim().parse::<usize>(),
            parts[1].trim().parse::<usize>(),
        ) {
            if c >= 2 && r >= 2 {
                return Ok((c, r));
            }
        }
    }
    bail!("--pattern {s:?}: expected COLSxROWS inner corners, each at least 2 (e.g. 9x6)")
}

fn pose_std_json(s: &PoseStd) -> Value {
    json!({ "rotation_deg": s.rotation_rad.map(f64::to_degrees), "translation_mm": s.translation_m.map(|v| v * 1e3) })
}

fn cert_json(c: Result<Certificate, calib::CalibError>) -> Value {
    match c {
        Ok(c) => serde_json::to_value(c).unwrap_or(Value::Null),
        Err(e) => json!({ "error": e.to_string() }),
    }
}

/// Mixed-up conventions: when the pairs fit the declared setup badly (residual RMS above 2 mm or
/// 0.5°) but the other setup ten times better, the input's `setup` (or its transforms' direction)
/// is wrong; say so instead of returning a wrong calibration.
fn check_setup(
    setup: Setup,
    pairs: &[PosePair],
    method: Method,
    opts: &HandEyeOptions,
    rms_mm: f64,
    rms_deg: f64,
) -> anyhow::Result<()> {
    if rms_mm <= 2.0 && rms_deg <= 0.5 {
        return Ok(());
    }
    let other = match setup {
        Setup::EyeInHand => Setup::EyeToHand,
        Setup::EyeToHand => Setup::EyeInHand,
    };
    let Ok(alt) = solve_pairs(other, pairs, method, opts) else {
        return Ok(());
    };
    let res = calib::handeye::pair_residuals(&alt, pairs);
    let n = res.len().max(1) as f64;
    let mm = (res.iter().map(|r| r.mm * r.mm).sum::<f64>() / n).sqrt();
    let deg = (res.iter().map(|r| r.deg * r.deg).sum::<f64>() / n).sqrt();
    if mm * 10.0 < rms_mm && deg * 10.0 < rms_deg.max(1e-9) {
        anyhow::bail!(
            "setup: the pairs do not fit {:?} ({rms_mm:.2} mm, {rms_deg:.3}° RMS residual) but fit {:?} ({mm:.3} mm, {deg:.4}°): check \"setup\" and that every pose is T_base_flange and T_camera_target",
            serde_json::to_value(setup).unwrap_or_default(),
            serde_json::to_value(other).unwrap_or_default()
        );
    }
    Ok(())
}

fn handeye(a: &HandeyeArgs, json_out: bool) -> anyhow::Result<()> {
    let path = a.input.display().to_string();
    let text = std::fs::read_to_string(&a.input).with_context(|| format!("{path}: cannot read"))?;
    let input: Input = serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
    let method = if a.method == "refine" {
        None
    } else {
        Some(Method::parse(&a.method).ok_or_else(|| {
            anyhow::anyhow!("--method {:?}: expected tsai, park, horaud, andreff, daniilidis, shah, li or refine", a.method)
        })?)
    };
    let setup = input.setup;
    let opts = HandEyeOptions::default();
    let doc = match (&input.pairs, &input.views) {
        (Some(_), Some(_)) => bail!("{path}: give either \"pairs\" or \"views\", not both"),
        (None, None) => bail!("{path}: missing \"pairs\" or \"views\""),
        (Some(pairs), None) => {
            if input.board.is_some() || input.intrinsics.is_some() {
                bail!(
                    "{path}: \"board\" and \"intrinsics\" belong to \"views\" input, not \"pairs\""
                );
            }
            let init = solve_pairs(setup, pairs, method.unwrap_or(Method::Park), &opts)
                .map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
            let (x, y, std) = match method {
                Some(_) => (init.camera, init.target, Value::Null),
                None => {
                    let r = refine_pairs(setup, pairs, (&init.camera, &init.target));
                    (
                        r.camera,
                        r.target,
                        json!({ setup.camera_key(): pose_std_json(&r.camera_std), setup.target_key(): pose_std_json(&r.target_std) }),
                    )
                }
            };
            let f: Vec<Isometry3<f64>> = pairs.iter().map(|p| *p.t_base_flange.iso()).collect();
            let c: Vec<Isometry3<f64>> = pairs.iter().map(|p| *p.t_camera_target.iso()).collect();
            let sol = calib::HandEyeSolution {
                camera: x,
                target: y,
                ..init.clone()
            };
            let res = calib::handeye::pair_residuals(&sol, pairs);
            let rms = |f: &dyn Fn(&calib::handeye::PairResidual) -> f64| {
                (res.iter().map(|r| f(r).powi(2)).sum::<f64>() / res.len() as f64).sqrt()
            };
            check_setup(
                setup,
                pairs,
                method.unwrap_or(Method::Park),
                &opts,
                rms(&|r| r.mm),
                rms(&|r| r.deg),
            )
            .map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
            json!({
                "setup": setup,
                "method": a.method,
                setup.camera_key(): Pose(x),
                setup.target_key(): Pose(y),
                "std": std,
                "residuals": { "rms_mm": rms(&|r| r.mm), "rms_deg": rms(&|r| r.deg), "views": res },
                "motions_used": init.motions_used,
                "motions_dropped": init.motions_dropped,
                "certificate": cert_json(certify(setup, &f, &c, &x, &opts)),
            })
        }
        (None, Some(views)) => {
            let board = input.board.ok_or_else(|| {
                anyhow::anyhow!(
                    "{path}: \"views\" needs \"board\": {{ \"cols\", \"rows\", \"square\" }}"
                )
            })?;
            let k = input.intrinsics.ok_or_else(|| anyhow::anyhow!("{path}: \"views\" needs \"intrinsics\": {{ \"fx\", \"fy\", \"cx\", \"cy\", \"distortion\" }}"))?;
            k.check(false)
                .map_err(|m| anyhow::anyhow!("{path}: intrinsics: {m}"))?;
            let ropts = RefineOptions {
                init_method: method.unwrap_or(Method::Park),
                refine_intrinsics: a.refine_intrinsics,
                ..Default::default()
            };
            let r = solve_views(setup, views, &board, &k, &ropts)
                .map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
            let (x, y, std) = match method {
                Some(_) => (r.initial.0, r.initial.1, Value::Null),
                None => (
                    r.camera,
                    r.target,
                    json!({
                        setup.camera_key(): pose_std_json(&r.camera_std),
                        setup.target_key(): pose_std_json(&r.target_std),
                        "intrinsics": r.intrinsics_std,
                    }),
                ),
            };
            let f: Vec<Isometry3<f64>> = views.iter().map(|v| *v.t_base_flange.iso()).collect();
            json!({
                "setup": setup,
                "method": a.method,
                setup.camera_key(): Pose(x),
                setup.target_key(): Pose(y),
                "intrinsics": r.intrinsics,
                "std": std,
                "residuals": { "rms_px": r.rms_px, "views": r.residuals },
                "certificate": cert_json(certify(setup, &f, &r.pnp, &x, &opts)),
            })
        }
    };
    emit_doc(json_out, &doc, setup);
    Ok(())
}

fn emit_doc(json_out: bool, doc: &Value, setup: Setup) {
    crate::cli::emit(json_out, doc, || {
        let p = |k: &str| -> String {
            serde_json::from_value::<Pose>(doc[k].clone())
                .map(|p| p.to_string())
                .unwrap_or_default()
        };
        let mut s = format!(
            "{}: {}\n{}: {}\n",
            setup.camera_key(),
            p(setup.camera_key()),
            setup.target_key(),
            p(setup.target_key())
        );
        let r = &doc["residuals"];
        if let Some(px) = r["rms_px"].as_f64() {
            s += &format!("reprojection RMS {px:.3} px\n");
        }
        if let Some(mm) = r["rms_mm"].as_f64() {
            s += &format!(
                "pose residual RMS {mm:.3} mm, {:.4} deg\n",
                r["rms_deg"].as_f64().unwrap_or(0.0)
            );
        }
        let c = &doc["certificate"];
        if let Some(t) = c["tight"].as_bool() {
            s += &format!(
                "certificate: relaxation {}, {}, duality gap {:.3e}",
                if t { "tight" } else { "not tight" },
                if c["certified"].as_bool() == Some(true) {
                    "rotation globally optimal"
                } else {
                    "not certified"
                },
                c["duality_gap"].as_f64().unwrap_or(f64::NAN)
            );
        } else if let Some(e) = c["error"].as_str() {
            s += &format!("certificate: {e}");
        }
        s
    });
}

fn detect(a: &DetectArgs, json_out: bool) -> anyhow::Result<()> {
    let (cols, rows) = parse_pattern(&a.pattern)?;
    if let Some(sq) = a.square {
        if !(sq.is_finite() && sq > 0.0) {
            bail!("--square {sq}: must be a positive size in metres");
        }
    }
    let img = Gray::load(&a.image).map_err(|e| anyhow::anyhow!("{e}"))?;
    let found = calib::detect::detect(&img, cols, rows)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.image.display()))?;
    let corners = found.corners;
    // The refinement window and the edge blur let a peer refine with the same window
    // (bench/opencv_real_photos.py passes it to cornerSubPix as winSize).
    let mut doc = json!({
        "corners": corners,
        "pattern": [cols, rows],
        "window_half": found.window_half,
        "edge_blur_px": found.edge_blur_px,
    });
    if let Some(sq) = a.square {
        let b = Board {
            cols,
            rows,
            square: sq,
        };
        let pts: Vec<[f64; 3]> = b.corners().iter().map(|p| [p.x, p.y, p.z]).collect();
        doc["board"] = json!(b);
        doc["target_points"] = json!(pts);
    }
    crate::cli::emit(json_out, &doc, || {
        let mut s = format!(
            "{} inner corners ({cols}x{rows}) in board order:\n",
            corners.len()
        );
        for (k, c) in corners.iter().enumerate() {
            s += &format!("{k:3}: {:.3} {:.3}\n", c[0], c[1]);
        }
        s.trim_end().to_string()
    });
    Ok(())
}

fn intrinsics(a: &IntrinsicsArgs, json_out: bool) -> anyhow::Result<()> {
    let (cols, rows) = parse_pattern(&a.pattern)?;
    if !(a.square.is_finite() && a.square > 0.0) {
        bail!("--square {}: must be a positive size in metres", a.square);
    }
    let board = Board {
        cols,
        rows,
        square: a.square,
    };
    let mut views = Vec::new();
    let mut used = Vec::new();
    let mut skipped = Vec::new();
    let mut size: Option<(usize, usize)> = None;
    for p in &a.images {
        let img = Gray::load(p).map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(s) = size {
            if s != (img.width, img.height) {
                bail!(
                    "{}: image is {}x{}, the first image is {}x{}",
                    p.display(),
                    img.width,
                    img.height,
                    s.0,
                    s.1
                );
            }
        }
        size = Some((img.width, img.height));
        match detect_checkerboard(&img, cols, rows) {
            Ok(c) => {
                views.push(c);
                used.push(p.display().to_string());
            }
            Err(e) => {
                tracing::warn!("{}: skipped: {e}", p.display());
                skipped.push(json!({ "image": p.display().to_string(), "reason": e.to_string() }));
            }
        }
    }
    if views.len() < 3 {
        bail!(
            "board {cols}x{rows} found in {} of {} images, at least 3 are needed",
            views.len(),
            a.images.len()
        );
    }
    let r = calib::intrinsics::calibrate(&board, &views).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut k = r.intrinsics.clone();
    if let Some((w, h)) = size {
        k.width = Some(w as u32);
        k.height = Some(h as u32);
    }
    let per: Vec<Value> = used
        .iter()
        .zip(&r.view_rms_px)
        .map(|(i, e)| json!({ "image": i, "rms_px": e }))
        .collect();
    let doc = json!({
        "intrinsics": k,
        "std": { "fx": r.std_devs[0], "fy": r.std_devs[1], "cx": r.std_devs[2], "cy": r.std_devs[3], "distortion": &r.std_devs[4..9] },
        "rms_px": r.rms_px,
        "views": per,
        "skipped": skipped,
    });
    crate::cli::emit(json_out, &doc, || {
        format!(
            "fx {:.2} fy {:.2} cx {:.2} cy {:.2} distortion {:?}\nreprojection RMS {:.3} px over {} images ({} skipped)",
            k.fx, k.fy, k.cx, k.cy, k.distortion, r.rms_px, used.len(), skipped.len()
        )
    });
    Ok(())
}

pub fn run(cmd: &CalibCommand, json: bool) -> anyhow::Result<()> {
    match cmd {
        CalibCommand::Handeye(a) => handeye(a, json),
        CalibCommand::Detect(a) => detect(a, json),
        CalibCommand::Intrinsics(a) => intrinsics(a, json),
        CalibCommand::Pnp(a) => pnp(a, json),
    }
}
