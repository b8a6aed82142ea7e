//! Helpers for the end-to-end tests: an emulated UR5e controller (`sim::controller`) on its own
//! loopback address with ephemeral ports, the cell's control interface (`drivers::ur`)
//! connected to it, and a TCP proxy whose connections a test can cut.

use drivers::ur::control::{ControlConfig, UrControl};
use drivers::ur::dashboard::{DashboardClient, StartupOptions};
use programs::robot::Robot;
use sim::controller::{
    robot_mode, ArmKinematics, ChainKinematics, ContactMonitor, Emulator, EmulatorConfig,
    EmulatorHandle,
};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;

/// The UR5e description shared with the project (`../shared`, beside the checkout).
pub const UR5E_URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

/// `127.0.0.<octet>`: each test uses its own address so tests run in parallel.
pub fn loopback(octet: u8) -> IpAddr {
    IpAddr::V4(Ipv4Addr::new(127, 0, 0, octet))
}

/// The UR5e robot model (URDF root `base_link`).
pub fn ur5e_robot() -> Robot {
    Robot::from_urdf_file(Path::new(UR5E_URDF), &Default::default()).expect("UR5e URDF loads")
}

/// Emulator kinematics: the chain `base` → `tool0` of the UR5e.
pub fn ur5e_kinematics() -> ChainKinematics {
    ChainKinematics::from_urdf_file(Path::new(UR5E_URDF)).expect("UR5e chain base->tool0")
}

/// Options for [`start_emulator`].
pub struct EmuOptions {
    pub octet: u8,
    /// Robot mode at start (a real controller boots in POWER_OFF).
    pub start_mode: i32,
    pub initial_q: Option<[f64; 6]>,
    /// Delay before a protective stop may be unlocked (real robot: 5 s).
    pub unlock_delay_s: f64,
    pub monitor: Option<Box<dyn ContactMonitor>>,
}

impl EmuOptions {
    pub fn new(octet: u8) -> Self {
        EmuOptions {
            octet,
            start_mode: robot_mode::POWER_OFF,
            initial_q: None,
            unlock_delay_s: 5.0,
            monitor: None,
        }
    }
}

/// Starts an emulated UR5e on `127.0.0.<octet>`, every server on an ephemeral port.
pub async fn start_emulator(opts: EmuOptions) -> EmulatorHandle {
    let mut cfg = EmulatorConfig::ephemeral(loopback(opts.octet));
    cfg.controller.start_mode = opts.start_mode;
    cfg.controller.unlock_delay_s = opts.unlock_delay_s;
    if let Some(q) = opts.initial_q {
        cfg.controller.initial_q = q;
    }
    let kin: Box<dyn ArmKinematics> = Box::new(ur5e_kinematics());
    Emulator::start(cfg, kin, opts.monitor)
        .await
        .expect("emulator starts on loopback")
}

/// Control configuration for the emulator's RTDE (`rtde_addr`) and secondary script port
/// (30002, the second script address), with a given watchdog timeout.
pub fn control_config(h: &EmulatorHandle, watchdog: Duration) -> ControlConfig {
    let mut c = ControlConfig::new(&h.rtde_addr.ip().to_string());
    c.rtde.addr = h.rtde_addr.to_string();
    c.script_addr = h.script_addrs[1].to_string();
    c.watchdog_timeout = watchdog;
    c
}

/// Dashboard client connected to the emulator.
pub async fn dashboard(h: &EmulatorHandle) -> DashboardClient {
    DashboardClient::connect(&h.dashboard_addr.to_string(), Duration::from_secs(2))
        .await
        .expect("dashboard connects")
}

/// The whole bring-up: dashboard `startup()`, RTDE control connection, control program sent
/// to the script port and running.
pub async fn bring_up(h: &EmulatorHandle, cfg: ControlConfig) -> (UrControl, DashboardClient) {
    let mut d = dashboard(h).await;
    d.startup(&StartupOptions {
        poll_interval: Duration::from_millis(20),
        ..Default::default()
    })
    .await
    .expect("startup");
    let ctl = UrControl::connect(cfg).await.expect("control connects");
    ctl.start_program().await.expect("control program runs");
    (ctl, d)
}

/// Polls `f` on the emulator's ground-truth state until it holds or `timeout` passes; returns
/// the time it took.
pub async fn wait_state(
    h: &EmulatorHandle,
    timeout: Duration,
    what: &str,
    f: impl Fn(&sim::controller::RobotState) -> bool,
) -> Duration {
    let t0 = Instant::now();
    loop {
        let s = h.state();
        if f(&s) {
            return t0.elapsed();
        }
        if t0.elapsed() > timeout {
            panic!("timed out after {timeout:?} waiting for {what}; last state: q={:?} qd={:?} robot_mode={} safety_mode={} runtime_state={} out_int[24..30]={:?}",
                s.actual_q, s.actual_qd, s.robot_mode, s.safety_mode, s.runtime_state, &s.output_int[24..30]);
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
}

/// Largest |a_k - b_k|.
pub fn max_abs_diff(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// A TCP proxy on loopback that forwards to `target` and can cut every open connection
/// (as a crashed switch would: [`cut`](Self::cut), new connections are accepted at once), or
/// cut them and refuse new ones for a while (as a pulled cable would:
/// [`cut_for`](Self::cut_for)).
pub struct CutProxy {
    pub addr: SocketAddr,
    cut: watch::Sender<u64>,
    /// New connections are closed unanswered until then.
    refuse_until: Arc<std::sync::Mutex<Option<Instant>>>,
    /// Connections closed unanswered while refusing.
    refused: Arc<std::sync::atomic::AtomicU64>,
    accept: tokio::task::JoinHandle<()>,
}

impl CutProxy {
    pub async fn start(bind: IpAddr, target: SocketAddr) -> CutProxy {
        let l = TcpListener::bind((bind, 0)).await.expect("proxy binds");
        let addr = l.local_addr().expect("proxy address");
        let (cut, rx) = watch::channel(0u64);
        let rx = Arc::new(rx);
        let refuse_until: Arc<std::sync::Mutex<Option<Instant>>> = Default::default();
        let refused: Arc<std::sync::atomic::AtomicU64> = Default::default();
        let (until, count) = (refuse_until.clone(), refused.clone());
        let accept = tokio::spawn(async move {
            while let Ok((client, _)) = l.accept().await {
                let refusing = until
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .is_some_and(|t| Instant::now() < t);
                if refusing {
                    // nothing behind the proxy answers: the client sees the connection close
                    // before any reply (loopback cannot model a connect that never completes)
                    count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    drop(client);
                    continue;
                }
                let mut rx = (*rx).clone();
                rx.mark_unchanged();
                tokio::spawn(async move {
                    let Ok(server) = TcpStream::connect(target).await else {
                        return;
                    };
                    let _ = client.set_nodelay(true);
                    let _ = server.set_nodelay(true);
                    let (mut cr, mut cw) = client.into_split();
                    let (mut sr, mut sw) = server.into_split();
                    tokio::select! {
                        _ = tokio::io::copy(&mut cr, &mut sw) => {}
                        _ = tokio::io::copy(&mut sr, &mut cw) => {}
                        _ = rx.changed() => {}
                    }
                    // dropping both halves closes both sockets
                });
            }
        });
        CutProxy {
            addr,
            cut,
            refuse_until,
            refused,
            accept,
        }
    }

    /// Closes every connection open now; new connections are accepted at once.
    pub fn cut(&self) {
        self.cut.send_modify(|n| *n += 1);
    }

    /// Closes every connection open now and closes new ones unanswered for `d` (a pulled
    /// cable, plugged back in after `d`).
    pub fn cut_for(&self, d: Duration) {
        // refuse first, so that a reconnect cannot slip in between the cut and the refusal
        *self.refuse_until.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now() + d);
        self.cut();
    }

    /// Connections closed unanswered while refusing, so far.
    pub fn refused(&self) -> u64 {
        self.refused.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl Drop for CutProxy {
    fn drop(&mut self) {
        self.accept.abort();
    }
}

pub mod serve;
pub use serve::*;

/// The simulated cell of `cell` (a cell.toml) with its RTDE link running through a
/// [`CutProxy`] on `127.0.0.<octet>`, and `cell serve` started on it with `cfg`; READY.
pub async fn serve_through_rtde_proxy(
    cell: &Path,
    cfg: cell::serve::ServeConfig,
    octet: u8,
) -> (sim::cell::SimCell, CutProxy, cell::serve::Service) {
    use cell::serve::{Environment, Service};
    let desc = cell_types::cell::CellDescription::load(cell).unwrap();
    let sim = sim::cell::SimCell::start(&desc, None, EmulatorConfig::ephemeral(loopback(octet)))
        .await
        .unwrap();
    let proxy = CutProxy::start(loopback(octet), sim.emulator().rtde_addr).await;
    let Environment::Given {
        mut controller,
        sensors,
    } = Service::sim_environment(&sim).unwrap()
    else {
        unreachable!()
    };
    controller.rtde = proxy.addr.to_string();
    let s = Service::start(
        cfg,
        Environment::Given {
            controller,
            sensors,
        },
    )
    .await
    .expect("serve starts through the proxy");
    assert!(s.ready_after().is_some(), "{:#}", s.status());
    (sim, proxy, s)
}

/// `POST /api/jobs {"program": program}` with the bearer `token`; asserts 202, returns the id.
pub async fn start_job(s: &cell::serve::Service, token: &str, program: &str) -> String {
    let (code, r) = post_job(s.api_addr(), token, program).await;
    assert_eq!(code, 202, "{r}");
    r["id"].as_str().unwrap().to_string()
}

/// Polls `GET /api/jobs/ID`, calling `during` on every poll, until the job has ended and the
/// runner has finished with it (after a failed or aborted job it still checks that the robot
/// is at rest, and refuses a new job until then, as an operator client sees in the status
/// `job` field); returns the job.
pub async fn wait_job_end(
    s: &cell::serve::Service,
    id: &str,
    timeout: Duration,
    mut during: impl FnMut(),
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        during();
        let (code, j) = http(s.api_addr(), "GET", &format!("/api/jobs/{id}"), None, "").await;
        if code == 200
            && !matches!(j["state"].as_str(), Some("started" | "stage"))
            && s.jobs().running().as_deref() != Some(id)
        {
            return j;
        }
        assert!(
            t0.elapsed() < timeout,
            "job {id} still running after {timeout:?}: {j:#}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
