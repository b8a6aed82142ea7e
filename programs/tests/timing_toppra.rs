//! Same paths, grid and limits as toppra (PyPI) in `bench/toppra_compare.py`: the duration must
//! be within 1 % of toppra's, and the sampled limits must hold (toppra's own output does not).

use programs::timing::{time_waypoints, JointLimits, TimingOptions};

#[derive(serde::Deserialize)]
struct Input {
    waypoints: Vec<Vec<f64>>,
    vmax: Vec<f64>,
    amax: Vec<f64>,
}

#[derive(serde::Deserialize)]
struct Entry {
    file: String,
    grid_points: usize,
    duration: f64,
}

#[derive(serde::Deserialize)]
struct Results {
    grid_segments: usize,
    paths: Vec<Entry>,
}

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/timing_inputs");

#[test]
fn duration_within_one_percent_of_toppra() {
    let results: Results = serde_json::from_str(
        &std::fs::read_to_string(format!("{DIR}/toppra_results.json")).unwrap(),
    )
    .unwrap();
    assert!(!results.paths.is_empty());
    for e in &results.paths {
        let input: Input =
            serde_json::from_str(&std::fs::read_to_string(format!("{DIR}/{}", e.file)).unwrap())
                .unwrap();
        let limits = JointLimits {
            vmax: input.vmax,
            amax: input.amax,
        };
        let opts = TimingOptions {
            grid_segments: results.grid_segments,
            ..Default::default()
        };
        let timed = time_waypoints(&input.waypoints, &limits, &opts).unwrap();
        // Same grid as toppra, plus bisections where a limit was exceeded between grid points.
        assert!(
            timed.grid.len() >= e.grid_points,
            "{}: grid smaller than toppra's",
            e.file
        );
        let rel = (timed.duration - e.duration) / e.duration;
        eprintln!(
            "{}: ours {:.6} s (grid {}), toppra {:.6} s (grid {}), {:+.4} %",
            e.file,
            timed.duration,
            timed.grid.len(),
            e.duration,
            e.grid_points,
            100.0 * rel
        );
        assert!(
            rel.abs() < 0.01,
            "{}: {} s vs toppra {} s",
            e.file,
            timed.duration,
            e.duration
        );
        let s = timed.sample();
        let n = s.q.len();
        for k in 1..n - 1 {
            for j in 0..limits.vmax.len() {
                let v = (s.q[k + 1][j] - s.q[k][j]) / s.dt;
                let a = (s.q[k + 1][j] - 2.0 * s.q[k][j] + s.q[k - 1][j]) / (s.dt * s.dt);
                assert!(
                    v.abs() <= 1.0005 * limits.vmax[j],
                    "{}: sample {k} joint {j} v={v}",
                    e.file
                );
                assert!(
                    a.abs() <= 1.0005 * limits.amax[j],
                    "{}: sample {k} joint {j} a={a}",
                    e.file
                );
            }
        }
    }
}
