//! Time parameterization speed on the paths of `bench/toppra_compare.py` (6 joints, 10 / 100 /
//! 1000 waypoints of one smooth curve, the same grid of ~1000 segments): the solve (spline, grid,
//! TOPP-RA, between-grid check and refinement) and the 500 Hz sampling.
//!
//! `cargo bench -p programs --bench timing`; toppra's numbers come from the Python script.

use criterion::{criterion_group, criterion_main, Criterion};
use programs::timing::{time_waypoints, JointLimits, TimingOptions};
use std::hint::black_box;

#[derive(serde::Deserialize)]
struct Input {
    waypoints: Vec<Vec<f64>>,
    vmax: Vec<f64>,
    amax: Vec<f64>,
}

fn load(n: usize) -> (Vec<Vec<f64>>, JointLimits) {
    let path = format!(
        "{}/../bench/timing_inputs/path_{n}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{path}: {e} (run bench/toppra_compare.py)"));
    let input: Input = serde_json::from_str(&text).expect("valid input file");
    (
        input.waypoints,
        JointLimits {
            vmax: input.vmax,
            amax: input.amax,
        },
    )
}

fn bench(c: &mut Criterion) {
    let opts = TimingOptions::default();
    for n in [10, 100, 1000] {
        let (w, limits) = load(n);
        let timed = time_waypoints(&w, &limits, &opts).unwrap();
        eprintln!(
            "path_{n}: duration {:.6} s, grid {} points, {} refinements, {} samples",
            timed.duration,
            timed.grid.len(),
            timed.refinements,
            timed.sample_count()
        );
        c.bench_function(&format!("timing/solve/{n}_waypoints"), |b| {
            b.iter(|| time_waypoints(black_box(&w), black_box(&limits), &opts).unwrap())
        });
        c.bench_function(&format!("timing/solve_and_sample/{n}_waypoints"), |b| {
            b.iter(|| {
                time_waypoints(black_box(&w), black_box(&limits), &opts)
                    .unwrap()
                    .sample()
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
