//! Robot-state streams on the script ports, decoded against the published layouts
//! (`sim::controller::client_interface`): primary/secondary version message and 10 Hz robot
//! state, real-time 500 Hz fixed layout, and the read-only ports.

// Joint loops index several arrays in step.
#![allow(clippy::needless_range_loop)]

use sim::controller::{robot_mode, ChainKinematics, Emulator, EmulatorConfig, EmulatorHandle};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::{Duration, Instant};
use tokio::io::AsyncReadExt;
use tokio::net::TcpStream;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);
const Q0: [f64; 6] = [0.25, -1.4, 1.3, -1.2, -1.5, 0.75];

async fn start(last_octet: u8) -> EmulatorHandle {
    let mut cfg = EmulatorConfig::ephemeral(IpAddr::V4(Ipv4Addr::new(127, 0, 0, last_octet)));
    cfg.controller.start_mode = robot_mode::RUNNING;
    cfg.controller.initial_q = Q0;
    let kin = ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).unwrap();
    Emulator::start(cfg, Box::new(kin), None)
        .await
        .expect("start")
}

/// One primary-interface message: (type, whole message).
async fn read_primary(s: &mut TcpStream) -> (u8, Vec<u8>) {
    let mut len = [0u8; 4];
    s.read_exact(&mut len).await.unwrap();
    let n = i32::from_be_bytes(len) as usize;
    assert!((5..100_000).contains(&n), "length {n}");
    let mut m = vec![0u8; n];
    m[..4].copy_from_slice(&len);
    s.read_exact(&mut m[4..]).await.unwrap();
    (m[4], m)
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_be_bytes(b[at..at + 8].try_into().unwrap())
}

/// Sub-packages of a robot-state message: (type, payload after the 5-byte header).
fn sub_packages(m: &[u8]) -> Vec<(u8, &[u8])> {
    let mut at = 5;
    let mut out = Vec::new();
    while at < m.len() {
        let len = i32::from_be_bytes(m[at..at + 4].try_into().unwrap()) as usize;
        assert!(len >= 5 && at + len <= m.len(), "sub-package length {len}");
        out.push((m[at + 4], &m[at + 5..at + len]));
        at += len;
    }
    assert_eq!(at, m.len(), "sub-packages fill the message");
    out
}

async fn check_secondary(addr: SocketAddr, h: &EmulatorHandle) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    // version message first: type 20, robot message type 3
    let (t, m) = read_primary(&mut s).await;
    assert_eq!(t, 20);
    assert_eq!(m[4 + 1 + 8 + 1], 3, "robot message type VERSION");
    let name_len = m[15] as usize;
    assert_eq!(&m[16..16 + name_len], b"URControl");
    assert_eq!(m[16 + name_len], 5, "major version");
    // robot state: sub-packages 0-8 with their published lengths
    let (t, m) = read_primary(&mut s).await;
    assert_eq!(t, 16);
    let subs = sub_packages(&m);
    let lens: Vec<(u8, usize)> = subs.iter().map(|(t, p)| (*t, p.len() + 5)).collect();
    assert_eq!(
        lens,
        vec![
            (0, 47),
            (1, 251),
            (2, 37),
            (3, 75),
            (4, 101),
            (5, 225),
            (6, 445),
            (7, 61),
            (8, 9)
        ]
    );
    let st = h.state();
    // robot mode data: power on, program not running, robot mode RUNNING
    let rm = subs[0].1;
    assert_eq!(rm[10], 1, "power on");
    assert_eq!(rm[13], 0, "program not running");
    assert_eq!(rm[15] as i32, robot_mode::RUNNING);
    // joint data: 41 bytes per joint, q_actual first
    let jd = subs[1].1;
    for k in 0..6 {
        assert_eq!(f64_at(jd, 41 * k), st.actual_q[k], "joint {k}");
        assert_eq!(f64_at(jd, 41 * k), Q0[k]);
        assert_eq!(jd[41 * k + 40], 253, "joint mode running");
    }
    // cartesian info: TCP pose
    let ci = subs[4].1;
    for k in 0..6 {
        assert!((f64_at(ci, 8 * k) - st.actual_tcp_pose[k]).abs() < 1e-12);
    }
    // rate: 10 Hz
    let t0 = Instant::now();
    let mut n = 0;
    while t0.elapsed() < Duration::from_secs(2) {
        let (t, _) = read_primary(&mut s).await;
        assert_eq!(t, 16);
        n += 1;
    }
    let hz = n as f64 / t0.elapsed().as_secs_f64();
    assert!((8.0..=12.5).contains(&hz), "secondary rate {hz} Hz");
}

async fn check_realtime(addr: SocketAddr, h: &EmulatorHandle) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let mut m = vec![0u8; 1220];
    s.read_exact(&mut m).await.unwrap();
    assert_eq!(i32::from_be_bytes(m[..4].try_into().unwrap()), 1220);
    let d = |m: &[u8], i: usize| f64_at(m, 4 + 8 * i);
    let st = h.state();
    for k in 0..6 {
        assert_eq!(d(&m, 31 + k), Q0[k], "q actual {k}");
        assert_eq!(d(&m, 1 + k), st.target_q[k], "q target {k}");
        assert!((d(&m, 55 + k) - st.actual_tcp_pose[k]).abs() < 1e-12);
    }
    assert_eq!(d(&m, 94), robot_mode::RUNNING as f64);
    assert_eq!(d(&m, 101), 1.0, "safety mode NORMAL");
    // rate: 500 Hz from the controller time stamps and the wall clock
    let t_first = d(&m, 0);
    let t0 = Instant::now();
    let mut n = 0;
    let mut t_last = t_first;
    while t0.elapsed() < Duration::from_secs(2) {
        s.read_exact(&mut m).await.unwrap();
        assert_eq!(i32::from_be_bytes(m[..4].try_into().unwrap()), 1220);
        let t = d(&m, 0);
        assert!(t > t_last, "time stamps increase");
        t_last = t;
        n += 1;
    }
    let hz = n as f64 / t0.elapsed().as_secs_f64();
    assert!(hz > 450.0 && hz < 550.0, "real-time rate {hz} Hz");
    // one message per 2 ms control cycle (none skipped while the client keeps up)
    let cycles = ((t_last - t_first) / 0.002).round() as i64;
    assert!(
        (cycles - n as i64).abs() <= n as i64 / 50,
        "{cycles} cycles, {n} messages"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn secondary_port_streams_version_then_robot_state_at_10_hz() {
    let h = start(171).await;
    check_secondary(h.script_addrs[1], &h).await;
    h.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn realtime_port_streams_the_fixed_layout_at_500_hz() {
    let h = start(172).await;
    check_realtime(h.script_addrs[2], &h).await;
    h.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn read_only_ports_stream_the_same_and_ignore_scripts() {
    let h = start(173).await;
    // a script sent to the read-only real-time port does not run
    let mut s = TcpStream::connect(h.read_only_addrs[2]).await.unwrap();
    tokio::io::AsyncWriteExt::write_all(&mut s, b"movej([0, -1.5, 1.5, -1.5, -1.5, 0])\n")
        .await
        .unwrap();
    check_realtime(h.read_only_addrs[2], &h).await;
    check_secondary(h.read_only_addrs[0], &h).await;
    assert_eq!(h.state().actual_q, Q0, "script on a read-only port ran");
    drop(s);
    h.shutdown();
}
