//! The supervisor: one task that watches every connection of the cell, reconnects what dropped
//! (with exponential backoff, so a controller that is rebooting is not hammered) and publishes
//! the cell status the API and page show.
//!
//! - RTDE: the client reconnects by itself (`drivers::ur::rtde`); the supervisor reports its
//!   link state and reconnect count. The client's reconnect counter is compared every tick, so
//!   a drop that was over before the supervisor sampled the link (the client can reconnect
//!   within one 100 ms tick) is still reported: a `log` event on the event stream and
//!   `connections.rtde.last_loss` in the status. Such a drop does not put the cell in `fault`
//!   after the fact: when the supervisor learns of it the link is up again with a fresh
//!   handshake, so there is nothing left to refuse jobs for; a job that ran across it is failed
//!   by the runner, and a watchdog stop it latched in the control program is cleared by the
//!   runner before the next job.
//! - Control program: when RTDE is up, the robot RUNNING, no protective stop and no job
//!   running, but the program is not running (the controller restarted, someone pressed stop
//!   on the pendant), the supervisor sends it again.
//! - Dashboard: polled every second (`robotmode`); a broken connection is reopened.
//! - Sensors: `health()` every second (skipped while a job holds the sensor).
//! - Peripherals: opened, and reopened after an I/O error, with backoff.
//!
//! A protective stop is reported, never cleared by the supervisor: unlocking one is a person's
//! decision after looking at the cell.

use super::api::ApiEvent;
use super::connections::{ControllerAddrs, PeripheralHandle, SensorHandle};
use super::runner::JobRunner;
use super::service::event;
use drivers::sensor::Health as SensorHealth;
use drivers::ur::control::{ControlStatus, UrControl};
use drivers::ur::dashboard::DashboardClient;
use drivers::ur::enums::RobotMode;
use drivers::ur::rtde::{Backoff, LinkState};
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::{broadcast, watch};

/// One connection's state.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Link {
    pub up: bool,
    pub detail: String,
    /// Times it was re-established after a loss.
    pub reconnects: u64,
    /// The most recent loss, kept after the link is back (RTDE only so far).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub last_loss: Option<LinkLoss>,
}

/// A connection loss as the supervisor noticed it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LinkLoss {
    /// When the supervisor noticed it (seconds since the UNIX epoch).
    pub at_unix_s: f64,
    /// Whether a supervisor tick saw the link down; `false`: the client had already
    /// reconnected when the supervisor looked.
    pub seen_down: bool,
    pub message: String,
}

impl Link {
    fn new(detail: impl Into<String>) -> Link {
        Link {
            up: false,
            detail: detail.into(),
            reconnects: 0,
            last_loss: None,
        }
    }
    fn up(detail: impl Into<String>) -> Link {
        Link {
            up: true,
            ..Link::new(detail)
        }
    }
    fn set(&mut self, up: bool, detail: impl Into<String>) {
        if up && !self.up && self.detail != "connecting" {
            self.reconnects += 1;
        }
        self.up = up;
        self.detail = detail.into();
    }
}

/// Health of the cell's connections and the calibration, as the supervisor last saw it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Health {
    pub dashboard: Link,
    pub rtde: Link,
    pub control_program: Link,
    pub sensors: BTreeMap<String, Link>,
    pub peripherals: BTreeMap<String, Link>,
    /// Why the calibration cannot be used, `None` when it is plausible.
    pub calibration: Option<String>,
    /// The robot state over RTDE.
    pub robot: Option<ControlStatus>,
}

impl Health {
    pub fn new(
        controller: &ControllerAddrs,
        sensors: &[SensorHandle],
        peripherals: &[PeripheralHandle],
        calibration: Option<String>,
    ) -> Health {
        Health {
            dashboard: Link::up(controller.dashboard.clone()),
            rtde: Link::up(controller.rtde.clone()),
            control_program: Link::up("running"),
            sensors: sensors
                .iter()
                .map(|s| (s.name.clone(), Link::new("connecting")))
                .collect(),
            peripherals: peripherals
                .iter()
                .map(|p| (p.config.name.clone(), Link::new("connecting")))
                .collect(),
            calibration,
            robot: None,
        }
    }

    /// Updates the RTDE link from one look at the client: its link state, whether its reader
    /// is connected, and its reconnect counter. `seen` is the counter at the previous look.
    /// Returns a message when the link went down or was re-established since then, for the
    /// log and the event stream. A counter that advanced is a loss even when no look saw the
    /// link down: the client reconnects by itself, often faster than one supervisor tick.
    pub fn observe_rtde(
        &mut self,
        addr: &str,
        link: &LinkState,
        connected: bool,
        reconnects: u64,
        seen: &mut u64,
    ) -> Vec<String> {
        let was_up = self.rtde.up;
        let before = self.rtde.detail.clone();
        match link {
            LinkState::Connected { .. } if connected => {
                self.rtde.up = true;
                self.rtde.detail = addr.to_string();
            }
            // the reader has just lost the connection and not yet published it
            LinkState::Connected { .. } => {
                self.rtde.up = false;
                self.rtde.detail = "lost (reconnecting)".into();
            }
            LinkState::Reconnecting { attempt, error } => {
                self.rtde.up = false;
                self.rtde.detail = format!("reconnecting (attempt {attempt}): {error}");
            }
            LinkState::Closed { error } => {
                self.rtde.up = false;
                self.rtde.detail = format!("closed: {error}");
            }
        }
        self.rtde.reconnects = reconnects;
        let up = self.rtde.up;
        let mut out = Vec::new();
        if was_up && !up {
            let message = format!("RTDE link to {addr} lost: {}", self.rtde.detail);
            self.rtde.last_loss = Some(LinkLoss {
                at_unix_s: unix_now(),
                seen_down: true,
                message: message.clone(),
            });
            out.push(message);
        }
        // Counted only once the link is seen up: the client counts a reconnect when the
        // handshake succeeds, a moment before it publishes the link as connected.
        let new = reconnects.saturating_sub(*seen);
        if up && new > 0 {
            *seen = reconnects;
            let times = if new == 1 {
                "once".to_string()
            } else {
                format!("{new} times")
            };
            let message = if was_up {
                format!(
                    "RTDE link to {addr} was lost and re-established ({times}) between two supervisor checks; {reconnects} reconnect(s) since start"
                )
            } else {
                format!(
                    "RTDE link to {addr} re-established ({times}) after: {before}; {reconnects} reconnect(s) since start"
                )
            };
            self.rtde.last_loss = Some(LinkLoss {
                at_unix_s: unix_now(),
                seen_down: !was_up,
                message: message.clone(),
            });
            out.push(message);
        }
        out
    }

    /// Why no job can start now, `None` when the cell is ready.
    pub fn not_ready(&self) -> Option<String> {
        if let Some(r) = &self.robot {
            if r.protective_stop {
                return Some(format!(
                    "protective stop (safety mode {}): clear it on the teach pendant or the dashboard after checking the cell",
                    r.safety_mode
                ));
            }
            if r.robot_mode != RobotMode::Running {
                return Some(format!("robot mode {} (not RUNNING)", r.robot_mode));
            }
        }
        let links = [
            ("RTDE", &self.rtde),
            ("control program", &self.control_program),
            ("dashboard", &self.dashboard),
        ];
        for (name, l) in links {
            if !l.up {
                return Some(format!("{name}: {}", l.detail));
            }
        }
        for (kind, map) in [("sensor", &self.sensors), ("peripheral", &self.peripherals)] {
            for (name, l) in map {
                if !l.up {
                    return Some(format!("{kind} `{name}`: {}", l.detail));
                }
            }
        }
        self.calibration
            .as_ref()
            .map(|c| format!("calibration: {c}"))
    }

    /// The status document of `/api/status`.
    pub fn document(&self, job: Option<String>) -> Value {
        let not_ready = self.not_ready();
        let state = match (&job, &not_ready) {
            (Some(_), _) => "running",
            (None, None) => "ready",
            (None, Some(_)) => {
                let fault = self.robot.is_some_and(|r| r.protective_stop)
                    || !self.rtde.up
                    || !self.control_program.up
                    || !self.dashboard.up;
                if fault {
                    "fault"
                } else {
                    "not_ready"
                }
            }
        };
        let robot = self.robot.map(|r| {
            json!({
                "robot_mode": r.robot_mode.to_string(),
                "safety_mode": r.safety_mode.to_string(),
                "runtime_state": r.runtime_state.to_string(),
                "program_running": r.program_running,
                "script_state": format!("{:?}", r.script_state),
                "error_code": r.error_code,
                "actual_q": r.actual_q,
                "controller_time": r.timestamp,
            })
        });
        json!({
            "state": state,
            "detail": not_ready.unwrap_or_default(),
            "job": job,
            "robot": robot,
            "connections": {
                "dashboard": self.dashboard,
                "rtde": self.rtde,
                "control_program": self.control_program,
                "sensors": self.sensors,
                "peripherals": self.peripherals,
            },
            "calibration": self.calibration.clone().unwrap_or_else(|| "ok".into()),
        })
    }
}

/// Retry schedule of one connection.
struct Retry {
    backoff: Backoff,
    attempt: u32,
    next: Instant,
}

impl Retry {
    fn new() -> Retry {
        Retry {
            backoff: Backoff {
                initial: Duration::from_millis(200),
                max: Duration::from_secs(5),
                max_attempts: None,
            },
            attempt: 0,
            next: Instant::now(),
        }
    }
    fn due(&self) -> bool {
        Instant::now() >= self.next
    }
    fn failed(&mut self) -> Duration {
        self.attempt += 1;
        let d = self.backoff.delay(self.attempt);
        self.next = Instant::now() + d;
        d
    }
    fn succeeded(&mut self) {
        self.attempt = 0;
        self.next = Instant::now();
    }
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

fn lock(h: &Mutex<Health>) -> std::sync::MutexGuard<'_, Health> {
    h.lock().unwrap_or_else(|p| p.into_inner())
}

/// Runs until `stop` turns true. Sends on `first_pass` after the first round of checks.
#[allow(clippy::too_many_arguments)]
pub async fn supervise(
    control: Arc<UrControl>,
    dashboard: DashboardClient,
    addrs: ControllerAddrs,
    sensors: Arc<Vec<SensorHandle>>,
    peripherals: Vec<PeripheralHandle>,
    health: Arc<Mutex<Health>>,
    runner: Arc<JobRunner>,
    status: watch::Sender<Value>,
    events: broadcast::Sender<ApiEvent>,
    mut stop: watch::Receiver<bool>,
    mut first_pass: Option<tokio::sync::oneshot::Sender<()>>,
) {
    let mut dashboard = Some(dashboard);
    let mut dash_retry = Retry::new();
    let mut program_retry = Retry::new();
    let mut peripheral_retry: Vec<Retry> = peripherals.iter().map(|_| Retry::new()).collect();
    let mut last_slow = Instant::now() - Duration::from_secs(10);
    let mut last_state = (String::new(), String::new());
    // reconnects the client had made when the supervisor last looked
    let mut rtde_seen = control.rtde().stats().reconnects;
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => {}
        }
        if *stop.borrow() {
            return;
        }
        // --- RTDE and the robot (every tick: cheap, read from the client's watch)
        let link = control.rtde().link().borrow().clone();
        let connected = control.rtde().is_connected();
        let st = control.status();
        let reconnects = control.rtde().stats().reconnects;
        {
            let mut h = lock(&health);
            for message in h.observe_rtde(&addrs.rtde, &link, connected, reconnects, &mut rtde_seen)
            {
                tracing::warn!(target: "serve", "{message}");
                let _ = events.send(event(
                    "log",
                    json!({ "message": message, "connection": "rtde", "reconnects": reconnects }),
                ));
            }
            h.robot = connected.then_some(st);
            if connected {
                let up = st.program_running;
                let detail = if up {
                    "running".to_string()
                } else {
                    format!("not running (runtime state {})", st.runtime_state)
                };
                h.control_program.set(up, detail);
            } else {
                h.control_program.up = false;
                h.control_program.detail = "unknown (RTDE down)".into();
            }
        }
        // --- the control program: restart when it stopped and nothing forbids it
        if connected
            && !st.program_running
            && !st.protective_stop
            && st.robot_mode == RobotMode::Running
            && runner.running().is_none()
            && program_retry.due()
        {
            match control.start_program().await {
                Ok(()) => {
                    program_retry.succeeded();
                    tracing::info!(target: "serve", "control program restarted");
                    let _ = events.send(event(
                        "log",
                        json!({ "message": "control program restarted" }),
                    ));
                }
                Err(e) => {
                    let d = program_retry.failed();
                    tracing::warn!(target: "serve", "control program: {e}; next try in {d:?}");
                    lock(&health).control_program.detail = format!("restart failed: {e}");
                }
            }
        }

        // --- once a second: dashboard, sensors, peripherals
        if last_slow.elapsed() >= Duration::from_secs(1) || first_pass.is_some() {
            last_slow = Instant::now();
            match dashboard.as_mut() {
                Some(d) => match tokio::time::timeout(Duration::from_secs(2), d.robot_mode()).await
                {
                    Ok(Ok(_)) => lock(&health).dashboard.set(true, addrs.dashboard.clone()),
                    Ok(Err(e)) => {
                        lock(&health).dashboard.set(false, format!("lost: {e}"));
                        dashboard = None;
                    }
                    Err(_) => {
                        lock(&health)
                            .dashboard
                            .set(false, "lost: no reply within 2 s");
                        dashboard = None;
                    }
                },
                None if dash_retry.due() => {
                    match DashboardClient::connect(&addrs.dashboard, Duration::from_secs(2)).await {
                        Ok(d) => {
                            dash_retry.succeeded();
                            lock(&health).dashboard.set(true, addrs.dashboard.clone());
                            dashboard = Some(d);
                        }
                        Err(e) => {
                            let d = dash_retry.failed();
                            lock(&health).dashboard.detail =
                                format!("reconnecting (next try in {d:?}): {e}");
                        }
                    }
                }
                None => {}
            }
            for s in sensors.iter() {
                // a job capturing holds the lock: its health is then known to be fine
                if let Ok(dev) = s.device.try_lock() {
                    let (up, detail) = match dev.health() {
                        SensorHealth::Ok => (true, "ok".to_string()),
                        SensorHealth::Degraded(why) => (true, format!("degraded: {why}")),
                        SensorHealth::Failed(why) => (false, format!("failed: {why}")),
                    };
                    if let Some(l) = lock(&health).sensors.get_mut(&s.name) {
                        l.set(up, detail);
                    }
                }
            }
            for (p, retry) in peripherals.iter().zip(peripheral_retry.iter_mut()) {
                let mut line = p.line.lock().await;
                if line.is_some() || !retry.due() {
                    continue;
                }
                match p.config.open() {
                    Ok(l) => {
                        *line = Some(l);
                        retry.succeeded();
                        if let Some(h) = lock(&health).peripherals.get_mut(&p.config.name) {
                            h.set(true, p.config.port.clone());
                        }
                    }
                    Err(e) => {
                        let d = retry.failed();
                        if let Some(h) = lock(&health).peripherals.get_mut(&p.config.name) {
                            h.up = false;
                            h.detail = format!("{}: {e} (next try in {d:?})", p.config.port);
                        }
                    }
                }
            }
        }

        // --- publish
        let doc = lock(&health).document(runner.running());
        let key = (
            doc["state"].as_str().unwrap_or_default().to_string(),
            doc["detail"].as_str().unwrap_or_default().to_string(),
        );
        if key != last_state {
            tracing::info!(target: "serve", "cell {}{}", key.0, if key.1.is_empty() { String::new() } else { format!(": {}", key.1) });
            let _ = events.send(event("status", doc.clone()));
            last_state = key;
        }
        status.send_replace(doc);
        if let Some(tx) = first_pass.take() {
            let _ = tx.send(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_follows_the_first_thing_that_is_wrong() {
        let addrs = ControllerAddrs {
            dashboard: "d".into(),
            rtde: "r".into(),
            script: "s".into(),
        };
        let mut h = Health::new(&addrs, &[], &[], None);
        assert_eq!(h.not_ready(), None);
        assert_eq!(h.document(None)["state"], "ready");
        assert_eq!(h.document(Some("job-1".into()))["state"], "running");
        h.calibration = Some("sensor `zivid`: residuals too large".into());
        let d = h.document(None);
        assert_eq!(d["state"], "not_ready");
        assert!(d["detail"]
            .as_str()
            .unwrap()
            .contains("calibration: sensor `zivid`"));
        h.rtde.set(false, "reconnecting (attempt 2): refused");
        let d = h.document(None);
        assert_eq!(d["state"], "fault");
        assert!(
            d["detail"]
                .as_str()
                .unwrap()
                .starts_with("RTDE: reconnecting"),
            "{d}"
        );
        // a link that comes back counts one reconnect
        h.rtde.set(true, "r");
        assert_eq!(h.rtde.reconnects, 1);
        let mut p = Link::new("connecting");
        p.set(true, "up");
        assert_eq!(p.reconnects, 0, "the first connect is not a reconnect");
    }

    /// The health of a cell with only a controller, whose RTDE link is at `rtde`.
    fn health_with_rtde_at(rtde: &str) -> Health {
        let addrs = ControllerAddrs {
            dashboard: "d".into(),
            rtde: rtde.into(),
            script: "s".into(),
        };
        Health::new(&addrs, &[], &[], None)
    }

    fn rtde_up() -> LinkState {
        LinkState::Connected {
            protocol: drivers::ur::rtde::ProtocolVersion::V2,
            controller: drivers::ur::rtde::ControllerVersion {
                major: 5,
                minor: 15,
                bugfix: 0,
                build: 0,
            },
        }
    }

    #[test]
    fn an_rtde_drop_no_tick_saw_is_still_reported_and_counted() {
        let mut h = health_with_rtde_at("r:30004");
        let mut seen = 0;
        // steady: nothing to say
        assert!(h
            .observe_rtde("r:30004", &rtde_up(), true, 0, &mut seen)
            .is_empty());
        assert_eq!(h.rtde.last_loss, None);
        // the client lost the link and reconnected between two looks: connected both times,
        // only its counter moved
        let said = h.observe_rtde("r:30004", &rtde_up(), true, 1, &mut seen);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(
            said[0].contains("lost and re-established") && said[0].contains("r:30004"),
            "{said:?}"
        );
        assert_eq!(seen, 1);
        assert_eq!(h.rtde.reconnects, 1);
        let loss = h
            .rtde
            .last_loss
            .clone()
            .expect("the loss is kept in the status");
        assert!(!loss.seen_down);
        assert!(loss.at_unix_s > 0.0);
        // the link is up again: the cell is ready, the loss is shown
        let d = h.document(None);
        assert_eq!(d["state"], "ready", "{d}");
        assert_eq!(d["connections"]["rtde"]["reconnects"], 1);
        assert_eq!(d["connections"]["rtde"]["last_loss"]["seen_down"], false);
        // reported once, not on every later tick
        assert!(h
            .observe_rtde("r:30004", &rtde_up(), true, 1, &mut seen)
            .is_empty());
    }

    #[test]
    fn an_rtde_drop_a_tick_saw_is_a_fault_until_it_is_re_established() {
        let mut h = health_with_rtde_at("r:30004");
        let mut seen = 0;
        let down = LinkState::Reconnecting {
            attempt: 2,
            error: "connection refused".into(),
        };
        let said = h.observe_rtde("r:30004", &down, false, 0, &mut seen);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].starts_with("RTDE link to r:30004 lost: reconnecting (attempt 2)"));
        let d = h.document(None);
        assert_eq!(d["state"], "fault");
        assert!(d["detail"]
            .as_str()
            .unwrap()
            .starts_with("RTDE: reconnecting"));
        // still down on the next look: not said again
        assert!(h
            .observe_rtde("r:30004", &down, false, 0, &mut seen)
            .is_empty());
        let said = h.observe_rtde("r:30004", &rtde_up(), true, 1, &mut seen);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(
            said[0].contains(
                "re-established (once) after: reconnecting (attempt 2): connection refused"
            ),
            "{said:?}"
        );
        assert!(h.rtde.last_loss.as_ref().unwrap().seen_down);
        assert_eq!(h.document(None)["state"], "ready");
        // connected but the reader already lost it (not yet published): down
        let said = h.observe_rtde("r:30004", &rtde_up(), false, 1, &mut seen);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].contains("lost: lost (reconnecting)"), "{said:?}");
        assert_eq!(h.document(None)["state"], "fault");
        // the handshake succeeded (counted) but the link is not published yet: still down,
        // the reconnect is reported once it is seen up
        assert!(h
            .observe_rtde("r:30004", &down, false, 2, &mut seen)
            .is_empty());
        assert_eq!(seen, 1);
        let said = h.observe_rtde("r:30004", &rtde_up(), true, 2, &mut seen);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].contains("re-established (once)"), "{said:?}");
        assert_eq!((seen, h.rtde.reconnects), (2, 2));
    }
}
