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
