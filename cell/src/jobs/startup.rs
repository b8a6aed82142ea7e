//! Controller bring-up, as every command that moves the robot does it: dashboard `startup`
//! (power on, brake release, safety mode NORMAL), the RTDE control connection, and the control
//! script sent to the script port and running.

use cell_types::cell::CellDescription;
use drivers::ur::control::{ControlConfig, UrControl};
use drivers::ur::dashboard::{DashboardClient, StartupOptions};
use std::time::Duration;

/// Where the controller's servers are (`host:port` each).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ControllerAddrs {
    pub dashboard: String,
    pub rtde: String,
    pub script: String,
}

impl ControllerAddrs {
    /// From `[robot.controller]` of the cell description.
    pub fn of_cell(cell: &CellDescription) -> Result<ControllerAddrs, String> {
        let c = cell.robot.controller.as_ref().ok_or_else(|| {
            format!(
                "{}: robot.controller: missing (host, and optionally dashboard_port, script_port, rtde_port)",
                cell.path.display()
            )
        })?;
        Ok(ControllerAddrs {
            dashboard: format!("{}:{}", c.host, c.dashboard_port),
            rtde: format!("{}:{}", c.host, c.rtde_port),
            script: format!("{}:{}", c.host, c.script_port),
        })
    }
}

/// Brings the controller up and connects the control interface with the default watchdog
/// (the control script stops the robot when the PC's writes pause for 50 ms); the dashboard
/// stays connected (protective-stop recovery needs it).
pub async fn connect_controller(
    addrs: &ControllerAddrs,
) -> Result<(UrControl, DashboardClient), String> {
    connect_controller_with(addrs, Duration::from_millis(50)).await
}

/// Watchdog for a simulated cell running in the same process: rendering and localization keep
/// every core busy, and on a loaded machine the PC's 8 ms watchdog writes were seen to pause for
/// more than 50 ms (the script then stops the robot, as it must on a real cell). 250 ms, as the
/// end-to-end servo tests use, still stops a robot whose PC is gone well within a second.
pub const SIM_WATCHDOG: Duration = Duration::from_millis(250);

/// [`connect_controller`] with the control script's watchdog timeout `watchdog`.
pub async fn connect_controller_with(
    addrs: &ControllerAddrs,
    watchdog: Duration,
) -> Result<(UrControl, DashboardClient), String> {
    let mut dashboard = DashboardClient::connect(&addrs.dashboard, Duration::from_secs(2))
        .await
        .map_err(|e| format!("dashboard {}: {e}", addrs.dashboard))?;
    dashboard
        .startup(&StartupOptions {
            poll_interval: Duration::from_millis(20),
            ..Default::default()
        })
        .await
        .map_err(|e| format!("dashboard {}: startup: {e}", addrs.dashboard))?;
    let host = addrs
        .rtde
        .rsplit_once(':')
        .map_or(addrs.rtde.as_str(), |h| h.0);
    let mut cfg = ControlConfig::new(host);
    cfg.rtde.addr = addrs.rtde.clone();
    cfg.script_addr = addrs.script.clone();
    cfg.watchdog_timeout = watchdog;
    let control = UrControl::connect(cfg)
        .await
        .map_err(|e| format!("RTDE {}: {e}", addrs.rtde))?;
    control
        .start_program()
        .await
        .map_err(|e| format!("control script via {}: {e}", addrs.script))?;
    Ok((control, dashboard))
}
