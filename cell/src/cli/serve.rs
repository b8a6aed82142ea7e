//! `cell serve CELL.toml [--bind ADDR] [--token-file F] [--journal DIR] [--sim [--seed N]]`:
//! the startup service (see `crate::serve::service`). Prints one READY (or NOT READY) line on
//! stdout when the cell is up (with `--json`: one JSON document), logs on stderr, and runs
//! until SIGINT/SIGTERM, which stop the robot and close everything cleanly.

use crate::serve::service::{not_ready_line, ready_line};
use crate::serve::{Environment, ServeConfig, Service};
use anyhow::{bail, Context};
use rand::Rng;
use serde_json::json;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// The cell description.
    pub cell: PathBuf,
    /// Address of the operator API. Loopback unless you give another address on purpose.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// File holding the API token for mutating requests (default: a new random token written
    /// to DIR/api-token in the journal folder, readable by the owner only).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// Folder of the job journal (default: `journal/` beside CELL.toml).
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// Start the simulated cell in-process (UR emulator on loopback ephemeral ports, simulated
    /// sensors) and serve against it over TCP.
    #[arg(long)]
    pub sim: bool,
    /// Seed of the simulated cell (with --sim; default `[sim] seed`).
    #[arg(long, requires = "sim")]
    pub seed: Option<u64>,
    /// Watchdog of the control program (ms): the robot stops when this process stops writing.
    #[arg(long, default_value_t = 50)]
    pub watchdog_ms: u64,
    /// How long to retry a controller that does not answer at startup (s).
    #[arg(long, default_value_t = 30.0)]
    pub connect_timeout: f64,
}

fn read_token(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--token-file {}: cannot read", path.display()))?;
    let token = text.trim().to_string();
    if token.is_empty() {
        bail!("--token-file {}: the file is empty", path.display());
    }
    if token.chars().any(|c| c.is_control() || c.is_whitespace()) {
        bail!(
            "--token-file {}: the token must be one line without spaces",
            path.display()
        );
    }
    Ok(token)
}

/// A new random token, written owner-readable to `path`.
fn new_token(path: &Path) -> anyhow::Result<String> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut rng = rand::rng();
    let token: String = (0..32)
        .map(|_| char::from_digit(rng.random_range(0..16), 16).unwrap_or('0'))
        .collect();
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("{}: cannot create", d.display()))?;
    }
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("{}: cannot write the API token", path.display()))?;
    writeln!(f, "{token}").with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(token)
}

pub fn run(a: &ServeArgs, json_out: bool) -> anyhow::Result<()> {
    if !(a.connect_timeout.is_finite() && a.connect_timeout > 0.0) {
        bail!(
            "--connect-timeout {}: must be a positive number of seconds",
            a.connect_timeout
        );
    }
    if !(10..=1000).contains(&a.watchdog_ms) {
        bail!("--watchdog-ms {}: must be 10 to 1000", a.watchdog_ms);
    }
    // the description first: its errors (file, line, field) come before anything is written
    cell_types::cell::CellDescription::load(&a.cell).map_err(|e| anyhow::anyhow!("{e}"))?;
    let journal_dir = a
        .journal
        .clone()
        .unwrap_or_else(|| a.cell.parent().unwrap_or(Path::new(".")).join("journal"));
    let token = match &a.token_file {
        Some(f) => read_token(f)?,
        None => {
            let p = journal_dir.join("api-token");
            let t = new_token(&p)?;
            eprintln!(
                "API token written to {} (send it as `Authorization: Bearer TOKEN`)",
                p.display()
            );
            t
        }
    };
    if !a.bind.ip().is_loopback() {
        eprintln!(
            "warning: the operator API listens on {}, reachable from other machines",
            a.bind
        );
    }
    let mut cfg = ServeConfig::new(a.cell.clone(), token);
    cfg.api_bind = a.bind;
    cfg.journal = journal_dir.join("jobs.jsonl");
    cfg.watchdog = Duration::from_millis(a.watchdog_ms);
    cfg.connect_timeout = Duration::from_secs_f64(a.connect_timeout);

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async move {
        use tokio::signal::unix::{signal, SignalKind};
        // installed first: a supervisor may signal as soon as it sees the process
        let mut term = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
        let mut int = signal(SignalKind::interrupt()).context("cannot watch SIGINT")?;
        let start = async {
            if a.sim {
                Service::start_sim(cfg, a.seed).await
            } else {
                Service::start(cfg, Environment::Description).await
            }
        };
        let service = tokio::select! {
            s = start => s?,
            _ = term.recv() => bail!("SIGTERM during startup"),
            _ = int.recv() => bail!("SIGINT during startup"),
        };
        let api = service.api_addr();
        let doc = json!({
            "state": if service.ready_after().is_some() { "ready" } else { "not_ready" },
            "api": format!("http://{api}/"),
            "ready_seconds": service.ready_after().map(|d| d.as_secs_f64()),
            "detail": service.not_ready(),
            "status": service.status(),
        });
        super::emit(json_out, &doc, || match service.ready_after() {
            Some(t) => ready_line(api, t),
            None => not_ready_line(api, &service.not_ready().unwrap_or_default()),
        });
        let which = tokio::select! {
            _ = term.recv() => "SIGTERM",
            _ = int.recv() => "SIGINT",
        };
        let report = service.shutdown(which).await;
        eprintln!(
            "{which}: stopped ({}robot {}, {:.2} s)",
            report
                .aborted_job
                .map(|j| format!("job {j} aborted, "))
                .unwrap_or_default(),
            if report.robot_stopped {
                "at rest"
            } else {
                "state unknown"
            },
            report.seconds
        );
        Ok(())
    })
}
