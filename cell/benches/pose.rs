//! Pose-pipeline benchmarks (plain timing loop; `cargo bench -p cell --bench pose`).
//!
//! 1. Localization of a 1.3-megapixel (1280 × 1024) ordered cloud: crop, voxel downsample,
//!    normals, ICP layers, verification, from a 20 mm / 5° initial error.
//! 2. Point-to-plane refinement alone on fixed clouds, written to `bench/data/` with the initial
//!    poses, so that `bench/pose_vs_open3d.py` runs Open3D on exactly the same input.
//!
//! `--quick` runs 3 repetitions instead of 15; `--refine-only` runs one localization, so that a
//! profile (`perf record`) of the run is mostly the refinement.

use cell::pose::filter::CropBox;
use cell::pose::icp::{register, Convergence, Layer, Method};
use cell::pose::io::ply;
use cell::pose::localize::{localize, prepare_scene, Part, PartConfig, SceneConfig};
use cell::pose::metrics::pose_error;
use cell::pose::synth;
use cell_types::{Intrinsics, Pose};
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 15 };
    let threads = rayon::current_num_threads();
    println!("rayon threads: {threads}");

    // ---- 1. full localization of a 1.3 MP cloud --------------------------------------------
    let mesh = synth::featured_block();
    let t_camera_table = synth::camera_above_table(0.6);
    let t_camera_part =
        t_camera_table * Isometry3::new(Vector3::new(0.02, -0.01, 0.0), Vector3::z() * 0.7);
    let opts = synth::SceneOptions {
        intrinsics: Intrinsics::pinhole(1100.0, 1100.0, 639.5, 511.5),
        width: 1280,
        height: 1024,
        noise: 0.0003,
        outliers: 0.002,
        clutter: 8,
        seed: 5,
        ..Default::default()
    };
    let cloud = synth::scene(&[(&mesh, t_camera_part)], &t_camera_table, &opts);
    println!(
        "scene: {} × {} = {} points ({} valid)",
        cloud.width,
        cloud.height,
        cloud.len(),
        cloud.valid_count()
    );
    let part = Part::from_mesh(
        "block",
        &mesh,
        vec![],
        PartConfig {
            spacing: 0.002,
            ..Default::default()
        },
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let p = synth::perturbation(&mut rng, 0.02, 5f64.to_radians());
    let init = Isometry3::from_parts(
        nalgebra::Translation3::from(t_camera_part.translation.vector + p.translation.vector),
        p.rotation * t_camera_part.rotation,
    );
    // Crop: the part's working area above the table (what a cell configures), 30 cm × 30 cm.
    let crop = CropBox {
        t_cloud_box: t_camera_table,
        min: [-0.15, -0.15, 0.002],
        max: [0.15, 0.15, 0.2],
    };
    let scfg = SceneConfig {
        crop: Some(crop),
        voxel: 0.002,
        outliers: None,
        ..Default::default()
    };
    let mut times = Vec::new();
    let mut last = None;
    // `--refine-only` runs one localization (to profile the refinement alone).
    let localize_reps = if std::env::args().any(|a| a == "--refine-only") {
        1
    } else {
        reps
    };
    for _ in 0..localize_reps {
        let t0 = Instant::now();
        let scene = prepare_scene(&cloud, &scfg).unwrap();
        let loc = localize(&part, &scene, Some(&init)).unwrap();
        times.push(t0.elapsed().as_secs_f64());
        last = Some((loc, scene.cloud.len()));
    }
    let (loc, n) = last.unwrap();
    let (dt, dr) = pose_error(&loc.t_scene_model, &t_camera_part);
    println!(
        "localize_1.3MP: median {:.1} ms (min {:.1}) over {localize_reps}; target {n} pts; {:?}; error {:.3} mm {:.4} deg",
        median(times.clone()) * 1e3,
        times.iter().cloned().fold(f64::INFINITY, f64::min) * 1e3,
        loc.verdict,
        dt * 1e3,
        dr.to_degrees()
    );

    // The same 1.3-MP input for Open3D's version of the pipeline (`bench/pose_vs_open3d.py`):
    // the capture, the part model, the crop, voxel, normal k, layers and start.
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/data");
    std::fs::create_dir_all(&data).unwrap();
    ply::write(
        data.join("scene_1p3mp.ply"),
        &cloud,
        None,
        ply::Format::BinaryLittleEndian,
    )
    .unwrap();
    let mut model_cloud = cell_types::PointCloud::unordered(part.model.points.clone(), "part");
    model_cloud.normals = Some(part.model.normals.clone());
    ply::write(
        data.join("pipeline_model.ply"),
        &model_cloud,
        None,
        ply::Format::BinaryLittleEndian,
    )
    .unwrap();
    let crop = scfg.crop.as_ref().unwrap();
    let doc = serde_json::json!({
        "truth": Pose(t_camera_part),
        "init": Pose(init),
        "crop": { "t_cloud_box": Pose(crop.t_cloud_box), "min": crop.min, "max": crop.max },
        "voxel": scfg.voxel,
        "normal_k": scfg.normal_k,
        "layers": part.config.layers.iter().map(|l| serde_json::json!({
            "max_distance": l.max_distance, "max_iterations": l.max_iterations
        })).collect::<Vec<_>>(),
        "inlier_distance": part.config.thresholds.inlier_distance,
        "reps": reps,
    });
    std::fs::write(
        data.join("pipeline.json"),
        serde_json::to_string_pretty(&doc).unwrap(),
    )
    .unwrap();

    // ---- 2. point-to-plane refinement vs Open3D ---------------------------------------------
    let scene = prepare_scene(
        &cloud,
        &SceneConfig {
            crop: scfg.crop.clone(),
            voxel: 0.0015,
            outliers: None,
            ..Default::default()
        },
    )
    .unwrap();
    let model_cloud =
        cell::pose::sample::sample_surface_spacing(&mesh, 0.0015, 1_000_000, 1, "part").unwrap();
    let model = cell::pose::icp::Model::from_cloud(&model_cloud).unwrap();
    // The model restricted to what the camera sees at the true pose, as both sides get it.
    let visible = model.visible(&t_camera_part, Some(&scene.view));
    let vis_cloud = cell::pose::filter::select(&model_cloud, &visible);
    let vis_model = cell::pose::icp::Model::from_cloud(&vis_cloud).unwrap();
    ply::write(
        data.join("model.ply"),
        &vis_cloud,
        None,
        ply::Format::BinaryLittleEndian,
    )
    .unwrap();
    ply::write(
        data.join("scene.ply"),
        &scene.cloud,
        None,
        ply::Format::BinaryLittleEndian,
    )
    .unwrap();
    let mut inits = Vec::new();
    for _ in 0..10 {
        let p = synth::perturbation(&mut rng, 0.005, 3f64.to_radians());
        inits.push(Isometry3::from_parts(
            nalgebra::Translation3::from(t_camera_part.translation.vector + p.translation.vector),
            p.rotation * t_camera_part.rotation,
        ));
    }
    let doc = serde_json::json!({
        "truth": Pose(t_camera_part),
        "inits": inits.iter().map(|t| Pose(*t)).collect::<Vec<_>>(),
        "max_distance": 0.01,
        "iterations": 30,
    });
    std::fs::write(
        data.join("cases.json"),
        serde_json::to_string_pretty(&doc).unwrap(),
    )
    .unwrap();
    let layers = [Layer::new(0.01, 30, Method::PointToPlane)];
    // Open3D's default criteria: relative fitness and RMSE change 1e-6; ours: same RMSE rule.
    let conv = Convergence {
        translation: 0.0,
        rotation: 0.0,
        relative_rmse: 1e-6,
    };
    let mut times = Vec::new();
    let mut errs = Vec::new();
    let mut iterations = Vec::new();
    // A registration from scratch, as Open3D's every call is (it builds its KD-tree over the
    // target inside): a new KD-tree, the neighbour graph and the rows the walks reach, the
    // registration. Five, each on a fresh copy of the target; the median.
    let mut scratch = Vec::new();
    let (mut split_tree, mut split_graph, mut split_reg) = (Vec::new(), Vec::new(), Vec::new());
    for init in inits.iter().take(5) {
        let t0 = Instant::now();
        let fresh = scene.target.rebuilt();
        let t1 = Instant::now();
        let _ = fresh.neighbour_graph();
        let t2 = Instant::now();
        let _ = register(&vis_model, &fresh, init, &layers, &conv, None).unwrap();
        let t3 = Instant::now();
        scratch.push((t3 - t0).as_secs_f64());
        split_tree.push((t1 - t0).as_secs_f64());
        split_graph.push((t2 - t1).as_secs_f64());
        split_reg.push((t3 - t2).as_secs_f64());
    }
    let scratch_ms = median(scratch) * 1e3;
    let split = [split_tree, split_graph, split_reg].map(|v| median(v) * 1e3);
    // Time to an error: a registration from scratch (a fresh target each time, as above) with
    // each iteration budget, every start. `bench/pose_vs_open3d.py` compares each start's
    // error with Open3D's on the same start and reports the time of the smallest budget at
    // which cell's error is no larger on every start: the bar's "equal or better error" read
    // as the time each side needs to get there.
    let budgets = [3usize, 5, 8, 10, 12, 15, 20, 30];
    let budget_reps = if quick { 1 } else { 3 };
    let mut by_budget = Vec::new();
    for &n in &budgets {
        let layers = [Layer::new(0.01, n, Method::PointToPlane)];
        let mut times = Vec::new();
        let mut errors = Vec::new();
        for rep in 0..budget_reps {
            for init in &inits {
                let t0 = Instant::now();
                let fresh = scene.target.rebuilt();
                let r = register(&vis_model, &fresh, init, &layers, &conv, None).unwrap();
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                if rep == 0 {
                    let (t, r) = pose_error(&r.t_scene_model, &t_camera_part);
                    errors.push([t * 1e3, r.to_degrees()]);
                }
            }
        }
        let max = |k: usize| errors.iter().map(|e| e[k]).fold(0.0, f64::max);
        println!(
            "p2plane_scratch_budget {n}: median {:.2} ms from scratch; max error {:.4} mm {:.4} deg",
            median(times.clone()),
            max(0),
            max(1)
        );
        by_budget.push(serde_json::json!({
            "iterations": n,
            "median_ms": median(times.clone()),
            "times_ms": times,
            "errors_mm_deg": errors,
        }));
    }
    std::fs::write(
        data.join("scratch_budgets.json"),
        serde_json::to_string_pretty(&by_budget).unwrap(),
    )
    .unwrap();
    // Below, the graph is built once for the scene (as in the pipeline: every layer and start
    // shares it) and timed apart; the per-registration figure then leaves the target's setup
    // out, and Open3D's (its KD-tree, about 2.5 ms) in.
    let t0 = Instant::now();
    let _ = scene.target.neighbour_graph();
    let graph_ms = t0.elapsed().as_secs_f64() * 1e3;
    for _ in 0..reps.min(5) {
        for init in &inits {
            let t0 = Instant::now();
            let r = register(&vis_model, &scene.target, init, &layers, &conv, None).unwrap();
            times.push(t0.elapsed().as_secs_f64());
            errs.push(pose_error(&r.t_scene_model, &t_camera_part));
            iterations.push(r.layers[0].iterations as f64);
        }
    }
    let mt = errs.iter().map(|e| e.0).fold(0.0, f64::max);
    let mr = errs.iter().map(|e| e.1).fold(0.0, f64::max);
    println!(
        "p2plane_refine: source {} pts, target {} pts: median {:.2} ms per registration ({:.1} iterations); max error {:.4} mm {:.4} deg",
        vis_model.points.len(),
        scene.target.points.len(),
        median(times) * 1e3,
        median(iterations),
        mt * 1e3,
        mr.to_degrees()
    );
    println!("p2plane_refine: neighbour graph of the target built once in {graph_ms:.2} ms");
    println!(
        "p2plane_refine_from_scratch: median {scratch_ms:.2} ms per registration (KD-tree, graph and rows included)"
    );
    println!(
        "p2plane_refine_from_scratch: of which KD-tree {:.2} ms, graph {:.2} ms, registration with its rows {:.2} ms (medians)",
        split[0], split[1], split[2]
    );
    println!("wrote {}", data.display());
}
