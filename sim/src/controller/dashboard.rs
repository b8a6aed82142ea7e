//! Dashboard server commands (port 29999), reference §7.

use super::core::Controller;
use super::state::{robot_mode, runtime_state, safety_mode};

/// The greeting sent on connect.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";
pub const POLYSCOPE_VERSION: &str = "URSoftware 5.15.0.120394 (Nov 13 2023)";
pub const VERSION: &str = "5.15.0.120394";

/// Commands that change the robot's state and need remote control on e-Series.
fn needs_remote(cmd: &str) -> bool {
    matches!(
        cmd,
        "power on"
            | "power off"
            | "brake release"
            | "play"
            | "pause"
            | "stop"
            | "unlock protective stop"
            | "restart safety"
            | "shutdown"
    ) || cmd.starts_with("load ")
}

/// Runs one dashboard command line; returns the reply line and whether to close.
pub fn handle(c: &mut Controller, line: &str) -> (String, bool) {
    let cmd = line.trim();
    let lower = cmd.to_ascii_lowercase();
    if !c.cfg.remote_control && needs_remote(lower.as_str()) {
        return (
            format!("Command is not allowed: the robot is in local control mode: {cmd}"),
            false,
        );
    }
    let arg = |prefix: &str| cmd[prefix.len()..].trim().to_string();
    let r = match lower.as_str() {
        "power on" => {
            if c.power_on() {
                "Powering on".into()
            } else {
                "Failed to execute: power on".into()
            }
        }
        "power off" => {
            c.power_off();
            "Powering off".into()
        }
        "brake release" => {
            if c.brake_release() {
                "Brake releasing".into()
            } else {
                "Failed to execute: brake release".into()
            }
        }
        "play" => {
            if c.play() {
                "Starting program".into()
            } else {
                "Failed to execute: play".into()
            }
        }
        "stop" => {
            if c.stop() {
                "Stopped".into()
            } else {
                "Failed to execute: stop".into()
            }
        }
        "pause" => {
            if c.pause() {
                "Pausing program".into()
            } else {
                "Failed to execute: pause".into()
            }
        }
        "running" => format!(
            "Program running: {}",
            c.st.runtime_state == runtime_state::PLAYING
        ),
        "programstate" => {
            let s = match c.st.runtime_state {
                runtime_state::PLAYING => "PLAYING",
                runtime_state::PAUSED | runtime_state::PAUSING => "PAUSED",
                _ => "STOPPED",
            };
            let name = c.program_name();
            if name.is_empty() {
                s.to_string()
            } else {
                format!("{s} {name}")
            }
        }
        "get loaded program" => match c.loaded_program() {
            Some(p) => format!("Loaded program: {p}"),
            None => "No program loaded".into(),
        },
        "robotmode" => format!("Robotmode: {}", robot_mode::name(c.st.robot_mode)),
        "safetymode" => format!("Safetymode: {}", safety_mode::name(c.st.safety_mode)),
        "safetystatus" => format!("Safetystatus: {}", safety_mode::name(c.st.safety_mode)),
        "unlock protective stop" => match c.unlock_protective_stop() {
            Ok(()) => "Protective stop releasing".into(),
            Err(e) => e,
        },
        "close safety popup" => "closing safety popup".into(),
        "restart safety" => {
            c.restart_safety();
            "Restarting safety".into()
        }
        "close popup" => {
            c.popup = None;
            "closing popup".into()
        }
        "isprogramsaved" => format!("true {}", c.program_name()),
        "polyscopeversion" => POLYSCOPE_VERSION.into(),
        "version" => VERSION.into(),
        "get robot model" => "UR5".into(),
        "get serial number" => "20205500001".into(),
        "is in remote control" => c.cfg.remote_control.to_string(),
        "get operational mode" => c.operational_mode.clone().unwrap_or_else(|| "NONE".into()),
        "clear operational mode" => {
            let cur = c.operational_mode.take().unwrap_or_else(|| "NONE".into());
            format!(
                "No longer controlling the operational mode. Current operational mode: '{cur}'."
            )
        }
        "getuserrole" => c.user_role.clone(),
        "savelog" => "Log saved to disk".into(),
        "shutdown" => {
            c.power_off();
            c.st.robot_mode = robot_mode::NO_CONTROLLER;
            return ("Shutting down".into(), true);
        }
        "quit" => return ("Disconnected".into(), true),
        _ if lower.starts_with("load installation ") => {
            let f = arg("load installation ");
            match &c.cfg.programs_dir {
                Some(d) if d.join(&f).is_file() => format!("Loading installation: {f}"),
                _ => format!("File not found: {f}"),
            }
        }
        _ if lower.starts_with("load ") => match c.load(&arg("load ")) {
            Ok(s) | Err(s) => s,
        },
        _ if lower.starts_with("popup ") => {
            c.popup = Some(arg("popup "));
            "showing popup".into()
        }
        _ if lower.starts_with("addtolog ") => {
            let m = arg("addToLog ");
            c.log(3, "Dashboard", m);
            "Added log message".into()
        }
        _ if lower.starts_with("set operational mode ") => {
            let m = arg("set operational mode ").to_ascii_uppercase();
            if m == "MANUAL" || m == "AUTOMATIC" {
                c.operational_mode = Some(m.clone());
                format!("Operational mode {m} is set")
            } else {
                format!("Failed to execute: set operational mode {m}")
            }
        }
        _ if lower.starts_with("setuserrole ") => {
            let r = arg("setUserRole ").to_ascii_uppercase();
            if ["PROGRAMMER", "OPERATOR", "NONE", "LOCKED", "RESTRICTED"].contains(&r.as_str()) {
                c.user_role = r.clone();
                format!("Setting user role: {}", r.to_ascii_lowercase())
            } else {
                format!("Failed setting user role: {r}")
            }
        }
        _ => format!("could not understand: '{cmd}'"),
    };
    (r, false)
}
