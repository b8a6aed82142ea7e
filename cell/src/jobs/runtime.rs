//! What a job runs on: the loaded cell description, the connected controller, the sensors and
//! their calibrations, and the limits a job must respect. Built once by whoever owns the
//! connections (`cell serve`, `cell demo`) and shared by every job.

use crate::pose::estimator::Estimator;
use cell_types::cell::{CellDescription, Mount};
use cell_types::Pose;
use drivers::sensor::Sensor;
use drivers::ur::control::UrControl;
use nalgebra::Isometry3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// A sensor shared between jobs (one capture at a time).
pub type SharedSensor = Arc<tokio::sync::Mutex<Box<dyn Sensor>>>;

fn mount_name<S: serde::Serializer>(m: &Mount, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(match m {
        Mount::Flange => "flange",
        Mount::World => "world",
    })
}

/// The hand-eye result of one sensor, as the job needs it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SensorCalibration {
    pub sensor: String,
    #[serde(serialize_with = "mount_name")]
    pub mount: Mount,
    /// Flange mount: `T_flange_camera`; world mount: `T_base_camera`.
    pub pose: Pose,
    /// Reprojection RMS over the solved views (px).
    pub rms_px: f64,
    /// Worst held-back view: pose the calibration predicts against its own PnP pose (mm, deg).
    pub verification_max_mm: Option<f64>,
    pub verification_max_deg: Option<f64>,
    /// Where it came from (a file, or "routine" for one just computed).
    pub source: String,
}

impl SensorCalibration {
    /// From a calibration document written by the routine (`crate::calibrate::execute`).
    pub fn from_document(
        sensor: &str,
        mount: Mount,
        doc: &serde_json::Value,
        source: &str,
    ) -> Result<SensorCalibration, String> {
        let key = match mount {
            Mount::Flange => "T_flange_camera",
            Mount::World => "T_base_camera",
        };
        let pose: Pose = serde_json::from_value(doc[key].clone()).map_err(|e| {
            format!("{source}: {key}: missing or not a pose ({e}); is this the calibration of a {} sensor?", match mount { Mount::Flange => "flange-mounted", Mount::World => "world-mounted" })
        })?;
        let rms_px = doc["residuals"]["rms_px"]
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{source}: residuals.rms_px: missing or not a number"))?;
        let get = |k: &str| doc["verification"][k].as_f64();
        Ok(SensorCalibration {
            sensor: sensor.to_string(),
            mount,
            pose,
            rms_px,
            verification_max_mm: get("max_mm"),
            verification_max_deg: get("max_deg"),
            source: source.to_string(),
        })
    }

    /// Reads the calibration file of `sensor`.
    pub fn load(path: &Path, sensor: &str, mount: Mount) -> Result<SensorCalibration, String> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{file}: {e}"))?;
        let doc: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
            format!(
                "{file}:{}:{}: not a calibration document: {e}",
                e.line(),
                e.column()
            )
        })?;
        Self::from_document(sensor, mount, &doc, &file)
    }

    /// `T_base_camera` with the robot at `T_base_flange` (ignored for a world mount).
    pub fn t_base_camera(&self, t_base_flange: &Isometry3<f64>) -> Isometry3<f64> {
        match self.mount {
            Mount::Flange => t_base_flange * self.pose.iso(),
            Mount::World => *self.pose.iso(),
        }
    }
}

/// Limits a job is held to.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct JobLimits {
    /// A job refuses to start when its sensor's calibration reprojects worse than this (px).
    pub max_calibration_rms_px: f64,
    /// ... or its held-back views disagree by more than this (mm).
    pub max_calibration_verification_mm: f64,
    /// Largest distance (rad, any joint) of the executed joint path from the commanded one.
    pub max_tracking_error_rad: f64,
    /// Clearance demanded against obstacles and the robot itself (m).
    pub margin: f64,
    /// Clearance demanded against the located part (m).
    pub part_margin: f64,
    /// Joint acceleration used to time programs (rad/s²).
    pub amax: f64,
    /// Speed and acceleration of the joint moves to the capture and program start (rad/s, rad/s²).
    pub move_speed: f64,
    pub move_acceleration: f64,
    /// Random configurations sampled for the allowed-collision matrix of each job's scene.
    pub acm_samples: usize,
    /// `servoj` lookahead time (s) and gain: the controller follows the setpoints with a time
    /// constant of about lookahead · 300 / gain. A stiff 9 ms keeps the corner-cutting of that
    /// lag (≈ joint acceleration × τ²) far below the path bar; the timed path is smooth
    /// (acceleration-limited), so the stiffness asks nothing unreasonable of the arm.
    pub servo_lookahead: f64,
    pub servo_gain: f64,
    /// Joint speed (rad/s) a streamed program is timed at, at most (the robot description's
    /// limits apply below it). When the PC misses servo cycles (a stalled host), `servoj`
    /// holds the last setpoint and the arm brakes toward it, each joint at its own
    /// acceleration limit: the faster joints stop late and the arm leaves its path. In the
    /// emulator (40 rad/s², the 9 ms servo above) a hold of any length costs 0.26 mrad at
    /// 0.6 rad/s, but 30 ms of it cost 11 mrad at 1.9 rad/s, the speed of the demo's transit
    /// moves when they were timed at the arm's limits; that stopped demo jobs on the tracking
    /// limit (`cell/tests/jobs_stream_speed.rs`).
    pub max_stream_joint_speed: f64,
    /// Longest a capture may take, from asking for the sensor to holding the frame. The
    /// sensor is told this timeout, and the pipeline enforces it as well: a driver that does
    /// not honour it (a hung device, a stalled connection) must not hang the job.
    pub capture_timeout: Duration,
}

impl Default for JobLimits {
    fn default() -> Self {
        JobLimits {
            max_calibration_rms_px: 1.0,
            max_calibration_verification_mm: 1.0,
            max_tracking_error_rad: 0.005,
            margin: 0.0,
            part_margin: 0.01,
            amax: 2.5,
            move_speed: 1.0,
            move_acceleration: 1.4,
            acm_samples: 2000,
            servo_lookahead: 0.03,
            servo_gain: 1000.0,
            max_stream_joint_speed: 0.6,
            capture_timeout: Duration::from_secs(10),
        }
    }
}

/// The cell a job runs on.
pub struct CellRuntime {
    pub cell: CellDescription,
    /// The folder of `cell.toml` (relative paths in it are resolved against it).
    pub dir: PathBuf,
    pub control: Arc<UrControl>,
    /// By sensor name.
    pub sensors: BTreeMap<String, SharedSensor>,
    /// By sensor name.
    pub calibration: BTreeMap<String, SensorCalibration>,
    pub limits: JobLimits,
    /// Localization models by part name, built on first use (sampling a mesh and its feature
    /// table takes a while; the parts do not change while the cell runs).
    parts: std::sync::Mutex<BTreeMap<String, Arc<crate::pose::localize::Part>>>,
    estimators: EstimatorCache,
    /// Held by the running job: one motion job at a time.
    pub(crate) motion_lock: tokio::sync::Mutex<()>,
}

impl CellRuntime {
    pub fn new(
        cell: CellDescription,
        control: Arc<UrControl>,
        sensors: BTreeMap<String, SharedSensor>,
        calibration: BTreeMap<String, SensorCalibration>,
        limits: JobLimits,
    ) -> CellRuntime {
        let dir = cell
            .path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        CellRuntime {
            cell,
            dir,
            control,
            sensors,
            calibration,
            limits,
            parts: Default::default(),
            estimators: Default::default(),
            motion_lock: tokio::sync::Mutex::new(()),
        }
    }

    /// The localization model of `part` (cached).
    pub fn part_model(&self, part: &str) -> Result<Arc<crate::pose::localize::Part>, String> {
        if let Some(p) = self
            .parts
            .lock()
            .map_err(|_| "part cache lock poisoned".to_string())?
            .get(part)
        {
            return Ok(p.clone());
        }
        let built = Arc::new(super::localize::build_part(&self.cell, part)?);
        self.parts
            .lock()
            .map_err(|_| "part cache lock poisoned".to_string())?
            .insert(part.to_string(), built.clone());
        Ok(built)
    }

    /// The learned estimator `[[parts]] estimator` names for `part` (cached), None when the
    /// part has none. A model that cannot be loaded, or that does not know the part, is an
    /// error naming the file.
    pub fn part_estimator(&self, part: &str) -> Result<Option<Arc<Estimator>>, String> {
        let Some(path) = self.cell.part(part).and_then(|p| p.estimator.clone()) else {
            return Ok(None);
        };
        self.estimators.get(&path, part).map(Some)
    }
}

/// Learned estimators by model file, loaded on first use: one model may serve several parts,
/// and loading an ONNX session takes a while.
#[derive(Default)]
struct EstimatorCache(std::sync::Mutex<BTreeMap<PathBuf, Arc<Estimator>>>);

impl EstimatorCache {
    /// The model in `path`, which must know `part`; the error names the file.
    fn get(&self, path: &Path, part: &str) -> Result<Arc<Estimator>, String> {
        let lock_err = || "estimator cache lock poisoned".to_string();
        let cached = self.0.lock().map_err(|_| lock_err())?.get(path).cloned();
        let est = match cached {
            Some(e) => e,
            None => {
                let e = Arc::new(Estimator::load(path).map_err(|e| e.to_string())?);
                self.0
                    .lock()
                    .map_err(|_| lock_err())?
                    .insert(path.to_path_buf(), e.clone());
                e
            }
        };
        if !est.parts().any(|p| p == part) {
            return Err(format!(
                "{}: parts.{part}.estimator: the model does not know part `{part}` (it knows: {})",
                path.display(),
                est.parts().collect::<Vec<_>>().join(", ")
            ));
        }
        Ok(est)
    }
}

#[cfg(test)]
mod estimator_cache_tests {
    use super::*;

    fn committed_model() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/estimator.onnx")
    }

    #[test]
    fn one_load_per_model_file_shared_by_its_parts() {
        let cache = EstimatorCache::default();
        let a = cache.get(&committed_model(), "box").unwrap();
        let b = cache.get(&committed_model(), "box").unwrap();
        let c = cache.get(&committed_model(), "door").unwrap();
        assert!(Arc::ptr_eq(&a, &b) && Arc::ptr_eq(&a, &c));
        assert_eq!(cache.0.lock().unwrap().len(), 1);
    }

    #[test]
    fn a_part_the_model_does_not_know_and_a_missing_file_are_errors_naming_the_file() {
        let cache = EstimatorCache::default();
        let Err(e) = cache.get(&committed_model(), "wheel") else {
            panic!("a part the model does not know was accepted");
        };
        assert!(
            e.contains("estimator.onnx")
                && e.contains("does not know part `wheel`")
                && e.contains("box"),
            "{e}"
        );
        let missing = Path::new("/nonexistent/models/est.onnx");
        let Err(e) = cache.get(missing, "box") else {
            panic!("a missing model file was accepted");
        };
        assert!(e.contains("/nonexistent/models/est"), "{e}");
        assert_eq!(
            cache.0.lock().unwrap().len(),
            1,
            "a failed load is not cached"
        );
    }
}
