//! Benchmark of issue 5: a servo stream at 500 Hz on loopback for `UR_BENCH_SECONDS` (default
//! 60) against the in-process fake cell (fake RTDE server + model of the control program).
//! Prints period error p50/p99/max, late and missed cycles, underruns and the setpoint →
//! acknowledge latency, then the latency of discrete commands (`set_digital_out`) as one JSON
//! document on stdout.
//!
//! `cargo bench -p drivers --bench ur_servo_stream`

#[path = "../tests/ur_support/mod.rs"]
mod ur_support;

use drivers::ur::control::{ControlConfig, ServoParams, UrControl};
use drivers::ur::stream::{stream_trajectory, JointTrajectory, Stats, StreamOptions};
use std::time::Duration;

fn main() {
    let seconds: f64 = std::env::var("UR_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    // UR_BENCH_REALTIME=0 streams at normal priority, for the comparison with SCHED_FIFO.
    let realtime = std::env::var("UR_BENCH_REALTIME").map_or(true, |v| v != "0");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let cell = ur_support::fake_cell("127.0.0.71", Default::default()).await;
        let mut c = ControlConfig::new("unused");
        c.rtde.addr = cell.rtde.addr.clone();
        c.script_addr = cell.script_addr.clone();
        let ctl = UrControl::connect(c).await.expect("connect");
        ctl.start_program().await.expect("start program");
        let q0 = ctl.status().actual_q;
        let dt = 0.002;
        let n = (seconds / dt).round() as usize + 1;
        let q = (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                let s = 0.3 * (2.0 * std::f64::consts::PI * t / 10.0).sin();
                std::array::from_fn(|k| q0[k] + if k < 3 { s } else { 0.0 })
            })
            .collect();
        let traj = JointTrajectory::new(dt, q).expect("trajectory");
        let servo = ctl.servo(ServoParams::default()).await.expect("servo");
        let opts = StreamOptions {
            realtime_priority: realtime.then_some(80),
            ..Default::default()
        };
        let (servo, rep) = stream_trajectory(servo, traj, opts).await;
        let rep = match rep {
            Ok(r) => r,
            Err((_, r)) => r,
        };
        let _ = servo.stop(2.0).await;
        // discrete commands: write → acknowledgement seen over RTDE
        tokio::time::sleep(Duration::from_millis(100)).await;
        let _ = ctl.reset().await;
        let mut lat = Vec::new();
        for i in 0..500 {
            match ctl.set_digital_out((i % 8) as u8, i % 2 == 0).await {
                Ok(m) => lat.push(m.ack_latency.as_secs_f64() * 1e6),
                Err(e) => eprintln!("command {i}: {e}"),
            }
        }
        let cmd = Stats::of(&mut lat);
        let cmd_cycles = Stats {
            p50: cmd.p50 / 2000.0,
            p99: cmd.p99 / 2000.0,
            max: cmd.max / 2000.0,
            mean: cmd.mean / 2000.0,
            count: cmd.count,
        };
        let out = serde_json::json!({
            "seconds": seconds,
            "stream": rep,
            "command_ack_latency_us": cmd,
            "command_ack_latency_cycles": cmd_cycles,
        });
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
    });
}
