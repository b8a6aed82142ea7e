//! Client of a structured-light projector / trigger controller on a serial line
//! (RS-232, 8N1, default 115200 baud), ASCII protocol (full reference in
//! `docs/peripherals.md`):
//!
//! | command | reply | does |
//! |---|---|---|
//! | `ID?` | `OK model serial firmware` | identify |
//! | `NPAT?` | `OK n` | number of stored patterns |
//! | `PAT n` | `OK` | select pattern `n` (0-based) |
//! | `PAT?` | `OK n` | selected pattern |
//! | `EXP us` | `OK` | exposure in µs, 100..=1000000 |
//! | `EXP?` | `OK us` | exposure |
//! | `TRIG` | `OK count` | project the pattern, pulse the camera trigger; answers when the exposure is over |
//! | `STAT?` | `OK READY\|BUSY count` | state and triggers since power-up |
//!
//! Every line ends with `\n` (a `\r` before it is ignored); failures answer
//! `ERR code message`: 1 unknown command, 2 bad argument, 3 out of range, 4 line too long.
//! One command is outstanding at a time; each waits for its reply at most the client's
//! timeout (a `TRIG` the timeout plus the exposure).

use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncWrite, AsyncWriteExt, BufStream};

/// Longest reply line accepted.
const MAX_REPLY: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum ProjectorError {
    #[error("projector: no reply to `{command}` within {timeout:?}")]
    Timeout { command: String, timeout: Duration },
    #[error("projector: `{command}` refused: ERR {code} {message}")]
    Device {
        command: String,
        code: u32,
        message: String,
    },
    #[error("projector: malformed reply {reply:?} to `{command}`: {problem}")]
    Malformed {
        command: String,
        reply: String,
        problem: String,
    },
    #[error("projector: invalid argument: {0}")]
    InvalidArgument(String),
    #[error("projector: line closed while waiting for the reply to `{0}`")]
    Closed(String),
    #[error("projector i/o: {0}")]
    Io(#[from] std::io::Error),
}

/// Identity from `ID?`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProjectorId {
    pub model: String,
    pub serial: String,
    pub firmware: String,
}

/// State from `STAT?`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProjectorStatus {
    pub busy: bool,
    pub triggers: u32,
}

/// A projector controller on one line.
pub struct Projector<S> {
    line: BufStream<S>,
    pub timeout: Duration,
}

/// Opens a serial port (8N1, no flow control) to a projector controller.
pub fn open_serial(
    port: &str,
    baud: u32,
    timeout: Duration,
) -> Result<Projector<tokio_serial::SerialStream>, ProjectorError> {
    use tokio_serial::SerialPortBuilderExt;
    let s = tokio_serial::new(port, baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
        .map_err(|e| std::io::Error::other(format!("serial port {port}: {e}")))?;
    Ok(Projector::new(s, timeout))
}

impl<S: AsyncRead + AsyncWrite + Unpin> Projector<S> {
    pub fn new(stream: S, timeout: Duration) -> Self {
        Projector {
            line: BufStream::new(stream),
            timeout,
        }
    }

    /// Drops whatever is waiting on the line (a reply that came after its timeout), so that
    /// it cannot be taken for the answer to the next command.
    async fn discard_stale(&mut self) {
        while let Ok(Ok(buf)) = tokio::time::timeout(Duration::ZERO, self.line.fill_buf()).await {
            let n = buf.len();
            if n == 0 {
                break;
            }
            self.line.consume(n);
        }
    }

    /// Sends one command line and returns the text after `OK` (trimmed).
    async fn command(&mut self, command: &str, extra: Duration) -> Result<String, ProjectorError> {
        self.discard_stale().await;
        self.line.write_all(command.as_bytes()).await?;
        self.line.write_all(b"\n").await?;
        self.line.flush().await?;
        let timeout = self.timeout + extra;
        let mut raw = Vec::new();
        let read = async {
            loop {
                let buf = self.line.fill_buf().await?;
                if buf.is_empty() {
                    return Err(ProjectorError::Closed(command.into()));
                }
                let (take, done) = match buf.iter().position(|&b| b == b'\n') {
                    Some(i) => (i + 1, true),
                    None => (buf.len(), false),
                };
                raw.extend_from_slice(&buf[..take]);
                self.line.consume(take);
                if raw.len() > MAX_REPLY + 1 {
                    return Err(ProjectorError::Malformed {
                        command: command.into(),
                        reply: String::from_utf8_lossy(&raw[..MAX_REPLY]).into_owned(),
                        problem: format!("longer than {MAX_REPLY} bytes"),
                    });
                }
                if done {
                    return Ok(());
                }
            }
        };
        match tokio::time::timeout(timeout, read).await {
            Err(_) => {
                return Err(ProjectorError::Timeout {
                    command: command.into(),
                    timeout,
                })
            }
            Ok(r) => r?,
        }
        let malformed = |reply: &str, problem: &str| ProjectorError::Malformed {
            command: command.into(),
            reply: reply.into(),
            problem: problem.into(),
        };
        let text = std::str::from_utf8(&raw)
            .map_err(|_| malformed(&String::from_utf8_lossy(&raw), "not ASCII"))?;
        let text = text.trim_end_matches('\n').trim_end_matches('\r');
        if !text.is_ascii() || text.chars().any(|c| c.is_ascii_control()) {
            return Err(malformed(text, "not printable ASCII"));
        }
        if text == "OK" {
            return Ok(String::new());
        }
        if let Some(rest) = text.strip_prefix("OK ") {
            return Ok(rest.trim().to_string());
        }
        if let Some(rest) = text.strip_prefix("ERR ") {
            let (code, message) = rest.split_once(' ').unwrap_or((rest, ""));
            let code = code
                .parse()
                .map_err(|_| malformed(text, "ERR without a numeric code"))?;
            return Err(ProjectorError::Device {
                command: command.into(),
                code,
                message: message.to_string(),
            });
        }
        Err(malformed(text, "neither `OK` nor `ERR code message`"))
    }

    async fn expect_empty(&mut self, command: &str) -> Result<(), ProjectorError> {
        let r = self.command(command, Duration::ZERO).await?;
        if r.is_empty() {
            Ok(())
        } else {
            Err(ProjectorError::Malformed {
                command: command.into(),
                reply: format!("OK {r}"),
                problem: "expected a bare `OK`".into(),
            })
        }
    }

    async fn query_u32(&mut self, command: &str, extra: Duration) -> Result<u32, ProjectorError> {
        let r = self.command(command, extra).await?;
        r.parse().map_err(|_| ProjectorError::Malformed {
            command: command.into(),
            reply: format!("OK {r}"),
            problem: "expected `OK` and one unsigned number".into(),
        })
    }

    /// Sends any command line (no terminator) and returns what follows `OK`; an `ERR` reply is
    /// [`ProjectorError::Device`]. For commands this client has no method for.
    pub async fn send(&mut self, command: &str) -> Result<String, ProjectorError> {
        if command.contains(['\n', '\r']) {
            return Err(ProjectorError::InvalidArgument(format!(
                "command {command:?} contains a line break"
            )));
        }
        self.command(command, Duration::ZERO).await
    }

    /// `ID?`
    pub async fn id(&mut self) -> Result<ProjectorId, ProjectorError> {
        let r = self.command("ID?", Duration::ZERO).await?;
        match r.split_ascii_whitespace().collect::<Vec<_>>().as_slice() {
            [model, serial, firmware] => Ok(ProjectorId {
                model: model.to_string(),
                serial: serial.to_string(),
                firmware: firmware.to_string(),
            }),
            _ => Err(ProjectorError::Malformed {
                command: "ID?".into(),
                reply: format!("OK {r}"),
                problem: "expected `OK model serial firmware`".into(),
            }),
        }
    }

    /// `NPAT?`: number of stored patterns.
    pub async fn pattern_count(&mut self) -> Result<u32, ProjectorError> {
        self.query_u32("NPAT?", Duration::ZERO).await
    }

    /// `PAT n`
    pub async fn set_pattern(&mut self, index: u32) -> Result<(), ProjectorError> {
        self.expect_empty(&format!("PAT {index}")).await
    }

    /// `PAT?`
    pub async fn pattern(&mut self) -> Result<u32, ProjectorError> {
        self.query_u32("PAT?", Duration::ZERO).await
    }

    /// `EXP us`; the exposure is sent in whole microseconds.
    pub async fn set_exposure(&mut self, exposure: Duration) -> Result<(), ProjectorError> {
        let us = exposure.as_micros();
        if us == 0 || us > u32::MAX as u128 {
            return Err(ProjectorError::InvalidArgument(format!(
                "exposure {exposure:?} is not 1 µs..{} µs",
                u32::MAX
            )));
        }
        self.expect_empty(&format!("EXP {us}")).await
    }

    /// `EXP?`
    pub async fn exposure(&mut self) -> Result<Duration, ProjectorError> {
        Ok(Duration::from_micros(
            self.query_u32("EXP?", Duration::ZERO).await? as u64,
        ))
    }

    /// `TRIG`: waits the timeout plus `exposure` (what the controller was set to) for the end
    /// of the exposure; returns the trigger count.
    pub async fn trigger(&mut self, exposure: Duration) -> Result<u32, ProjectorError> {
        self.query_u32("TRIG", exposure).await
    }

    /// `STAT?`
    pub async fn status(&mut self) -> Result<ProjectorStatus, ProjectorError> {
        let r = self.command("STAT?", Duration::ZERO).await?;
        let parts: Vec<&str> = r.split_ascii_whitespace().collect();
        let busy = match parts.first() {
            Some(&"READY") => Some(false),
            Some(&"BUSY") => Some(true),
            _ => None,
        };
        match (busy, parts.get(1).and_then(|c| c.parse().ok()), parts.len()) {
            (Some(busy), Some(triggers), 2) => Ok(ProjectorStatus { busy, triggers }),
            _ => Err(ProjectorError::Malformed {
                command: "STAT?".into(),
                reply: format!("OK {r}"),
                problem: "expected `OK READY|BUSY count`".into(),
            }),
        }
    }

    /// Projects each pattern of `patterns` in turn and triggers the camera for each.
    pub async fn run_sequence(
        &mut self,
        patterns: std::ops::Range<u32>,
        exposure: Duration,
    ) -> Result<(), ProjectorError> {
        self.set_exposure(exposure).await?;
        for p in patterns {
            self.set_pattern(p).await?;
            self.trigger(exposure).await?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, DuplexStream};

    /// A scripted controller: reads one command line, checks its bytes, sends `reply` bytes.
    async fn script(mut dev: DuplexStream, exchanges: Vec<(&'static str, &'static str)>) {
        for (want, reply) in exchanges {
            let mut line = Vec::new();
            let mut b = [0u8; 1];
            while dev.read_exact(&mut b).await.is_ok() {
                line.push(b[0]);
                if b[0] == b'\n' {
                    break;
                }
            }
            assert_eq!(String::from_utf8(line).unwrap(), want);
            dev.write_all(reply.as_bytes()).await.unwrap();
        }
        // keep the line open for the client's last read
        tokio::time::sleep(Duration::from_secs(5)).await;
    }

    fn client(exchanges: Vec<(&'static str, &'static str)>) -> Projector<DuplexStream> {
        let (a, b) = tokio::io::duplex(1024);
        tokio::spawn(script(b, exchanges));
        Projector::new(a, Duration::from_millis(200))
    }

    #[tokio::test]
    async fn byte_layout_of_commands_and_replies() {
        let mut p = client(vec![
            ("PAT 3\n", "OK\r\n"),
            ("EXP 2500\n", "OK\n"),
            ("PAT?\n", "OK 3\n"),
            ("TRIG\n", "OK 17\n"),
            ("STAT?\n", "OK BUSY 17\n"),
            ("ID?\n", "OK M S F\n"),
        ]);
        p.set_pattern(3).await.unwrap();
        p.set_exposure(Duration::from_micros(2500)).await.unwrap();
        assert_eq!(p.pattern().await.unwrap(), 3);
        assert_eq!(p.trigger(Duration::ZERO).await.unwrap(), 17);
        assert_eq!(
            p.status().await.unwrap(),
            ProjectorStatus {
                busy: true,
                triggers: 17
            }
        );
        assert_eq!(p.id().await.unwrap().firmware, "F");
    }

    #[tokio::test]
    async fn malformed_replies_name_the_command_and_the_problem() {
        let mut p = client(vec![
            ("PAT?\n", "OK three\n"),
            ("PAT 1\n", "OK 1\n"),
            ("EXP?\n", "ERR x no code\n"),
            ("NPAT?\n", "YES 4\n"),
            ("STAT?\n", "OK IDLE 4\n"),
            ("ID?\n", "OK \u{1}\u{2}\n"),
        ]);
        for (e, cmd, problem) in [
            (
                p.pattern().await.unwrap_err(),
                "PAT?",
                "one unsigned number",
            ),
            (p.set_pattern(1).await.unwrap_err(), "PAT 1", "bare `OK`"),
            (
                p.exposure().await.map(|_| ()).unwrap_err(),
                "EXP?",
                "numeric code",
            ),
            (
                p.pattern_count().await.map(|_| ()).unwrap_err(),
                "NPAT?",
                "neither",
            ),
            (
                p.status().await.map(|_| ()).unwrap_err(),
                "STAT?",
                "READY|BUSY",
            ),
            (p.id().await.map(|_| ()).unwrap_err(), "ID?", "printable"),
        ] {
            assert!(matches!(e, ProjectorError::Malformed { .. }), "{e}");
            let s = e.to_string();
            assert!(s.contains(cmd) && s.contains(problem), "{s}");
        }
    }

    #[tokio::test]
    async fn an_endless_reply_is_cut_off() {
        let (a, mut b) = tokio::io::duplex(4096);
        tokio::spawn(async move {
            let mut buf = [0u8; 64];
            let _ = b.read(&mut buf).await;
            let _ = b.write_all(&[b'A'; 1000]).await;
            tokio::time::sleep(Duration::from_secs(5)).await;
        });
        let mut p = Projector::new(a, Duration::from_millis(500));
        let e = p.pattern().await.unwrap_err();
        assert!(e.to_string().contains("longer than 256"), "{e}");
    }
}
