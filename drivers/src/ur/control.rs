//! The cell's control interface: the URScript control program `scripts/cell_control.script`
//! (sent to the script port) and a Rust API over RTDE registers 24..47 only. Register map and
//! protocol: `docs/ur-control.md`.
//!
//! Every command carries a new sequence number in input int 24; the script acknowledges it in
//! output int 24 when it has taken the command and reports completion in output int 25. The PC
//! changes input int 26 every `watchdog_period`; the script stops the robot when it has not
//! changed for `watchdog_timeout` (default 50 ms).

use super::dashboard::{DashboardClient, DashboardError};
use super::enums::{robot_status_bits, RobotMode, RuntimeState, SafetyMode};
use super::rtde::{InputSpec, InputWriter, RtdeClient, RtdeConfig, RtdeError, Snapshot};
use super::script::{render, send_script, ScriptError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{watch, Mutex, OwnedMutexGuard};

/// The control program, embedded.
pub const CONTROL_SCRIPT: &str = include_str!("../../scripts/cell_control.script");

crate::rtde_recipe! {
    /// Output recipe of the control interface: robot state and the script's registers.
    pub struct ControlState {
        pub timestamp: f64 = "timestamp",
        pub actual_q: [f64; 6] = "actual_q",
        pub target_q: [f64; 6] = "target_q",
        pub actual_qd: [f64; 6] = "actual_qd",
        pub actual_tcp_pose: [f64; 6] = "actual_TCP_pose",
        pub robot_mode: i32 = "robot_mode",
        pub safety_mode: i32 = "safety_mode",
        pub runtime_state: u32 = "runtime_state",
        pub robot_status_bits: u32 = "robot_status_bits",
        pub safety_status_bits: u32 = "safety_status_bits",
        pub digital_outputs: u64 = "actual_digital_output_bits",
        pub ack_seq: i32 = "output_int_register_24",
        pub done_seq: i32 = "output_int_register_25",
        pub script_state: i32 = "output_int_register_26",
        pub heartbeat: i32 = "output_int_register_27",
        pub servo_ack: i32 = "output_int_register_28",
        pub error_code: i32 = "output_int_register_29",
    }
}

crate::rtde_recipe! {
    /// Command input recipe (input registers 24, 25, 27, 28, 29 and doubles 24..35).
    pub struct CommandInputs {
        pub seq: i32 = "input_int_register_24",
        pub command: i32 = "input_int_register_25",
        pub arg0: i32 = "input_int_register_27",
        pub arg1: i32 = "input_int_register_28",
        pub servo_seq: i32 = "input_int_register_29",
        pub t0: f64 = "input_double_register_24",
        pub t1: f64 = "input_double_register_25",
        pub t2: f64 = "input_double_register_26",
        pub t3: f64 = "input_double_register_27",
        pub t4: f64 = "input_double_register_28",
        pub t5: f64 = "input_double_register_29",
        pub acceleration: f64 = "input_double_register_30",
        pub velocity: f64 = "input_double_register_31",
        pub time: f64 = "input_double_register_32",
        pub blend: f64 = "input_double_register_33",
        pub lookahead: f64 = "input_double_register_34",
        pub gain: f64 = "input_double_register_35",
    }
}

crate::rtde_recipe! {
    /// Watchdog input recipe (input int 26).
    pub struct WatchdogInput {
        pub counter: i32 = "input_int_register_26",
    }
}

impl CommandInputs {
    pub fn target(&self) -> [f64; 6] {
        [self.t0, self.t1, self.t2, self.t3, self.t4, self.t5]
    }
    pub fn set_target(&mut self, t: &[f64; 6]) {
        [self.t0, self.t1, self.t2, self.t3, self.t4, self.t5] = *t;
    }
}

/// Command codes (input int 25).
pub mod command {
    pub const MOVE_J: i32 = 1;
    pub const MOVE_L: i32 = 2;
    pub const PATH_POINT: i32 = 3;
    pub const SERVO_J: i32 = 4;
    pub const SPEED_J: i32 = 5;
    pub const STOP_J: i32 = 6;
    pub const STOP_L: i32 = 7;
    pub const SET_DIGITAL_OUT: i32 = 8;
    pub const RESET: i32 = 9;
    /// Path point flags (input int 27).
    pub const PATH_JOINT: i32 = 0;
    pub const PATH_LINEAR: i32 = 1;
    pub const PATH_LAST: i32 = 2;
}

/// Script state (output int 26).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum ScriptState {
    Idle,
    Moving,
    Servo,
    Speed,
    WatchdogStopped,
    Error,
    Unknown(i32),
}

impl ScriptState {
    pub fn from_raw(v: i32) -> Self {
        match v {
            0 => ScriptState::Idle,
            1 => ScriptState::Moving,
            2 => ScriptState::Servo,
            3 => ScriptState::Speed,
            4 => ScriptState::WatchdogStopped,
            5 => ScriptState::Error,
            o => ScriptState::Unknown(o),
        }
    }
}

/// Error codes (output int 29).
pub mod error_code {
    pub const NONE: i32 = 0;
    pub const UNKNOWN_COMMAND: i32 = 1;
    pub const WATCHDOG: i32 = 2;
    pub const SERVO_TIMEOUT: i32 = 3;
}

#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Rtde(#[from] RtdeError),
    #[error(transparent)]
    Script(#[from] ScriptError),
    #[error(transparent)]
    Dashboard(#[from] DashboardError),
    #[error(
        "control: command {seq} not acknowledged within {timeout:?} (is cell_control running?)"
    )]
    NotAcknowledged { seq: i32, timeout: Duration },
    #[error("control: command {seq} not completed within {timeout:?}")]
    NotCompleted { seq: i32, timeout: Duration },
    #[error("control: protective stop (safety mode {0})")]
    ProtectiveStop(SafetyMode),
    #[error("control: robot not ready: robot mode {robot_mode}, safety mode {safety_mode}")]
    NotReady {
        robot_mode: RobotMode,
        safety_mode: SafetyMode,
    },
    #[error(
        "control: the watchdog stopped the robot (PC writes were missing for more than {0:?})"
    )]
    WatchdogStopped(Duration),
    #[error("control: the script rejected command {seq} (error code {code})")]
    Rejected { seq: i32, code: i32 },
    #[error("control: the servo stream was stopped by the script (setpoints missing)")]
    ServoTimeout,
    #[error("control: the servo stream was stopped by its caller after {written} samples")]
    StreamStopped { written: u64 },
    #[error("control: the control program is not running (runtime state {0})")]
    ProgramNotRunning(RuntimeState),
    #[error("control: the control program did not start within {0:?}")]
    StartTimeout(Duration),
    #[error("control: invalid argument: {0}")]
    InvalidArgument(String),
    #[error(
        "control: the command channel stayed busy for {0:?} (a servo stream or a path owns it)"
    )]
    Busy(Duration),
}

/// Settings of the control interface.
#[derive(Debug, Clone)]
pub struct ControlConfig {
    pub rtde: RtdeConfig,
    /// `host:port` of the script port (30002).
    pub script_addr: String,
    /// The script stops the robot when the watchdog register has not changed for this long.
    pub watchdog_timeout: Duration,
    /// How often the PC changes the watchdog register.
    pub watchdog_period: Duration,
    /// How long a command may wait for its acknowledgement.
    pub ack_timeout: Duration,
    /// Deceleration used by the watchdog stop, rad/s².
    pub stop_acc_j: f64,
    /// Deceleration for linear stops, m/s².
    pub stop_acc_l: f64,
    /// How long `start_program` waits for the script's heartbeat.
    pub start_timeout: Duration,
}

impl ControlConfig {
    /// Defaults for a controller at `host` (ports 30004 and 30002).
    pub fn new(host: &str) -> Self {
        ControlConfig {
            rtde: RtdeConfig::new(format!("{host}:30004")),
            script_addr: format!("{host}:30002"),
            watchdog_timeout: Duration::from_millis(50),
            watchdog_period: Duration::from_millis(8),
            ack_timeout: Duration::from_millis(500),
            stop_acc_j: 4.0,
            stop_acc_l: 2.0,
            start_timeout: Duration::from_secs(5),
        }
    }

    /// The control program with this configuration's parameters filled in.
    pub fn script(&self) -> Result<String, ScriptError> {
        render(
            CONTROL_SCRIPT,
            &[
                (
                    "WATCHDOG_TIMEOUT",
                    format!("{:.4}", self.watchdog_timeout.as_secs_f64()),
                ),
                ("STOP_ACC_J", format!("{:.4}", self.stop_acc_j)),
                ("STOP_ACC_L", format!("{:.4}", self.stop_acc_l)),
            ],
        )
    }
}

/// Status of robot and control program.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ControlStatus {
    pub robot_mode: RobotMode,
    pub safety_mode: SafetyMode,
    pub runtime_state: RuntimeState,
    /// `robot_status_bits` bit 1.
    pub program_running: bool,
    pub protective_stop: bool,
    pub script_state: ScriptState,
    pub error_code: i32,
    pub heartbeat: i32,
    pub actual_q: [f64; 6],
    pub timestamp: f64,
}

impl ControlStatus {
    pub fn from_state(s: &ControlState) -> Self {
        let safety_mode = SafetyMode::from_raw(s.safety_mode);
        ControlStatus {
            robot_mode: RobotMode::from_raw(s.robot_mode),
            safety_mode,
            runtime_state: RuntimeState::from_raw(s.runtime_state),
            program_running: s.robot_status_bits & robot_status_bits::PROGRAM_RUNNING != 0,
            protective_stop: safety_mode == SafetyMode::ProtectiveStop,
            script_state: ScriptState::from_raw(s.script_state),
            error_code: s.error_code,
            heartbeat: s.heartbeat,
            actual_q: s.actual_q,
            timestamp: s.timestamp,
        }
    }
}

/// A command that was acknowledged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub seq: i32,
    /// Time from sending to seeing the acknowledgement.
    pub ack_latency: Duration,
}

/// One point of a blended path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Waypoint {
    /// `movej` to joint positions, rad.
    Joint {
        q: [f64; 6],
        a: f64,
        v: f64,
        /// blend radius, m
        r: f64,
    },
    /// `movel` to a pose `[x, y, z, rx, ry, rz]` in `base`, m and rotation vector.
    Linear {
        pose: [f64; 6],
        a: f64,
        v: f64,
        r: f64,
    },
}

/// Servo parameters (`servoj(q, 0, 0, t, lookahead_time, gain)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoParams {
    /// s, the control period: 0.002 at 500 Hz.
    pub time: f64,
    /// s, 0.03..0.2
    pub lookahead: f64,
    /// 100..2000
    pub gain: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        ServoParams {
            time: 0.002,
            lookahead: 0.1,
            gain: 300.0,
        }
    }
}

/// Sequence `a` is at or after `b` (wrapping i32).
pub fn seq_reached(a: i32, b: i32) -> bool {
    a.wrapping_sub(b) >= 0
}

pub(crate) struct CommandWriter {
    writer: InputWriter<CommandInputs>,
    last: CommandInputs,
}

/// The control interface.
pub struct UrControl {
    rtde: RtdeClient<ControlState>,
    cmd: Arc<Mutex<CommandWriter>>,
    watchdog_paused: Arc<AtomicBool>,
    watchdog_task: AbortOnDrop,
    config: ControlConfig,
}

fn finite(what: &str, v: &[f64]) -> Result<(), ControlError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ControlError::InvalidArgument(format!(
            "{what} must be finite, got {v:?}"
        )))
    }
}

fn positive(what: &str, v: f64) -> Result<(), ControlError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ControlError::InvalidArgument(format!(
            "{what} must be > 0, got {v}"
        )))
    }
}

impl UrControl {
    /// Connects RTDE with the control recipes, waits for the first state package and starts the
    /// watchdog writer. Does not start the control program (see [`start_program`](Self::start_program)).
    pub async fn connect(config: ControlConfig) -> Result<Self, ControlError> {
        let rtde = RtdeClient::<ControlState>::connect(
            config.rtde.clone(),
            &[
                InputSpec::of::<CommandInputs>(),
                InputSpec::of::<WatchdogInput>(),
            ],
        )
        .await?;
        let first = rtde.wait_newer(0, config.rtde.reply_timeout).await?;
        let writer = rtde.input::<CommandInputs>()?;
        // continue the sequence where the script is (it echoes input int 24 at start)
        let last = CommandInputs {
            seq: first.data.ack_seq,
            servo_seq: first.data.servo_ack,
            ..Default::default()
        };
        let cmd = Arc::new(Mutex::new(CommandWriter { writer, last }));
        let watchdog_paused = Arc::new(AtomicBool::new(false));
        let mut wd = rtde.input::<WatchdogInput>()?;
        let paused = watchdog_paused.clone();
        let period = config.watchdog_period;
        let watchdog_task = tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut counter = 0i32;
            loop {
                tick.tick().await;
                if paused.load(Ordering::Acquire) {
                    continue;
                }
                counter = counter.wrapping_add(1);
                // a send error means the link is down; the RTDE client reconnects on its own
                let _ = wd.send(&WatchdogInput { counter }).await;
            }
        });
        Ok(UrControl {
            rtde,
            cmd,
            watchdog_paused,
            watchdog_task: AbortOnDrop(watchdog_task),
            config,
        })
    }

    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// The underlying RTDE client (state, link state, stats).
    pub fn rtde(&self) -> &RtdeClient<ControlState> {
        &self.rtde
    }

    pub fn subscribe(&self) -> watch::Receiver<Snapshot<ControlState>> {
        self.rtde.subscribe()
    }

    /// Every state package, in order ([`RtdeClient::subscribe_all`]).
    pub fn subscribe_all(&self) -> tokio::sync::broadcast::Receiver<Snapshot<ControlState>> {
        self.rtde.subscribe_all()
    }

    /// Robot mode, safety mode, runtime state, program running, script state.
    pub fn status(&self) -> ControlStatus {
        ControlStatus::from_state(&self.rtde.latest().data)
    }

    /// Stops (true) or resumes (false) the PC's watchdog writes: the script then stops the
    /// robot after `watchdog_timeout`. For tests and diagnostics.
    pub fn pause_watchdog(&self, paused: bool) {
        self.watchdog_paused.store(paused, Ordering::Release);
    }

    /// Sends the control program to the script port and waits until it runs (its heartbeat
    /// advances and it acknowledges the current sequence number).
    pub async fn start_program(&self) -> Result<(), ControlError> {
        let script = self.config.script()?;
        let seq = {
            let mut c = self.lock_cmd().await?;
            let last = c.last;
            c.writer.send(&last).await?;
            last.seq
        };
        let before = self.rtde.latest();
        send_script(
            &self.config.script_addr,
            &script,
            Duration::from_secs(2),
            Duration::from_millis(100),
        )
        .await?;
        let timeout = self.config.start_timeout;
        let mut rx = self.rtde.subscribe();
        let hb0 = before.data.heartbeat;
        let started = Instant::now();
        let mut seen = 0;
        let res = tokio::time::timeout(
            timeout,
            rx.wait_for(|s| {
                if s.data.heartbeat != hb0 && s.data.ack_seq == seq {
                    seen += 1;
                }
                s.data.robot_status_bits & robot_status_bits::PROGRAM_RUNNING != 0 && seen >= 2
            }),
        )
        .await;
        match res {
            Ok(Ok(_)) => {
                tracing::info!(target: "ur_control", "control program running after {:?}", started.elapsed());
                Ok(())
            }
            Ok(Err(_)) => Err(RtdeError::Closed("state channel closed".into()).into()),
            Err(_) => Err(ControlError::StartTimeout(timeout)),
        }
    }

    fn check_state(&self, s: &ControlState, seq: i32) -> Result<(), ControlError> {
        let st = ControlStatus::from_state(s);
        if st.protective_stop {
            return Err(ControlError::ProtectiveStop(st.safety_mode));
        }
        if !st.program_running {
            return Err(ControlError::ProgramNotRunning(st.runtime_state));
        }
        match st.script_state {
            // latched until the next accepted command
            ScriptState::WatchdogStopped => {
                return Err(ControlError::WatchdogStopped(self.config.watchdog_timeout))
            }
            ScriptState::Error if seq_reached(s.ack_seq, seq) => {
                return Err(ControlError::Rejected {
                    seq,
                    code: s.error_code,
                })
            }
            _ => {}
        }
        Ok(())
    }

    /// Writes a command with a new sequence number and waits for its acknowledgement.
    async fn send_command(
        &self,
        c: &mut CommandWriter,
        f: impl FnOnce(&mut CommandInputs),
        ack_timeout: Duration,
    ) -> Result<Motion, ControlError> {
        let st = self.status();
        if st.protective_stop {
            return Err(ControlError::ProtectiveStop(st.safety_mode));
        }
        let mut cmd = c.last;
        f(&mut cmd);
        cmd.seq = c.last.seq.wrapping_add(1);
        let seq = cmd.seq;
        let sent = Instant::now();
        c.writer.send(&cmd).await?;
        c.last = cmd;
        let mut rx = self.rtde.subscribe();
        let wait = async {
            loop {
                {
                    let s = rx.borrow_and_update();
                    if seq_reached(s.data.ack_seq, seq) {
                        self.check_state(&s.data, seq)?;
                        return Ok(s.received);
                    }
                    let stp = ControlStatus::from_state(&s.data);
                    if stp.protective_stop {
                        return Err(ControlError::ProtectiveStop(stp.safety_mode));
                    }
                }
                if rx.changed().await.is_err() {
                    return Err(ControlError::Rtde(RtdeError::Closed(
                        "state channel closed".into(),
                    )));
                }
            }
        };
        match tokio::time::timeout(ack_timeout, wait).await {
            Ok(Ok(at)) => Ok(Motion {
                seq,
                ack_latency: at.saturating_duration_since(sent),
            }),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(ControlError::NotAcknowledged {
                seq,
                timeout: ack_timeout,
            }),
        }
    }

    async fn lock_cmd(&self) -> Result<tokio::sync::MutexGuard<'_, CommandWriter>, ControlError> {
        let t = self.config.ack_timeout;
        tokio::time::timeout(t, self.cmd.lock())
            .await
            .map_err(|_| ControlError::Busy(t))
    }

    async fn command(&self, f: impl FnOnce(&mut CommandInputs)) -> Result<Motion, ControlError> {
        let mut c = self.lock_cmd().await?;
        self.send_command(&mut c, f, self.config.ack_timeout).await
    }

    /// `movej` to `q` (rad) with joint acceleration `a` (rad/s²) and speed `v` (rad/s).
    pub async fn move_j(&self, q: [f64; 6], a: f64, v: f64) -> Result<Motion, ControlError> {
        finite("q", &q)?;
        positive("a", a)?;
        positive("v", v)?;
        self.command(|c| {
            c.command = command::MOVE_J;
            c.set_target(&q);
            c.acceleration = a;
            c.velocity = v;
            c.time = 0.0;
        })
        .await
    }

    /// `movel` to `pose` = `[x, y, z, rx, ry, rz]` of the TCP in `base` (m, rotation vector),
    /// tool acceleration `a` (m/s²) and speed `v` (m/s).
    pub async fn move_l(&self, pose: [f64; 6], a: f64, v: f64) -> Result<Motion, ControlError> {
        finite("pose", &pose)?;
        positive("a", a)?;
        positive("v", v)?;
        self.command(|c| {
            c.command = command::MOVE_L;
            c.set_target(&pose);
            c.acceleration = a;
            c.velocity = v;
            c.time = 0.0;
        })
        .await
    }

    /// A blended path: each waypoint is handed to the script when it has taken the previous
    /// one (so it can blend), the last one stops exactly. Returns the last point's motion;
    /// wait for it with [`wait`](Self::wait). `point_timeout` bounds the wait for each point's
    /// acknowledgement (a point is taken when the previous move reaches its blend).
    pub async fn move_path(
        &self,
        points: &[Waypoint],
        point_timeout: Duration,
    ) -> Result<Motion, ControlError> {
        if points.is_empty() {
            return Err(ControlError::InvalidArgument("empty path".into()));
        }
        for (i, p) in points.iter().enumerate() {
            let (t, a, v, r) = match p {
                Waypoint::Joint { q, a, v, r } => (q, a, v, r),
                Waypoint::Linear { pose, a, v, r } => (pose, a, v, r),
            };
            finite(&format!("waypoint {i}"), t)?;
            positive(&format!("waypoint {i} a"), *a)?;
            positive(&format!("waypoint {i} v"), *v)?;
            if !(r.is_finite() && *r >= 0.0) {
                return Err(ControlError::InvalidArgument(format!(
                    "waypoint {i} blend radius must be >= 0, got {r}"
                )));
            }
        }
        let mut c = self.lock_cmd().await?;
        let mut last = None;
        for (i, p) in points.iter().enumerate() {
            let is_last = i + 1 == points.len();
            let m = self
                .send_command(
                    &mut c,
                    |c| {
                        c.command = command::PATH_POINT;
                        let (t, a, v, r, linear) = match *p {
                            Waypoint::Joint { q, a, v, r } => (q, a, v, r, false),
                            Waypoint::Linear { pose, a, v, r } => (pose, a, v, r, true),
                        };
                        c.set_target(&t);
                        c.acceleration = a;
                        c.velocity = v;
                        c.blend = r;
                        c.arg0 = if linear {
                            command::PATH_LINEAR
                        } else {
                            command::PATH_JOINT
                        } + if is_last { command::PATH_LAST } else { 0 };
                    },
                    point_timeout,
                )
                .await?;
            last = Some(m);
        }
        Ok(last.expect("non-empty path"))
    }

    /// `speedj(qd, a)`: joint speeds (rad/s) until the next command or a stop.
    pub async fn speed_j(&self, qd: [f64; 6], a: f64) -> Result<Motion, ControlError> {
        finite("qd", &qd)?;
        positive("a", a)?;
        self.command(|c| {
            c.command = command::SPEED_J;
            c.set_target(&qd);
            c.acceleration = a;
        })
        .await
    }

    /// `stopj(a)`: stops any motion with joint deceleration `a` (rad/s²).
    pub async fn stop_j(&self, a: f64) -> Result<Motion, ControlError> {
        positive("a", a)?;
        self.command(|c| {
            c.command = command::STOP_J;
            c.acceleration = a;
        })
        .await
    }

    /// `stopl(a)`: stops any motion with tool deceleration `a` (m/s²).
    pub async fn stop_l(&self, a: f64) -> Result<Motion, ControlError> {
        positive("a", a)?;
        self.command(|c| {
            c.command = command::STOP_L;
            c.acceleration = a;
        })
        .await
    }

    /// Sets standard digital output `pin` (0..=7).
    pub async fn set_digital_out(&self, pin: u8, value: bool) -> Result<Motion, ControlError> {
        if pin > 7 {
            return Err(ControlError::InvalidArgument(format!(
                "standard digital output pin must be 0..=7, got {pin}"
            )));
        }
        self.command(|c| {
            c.command = command::SET_DIGITAL_OUT;
            c.arg0 = pin as i32;
            c.arg1 = value as i32;
        })
        .await
    }

    /// Clears a latched watchdog stop or error in the script.
    pub async fn reset(&self) -> Result<Motion, ControlError> {
        self.command(|c| c.command = command::RESET).await
    }

    /// Waits until command `m` has completed (`done_seq` reached it). Fails on protective stop,
    /// watchdog stop, a rejected command or the program no longer running.
    pub async fn wait(&self, m: &Motion, timeout: Duration) -> Result<(), ControlError> {
        let mut rx = self.rtde.subscribe();
        let fut = async {
            loop {
                {
                    let s = rx.borrow_and_update();
                    if seq_reached(s.data.done_seq, m.seq) {
                        return Ok(());
                    }
                    self.check_state(&s.data, m.seq)?;
                }
                if rx.changed().await.is_err() {
                    return Err(ControlError::Rtde(RtdeError::Closed(
                        "state channel closed".into(),
                    )));
                }
            }
        };
        tokio::time::timeout(timeout, fut)
            .await
            .map_err(|_| ControlError::NotCompleted {
                seq: m.seq,
                timeout,
            })?
    }

    /// Starts servoing (`servoj`) from the current target; the returned stream owns the command
    /// channel until it is stopped or dropped.
    pub async fn servo(&self, params: ServoParams) -> Result<ServoStream, ControlError> {
        positive("servo time", params.time)?;
        if !(0.03..=0.2).contains(&params.lookahead) {
            return Err(ControlError::InvalidArgument(format!(
                "servo lookahead must be 0.03..=0.2 s, got {}",
                params.lookahead
            )));
        }
        if !(100.0..=2000.0).contains(&params.gain) {
            return Err(ControlError::InvalidArgument(format!(
                "servo gain must be 100..=2000, got {}",
                params.gain
            )));
        }
        let q0 = self.rtde.latest().data.target_q;
        let t = self.config.ack_timeout;
        let mut c = tokio::time::timeout(t, self.cmd.clone().lock_owned())
            .await
            .map_err(|_| ControlError::Busy(t))?;
        let m = self
            .send_command(
                &mut c,
                |c| {
                    c.command = command::SERVO_J;
                    c.set_target(&q0);
                    c.servo_seq = c.servo_seq.wrapping_add(1);
                    c.time = params.time;
                    c.lookahead = params.lookahead;
                    c.gain = params.gain;
                },
                self.config.ack_timeout,
            )
            .await?;
        Ok(ServoStream {
            cmd: c,
            start: m,
            state: self.rtde.subscribe(),
            watchdog_timeout: self.config.watchdog_timeout,
        })
    }

    /// Recovers from a protective stop through the dashboard: close the safety popup, unlock
    /// the protective stop (retried until `timeout`: a real robot refuses for 5 s), wait for
    /// safety mode NORMAL, restart the control program when it is no longer running, and reset.
    pub async fn recover_protective_stop(
        &self,
        dashboard: &mut DashboardClient,
        timeout: Duration,
    ) -> Result<(), ControlError> {
        let deadline = Instant::now() + timeout;
        if !self.status().protective_stop {
            return Ok(());
        }
        let _ = dashboard.close_safety_popup().await;
        loop {
            match dashboard.unlock_protective_stop().await {
                Ok(()) => break,
                Err(e) if Instant::now() < deadline => {
                    tracing::info!(target: "ur_control", "unlock protective stop refused ({e}); retrying");
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                Err(e) => return Err(e.into()),
            }
        }
        let mut rx = self.rtde.subscribe();
        let left = deadline.saturating_duration_since(Instant::now());
        tokio::time::timeout(
            left.max(Duration::from_millis(100)),
            rx.wait_for(|s| SafetyMode::from_raw(s.data.safety_mode) == SafetyMode::Normal),
        )
        .await
        .map_err(|_| ControlError::ProtectiveStop(self.status().safety_mode))?
        .map_err(|_| RtdeError::Closed("state channel closed".into()))?;
        if !self.status().program_running {
            self.start_program().await?;
        }
        self.reset().await?;
        Ok(())
    }

    /// Stops the watchdog writer and closes RTDE.
    pub async fn close(self) {
        let UrControl {
            rtde,
            watchdog_task,
            ..
        } = self;
        drop(watchdog_task);
        rtde.close().await;
    }
}

struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// An active `servoj` stream: each [`set`](Self::set) writes a new setpoint with a new servo
/// sequence number (input int 29); the script echoes the applied one in output int 28.
pub struct ServoStream {
    cmd: OwnedMutexGuard<CommandWriter>,
    start: Motion,
    state: watch::Receiver<Snapshot<ControlState>>,
    /// The control program's watchdog time (for the error when it fires mid-stream).
    watchdog_timeout: Duration,
}

impl ServoStream {
    /// The watchdog time the control program was started with.
    pub fn watchdog_timeout(&self) -> Duration {
        self.watchdog_timeout
    }

    /// The acknowledged start command.
    pub fn started(&self) -> Motion {
        self.start
    }

    /// The servo sequence number of the last setpoint written.
    pub fn servo_seq(&self) -> i32 {
        self.cmd.last.servo_seq
    }

    /// Newest robot state (no allocation).
    pub fn state(&self) -> Snapshot<ControlState> {
        *self.state.borrow()
    }

    fn prepare(&mut self, q: &[f64; 6]) -> CommandInputs {
        let mut c = self.cmd.last;
        c.set_target(q);
        c.servo_seq = c.servo_seq.wrapping_add(1);
        c
    }

    /// Writes setpoint `q` (rad). Does not allocate.
    pub async fn set(&mut self, q: &[f64; 6]) -> Result<i32, ControlError> {
        let c = self.prepare(q);
        self.cmd.writer.send(&c).await?;
        self.cmd.last = c;
        Ok(c.servo_seq)
    }

    /// Blocking variant for a dedicated (non-runtime) thread. Does not allocate.
    pub fn set_blocking(
        &mut self,
        handle: &tokio::runtime::Handle,
        q: &[f64; 6],
    ) -> Result<i32, ControlError> {
        let c = self.prepare(q);
        self.cmd.writer.send_blocking(handle, &c)?;
        self.cmd.last = c;
        Ok(c.servo_seq)
    }

    /// Ends the stream with `stopj(a)` and returns the stop command's sequence number (not
    /// waiting for its acknowledgement: watch `ack_seq`).
    pub async fn stop(mut self, a: f64) -> Result<i32, ControlError> {
        positive("a", a)?;
        let mut c = self.cmd.last;
        c.command = command::STOP_J;
        c.acceleration = a;
        c.seq = c.seq.wrapping_add(1);
        self.cmd.writer.send(&c).await?;
        self.cmd.last = c;
        Ok(c.seq)
    }
}
