//! The calibration file: written as JSON (or TOML when the path ends in `.toml`), and never
//! replacing an existing calibration that verified better unless forced.
//!
//! The comparison uses the held-back views' reprojection RMS (`verification.rms_px`), falling
//! back to the solve's own `residuals.rms_px` when a file has no held-back views.

use anyhow::{bail, Context};
use serde_json::Value;
use std::path::Path;

/// What [`write_calibration`] did.
#[derive(Clone, Debug, PartialEq)]
pub enum WriteOutcome {
    /// No calibration existed.
    Written,
    /// The old calibration (its quality in px) was replaced.
    Replaced { old_px: f64 },
}

/// Quality of a calibration document: lower is better (px).
pub fn quality_px(doc: &Value) -> Option<f64> {
    doc.pointer("/verification/rms_px")
        .and_then(Value::as_f64)
        .or_else(|| doc.pointer("/residuals/rms_px").and_then(Value::as_f64))
        .filter(|v| v.is_finite())
}

fn is_toml(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
}

/// Read a calibration file.
pub fn read_calibration(path: &Path) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if is_toml(path) {
        let t: toml::Value =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        serde_json::to_value(t).with_context(|| format!("{}: not a calibration", path.display()))
    } else {
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }
}

/// Write `doc` to `path` unless an existing calibration there is better and `force` is false.
/// A file that cannot be read as a calibration counts as absent only with `force`.
pub fn write_calibration(path: &Path, doc: &Value, force: bool) -> anyhow::Result<WriteOutcome> {
    let new_px = quality_px(doc).context("the new calibration has no residuals")?;
    let mut outcome = WriteOutcome::Written;
    if path.exists() {
        match read_calibration(path).map(|d| quality_px(&d)) {
            Ok(Some(old_px)) => {
                if new_px > old_px && !force {
                    bail!(
                        "{}: the existing calibration verified at {old_px:.4} px, the new one at {new_px:.4} px (worse); not replaced (use --force to replace it)",
                        path.display()
                    );
                }
                outcome = WriteOutcome::Replaced { old_px };
            }
            Ok(None) | Err(_) if !force => bail!(
                "{}: exists but holds no readable calibration quality; not replaced (use --force)",
                path.display()
            ),
            _ => outcome = WriteOutcome::Replaced { old_px: f64::NAN },
        }
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    let text = if is_toml(path) {
        let v = json_to_toml(doc);
        toml::to_string_pretty(&v).context("calibration as TOML")?
    } else {
        serde_json::to_string_pretty(doc).context("calibration as JSON")?
    };
    // Write beside and rename, so that a crash never leaves half a calibration.
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, text).with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(outcome)
}

/// JSON to TOML, dropping nulls (TOML has none).
fn json_to_toml(v: &Value) -> toml::Value {
    match v {
        Value::Null => toml::Value::String(String::new()),
        Value::Bool(b) => toml::Value::Boolean(*b),
        Value::Number(n) => n
            .as_i64()
            .map(toml::Value::Integer)
            .unwrap_or_else(|| toml::Value::Float(n.as_f64().unwrap_or(f64::NAN))),
        Value::String(s) => toml::Value::String(s.clone()),
        Value::Array(a) => toml::Value::Array(
            a.iter()
                .filter(|x| !x.is_null())
                .map(json_to_toml)
                .collect(),
        ),
        Value::Object(o) => toml::Value::Table(
            o.iter()
                .filter(|(_, x)| !x.is_null())
                .map(|(k, x)| (k.clone(), json_to_toml(x)))
                .collect(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_worse_calibration_does_not_replace_a_better_one_without_force() {
        let dir = std::env::temp_dir().join(format!("cell-calib-record-{}", std::process::id()));
        for name in ["c.json", "c.toml"] {
            let p = dir.join(name);
            let _ = std::fs::remove_file(&p);
            let good = json!({ "verification": { "rms_px": 0.1, "views": [] }, "method": "x" });
            let bad = json!({ "verification": { "rms_px": 0.3, "views": [] }, "method": "y" });
            assert_eq!(
                write_calibration(&p, &good, false).unwrap(),
                WriteOutcome::Written
            );
            let e = write_calibration(&p, &bad, false).unwrap_err().to_string();
            assert!(e.contains("0.1000 px") && e.contains("--force"), "{e}");
            assert_eq!(quality_px(&read_calibration(&p).unwrap()), Some(0.1));
            assert_eq!(
                write_calibration(&p, &bad, true).unwrap(),
                WriteOutcome::Replaced { old_px: 0.1 }
            );
            assert_eq!(quality_px(&read_calibration(&p).unwrap()), Some(0.3));
            // A better one replaces without force.
            assert!(write_calibration(&p, &good, false).is_ok());
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
