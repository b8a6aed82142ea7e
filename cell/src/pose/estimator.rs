//! The learned initial pose estimate: an ONNX network (trained by `training/train_estimator.py`
//! on `cell sim dataset` images, docs/estimator.md) run with ONNX Runtime through `ort`.
//!
//! The network takes the intensity and depth image at its own resolution and gives, per part,
//! a visible-surface probability and, per output cell, the 2-D offsets to the projections of
//! nine keypoints of the part (its bounding-box corners and centre). Each connected region of
//! a part's cells votes for the keypoints (median), and PnP-RANSAC (`calib`) on the nine
//! pairs, with the capture's own intrinsics (distortion included), gives `T_camera_part`.
//!
//! ONNX Runtime is loaded at run time (`ort`'s `load-dynamic`): `ORT_DYLIB_PATH` when set, else
//! the library `scripts/onnxruntime` took from the PyPI wheel into `target/onnxruntime/lib`
//! (found beside the running executable or at the workspace the crate was built in).

use calib::pnp::solve_pnp_ransac;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Vector3};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// Keypoints per part, as the network predicts them.
pub const KEYPOINTS: usize = 9;

/// Why the estimate could not be made.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    /// ONNX Runtime could not be found or loaded.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    /// The model or its sidecar is unreadable or inconsistent.
    #[error("{}: {message}", path.display())]
    Model { path: PathBuf, message: String },
    /// The capture does not fit the model.
    #[error("{0}")]
    Input(String),
}

/// One detected part instance.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Detection {
    pub part: String,
    /// The estimate, `T_camera_part`.
    #[serde(serialize_with = "ser_pose")]
    pub t_camera_part: Isometry3<f64>,
    /// Mean surface probability over the region that voted.
    pub confidence: f64,
    /// Output cells in that region.
    pub cells: usize,
    /// PnP reprojection RMS of the voted keypoints (capture pixels).
    pub rms_px: f64,
}

fn ser_pose<S: serde::Serializer>(p: &Isometry3<f64>, s: S) -> Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&cell_types::Pose(*p), s)
}

#[derive(Deserialize)]
struct SidecarInput {
    width: usize,
    height: usize,
    depth_mean_m: f32,
    depth_span_m: f32,
}

#[derive(Deserialize)]
struct SidecarPart {
    name: String,
    keypoints_m: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
struct Sidecar {
    format: String,
    input: SidecarInput,
    offset_scale_px: f32,
    parts: Vec<SidecarPart>,
}

/// Thresholds of the decoding.
#[derive(Clone, Debug)]
pub struct DecodeConfig {
    /// A cell belongs to a part above this probability.
    pub threshold: f32,
    /// Regions of fewer cells are not detections.
    pub min_cells: usize,
    /// PnP-RANSAC inlier threshold (network pixels; scaled to the capture).
    pub ransac_px: f64,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            threshold: 0.5,
            min_cells: 4,
            ransac_px: 3.0,
        }
    }
}

/// A loaded estimator.
pub struct Estimator {
    session: Mutex<ort::session::Session>,
    path: PathBuf,
    width: usize,
    height: usize,
    depth_mean: f32,
    depth_span: f32,
    offset_scale: f32,
    parts: Vec<(String, Vec<Vector3<f64>>)>,
    pub decode: DecodeConfig,
}

/// Where the ONNX Runtime library is: `ORT_DYLIB_PATH`, else `onnxruntime/lib/libonnxruntime.so`
/// under an ancestor of the running executable (`target/release/cell` → `target/`), else under
/// the workspace's `target/` this crate was built in.
pub fn onnxruntime_library() -> Result<PathBuf, EstimatorError> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(EstimatorError::Runtime(format!(
                "ORT_DYLIB_PATH={} is not a file",
                p.display()
            )))
        };
    }
    let rel = Path::new("onnxruntime/lib/libonnxruntime.so");
    let mut tried = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(3) {
            tried.push(dir.join(rel));
        }
    }
    tried.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../target")
            .join(rel),
    );
    tried
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| {
            EstimatorError::Runtime(format!(
                "libonnxruntime.so not found (run scripts/onnxruntime, or set ORT_DYLIB_PATH); looked at {}",
                tried
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
}

/// The process's ONNX Runtime environment (the library can be loaded once per process).
fn environment() -> Result<&'static ort::environment::Environment, EstimatorError> {
    static ENV: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();
    ENV.get_or_init(|| {
        let lib = onnxruntime_library().map_err(|e| e.to_string())?;
        ort::init_from(&lib)
            .map_err(|e| format!("ONNX Runtime: {}: {e}", lib.display()))?
            .with_name("cell")
            .build()
            .map_err(|e| format!("ONNX Runtime: {}: {e}", lib.display()))
    })
    .as_ref()
    .map_err(|e| EstimatorError::Runtime(e.clone()))
}

impl Estimator {
    /// Load `onnx` and its sidecar (`onnx` with `.json`).
    pub fn load(onnx: &Path) -> Result<Estimator, EstimatorError> {
        let model_err = |path: &Path, message: String| EstimatorError::Model {
            path: path.to_path_buf(),
            message,
        };
        let side_path = onnx.with_extension("json");
        let text = std::fs::read_to_string(&side_path)
            .map_err(|e| model_err(&side_path, format!("cannot read the model's sidecar: {e}")))?;
        let side: Sidecar = serde_json::from_str(&text)
            .map_err(|e| model_err(&side_path, format!("not a model sidecar: {e}")))?;
        if side.format != "cell learned pose estimate v1" {
            return Err(model_err(
                &side_path,
                format!(
                    "format `{}` is not `cell learned pose estimate v1`",
                    side.format
                ),
            ));
        }
        if side.parts.is_empty() || side.input.width == 0 || side.input.height == 0 {
            return Err(model_err(
                &side_path,
                "no parts or an empty input size".into(),
            ));
        }
        if !(side.offset_scale_px > 0.0 && side.input.depth_span_m > 0.0) {
            return Err(model_err(
                &side_path,
                "offset_scale_px and depth_span_m must be positive".into(),
            ));
        }
        let mut parts = Vec::new();
        for p in &side.parts {
            if p.keypoints_m.len() != KEYPOINTS
                || p.keypoints_m.iter().flatten().any(|v| !v.is_finite())
            {
                return Err(model_err(
                    &side_path,
                    format!(
                        "part `{}`: keypoints_m must be {KEYPOINTS} finite points",
                        p.name
                    ),
                ));
            }
            parts.push((
                p.name.clone(),
                p.keypoints_m.iter().map(|k| Vector3::from(*k)).collect(),
            ));
        }
        if !onnx.is_file() {
            return Err(model_err(onnx, "no such model file".into()));
        }
        let env = environment()?;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let session = ort::session::Session::builder(env)
            .and_then(|b| b.with_intra_threads(threads).map_err(Into::into))
            .and_then(|mut b| b.commit_from_file(onnx))
            .map_err(|e| model_err(onnx, format!("ONNX Runtime cannot load it: {e}")))?;
        if session.inputs().len() != 1 || session.outputs().len() != 2 {
            return Err(model_err(
                onnx,
                format!(
                    "expected 1 input and 2 outputs (seg, offsets), found {} and {}",
                    session.inputs().len(),
                    session.outputs().len()
                ),
            ));
        }
        Ok(Estimator {
            session: Mutex::new(session),
            path: onnx.to_path_buf(),
            width: side.input.width,
            height: side.input.height,
            depth_mean: side.input.depth_mean_m,
            depth_span: side.input.depth_span_m,
            offset_scale: side.offset_scale_px,
            parts,
            decode: DecodeConfig::default(),
        })
    }

    /// The parts this model knows.
    pub fn parts(&self) -> impl Iterator<Item = &str> {
        self.parts.iter().map(|(n, _)| n.as_str())
    }

    /// Capture pixels per network pixel for a `width × height` capture.
    fn factor(&self, width: usize, height: usize) -> Result<usize, EstimatorError> {
        let f = width / self.width;
        if f == 0 || width != f * self.width || height != f * self.height {
            return Err(EstimatorError::Input(format!(
                "a {width}×{height} capture is not a whole multiple of the model's {}×{} input ({})",
                self.width,
                self.height,
                self.path.display()
            )));
        }
        Ok(f)
    }

    /// The network input (3 × h × w: gray, normalized depth, validity) sampled from a capture
    /// at the network pixels' centres: the central one (odd factor) or 2 × 2 (even) capture
    /// pixels, as the training images were rendered through those centres.
    fn input(&self, intensity: &[u8], depth: &[f32], width: usize, f: usize) -> Vec<f32> {
        let (w, h) = (self.width, self.height);
        let mut x = vec![0f32; 3 * w * h];
        let taps: &[usize] = if f.is_multiple_of(2) {
            &[f / 2 - 1, f / 2]
        } else {
            &[f / 2]
        };
        for i in 0..h {
            for j in 0..w {
                let (mut g, mut gn, mut z, mut zn) = (0f32, 0f32, 0f32, 0f32);
                for &di in taps {
                    for &dj in taps {
                        let k = (i * f + di) * width + j * f + dj;
                        g += intensity[k] as f32;
                        gn += 1.0;
                        if depth[k].is_finite() && depth[k] > 0.0 {
                            z += depth[k];
                            zn += 1.0;
                        }
                    }
                }
                let c = i * w + j;
                x[c] = g / gn / 255.0 - 0.5;
                if zn > 0.0 {
                    x[w * h + c] = (z / zn - self.depth_mean) / self.depth_span;
                    x[2 * w * h + c] = 1.0;
                }
            }
        }
        x
    }

    /// Run the network on one capture: `intensity` and `depth` (m, NaN or 0 where no
    /// measurement) row-major `width × height`.
    pub fn infer(
        &self,
        intensity: &[u8],
        depth: &[f32],
        width: usize,
        height: usize,
    ) -> Result<Inference, EstimatorError> {
        if intensity.len() != width * height || depth.len() != width * height {
            return Err(EstimatorError::Input(format!(
                "intensity ({}) and depth ({}) must both have {width}×{height} pixels",
                intensity.len(),
                depth.len()
            )));
        }
        let f = self.factor(width, height)?;
        let x = self.input(intensity, depth, width, f);
        let tensor = ort::value::Tensor::from_array(([1usize, 3, self.height, self.width], x))
            .map_err(|e| EstimatorError::Runtime(e.to_string()))?;
        let mut session = self
            .session
            .lock()
            .map_err(|_| EstimatorError::Runtime("a previous inference panicked".into()))?;
        let out = session
            .run(ort::inputs![tensor])
            .map_err(|e| EstimatorError::Runtime(format!("{}: {e}", self.path.display())))?;
        let (seg_shape, seg) = out[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| EstimatorError::Runtime(e.to_string()))?;
        let (off_shape, off) = out[1]
            .try_extract_tensor::<f32>()
            .map_err(|e| EstimatorError::Runtime(e.to_string()))?;
        let p = self.parts.len();
        if seg_shape.len() != 4 || off_shape.len() != 4 {
            return Err(EstimatorError::Model {
                path: self.path.clone(),
                message: format!("outputs {seg_shape:?} and {off_shape:?} are not NCHW"),
            });
        }
        let (gh, gw) = (seg_shape[2] as usize, seg_shape[3] as usize);
        if seg_shape[1] as usize != p
            || off_shape[1] as usize != p * KEYPOINTS * 2
            || (off_shape[2] as usize, off_shape[3] as usize) != (gh, gw)
            || gh == 0
            || !self.height.is_multiple_of(gh)
            || self.width / gw != self.height / gh
        {
            return Err(EstimatorError::Model {
                path: self.path.clone(),
                message: format!(
                    "outputs {seg_shape:?} and {off_shape:?} do not fit {p} parts on one grid"
                ),
            });
        }
        Ok(Inference {
            seg: seg.to_vec(),
            offsets: off.to_vec(),
            gh,
            gw,
            stride: self.height / gh,
            factor: f,
        })
    }

    /// Detect the model's parts in one capture ([`Self::infer`]), `k` its intrinsics.
    pub fn detect(
        &self,
        intensity: &[u8],
        depth: &[f32],
        width: usize,
        height: usize,
        k: &Intrinsics,
    ) -> Result<Vec<Detection>, EstimatorError> {
        let inf = self.infer(intensity, depth, width, height)?;
        let (gh, gw, f) = (inf.gh, inf.gw, inf.factor);
        let (seg, off) = (&inf.seg, &inf.offsets);
        let grid = Grid {
            gh,
            gw,
            stride: inf.stride,
            factor: f,
            offset_scale: self.offset_scale,
        };
        let mut found = Vec::new();
        for (pi, (name, kp3d)) in self.parts.iter().enumerate() {
            let prob = &seg[pi * gh * gw..(pi + 1) * gh * gw];
            for region in regions(prob, gw, gh, self.decode.threshold) {
                if region.len() < self.decode.min_cells {
                    continue;
                }
                let offsets =
                    &off[pi * KEYPOINTS * 2 * gh * gw..(pi + 1) * KEYPOINTS * 2 * gh * gw];
                let px = grid.vote(&region, offsets);
                let Ok(r) =
                    solve_pnp_ransac(k, kp3d, &px, self.decode.ransac_px * f as f64, 100, 7)
                else {
                    continue;
                };
                let confidence =
                    region.iter().map(|&c| prob[c] as f64).sum::<f64>() / region.len() as f64;
                found.push(Detection {
                    part: name.clone(),
                    t_camera_part: r.t_camera_target,
                    confidence,
                    cells: region.len(),
                    rms_px: r.rms_px,
                });
            }
        }
        found.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        Ok(found)
    }
}

/// The network's raw outputs for one capture.
#[derive(Clone, Debug)]
pub struct Inference {
    /// Per part (model order), `gh × gw` surface probabilities.
    pub seg: Vec<f32>,
    /// Per part, per keypoint, x then y: `gh × gw` offsets (units of the offset scale).
    pub offsets: Vec<f32>,
    pub gh: usize,
    pub gw: usize,
    /// Network pixels per output cell.
    pub stride: usize,
    /// Capture pixels per network pixel.
    pub factor: usize,
}

/// The output grid's geometry.
struct Grid {
    gh: usize,
    gw: usize,
    /// Network pixels per cell.
    stride: usize,
    /// Capture pixels per network pixel.
    factor: usize,
    offset_scale: f32,
}

impl Grid {
    /// The keypoints (capture pixels) a region votes for: per keypoint, the median over its
    /// cells of cell centre + predicted offset, in x and in y.
    fn vote(&self, region: &[usize], offsets: &[f32]) -> Vec<[f64; 2]> {
        let n = self.gh * self.gw;
        let c = (self.stride as f64 - 1.0) / 2.0;
        (0..KEYPOINTS)
            .map(|k| {
                let mut xs = Vec::with_capacity(region.len());
                let mut ys = Vec::with_capacity(region.len());
                for &cell in region {
                    let (i, j) = (cell / self.gw, cell % self.gw);
                    let dx = offsets[(2 * k) * n + cell] * self.offset_scale;
                    let dy = offsets[(2 * k + 1) * n + cell] * self.offset_scale;
                    xs.push(j as f64 * self.stride as f64 + c + dx as f64);
                    ys.push(i as f64 * self.stride as f64 + c + dy as f64);
                }
                // Network pixel centre → capture pixel: (u + 0.5) · f − 0.5.
                let f = self.factor as f64;
                [
                    (median(&mut xs) + 0.5) * f - 0.5,
                    (median(&mut ys) + 0.5) * f - 0.5,
                ]
            })
            .collect()
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// 4-connected regions of the cells above `threshold`, each a list of cell indices.
fn regions(prob: &[f32], gw: usize, gh: usize, threshold: f32) -> Vec<Vec<usize>> {
    let mut seen = vec![false; prob.len()];
    let mut out = Vec::new();
    for start in 0..prob.len() {
        if seen[start] || prob[start] <= threshold {
            continue;
        }
        seen[start] = true;
        let mut region = vec![start];
        let mut k = 0;
        while k < region.len() {
            let c = region[k];
            k += 1;
            let (i, j) = (c / gw, c % gw);
            let mut visit = |n: usize| {
                if !seen[n] && prob[n] > threshold {
                    seen[n] = true;
                    region.push(n);
                }
            };
            if i > 0 {
                visit(c - gw);
            }
            if i + 1 < gh {
                visit(c + gw);
            }
            if j > 0 {
                visit(c - 1);
            }
            if j + 1 < gw {
                visit(c + 1);
            }
        }
        out.push(region);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_are_four_connected() {
        // 0 1 0
        // 1 1 0
        // 0 0 1   → two regions (the corner cell touches only diagonally)
        let p = [0.0, 0.9, 0.0, 0.9, 0.9, 0.0, 0.0, 0.0, 0.9];
        let mut r = regions(&p, 3, 3, 0.5);
        r.iter_mut().for_each(|r| r.sort());
        assert_eq!(r, vec![vec![1, 3, 4], vec![8]]);
    }

    #[test]
    fn votes_are_medians_moved_to_capture_pixels() {
        let grid = Grid {
            gh: 1,
            gw: 3,
            stride: 4,
            factor: 8,
            offset_scale: 32.0,
        };
        // Keypoint 0 at network pixel (20, 5) from all three cells but one outlier.
        let mut off = vec![0f32; KEYPOINTS * 2 * 3];
        let centres = [1.5f32, 5.5, 9.5];
        for (cell, &cx) in centres.iter().enumerate() {
            off[cell] = (20.0 - cx) / 32.0;
            off[3 + cell] = (5.0 - 1.5) / 32.0;
        }
        off[2] = 10.0; // outlier in x
        let v = grid.vote(&[0, 1, 2], &off);
        let x_net = 20.0;
        assert!(
            (v[0][0] - ((x_net + 0.5) * 8.0 - 0.5)).abs() < 1e-4,
            "{:?}",
            v[0]
        );
        assert!(
            (v[0][1] - ((5.0 + 0.5) * 8.0 - 0.5)).abs() < 1e-4,
            "{:?}",
            v[0]
        );
    }
}
