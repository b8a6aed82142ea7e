//! RTDE client: handshake (protocol v2 with fallback to v1, controller version, typed output and
//! input recipes, start), a background task that always drains the socket and publishes the
//! newest output state through a `tokio::sync::watch`, input writes, text messages as `tracing`
//! events, and reconnection with exponential backoff that re-sends the recipes and resumes.

use super::codec::{
    self, read_package, ClientPackage, CodecError, ControllerVersion, MessageLevel,
    ProtocolVersion, ReadError, RobotPackage, SetupField, TextMessage,
};
use super::recipe::{validate_fields, Direction, Recipe, RecipeError};
use super::types::VarType;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncWriteExt, BufReader};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::TcpStream;
use tokio::sync::{broadcast, mpsc, watch};

/// Reconnection policy: exponential backoff from `initial` doubling up to `max`.
#[derive(Debug, Clone)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
    /// `None`: retry forever.
    pub max_attempts: Option<u32>,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            initial: Duration::from_millis(50),
            max: Duration::from_secs(2),
            max_attempts: None,
        }
    }
}

impl Backoff {
    /// Delay before attempt `n` (1-based).
    pub fn delay(&self, n: u32) -> Duration {
        let f = 2u32.saturating_pow(n.saturating_sub(1).min(16));
        self.initial.saturating_mul(f).min(self.max)
    }
}

/// RTDE connection settings.
#[derive(Debug, Clone)]
pub struct RtdeConfig {
    /// `host:port` of the controller (port 30004 on a robot).
    pub addr: String,
    /// Output frequency in Hz (1..=500 e-Series, 1..=125 CB3). Ignored by v1 controllers.
    pub frequency: f64,
    /// Highest protocol version to ask for; the client steps down to 1 when refused.
    pub max_protocol: ProtocolVersion,
    pub connect_timeout: Duration,
    /// How long to wait for each handshake reply.
    pub reply_timeout: Duration,
    /// After this long without any package while streaming, the connection is deemed dead.
    pub stall_timeout: Duration,
    pub reconnect: Backoff,
}

impl RtdeConfig {
    pub fn new(addr: impl Into<String>) -> Self {
        RtdeConfig {
            addr: addr.into(),
            frequency: 500.0,
            max_protocol: ProtocolVersion::V2,
            connect_timeout: Duration::from_secs(2),
            reply_timeout: Duration::from_secs(2),
            stall_timeout: Duration::from_secs(1),
            reconnect: Backoff::default(),
        }
    }
}

/// Everything that can go wrong with RTDE.
#[derive(Debug, thiserror::Error)]
pub enum RtdeError {
    #[error("RTDE connect to {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("RTDE i/o while {context}: {source}")]
    Io {
        context: &'static str,
        source: std::io::Error,
    },
    #[error("RTDE: timed out after {0:?} waiting for {1}")]
    Timeout(Duration, &'static str),
    #[error("RTDE: controller refused every protocol version asked for ({asked:?})")]
    VersionRefused { asked: Vec<u16> },
    #[error("RTDE: controller version {0} is older than 3.2.19171 and not supported")]
    ControllerTooOld(ControllerVersion),
    #[error(
        "RTDE: output frequency {requested} Hz is outside 1..={max} Hz for controller {version}"
    )]
    Frequency {
        requested: f64,
        max: f64,
        version: ControllerVersion,
    },
    #[error("RTDE {direction:?} setup: variables not found on the controller: {names:?}")]
    NotFound {
        direction: Direction,
        names: Vec<String>,
    },
    #[error(
        "RTDE input setup: variables already owned by another RTDE client (IN_USE): {names:?}"
    )]
    InUse { names: Vec<String> },
    #[error("RTDE {direction:?} setup: controller reports {name:?} as {reported}, the recipe declares {declared}")]
    TypeMismatch {
        direction: Direction,
        name: String,
        reported: String,
        declared: VarType,
    },
    #[error(
        "RTDE {direction:?} setup: asked for {asked} variables, controller returned {got} types"
    )]
    SetupCount {
        direction: Direction,
        asked: usize,
        got: usize,
    },
    #[error(transparent)]
    Recipe(#[from] RecipeError),
    #[error("RTDE malformed package: {0}")]
    Codec(#[from] CodecError),
    #[error("RTDE read: {0}")]
    Read(#[from] ReadError),
    #[error("RTDE: expected a '{expected}' package, got '{got}'")]
    Unexpected { expected: char, got: char },
    #[error("RTDE: controller refused {0}")]
    Refused(&'static str),
    #[error("RTDE: data package with output recipe id {got}, expected {expected}")]
    WrongRecipeId { expected: u8, got: u8 },
    #[error("RTDE: not connected (reconnecting)")]
    Disconnected,
    #[error("RTDE client closed: {0}")]
    Closed(String),
    #[error("RTDE: input recipe {0:?} was not registered at connect")]
    UnknownInputRecipe(Vec<&'static str>),
}

impl RtdeError {
    /// Errors a reconnect cannot fix (the recipe or controller is wrong).
    pub fn is_fatal(&self) -> bool {
        matches!(
            self,
            RtdeError::VersionRefused { .. }
                | RtdeError::ControllerTooOld(_)
                | RtdeError::Frequency { .. }
                | RtdeError::NotFound { .. }
                | RtdeError::InUse { .. }
                | RtdeError::TypeMismatch { .. }
                | RtdeError::SetupCount { .. }
                | RtdeError::Recipe(_)
        )
    }
}

/// The newest output state.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot<O> {
    pub data: O,
    /// Data packages received since connect, over all reconnections (0: none yet).
    pub seq: u64,
    /// When the package was decoded.
    pub received: Instant,
}

/// Packages kept for [`RtdeClient::subscribe_all`] receivers: 4 s at 500 Hz.
const EVERY_CAPACITY: usize = 2048;

/// Where the reader publishes each output package: the newest-state watch and the lossless
/// broadcast.
struct StateTx<O> {
    newest: watch::Sender<Snapshot<O>>,
    every: broadcast::Sender<Snapshot<O>>,
}

impl<O: Recipe> StateTx<O> {
    fn publish(&self, s: Snapshot<O>) {
        self.newest.send_replace(s);
        // no receiver is not an error: nobody is recording
        let _ = self.every.send(s);
    }
}

/// State of the link, published on a watch channel.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkState {
    Connected {
        protocol: ProtocolVersion,
        controller: ControllerVersion,
    },
    Reconnecting {
        attempt: u32,
        error: String,
    },
    Closed {
        error: String,
    },
}

/// Counters of the background reader.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct RtdeStats {
    pub packages: u64,
    pub text_messages: u64,
    pub reconnects: u64,
    pub unexpected: u64,
}

/// Declares an input recipe at connect time; see [`RtdeClient::connect`].
#[derive(Debug, Clone, Copy)]
pub struct InputSpec {
    fields: &'static [(&'static str, VarType)],
}

impl InputSpec {
    pub fn of<I: Recipe>() -> Self {
        InputSpec { fields: I::FIELDS }
    }
}

struct Established {
    reader: BufReader<OwnedReadHalf>,
    writer: OwnedWriteHalf,
    protocol: ProtocolVersion,
    controller: ControllerVersion,
    output_id: Option<u8>,
    input_ids: Vec<u8>,
}

struct Shared {
    writer: tokio::sync::Mutex<Option<OwnedWriteHalf>>,
    input_fields: Vec<&'static [(&'static str, VarType)]>,
    input_ids: Vec<AtomicU8>,
    protocol: AtomicU16,
    controller: Mutex<Option<ControllerVersion>>,
    connected: AtomicBool,
    packages: AtomicU64,
    text_messages: AtomicU64,
    reconnects: AtomicU64,
    unexpected: AtomicU64,
    replies: tokio::sync::Mutex<mpsc::UnboundedReceiver<RobotPackage>>,
}

/// An RTDE connection with typed output recipe `O`.
pub struct RtdeClient<O: Recipe> {
    shared: Arc<Shared>,
    state: watch::Receiver<Snapshot<O>>,
    every: broadcast::Sender<Snapshot<O>>,
    link: watch::Receiver<LinkState>,
    shutdown: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
    config: RtdeConfig,
}

fn log_text(m: &TextMessage) {
    match m.level {
        MessageLevel::Exception | MessageLevel::Error => {
            tracing::error!(target: "rtde", source = %m.source, "{}", m.message)
        }
        MessageLevel::Warning => {
            tracing::warn!(target: "rtde", source = %m.source, "{}", m.message)
        }
        _ => tracing::info!(target: "rtde", source = %m.source, "{}", m.message),
    }
}

async fn send(
    w: &mut OwnedWriteHalf,
    p: &ClientPackage,
    v: ProtocolVersion,
) -> Result<(), RtdeError> {
    let bytes = p.encode(v)?;
    w.write_all(&bytes).await.map_err(|source| RtdeError::Io {
        context: "sending a handshake package",
        source,
    })
}

/// Reads until a package of type `want` arrives (text messages are logged, stray data packages
/// skipped), with a timeout.
async fn expect(
    r: &mut BufReader<OwnedReadHalf>,
    buf: &mut Vec<u8>,
    want: u8,
    v: ProtocolVersion,
    timeout: Duration,
    what: &'static str,
) -> Result<RobotPackage, RtdeError> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let t = tokio::time::timeout_at(deadline, read_package(r, buf))
            .await
            .map_err(|_| RtdeError::Timeout(timeout, what))??;
        match t {
            codec::ptype::TEXT_MESSAGE => {
                if let RobotPackage::TextMessage(m) = RobotPackage::decode(t, buf, v)? {
                    log_text(&m);
                }
            }
            codec::ptype::DATA_PACKAGE if want != t => {}
            _ if t == want => return Ok(RobotPackage::decode(t, buf, v)?),
            _ => {
                return Err(RtdeError::Unexpected {
                    expected: want as char,
                    got: t as char,
                })
            }
        }
    }
}

fn check_setup(
    direction: Direction,
    fields: &[(&'static str, VarType)],
    reply: &[SetupField],
) -> Result<(), RtdeError> {
    if reply.len() != fields.len() {
        return Err(RtdeError::SetupCount {
            direction,
            asked: fields.len(),
            got: reply.len(),
        });
    }
    let pick = |want: SetupField| -> Vec<String> {
        fields
            .iter()
            .zip(reply)
            .filter(|(_, r)| **r == want)
            .map(|((n, _), _)| n.to_string())
            .collect()
    };
    let nf = pick(SetupField::NotFound);
    if !nf.is_empty() {
        return Err(RtdeError::NotFound {
            direction,
            names: nf,
        });
    }
    let iu = pick(SetupField::InUse);
    if !iu.is_empty() {
        return Err(RtdeError::InUse { names: iu });
    }
    for ((name, declared), r) in fields.iter().zip(reply) {
        if *r != SetupField::Type(*declared) {
            return Err(RtdeError::TypeMismatch {
                direction,
                name: name.to_string(),
                reported: r.name().to_string(),
                declared: *declared,
            });
        }
    }
    Ok(())
}

async fn handshake(
    cfg: &RtdeConfig,
    outputs: &[(&'static str, VarType)],
    inputs: &[&'static [(&'static str, VarType)]],
) -> Result<Established, RtdeError> {
    let stream = tokio::time::timeout(cfg.connect_timeout, TcpStream::connect(&cfg.addr))
        .await
        .map_err(|_| RtdeError::Timeout(cfg.connect_timeout, "the TCP connection"))?
        .map_err(|source| RtdeError::Connect {
            addr: cfg.addr.clone(),
            source,
        })?;
    stream.set_nodelay(true).map_err(|source| RtdeError::Io {
        context: "setting TCP_NODELAY",
        source,
    })?;
    let (r, mut w) = stream.into_split();
    let mut r = BufReader::with_capacity(1 << 16, r);
    let mut buf = Vec::with_capacity(4096);
    let to = cfg.reply_timeout;

    // 1. protocol version, highest first
    let mut protocol = None;
    let mut asked = Vec::new();
    for v in (1..=cfg.max_protocol.as_u16()).rev() {
        asked.push(v);
        let pv = ProtocolVersion::from_u16(v)?;
        send(&mut w, &ClientPackage::RequestProtocolVersion(v), pv).await?;
        let rep = expect(&mut r, &mut buf, b'V', pv, to, "the protocol version reply").await?;
        if rep == RobotPackage::ProtocolVersionAccepted(true) {
            protocol = Some(pv);
            break;
        }
        tracing::debug!(target: "rtde", "controller refused protocol version {v}");
    }
    let protocol = protocol.ok_or(RtdeError::VersionRefused { asked })?;

    // 2. controller version
    send(&mut w, &ClientPackage::GetUrControlVersion, protocol).await?;
    let RobotPackage::UrControlVersion(controller) = expect(
        &mut r,
        &mut buf,
        b'v',
        protocol,
        to,
        "the controller version",
    )
    .await?
    else {
        unreachable!("expect returns the asked type")
    };
    // the same rule as UR's Python client: CB3 older than 3.2.19171 is refused
    if controller.major == 3 && controller.minor <= 2 && controller.bugfix < 19171 {
        return Err(RtdeError::ControllerTooOld(controller));
    }
    let max = controller.max_frequency();
    if !(cfg.frequency >= 1.0 && cfg.frequency <= max) {
        return Err(RtdeError::Frequency {
            requested: cfg.frequency,
            max,
            version: controller,
        });
    }

    // 3. outputs
    let variables: Vec<String> = outputs.iter().map(|(n, _)| n.to_string()).collect();
    let frequency = (protocol == ProtocolVersion::V2).then_some(cfg.frequency);
    send(
        &mut w,
        &ClientPackage::SetupOutputs {
            frequency,
            variables,
        },
        protocol,
    )
    .await?;
    let RobotPackage::SetupOutputs { recipe_id, fields } = expect(
        &mut r,
        &mut buf,
        b'O',
        protocol,
        to,
        "the output setup reply",
    )
    .await?
    else {
        unreachable!()
    };
    check_setup(Direction::Output, outputs, &fields)?;

    // 4. inputs, one recipe each
    let mut input_ids = Vec::new();
    for inp in inputs {
        let variables = inp.iter().map(|(n, _)| n.to_string()).collect();
        send(&mut w, &ClientPackage::SetupInputs { variables }, protocol).await?;
        let RobotPackage::SetupInputs { recipe_id, fields } = expect(
            &mut r,
            &mut buf,
            b'I',
            protocol,
            to,
            "the input setup reply",
        )
        .await?
        else {
            unreachable!()
        };
        check_setup(Direction::Input, inp, &fields)?;
        input_ids.push(recipe_id);
    }

    // 5. start
    send(&mut w, &ClientPackage::Start, protocol).await?;
    match expect(&mut r, &mut buf, b'S', protocol, to, "the start reply").await? {
        RobotPackage::Start(true) => {}
        _ => return Err(RtdeError::Refused("start")),
    }
    Ok(Established {
        reader: r,
        writer: w,
        protocol,
        controller,
        output_id: recipe_id,
        input_ids,
    })
}

impl<O: Recipe> RtdeClient<O> {
    /// Connects, negotiates, sets up the output recipe `O` and the given input recipes, starts
    /// streaming and spawns the background reader. Errors during this first connect are
    /// returned; later connection losses are handled by reconnecting (see [`LinkState`]).
    pub async fn connect(config: RtdeConfig, inputs: &[InputSpec]) -> Result<Self, RtdeError> {
        validate_fields(O::FIELDS, Direction::Output)?;
        for i in inputs {
            validate_fields(i.fields, Direction::Input)?;
        }
        let input_fields: Vec<_> = inputs.iter().map(|i| i.fields).collect();
        let est = handshake(&config, O::FIELDS, &input_fields).await?;
        let (reply_tx, reply_rx) = mpsc::unbounded_channel();
        let shared = Arc::new(Shared {
            writer: tokio::sync::Mutex::new(None),
            input_ids: est.input_ids.iter().map(|&i| AtomicU8::new(i)).collect(),
            input_fields,
            protocol: AtomicU16::new(est.protocol.as_u16()),
            controller: Mutex::new(Some(est.controller)),
            connected: AtomicBool::new(true),
            packages: AtomicU64::new(0),
            text_messages: AtomicU64::new(0),
            reconnects: AtomicU64::new(0),
            unexpected: AtomicU64::new(0),
            replies: tokio::sync::Mutex::new(reply_rx),
        });
        let (newest, state) = watch::channel(Snapshot {
            data: O::default(),
            seq: 0,
            received: Instant::now(),
        });
        let (every, _) = broadcast::channel(EVERY_CAPACITY);
        let state_tx = StateTx {
            newest,
            every: every.clone(),
        };
        let (link_tx, link) = watch::channel(LinkState::Connected {
            protocol: est.protocol,
            controller: est.controller,
        });
        let (shutdown, shutdown_rx) = watch::channel(false);
        let task = tokio::spawn(run::<O>(
            shared.clone(),
            config.clone(),
            est,
            state_tx,
            link_tx,
            reply_tx,
            shutdown_rx,
        ));
        Ok(RtdeClient {
            shared,
            state,
            every,
            link,
            shutdown,
            task,
            config,
        })
    }

    /// The newest output state.
    pub fn latest(&self) -> Snapshot<O> {
        *self.state.borrow()
    }

    /// A receiver of the newest output state (each `changed()` wakes on a new package).
    pub fn subscribe(&self) -> watch::Receiver<Snapshot<O>> {
        self.state.clone()
    }

    /// A receiver of every output package, in order: what a recorder needs, since the
    /// [`subscribe`](Self::subscribe) receiver keeps only the newest and a task that wakes late
    /// misses the packages in between. A receiver more than 2048 packages (4 s at 500 Hz)
    /// behind gets `RecvError::Lagged` with the number lost.
    pub fn subscribe_all(&self) -> broadcast::Receiver<Snapshot<O>> {
        self.every.subscribe()
    }

    /// A receiver of the link state.
    pub fn link(&self) -> watch::Receiver<LinkState> {
        self.link.clone()
    }

    pub fn is_connected(&self) -> bool {
        self.shared.connected.load(Ordering::Acquire)
    }

    /// Negotiated protocol version of the current (or last) connection.
    pub fn protocol(&self) -> ProtocolVersion {
        ProtocolVersion::from_u16(self.shared.protocol.load(Ordering::Acquire))
            .unwrap_or(ProtocolVersion::V1)
    }

    pub fn controller_version(&self) -> Option<ControllerVersion> {
        *self
            .shared
            .controller
            .lock()
            .unwrap_or_else(|e| e.into_inner())
    }

    pub fn config(&self) -> &RtdeConfig {
        &self.config
    }

    pub fn stats(&self) -> RtdeStats {
        let s = &self.shared;
        RtdeStats {
            packages: s.packages.load(Ordering::Relaxed),
            text_messages: s.text_messages.load(Ordering::Relaxed),
            reconnects: s.reconnects.load(Ordering::Relaxed),
            unexpected: s.unexpected.load(Ordering::Relaxed),
        }
    }

    /// Waits for a package newer than `seq` (or returns at once if there is one), with a timeout.
    pub async fn wait_newer(&self, seq: u64, timeout: Duration) -> Result<Snapshot<O>, RtdeError> {
        let mut rx = self.state.clone();
        let fut = async { rx.wait_for(|s| s.seq > seq).await.map(|s| *s) };
        match tokio::time::timeout(timeout, fut).await {
            Ok(Ok(s)) => Ok(s),
            Ok(Err(_)) => Err(RtdeError::Closed("reader task ended".into())),
            Err(_) => Err(RtdeError::Timeout(timeout, "a newer data package")),
        }
    }

    /// A writer for input recipe `I`, which must have been passed to [`connect`](Self::connect).
    pub fn input<I: Recipe>(&self) -> Result<InputWriter<I>, RtdeError> {
        let slot = self
            .shared
            .input_fields
            .iter()
            .position(|f| *f == I::FIELDS)
            .ok_or_else(|| {
                RtdeError::UnknownInputRecipe(I::FIELDS.iter().map(|f| f.0).collect())
            })?;
        Ok(InputWriter {
            shared: self.shared.clone(),
            slot,
            buf: Vec::with_capacity(codec::HEADER_LEN + 1 + I::encoded_len()),
            _p: PhantomData,
        })
    }

    async fn control(
        &self,
        p: ClientPackage,
        want: u8,
        what: &'static str,
    ) -> Result<bool, RtdeError> {
        let mut replies = self.shared.replies.lock().await;
        while replies.try_recv().is_ok() {}
        {
            let mut w = self.shared.writer.lock().await;
            let w = w.as_mut().ok_or(RtdeError::Disconnected)?;
            send(w, &p, self.protocol()).await?;
        }
        let to = self.config.reply_timeout;
        loop {
            let r = tokio::time::timeout(to, replies.recv())
                .await
                .map_err(|_| RtdeError::Timeout(to, what))?
                .ok_or_else(|| RtdeError::Closed("reader task ended".into()))?;
            match r {
                RobotPackage::Start(a) if want == b'S' => return Ok(a),
                RobotPackage::Pause(a) if want == b'P' => return Ok(a),
                _ => {}
            }
        }
    }

    /// Pauses the output stream (`P`).
    pub async fn pause(&self) -> Result<(), RtdeError> {
        if self
            .control(ClientPackage::Pause, b'P', "the pause reply")
            .await?
        {
            Ok(())
        } else {
            Err(RtdeError::Refused("pause"))
        }
    }

    /// Resumes the output stream (`S`).
    pub async fn start(&self) -> Result<(), RtdeError> {
        if self
            .control(ClientPackage::Start, b'S', "the start reply")
            .await?
        {
            Ok(())
        } else {
            Err(RtdeError::Refused("start"))
        }
    }

    /// Closes the connection and stops the background task.
    pub async fn close(self) {
        let _ = self.shutdown.send(true);
        if let Some(mut w) = self.shared.writer.lock().await.take() {
            let _ = w.shutdown().await;
        }
        let _ = (&mut { self }.task).await;
    }
}

impl<O: Recipe> Drop for RtdeClient<O> {
    fn drop(&mut self) {
        let _ = self.shutdown.send(true);
        self.task.abort();
    }
}

/// Writes one input recipe. Encodes into a buffer allocated once; `send` does not allocate.
pub struct InputWriter<I: Recipe> {
    shared: Arc<Shared>,
    slot: usize,
    buf: Vec<u8>,
    _p: PhantomData<I>,
}

impl<I: Recipe> InputWriter<I> {
    fn encode(&mut self, v: &I) -> Result<(), RtdeError> {
        let id = self.shared.input_ids[self.slot].load(Ordering::Acquire);
        codec::begin_data(&mut self.buf, Some(id));
        v.encode_values(&mut self.buf);
        codec::finish_data(&mut self.buf)?;
        Ok(())
    }

    /// Sends the values; `Disconnected` while the link is down.
    pub async fn send(&mut self, v: &I) -> Result<(), RtdeError> {
        if !self.shared.connected.load(Ordering::Acquire) {
            return Err(RtdeError::Disconnected);
        }
        self.encode(v)?;
        let mut w = self.shared.writer.lock().await;
        let wr = w.as_mut().ok_or(RtdeError::Disconnected)?;
        if let Err(source) = wr.write_all(&self.buf).await {
            self.shared.connected.store(false, Ordering::Release);
            return Err(RtdeError::Io {
                context: "writing inputs",
                source,
            });
        }
        Ok(())
    }

    /// Blocking variant for a dedicated (non-runtime) thread, such as the servo streaming loop.
    pub fn send_blocking(
        &mut self,
        handle: &tokio::runtime::Handle,
        v: &I,
    ) -> Result<(), RtdeError> {
        handle.block_on(self.send(v))
    }
}

#[allow(clippy::too_many_arguments)]
async fn run<O: Recipe>(
    shared: Arc<Shared>,
    cfg: RtdeConfig,
    first: Established,
    state_tx: StateTx<O>,
    link_tx: watch::Sender<LinkState>,
    reply_tx: mpsc::UnboundedSender<RobotPackage>,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut est = Some(first);
    let mut seq = 0u64;
    loop {
        let Established {
            mut reader,
            writer,
            protocol,
            controller,
            output_id,
            input_ids,
        } = est.take().expect("established connection");
        for (a, id) in shared.input_ids.iter().zip(&input_ids) {
            a.store(*id, Ordering::Release);
        }
        shared.protocol.store(protocol.as_u16(), Ordering::Release);
        *shared.controller.lock().unwrap_or_else(|e| e.into_inner()) = Some(controller);
        *shared.writer.lock().await = Some(writer);
        shared.connected.store(true, Ordering::Release);
        link_tx.send_replace(LinkState::Connected {
            protocol,
            controller,
        });

        let err = tokio::select! {
            e = session::<O>(&shared, &cfg, &mut reader, protocol, output_id, &state_tx, &reply_tx, &mut seq) => e,
            _ = shutdown.wait_for(|s| *s) => return,
        };
        shared.connected.store(false, Ordering::Release);
        if let Some(mut w) = shared.writer.lock().await.take() {
            let _ = w.shutdown().await;
        }
        tracing::warn!(target: "rtde", "RTDE connection lost: {err}; reconnecting");

        // reconnect with backoff
        let mut attempt = 0u32;
        loop {
            attempt += 1;
            if let Some(max) = cfg.reconnect.max_attempts {
                if attempt > max {
                    link_tx.send_replace(LinkState::Closed {
                        error: format!("gave up after {max} reconnect attempts: {err}"),
                    });
                    return;
                }
            }
            link_tx.send_replace(LinkState::Reconnecting {
                attempt,
                error: err.to_string(),
            });
            tokio::select! {
                _ = tokio::time::sleep(cfg.reconnect.delay(attempt)) => {}
                _ = shutdown.wait_for(|s| *s) => return,
            }
            match handshake(&cfg, O::FIELDS, &shared.input_fields).await {
                Ok(e) => {
                    shared.reconnects.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(target: "rtde", "RTDE reconnected after {attempt} attempt(s)");
                    est = Some(e);
                    break;
                }
                Err(e) if e.is_fatal() => {
                    tracing::error!(target: "rtde", "RTDE reconnect failed for good: {e}");
                    link_tx.send_replace(LinkState::Closed {
                        error: e.to_string(),
                    });
                    return;
                }
                Err(e) => tracing::debug!(target: "rtde", "RTDE reconnect attempt {attempt}: {e}"),
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
async fn session<O: Recipe>(
    shared: &Shared,
    cfg: &RtdeConfig,
    reader: &mut BufReader<OwnedReadHalf>,
    protocol: ProtocolVersion,
    output_id: Option<u8>,
    state_tx: &StateTx<O>,
    reply_tx: &mpsc::UnboundedSender<RobotPackage>,
    seq: &mut u64,
) -> RtdeError {
    let mut buf = Vec::with_capacity(4096);
    loop {
        let t = match tokio::time::timeout(cfg.stall_timeout, read_package(reader, &mut buf)).await
        {
            Err(_) => return RtdeError::Timeout(cfg.stall_timeout, "the next data package"),
            Ok(Err(e)) => return e.into(),
            Ok(Ok(t)) => t,
        };
        match t {
            codec::ptype::DATA_PACKAGE => {
                let values = match (protocol, output_id) {
                    (ProtocolVersion::V2, Some(id)) => {
                        let Some((&got, rest)) = buf.split_first() else {
                            return CodecError::PayloadLength {
                                package: 'U',
                                expected: 1,
                                got: 0,
                            }
                            .into();
                        };
                        if got != id {
                            return RtdeError::WrongRecipeId { expected: id, got };
                        }
                        rest
                    }
                    _ => &buf[..],
                };
                match O::decode_values(values) {
                    Ok(data) => {
                        *seq += 1;
                        shared.packages.fetch_add(1, Ordering::Relaxed);
                        state_tx.publish(Snapshot {
                            data,
                            seq: *seq,
                            received: Instant::now(),
                        });
                    }
                    Err(e) => return e.into(),
                }
            }
            codec::ptype::TEXT_MESSAGE => match RobotPackage::decode(t, &buf, protocol) {
                Ok(RobotPackage::TextMessage(m)) => {
                    shared.text_messages.fetch_add(1, Ordering::Relaxed);
                    log_text(&m);
                }
                Ok(_) => {}
                Err(e) => return e.into(),
            },
            codec::ptype::CONTROL_PACKAGE_START | codec::ptype::CONTROL_PACKAGE_PAUSE => {
                match RobotPackage::decode(t, &buf, protocol) {
                    Ok(p) => {
                        let _ = reply_tx.send(p);
                    }
                    Err(e) => return e.into(),
                }
            }
            other => {
                shared.unexpected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(target: "rtde", "unexpected '{}' package while streaming", other as char);
            }
        }
    }
}
