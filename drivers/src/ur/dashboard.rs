//! Dashboard server client (port 29999, reference §7): one ASCII line per command and reply,
//! typed replies, a distinct error per failure reply, and the `startup()` sequence.

use super::enums::{RobotMode, SafetyMode};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::TcpStream;

/// The dashboard TCP port.
pub const DASHBOARD_PORT: u16 = 29999;
/// First line the server sends.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";

#[derive(Debug, thiserror::Error)]
pub enum DashboardError {
    #[error("dashboard connect to {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("dashboard i/o during `{command}`: {source}")]
    Io {
        command: String,
        source: std::io::Error,
    },
    #[error("dashboard: no reply to `{command}` within {timeout:?}")]
    Timeout { command: String, timeout: Duration },
    #[error("dashboard: connection closed during `{command}`")]
    Closed { command: String },
    #[error("dashboard: unexpected greeting {0:?}")]
    BadGreeting(String),
    #[error("dashboard: file not found: {file}")]
    FileNotFound { file: String },
    #[error("dashboard: error while loading program: {file}")]
    LoadFailed { file: String },
    #[error("dashboard: failed to load installation {file}: {reply:?}")]
    InstallationLoadFailed { file: String, reply: String },
    #[error("dashboard: failed to execute `{command}`")]
    FailedToExecute { command: String },
    #[error("dashboard: `{command}` refused: {reply:?}")]
    Refused { command: String, reply: String },
    #[error("dashboard: unexpected reply to `{command}`: {reply:?}")]
    Unexpected { command: String, reply: String },
    #[error("dashboard: argument of `{command}` must be one line without control characters")]
    InvalidArgument { command: String },
    #[error("dashboard startup: {stage} did not finish within {timeout:?} (robot mode {last})")]
    StartupTimeout {
        stage: &'static str,
        timeout: Duration,
        last: RobotMode,
    },
    #[error("dashboard startup: safety mode is {0}, not NORMAL")]
    SafetyNotNormal(SafetyMode),
}

/// Program state from `programState`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgramState {
    Stopped,
    Playing,
    Paused,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperationalMode {
    Manual,
    Automatic,
    None,
}

impl OperationalMode {
    fn word(self) -> &'static str {
        match self {
            OperationalMode::Manual => "manual",
            OperationalMode::Automatic => "automatic",
            OperationalMode::None => "none",
        }
    }
}

/// `PolyscopeVersion` reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolyscopeVersion {
    /// `[x, y, z, build]`
    pub version: Vec<u32>,
    /// The whole reply line.
    pub raw: String,
}

/// Timeouts of [`DashboardClient::startup`].
#[derive(Debug, Clone)]
pub struct StartupOptions {
    pub power_on_timeout: Duration,
    pub brake_release_timeout: Duration,
    pub poll_interval: Duration,
}

impl Default for StartupOptions {
    fn default() -> Self {
        StartupOptions {
            power_on_timeout: Duration::from_secs(30),
            brake_release_timeout: Duration::from_secs(30),
            poll_interval: Duration::from_millis(100),
        }
    }
}

pub struct DashboardClient {
    reader: BufReader<OwnedReadHalf>,
    writer: OwnedWriteHalf,
    timeout: Duration,
    line: String,
}

fn check_arg(command: &str, arg: &str) -> Result<(), DashboardError> {
    if arg.chars().any(|c| c.is_control()) {
        return Err(DashboardError::InvalidArgument {
            command: command.to_string(),
        });
    }
    Ok(())
}

fn parse_bool(s: &str) -> Option<bool> {
    match s.trim().to_ascii_lowercase().as_str() {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

impl DashboardClient {
    /// Connects and checks the greeting. `timeout` applies to the connect and to every reply.
    pub async fn connect(addr: &str, timeout: Duration) -> Result<Self, DashboardError> {
        let s = tokio::time::timeout(timeout, TcpStream::connect(addr))
            .await
            .map_err(|_| DashboardError::Timeout {
                command: "connect".into(),
                timeout,
            })?
            .map_err(|source| DashboardError::Connect {
                addr: addr.to_string(),
                source,
            })?;
        let _ = s.set_nodelay(true);
        let (r, w) = s.into_split();
        let mut c = DashboardClient {
            reader: BufReader::new(r),
            writer: w,
            timeout,
            line: String::new(),
        };
        let g = c.read_line("(greeting)").await?;
        if !g.starts_with(GREETING) {
            return Err(DashboardError::BadGreeting(g));
        }
        Ok(c)
    }

    async fn read_line(&mut self, command: &str) -> Result<String, DashboardError> {
        self.line.clear();
        let n = tokio::time::timeout(self.timeout, self.reader.read_line(&mut self.line))
            .await
            .map_err(|_| DashboardError::Timeout {
                command: command.to_string(),
                timeout: self.timeout,
            })?
            .map_err(|source| DashboardError::Io {
                command: command.to_string(),
                source,
            })?;
        if n == 0 {
            return Err(DashboardError::Closed {
                command: command.to_string(),
            });
        }
        Ok(self.line.trim_end_matches(['\r', '\n']).to_string())
    }

    /// Sends one raw command line and returns the reply line.
    pub async fn command(&mut self, command: &str) -> Result<String, DashboardError> {
        check_arg(command, command)?;
        let mut line = String::with_capacity(command.len() + 1);
        line.push_str(command);
        line.push('\n');
        self.writer
            .write_all(line.as_bytes())
            .await
            .map_err(|source| DashboardError::Io {
                command: command.to_string(),
                source,
            })?;
        self.read_line(command).await
    }

    /// Sends a command whose success reply starts with `ok`; maps the failure replies.
    async fn expect(&mut self, command: &str, ok: &str) -> Result<String, DashboardError> {
        let reply = self.command(command).await?;
        if reply.starts_with(ok) {
            return Ok(reply);
        }
        Err(classify(command, reply))
    }

    pub async fn power_on(&mut self) -> Result<(), DashboardError> {
        self.expect("power on", "Powering on").await.map(drop)
    }
    pub async fn power_off(&mut self) -> Result<(), DashboardError> {
        self.expect("power off", "Powering off").await.map(drop)
    }
    pub async fn brake_release(&mut self) -> Result<(), DashboardError> {
        self.expect("brake release", "Brake releasing")
            .await
            .map(drop)
    }
    /// `load <file.urp>`.
    pub async fn load(&mut self, file: &str) -> Result<(), DashboardError> {
        check_arg("load", file)?;
        self.expect(&format!("load {file}"), "Loading program:")
            .await
            .map(drop)
    }
    pub async fn play(&mut self) -> Result<(), DashboardError> {
        self.expect("play", "Starting program").await.map(drop)
    }
    pub async fn stop(&mut self) -> Result<(), DashboardError> {
        self.expect("stop", "Stopped").await.map(drop)
    }
    pub async fn pause(&mut self) -> Result<(), DashboardError> {
        self.expect("pause", "Pausing program").await.map(drop)
    }
    /// `running`: is a program running.
    pub async fn running(&mut self) -> Result<bool, DashboardError> {
        let r = self.command("running").await?;
        let v = r
            .strip_prefix("Program running:")
            .or_else(|| r.strip_prefix("Robot running:"))
            .and_then(parse_bool);
        v.ok_or_else(|| classify("running", r))
    }
    /// `programState` → state and program name.
    pub async fn program_state(&mut self) -> Result<(ProgramState, String), DashboardError> {
        let r = self.command("programState").await?;
        let (word, name) = r.split_once(' ').unwrap_or((r.as_str(), ""));
        let st = match word {
            "STOPPED" => ProgramState::Stopped,
            "PLAYING" => ProgramState::Playing,
            "PAUSED" => ProgramState::Paused,
            _ => return Err(classify("programState", r)),
        };
        Ok((st, name.trim().to_string()))
    }
    pub async fn get_loaded_program(&mut self) -> Result<String, DashboardError> {
        let r = self.expect("get loaded program", "Loaded program:").await?;
        Ok(r["Loaded program:".len()..].trim().to_string())
    }
    pub async fn robot_mode(&mut self) -> Result<RobotMode, DashboardError> {
        let r = self.command("robotmode").await?;
        r.strip_prefix("Robotmode:")
            .and_then(|m| RobotMode::from_name(m.trim()))
            .ok_or_else(|| classify("robotmode", r))
    }
    pub async fn safety_mode(&mut self) -> Result<SafetyMode, DashboardError> {
        let r = self.command("safetymode").await?;
        r.strip_prefix("Safetymode:")
            .and_then(|m| SafetyMode::from_name(m.trim()))
            .ok_or_else(|| classify("safetymode", r))
    }
    /// `safetystatus` (5.4+); same names as the safety mode.
    pub async fn safety_status(&mut self) -> Result<SafetyMode, DashboardError> {
        let r = self.command("safetystatus").await?;
        r.strip_prefix("Safetystatus:")
            .and_then(|m| SafetyMode::from_name(m.trim()))
            .ok_or_else(|| classify("safetystatus", r))
    }
    pub async fn unlock_protective_stop(&mut self) -> Result<(), DashboardError> {
        self.expect("unlock protective stop", "Protective stop releasing")
            .await
            .map(drop)
    }
    pub async fn close_safety_popup(&mut self) -> Result<(), DashboardError> {
        self.expect("close safety popup", "closing safety popup")
            .await
            .map(drop)
    }
    pub async fn restart_safety(&mut self) -> Result<(), DashboardError> {
        self.expect("restart safety", "Restarting safety")
            .await
            .map(drop)
    }
    pub async fn popup(&mut self, text: &str) -> Result<(), DashboardError> {
        check_arg("popup", text)?;
        self.expect(&format!("popup {text}"), "showing popup")
            .await
            .map(drop)
    }
    pub async fn close_popup(&mut self) -> Result<(), DashboardError> {
        self.expect("close popup", "closing popup").await.map(drop)
    }
    pub async fn add_to_log(&mut self, text: &str) -> Result<(), DashboardError> {
        check_arg("addToLog", text)?;
        self.expect(&format!("addToLog {text}"), "Added log message")
            .await
            .map(drop)
    }
    /// `isProgramSaved` → saved flag and program name.
    pub async fn is_program_saved(&mut self) -> Result<(bool, String), DashboardError> {
        let r = self.command("isProgramSaved").await?;
        let (word, name) = r.split_once(' ').unwrap_or((r.as_str(), ""));
        match parse_bool(word) {
            Some(b) => Ok((b, name.trim().to_string())),
            None => Err(classify("isProgramSaved", r)),
        }
    }
    pub async fn polyscope_version(&mut self) -> Result<PolyscopeVersion, DashboardError> {
        let r = self.expect("PolyscopeVersion", "URSoftware ").await?;
        let v = r["URSoftware ".len()..].split_whitespace().next().map(|s| {
            s.split('.')
                .map(|p| p.parse::<u32>())
                .collect::<Result<Vec<_>, _>>()
        });
        match v {
            Some(Ok(version)) if !version.is_empty() => Ok(PolyscopeVersion { version, raw: r }),
            _ => Err(DashboardError::Unexpected {
                command: "PolyscopeVersion".into(),
                reply: r,
            }),
        }
    }
    /// `version` → `[d, d, d, d]`.
    pub async fn version(&mut self) -> Result<Vec<u32>, DashboardError> {
        let r = self.command("version").await?;
        match r
            .trim()
            .split('.')
            .map(|p| p.parse::<u32>())
            .collect::<Result<Vec<_>, _>>()
        {
            Ok(v) if v.len() >= 2 => Ok(v),
            _ => Err(classify("version", r)),
        }
    }
    pub async fn get_robot_model(&mut self) -> Result<String, DashboardError> {
        let r = self.expect("get robot model", "UR").await?;
        Ok(r.trim().to_string())
    }
    pub async fn get_serial_number(&mut self) -> Result<String, DashboardError> {
        let r = self.expect("get serial number", "20").await?;
        Ok(r.trim().to_string())
    }
    pub async fn is_in_remote_control(&mut self) -> Result<bool, DashboardError> {
        let r = self.command("is in remote control").await?;
        parse_bool(&r).ok_or_else(|| classify("is in remote control", r))
    }
    pub async fn get_operational_mode(&mut self) -> Result<OperationalMode, DashboardError> {
        let r = self.command("get operational mode").await?;
        match r.trim() {
            "MANUAL" => Ok(OperationalMode::Manual),
            "AUTOMATIC" => Ok(OperationalMode::Automatic),
            "NONE" => Ok(OperationalMode::None),
            _ => Err(classify("get operational mode", r)),
        }
    }
    pub async fn set_operational_mode(
        &mut self,
        mode: OperationalMode,
    ) -> Result<(), DashboardError> {
        let cmd = format!("set operational mode {}", mode.word());
        let r = self.command(&cmd).await?;
        if r.starts_with("Operational mode") && r.trim_end().ends_with("is set") {
            Ok(())
        } else {
            Err(classify(&cmd, r))
        }
    }
    pub async fn clear_operational_mode(&mut self) -> Result<(), DashboardError> {
        self.expect(
            "clear operational mode",
            "No longer controlling the operational mode",
        )
        .await
        .map(drop)
    }
    /// `setUserRole <role>`; the reply is returned as sent (the reference gives no pattern).
    pub async fn set_user_role(&mut self, role: &str) -> Result<String, DashboardError> {
        check_arg("setUserRole", role)?;
        let cmd = format!("setUserRole {role}");
        let r = self.command(&cmd).await?;
        if r.starts_with("Failed to execute") {
            return Err(classify(&cmd, r));
        }
        Ok(r)
    }
    /// `getUserRole`; the reply is returned as sent (the reference gives no pattern).
    pub async fn get_user_role(&mut self) -> Result<String, DashboardError> {
        let r = self.command("getUserRole").await?;
        if r.starts_with("Failed to execute") {
            return Err(classify("getUserRole", r));
        }
        Ok(r)
    }
    pub async fn load_installation(&mut self, file: &str) -> Result<(), DashboardError> {
        check_arg("load installation", file)?;
        let cmd = format!("load installation {file}");
        let r = self.command(&cmd).await?;
        if r.starts_with("Loading installation:") {
            return Ok(());
        }
        match classify(&cmd, r) {
            DashboardError::Unexpected { reply, .. } => {
                Err(DashboardError::InstallationLoadFailed {
                    file: file.to_string(),
                    reply,
                })
            }
            e => Err(e),
        }
    }
    pub async fn save_log(&mut self) -> Result<(), DashboardError> {
        self.expect("saveLog", "Log saved to disk").await.map(drop)
    }
    pub async fn shutdown(&mut self) -> Result<(), DashboardError> {
        self.expect("shutdown", "Shutting down").await.map(drop)
    }
    /// `quit`: the server answers `Disconnected` and closes the connection.
    pub async fn quit(mut self) -> Result<(), DashboardError> {
        self.expect("quit", "Disconnected").await.map(drop)
    }

    async fn wait_mode(
        &mut self,
        want: &[RobotMode],
        stage: &'static str,
        timeout: Duration,
        poll: Duration,
    ) -> Result<(), DashboardError> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let m = self.robot_mode().await?;
            if want.contains(&m) {
                return Ok(());
            }
            if tokio::time::Instant::now() + poll > deadline {
                return Err(DashboardError::StartupTimeout {
                    stage,
                    timeout,
                    last: m,
                });
            }
            tokio::time::sleep(poll).await;
        }
    }

    /// Power on, wait for IDLE, release the brakes, wait for RUNNING, check that the safety
    /// mode is NORMAL. Steps already done are skipped (a RUNNING robot only gets the check).
    pub async fn startup(&mut self, opts: &StartupOptions) -> Result<(), DashboardError> {
        let mode = self.robot_mode().await?;
        if mode != RobotMode::Running {
            if mode != RobotMode::Idle {
                self.power_on().await?;
                self.wait_mode(
                    &[RobotMode::Idle, RobotMode::Running],
                    "power on (waiting for IDLE)",
                    opts.power_on_timeout,
                    opts.poll_interval,
                )
                .await?;
            }
            if self.robot_mode().await? != RobotMode::Running {
                self.brake_release().await?;
                self.wait_mode(
                    &[RobotMode::Running],
                    "brake release (waiting for RUNNING)",
                    opts.brake_release_timeout,
                    opts.poll_interval,
                )
                .await?;
            }
        }
        match self.safety_mode().await? {
            SafetyMode::Normal => Ok(()),
            m => Err(DashboardError::SafetyNotNormal(m)),
        }
    }
}

/// Maps a reply that is not the expected success reply to its error.
fn classify(command: &str, reply: String) -> DashboardError {
    if let Some(f) = reply.strip_prefix("File not found:") {
        return DashboardError::FileNotFound {
            file: f.trim().to_string(),
        };
    }
    if let Some(f) = reply.strip_prefix("Error while loading program:") {
        return DashboardError::LoadFailed {
            file: f.trim().to_string(),
        };
    }
    if let Some(c) = reply.strip_prefix("Failed to execute:") {
        return DashboardError::FailedToExecute {
            command: c.trim().to_string(),
        };
    }
    let lower = reply.to_ascii_lowercase();
    if lower.contains("not allowed") || lower.contains("cannot") || lower.contains("failed") {
        return DashboardError::Refused {
            command: command.to_string(),
            reply,
        };
    }
    DashboardError::Unexpected {
        command: command.to_string(),
        reply,
    }
}
