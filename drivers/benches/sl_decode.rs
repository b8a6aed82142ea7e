//! Benchmark of issue 10: decode + triangulate one 1920×1200 structured-light sequence
//! (Gray code + 8-step phase shift, 12-bit images) into an ordered cloud. Target ≤ 500 ms on
//! the 2-core machine. The images are synthesised from a tilted plane seen by the camera (every
//! pixel lit, so every pixel does the full decode), with deterministic noise.
//!
//! `cargo bench -p drivers --bench sl_decode` → one JSON document on stdout.

use cell_types::Intrinsics;
use drivers::sensor::structured_light::{
    decode, DecodeOptions, PatternSequence, ProjectorModel, Triangulator,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::time::Instant;

fn main() {
    let (w, h) = (1920u32, 1200u32);
    let iters: usize = std::env::var("SL_BENCH_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let cam = Intrinsics::pinhole(1750.0, 1750.0, 959.5, 599.5);
    let seq = PatternSequence::new(1920, 1080, 16, 8).unwrap();
    let model = ProjectorModel {
        projector: Intrinsics::pinhole(1800.0, 1800.0, 959.5, 539.5),
        t_camera_projector: Isometry3::from_parts(
            Translation3::new(0.15, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, -(0.15f64 / 0.7).atan(), 0.0),
        ),
    };
    // Plane z = 0.7 + 0.1·x (camera frame): intersect each pixel ray, project into the projector.
    let t_pc = model.t_camera_projector.inverse();
    let cols: Vec<f64> = (0..(w * h) as usize)
        .map(|i| {
            let (x, y) = (
                ((i % w as usize) as f64 - cam.cx) / cam.fx,
                ((i / w as usize) as f64 - cam.cy) / cam.fy,
            );
            let z = 0.7 / (1.0 - 0.1 * x);
            let q = t_pc * Point3::from(Vector3::new(x * z, y * z, z));
            model.projector.fx * q.x / q.z + model.projector.cx
        })
        .collect();
    let mut state = 0x1234_5678u64;
    let images: Vec<Vec<u16>> = (0..seq.len())
        .map(|k| {
            cols.iter()
                .map(|&u| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let noise = ((state >> 40) as f64 / (1u64 << 24) as f64 - 0.5) * 8.0;
                    (100.0 + 1500.0 * seq.intensity(k, u) + noise).round() as u16
                })
                .collect()
        })
        .collect();
    let views: Vec<&[u16]> = images.iter().map(|v| v.as_slice()).collect();
    let opts = DecodeOptions::for_bit_depth(12);
    let tri = Triangulator::new(&cam, w, h, model).unwrap();
    let mut times = Vec::with_capacity(iters);
    let mut valid = 0;
    for _ in 0..iters {
        let t0 = Instant::now();
        let d = decode(&seq, w, h, &views, &opts).unwrap();
        let cloud = tri.cloud(&d, "camera").unwrap();
        times.push(t0.elapsed().as_secs_f64());
        valid = cloud.valid_count();
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "{}",
        serde_json::json!({
            "benchmark": "structured-light decode + triangulate",
            "width": w, "height": h, "frames": seq.len(),
            "threads": rayon::current_num_threads(),
            "iterations": iters,
            "median_ms": times[iters / 2] * 1e3,
            "min_ms": times[0] * 1e3,
            "max_ms": times[iters - 1] * 1e3,
            "valid_pixels": valid,
            "target_ms": 500.0,
        })
    );
}
