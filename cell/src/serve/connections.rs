//! The cell's connections as `cell serve` holds them: the UR controller (dashboard, RTDE
//! control interface, control program on the script port), the sensors and the serial
//! peripherals, each brought up with retries and then watched by the supervisor
//! (`super::supervise`).

use cell_types::cell::CellDescription;
use drivers::sensor::Sensor;
use drivers::serial::config::PeripheralConfig;
use drivers::serial::modbus::ModbusRtu;
use drivers::ur::control::{ControlConfig, ControlError, UrControl};
use drivers::ur::dashboard::{DashboardClient, DashboardError, StartupOptions};
use drivers::ur::rtde::Backoff;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// `host:port` of the controller's dashboard, RTDE and script (secondary, 30002) servers.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ControllerAddrs {
    pub dashboard: String,
    pub rtde: String,
    pub script: String,
}

impl ControllerAddrs {
    /// From `[robot.controller]` of the cell description.
    pub fn from_description(desc: &CellDescription) -> Result<Self, String> {
        let c = desc.robot.controller.as_ref().ok_or_else(|| {
            format!(
                "{}: robot.controller: missing (host = \"ADDRESS\" of the UR controller or of `cell sim`), or serve with --sim",
                desc.path.display()
            )
        })?;
        if c.host.trim().is_empty() {
            return Err(format!(
                "{}: robot.controller.host: empty",
                desc.path.display()
            ));
        }
        // IPv6 literals need brackets in `host:port`
        let host = if c.host.contains(':') && !c.host.starts_with('[') {
            format!("[{}]", c.host)
        } else {
            c.host.clone()
        };
        Ok(ControllerAddrs {
            dashboard: format!("{host}:{}", c.dashboard_port),
            rtde: format!("{host}:{}", c.rtde_port),
            script: format!("{host}:{}", c.script_port),
        })
    }

    /// The control interface settings for these addresses with the given watchdog.
    pub fn control_config(&self, watchdog: Duration) -> ControlConfig {
        let mut c = ControlConfig::new("0.0.0.0");
        c.rtde.addr = self.rtde.clone();
        c.script_addr = self.script.clone();
        c.watchdog_timeout = watchdog;
        c
    }
}

/// Retries `f` with `backoff` until it succeeds or `deadline` passes; returns the last error.
pub async fn retry<T, E: std::fmt::Display, F, Fut>(
    what: &str,
    backoff: &Backoff,
    deadline: Instant,
    mut f: F,
) -> Result<T, E>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, E>>,
{
    let mut attempt = 0u32;
    loop {
        match f().await {
            Ok(v) => return Ok(v),
            Err(e) => {
                attempt += 1;
                let wait = backoff.delay(attempt);
                if Instant::now() + wait > deadline {
                    return Err(e);
                }
                tracing::info!(target: "serve", "{what}: {e}; retry {attempt} in {wait:?}");
                tokio::time::sleep(wait).await;
            }
        }
    }
}

/// Connects the dashboard and runs `startup()` (power on, brake release, safety NORMAL).
pub async fn dashboard_startup(addrs: &ControllerAddrs) -> Result<DashboardClient, DashboardError> {
    let mut d = DashboardClient::connect(&addrs.dashboard, Duration::from_secs(2)).await?;
    d.startup(&StartupOptions {
        poll_interval: Duration::from_millis(20),
        ..Default::default()
    })
    .await?;
    Ok(d)
}

/// Connects RTDE with the control recipes and starts the control program.
pub async fn control_startup(cfg: ControlConfig) -> Result<UrControl, ControlError> {
    let ctl = UrControl::connect(cfg).await?;
    ctl.start_program().await?;
    Ok(ctl)
}

/// A sensor held by the service; a job locks it to capture.
pub struct SensorHandle {
    pub name: String,
    pub device: Arc<tokio::sync::Mutex<Box<dyn Sensor>>>,
}

/// A serial peripheral: its settings and the open line, `None` while it is not open.
pub struct PeripheralHandle {
    pub config: PeripheralConfig,
    pub line: Arc<tokio::sync::Mutex<Option<ModbusRtu<tokio_serial::SerialStream>>>>,
}

/// The peripherals of the cell description, validated (not yet opened).
pub fn peripherals_of(desc: &CellDescription) -> Result<Vec<PeripheralHandle>, String> {
    desc.peripherals
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let config = PeripheralConfig::from_description(p)
                .map_err(|e| format!("{}: peripherals[{i}]: {e}", desc.path.display()))?;
            Ok(PeripheralHandle {
                config,
                line: Arc::new(tokio::sync::Mutex::new(None)),
            })
        })
        .collect()
}

/// The sensors of the cell description, built by `drivers::sensor::from_description`.
pub fn sensors_of(desc: &CellDescription) -> Result<Vec<SensorHandle>, String> {
    let dir = desc
        .path
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .to_path_buf();
    desc.sensors
        .iter()
        .map(|s| {
            let device = drivers::sensor::from_description(s, &dir)
                .map_err(|e| format!("{}: sensors: {e}", desc.path.display()))?;
            Ok(SensorHandle {
                name: s.name.clone(),
                device: Arc::new(tokio::sync::Mutex::new(device)),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_from_the_description_and_missing_controller() {
        let dir = std::env::temp_dir().join(format!("cell-serve-addrs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // The description loader checks that the URDF exists; its content is not read here.
        std::fs::write(dir.join("r.urdf"), "<robot name=\"r\"/>").unwrap();
        let text = "[robot]\nurdf = \"r.urdf\"\nbase_link = \"base_link\"\nflange_link = \"tool0\"\n[robot.controller]\nhost = \"10.0.0.7\"\nrtde_port = 31004\n";
        let d = CellDescription::from_toml_str(text, &dir.join("cell.toml")).unwrap();
        let a = ControllerAddrs::from_description(&d).unwrap();
        assert_eq!(a.dashboard, "10.0.0.7:29999");
        assert_eq!(a.rtde, "10.0.0.7:31004");
        assert_eq!(a.script, "10.0.0.7:30002");
        let c = a.control_config(Duration::from_millis(80));
        assert_eq!(c.rtde.addr, "10.0.0.7:31004");
        assert_eq!(c.watchdog_timeout, Duration::from_millis(80));
        let v6 = text.replace("10.0.0.7", "::1");
        let d = CellDescription::from_toml_str(&v6, &dir.join("cell.toml")).unwrap();
        assert_eq!(
            ControllerAddrs::from_description(&d).unwrap().rtde,
            "[::1]:31004"
        );
        let none =
            "[robot]\nurdf = \"r.urdf\"\nbase_link = \"base_link\"\nflange_link = \"tool0\"\n";
        let d = CellDescription::from_toml_str(none, &dir.join("cell.toml")).unwrap();
        let e = ControllerAddrs::from_description(&d).unwrap_err();
        assert!(
            e.contains("robot.controller: missing") && e.contains("--sim"),
            "{e}"
        );
    }

    #[tokio::test]
    async fn retry_gives_up_at_the_deadline_with_the_last_error() {
        let b = Backoff {
            initial: Duration::from_millis(5),
            max: Duration::from_millis(20),
            max_attempts: None,
        };
        let mut n = 0;
        let t0 = Instant::now();
        let r: Result<(), String> = retry("x", &b, t0 + Duration::from_millis(100), || {
            n += 1;
            let k = n;
            async move { Err(format!("attempt {k}")) }
        })
        .await;
        assert!(t0.elapsed() < Duration::from_millis(200));
        assert!(n >= 3, "{n}");
        assert_eq!(r.unwrap_err(), format!("attempt {n}"));
        let mut m = 0;
        let r: Result<u32, String> =
            retry("y", &b, Instant::now() + Duration::from_secs(5), || {
                m += 1;
                let k = m;
                async move {
                    if k < 3 {
                        Err("no".to_string())
                    } else {
                        Ok(k)
                    }
                }
            })
            .await;
        assert_eq!(r.unwrap(), 3);
    }
}
