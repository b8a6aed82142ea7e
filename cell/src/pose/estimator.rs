//! The learned initial pose estimate: an ONNX network (trained by `training/train_estimator.py`
//! on `cell sim dataset` images, docs/estimator.md) run with ONNX Runtime through `ort`.
//!
//! The network takes the intensity and depth image at its own resolution and gives, per part
//! and per output cell, a visible-surface probability and the part-frame 3-D point the cell
//! sees (its model coordinates, normalised by the part's bounding-box centre and diameter).
//! Every cell of a connected region of a part is then a 2-D/3-D correspondence, and PnP-RANSAC
//! (`calib`) over them, with the capture's own intrinsics (distortion included), gives
//! `T_camera_part`; the region's mean probability is the confidence.
//!
//! ONNX Runtime is loaded at run time (`ort`'s `load-dynamic`): `ORT_DYLIB_PATH` when set, else
//! the library `scripts/onnxruntime` took from the PyPI wheel into `target/onnxruntime/lib`
//! (found beside the running executable or at the workspace the crate was built in).

use calib::pnp::{solve_pnp_ransac_opts, PnpMethod, PnpRansac};
use calib::registration::register_points;
use cell_types::Intrinsics;
use nalgebra::{Isometry3, Vector3};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// The sidecar format this runtime decodes.
pub const FORMAT: &str = "cell learned pose estimate v2";
/// The outputs this runtime decodes (the sidecar's `output`).
const OUTPUT: &str = "seg; coords = (X_part - centre_m) / (diameter_m / 2)";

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
    /// PnP reprojection RMS over the inlier cells (capture pixels).
    pub rms_px: f64,
    /// Cells that agreed with the pose (PnP-RANSAC inliers).
    pub inliers: usize,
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
    diameter_m: f64,
    centre_m: [f64; 3],
}

#[derive(Deserialize)]
struct Sidecar {
    format: String,
    input: SidecarInput,
    output: String,
    /// Network pixels per output cell.
    stride: usize,
    /// Cell (i, j) stands for network pixel (stride · j + cell_pixel, stride · i + cell_pixel).
    cell_pixel: usize,
    parts: Vec<SidecarPart>,
}

/// Thresholds of the decoding.
#[derive(Clone, Debug)]
pub struct DecodeConfig {
    /// A cell belongs to a part above this probability.
    pub threshold: f32,
    /// Regions of fewer cells, or poses fewer cells agree with, are not detections.
    pub min_cells: usize,
    /// PnP-RANSAC iterations per region, at most.
    pub iterations: usize,
    /// PnP-RANSAC stops once a sample of inliers only has been drawn with this probability.
    pub confidence: f64,
    /// PnP-RANSAC points per sample (SQPnP takes four or more).
    pub sample_size: usize,
    /// PnP-RANSAC inlier threshold as a fraction of the part's apparent size (at least one
    /// network pixel; scaled to the capture).
    pub ransac_fraction: f64,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            threshold: 0.5,
            min_cells: 6,
            iterations: 200,
            confidence: 0.999,
            sample_size: 6,
            ransac_fraction: 0.05,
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
    stride: usize,
    cell_pixel: usize,
    /// Per part: name, diameter (m), bounding-box centre (m, part frame).
    parts: Vec<(String, f64, Vector3<f64>)>,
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
        if side.format != FORMAT {
            return Err(model_err(
                &side_path,
                format!("format `{}` is not `{FORMAT}`", side.format),
            ));
        }
        if side.output != OUTPUT {
            return Err(model_err(
                &side_path,
                format!("output `{}` is not `{OUTPUT}`", side.output),
            ));
        }
        if side.parts.is_empty() || side.input.width == 0 || side.input.height == 0 {
            return Err(model_err(
                &side_path,
                "no parts or an empty input size".into(),
            ));
        }
        if side.input.depth_span_m <= 0.0
            || side.stride == 0
            || !side.input.width.is_multiple_of(side.stride)
            || !side.input.height.is_multiple_of(side.stride)
            || side.cell_pixel >= side.stride
        {
            return Err(model_err(
                &side_path,
                "depth_span_m must be positive, stride must divide the input size and cell_pixel be below it".into(),
            ));
        }
        let mut parts = Vec::new();
        for p in &side.parts {
            if p.centre_m.iter().any(|v| !v.is_finite())
                || !(p.diameter_m.is_finite() && p.diameter_m > 0.0)
            {
                return Err(model_err(
                    &side_path,
                    format!(
                        "part `{}`: centre_m must be finite and diameter_m positive",
                        p.name
                    ),
                ));
            }
            parts.push((p.name.clone(), p.diameter_m, Vector3::from(p.centre_m)));
        }
        if !onnx.is_file() {
            return Err(model_err(onnx, "no such model file".into()));
        }
        let env = environment()?;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let session = ort::session::Session::builder(env)
            .and_then(|b| b.with_intra_threads(threads).map_err(Into::into))
            // ONNX Runtime's pool threads spin after each run by default; on two cores they
            // took a core from the decoding and from the ICP that follows (a third of the
            // samples in a profile of the decoding), for a network that runs in ~3 ms.
            .and_then(|b| b.with_intra_op_spinning(false).map_err(Into::into))
            .and_then(|mut b| b.commit_from_file(onnx))
            .map_err(|e| model_err(onnx, format!("ONNX Runtime cannot load it: {e}")))?;
        if session.inputs().len() != 1 || session.outputs().len() != 2 {
            return Err(model_err(
                onnx,
                format!(
                    "expected 1 input and 2 outputs (seg, coords), found {} and {}",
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
            stride: side.stride,
            cell_pixel: side.cell_pixel,
            parts,
            decode: DecodeConfig::default(),
        })
    }

    /// The parts this model knows.
    pub fn parts(&self) -> impl Iterator<Item = &str> {
        self.parts.iter().map(|(n, _, _)| n.as_str())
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
        // The measured depth at each cell's own network pixel, as training read it.
        let c = self.cell_pixel;
        let (w, h) = (self.width, self.height);
        let gw_in = w / self.stride;
        let cell_depth = (0..(h / self.stride) * (w / self.stride))
            .map(|cell| {
                let k = (cell / gw_in * self.stride + c) * w + cell % gw_in * self.stride + c;
                if x[2 * w * h + k] > 0.0 {
                    x[w * h + k] * self.depth_span + self.depth_mean
                } else {
                    0.0
                }
            })
            .collect();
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
            || off_shape[1] as usize != p * 3
            || (off_shape[2] as usize, off_shape[3] as usize) != (gh, gw)
            || gh * self.stride != self.height
            || gw * self.stride != self.width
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
            coords: off.to_vec(),
            cell_depth,
            gh,
            gw,
            stride: self.stride,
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
        // The network's focal length (pixels): the capture's, at the network's resolution.
        let fx_net = k.fx / f as f64;
        let mut found = Vec::new();
        for (pi, (name, diameter, centre)) in self.parts.iter().enumerate() {
            let prob = &inf.seg[pi * gh * gw..(pi + 1) * gh * gw];
            let coords = &inf.coords[pi * 3 * gh * gw..(pi + 1) * 3 * gh * gw];
            for region in regions(prob, gw, gh, self.decode.threshold) {
                if region.len() < self.decode.min_cells {
                    continue;
                }
                let Some(size) = apparent_size(fx_net, *diameter, &region, &inf.cell_depth) else {
                    continue;
                };
                let (obj, px) =
                    inf.correspondences(&region, coords, *diameter, centre, self.cell_pixel);
                let ransac_px = (self.decode.ransac_fraction * size).max(1.0) * f as f64;
                let ransac = PnpRansac {
                    threshold_px: ransac_px,
                    max_iterations: self.decode.iterations,
                    confidence: self.decode.confidence,
                    sample_size: Some(self.decode.sample_size),
                    seed: 7,
                };
                let Ok(r) = solve_pnp_ransac_opts(k, &obj, &px, &ransac, PnpMethod::Sqpnp) else {
                    continue;
                };
                if r.inliers.len() < self.decode.min_cells {
                    continue;
                }
                // The regressed model points are pulled toward the part's centre where the
                // network is unsure, which PnP reads as a smaller part farther away. The
                // inliers' measured depths fix that: the rigid fit of their camera points to
                // their model points (as training validated it).
                let (model, camera): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = r
                    .inliers
                    .iter()
                    .filter_map(|&i| {
                        let z = inf.cell_depth[region[i]] as f64;
                        (z > 0.0).then(|| {
                            let (x, y) = k.undistort_pixel(px[i][0], px[i][1]);
                            (obj[i], Vector3::new(x * z, y * z, z))
                        })
                    })
                    .unzip();
                let t_camera_part = if model.len() >= self.decode.min_cells {
                    register_points(&camera, &model, None).unwrap_or(r.t_camera_target)
                } else {
                    r.t_camera_target
                };
                let confidence =
                    region.iter().map(|&c| prob[c] as f64).sum::<f64>() / region.len() as f64;
                found.push(Detection {
                    part: name.clone(),
                    t_camera_part,
                    confidence,
                    cells: region.len(),
                    rms_px: r.rms_px,
                    inliers: r.inliers.len(),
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
    /// Per part, x, y and z planes of `gh × gw` normalised model coordinates:
    /// `(X_part − centre) / (diameter / 2)`.
    pub coords: Vec<f32>,
    /// `gh × gw` measured depths (m) at the cells' own network pixels; 0 where none.
    pub cell_depth: Vec<f32>,
    pub gh: usize,
    pub gw: usize,
    /// Network pixels per output cell.
    pub stride: usize,
    /// Capture pixels per network pixel.
    pub factor: usize,
}

impl Inference {
    /// A region's 2-D/3-D pairs: each cell's model point (m, part frame) from its predicted
    /// coordinates (`coords`: one part's three planes), and the capture pixel it stands for,
    /// network pixel `(stride · j + cell_pixel, stride · i + cell_pixel)` moved to the capture:
    /// `(u + 0.5) · factor − 0.5`.
    fn correspondences(
        &self,
        region: &[usize],
        coords: &[f32],
        diameter: f64,
        centre: &Vector3<f64>,
        cell_pixel: usize,
    ) -> (Vec<Vector3<f64>>, Vec<[f64; 2]>) {
        let n = self.gh * self.gw;
        let half = 0.5 * diameter;
        let f = self.factor as f64;
        let capture =
            |cell_index: usize| ((cell_index * self.stride + cell_pixel) as f64 + 0.5) * f - 0.5;
        region
            .iter()
            .map(|&c| {
                let x = Vector3::new(
                    coords[c] as f64,
                    coords[n + c] as f64,
                    coords[2 * n + c] as f64,
                );
                (
                    centre + x * half,
                    [capture(c % self.gw), capture(c / self.gw)],
                )
            })
            .unzip()
    }
}

/// `fx · diameter / z` (network pixels), `z` the median measured depth over the region's
/// cells: the part's size in the image. None when no cell has a depth.
fn apparent_size(fx: f64, diameter: f64, region: &[usize], cell_depth: &[f32]) -> Option<f64> {
    let mut z: Vec<f64> = region
        .iter()
        .map(|&c| cell_depth[c] as f64)
        .filter(|z| *z > 0.0)
        .collect();
    if z.is_empty() {
        return None;
    }
    // numpy's median, as training computed it: the mean of the two middle values of an even count
    Some(fx * diameter / median(&mut z))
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
    fn correspondences_are_model_points_at_the_cells_capture_pixels() {
        // 2 × 3 cells, stride 4, cell pixel 2, 16 capture pixels per network pixel
        let (gh, gw) = (2, 3);
        let n = gh * gw;
        let mut coords = vec![0f32; 3 * n];
        // cell (1, 2): x = 0.5, y = −1, z = 0.25 (normalised)
        coords[5] = 0.5;
        coords[n + 5] = -1.0;
        coords[2 * n + 5] = 0.25;
        let inf = Inference {
            seg: vec![1.0; n],
            coords,
            cell_depth: vec![1.0; n],
            gh,
            gw,
            stride: 4,
            factor: 16,
        };
        let centre = Vector3::new(0.1, 0.2, 0.3);
        let (obj, px) = inf.correspondences(&[5, 0], &inf.coords, 0.4, &centre, 2);
        // X = centre + coords · diameter / 2
        assert!(
            (obj[0] - Vector3::new(0.2, 0.0, 0.35)).norm() < 1e-9,
            "{:?}",
            obj[0]
        );
        assert!((obj[1] - centre).norm() < 1e-12);
        // network pixel (4·2 + 2, 4·1 + 2) = (10, 6) → capture ((10.5)·16 − 0.5, 6.5·16 − 0.5)
        assert_eq!(px[0], [167.5, 103.5]);
        assert_eq!(px[1], [39.5, 39.5]);
    }

    #[test]
    fn apparent_size_takes_the_median_measured_depth() {
        // depths 1, 2, 4 and one missing: the median of the measured ones is 2
        let depth = [1.0f32, 0.0, 4.0, 2.0];
        let s = apparent_size(100.0, 0.5, &[0, 1, 2, 3], &depth).unwrap();
        assert!((s - 25.0).abs() < 1e-12, "{s}");
        assert_eq!(apparent_size(100.0, 0.5, &[1], &depth), None);
    }
}
