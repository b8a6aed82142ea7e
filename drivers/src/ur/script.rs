//! Script port client: sends URScript text to the secondary (30002) or real-time (30003) port,
//! where it runs at once (replacing any running program).

use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Secondary client port (accepts URScript).
pub const SECONDARY_PORT: u16 = 30002;
/// Real-time client port (accepts URScript).
pub const REALTIME_PORT: u16 = 30003;

#[derive(Debug, thiserror::Error)]
pub enum ScriptError {
    #[error("script port connect to {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("script port {addr}: timed out after {timeout:?}")]
    Timeout { addr: String, timeout: Duration },
    #[error("script port {addr}: sending: {source}")]
    Io {
        addr: String,
        source: std::io::Error,
    },
    #[error("script is empty")]
    Empty,
    #[error("script template: parameter {0} was not filled in")]
    Unfilled(String),
}

/// Sends `program` (a line or a `def …: … end` block) to `addr`, with a final newline, then
/// closes the write side and drains what the port sends (its state stream) for up to
/// `linger` so the controller reads the whole program before the socket closes.
pub async fn send_script(
    addr: &str,
    program: &str,
    timeout: Duration,
    linger: Duration,
) -> Result<(), ScriptError> {
    if program.trim().is_empty() {
        return Err(ScriptError::Empty);
    }
    let mut s = tokio::time::timeout(timeout, TcpStream::connect(addr))
        .await
        .map_err(|_| ScriptError::Timeout {
            addr: addr.into(),
            timeout,
        })?
        .map_err(|source| ScriptError::Connect {
            addr: addr.into(),
            source,
        })?;
    let io = |source| ScriptError::Io {
        addr: addr.into(),
        source,
    };
    let mut text = program.to_string();
    if !text.ends_with('\n') {
        text.push('\n');
    }
    tokio::time::timeout(timeout, s.write_all(text.as_bytes()))
        .await
        .map_err(|_| ScriptError::Timeout {
            addr: addr.into(),
            timeout,
        })?
        .map_err(io)?;
    s.shutdown().await.map_err(io)?;
    let mut sink = [0u8; 4096];
    let _ = tokio::time::timeout(linger, async {
        while let Ok(n) = s.read(&mut sink).await {
            if n == 0 {
                break;
            }
        }
    })
    .await;
    Ok(())
}

/// Replaces every `{{NAME}}` of `template` by its value; an unfilled parameter is an error.
pub fn render(template: &str, params: &[(&str, String)]) -> Result<String, ScriptError> {
    let mut out = template.to_string();
    for (k, v) in params {
        out = out.replace(&format!("{{{{{k}}}}}"), v);
    }
    if let Some(i) = out.find("{{") {
        let end = out[i..].find("}}").map(|e| i + e + 2).unwrap_or(out.len());
        return Err(ScriptError::Unfilled(out[i..end].to_string()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_fills_and_reports_missing() {
        let t = "a = {{A}}\nb = {{B}}";
        assert_eq!(
            render(t, &[("A", "1".into()), ("B", "0.05".into())]).unwrap(),
            "a = 1\nb = 0.05"
        );
        assert!(
            matches!(render(t, &[("A", "1".into())]), Err(ScriptError::Unfilled(p)) if p == "{{B}}")
        );
    }

    #[tokio::test]
    async fn sends_whole_program_with_newline() {
        let l = tokio::net::TcpListener::bind("127.0.0.41:0").await.unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let srv = tokio::spawn(async move {
            let (mut s, _) = l.accept().await.unwrap();
            // the port streams state at the client, as a robot does
            s.write_all(&[0u8; 1000]).await.unwrap();
            let mut got = Vec::new();
            s.read_to_end(&mut got).await.unwrap();
            String::from_utf8(got).unwrap()
        });
        let prog = "def p():\n  textmsg(\"hi\")\nend";
        send_script(
            &addr,
            prog,
            Duration::from_secs(1),
            Duration::from_millis(100),
        )
        .await
        .unwrap();
        assert_eq!(srv.await.unwrap(), format!("{prog}\n"));
        assert!(matches!(
            send_script(&addr, "  ", Duration::from_secs(1), Duration::ZERO).await,
            Err(ScriptError::Empty)
        ));
    }
}
