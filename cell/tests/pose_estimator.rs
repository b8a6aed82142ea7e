//! The learned estimator's runtime: ONNX Runtime loaded through `ort` (the library that
//! `scripts/onnxruntime` took from the PyPI wheel), the capture sampled to the network's input
//! as the training images were rendered, and clear errors for models that do not fit.
//!
//! The network here is the test fixture `tests/data/estimator_smoke` (docs/estimator.md): a
//! short CPU training run whose segmentation is good but whose keypoints are not yet at the
//! issue's bars. What it checks is the runtime: if the input were sampled, scaled or
//! normalised differently from the training images, the segmentation of freshly rendered
//! full-resolution captures would not match their true masks.

use cell::pose::estimator::{Estimator, EstimatorError};
use cell_types::cell::CellDescription;
use sim::dataset::{DatasetConfig, Generator};
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/estimator_smoke/estimator.onnx")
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

#[test]
fn segmentation_of_fresh_full_resolution_captures_matches_their_masks() {
    let est = Estimator::load(&fixture()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(est.parts().collect::<Vec<_>>(), ["box", "plate", "door"]);
    // Full sensor resolution (1280 × 1024, eight capture pixels per network pixel), seeds
    // never used for the fixture's training (100) or validation (900).
    let gen = Generator::new(
        &demo_cell(),
        &DatasetConfig {
            scenes: 1,
            seed: 5000,
            scale: 1.0,
            ..DatasetConfig::default()
        },
    )
    .unwrap();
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
        // A cell stands for the capture pixel at the centre of its stride × factor block.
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
    // 0.75 with this fixture; depth read 30 % long gives 0.68.
    assert!(mean > 0.7, "mean IoU {mean:.3} over {ious:?}");
}

#[test]
fn models_and_captures_that_do_not_fit_are_clear_errors() {
    let d = scratch("bad");
    // No sidecar.
    let lone = d.join("lone.onnx");
    std::fs::copy(fixture(), &lone).unwrap();
    let e = Estimator::load(&lone)
        .err()
        .expect("no sidecar")
        .to_string();
    assert!(e.contains("lone.json") && e.contains("sidecar"), "{e}");
    // A sidecar of another format.
    std::fs::write(d.join("lone.json"), r#"{"format": "x", "input": {"width": 1, "height": 1, "depth_mean_m": 1, "depth_span_m": 1}, "offset_scale_px": 1, "parts": []}"#).unwrap();
    let e = Estimator::load(&lone).err().unwrap().to_string();
    assert!(e.contains("cell learned pose estimate v1"), "{e}");
    // A good sidecar over bytes that are not ONNX.
    let junk = d.join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    std::fs::copy(fixture().with_extension("json"), d.join("junk.json")).unwrap();
    match Estimator::load(&junk) {
        Err(EstimatorError::Model { path, message }) => {
            assert_eq!(path, junk);
            assert!(message.contains("ONNX Runtime cannot load it"), "{message}");
        }
        other => panic!("{:?}", other.err()),
    }
    // A capture that is not a whole multiple of the input.
    let est = Estimator::load(&fixture()).unwrap();
    let e = est
        .infer(&vec![0; 100 * 80], &vec![1.0; 100 * 80], 100, 80)
        .unwrap_err()
        .to_string();
    assert!(e.contains("100×80") && e.contains("160×128"), "{e}");
    let e = est
        .infer(&vec![0; 160 * 128], &[1.0; 10], 160, 128)
        .unwrap_err()
        .to_string();
    assert!(e.contains("depth (10)"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
