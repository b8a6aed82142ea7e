//! A small in-test fake UR controller built from the crate's own RTDE codec, on a loopback
//! ephemeral port. It tests the client's protocol handling (version fallback, NOT_FOUND,
//! IN_USE, malformed packages, reconnect); the real emulator lives in `sim`.
#![allow(dead_code)]

use drivers::ur::rtde::codec::ptype;
use drivers::ur::rtde::vars;
use drivers::ur::rtde::{
    read_package, ClientPackage, ControllerVersion, MessageLevel, ProtocolVersion, RobotPackage,
    SetupField, TextMessage, Value,
};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};

pub type Hook = Box<dyn FnMut(&HashMap<String, Value>, &mut HashMap<String, Value>) + Send>;

pub struct FakeConfig {
    /// Highest protocol version accepted (0: refuse all).
    pub max_protocol: u16,
    pub controller: ControllerVersion,
    pub not_found: Vec<String>,
    pub in_use: Vec<String>,
    /// Close the connection after this many data packages (only the first `drops` connections).
    pub drop_after: Option<u64>,
    pub drops: u32,
    /// Send a malformed package (a data package one byte short) after this many packages.
    pub malformed_after: Option<u64>,
    /// Text message sent right after start.
    pub text_on_start: Option<String>,
    /// Stop sending data (but keep the socket open) after this many packages.
    pub stall_after: Option<u64>,
    /// Stop listening after this many connections.
    pub accept_limit: Option<u32>,
}

impl Default for FakeConfig {
    fn default() -> Self {
        FakeConfig {
            max_protocol: 2,
            controller: ControllerVersion {
                major: 5,
                minor: 15,
                bugfix: 0,
                build: 1,
            },
            not_found: vec![],
            in_use: vec![],
            drop_after: None,
            drops: 1,
            malformed_after: None,
            text_on_start: None,
            stall_after: None,
            accept_limit: None,
        }
    }
}

#[derive(Default)]
pub struct FakeState {
    pub connections: u32,
    pub version_requests: Vec<u16>,
    pub output_setups: u32,
    pub input_setups: u32,
    pub frequency: Option<f64>,
    /// Last value written to each input.
    pub inputs: HashMap<String, Value>,
    /// Values served as outputs (by name); unknown names get zero.
    pub outputs: HashMap<String, Value>,
    pub data_in: u64,
    pub sent: u64,
    pub pauses: u32,
}

pub struct Fake {
    pub addr: String,
    pub state: Arc<Mutex<FakeState>>,
    pub hook: Arc<Mutex<Option<Hook>>>,
}

pub async fn start(cfg: FakeConfig, host: &str) -> Fake {
    let listener = TcpListener::bind(format!("{host}:0")).await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let state = Arc::new(Mutex::new(FakeState::default()));
    let hook: Arc<Mutex<Option<Hook>>> = Arc::new(Mutex::new(None));
    let cfg = Arc::new(cfg);
    {
        let state = state.clone();
        let hook = hook.clone();
        tokio::spawn(async move {
            let t0 = Instant::now();
            loop {
                let Ok((s, _)) = listener.accept().await else {
                    return;
                };
                let n = {
                    let mut st = state.lock().unwrap();
                    st.connections += 1;
                    st.connections
                };
                let last = cfg.accept_limit.is_some_and(|l| n >= l);
                let (cfg, state, hook) = (cfg.clone(), state.clone(), hook.clone());
                tokio::spawn(async move {
                    let _ = serve(s, &cfg, &state, &hook, n, t0).await;
                });
                if last {
                    return;
                }
            }
        });
    }
    Fake { addr, state, hook }
}

async fn serve(
    s: TcpStream,
    cfg: &FakeConfig,
    state: &Mutex<FakeState>,
    hook: &Mutex<Option<Hook>>,
    conn: u32,
    t0: Instant,
) -> std::io::Result<()> {
    s.set_nodelay(true)?;
    let (mut r, mut w) = s.into_split();
    let mut pv = ProtocolVersion::V1;
    let mut buf = Vec::new();
    let mut out = Vec::new();
    let mut outputs: Vec<(String, drivers::ur::rtde::VarType)> = Vec::new();
    let mut input_recipes: Vec<Vec<(String, drivers::ur::rtde::VarType)>> = Vec::new();
    let mut period = Duration::from_millis(8);
    let mut streaming = false;
    let mut sent = 0u64;
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            t = read_package(&mut r, &mut buf) => {
                let Ok(t) = t else { return Ok(()) };
                let Ok(p) = ClientPackage::decode(t, &buf, pv) else { return Ok(()) };
                let reply = match p {
                    ClientPackage::RequestProtocolVersion(v) => {
                        state.lock().unwrap().version_requests.push(v);
                        let ok = v >= 1 && v <= cfg.max_protocol;
                        if ok { pv = ProtocolVersion::from_u16(v).unwrap(); }
                        Some(RobotPackage::ProtocolVersionAccepted(ok))
                    }
                    ClientPackage::GetUrControlVersion => Some(RobotPackage::UrControlVersion(cfg.controller)),
                    ClientPackage::SetupOutputs { frequency, variables } => {
                        let mut st = state.lock().unwrap();
                        st.output_setups += 1;
                        st.frequency = frequency;
                        let f = frequency.unwrap_or(125.0);
                        period = Duration::from_secs_f64(1.0 / f);
                        let fields = variables.iter().map(|n| {
                            match vars::output_type(n) {
                                Some(t) if !cfg.not_found.contains(n) => SetupField::Type(t),
                                _ => SetupField::NotFound,
                            }
                        }).collect::<Vec<_>>();
                        outputs = variables.iter().zip(&fields).filter_map(|(n, f)| match f {
                            SetupField::Type(t) => Some((n.clone(), *t)),
                            _ => None,
                        }).collect();
                        Some(RobotPackage::SetupOutputs {
                            recipe_id: (pv == ProtocolVersion::V2).then_some(1),
                            fields,
                        })
                    }
                    ClientPackage::SetupInputs { variables } => {
                        state.lock().unwrap().input_setups += 1;
                        let fields = variables.iter().map(|n| {
                            if cfg.in_use.contains(n) { SetupField::InUse } else {
                                match vars::input_type(n) {
                                    Some(t) if !cfg.not_found.contains(n) => SetupField::Type(t),
                                    _ => SetupField::NotFound,
                                }
                            }
                        }).collect::<Vec<_>>();
                        input_recipes.push(variables.iter().zip(&fields).map(|(n, f)| match f {
                            SetupField::Type(t) => (n.clone(), *t),
                            _ => (n.clone(), drivers::ur::rtde::VarType::Uint8),
                        }).collect());
                        Some(RobotPackage::SetupInputs { recipe_id: input_recipes.len() as u8 + 1, fields })
                    }
                    ClientPackage::Start => {
                        streaming = true;
                        tick = tokio::time::interval(period);
                        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                        RobotPackage::Start(true).encode_into(pv, &mut out).unwrap();
                        w.write_all(&out).await?;
                        if let Some(m) = &cfg.text_on_start {
                            RobotPackage::TextMessage(TextMessage {
                                level: MessageLevel::Warning,
                                message: m.clone(),
                                source: "fake".into(),
                            }).encode_into(pv, &mut out).unwrap();
                            w.write_all(&out).await?;
                        }
                        None
                    }
                    ClientPackage::Pause => {
                        streaming = false;
                        state.lock().unwrap().pauses += 1;
                        Some(RobotPackage::Pause(true))
                    }
                    ClientPackage::TextMessage(_) => None,
                    ClientPackage::Data { recipe_id, payload } => {
                        let idx = recipe_id as usize - 2;
                        let Some(rec) = input_recipes.get(idx) else { return Ok(()) };
                        let types: Vec<_> = rec.iter().map(|r| r.1).collect();
                        let Ok(vals) = drivers::ur::rtde::types::decode_values(&types, &payload) else { return Ok(()) };
                        let mut st = state.lock().unwrap();
                        st.data_in += 1;
                        for ((n, _), v) in rec.iter().zip(vals) {
                            st.inputs.insert(n.clone(), v);
                        }
                        None
                    }
                };
                if let Some(rep) = reply {
                    rep.encode_into(pv, &mut out).unwrap();
                    w.write_all(&out).await?;
                }
            }
            _ = tick.tick(), if streaming => {
                if let Some(n) = cfg.stall_after { if sent >= n && conn == 1 { continue; } }
                if let Some(n) = cfg.drop_after { if sent >= n && conn <= cfg.drops { return Ok(()); } }
                let mut payload = Vec::new();
                {
                    let mut guard = state.lock().unwrap();
                    let st = &mut *guard;
                    if let Some(h) = hook.lock().unwrap().as_mut() {
                        h(&st.inputs, &mut st.outputs);
                    }
                    for (n, t) in &outputs {
                        let v = if n == "timestamp" {
                            Value::Double(t0.elapsed().as_secs_f64())
                        } else if let Some(v) = st.outputs.get(n).or_else(|| st.inputs.get(n)) {
                            *v
                        } else {
                            Value::zero(*t)
                        };
                        v.encode(&mut payload);
                    }
                    st.sent += 1;
                }
                if let Some(n) = cfg.malformed_after { if sent >= n && conn == 1 { payload.pop(); } }
                RobotPackage::Data { recipe_id: (pv == ProtocolVersion::V2).then_some(1), payload }.encode_into(pv, &mut out).unwrap();
                w.write_all(&out).await?;
                sent += 1;
                let _ = ptype::DATA_PACKAGE;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// A Rust model of `cell_control.script`'s register protocol, driven by the fake RTDE server's
// output tick, plus fake script-port and dashboard servers. It checks the PC side of the
// protocol; the emulator in `sim` runs the real thing.

pub fn reg_i(m: &HashMap<String, Value>, n: u32) -> i32 {
    match m.get(&format!("input_int_register_{n}")) {
        Some(Value::Int32(v)) => *v,
        _ => 0,
    }
}
pub fn reg_d(m: &HashMap<String, Value>, n: u32) -> f64 {
    match m.get(&format!("input_double_register_{n}")) {
        Some(Value::Double(v)) => *v,
        _ => 0.0,
    }
}
fn reg_q(m: &HashMap<String, Value>) -> [f64; 6] {
    std::array::from_fn(|i| reg_d(m, 24 + i as u32))
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    Idle,
    Moving,
    Path,
    Servo,
    Speed,
    Watchdog,
    Error,
}

#[derive(Debug, Clone)]
pub struct Prog {
    pub running: bool,
    pub watchdog_timeout: f64,
    pub protective_stop: bool,
    pub q: [f64; 6],
    pub pose: [f64; 6],
    pub mode: Mode,
    pub last_seq: i32,
    pub last_wd: i32,
    pub wd_age: f64,
    pub heartbeat: i32,
    pub ack: i32,
    pub done: i32,
    pub servo_ack: i32,
    pub error: i32,
    pub target: [f64; 6],
    pub linear: bool,
    pub v: f64,
    pub seq: i32,
    /// path: current point (target, v, r, seq, last, linear) and one pending
    pub path_cur: Option<([f64; 6], f64, f64, i32, bool, bool)>,
    pub path_next: Option<([f64; 6], f64, f64, i32, bool, bool)>,
    pub qd: [f64; 6],
    pub digital_out: u64,
    pub servo_age: f64,
    pub uploads: u32,
    /// commanded servo setpoints as received, for path comparison
    pub servo_log: Vec<(f64, [f64; 6])>,
    pub t: f64,
    pub last_tick: Option<Instant>,
    pub max_cycle: f64,
}

impl Default for Prog {
    fn default() -> Self {
        Prog {
            running: false,
            watchdog_timeout: 0.05,
            protective_stop: false,
            q: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
            pose: [0.4, 0.1, 0.3, 0.0, 3.0, 0.0],
            mode: Mode::Idle,
            last_seq: 0,
            last_wd: 0,
            wd_age: 0.0,
            heartbeat: 0,
            ack: 0,
            done: 0,
            servo_ack: 0,
            error: 0,
            target: [0.0; 6],
            linear: false,
            v: 0.0,
            seq: 0,
            path_cur: None,
            path_next: None,
            qd: [0.0; 6],
            digital_out: 0,
            servo_age: 0.0,
            uploads: 0,
            servo_log: Vec::new(),
            t: 0.0,
            last_tick: None,
            max_cycle: 0.0,
        }
    }
}

fn step_towards(x: &mut [f64; 6], target: &[f64; 6], step: f64) -> f64 {
    let mut rem: f64 = 0.0;
    for i in 0..6 {
        let d = target[i] - x[i];
        let s = d.clamp(-step, step);
        x[i] += s;
        rem = rem.max((target[i] - x[i]).abs());
    }
    rem
}

impl Prog {
    fn start(&mut self, inputs: &HashMap<String, Value>) {
        self.running = true;
        self.mode = Mode::Idle;
        self.last_seq = reg_i(inputs, 24);
        self.ack = self.last_seq;
        self.done = self.last_seq;
        self.servo_ack = reg_i(inputs, 29);
        self.last_wd = reg_i(inputs, 26);
        self.wd_age = 0.0;
        self.error = 0;
        self.path_cur = None;
        self.path_next = None;
    }

    fn halt(&mut self) {
        self.path_cur = None;
        self.path_next = None;
    }

    /// One controller cycle of `dt` seconds.
    pub fn tick(&mut self, inputs: &HashMap<String, Value>, dt: f64) {
        self.t += dt;
        if !self.running || self.protective_stop {
            return;
        }
        self.heartbeat += 1;
        let wd = reg_i(inputs, 26);
        if wd != self.last_wd {
            self.last_wd = wd;
            self.wd_age = 0.0;
        } else {
            self.wd_age += dt;
        }
        if self.wd_age > self.watchdog_timeout && self.mode != Mode::Watchdog {
            self.halt();
            self.mode = Mode::Watchdog;
            self.error = 2;
        }
        if self.mode == Mode::Servo {
            if reg_i(inputs, 29) != self.servo_ack {
                self.servo_age = 0.0;
            } else {
                self.servo_age += dt;
            }
            if self.servo_age > self.watchdog_timeout {
                self.mode = Mode::Idle;
                self.error = 3;
            }
        }
        let seq = reg_i(inputs, 24);
        if seq != self.last_seq && self.wd_age <= self.watchdog_timeout {
            let ctype = reg_i(inputs, 25);
            let accept = !(ctype == 3 && self.mode == Mode::Path && self.path_next.is_some());
            if accept {
                self.last_seq = seq;
                if matches!(self.mode, Mode::Watchdog | Mode::Error) {
                    self.mode = Mode::Idle;
                    self.error = 0;
                }
                match ctype {
                    1 | 2 => {
                        self.halt();
                        self.seq = seq;
                        self.target = reg_q(inputs);
                        self.linear = ctype == 2;
                        self.v = reg_d(inputs, 31);
                        self.mode = Mode::Moving;
                        self.ack = seq;
                    }
                    3 => {
                        let flags = reg_i(inputs, 27);
                        let p = (
                            reg_q(inputs),
                            reg_d(inputs, 31),
                            reg_d(inputs, 33),
                            seq,
                            flags >= 2,
                            flags == 1 || flags == 3,
                        );
                        if self.mode != Mode::Path {
                            self.halt();
                            self.mode = Mode::Path;
                            self.path_cur = Some(p);
                            self.ack = seq;
                        } else {
                            self.path_next = Some(p);
                        }
                    }
                    4 => {
                        if self.mode != Mode::Servo {
                            self.halt();
                            self.mode = Mode::Servo;
                            self.servo_age = 0.0;
                        }
                        self.ack = seq;
                        self.done = seq;
                    }
                    5 => {
                        self.halt();
                        self.qd = reg_q(inputs);
                        self.mode = Mode::Speed;
                        self.ack = seq;
                        self.done = seq;
                    }
                    6 | 7 | 9 => {
                        self.halt();
                        self.mode = Mode::Idle;
                        if ctype == 9 {
                            self.error = 0;
                        }
                        self.ack = seq;
                        self.done = seq;
                    }
                    8 => {
                        let pin = reg_i(inputs, 27);
                        if reg_i(inputs, 28) != 0 {
                            self.digital_out |= 1 << pin;
                        } else {
                            self.digital_out &= !(1 << pin);
                        }
                        self.ack = seq;
                        self.done = seq;
                    }
                    _ => {
                        self.mode = Mode::Error;
                        self.error = 1;
                        self.ack = seq;
                        self.done = seq;
                    }
                }
            }
        }
        // motion
        match self.mode {
            Mode::Moving => {
                let rem = if self.linear {
                    let t = self.target;
                    step_towards(&mut self.pose, &t, self.v * dt)
                } else {
                    let t = self.target;
                    step_towards(&mut self.q, &t, self.v * dt)
                };
                if rem < 1e-9 {
                    self.done = self.seq;
                    self.mode = Mode::Idle;
                }
            }
            Mode::Path => {
                if let Some((t, v, r, seq, last, linear)) = self.path_cur {
                    let rem = if linear {
                        step_towards(&mut self.pose, &t, v * dt)
                    } else {
                        step_towards(&mut self.q, &t, v * dt)
                    };
                    let blend = if last { 1e-9 } else { r.max(1e-9) };
                    if rem < blend {
                        if last {
                            self.done = seq;
                            self.mode = Mode::Idle;
                            self.path_cur = None;
                        } else if let Some(n) = self.path_next.take() {
                            self.ack = n.3;
                            self.path_cur = Some(n);
                        }
                    }
                }
            }
            Mode::Servo => {
                let q = reg_q(inputs);
                self.q = q;
                let s = reg_i(inputs, 29);
                if s != self.servo_ack {
                    self.servo_log.push((self.t, q));
                }
                self.servo_ack = s;
            }
            Mode::Speed => {
                for i in 0..6 {
                    self.q[i] += self.qd[i] * dt;
                }
            }
            _ => {}
        }
    }

    pub fn write_outputs(&self, out: &mut HashMap<String, Value>) {
        let mut put = |n: &str, v: Value| {
            out.insert(n.to_string(), v);
        };
        put("actual_q", Value::Vector6d(self.q));
        put("target_q", Value::Vector6d(self.q));
        put("actual_TCP_pose", Value::Vector6d(self.pose));
        put("robot_mode", Value::Int32(7));
        put(
            "safety_mode",
            Value::Int32(if self.protective_stop { 3 } else { 1 }),
        );
        let rs = if self.protective_stop {
            4
        } else if self.running {
            2
        } else {
            1
        };
        put("runtime_state", Value::Uint32(rs));
        put(
            "robot_status_bits",
            Value::Uint32(
                1 | if self.running && !self.protective_stop {
                    2
                } else {
                    0
                },
            ),
        );
        put(
            "actual_digital_output_bits",
            Value::Uint64(self.digital_out),
        );
        let st = match self.mode {
            Mode::Idle => 0,
            Mode::Moving | Mode::Path => 1,
            Mode::Servo => 2,
            Mode::Speed => 3,
            Mode::Watchdog => 4,
            Mode::Error => 5,
        };
        put("output_int_register_24", Value::Int32(self.ack));
        put("output_int_register_25", Value::Int32(self.done));
        put("output_int_register_26", Value::Int32(st));
        put("output_int_register_27", Value::Int32(self.heartbeat));
        put("output_int_register_28", Value::Int32(self.servo_ack));
        put("output_int_register_29", Value::Int32(self.error));
    }
}

pub struct FakeCell {
    pub rtde: Fake,
    pub script_addr: String,
    pub dashboard_addr: String,
    pub prog: Arc<Mutex<Prog>>,
    /// A script received but not yet started (the next tick starts it).
    pub pending_start: Arc<Mutex<Option<f64>>>,
}

pub async fn fake_cell(host: &str, cfg: FakeConfig) -> FakeCell {
    let rtde = start(cfg, host).await;
    let prog = Arc::new(Mutex::new(Prog::default()));
    let pending: Arc<Mutex<Option<f64>>> = Arc::new(Mutex::new(None));
    {
        // the controller runs whether or not an RTDE client is connected
        let prog = prog.clone();
        let pending = pending.clone();
        let state = rtde.state.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(2));
            loop {
                tick.tick().await;
                let mut guard = state.lock().unwrap();
                let st = &mut *guard;
                let mut p = prog.lock().unwrap();
                if let Some(wd) = pending.lock().unwrap().take() {
                    p.watchdog_timeout = wd;
                    p.uploads += 1;
                    p.start(&st.inputs);
                }
                let now = Instant::now();
                let dt = p
                    .last_tick
                    .map(|t| now.duration_since(t).as_secs_f64())
                    .unwrap_or(0.002);
                p.max_cycle = p.max_cycle.max(dt);
                p.last_tick = Some(now);
                p.tick(&st.inputs, dt);
                p.write_outputs(&mut st.outputs);
            }
        });
    }
    // script port: a program containing the control script starts it
    let l = TcpListener::bind(format!("{host}:0")).await.unwrap();
    let script_addr = l.local_addr().unwrap().to_string();
    {
        let pending = pending.clone();
        tokio::spawn(async move {
            while let Ok((mut s, _)) = l.accept().await {
                let mut text = Vec::new();
                use tokio::io::AsyncReadExt;
                if s.read_to_end(&mut text).await.is_err() {
                    continue;
                }
                let text = String::from_utf8_lossy(&text);
                if text.contains("def cell_control():") && !text.contains("{{") {
                    let wd = text
                        .lines()
                        .find_map(|l| l.trim().strip_prefix("global WATCHDOG_TIMEOUT = "))
                        .and_then(|v| v.trim().parse::<f64>().ok())
                        .unwrap_or(0.05);
                    *pending.lock().unwrap() = Some(wd);
                }
            }
        });
    }
    // dashboard: enough for protective-stop recovery
    let l = TcpListener::bind(format!("{host}:0")).await.unwrap();
    let dashboard_addr = l.local_addr().unwrap().to_string();
    {
        let prog = prog.clone();
        tokio::spawn(async move {
            while let Ok((s, _)) = l.accept().await {
                let prog = prog.clone();
                tokio::spawn(async move {
                    use tokio::io::{AsyncBufReadExt, BufReader};
                    let (r, mut w) = s.into_split();
                    let _ = w
                        .write_all(b"Connected: Universal Robots Dashboard Server\n")
                        .await;
                    let mut lines = BufReader::new(r).lines();
                    while let Ok(Some(line)) = lines.next_line().await {
                        let rep = {
                            let mut p = prog.lock().unwrap();
                            match line.trim() {
                                "close safety popup" => "closing safety popup".to_string(),
                                "unlock protective stop" => {
                                    if p.protective_stop {
                                        p.protective_stop = false;
                                        // the program was stopped by the protective stop
                                        p.running = false;
                                    }
                                    "Protective stop releasing".into()
                                }
                                "safetymode" => format!(
                                    "Safetymode: {}",
                                    if p.protective_stop {
                                        "PROTECTIVE_STOP"
                                    } else {
                                        "NORMAL"
                                    }
                                ),
                                "robotmode" => "Robotmode: RUNNING".into(),
                                _ => format!("Could not understand: '{line}'"),
                            }
                        };
                        if w.write_all(format!("{rep}\n").as_bytes()).await.is_err() {
                            return;
                        }
                    }
                });
            }
        });
    }
    FakeCell {
        rtde,
        script_addr,
        dashboard_addr,
        prog,
        pending_start: pending,
    }
}
