//! Is there a calibration for every sensor, and is it plausible? Checked at startup before the
//! service reports READY, and again before every job (a file may be replaced while serving).
//!
//! A calibration file is the document `cell calibrate` writes (`crate::calibrate::record`):
//! `T_flange_camera` (eye-in-hand, `mount = "flange"`) or `T_base_camera` (eye-to-hand,
//! `mount = "world"`), `residuals.rms_px`, and `verification` over the held-back views. It is
//! plausible when the residuals and the held-back errors are within [`CalibrationLimits`] and
//! the solved mounting is near the nominal `pose` of the cell description (a calibration of
//! another cell, or of a sensor that was moved since, fails that).

use cell_types::cell::{CellDescription, Mount, Sensor};
use cell_types::Pose;
use serde::Serialize;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Bounds a calibration must meet.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationLimits {
    /// Reprojection RMS of the solve and of the held-back views (px).
    pub max_rms_px: f64,
    /// Largest held-back view error (m, rad).
    pub max_verification_m: f64,
    pub max_verification_rad: f64,
    /// Largest distance of the solved mounting from the nominal `pose` (m, rad).
    pub max_from_nominal_m: f64,
    pub max_from_nominal_rad: f64,
}

impl Default for CalibrationLimits {
    fn default() -> Self {
        // The routine reaches ~0.01 px / 0.01 mm on the simulated cell and a few tenths of a
        // pixel on real cameras; 1 px / 1 mm / 0.2° is where localization results stop being
        // trustworthy for a 1 mm path bar. The nominal pose is a CAD value: 5 cm / 10°.
        CalibrationLimits {
            max_rms_px: 1.0,
            max_verification_m: 1e-3,
            max_verification_rad: 0.2f64.to_radians(),
            max_from_nominal_m: 0.05,
            max_from_nominal_rad: 10f64.to_radians(),
        }
    }
}

/// Why a sensor's calibration is missing or not plausible.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("sensor `{sensor}`: no calibration at {} (run `cell calibrate CELL.toml --sensor {sensor}`)", path.display())]
    Missing { sensor: String, path: PathBuf },
    #[error("sensor `{sensor}`: {}: {message}", path.display())]
    Unreadable {
        sensor: String,
        path: PathBuf,
        message: String,
    },
    #[error("sensor `{sensor}`: {}: `{field}`: {message}", path.display())]
    Implausible {
        sensor: String,
        path: PathBuf,
        field: String,
        message: String,
    },
}

/// A calibration that passed.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationInfo {
    pub sensor: String,
    pub file: PathBuf,
    /// `T_flange_camera` or `T_base_camera`.
    pub key: &'static str,
    pub pose: Pose,
    pub rms_px: f64,
    pub verification_rms_px: Option<f64>,
    pub verification_max_mm: Option<f64>,
    pub verification_max_deg: Option<f64>,
    pub from_nominal_mm: Option<f64>,
    pub from_nominal_deg: Option<f64>,
    pub date: Option<String>,
}

/// Where a sensor's calibration lives: its `calibration` path, else
/// `calibration/<name>.json` beside `cell.toml` (the default of `cell calibrate`).
pub fn calibration_path(desc: &CellDescription, sensor: &Sensor) -> PathBuf {
    match &sensor.calibration {
        Some(p) => p.clone(),
        None => desc
            .path
            .parent()
            .unwrap_or(Path::new("."))
            .join("calibration")
            .join(format!("{}.json", sensor.name)),
    }
}

/// Checks the calibration of `sensor`.
pub fn check_sensor(
    desc: &CellDescription,
    sensor: &Sensor,
    limits: &CalibrationLimits,
) -> Result<CalibrationInfo, CalibrationError> {
    let path = calibration_path(desc, sensor);
    let name = sensor.name.clone();
    if !path.exists() {
        return Err(CalibrationError::Missing { sensor: name, path });
    }
    let doc = crate::calibrate::record::read_calibration(&path).map_err(|e| {
        CalibrationError::Unreadable {
            sensor: name.clone(),
            path: path.clone(),
            // the reader's message starts with the path already
            message: format!("{e:#}")
                .trim_start_matches(&format!("{}: ", path.display()))
                .to_string(),
        }
    })?;
    let bad = |field: &str, message: String| CalibrationError::Implausible {
        sensor: name.clone(),
        path: path.clone(),
        field: field.to_string(),
        message,
    };
    let key = match sensor.mount {
        Mount::Flange => "T_flange_camera",
        Mount::World => "T_base_camera",
    };
    let pose_doc = doc.get(key).ok_or_else(|| {
        bad(
            key,
            format!(
                "missing (a {} sensor's calibration holds {key})",
                match sensor.mount {
                    Mount::Flange => "flange-mounted",
                    Mount::World => "world-mounted",
                }
            ),
        )
    })?;
    let pose: Pose = serde_json::from_value(pose_doc.clone())
        .map_err(|e| bad(key, format!("not a pose: {e}")))?;
    let number = |ptr: &str| doc.pointer(ptr).and_then(Value::as_f64);
    let rms_px = number("/residuals/rms_px").ok_or_else(|| {
        bad(
            "residuals.rms_px",
            "missing: the solve's residuals are needed to trust it".into(),
        )
    })?;
    let within = |field: &str, v: f64, max: f64, unit: &str, scale: f64| {
        if v.is_finite() && v >= 0.0 && v <= max {
            Ok(())
        } else {
            Err(bad(
                field,
                format!(
                    "{:.4} {unit} exceeds the limit of {:.4} {unit}: recalibrate",
                    v * scale,
                    max * scale
                ),
            ))
        }
    };
    within("residuals.rms_px", rms_px, limits.max_rms_px, "px", 1.0)?;
    let verification_rms_px = number("/verification/rms_px");
    if let Some(v) = verification_rms_px {
        within("verification.rms_px", v, limits.max_rms_px, "px", 1.0)?;
    }
    let verification_max_mm = number("/verification/max_mm");
    if let Some(v) = verification_max_mm {
        within(
            "verification.max_mm",
            v * 1e-3,
            limits.max_verification_m,
            "mm",
            1e3,
        )?;
    }
    let verification_max_deg = number("/verification/max_deg");
    if let Some(v) = verification_max_deg {
        within(
            "verification.max_deg",
            v.to_radians(),
            limits.max_verification_rad,
            "°",
            1f64.to_degrees(),
        )?;
    }
    let (from_nominal_mm, from_nominal_deg) = match &sensor.pose {
        Some(nominal) => {
            let (m, rad) = nominal.error_to(&pose);
            within(
                key,
                m,
                limits.max_from_nominal_m,
                "mm from the nominal pose",
                1e3,
            )?;
            within(
                key,
                rad,
                limits.max_from_nominal_rad,
                "° from the nominal pose",
                1f64.to_degrees(),
            )?;
            (Some(m * 1e3), Some(rad.to_degrees()))
        }
        None => (None, None),
    };
    Ok(CalibrationInfo {
        sensor: name,
        file: path,
        key,
        pose,
        rms_px,
        verification_rms_px,
        verification_max_mm,
        verification_max_deg,
        from_nominal_mm,
        from_nominal_deg,
        date: doc.get("date").and_then(Value::as_str).map(String::from),
    })
}

/// Checks every sensor of the cell; the calibration document the API shows (per sensor: the
/// info, or the error) and the first error.
pub fn check_all(
    desc: &CellDescription,
    limits: &CalibrationLimits,
) -> (Value, Option<CalibrationError>) {
    let mut doc = serde_json::Map::new();
    let mut first = None;
    for s in &desc.sensors {
        match check_sensor(desc, s, limits) {
            Ok(info) => {
                doc.insert(
                    s.name.clone(),
                    serde_json::to_value(&info).unwrap_or(Value::Null),
                );
            }
            Err(e) => {
                doc.insert(
                    s.name.clone(),
                    serde_json::json!({ "error": e.to_string() }),
                );
                first.get_or_insert(e);
            }
        }
    }
    (Value::Object(doc), first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn cell(dir: &Path) -> CellDescription {
        std::fs::create_dir_all(dir).unwrap();
        // The description loader checks that the URDF exists; its content is not read here.
        std::fs::write(dir.join("robot.urdf"), "<robot name=\"r\"/>").unwrap();
        let text = r#"
[robot]
urdf = "robot.urdf"
base_link = "base_link"
flange_link = "tool0"

[[sensors]]
name = "cam"
kind = "replay"
mount = "flange"
source = "captures"
pose = { translation = [0.0, -0.075, 0.03], rotation = [0, 0, 0, 1] }
"#;
        CellDescription::from_toml_str(text, &dir.join("cell.toml")).unwrap()
    }

    fn write(dir: &Path, doc: &Value) {
        let p = dir.join("calibration").join("cam.json");
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, doc.to_string()).unwrap();
    }

    fn good() -> Value {
        json!({
            "T_flange_camera": { "translation": [0.001, -0.0745, 0.0302], "rotation": [0.0, 0.0, 0.0, 1.0] },
            "residuals": { "rms_px": 0.05 },
            "verification": { "rms_px": 0.06, "max_mm": 0.02, "max_deg": 0.004 },
            "date": "2026-12-17T07:00:00Z",
        })
    }

    #[test]
    fn a_good_calibration_passes_and_every_bad_one_names_file_and_field() {
        let dir = std::env::temp_dir().join(format!("cell-serve-calib-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let desc = cell(&dir);
        let s = &desc.sensors[0];
        let lim = CalibrationLimits::default();

        let e = check_sensor(&desc, s, &lim).unwrap_err().to_string();
        assert!(
            e.contains("no calibration at")
                && e.contains("cam.json")
                && e.contains("cell calibrate"),
            "{e}"
        );

        write(&dir, &good());
        let info = check_sensor(&desc, s, &lim).unwrap();
        assert_eq!(info.key, "T_flange_camera");
        assert!(
            (info.from_nominal_mm.unwrap() - (1e-6f64 + 0.25e-6 + 0.04e-6).sqrt() * 1e3).abs()
                < 1e-9
        );

        let cases: Vec<(Value, &str, &str)> = vec![
            (
                json!({"residuals": {"rms_px": 5.0}}),
                "residuals.rms_px",
                "5.0000 px exceeds",
            ),
            (
                json!({"verification": {"max_mm": 3.0}}),
                "verification.max_mm",
                "3.0000 mm exceeds",
            ),
            (
                json!({"verification": {"max_deg": 1.0}}),
                "verification.max_deg",
                "1.0000 °",
            ),
            (
                json!({"residuals": {"rms_px": f64::NAN}}),
                "residuals.rms_px",
                "missing",
            ),
            (
                json!({"T_flange_camera": {"translation": [0.3, 0.0, 0.0], "rotation": [0, 0, 0, 1]}}),
                "T_flange_camera",
                "from the nominal pose",
            ),
            (
                json!({"T_flange_camera": {"translation": [0.0, 0.0], "rotation": [0, 0, 0, 1]}}),
                "T_flange_camera",
                "not a pose",
            ),
            (
                json!({"T_flange_camera": null}),
                "T_flange_camera",
                "not a pose",
            ),
        ];
        for (patch, field, msg) in cases {
            let mut d = good();
            for (k, v) in patch.as_object().unwrap() {
                match (d.get_mut(k), v) {
                    (Some(Value::Object(o)), Value::Object(p)) => {
                        for (pk, pv) in p {
                            o.insert(pk.clone(), pv.clone());
                        }
                    }
                    _ => {
                        d[k] = v.clone();
                    }
                }
            }
            write(&dir, &d);
            let e = check_sensor(&desc, s, &lim).unwrap_err().to_string();
            assert!(
                e.contains("cam.json") && e.contains(&format!("`{field}`")) && e.contains(msg),
                "{field}: {e}"
            );
        }
        std::fs::write(dir.join("calibration").join("cam.json"), "{ not json").unwrap();
        let e = check_sensor(&desc, s, &lim).unwrap_err().to_string();
        assert!(e.contains("cam.json") && e.contains("sensor `cam`"), "{e}");
        let (doc, first) = check_all(&desc, &lim);
        assert!(first.is_some());
        assert!(doc["cam"]["error"].as_str().unwrap().contains("cam.json"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
