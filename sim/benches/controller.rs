//! Real-time margin of the emulator's 500 Hz loop and the RTDE period jitter a client sees.
//! Plain timing harness: `cargo bench -p sim --bench controller` (or `--profile test`).
//! The collision-monitor cases use the demo cell (`assets/cell/cell.toml`: UR5e on its table,
//! carts, camera post). `CONTROLLER_BENCH_STEPS` (default 20000) and
//! `CONTROLLER_BENCH_SECONDS` (default 5) shorten a smoke run.

use sim::controller::{
    robot_mode, ChainKinematics, CollisionMonitor, ContactMonitor, Controller, ControllerConfig,
    Emulator, EmulatorConfig,
};
use std::net::{IpAddr, Ipv4Addr};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

const CELL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cell/cell.toml");

fn env_or(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn cell_monitor() -> CollisionMonitor {
    let cell = cell_types::cell::CellDescription::load(std::path::Path::new(CELL)).unwrap();
    CollisionMonitor::from_cell(&cell, 2000).unwrap()
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn kin() -> Box<ChainKinematics> {
    Box::new(ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).unwrap())
}

fn step_times(name: &str, script: &str, monitor: Option<Box<dyn ContactMonitor>>) {
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        ..Default::default()
    };
    let mut c = Controller::new(cfg, kin(), monitor);
    c.submit_script(script).unwrap();
    let steps = env_or("CONTROLLER_BENCH_STEPS", 20_000.0) as usize;
    let mut t = Vec::with_capacity(steps);
    for _ in 0..steps {
        let t0 = Instant::now();
        c.step();
        t.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let mean = t.iter().sum::<f64>() / t.len() as f64;
    let (p50, p99, max) = (pct(&mut t, 0.5), pct(&mut t, 0.99), pct(&mut t, 1.0));
    println!(
        "step {name}: mean {mean:.2} us, p50 {p50:.2} us, p99 {p99:.2} us, max {max:.2} us; margin at p99 {:.1}% of the 2 ms period",
        100.0 * (1.0 - p99 / 2000.0)
    );
    if !c.messages.is_empty() {
        println!("  (controller messages: {:?})", c.messages.back());
    }
}

/// The collision monitor alone: a full check and a call with the swept bound, along a movej
/// path of the demo cell at 500 Hz.
fn monitor_times() {
    let m = cell_monitor();
    let steps = env_or("CONTROLLER_BENCH_STEPS", 20_000.0) as usize;
    let a = [1.0, -1.2, 1.2, -1.5, -1.5, 0.0];
    let b = [-1.0, -1.8, 1.8, -1.5, -1.5, 0.0];
    let q_at = |i: usize| {
        // back and forth at about 1 rad/s on the leading joint
        let s = ((i as f64 * 0.002 / 2.0) * std::f64::consts::PI).sin() * 0.5 + 0.5;
        let mut q = [0.0; 6];
        for k in 0..6 {
            q[k] = a[k] + s * (b[k] - a[k]);
        }
        q
    };
    let (mut full, mut swept) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for i in 0..steps {
        let q = q_at(i);
        let t0 = Instant::now();
        let _ = m.contacts_exact(&q);
        full.push(t0.elapsed().as_secs_f64() * 1e6);
        let t0 = Instant::now();
        let _ = m.contacts(&q);
        swept.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let (n_full, calls) = m.check_counts();
    let f = (
        pct(&mut full, 0.5),
        pct(&mut full, 0.99),
        pct(&mut full, 1.0),
    );
    let s = (
        pct(&mut swept, 0.5),
        pct(&mut swept, 0.99),
        pct(&mut swept, 1.0),
    );
    println!(
        "collision monitor (demo cell): full check p50 {:.1} us, p99 {:.1} us, max {:.1} us; with swept bound p50 {:.1} us, p99 {:.1} us, max {:.1} us; full checks {n_full} of {calls} calls",
        f.0, f.1, f.2, s.0, s.1, s.2
    );
}

async fn send(s: &mut TcpStream, t: u8, payload: &[u8]) {
    let mut b = ((payload.len() + 3) as u16).to_be_bytes().to_vec();
    b.push(t);
    b.extend_from_slice(payload);
    s.write_all(&b).await.unwrap();
}

async fn recv(s: &mut TcpStream) -> (u8, Vec<u8>) {
    let mut h = [0u8; 3];
    s.read_exact(&mut h).await.unwrap();
    let mut p = vec![0u8; u16::from_be_bytes([h[0], h[1]]) as usize - 3];
    s.read_exact(&mut p).await.unwrap();
    (h[2], p)
}

async fn client_jitter(seconds: f64) {
    let mut cfg = EmulatorConfig::ephemeral(IpAddr::V4(Ipv4Addr::new(127, 0, 0, 91)));
    cfg.controller.start_mode = robot_mode::RUNNING;
    let monitor: Box<dyn ContactMonitor> = Box::new(cell_monitor());
    let h = Emulator::start(cfg, kin(), Some(monitor)).await.unwrap();
    h.submit_script("def p():\n  while True:\n    movej([1, -1.2, 1.2, -1.5, -1.5, 0], a=2, v=1)\n    movej([-1, -1.8, 1.8, -1.5, -1.5, 0], a=2, v=1)\n  end\nend\n");
    let mut s = TcpStream::connect(h.rtde_addr).await.unwrap();
    s.set_nodelay(true).unwrap();
    send(&mut s, b'V', &2u16.to_be_bytes()).await;
    recv(&mut s).await;
    let mut o = 500.0f64.to_be_bytes().to_vec();
    o.extend_from_slice(
        b"timestamp,actual_q,actual_qd,robot_mode,safety_status_bits,runtime_state",
    );
    send(&mut s, b'O', &o).await;
    recv(&mut s).await;
    send(&mut s, b'S', &[]).await;
    while recv(&mut s).await.0 != b'S' {}
    let mut gaps = Vec::new();
    let t0 = Instant::now();
    let mut last = Instant::now();
    while t0.elapsed() < Duration::from_secs_f64(seconds) {
        if recv(&mut s).await.0 != b'U' {
            continue;
        }
        let now = Instant::now();
        gaps.push((now - last).as_secs_f64() * 1e3);
        last = now;
    }
    gaps.remove(0);
    let n = gaps.len();
    let rate = n as f64 / gaps.iter().sum::<f64>() * 1e3;
    let (p50, p99, max) = (
        pct(&mut gaps, 0.5),
        pct(&mut gaps, 0.99),
        pct(&mut gaps, 1.0),
    );
    let mut busy = h.loop_stats().busy;
    let (b50, b99, bmax) = if busy.is_empty() {
        (f64::NAN, f64::NAN, f64::NAN)
    } else {
        (
            pct(&mut busy, 0.5) * 1e6,
            pct(&mut busy, 0.99) * 1e6,
            pct(&mut busy, 1.0) * 1e6,
        )
    };
    println!("rtde client over {seconds} s (collision monitor on, demo cell): {n} packages, {rate:.2} Hz; inter-arrival p50 {p50:.3} ms, p99 {p99:.3} ms, max {max:.3} ms; 500 Hz loop busy per cycle p50 {b50:.1} us, p99 {b99:.1} us, max {bmax:.1} us (margin at p99 {:.1}% of 2 ms); late cycles {}", 100.0 * (1.0 - b99 / 2000.0), h.loop_stats().late_cycles);
    h.shutdown();
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    step_times(
        "idle",
        "def p():\n  while True:\n    sync()\n  end\nend\n",
        None,
    );
    let movej = "def p():\n  while True:\n    movej([1, -1.2, 1.2, -1.5, -1.5, 0], a=2, v=1)\n    movej([-1, -1.8, 1.8, -1.5, -1.5, 0], a=2, v=1)\n  end\nend\n";
    step_times("movej", movej, None);
    step_times(
        "movej + collision monitor (demo cell)",
        movej,
        Some(Box::new(cell_monitor())),
    );
    step_times("blended movel r=0.05 + collision monitor", "def p():\n  x = get_actual_tcp_pose()\n  while True:\n    movel(pose_trans(x, p[0.1, 0, 0, 0, 0, 0]), a=1, v=0.25, r=0.05)\n    movel(pose_trans(x, p[0.1, 0.1, 0, 0, 0, 0]), a=1, v=0.25, r=0.05)\n    movel(x, a=1, v=0.25, r=0.05)\n  end\nend\n", Some(Box::new(cell_monitor())));
    monitor_times();
    step_times("movel", "def p():\n  x = get_actual_tcp_pose()\n  while True:\n    movel(pose_trans(x, p[0.1, 0, 0, 0, 0, 0]), a=1, v=0.25)\n    movel(x, a=1, v=0.25)\n  end\nend\n", None);
    step_times("servoj", "def p():\n  q = get_actual_joint_positions()\n  i = 0\n  while True:\n    i = i + 1\n    q[0] = sin(i * 0.002)\n    servoj(q, t=0.002, lookahead_time=0.05, gain=500)\n  end\nend\n", None);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(client_jitter(env_or("CONTROLLER_BENCH_SECONDS", 5.0)));
}
