//! The learned initial estimate against issue 8's bars, and the whole localization from it
//! against the model-free path (global registration), on scenes rendered by
//! `sim::dataset::Generator` at the structured-light sensor's full resolution (1280 × 1024),
//! with seeds never used in training (100), validation (900) or the tests (5000, 6000):
//! image *i* of seed 7000.
//!
//! Counted: every placed part with at least half of its silhouette visible in the image and
//! at least 6 400 visible pixels (BOP counts a target from a tenth; the other figures are
//! printed for that population too). Per instance:
//! - the estimate: the part's detection of highest confidence; its error against the truth at
//!   the part's origin and ADD-S (mean closest-point distance of the model under the two poses);
//! - the job's localize stage (`cell::jobs::localize::locate`) with the estimate (ICP layers,
//!   verification, global registration as its fallback) and without it (global registration),
//!   both timed from the capture's cloud (scene preparation included) in a work volume about
//!   the part's placement region, as a job crops it.
//!
//! Each instance the localize stage from the estimate missed is listed, with its distance from
//! the camera, its estimate's error and what became of it.
//!
//! Timed per image: the inference alone (preprocessing and the network, `Estimator::infer`) and
//! the detection (inference and decoding, `Estimator::detect`), each run on its own.
//!
//! `cargo bench --workspace --locked --bench estimator` (`ESTIMATOR_BENCH_SCENES`, default
//! 200; `ESTIMATOR_MODEL`, default `assets/models/estimator.onnx`; `ESTIMATOR_BENCH_ICP=0`
//! skips the two localize runs, for the estimate's figures alone in minutes;
//! `ESTIMATOR_BENCH_GLOBAL=0` skips only global registration alone, whose figures do not depend
//! on the model, for the after-ICP figures in a third of the time; `ESTIMATOR_BENCH_ONLY=34,55`
//! runs only those images, and `RUST_LOG=cell::pose=debug` logs the pose pipeline's steps, to
//! examine one miss).

use cell::jobs::localize::{build_part, locate, EstimateInput, Located};
use cell::pose::estimator::Estimator;
use cell::pose::metrics::{add_s, pose_error};
use cell_types::cell::CellDescription;
use nalgebra::Isometry3;
use sim::dataset::{work_volume, DatasetConfig, Generator};
use std::path::{Path, PathBuf};
use std::time::Instant;

const SEED: u64 = 7000;

struct Row {
    part: String,
    /// The image's index and the part's distance from the camera (m).
    scene: usize,
    distance_m: f64,
    /// Whether the scene's view aims at this part (`sim::dataset::Image::aimed_at`).
    aimed: bool,
    visib_fract: f64,
    /// Estimate error (mm, deg) and ADD-S (fraction of the diameter); None: not detected.
    initial: Option<(f64, f64, f64)>,
    /// Localize stage from the estimate: error (mm, deg), seconds, whether the estimate was
    /// used (not the fallback); None: not located.
    learned: Option<(f64, f64, f64, bool)>,
    learned_s: f64,
    /// Localize stage by global registration: error (mm, deg); seconds.
    global: Option<(f64, f64)>,
    global_s: f64,
}

impl Row {
    /// The bars, one instance at a time: the estimate within 30 mm / 15°, its ADD-S
    /// under a tenth of the diameter, the localize stage from it within 0.5 mm / 0.1°.
    fn estimate_within(&self) -> bool {
        self.initial.is_some_and(|(m, d, _)| m <= 30.0 && d <= 15.0)
    }
    fn adds_within(&self) -> bool {
        self.initial.is_some_and(|(_, _, a)| a < 0.1)
    }
    fn refined_within(&self) -> bool {
        fine(self.learned.map(|(m, d, _, _)| (m, d)))
    }
}

/// A localization's error (mm, deg) within 0.5 mm / 0.1°; `None` (not located) is not.
fn fine(error: Option<(f64, f64)>) -> bool {
    error.is_some_and(|(m, d)| m <= 0.5 && d <= 0.1)
}

fn pct(n: usize, of: usize) -> String {
    format!("{n}/{of} ({:.1} %)", 100.0 * n as f64 / of.max(1) as f64)
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn error(
    found: &Result<Located, cell::jobs::localize::NotLocated>,
    truth: &Isometry3<f64>,
) -> Option<(f64, f64)> {
    found.as_ref().ok().map(|l| {
        let (m, r) = pose_error(l.t_base_part.iso(), truth);
        (m * 1e3, r.to_degrees())
    })
}

/// The localize stage from the estimate and by global registration alone: (error, seconds,
/// whether the estimate was used) and (error, seconds).
#[allow(clippy::type_complexity)]
fn localize_both(
    part: &cell::pose::localize::Part,
    c: &sim::sensors::Capture,
    t_base_camera: &Isometry3<f64>,
    crop: ([f64; 3], [f64; 3]),
    est: &Estimator,
    t_base_part: &Isometry3<f64>,
    with_global: bool,
) -> (Option<(f64, f64, f64, bool)>, f64, Option<(f64, f64)>, f64) {
    let t = Instant::now();
    let learned = locate(
        part,
        &c.cloud,
        Some(&c.intrinsics),
        t_base_camera,
        Some(crop),
        Some(EstimateInput {
            estimator: est,
            intensity: &c.intensity,
        }),
    );
    let learned_s = t.elapsed().as_secs_f64();
    let used = learned
        .as_ref()
        .is_ok_and(|l| l.initial.source == "learned estimate");
    let learned = error(&learned, t_base_part).map(|(m, r)| (m, r, learned_s, used));
    if !with_global {
        return (learned, learned_s, None, 0.0);
    }
    let t = Instant::now();
    let global = locate(
        part,
        &c.cloud,
        Some(&c.intrinsics),
        t_base_camera,
        Some(crop),
        None,
    );
    let global_s = t.elapsed().as_secs_f64();
    let global = error(&global, t_base_part);
    (learned, learned_s, global, global_s)
}

fn main() {
    let scenes: usize = std::env::var("ESTIMATOR_BENCH_SCENES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model = std::env::var_os("ESTIMATOR_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("assets/models/estimator.onnx"));
    let cell = CellDescription::load(&root.join("assets/cell/cell.toml")).unwrap();
    let est = Estimator::load(&model).unwrap_or_else(|e| panic!("{e}"));
    let gen = Generator::new(
        &cell,
        &DatasetConfig {
            scenes,
            seed: SEED,
            scale: 1.0,
            ..DatasetConfig::default()
        },
    )
    .unwrap();
    let names: Vec<String> = est.parts().map(String::from).collect();
    let parts: Vec<_> = names
        .iter()
        .map(|n| build_part(&cell, n).unwrap())
        .collect();
    // Work volumes: the dataset's placement region of each part ([`work_volume`]).
    let crops: Vec<([f64; 3], [f64; 3])> = parts
        .iter()
        .map(|p| {
            work_volume(&cell, &p.name, p.diameter()).expect("every part has a [sim] placement")
        })
        .collect();
    // ADD-S on a fixed subsample of each model (every k-th point, about 2000).
    let samples: Vec<Vec<[f32; 3]>> = parts
        .iter()
        .map(|p| {
            let k = (p.model.points.len() / 2000).max(1);
            p.model.points.iter().step_by(k).copied().collect()
        })
        .collect();

    let with_icp = std::env::var("ESTIMATOR_BENCH_ICP").map_or(true, |v| v != "0");
    let with_global = std::env::var("ESTIMATOR_BENCH_GLOBAL").map_or(true, |v| v != "0");
    let only: Option<Vec<usize>> = std::env::var("ESTIMATOR_BENCH_ONLY").ok().map(|v| {
        v.split(',')
            .map(|i| {
                i.trim()
                    .parse()
                    .unwrap_or_else(|_| panic!("ESTIMATOR_BENCH_ONLY: {i:?} is not an image index"))
            })
            .collect()
    });
    if std::env::var_os("RUST_LOG").is_some() {
        tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_writer(std::io::stderr)
            .init();
    }
    let mut rows = Vec::new();
    let mut infer_ms = Vec::new();
    let mut detect_ms = Vec::new();
    let t_all = Instant::now();
    for i in 0..scenes {
        if only.as_ref().is_some_and(|o| !o.contains(&i)) {
            continue;
        }
        let im = gen.image(i);
        let c = &im.capture;
        let (w, h) = (c.width as usize, c.height as usize);
        let t = Instant::now();
        est.infer(&c.intensity, &c.depth, w, h)
            .unwrap_or_else(|e| panic!("{e}"));
        infer_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let dets = est
            .detect(&c.intensity, &c.depth, w, h, &c.intrinsics)
            .unwrap_or_else(|e| panic!("{e}"));
        detect_ms.push(t.elapsed().as_secs_f64() * 1e3);
        for (k, pl) in im.placed.iter().enumerate() {
            let visible = pl.mask_visib.iter().filter(|&&m| m).count();
            let silhouette = pl.mask.iter().filter(|&&m| m).count();
            let visib_fract = visible as f64 / silhouette.max(1) as f64;
            if visib_fract < 0.1 || visible < 6400 {
                continue;
            }
            let pi = names.iter().position(|n| *n == pl.part).unwrap();
            let part = &parts[pi];
            let t_base_part = im.t_base_camera * pl.t_camera_part;
            let initial = dets.iter().find(|d| d.part == pl.part).map(|d| {
                let (m, r) = pose_error(&d.t_camera_part, &pl.t_camera_part);
                let adds = add_s(&d.t_camera_part, &pl.t_camera_part, &samples[pi]);
                (m * 1e3, r.to_degrees(), adds / part.diameter())
            });
            let (learned, learned_s, global, global_s) = if with_icp {
                localize_both(
                    part,
                    c,
                    &im.t_base_camera,
                    crops[pi],
                    &est,
                    &t_base_part,
                    with_global,
                )
            } else {
                (None, 0.0, None, 0.0)
            };
            rows.push(Row {
                part: pl.part.clone(),
                scene: i,
                distance_m: pl.t_camera_part.translation.vector.norm(),
                aimed: im.aimed_at == Some(k),
                visib_fract,
                initial,
                learned,
                learned_s,
                global,
                global_s,
            });
        }
        if (i + 1) % 20 == 0 {
            eprintln!(
                "{} scenes, {} instances, {:.0} s",
                i + 1,
                rows.len(),
                t_all.elapsed().as_secs_f64()
            );
        }
    }

    println!(
        "model {} ({:.1} MB), {scenes} scenes of seed {SEED} at {}×{}, rayon threads {}",
        model.display(),
        std::fs::metadata(&model).map_or(0.0, |m| m.len() as f64 / 1e6),
        gen.intrinsics().width.unwrap_or(0),
        gen.intrinsics().height.unwrap_or(0),
        rayon::current_num_threads()
    );
    let spread = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        format!(
            "median {:.1} ms, 90th percentile {:.1} ms, max {:.1} ms",
            v[v.len() / 2],
            v[(v.len() * 9 / 10).min(v.len() - 1)],
            v[v.len() - 1]
        )
    };
    println!(
        "inference (preprocessing + network) per image: {}",
        spread(&infer_ms)
    );
    println!(
        "detection (inference + decoding) per image: {}",
        spread(&detect_ms)
    );
    for (label, min_fract) in [("visible ≥ 50 %", 0.5), ("visible ≥ 10 %", 0.1)] {
        for name in names.iter().map(Some).chain([None]) {
            let r: Vec<&Row> = rows
                .iter()
                .filter(|r| r.visib_fract >= min_fract && name.is_none_or(|n| *n == r.part))
                .collect();
            if r.is_empty() {
                continue;
            }
            let n = r.len();
            let init_ok = r.iter().filter(|r| r.estimate_within()).count();
            let adds_init = r.iter().filter(|r| r.adds_within()).count();
            let learned_ok = r.iter().filter(|r| r.refined_within()).count();
            let used = r.iter().filter(|r| r.learned.is_some_and(|l| l.3)).count();
            let global_ok = r.iter().filter(|r| fine(r.global)).count();
            let tl: f64 = r.iter().map(|r| r.learned_s).sum();
            let tg: f64 = r.iter().map(|r| r.global_s).sum();
            let estimate = format!(
                "{label}, {}: {n} instances | estimate within 30 mm/15°: {} | ADD-S < 10 % diameter: {} | median estimate error {:.1} mm / {:.1}°",
                name.map_or("all parts", |n| n.as_str()),
                pct(init_ok, n),
                pct(adds_init, n),
                median(r.iter().filter_map(|r| r.initial.map(|i| i.0)).collect()),
                median(r.iter().filter_map(|r| r.initial.map(|i| i.1)).collect()),
            );
            if !with_icp {
                println!("{estimate}");
                continue;
            }
            let after_icp = format!(
                "{estimate} | after ICP ≤ 0.5 mm/0.1°: {} (estimate used in {}) | localize from the estimate {:.3} s/instance",
                pct(learned_ok, n),
                pct(used, n),
                tl / n as f64,
            );
            if !with_global {
                println!("{after_icp} | global registration alone: not run");
                continue;
            }
            println!(
                "{after_icp} | global registration ≤ 0.5 mm/0.1°: {}, {:.3} s/instance: ratio {:.2}×",
                pct(global_ok, n),
                tg / n as f64,
                tg / tl,
            );
        }
    }
    // The bars are per scene: each view aims at one part, the one to locate, from
    // 1.1-2.2 of its diameters (at most 1.8 m). Counted here: that part, when it passes the
    // visibility criteria above (a view can aim at a part a distractor then hides).
    let aimed: Vec<&Row> = rows.iter().filter(|r| r.aimed).collect();
    let n = aimed.len();
    let within = aimed.iter().filter(|r| r.estimate_within()).count();
    let adds = aimed.iter().filter(|r| r.adds_within()).count();
    let mut line = format!(
        "per scene, the part its view aims at: {n} of {scenes} scenes counted | estimate within 30 mm/15°: {} | ADD-S < 10 % diameter: {}",
        pct(within, n),
        pct(adds, n)
    );
    if with_icp {
        let refined = aimed.iter().filter(|r| r.refined_within()).count();
        line += &format!(" | after ICP ≤ 0.5 mm/0.1°: {}", pct(refined, n));
    }
    for name in &names {
        let r: Vec<&&Row> = aimed.iter().filter(|r| r.part == *name).collect();
        let ok = r.iter().filter(|r| r.estimate_within()).count();
        line += &format!(" | {name}: {}", pct(ok, r.len()));
    }
    println!("{line}");
    if with_icp {
        // Each instance the localize stage from the estimate missed, to tell a near miss
        // (refined, but not to the bar) from a wrong pose or none.
        println!("missed after ICP (scene, part, distance, estimate error, result):");
        for r in rows.iter().filter(|r| !r.refined_within()) {
            let result = r.learned.map_or("not located".into(), |(m, d, _, used)| {
                let from = if used { "estimate" } else { "fallback" };
                format!("{m:.3} mm / {d:.3}° from the {from}")
            });
            println!(
                "  {} {}{} {:.2} m | estimate {} | {result}",
                r.scene,
                r.part,
                if r.aimed { " (aimed at)" } else { "" },
                r.distance_m,
                r.initial
                    .map_or("none".into(), |(m, d, _)| format!("{m:.1} mm / {d:.1}°"))
            );
        }
    }
    println!("total {:.0} s", t_all.elapsed().as_secs_f64());
}
