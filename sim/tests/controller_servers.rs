//! The emulator over TCP: dashboard state machine, script port, RTDE handshake and bytes.

use sim::controller::{
    robot_mode, runtime_state, safety_mode, ArmKinematics, ChainKinematics, Emulator,
    EmulatorConfig, EmulatorHandle,
};
use std::net::{IpAddr, Ipv4Addr};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

fn kin() -> Box<dyn ArmKinematics> {
    Box::new(ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).expect("UR5e URDF"))
}

async fn start(last_octet: u8, mode: i32) -> EmulatorHandle {
    let mut cfg = EmulatorConfig::ephemeral(IpAddr::V4(Ipv4Addr::new(127, 0, 0, last_octet)));
    cfg.controller.start_mode = mode;
    cfg.controller.unlock_delay_s = 0.0;
    Emulator::start(cfg, kin(), None).await.expect("start")
}

struct Dash {
    r: tokio::io::Lines<BufReader<tokio::net::tcp::OwnedReadHalf>>,
    w: tokio::net::tcp::OwnedWriteHalf,
}

impl Dash {
    async fn connect(h: &EmulatorHandle) -> (Dash, String) {
        let s = TcpStream::connect(h.dashboard_addr).await.unwrap();
        let (r, w) = s.into_split();
        let mut r = BufReader::new(r).lines();
        let greeting = r.next_line().await.unwrap().unwrap();
        (Dash { r, w }, greeting)
    }
    async fn cmd(&mut self, c: &str) -> String {
        self.w.write_all(format!("{c}\n").as_bytes()).await.unwrap();
        tokio::time::timeout(Duration::from_secs(5), self.r.next_line())
            .await
            .unwrap()
            .unwrap()
            .unwrap_or_default()
    }
    async fn wait_for(&mut self, c: &str, want: &str) {
        for _ in 0..500 {
            if self.cmd(c).await == want {
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        panic!("'{c}' never answered '{want}'");
    }
}

#[tokio::test]
async fn dashboard_state_machine() {
    let h = start(11, robot_mode::POWER_OFF).await;
    let (mut d, greeting) = Dash::connect(&h).await;
    assert_eq!(greeting, "Connected: Universal Robots Dashboard Server");
    assert_eq!(d.cmd("robotmode").await, "Robotmode: POWER_OFF");
    assert_eq!(
        d.cmd("brake release").await,
        "Failed to execute: brake release"
    );
    assert_eq!(d.cmd("play").await, "Failed to execute: play");
    assert_eq!(d.cmd("power on").await, "Powering on");
    d.wait_for("robotmode", "Robotmode: IDLE").await;
    assert_eq!(d.cmd("brake release").await, "Brake releasing");
    d.wait_for("robotmode", "Robotmode: RUNNING").await;
    assert_eq!(d.cmd("safetymode").await, "Safetymode: NORMAL");
    assert_eq!(d.cmd("safetystatus").await, "Safetystatus: NORMAL");
    assert_eq!(d.cmd("running").await, "Program running: false");
    assert_eq!(d.cmd("programState").await, "STOPPED");
    assert_eq!(
        d.cmd("load nothing.urp").await,
        "File not found: nothing.urp"
    );
    assert_eq!(d.cmd("get loaded program").await, "No program loaded");
    assert_eq!(d.cmd("stop").await, "Failed to execute: stop");
    assert_eq!(d.cmd("pause").await, "Failed to execute: pause");
    assert_eq!(
        d.cmd("unlock protective stop").await,
        "Failed to execute: unlock protective stop"
    );
    assert_eq!(d.cmd("close safety popup").await, "closing safety popup");
    assert_eq!(d.cmd("is in remote control").await, "true");
    assert!(d.cmd("PolyscopeVersion").await.starts_with("URSoftware 5."));
    assert!(d.cmd("version").await.starts_with("5."));
    assert!(d.cmd("get robot model").await.starts_with("UR"));
    assert!(d.cmd("get serial number").await.starts_with("20"));
    assert_eq!(d.cmd("popup hello").await, "showing popup");
    assert_eq!(d.cmd("close popup").await, "closing popup");
    assert_eq!(d.cmd("addToLog hi there").await, "Added log message");
    assert_eq!(d.cmd("get operational mode").await, "NONE");
    assert_eq!(
        d.cmd("set operational mode automatic").await,
        "Operational mode AUTOMATIC is set"
    );
    assert_eq!(d.cmd("get operational mode").await, "AUTOMATIC");
    assert!(d
        .cmd("clear operational mode")
        .await
        .starts_with("No longer controlling the operational mode."));
    assert_eq!(d.cmd("saveLog").await, "Log saved to disk");
    assert_eq!(
        d.cmd("frobnicate").await,
        "could not understand: 'frobnicate'"
    );
    // a program from the script port: PLAYING, pause, resume, stop
    let mut s = TcpStream::connect(h.script_addrs[1]).await.unwrap();
    s.write_all(b"def waiter():\n  while True:\n    sleep(0.01)\n  end\nend\n")
        .await
        .unwrap();
    d.wait_for("running", "Program running: true").await;
    assert_eq!(d.cmd("programState").await, "PLAYING waiter");
    assert_eq!(d.cmd("pause").await, "Pausing program");
    assert_eq!(d.cmd("programState").await, "PAUSED waiter");
    // The published state follows the dashboard reply within a control cycle or a few (more
    // when the machine is loaded), as RTDE's runtime_state does on a real controller.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    while h.state().runtime_state != runtime_state::PAUSED && std::time::Instant::now() < deadline {
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    assert_eq!(h.state().runtime_state, runtime_state::PAUSED);
    assert_eq!(d.cmd("play").await, "Starting program");
    assert_eq!(d.cmd("running").await, "Program running: true");
    assert_eq!(d.cmd("stop").await, "Stopped");
    assert_eq!(d.cmd("running").await, "Program running: false");
    // a second client at the same time
    let (mut d2, _) = Dash::connect(&h).await;
    assert_eq!(d2.cmd("robotmode").await, "Robotmode: RUNNING");
    assert_eq!(d.cmd("power off").await, "Powering off");
    assert_eq!(d2.cmd("robotmode").await, "Robotmode: POWER_OFF");
    assert_eq!(d.cmd("restart safety").await, "Restarting safety");
    assert_eq!(d.cmd("quit").await, "Disconnected");
    assert!(d.r.next_line().await.unwrap().is_none());
    h.shutdown();
}

#[tokio::test]
async fn script_port_movej_reaches_target() {
    let h = start(12, robot_mode::RUNNING).await;
    let goal = [0.3, -1.4, 1.2, -1.3, -1.6, 0.2];
    let mut s = TcpStream::connect(h.script_addrs[2]).await.unwrap();
    s.write_all(
        format!("def go():\n  movej({goal:?}, a=4, v=3)\n  textmsg(\"arrived\")\nend\n").as_bytes(),
    )
    .await
    .unwrap();
    let mut ok = false;
    for _ in 0..400 {
        tokio::time::sleep(Duration::from_millis(10)).await;
        if h.messages().iter().any(|m| m.message == "arrived") {
            ok = true;
            break;
        }
    }
    assert!(ok, "{:?}", h.messages());
    let q = h.state().actual_q;
    for k in 0..6 {
        assert!((q[k] - goal[k]).abs() < 1e-4, "joint {k}");
    }
    // a runtime error goes to the text-message log
    s.write_all(b"def bad():\n  x = 1\n  unknown_call(3)\nend\n")
        .await
        .unwrap();
    for _ in 0..200 {
        tokio::time::sleep(Duration::from_millis(10)).await;
        if h.messages()
            .iter()
            .any(|m| m.message.contains("unknown_call"))
        {
            break;
        }
    }
    let m = h.messages();
    let e = m
        .iter()
        .find(|m| m.message.contains("unknown_call"))
        .expect("runtime error reported");
    assert!(e.message.contains("line 3") && e.level == 1, "{e:?}");
    h.shutdown();
}

// ------------------------------------------------------------------ RTDE

async fn send(s: &mut TcpStream, t: u8, payload: &[u8]) {
    let mut b = ((payload.len() + 3) as u16).to_be_bytes().to_vec();
    b.push(t);
    b.extend_from_slice(payload);
    s.write_all(&b).await.unwrap();
}

async fn recv(s: &mut TcpStream) -> (u8, Vec<u8>) {
    let mut h = [0u8; 3];
    tokio::time::timeout(Duration::from_secs(5), s.read_exact(&mut h))
        .await
        .unwrap()
        .unwrap();
    let n = u16::from_be_bytes([h[0], h[1]]) as usize - 3;
    let mut p = vec![0u8; n];
    s.read_exact(&mut p).await.unwrap();
    (h[2], p)
}

/// Receives, skipping text messages.
async fn recv_not_m(s: &mut TcpStream) -> (u8, Vec<u8>) {
    loop {
        let r = recv(s).await;
        if r.0 != b'M' {
            return r;
        }
    }
}

#[tokio::test]
async fn rtde_handshake_and_data_bytes() {
    let h = start(13, robot_mode::RUNNING).await;
    let mut s = TcpStream::connect(h.rtde_addr).await.unwrap();
    s.set_nodelay(true).unwrap();
    // V: protocol 3 refused, 2 accepted
    send(&mut s, b'V', &3u16.to_be_bytes()).await;
    assert_eq!(recv(&mut s).await, (b'V', vec![0]));
    send(&mut s, b'V', &2u16.to_be_bytes()).await;
    assert_eq!(recv(&mut s).await, (b'V', vec![1]));
    // v: 16 bytes, major 5
    send(&mut s, b'v', &[]).await;
    let (t, p) = recv_not_m(&mut s).await;
    assert_eq!((t, p.len()), (b'v', 16));
    assert_eq!(u32::from_be_bytes(p[0..4].try_into().unwrap()), 5);
    // O with the reference example + an unknown name → NOT_FOUND
    let mut o = 500.0f64.to_be_bytes().to_vec();
    o.extend_from_slice(b"timestamp,actual_q,robot_mode,no_such_var");
    send(&mut s, b'O', &o).await;
    let (t, p) = recv_not_m(&mut s).await;
    assert_eq!(t, b'O');
    assert_eq!(p[0], 0, "failed recipe gets id 0");
    assert_eq!(&p[1..], b"DOUBLE,VECTOR6D,INT32,NOT_FOUND");
    let mut o = 500.0f64.to_be_bytes().to_vec();
    o.extend_from_slice(b"timestamp,actual_q,robot_mode");
    send(&mut s, b'O', &o).await;
    let (t, p) = recv_not_m(&mut s).await;
    assert_eq!(t, b'O');
    let out_id = p[0];
    assert!(out_id >= 1);
    assert_eq!(&p[1..], b"DOUBLE,VECTOR6D,INT32");
    // a trailing comma (ur_rtde ends its list with one) leaves an empty name that is ignored
    let mut o = 500.0f64.to_be_bytes().to_vec();
    o.extend_from_slice(b"timestamp,actual_q,robot_mode,");
    send(&mut s, b'O', &o).await;
    let (t, p) = recv_not_m(&mut s).await;
    assert_eq!(t, b'O');
    assert_eq!(p[0], out_id);
    assert_eq!(&p[1..], b"DOUBLE,VECTOR6D,INT32");
    // I: two recipes; a second client gets IN_USE
    send(
        &mut s,
        b'I',
        b"input_int_register_24,input_double_register_24",
    )
    .await;
    let (t, p) = recv_not_m(&mut s).await;
    assert_eq!(t, b'I');
    let in_id = p[0];
    assert!(in_id >= 1);
    assert_eq!(&p[1..], b"INT32,DOUBLE");
    let mut s2 = TcpStream::connect(h.rtde_addr).await.unwrap();
    send(&mut s2, b'V', &2u16.to_be_bytes()).await;
    recv(&mut s2).await;
    send(&mut s2, b'I', b"input_int_register_24,speed_slider_mask").await;
    let (_, p) = recv_not_m(&mut s2).await;
    assert_eq!(p[0], 0);
    assert_eq!(&p[1..], b"IN_USE,UINT32");
    // S, then U packages of exactly 64 bytes: 0x0040 'U' id double 6×double int32
    send(&mut s, b'S', &[]).await;
    assert_eq!(recv_not_m(&mut s).await, (b'S', vec![1]));
    let mut h3 = [0u8; 3];
    let mut last_ts = 0.0;
    for _ in 0..20 {
        s.read_exact(&mut h3).await.unwrap();
        let len = u16::from_be_bytes([h3[0], h3[1]]) as usize;
        let mut p = vec![0u8; len - 3];
        s.read_exact(&mut p).await.unwrap();
        if h3[2] == b'M' {
            continue;
        }
        assert_eq!((len, h3[2]), (64, b'U'));
        assert_eq!(p[0], out_id);
        let ts = f64::from_be_bytes(p[1..9].try_into().unwrap());
        assert!(ts > last_ts);
        last_ts = ts;
        let q0 = f64::from_be_bytes(p[9..17].try_into().unwrap());
        let st = h.state();
        assert!((q0 - st.actual_q[0]).abs() < 1e-12);
        assert_eq!(
            i32::from_be_bytes(p[57..61].try_into().unwrap()),
            robot_mode::RUNNING
        );
    }
    // U input: writes the registers; a script sees them
    let mut u = vec![in_id];
    u.extend_from_slice(&1234i32.to_be_bytes());
    u.extend_from_slice(&0.75f64.to_be_bytes());
    send(&mut s, b'U', &u).await;
    tokio::time::sleep(Duration::from_millis(20)).await;
    let st = h.state();
    assert_eq!((st.input_int[24], st.input_double[24]), (1234, 0.75));
    // P pauses
    send(&mut s, b'P', &[]).await;
    loop {
        let (t, p) = recv(&mut s).await;
        if t == b'P' {
            assert_eq!(p, vec![1]);
            break;
        }
    }
    h.shutdown();
}

#[tokio::test]
async fn rtde_setup_accepts_every_output_variable_and_v1() {
    let h = start(14, robot_mode::RUNNING).await;
    let mut s = TcpStream::connect(h.rtde_addr).await.unwrap();
    send(&mut s, b'V', &2u16.to_be_bytes()).await;
    recv(&mut s).await;
    let all = drivers::ur::rtde::vars::output_variables();
    // split into recipes under the 2048-byte limit; every name must come back typed
    let mut chunk: Vec<String> = Vec::new();
    let mut chunks = Vec::new();
    for (n, _) in &all {
        if chunk.iter().map(|c| c.len() + 1).sum::<usize>() + n.len() > 2000 {
            chunks.push(std::mem::take(&mut chunk));
        }
        chunk.push(n.to_string());
    }
    chunks.push(chunk);
    let mut seen = 0;
    for c in chunks {
        let mut o = 10.0f64.to_be_bytes().to_vec();
        o.extend_from_slice(c.join(",").as_bytes());
        send(&mut s, b'O', &o).await;
        let (t, p) = recv_not_m(&mut s).await;
        assert_eq!(t, b'O');
        let types: Vec<&str> = std::str::from_utf8(&p[1..]).unwrap().split(',').collect();
        assert_eq!(types.len(), c.len());
        for (name, ty) in c.iter().zip(&types) {
            let want = all.iter().find(|(n, _)| n == name).unwrap().1.name();
            assert_eq!(*ty, want, "{name}");
        }
        seen += c.len();
        assert!(p[0] >= 1);
        // and stream once with it: package length matches the types
        send(&mut s, b'S', &[]).await;
        assert_eq!(recv_not_m(&mut s).await, (b'S', vec![1]));
        let (t, p) = recv_not_m(&mut s).await;
        assert_eq!(t, b'U');
        let size: usize = c
            .iter()
            .map(|n| all.iter().find(|(m, _)| m == n).unwrap().1.size())
            .sum();
        assert_eq!(p.len(), 1 + size);
        send(&mut s, b'P', &[]).await;
        loop {
            if recv(&mut s).await.0 == b'P' {
                break;
            }
        }
    }
    assert_eq!(seen, all.len());
    // protocol v1: O without frequency, reply without recipe id, U without recipe id
    let mut s1 = TcpStream::connect(h.rtde_addr).await.unwrap();
    send(&mut s1, b'V', &1u16.to_be_bytes()).await;
    assert_eq!(recv(&mut s1).await, (b'V', vec![1]));
    send(&mut s1, b'O', b"robot_mode,safety_mode").await;
    let (t, p) = recv_not_m(&mut s1).await;
    assert_eq!((t, p.as_slice()), (b'O', &b"INT32,INT32"[..]));
    send(&mut s1, b'S', &[]).await;
    assert_eq!(recv_not_m(&mut s1).await, (b'S', vec![1]));
    let (t, p) = recv_not_m(&mut s1).await;
    assert_eq!(t, b'U');
    assert_eq!(p.len(), 8);
    assert_eq!(
        i32::from_be_bytes(p[4..8].try_into().unwrap()),
        safety_mode::NORMAL
    );
    h.shutdown();
}
