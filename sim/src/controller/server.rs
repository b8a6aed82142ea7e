//! The emulator process: the 500 Hz control thread and the TCP servers (dashboard, script
//! ports, RTDE), all on configurable addresses.

use super::client_interface::{
    realtime_message, robot_state_message, version_message, RobotConfigData, REALTIME_SIZE,
};
use super::core::{ContactEvent, Controller, ControllerConfig, TextMsg, DT};
use super::dashboard;
use super::kinematics::{ArmKinematics, ContactMonitor};
use super::rtde::{encode_output, resolve_input, resolve_output, In, Inputs, Out};
use super::state::RobotState;
use drivers::ur::rtde::codec::{begin_data, finish_data};
use drivers::ur::rtde::types::Value as RV;
use drivers::ur::rtde::{
    read_package, ClientPackage, ControllerVersion, MessageLevel, ProtocolVersion, RobotPackage,
    SetupField, TextMessage, VarType,
};
use std::collections::{HashMap, VecDeque};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{oneshot, watch};

/// The URControl version the RTDE server reports (e-Series, 5.x).
pub const URCONTROL_VERSION: ControllerVersion = ControllerVersion {
    major: 5,
    minor: 15,
    bugfix: 0,
    build: 120394,
};

/// Where the servers listen. Port 0 picks a free port (see [`EmulatorHandle`]).
#[derive(Clone, Debug)]
pub struct EmulatorConfig {
    pub bind: IpAddr,
    pub dashboard_port: u16,
    /// Primary, secondary and real-time ports, in that order: all accept URScript; the
    /// first two stream robot-state messages at 10 Hz, the third the real-time layout at
    /// 500 Hz (`client_interface`).
    pub script_ports: Vec<u16>,
    /// Read-only primary, secondary and real-time ports (30011-30013): the same streams,
    /// incoming bytes ignored.
    pub read_only_ports: Vec<u16>,
    pub rtde_port: u16,
    pub controller: ControllerConfig,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            dashboard_port: 29999,
            script_ports: vec![30001, 30002, 30003],
            read_only_ports: vec![30011, 30012, 30013],
            rtde_port: 30004,
            controller: ControllerConfig::default(),
        }
    }
}

impl EmulatorConfig {
    /// Every port 0 (ephemeral) on `bind`: for tests.
    pub fn ephemeral(bind: IpAddr) -> Self {
        EmulatorConfig {
            bind,
            dashboard_port: 0,
            script_ports: vec![0, 0, 0],
            read_only_ports: vec![0, 0, 0],
            rtde_port: 0,
            ..Default::default()
        }
    }
}

enum Cmd {
    Dashboard(String, oneshot::Sender<(String, bool)>),
    Script(String),
    Call(Box<dyn FnOnce(&mut Controller) + Send>),
}

/// `SCHED_FIFO` priority of the emulator's server threads.
const IO_PRIORITY: i32 = 70;

/// Cycles of state kept for RTDE writers that wake up late (they send every package).
const HISTORY: usize = 64;

/// RTDE input packages waiting for the cycle that would have read them. Beyond this many (a
/// control thread that stopped cycling), the oldest is applied at once so memory stays bounded.
const PENDING_MAX: usize = 4096;

/// One RTDE input package: when it arrived and the fields it sets.
type InputPackage = (Instant, Vec<(In, RV)>);

struct Shared {
    state: RobotState,
    /// `history[cycle % HISTORY]`: the state published at that cycle.
    history: Vec<RobotState>,
    inputs: Inputs,
    /// Input packages not yet applied, in arrival order. A real controller reads its inputs
    /// at the start of each 2 ms cycle; when the emulator's thread is held up (a loaded host)
    /// and then runs the cycles it owes back to back, each of those cycles reads only the
    /// packages that had arrived by its own nominal start. Applying the newest inputs to all of
    /// them instead would make a servo stream jump from the setpoint before the stall to the
    /// one after it, and the robot would cut across the path.
    pending: VecDeque<InputPackage>,
    messages: Vec<(u64, TextMsg)>,
    contacts: Vec<ContactEvent>,
    /// input name → owning RTDE connection id
    owners: HashMap<String, u64>,
}

impl Shared {
    /// Sets the inputs of the oldest waiting package, if any.
    fn apply_oldest_pending(&mut self) {
        if let Some((_, fields)) = self.pending.pop_front() {
            for (f, v) in fields {
                self.inputs.set(f, v);
            }
        }
    }
}

/// Cycle timing collected by the control thread.
#[derive(Clone, Debug, Default)]
pub struct LoopStats {
    /// Time `Controller::step` plus bookkeeping took, per cycle (s), last 10 000 cycles.
    pub busy: Vec<f64>,
    /// Cycles that started later than their deadline + 1 ms.
    pub late_cycles: u64,
}

/// A running emulator.
pub struct EmulatorHandle {
    pub dashboard_addr: SocketAddr,
    pub script_addrs: Vec<SocketAddr>,
    /// Where the read-only ports listen (same order as `EmulatorConfig::read_only_ports`).
    pub read_only_addrs: Vec<SocketAddr>,
    pub rtde_addr: SocketAddr,
    shared: Arc<Mutex<Shared>>,
    cmd: mpsc::Sender<Cmd>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    stats: Arc<Mutex<LoopStats>>,
    /// The servers' own runtime (see [`Emulator::start`]); shut down in the background on stop,
    /// which closes every connection.
    runtime: Option<tokio::runtime::Runtime>,
}

/// The emulated controller.
pub struct Emulator;

impl Emulator {
    /// Binds every server, starts the control thread and returns at once.
    ///
    /// The servers run on a tokio runtime of the emulator's own (two worker threads), not the
    /// caller's: the emulator stands for a separate machine, and a caller's task that blocks its
    /// runtime's workers must not hold up the controller reading its RTDE inputs. Held up, the
    /// reader would take in a burst of servo setpoints at once after the stall and the control
    /// thread would apply them in one cycle, so the robot would cut across its path
    /// (`tests/tests/ur_servo.rs::a_held_up_caller_runtime_does_not_hold_up_the_emulator`).
    pub async fn start(
        cfg: EmulatorConfig,
        kin: Box<dyn ArmKinematics>,
        monitor: Option<Box<dyn ContactMonitor>>,
    ) -> std::io::Result<EmulatorHandle> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("ur-emulator-io")
            .on_thread_start(|| {
                // A real controller reads its inputs in real time. Here a reader held up by
                // the host's other work stamps a burst of setpoints late, and they are applied
                // in one cycle; real-time priority (below the servo loop's default 80) keeps
                // that rare. Where the OS refuses it the servers run at normal priority.
                if let Err(e) = drivers::ur::stream::realtime::enter(IO_PRIORITY) {
                    tracing::debug!(
                        "emulator: SCHED_FIFO {IO_PRIORITY} refused for the servers ({e})"
                    );
                }
            })
            .enable_all()
            .build()?;
        let started = runtime.spawn(Self::start_servers(cfg, kin, monitor)).await;
        match started {
            Ok(Ok(mut h)) => {
                h.runtime = Some(runtime);
                Ok(h)
            }
            Ok(Err(e)) => {
                runtime.shutdown_background();
                Err(e)
            }
            Err(e) => {
                runtime.shutdown_background();
                Err(std::io::Error::other(format!(
                    "emulator start-up task failed: {e}"
                )))
            }
        }
    }

    /// The body of [`Emulator::start`], run on the emulator's runtime.
    async fn start_servers(
        cfg: EmulatorConfig,
        kin: Box<dyn ArmKinematics>,
        monitor: Option<Box<dyn ContactMonitor>>,
    ) -> std::io::Result<EmulatorHandle> {
        let dash = TcpListener::bind((cfg.bind, cfg.dashboard_port)).await?;
        let mut scripts = Vec::new();
        for p in &cfg.script_ports {
            scripts.push(TcpListener::bind((cfg.bind, *p)).await?);
        }
        let mut read_only = Vec::new();
        for p in &cfg.read_only_ports {
            read_only.push(TcpListener::bind((cfg.bind, *p)).await?);
        }
        let rtde = TcpListener::bind((cfg.bind, cfg.rtde_port)).await?;
        let robot_data = Arc::new(RobotConfigData {
            limits: kin.limits(),
            max_speed: cfg.controller.joint_max_speed,
            max_acc: cfg.controller.joint_max_acc,
        });
        let shared = Arc::new(Mutex::new(Shared {
            state: RobotState::default(),
            history: vec![RobotState::default(); HISTORY],
            inputs: Inputs {
                slider: 1.0,
                ..Default::default()
            },
            pending: VecDeque::new(),
            messages: Vec::new(),
            contacts: Vec::new(),
            owners: HashMap::new(),
        }));
        let (cmd_tx, cmd_rx) = mpsc::channel::<Cmd>();
        let (tick_tx, tick_rx) = watch::channel(0u64);
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(LoopStats::default()));
        let thread = {
            let (shared, stop, stats, ccfg) = (
                shared.clone(),
                stop.clone(),
                stats.clone(),
                cfg.controller.clone(),
            );
            std::thread::Builder::new()
                .name("ur-emulator-500hz".into())
                .spawn(move || {
                    control_loop(ccfg, kin, monitor, shared, cmd_rx, tick_tx, stop, stats)
                })?
        };
        // wait for the first published state
        let mut rx = tick_rx.clone();
        let _ = rx.changed().await;
        let dashboard_addr = dash.local_addr()?;
        {
            let cmd = cmd_tx.clone();
            tokio::spawn(async move {
                while let Ok((sock, _)) = dash.accept().await {
                    tokio::spawn(dashboard_conn(sock, cmd.clone()));
                }
            });
        }
        let mut script_addrs = Vec::new();
        let mut read_only_addrs = Vec::new();
        let listeners = scripts
            .into_iter()
            .enumerate()
            .map(|(i, l)| (i, l, true))
            .chain(
                read_only
                    .into_iter()
                    .enumerate()
                    .map(|(i, l)| (i, l, false)),
            );
        for (i, l, accepts_script) in listeners {
            if accepts_script {
                script_addrs.push(l.local_addr()?);
            } else {
                read_only_addrs.push(l.local_addr()?);
            }
            let stream = if i >= 2 {
                StateStream::Realtime
            } else {
                StateStream::RobotState
            };
            let (cmd, shared, tick, data) = (
                cmd_tx.clone(),
                shared.clone(),
                tick_rx.clone(),
                robot_data.clone(),
            );
            tokio::spawn(async move {
                while let Ok((sock, _)) = l.accept().await {
                    let _ = sock.set_nodelay(true);
                    let c = accepts_script.then(|| cmd.clone());
                    tokio::spawn(script_conn(
                        sock,
                        c,
                        stream,
                        shared.clone(),
                        tick.clone(),
                        data.clone(),
                    ));
                }
            });
        }
        let rtde_addr = rtde.local_addr()?;
        {
            let shared = shared.clone();
            tokio::spawn(async move {
                let mut next_id = 1u64;
                while let Ok((sock, _)) = rtde.accept().await {
                    let _ = sock.set_nodelay(true);
                    tokio::spawn(rtde_conn(sock, next_id, shared.clone(), tick_rx.clone()));
                    next_id += 1;
                }
            });
        }
        Ok(EmulatorHandle {
            dashboard_addr,
            script_addrs,
            read_only_addrs,
            rtde_addr,
            shared,
            cmd: cmd_tx,
            stop,
            thread: Some(thread),
            stats,
            runtime: None,
        })
    }
}

impl EmulatorHandle {
    /// Ground truth: the controller state of the last cycle.
    pub fn state(&self) -> RobotState {
        self.shared.lock().map(|s| s.state).unwrap_or_default()
    }

    /// Every text message so far (script errors, textmsg, safety events), oldest first.
    pub fn messages(&self) -> Vec<TextMsg> {
        self.shared
            .lock()
            .map(|s| s.messages.iter().map(|(_, m)| m.clone()).collect())
            .unwrap_or_default()
    }

    /// Every protective stop caused by contact, with the contact pairs.
    pub fn contact_log(&self) -> Vec<ContactEvent> {
        self.shared
            .lock()
            .map(|s| s.contacts.clone())
            .unwrap_or_default()
    }

    /// Submits URScript as if sent to a script port.
    pub fn submit_script(&self, text: &str) {
        let _ = self.cmd.send(Cmd::Script(text.to_string()));
    }

    /// Runs a dashboard command in-process.
    pub async fn dashboard(&self, line: &str) -> String {
        let (tx, rx) = oneshot::channel();
        if self.cmd.send(Cmd::Dashboard(line.to_string(), tx)).is_err() {
            return String::new();
        }
        rx.await.map(|r| r.0).unwrap_or_default()
    }

    /// Runs `f` on the controller inside the control thread (between cycles).
    pub fn with_controller(&self, f: impl FnOnce(&mut Controller) + Send + 'static) {
        let _ = self.cmd.send(Cmd::Call(Box::new(f)));
    }

    pub fn loop_stats(&self) -> LoopStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Stops the control thread and every server.
    pub fn shutdown(mut self) {
        self.stop_all();
    }

    fn stop_all(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(rt) = self.runtime.take() {
            // not a plain drop: that blocks, and panics when called from async code
            rt.shutdown_background();
        }
    }
}

impl Drop for EmulatorHandle {
    fn drop(&mut self) {
        self.stop_all();
    }
}

#[allow(clippy::too_many_arguments)]
fn control_loop(
    cfg: ControllerConfig,
    kin: Box<dyn ArmKinematics>,
    monitor: Option<Box<dyn ContactMonitor>>,
    shared: Arc<Mutex<Shared>>,
    cmds: mpsc::Receiver<Cmd>,
    tick: watch::Sender<u64>,
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<LoopStats>>,
) {
    let mut c = Controller::new(cfg, kin, monitor);
    let mut seen_msgs = 0u64;
    let mut seen_contacts = 0usize;
    let period = Duration::from_secs_f64(DT);
    let start = Instant::now();
    let mut n: u32 = 0;
    let mut busy = vec![0.0f64; 10_000];
    let mut late = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let t0 = Instant::now();
        while let Ok(cmd) = cmds.try_recv() {
            match cmd {
                Cmd::Dashboard(line, reply) => {
                    let r = dashboard::handle(&mut c, &line);
                    let _ = reply.send(r);
                }
                Cmd::Script(text) => {
                    let _ = c.submit_script(&text);
                }
                Cmd::Call(f) => f(&mut c),
            }
        }
        if let Ok(mut s) = shared.lock() {
            // the packages that arrived before the next cycle's nominal start: all of them
            // when the loop is on time, only the ones this cycle would have seen when it is
            // catching up after a stall
            let next_start = start + period * n.wrapping_add(1);
            let s = &mut *s;
            while s.pending.front().is_some_and(|(t, _)| *t < next_start) {
                s.apply_oldest_pending();
            }
            s.inputs.apply(&mut c.st);
        }
        c.step();
        if let Ok(mut s) = shared.lock() {
            s.state = c.st;
            s.history[(c.st.cycle as usize) % HISTORY] = c.st;
            if c.message_count != seen_msgs {
                let new = (c.message_count - seen_msgs).min(c.messages.len() as u64) as usize;
                let skip = c.messages.len() - new;
                for m in c.messages.iter().skip(skip) {
                    seen_msgs += 1;
                    s.messages.push((seen_msgs, m.clone()));
                }
                seen_msgs = c.message_count;
            }
            if c.contact_log.len() != seen_contacts {
                s.contacts
                    .extend_from_slice(&c.contact_log[seen_contacts..]);
                seen_contacts = c.contact_log.len();
            }
        }
        tick.send_replace(c.st.cycle);
        let used = t0.elapsed().as_secs_f64();
        c.st.execution_time = used;
        let len = busy.len();
        busy[(n as usize) % len] = used;
        n = n.wrapping_add(1);
        if n.is_multiple_of(500) {
            if let Ok(mut st) = stats.lock() {
                st.busy.clear();
                st.busy
                    .extend_from_slice(&busy[..(n as usize).min(busy.len())]);
                st.late_cycles = late;
            }
        }
        // absolute deadlines: no drift, a late cycle does not shift the following ones
        let deadline = start + period * n;
        let now = Instant::now();
        if now < deadline {
            std::thread::sleep(deadline - now);
        } else if now > deadline + Duration::from_millis(1) {
            late += 1;
        }
    }
}

async fn dashboard_conn(sock: TcpStream, cmd: mpsc::Sender<Cmd>) {
    let (r, mut w) = sock.into_split();
    if w.write_all(format!("{}\n", dashboard::GREETING).as_bytes())
        .await
        .is_err()
    {
        return;
    }
    let mut lines = BufReader::new(r).lines();
    while let Ok(Some(line)) = lines.next_line().await {
        if line.trim().is_empty() {
            continue;
        }
        let (tx, rx) = oneshot::channel();
        if cmd.send(Cmd::Dashboard(line, tx)).is_err() {
            return;
        }
        let Ok((reply, close)) = rx.await else { return };
        if w.write_all(format!("{reply}\n").as_bytes()).await.is_err() || close {
            return;
        }
    }
}

/// Whether `text` is an incomplete program (a block still open at the end).
fn incomplete(text: &str) -> bool {
    matches!(super::script::parse(text), Err(e) if e.message.contains("missing 'end'"))
}

/// What a script port streams to its clients.
#[derive(Clone, Copy, Debug, PartialEq)]
enum StateStream {
    /// Primary/secondary: version message at connect, robot state at 10 Hz.
    RobotState,
    /// Real-time interface at 500 Hz.
    Realtime,
}

/// Streams state messages on a script port until the client goes away.
async fn state_writer(
    mut w: tokio::net::tcp::OwnedWriteHalf,
    stream: StateStream,
    shared: Arc<Mutex<Shared>>,
    mut tick: watch::Receiver<u64>,
    data: Arc<RobotConfigData>,
) {
    let mut buf = Vec::with_capacity(2048);
    let mut one = Vec::with_capacity(REALTIME_SIZE);
    if stream == StateStream::RobotState {
        let st = shared.lock().map(|s| s.state).unwrap_or_default();
        let v = URCONTROL_VERSION;
        let msg = version_message(
            &st,
            v.major as u8,
            v.minor as u8,
            v.bugfix as i32,
            v.build as i32,
        );
        if w.write_all(&msg).await.is_err() {
            return;
        }
    }
    // 10 Hz = every 50th 2 ms cycle
    let every = if stream == StateStream::Realtime {
        1
    } else {
        50
    };
    let mut last: Option<u64> = None;
    while tick.changed().await.is_ok() {
        let cycle = *tick.borrow_and_update();
        if last.is_some_and(|l| cycle < l + every) {
            continue;
        }
        match stream {
            StateStream::RobotState => {
                last = Some(cycle - cycle % every);
                let Ok(st) = shared.lock().map(|s| s.state) else {
                    return;
                };
                robot_state_message(&st, &data, &mut buf);
            }
            StateStream::Realtime => {
                // one message per control cycle: a late wake-up sends the missed cycles
                // from the state history (older than HISTORY: skipped, as a real controller
                // skips when short of time)
                let from = match last {
                    Some(l) => (l + 1).max(cycle.saturating_sub(HISTORY as u64 - 1)),
                    None => cycle,
                };
                last = Some(cycle);
                buf.clear();
                let Ok(s) = shared.lock() else { return };
                for c in from..=cycle {
                    let st = &s.history[(c as usize) % HISTORY];
                    if st.cycle == c {
                        realtime_message(st, &mut one);
                        buf.extend_from_slice(&one);
                    }
                }
            }
        }
        if !buf.is_empty() && w.write_all(&buf).await.is_err() {
            return;
        }
    }
}

async fn script_conn(
    sock: TcpStream,
    cmd: Option<mpsc::Sender<Cmd>>,
    stream: StateStream,
    shared: Arc<Mutex<Shared>>,
    tick: watch::Receiver<u64>,
    data: Arc<RobotConfigData>,
) {
    let (r, w) = sock.into_split();
    let writer = tokio::spawn(state_writer(w, stream, shared, tick, data));
    let Some(cmd) = cmd else {
        // read-only port: drain and ignore what the client sends
        let mut r = r;
        let mut sink = [0u8; 1024];
        while matches!(tokio::io::AsyncReadExt::read(&mut r, &mut sink).await, Ok(n) if n > 0) {}
        writer.abort();
        return;
    };
    let mut lines = BufReader::new(r).lines();
    let mut buf = String::new();
    while let Ok(Some(line)) = lines.next_line().await {
        buf.push_str(&line);
        buf.push('\n');
        if buf.trim().is_empty() {
            buf.clear();
            continue;
        }
        if !incomplete(&buf) {
            let _ = cmd.send(Cmd::Script(std::mem::take(&mut buf)));
        }
    }
    if !buf.trim().is_empty() {
        let _ = cmd.send(Cmd::Script(buf));
    }
    writer.abort();
}

struct OutRecipe {
    id: u8,
    fields: Vec<(Out, VarType)>,
    frequency: f64,
}

async fn rtde_conn(
    sock: TcpStream,
    conn_id: u64,
    shared: Arc<Mutex<Shared>>,
    mut tick: watch::Receiver<u64>,
) {
    let (mut r, mut w) = sock.into_split();
    let (in_tx, mut in_rx) = tokio::sync::mpsc::channel::<(u8, Vec<u8>, Instant)>(64);
    // reader task: decodes client packages, forwards them
    let reader = tokio::spawn(async move {
        let mut buf = Vec::new();
        loop {
            match read_package(&mut r, &mut buf).await {
                Ok(t) => {
                    if in_tx.send((t, buf.clone(), Instant::now())).await.is_err() {
                        return;
                    }
                }
                Err(_) => return,
            }
        }
    });
    let mut version = ProtocolVersion::V1;
    let mut out: Option<OutRecipe> = None;
    let mut inputs: HashMap<u8, Vec<(In, VarType)>> = HashMap::new();
    let mut next_in_id = 1u8;
    let mut streaming = false;
    let mut wbuf: Vec<u8> = Vec::with_capacity(4096);
    let mut wall: Vec<u8> = Vec::with_capacity(16384);
    let mut last_msg = shared.lock().map(|s| s.messages.len()).unwrap_or(0);
    let mut last_sent_cycle = 0u64;
    let mut acc = 0.0f64;
    'conn: loop {
        tokio::select! {
            pkg = in_rx.recv() => {
                let Some((t, payload, arrived)) = pkg else { break 'conn };
                let p = match ClientPackage::decode(t, &payload, version) {
                    Ok(p) => p,
                    Err(e) => {
                        tracing::debug!("rtde: bad package from client {conn_id}: {e}");
                        continue;
                    }
                };
                let reply = match p {
                    ClientPackage::RequestProtocolVersion(v) => {
                        let ok = ProtocolVersion::from_u16(v);
                        if let Ok(v) = ok {
                            version = v;
                        }
                        Some(RobotPackage::ProtocolVersionAccepted(ok.is_ok()))
                    }
                    ClientPackage::GetUrControlVersion => Some(RobotPackage::UrControlVersion(URCONTROL_VERSION)),
                    ClientPackage::TextMessage(m) => {
                        tracing::info!(source = %m.source, "rtde client message: {}", m.message);
                        None
                    }
                    ClientPackage::SetupOutputs { frequency, variables } => {
                        // Clients such as ur_rtde end the name list with a comma; the
                        // controller ignores the empty name that leaves.
                        let variables: Vec<String> = variables.into_iter().filter(|v| !v.trim().is_empty()).collect();
                        let f = frequency.unwrap_or(125.0);
                        let mut fields = Vec::new();
                        let mut reply_fields = Vec::new();
                        for v in &variables {
                            match resolve_output(v.trim()) {
                                Some((o, ty)) => {
                                    fields.push((o, ty));
                                    reply_fields.push(SetupField::Type(ty));
                                }
                                None => reply_fields.push(SetupField::NotFound),
                            }
                        }
                        let ok = fields.len() == variables.len() && f > 0.0 && f <= URCONTROL_VERSION.max_frequency() && !variables.is_empty();
                        if ok {
                            out = Some(OutRecipe { id: 1, fields, frequency: f });
                        }
                        let recipe_id = if version == ProtocolVersion::V2 { Some(if ok { 1 } else { 0 }) } else { None };
                        Some(RobotPackage::SetupOutputs { recipe_id, fields: reply_fields })
                    }
                    ClientPackage::SetupInputs { variables } => {
                        let variables: Vec<String> = variables.into_iter().filter(|v| !v.trim().is_empty()).collect();
                        let mut fields = Vec::new();
                        let mut reply_fields = Vec::new();
                        if let Ok(s) = shared.lock() {
                            for v in &variables {
                                let v = v.trim();
                                match resolve_input(v) {
                                    Some(_) if s.owners.get(v).is_some_and(|o| *o != conn_id) => reply_fields.push(SetupField::InUse),
                                    Some((i, ty)) => {
                                        fields.push((i, ty));
                                        reply_fields.push(SetupField::Type(ty));
                                    }
                                    None => reply_fields.push(SetupField::NotFound),
                                }
                            }
                        }
                        let ok = fields.len() == variables.len() && !variables.is_empty();
                        let id = if ok {
                            if let Ok(mut s) = shared.lock() {
                                for v in &variables {
                                    s.owners.insert(v.trim().to_string(), conn_id);
                                }
                            }
                            let id = next_in_id;
                            inputs.insert(id, fields);
                            next_in_id = next_in_id.wrapping_add(1).max(1);
                            id
                        } else {
                            0
                        };
                        Some(RobotPackage::SetupInputs { recipe_id: id, fields: reply_fields })
                    }
                    ClientPackage::Start => {
                        streaming = out.is_some();
                        acc = 1.0 - 1e-9;
                        last_sent_cycle = *tick.borrow();
                        Some(RobotPackage::Start(streaming))
                    }
                    ClientPackage::Pause => {
                        streaming = false;
                        Some(RobotPackage::Pause(true))
                    }
                    ClientPackage::Data { recipe_id, payload } => {
                        if let Some(fields) = inputs.get(&recipe_id) {
                            let mut cur: &[u8] = &payload;
                            let mut vals = Vec::with_capacity(fields.len());
                            for (_, ty) in fields {
                                match RV::decode(*ty, &mut cur) {
                                    Ok(v) => vals.push(v),
                                    Err(_) => break,
                                }
                            }
                            if vals.len() == fields.len() && cur.is_empty() {
                                if let Ok(mut s) = shared.lock() {
                                    let s = &mut *s;
                                    if s.pending.len() >= PENDING_MAX {
                                        s.apply_oldest_pending();
                                    }
                                    let set = fields.iter().map(|(f, _)| *f).zip(vals).collect();
                                    s.pending.push_back((arrived, set));
                                }
                            } else {
                                tracing::debug!("rtde: input package for recipe {recipe_id} has the wrong size");
                            }
                        }
                        None
                    }
                };
                if let Some(rp) = reply {
                    if rp.encode_into(version, &mut wbuf).is_err() || w.write_all(&wbuf).await.is_err() {
                        break 'conn;
                    }
                }
            }
            changed = tick.changed() => {
                if changed.is_err() {
                    break 'conn;
                }
                let cycle = *tick.borrow_and_update();
                // text messages (script errors etc.) go to every client
                let msgs: Vec<TextMsg> = match shared.lock() {
                    Ok(s) if s.messages.len() > last_msg => {
                        let m = s.messages[last_msg..].iter().map(|(_, m)| m.clone()).collect();
                        last_msg = s.messages.len();
                        m
                    }
                    _ => Vec::new(),
                };
                for m in msgs {
                    let tm = RobotPackage::TextMessage(TextMessage { level: MessageLevel::from_u8(m.level), message: m.message.chars().take(250).collect(), source: m.source.chars().take(250).collect() });
                    if tm.encode_into(version, &mut wbuf).is_ok() && w.write_all(&wbuf).await.is_err() {
                        break 'conn;
                    }
                }
                let Some(rec) = &out else { continue };
                if !streaming {
                    continue;
                }
                // decimate the 500 Hz cycle to the recipe frequency; a late wake-up sends
                // the missed packages from the state history (older than HISTORY: skipped)
                let from = last_sent_cycle.max(cycle.saturating_sub(HISTORY as u64 - 1)) + 1;
                last_sent_cycle = cycle;
                wall.clear();
                {
                    let Ok(s) = shared.lock() else { break 'conn };
                    for c in from..=cycle {
                        acc += rec.frequency * DT;
                        if acc + 1e-9 < 1.0 {
                            continue;
                        }
                        acc -= 1.0;
                        let st = &s.history[(c as usize) % HISTORY];
                        if st.cycle != c {
                            continue;
                        }
                        begin_data(&mut wbuf, if version == ProtocolVersion::V2 { Some(rec.id) } else { None });
                        for (o, ty) in &rec.fields {
                            encode_output(*o, *ty, st, &mut wbuf);
                        }
                        if finish_data(&mut wbuf).is_err() {
                            break;
                        }
                        wall.extend_from_slice(&wbuf);
                    }
                }
                if !wall.is_empty() && w.write_all(&wall).await.is_err() {
                    break 'conn;
                }
            }
        }
    }
    reader.abort();
    if let Ok(mut s) = shared.lock() {
        s.owners.retain(|_, o| *o != conn_id);
    }
}
