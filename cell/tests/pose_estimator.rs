//! The committed learned estimator (`assets/models/estimator.onnx`, docs/estimator.md) loaded
//! through `ort` (ONNX Runtime from the PyPI wheel that `scripts/onnxruntime` unpacks), checked
//! on freshly rendered full-resolution scenes of seeds never used in training (100),
//! validation (900) or the benchmark (7000): its estimates against the truth, the localize
//! stage started from them, and clear errors for models and captures that do not fit.

use cell::jobs::localize::{build_part, locate, EstimateInput};
use cell::pose::estimator::{Estimator, EstimatorError};
use cell::pose::metrics::pose_error;
use cell_types::cell::CellDescription;
use sim::dataset::{DatasetConfig, Generator};
use std::path::{Path, PathBuf};

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/estimator.onnx")
}

fn demo_cell() -> CellDescription {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    CellDescription::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pose-estimator-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn generator(seed: u64) -> Generator {
    Generator::new(
        &demo_cell(),
        &DatasetConfig {
            scenes: 1,
            seed,
            scale: 1.0,
            ..DatasetConfig::default()
        },
    )
    .unwrap()
}

/// Placed parts the estimate is held to: at least half of the silhouette and 6 400 pixels
/// visible (as the benchmark counts them).
/// Located to ≤ 0.5 mm and ≤ 0.1° of the truth (the issue's bar after ICP).
#[track_caller]
fn assert_within_the_icp_bar(found: &nalgebra::Isometry3<f64>, truth: &nalgebra::Isometry3<f64>) {
    let (m, r) = pose_error(found, truth);
    assert!(
        m < 0.5e-3 && r.to_degrees() < 0.1,
        "{} mm {} deg",
        m * 1e3,
        r.to_degrees()
    );
}

fn counted(pl: &sim::dataset::Placed) -> bool {
    let visible = pl.mask_visib.iter().filter(|&&m| m).count();
    let silhouette = pl.mask.iter().filter(|&&m| m).count();
    visible >= 6400 && visible * 2 >= silhouette
}

#[test]
fn the_committed_model_knows_every_demo_part() {
    let cell = demo_cell();
    let est = Estimator::load(&model()).unwrap_or_else(|e| panic!("{e}"));
    for p in &cell.parts {
        assert!(
            est.parts().any(|n| n == p.name),
            "{} not in the model",
            p.name
        );
    }
    assert!(std::fs::metadata(model()).unwrap().len() < 20_000_000);
}

#[test]
fn estimates_on_fresh_full_resolution_scenes_are_within_30_mm_and_15_degrees() {
    let est = Estimator::load(&model()).unwrap_or_else(|e| panic!("{e}"));
    let gen = generator(6000);
    let (mut within, mut total) = (0, 0);
    let mut errors = Vec::new();
    for index in 0..24 {
        let im = gen.image(index);
        let c = &im.capture;
        let dets = est
            .detect(
                &c.intensity,
                &c.depth,
                c.width as usize,
                c.height as usize,
                &c.intrinsics,
            )
            .unwrap();
        for pl in im.placed.iter().filter(|p| counted(p)) {
            total += 1;
            let Some(d) = dets.iter().find(|d| d.part == pl.part) else {
                errors.push(format!("{index} {}: not detected", pl.part));
                continue;
            };
            let (m, r) = pose_error(&d.t_camera_part, &pl.t_camera_part);
            errors.push(format!(
                "{index} {}: {:.1} mm {:.1}°",
                pl.part,
                m * 1e3,
                r.to_degrees()
            ));
            within += (m <= 0.030 && r.to_degrees() <= 15.0) as usize;
        }
    }
    eprintln!("{within}/{total} within 30 mm / 15°: {errors:?}");
    // The benchmark (BENCHMARKS.md, 200 scenes) measures the rate; this holds the committed
    // model and the runtime to it on scenes of their own: 24 of 29 here.
    assert!(total >= 20, "only {total} counted instances");
    assert!(
        within as f64 >= 0.75 * total as f64,
        "{within}/{total} within 30 mm / 15°: {errors:?}"
    );
}

#[test]
fn the_localize_stage_refines_the_estimate_and_falls_back_to_global_registration() {
    let cell = demo_cell();
    let est = Estimator::load(&model()).unwrap_or_else(|e| panic!("{e}"));
    let gen = generator(6100);
    // the first scene with a counted box
    let (im, pl) = (0..50)
        .find_map(|i| {
            let im = gen.image(i);
            let pl = im
                .placed
                .iter()
                .find(|p| p.part == "box" && counted(p))?
                .clone();
            Some((im, pl))
        })
        .expect("a scene with the box in view");
    let part = build_part(&cell, "box").unwrap();
    let c = &im.capture;
    let t_base_part = im.t_base_camera * pl.t_camera_part;
    let input = EstimateInput {
        estimator: &est,
        intensity: &c.intensity,
    };
    let found = locate(
        &part,
        &c.cloud,
        Some(&c.intrinsics),
        &im.t_base_camera,
        None,
        Some(input),
    )
    .unwrap_or_else(|e| panic!("{e:?}"));
    assert_eq!(
        found.initial.source, "learned estimate",
        "{:?}",
        found.initial
    );
    assert!(found.initial.t_base_part.is_some() && found.initial.confidence.is_some());
    assert_within_the_icp_bar(found.t_base_part.iso(), &t_base_part);
    assert_eq!(
        found.hypotheses, 1,
        "a verified estimate costs one refinement"
    );

    // A work volume away from the box: the model's box is outside it, so the stage says why
    // and runs global registration (which finds nothing there either).
    let t = t_base_part.translation.vector;
    let far = (
        [t.x + 2.0, t.y + 2.0, t.z - 0.1],
        [t.x + 2.5, t.y + 2.5, t.z + 0.4],
    );
    let r = locate(
        &part,
        &c.cloud,
        Some(&c.intrinsics),
        &im.t_base_camera,
        Some(far),
        Some(input),
    );
    assert!(r.is_err(), "nothing to find in an empty work volume");

    // A capture the model does not fit (cropped to 1200 columns): the reason is kept and the
    // part is found by global registration.
    let (w, h) = (c.width as usize, c.height as usize);
    let keep = 1200;
    let mut cloud = c.cloud.clone();
    cloud.points = (0..h)
        .flat_map(|v| c.cloud.points[v * w..v * w + keep].to_vec())
        .collect();
    cloud.normals = c.cloud.normals.as_ref().map(|n| {
        (0..h)
            .flat_map(|v| n[v * w..v * w + keep].to_vec())
            .collect()
    });
    cloud.width = keep;
    let intensity: Vec<u8> = (0..h)
        .flat_map(|v| c.intensity[v * w..v * w + keep].to_vec())
        .collect();
    let mut k = c.intrinsics.clone();
    k.width = Some(keep as u32);
    let found = locate(
        &part,
        &cloud,
        Some(&k),
        &im.t_base_camera,
        None,
        Some(EstimateInput {
            estimator: &est,
            intensity: &intensity,
        }),
    )
    .unwrap_or_else(|e| panic!("{e:?}"));
    assert_eq!(found.initial.source, "global registration");
    let why = found.initial.fallback.as_deref().unwrap_or("");
    assert!(
        why.contains("1200×1024") && why.contains("whole multiple"),
        "{why}"
    );
    assert_within_the_icp_bar(found.t_base_part.iso(), &t_base_part);
}

#[test]
fn segmentation_of_fresh_full_resolution_captures_matches_their_masks() {
    let est = Estimator::load(&model()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(est.parts().collect::<Vec<_>>(), ["box", "plate", "door"]);
    let gen = generator(5000);
    let mut ious = Vec::new();
    for index in 0..8 {
        let im = gen.image(index);
        let c = &im.capture;
        let (w, h) = (c.width as usize, c.height as usize);
        let inf = est.infer(&c.intensity, &c.depth, w, h).unwrap();
        let (gh, gw) = (inf.gh, inf.gw);
        assert_eq!(
            (gw * inf.stride * inf.factor, gh * inf.stride * inf.factor),
            (w, h)
        );
        // A cell stands for the capture pixels at the centre of its stride × factor block.
        let px = inf.stride * inf.factor;
        for pl in &im.placed {
            if pl.mask_visib.iter().filter(|&&m| m).count() < 5000 {
                continue;
            }
            let p = (pl.obj_id - 1) as usize;
            let (mut inter, mut union) = (0, 0);
            for a in 0..gh {
                for b in 0..gw {
                    let truth = pl.mask_visib[(a * px + px / 2) * w + b * px + px / 2];
                    let said = inf.seg[p * gh * gw + a * gw + b] > 0.5;
                    inter += (truth && said) as usize;
                    union += (truth || said) as usize;
                }
            }
            ious.push(inter as f64 / union.max(1) as f64);
        }
    }
    assert!(ious.len() >= 5, "only {} visible instances", ious.len());
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    eprintln!("mean IoU {mean:.3} over {} instances", ious.len());
    assert!(mean > 0.75, "mean IoU {mean:.3} over {ious:?}");
}

#[test]
fn models_and_captures_that_do_not_fit_are_clear_errors() {
    let d = scratch("bad");
    // No sidecar.
    let lone = d.join("lone.onnx");
    std::fs::copy(model(), &lone).unwrap();
    let e = Estimator::load(&lone)
        .err()
        .expect("no sidecar")
        .to_string();
    assert!(e.contains("lone.json") && e.contains("sidecar"), "{e}");
    // A sidecar of another format.
    std::fs::write(d.join("lone.json"), r#"{"format": "x", "input": {"width": 1, "height": 1, "depth_mean_m": 1, "depth_span_m": 1}, "output": "x", "stride": 1, "cell_pixel": 0, "parts": []}"#).unwrap();
    let e = Estimator::load(&lone).err().unwrap().to_string();
    assert!(e.contains("cell learned pose estimate v2"), "{e}");
    // A sidecar whose part has no size.
    let side = std::fs::read_to_string(model().with_extension("json")).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&side).unwrap();
    doc["parts"][1]["diameter_m"] = serde_json::json!(0.0);
    std::fs::write(d.join("lone.json"), doc.to_string()).unwrap();
    let e = Estimator::load(&lone).err().unwrap().to_string();
    assert!(
        e.contains("part `plate`") && e.contains("diameter_m"),
        "{e}"
    );
    // A good sidecar over bytes that are not ONNX.
    let junk = d.join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    std::fs::write(d.join("junk.json"), &side).unwrap();
    match Estimator::load(&junk) {
        Err(EstimatorError::Model { path, message }) => {
            assert_eq!(path, junk);
            assert!(message.contains("ONNX Runtime cannot load it"), "{message}");
        }
        other => panic!("{:?}", other.err()),
    }
    // A capture that is not a whole multiple of the input.
    let est = Estimator::load(&model()).unwrap();
    let e = est
        .infer(&vec![0; 100 * 70], &vec![1.0; 100 * 70], 100, 70)
        .unwrap_err()
        .to_string();
    assert!(e.contains("100×70") && e.contains("80×64"), "{e}");
    let e = est
        .infer(&vec![0; 160 * 128], &[1.0; 10], 160, 128)
        .unwrap_err()
        .to_string();
    assert!(e.contains("depth (10)"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
