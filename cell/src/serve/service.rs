//! `cell serve`: bring the cell up in order, report READY, keep it healthy, shut it down
//! cleanly.
//!
//! Startup: validate the cell description → open the journal (marking jobs a previous run left
//! running as interrupted) → connect the controller (dashboard `startup()`, RTDE control
//! interface, control program), retrying with backoff until `connect_timeout` → sensors →
//! peripherals → calibration check → operator API → READY. A bad description, a journal that
//! cannot be read or a controller that never answers ends startup with an error; a missing or
//! implausible calibration, a sensor or peripheral that is down, leave the service up but NOT
//! READY (the page and `/api/status` say why) and jobs are refused.
//!
//! Shutdown (SIGINT/SIGTERM or [`Service::shutdown`]): stop taking requests, abort the running
//! job, stop the robot (`stopj`, then wait until it is at rest), journal the outcome (every
//! record is already on disk), close the connections.

use super::api::{ApiEvent, ApiState, JobControl};
use super::calibration::{check_all, CalibrationLimits};
use super::connections::{
    control_startup, dashboard_startup, peripherals_of, retry, sensors_of, ControllerAddrs,
    PeripheralHandle, SensorHandle,
};
use super::runner::{JobRunner, RunnerContext};
use super::supervise::{supervise, Health};
use crate::jobs::{JobLimits, Journal};
use cell_types::cell::CellDescription;
use drivers::ur::control::UrControl;
use drivers::ur::rtde::Backoff;
use serde_json::{json, Value};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, watch};

/// Settings of the service.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    pub cell: PathBuf,
    /// Where the operator API listens (loopback unless configured otherwise).
    pub api_bind: SocketAddr,
    /// The bearer token of mutating requests.
    pub token: String,
    /// The journal file.
    pub journal: PathBuf,
    /// The control program stops the robot when the PC's writes stop for this long.
    pub watchdog: Duration,
    /// How long startup retries a controller that does not answer.
    pub connect_timeout: Duration,
    pub calibration: CalibrationLimits,
    /// What every job is held to (capture timeout, tracking error, clearances, ...).
    pub jobs: JobLimits,
}

impl ServeConfig {
    /// Defaults for `cell`: API on 127.0.0.1:8080, journal `journal/jobs.jsonl` beside the
    /// cell description, 50 ms watchdog, 30 s to reach the controller.
    pub fn new(cell: PathBuf, token: String) -> ServeConfig {
        let journal = cell
            .parent()
            .unwrap_or(std::path::Path::new("."))
            .join("journal")
            .join("jobs.jsonl");
        ServeConfig {
            cell,
            api_bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token,
            journal,
            watchdog: Duration::from_millis(50),
            connect_timeout: Duration::from_secs(30),
            calibration: CalibrationLimits::default(),
            jobs: JobLimits::default(),
        }
    }
}

/// Where the service's controller and sensors come from.
pub enum Environment {
    /// `[robot.controller]` and `[[sensors]]` of the cell description (a real cell, or
    /// `cell sim` for the controller).
    Description,
    /// Given addresses and sensor devices: an in-process simulated cell (`--sim`) or a test.
    Given {
        controller: ControllerAddrs,
        sensors: Vec<SensorHandle>,
    },
}

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("{0}")]
    Description(String),
    #[error("{0}")]
    Journal(String),
    #[error("controller: {0}")]
    Controller(String),
    #[error("operator API on {addr}: {message}")]
    Api { addr: SocketAddr, message: String },
    #[error("simulated cell: {0}")]
    Sim(String),
}

/// What shutdown did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ShutdownReport {
    /// The job aborted by the shutdown.
    pub aborted_job: Option<String>,
    /// The robot was seen at rest before the connection closed.
    pub robot_stopped: bool,
    pub seconds: f64,
}

/// The running service.
pub struct Service {
    api_addr: SocketAddr,
    status: watch::Receiver<Value>,
    runner: Arc<JobRunner>,
    control: Arc<UrControl>,
    journal: Arc<Mutex<Journal>>,
    stop_api: Option<tokio::sync::oneshot::Sender<()>>,
    api_task: tokio::task::JoinHandle<std::io::Result<()>>,
    supervisor: tokio::task::JoinHandle<()>,
    stop_supervisor: watch::Sender<bool>,
    sim: Option<sim::cell::SimCell>,
    started: Instant,
    ready_after: Option<Duration>,
}

fn load(cfg: &ServeConfig) -> Result<CellDescription, ServeError> {
    CellDescription::load(&cfg.cell).map_err(|e| ServeError::Description(e.to_string()))
}

impl Service {
    /// Starts the service against the environment (see the module documentation).
    pub async fn start(cfg: ServeConfig, env: Environment) -> Result<Service, ServeError> {
        let desc = load(&cfg)?;
        Self::start_with(cfg, desc, env, None).await
    }

    /// Starts an in-process simulated cell (`sim::cell::SimCell`, every server on an
    /// ephemeral loopback port) from the cell description and serves against it over TCP, as
    /// against a real controller; the sensors are the simulated cell's.
    pub async fn start_sim(cfg: ServeConfig, seed: Option<u64>) -> Result<Service, ServeError> {
        let desc = load(&cfg)?;
        let emu =
            sim::controller::EmulatorConfig::ephemeral(std::net::IpAddr::from([127, 0, 0, 1]));
        let cell = sim::cell::SimCell::start(&desc, seed, emu)
            .await
            .map_err(|e| ServeError::Sim(format!("{}: {e}", cfg.cell.display())))?;
        let env = Self::sim_environment(&cell)?;
        Self::start_with(cfg, desc, env, Some(cell)).await
    }

    /// The environment of a running simulated cell: its controller addresses (script port
    /// 30002's stand-in) and its sensors.
    pub fn sim_environment(cell: &sim::cell::SimCell) -> Result<Environment, ServeError> {
        let e = cell.emulator();
        let sensors = cell
            .sensor_names()
            .iter()
            .map(|n| {
                let dev = cell
                    .sensor(n)
                    .map_err(|e| ServeError::Sim(format!("sensor `{n}`: {e}")))?;
                Ok(SensorHandle {
                    name: n.clone(),
                    device: Arc::new(tokio::sync::Mutex::new(
                        Box::new(dev) as Box<dyn drivers::sensor::Sensor>
                    )),
                })
            })
            .collect::<Result<Vec<_>, ServeError>>()?;
        Ok(Environment::Given {
            controller: ControllerAddrs {
                dashboard: e.dashboard_addr.to_string(),
                rtde: e.rtde_addr.to_string(),
                script: e.script_addrs[1].to_string(),
            },
            sensors,
        })
    }

    async fn start_with(
        cfg: ServeConfig,
        desc: CellDescription,
        env: Environment,
        sim: Option<sim::cell::SimCell>,
    ) -> Result<Service, ServeError> {
        let started = Instant::now();
        if cfg.token.trim().is_empty() {
            return Err(ServeError::Description(
                "the API token is empty: give one with --token-file FILE".into(),
            ));
        }
        let (controller, sensors) = match env {
            Environment::Description => (
                ControllerAddrs::from_description(&desc).map_err(ServeError::Description)?,
                sensors_of(&desc).map_err(ServeError::Description)?,
            ),
            Environment::Given {
                controller,
                sensors,
            } => (controller, sensors),
        };
        let peripherals: Vec<PeripheralHandle> =
            peripherals_of(&desc).map_err(ServeError::Description)?;
        let (journal, interrupted) =
            Journal::open(&cfg.journal).map_err(|e| ServeError::Journal(e.to_string()))?;
        for id in &interrupted {
            tracing::warn!(target: "serve", "job `{id}` was running when the service last stopped: journaled as interrupted");
        }
        let journal = Arc::new(Mutex::new(journal));

        // The controller: a robot boots slower than the PC, so startup retries.
        let deadline = started + cfg.connect_timeout;
        let backoff = Backoff {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(2),
            max_attempts: None,
        };
        tracing::info!(target: "serve", "dashboard {}: startup (power on, brake release)", controller.dashboard);
        let dashboard = retry("dashboard", &backoff, deadline, || {
            dashboard_startup(&controller)
        })
        .await
        .map_err(|e| ServeError::Controller(format!("dashboard {}: {e}", controller.dashboard)))?;
        tracing::info!(target: "serve", "RTDE {}: control interface, control program via {}", controller.rtde, controller.script);
        let control_cfg = controller.control_config(cfg.watchdog);
        let control = retry("control", &backoff, deadline, || {
            control_startup(control_cfg.clone())
        })
        .await
        .map_err(|e| {
            ServeError::Controller(format!(
                "RTDE {} / script {}: {e}",
                controller.rtde, controller.script
            ))
        })?;
        let control = Arc::new(control);

        let (calibration_doc, calibration_error) = check_all(&desc, &cfg.calibration);
        let (cal_tx, cal_rx) = watch::channel(calibration_doc);
        let health = Arc::new(Mutex::new(Health::new(
            &controller,
            &sensors,
            &peripherals,
            calibration_error.map(|e| e.to_string()),
        )));
        let (status_tx, status_rx) = watch::channel(json!({ "state": "starting" }));
        let (events, _) = broadcast::channel(256);
        let desc = Arc::new(desc);
        let sensors = Arc::new(sensors);
        let runner = Arc::new(JobRunner::new(RunnerContext {
            desc: desc.clone(),
            control: control.clone(),
            sensors: sensors.clone(),
            journal: journal.clone(),
            events: events.clone(),
            health: health.clone(),
            limits: cfg.calibration.clone(),
            job_limits: cfg.jobs.clone(),
            calibration: cal_tx,
        }));

        // Peripherals and sensor health are first checked by the supervisor's first pass,
        // before the API answers, so READY means every connection was seen up.
        let (stop_supervisor, stop_rx) = watch::channel(false);
        let (first_pass_tx, first_pass) = tokio::sync::oneshot::channel();
        let supervisor = tokio::spawn(supervise(
            control.clone(),
            dashboard,
            controller.clone(),
            sensors.clone(),
            peripherals,
            health.clone(),
            runner.clone(),
            status_tx,
            events.clone(),
            stop_rx,
            Some(first_pass_tx),
        ));
        let _ = first_pass.await;

        let state = Arc::new(ApiState {
            status: status_rx.clone(),
            calibration: cal_rx,
            journal: journal.clone(),
            jobs: runner.clone() as Arc<dyn JobControl>,
            events,
            token: cfg.token.clone(),
        });
        let (stop_api, stop_api_rx) = tokio::sync::oneshot::channel::<()>();
        let (api_addr, api_task) = super::serve_api(cfg.api_bind, state, async move {
            let _ = stop_api_rx.await;
        })
        .await
        .map_err(|e| ServeError::Api {
            addr: cfg.api_bind,
            message: e.to_string(),
        })?;
        let ready = health
            .lock()
            .map(|h| h.not_ready().is_none())
            .unwrap_or(false);
        let ready_after = ready.then(|| started.elapsed());
        Ok(Service {
            api_addr,
            status: status_rx,
            runner,
            control,
            journal,
            stop_api: Some(stop_api),
            api_task,
            supervisor,
            stop_supervisor,
            sim,
            started,
            ready_after,
        })
    }

    /// The address the operator API listens on.
    pub fn api_addr(&self) -> SocketAddr {
        self.api_addr
    }

    /// The newest status document (as `GET /api/status` returns it).
    pub fn status(&self) -> Value {
        self.status.borrow().clone()
    }

    /// Follows status changes.
    pub fn subscribe(&self) -> watch::Receiver<Value> {
        self.status.clone()
    }

    /// Time from start to READY, `None` when the service came up NOT READY.
    pub fn ready_after(&self) -> Option<Duration> {
        self.ready_after
    }

    /// Why the cell is not ready, `None` when it is.
    pub fn not_ready(&self) -> Option<String> {
        self.runner.not_ready()
    }

    /// The in-process simulated cell (`start_sim`), for ground truth.
    pub fn sim(&self) -> Option<&sim::cell::SimCell> {
        self.sim.as_ref()
    }

    /// The job runner (what the API's job endpoints call).
    pub fn jobs(&self) -> Arc<JobRunner> {
        self.runner.clone()
    }

    pub fn journal(&self) -> Arc<Mutex<Journal>> {
        self.journal.clone()
    }

    /// The control interface to the robot.
    pub fn control(&self) -> Arc<UrControl> {
        self.control.clone()
    }

    /// Graceful shutdown: API closed, running job aborted, robot stopped, connections closed.
    pub async fn shutdown(mut self, reason: &str) -> ShutdownReport {
        let t0 = Instant::now();
        tracing::info!(target: "serve", "{reason}: shutting down");
        if let Some(s) = self.stop_api.take() {
            let _ = s.send(());
        }
        let aborted_job = self.runner.shutdown(reason).await;
        let _ = self.stop_supervisor.send(true);
        let _ = (&mut self.supervisor).await;
        let robot_stopped = stop_robot(&self.control).await;
        let _ = tokio::time::timeout(Duration::from_secs(2), &mut self.api_task).await;
        self.api_task.abort();
        drop(self.runner);
        if let Ok(c) = Arc::try_unwrap(self.control) {
            c.close().await;
        }
        if let Some(sim) = self.sim.take() {
            sim.shutdown();
        }
        tracing::info!(target: "serve", "stopped {:?} after start", self.started.elapsed());
        ShutdownReport {
            aborted_job,
            robot_stopped,
            seconds: t0.elapsed().as_secs_f64(),
        }
    }
}

/// `stopj` (when the control program runs) and wait up to 2 s until the robot reports zero
/// joint speeds.
pub async fn stop_robot(control: &UrControl) -> bool {
    let st = control.status();
    if st.program_running && !st.protective_stop {
        if let Err(e) = control.stop_j(control.config().stop_acc_j).await {
            tracing::warn!(target: "serve", "stopj: {e}");
        }
    }
    let mut rx = control.subscribe();
    tokio::time::timeout(
        Duration::from_secs(2),
        rx.wait_for(|s| s.data.actual_qd.iter().all(|v| v.abs() < 1e-6)),
    )
    .await
    .map(|r| r.is_ok())
    .unwrap_or(false)
}

/// The READY line `cell serve` prints (and tests and the benchmark wait for).
pub fn ready_line(api: SocketAddr, after: Duration) -> String {
    format!(
        "READY: operator API on http://{api}/ ({:.3} s after start)",
        after.as_secs_f64()
    )
}

/// Reported when the service is up but not ready.
pub fn not_ready_line(api: SocketAddr, why: &str) -> String {
    format!("NOT READY: {why} (operator API on http://{api}/)")
}

/// An event for the API's stream.
pub(crate) fn event(kind: &str, data: Value) -> ApiEvent {
    ApiEvent {
        kind: kind.into(),
        data,
    }
}
