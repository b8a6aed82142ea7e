//! RTDE streaming at 500 Hz, measured by a client over 10 s: mean rate within ±0.5 %.

use sim::controller::{robot_mode, ChainKinematics, Emulator, EmulatorConfig};
use std::net::{IpAddr, Ipv4Addr};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtde_streams_at_500_hz_for_10_s() {
    let mut cfg = EmulatorConfig::ephemeral(IpAddr::V4(Ipv4Addr::new(127, 0, 0, 21)));
    cfg.controller.start_mode = robot_mode::RUNNING;
    let kin = ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).unwrap();
    let h = Emulator::start(cfg, Box::new(kin), None).await.unwrap();
    // a moving robot, as in use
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
    assert_eq!(recv(&mut s).await.0, b'O');
    send(&mut s, b'S', &[]).await;
    loop {
        if recv(&mut s).await.0 == b'S' {
            break;
        }
    }
    // skip the first packages, then count for 10 s of wall time
    for _ in 0..50 {
        recv(&mut s).await;
    }
    let t0 = Instant::now();
    let mut n = 0u64;
    let mut first_ts = None;
    let mut last_ts = 0.0;
    while t0.elapsed() < Duration::from_secs(10) {
        let (t, p) = recv(&mut s).await;
        if t != b'U' {
            continue;
        }
        let ts = f64::from_be_bytes(p[1..9].try_into().unwrap());
        first_ts.get_or_insert(ts);
        last_ts = ts;
        n += 1;
    }
    let wall = t0.elapsed().as_secs_f64();
    let rate = n as f64 / wall;
    assert!(
        (rate - 500.0).abs() <= 2.5,
        "client saw {rate:.2} Hz ({n} packages in {wall:.3} s)"
    );
    // controller time advances with wall time (no drift of the 2 ms period)
    let span = last_ts - first_ts.unwrap();
    assert!(
        (span / wall - 1.0).abs() < 0.005,
        "controller time {span:.3} s over {wall:.3} s wall"
    );
    h.shutdown();
}
