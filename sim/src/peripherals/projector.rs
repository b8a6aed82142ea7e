//! Emulated structured-light projector / trigger controller on a pty, speaking the ASCII line
//! protocol of `drivers::sensor::projector` (documented in `docs/peripherals.md`): `ID?`,
//! `NPAT?`, `PAT n`, `PAT?`, `EXP us`, `EXP?`, `TRIG`, `STAT?`; replies `OK [values]` or
//! `ERR code message`, one line each, `\n`-terminated.

use super::pty_line;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::task::JoinHandle;

/// Longest command line the controller accepts (without the terminator).
pub const MAX_LINE: usize = 128;
pub const MIN_EXPOSURE_US: u32 = 100;
pub const MAX_EXPOSURE_US: u32 = 1_000_000;

/// What the controller holds.
#[derive(Debug, Clone, PartialEq)]
pub struct ProjectorState {
    pub pattern_count: u32,
    pub pattern: u32,
    pub exposure_us: u32,
    /// Triggers since power-up.
    pub triggers: u32,
    /// `(pattern, exposure_us)` of every trigger, in order.
    pub fired: Vec<(u32, u32)>,
}

#[derive(Debug, Default)]
struct Faults {
    silent: AtomicBool,
    garble: AtomicU32,
}

/// A running emulated projector controller.
pub struct ProjectorDevice {
    state: Arc<Mutex<ProjectorState>>,
    faults: Arc<Faults>,
    path: String,
    task: JoinHandle<()>,
}

impl ProjectorDevice {
    /// Starts a controller with `pattern_count` stored patterns; call inside a tokio runtime.
    pub fn spawn(pattern_count: u32) -> std::io::Result<Self> {
        let line = pty_line()?;
        let state = Arc::new(Mutex::new(ProjectorState {
            pattern_count,
            pattern: 0,
            exposure_us: 10_000,
            triggers: 0,
            fired: Vec::new(),
        }));
        let faults = Arc::new(Faults::default());
        let path = line.path.clone();
        let task = tokio::spawn(serve(line, state.clone(), faults.clone()));
        Ok(ProjectorDevice {
            state,
            faults,
            path,
            task,
        })
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    pub fn state(&self) -> MutexGuard<'_, ProjectorState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Commands are read and never answered.
    pub fn set_silent(&self, silent: bool) {
        self.faults.silent.store(silent, Ordering::SeqCst);
    }

    /// The next `n` replies are replaced by line noise.
    pub fn garble_next_replies(&self, n: u32) {
        self.faults.garble.store(n, Ordering::SeqCst);
    }

    pub fn shutdown(self) {
        self.task.abort();
    }
}

impl Drop for ProjectorDevice {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn serve(line: super::PtyLine, state: Arc<Mutex<ProjectorState>>, faults: Arc<Faults>) {
    let super::PtyLine {
        device: mut stream,
        keep_open: _keep_open,
        ..
    } = line;
    let mut have: Vec<u8> = Vec::new();
    let mut overlong = false;
    let mut buf = [0u8; 256];
    loop {
        let n = match stream.read(&mut buf).await {
            Ok(0) | Err(_) => {
                tokio::time::sleep(Duration::from_millis(5)).await;
                continue;
            }
            Ok(n) => n,
        };
        have.extend_from_slice(&buf[..n]);
        while let Some(i) = have.iter().position(|&b| b == b'\n') {
            let raw: Vec<u8> = have.drain(..=i).collect();
            let was_overlong = std::mem::take(&mut overlong);
            let reply = if was_overlong || raw.len() - 1 > MAX_LINE {
                "ERR 4 line too long".to_string()
            } else {
                let text = String::from_utf8_lossy(&raw[..raw.len() - 1]);
                let text = text.trim_end_matches('\r');
                let (reply, delay) = execute(&state, text);
                if let Some(d) = delay {
                    tokio::time::sleep(d).await;
                }
                reply
            };
            if faults.silent.load(Ordering::SeqCst) {
                continue;
            }
            let reply = if faults
                .garble
                .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |c| c.checked_sub(1))
                .is_ok()
            {
                "#\u{7}?~ZQ".to_string()
            } else {
                reply
            };
            let _ = stream.write_all(format!("{reply}\n").as_bytes()).await;
            let _ = stream.flush().await;
        }
        if have.len() > MAX_LINE {
            have.clear();
            overlong = true;
        }
    }
}

/// The reply to one command line, and how long the controller is busy before it answers.
fn execute(state: &Mutex<ProjectorState>, line: &str) -> (String, Option<Duration>) {
    let mut s = state.lock().unwrap_or_else(|e| e.into_inner());
    let mut words = line.split_ascii_whitespace();
    let cmd = words.next().unwrap_or("");
    let args: Vec<&str> = words.collect();
    let no_args = |reply: String| {
        if args.is_empty() {
            reply
        } else {
            format!("ERR 2 {cmd} takes no argument")
        }
    };
    let one_number = || -> Result<u32, String> {
        match args.as_slice() {
            [a] => a
                .parse::<u32>()
                .map_err(|_| format!("ERR 2 {cmd}: {a:?} is not a number")),
            _ => Err(format!("ERR 2 {cmd} takes one number")),
        }
    };
    let reply = match cmd {
        "ID?" => no_args("OK CELL-SLP1 SN000042 1.3.0".into()),
        "NPAT?" => no_args(format!("OK {}", s.pattern_count)),
        "PAT?" => no_args(format!("OK {}", s.pattern)),
        "EXP?" => no_args(format!("OK {}", s.exposure_us)),
        "STAT?" => no_args(format!("OK READY {}", s.triggers)),
        "PAT" => match one_number() {
            Ok(n) if n < s.pattern_count => {
                s.pattern = n;
                "OK".into()
            }
            Ok(n) => format!("ERR 3 pattern {n} out of range 0..{}", s.pattern_count),
            Err(e) => e,
        },
        "EXP" => match one_number() {
            Ok(us) if (MIN_EXPOSURE_US..=MAX_EXPOSURE_US).contains(&us) => {
                s.exposure_us = us;
                "OK".into()
            }
            Ok(us) => {
                format!("ERR 3 exposure {us} us out of range {MIN_EXPOSURE_US}..={MAX_EXPOSURE_US}")
            }
            Err(e) => e,
        },
        "TRIG" => {
            if !args.is_empty() {
                return (format!("ERR 2 {cmd} takes no argument"), None);
            }
            s.triggers = s.triggers.wrapping_add(1);
            let fired = (s.pattern, s.exposure_us);
            s.fired.push(fired);
            let busy = Duration::from_micros(s.exposure_us as u64);
            return (format!("OK {}", s.triggers), Some(busy));
        }
        "" => "ERR 1 empty command".into(),
        other => format!("ERR 1 unknown command {other:?}"),
    };
    (reply, None)
}
