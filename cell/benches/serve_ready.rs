//! `cell serve` to READY against the simulated cell (target ≤ 2 s): the in-process simulated
//! cell is started, then the service validates the description, opens the journal, runs the
//! dashboard startup (power on, brake release), connects RTDE, sends the control program,
//! builds the sensors, checks the calibration and starts the API: the time from
//! `Service::start_sim` to READY, over `SERVE_BENCH_RUNS` (default 10) fresh starts.
//!
//! `cargo bench -p cell --bench serve_ready --profile test` (no peer: nothing else starts this
//! cell).

#[path = "../../tests/src/serve.rs"]
mod serve_support;

use cell::serve::{ServeConfig, Service};
use std::time::{Duration, Instant};

fn main() {
    let runs: usize = std::env::var("SERVE_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let dir = serve_support::scratch("bench-serve-ready");
    let cell = serve_support::demo_cell_in(&dir, |t| t);
    serve_support::write_truth_calibration(&cell, None, 0.05);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let mut ready = Vec::new();
    let mut wall = Vec::new();
    for i in 0..runs {
        let mut cfg = ServeConfig::new(cell.clone(), "bench".into());
        cfg.api_bind = "127.0.0.1:0".parse().unwrap();
        cfg.journal = dir.join(format!("journal-{i}/jobs.jsonl"));
        let (r, w) = rt.block_on(async {
            let t0 = Instant::now();
            let s = Service::start_sim(cfg, None).await.expect("serve starts");
            let w = t0.elapsed();
            let r = s
                .ready_after()
                .unwrap_or_else(|| panic!("not READY: {}", s.not_ready().unwrap_or_default()));
            s.shutdown("bench").await;
            (r, w)
        });
        ready.push(r);
        wall.push(w);
    }
    let stats = |v: &mut Vec<Duration>| {
        v.sort();
        (v[v.len() / 2], v[v.len() - 1])
    };
    let (p50, max) = stats(&mut ready);
    let (wp50, wmax) = stats(&mut wall);
    println!(
        "serve to READY over {runs} starts: p50 {:.3} s, max {:.3} s (service only); with the simulated cell's start p50 {:.3} s, max {:.3} s; target <= 2 s: {}",
        p50.as_secs_f64(),
        max.as_secs_f64(),
        wp50.as_secs_f64(),
        wmax.as_secs_f64(),
        if wmax <= Duration::from_secs(2) { "met" } else { "NOT met" }
    );
    let _ = std::fs::remove_dir_all(&dir);
}
