//! `cell program time PATH.json`: time-parameterize a joint path under limits.
//!
//! Input: `{ "waypoints": [[q…], …], "vmax": […], "amax": […] }` (rad, rad/s, rad/s²), optional
//! `"dt"` (s, default 0.002) and `"grid_segments"` (default 1000). The path is the natural cubic
//! spline through the waypoints (chord-length knots), starting and ending at rest; see
//! `programs::timing`. Output (`--json`): `{ "duration": s, "samples": { "dt", "q", "qd", "qdd" },
//! "grid_points", "merged_duplicates", "max_velocity_ratio", "max_acceleration_ratio" }`, the first
//! sample at the first waypoint and the last one exactly at the last waypoint.

use anyhow::Context;
use programs::timing::{time_waypoints, JointLimits, TimingOptions};
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct TimeArgs {
    /// JSON file with "waypoints", "vmax", "amax" (optional "dt", "grid_segments").
    pub path: PathBuf,
}

/// The parsed input file.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeInput {
    pub waypoints: Vec<Vec<f64>>,
    pub limits: JointLimits,
    pub options: TimingOptions,
}

fn number(v: &Value, field: &str) -> anyhow::Result<f64> {
    v.as_f64()
        .with_context(|| format!("{field}: expected a number, got {}", short(v)))
}

fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 40 {
        format!(
            "{}…",
            &s[..s.char_indices().nth(40).map_or(s.len(), |(i, _)| i)]
        )
    } else {
        s
    }
}

fn numbers(v: &Value, field: &str) -> anyhow::Result<Vec<f64>> {
    let arr = v
        .as_array()
        .with_context(|| format!("{field}: expected an array of numbers, got {}", short(v)))?;
    arr.iter()
        .enumerate()
        .map(|(i, x)| number(x, &format!("{field}[{i}]")))
        .collect()
}

/// Parse the input document; every error names the field (and index) that is wrong.
pub fn parse_input(text: &str) -> anyhow::Result<TimeInput> {
    let doc: Value = serde_json::from_str(text).context("not valid JSON")?;
    let obj = doc
        .as_object()
        .context("expected a JSON object with \"waypoints\", \"vmax\", \"amax\"")?;
    for key in obj.keys() {
        if !["waypoints", "vmax", "amax", "dt", "grid_segments"].contains(&key.as_str()) {
            anyhow::bail!(
                "{key}: unknown field (expected waypoints, vmax, amax, dt, grid_segments)"
            );
        }
    }
    let get = |k: &str| obj.get(k).with_context(|| format!("{k}: missing field"));
    let wv = get("waypoints")?;
    let rows = wv.as_array().with_context(|| {
        format!(
            "waypoints: expected an array of joint arrays, got {}",
            short(wv)
        )
    })?;
    let waypoints = rows
        .iter()
        .enumerate()
        .map(|(i, r)| numbers(r, &format!("waypoints[{i}]")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let limits = JointLimits {
        vmax: numbers(get("vmax")?, "vmax")?,
        amax: numbers(get("amax")?, "amax")?,
    };
    let mut options = TimingOptions::default();
    if let Some(v) = obj.get("dt") {
        options.dt = number(v, "dt")?;
    }
    if let Some(v) = obj.get("grid_segments") {
        let n = v.as_u64().filter(|n| *n >= 1 && *n <= 10_000_000);
        options.grid_segments = n.with_context(|| {
            format!(
                "grid_segments: expected an integer in 1..=10000000, got {}",
                short(v)
            )
        })? as usize;
    }
    Ok(TimeInput {
        waypoints,
        limits,
        options,
    })
}

/// Time the path in the file: the JSON document that `--json` prints.
pub fn time_file(path: &Path) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let input = parse_input(&text).with_context(|| format!("{}", path.display()))?;
    let timed = time_waypoints(&input.waypoints, &input.limits, &input.options)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let samples = timed.sample();
    Ok(serde_json::json!({
        "duration": timed.duration,
        "samples": { "dt": samples.dt, "q": samples.q, "qd": samples.qd, "qdd": samples.qdd },
        "grid_points": timed.grid.len(),
        "merged_duplicates": timed.path.merged_duplicates(),
        "max_velocity_ratio": timed.max_velocity_ratio,
        "max_acceleration_ratio": timed.max_acceleration_ratio,
    }))
}

pub fn run(args: &TimeArgs, json: bool) -> anyhow::Result<()> {
    let doc = time_file(&args.path)?;
    crate::cli::emit(json, &doc, || {
        let n = doc["samples"]["q"].as_array().map_or(0, |a| a.len());
        format!(
            "duration: {:.3} s\nsamples: {n} at dt = {} s (first at the start, last at the end)\n\
             grid points: {}, merged duplicate waypoints: {}\n\
             peak velocity / limit: {:.4}, peak acceleration / limit: {:.4}",
            doc["duration"].as_f64().unwrap_or(f64::NAN),
            doc["samples"]["dt"],
            doc["grid_points"],
            doc["merged_duplicates"],
            doc["max_velocity_ratio"].as_f64().unwrap_or(f64::NAN),
            doc["max_acceleration_ratio"].as_f64().unwrap_or(f64::NAN),
        )
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_errors_name_the_field() {
        let cases = [
            (r#"{"vmax":[1],"amax":[1]}"#, "waypoints: missing field"),
            (
                r#"{"waypoints":[[0],[1]],"amax":[1]}"#,
                "vmax: missing field",
            ),
            (
                r#"{"waypoints":[[0],["x"]],"vmax":[1],"amax":[1]}"#,
                "waypoints[1][0]",
            ),
            (
                r#"{"waypoints":[[0],5],"vmax":[1],"amax":[1]}"#,
                "waypoints[1]",
            ),
            (
                r#"{"waypoints":[[0],[1]],"vmax":1,"amax":[1]}"#,
                "vmax: expected an array",
            ),
            (
                r#"{"waypoints":[[0],[1]],"vmax":[1],"amax":[null]}"#,
                "amax[0]",
            ),
            (
                r#"{"waypoints":[[0],[1]],"vmax":[1],"amax":[1],"speed":2}"#,
                "speed: unknown field",
            ),
            (
                r#"{"waypoints":[[0],[1]],"vmax":[1],"amax":[1],"grid_segments":0}"#,
                "grid_segments",
            ),
            (r#"[1,2]"#, "expected a JSON object"),
            ("{\"waypoints\": [[0], [NaN]]}", "not valid JSON"),
        ];
        for (text, want) in cases {
            let e = format!("{:#}", parse_input(text).unwrap_err());
            assert!(e.contains(want), "{text}: got '{e}', want '{want}'");
        }
    }

    #[test]
    fn parses_a_valid_document() {
        let t = parse_input(r#"{"waypoints":[[0,1],[1,2]],"vmax":[1,2],"amax":[3,4],"dt":0.004}"#)
            .unwrap();
        assert_eq!(t.waypoints, vec![vec![0.0, 1.0], vec![1.0, 2.0]]);
        assert_eq!(t.limits.amax, vec![3.0, 4.0]);
        assert_eq!(t.options.dt, 0.004);
    }
}
