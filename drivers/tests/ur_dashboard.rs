//! Dashboard client against an in-test fake dashboard server (a small state machine with the
//! reference's reply strings).

use drivers::ur::dashboard::{
    DashboardClient, DashboardError, OperationalMode, ProgramState, StartupOptions,
};
use drivers::ur::{RobotMode, SafetyMode};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpListener;

struct Robot {
    mode: RobotMode,
    safety: SafetyMode,
    since: Instant,
    /// mode reached after `since + delay`
    pending: Option<RobotMode>,
    delay: Duration,
    loaded: Option<String>,
    playing: bool,
    /// stuck: power on never reaches IDLE
    stuck: bool,
}

fn reply(r: &mut Robot, line: &str) -> Option<String> {
    if let Some(p) = r.pending {
        if r.since.elapsed() >= r.delay {
            r.mode = p;
            r.pending = None;
        }
    }
    let s = match line {
        "power on" => {
            r.mode = RobotMode::PowerOn;
            if !r.stuck {
                r.pending = Some(RobotMode::Idle);
            }
            r.since = Instant::now();
            "Powering on".to_string()
        }
        "power off" => {
            r.mode = RobotMode::PowerOff;
            "Powering off".into()
        }
        "brake release" => {
            r.pending = Some(RobotMode::Running);
            r.since = Instant::now();
            "Brake releasing".into()
        }
        "play" => {
            if r.loaded.is_some() && r.mode == RobotMode::Running {
                r.playing = true;
                "Starting program".into()
            } else {
                "Failed to execute: play".into()
            }
        }
        "stop" => {
            r.playing = false;
            "Stopped".into()
        }
        "pause" => "Pausing program".into(),
        "running" => format!("Program running: {}", r.playing),
        "programState" => format!(
            "{} {}",
            if r.playing { "PLAYING" } else { "STOPPED" },
            r.loaded.clone().unwrap_or_default()
        ),
        "get loaded program" => match &r.loaded {
            Some(p) => format!("Loaded program: {p}"),
            None => "No program loaded".into(),
        },
        "robotmode" => format!("Robotmode: {}", r.mode),
        "safetymode" => format!("Safetymode: {}", r.safety),
        "safetystatus" => format!("Safetystatus: {}", r.safety),
        "unlock protective stop" => {
            r.safety = SafetyMode::Normal;
            "Protective stop releasing".into()
        }
        "close safety popup" => "closing safety popup".into(),
        "restart safety" => "Restarting safety".into(),
        "close popup" => "closing popup".into(),
        "isProgramSaved" => "true /programs/cell.urp".into(),
        "PolyscopeVersion" => "URSoftware 5.15.0.1234 (Jan 01 2026)".into(),
        "version" => "5.15.0.1234".into(),
        "get robot model" => "UR5".into(),
        "get serial number" => "20215300123".into(),
        "is in remote control" => "true".into(),
        "get operational mode" => "AUTOMATIC".into(),
        "clear operational mode" => {
            "No longer controlling the operational mode. Current operational mode: 'AUTOMATIC'."
                .into()
        }
        "getUserRole" => "PROGRAMMER".into(),
        "saveLog" => "Log saved to disk".into(),
        "shutdown" => "Shutting down".into(),
        "quit" => "Disconnected".into(),
        "garbage" => "???".into(),
        l if l.starts_with("load installation ") => {
            let f = &l[18..];
            if f.ends_with(".installation") {
                format!("Loading installation: {f}")
            } else {
                format!("File not found: {f}")
            }
        }
        l if l.starts_with("load ") => {
            let f = &l[5..];
            if f == "broken.urp" {
                format!("Error while loading program: {f}")
            } else if f.ends_with(".urp") {
                r.loaded = Some(f.to_string());
                format!("Loading program: {f}")
            } else {
                format!("File not found: {f}")
            }
        }
        l if l.starts_with("popup ") => "showing popup".into(),
        l if l.starts_with("addToLog ") => "Added log message".into(),
        l if l.starts_with("setUserRole ") => "Setting user role".into(),
        l if l.starts_with("set operational mode ") => {
            format!("Operational mode '{}' is set", l[21..].to_uppercase())
        }
        "silent" => return None,
        _ => format!("Could not understand: '{line}'"),
    };
    Some(s)
}

async fn fake(host: &str, robot: Robot) -> (String, Arc<Mutex<Robot>>) {
    let l = TcpListener::bind(format!("{host}:0")).await.unwrap();
    let addr = l.local_addr().unwrap().to_string();
    let robot = Arc::new(Mutex::new(robot));
    let r2 = robot.clone();
    tokio::spawn(async move {
        while let Ok((s, _)) = l.accept().await {
            let robot = r2.clone();
            tokio::spawn(async move {
                let (r, mut w) = s.into_split();
                w.write_all(b"Connected: Universal Robots Dashboard Server\n")
                    .await
                    .unwrap();
                let mut lines = BufReader::new(r).lines();
                while let Ok(Some(line)) = lines.next_line().await {
                    let rep = reply(&mut robot.lock().unwrap(), line.trim());
                    if let Some(rep) = rep {
                        if w.write_all(format!("{rep}\n").as_bytes()).await.is_err() {
                            return;
                        }
                    }
                    if line == "quit" {
                        return;
                    }
                }
            });
        }
    });
    (addr, robot)
}

fn off() -> Robot {
    Robot {
        mode: RobotMode::PowerOff,
        safety: SafetyMode::Normal,
        since: Instant::now(),
        pending: None,
        delay: Duration::from_millis(100),
        loaded: None,
        playing: false,
        stuck: false,
    }
}

fn opts() -> StartupOptions {
    StartupOptions {
        power_on_timeout: Duration::from_millis(800),
        brake_release_timeout: Duration::from_millis(800),
        poll_interval: Duration::from_millis(20),
    }
}

#[tokio::test]
async fn startup_sequence() {
    let (addr, robot) = fake("127.0.0.31", off()).await;
    let mut d = DashboardClient::connect(&addr, Duration::from_secs(1))
        .await
        .unwrap();
    d.startup(&opts()).await.unwrap();
    assert_eq!(robot.lock().unwrap().mode, RobotMode::Running);
    assert_eq!(d.robot_mode().await.unwrap(), RobotMode::Running);
    // already running: only checks
    d.startup(&opts()).await.unwrap();

    // safety not normal after startup
    robot.lock().unwrap().safety = SafetyMode::ProtectiveStop;
    let e = d.startup(&opts()).await.unwrap_err();
    assert!(
        matches!(
            e,
            DashboardError::SafetyNotNormal(SafetyMode::ProtectiveStop)
        ),
        "{e}"
    );
    d.unlock_protective_stop().await.unwrap();
    d.startup(&opts()).await.unwrap();
}

#[tokio::test]
async fn startup_times_out_with_the_stage_and_mode() {
    let mut r = off();
    r.stuck = true;
    let (addr, _robot) = fake("127.0.0.32", r).await;
    let mut d = DashboardClient::connect(&addr, Duration::from_secs(1))
        .await
        .unwrap();
    let t0 = Instant::now();
    let e = d.startup(&opts()).await.unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(2));
    match e {
        DashboardError::StartupTimeout { stage, last, .. } => {
            assert!(stage.contains("IDLE"));
            assert_eq!(last, RobotMode::PowerOn);
        }
        e => panic!("{e}"),
    }
}

#[tokio::test]
async fn every_command_typed_replies_and_errors() {
    let (addr, _robot) = fake("127.0.0.33", off()).await;
    let mut d = DashboardClient::connect(&addr, Duration::from_millis(500))
        .await
        .unwrap();
    d.power_on().await.unwrap();
    d.power_off().await.unwrap();
    d.power_on().await.unwrap();
    tokio::time::sleep(Duration::from_millis(120)).await;
    d.brake_release().await.unwrap();
    tokio::time::sleep(Duration::from_millis(120)).await;
    assert_eq!(d.robot_mode().await.unwrap(), RobotMode::Running);
    // load: success and both failure replies
    assert!(matches!(
        d.load("nothere.txt").await,
        Err(DashboardError::FileNotFound { file }) if file == "nothere.txt"
    ));
    assert!(matches!(
        d.load("broken.urp").await,
        Err(DashboardError::LoadFailed { file }) if file == "broken.urp"
    ));
    assert!(matches!(
        d.get_loaded_program().await,
        Err(DashboardError::Unexpected { .. })
    ));
    d.load("cell.urp").await.unwrap();
    assert_eq!(d.get_loaded_program().await.unwrap(), "cell.urp");
    d.play().await.unwrap();
    assert!(d.running().await.unwrap());
    assert_eq!(
        d.program_state().await.unwrap(),
        (ProgramState::Playing, "cell.urp".into())
    );
    d.pause().await.unwrap();
    d.stop().await.unwrap();
    assert!(!d.running().await.unwrap());
    d.power_off().await.unwrap();
    assert!(matches!(
        d.play().await,
        Err(DashboardError::FailedToExecute { command }) if command == "play"
    ));
    assert_eq!(d.safety_mode().await.unwrap(), SafetyMode::Normal);
    assert_eq!(d.safety_status().await.unwrap(), SafetyMode::Normal);
    d.unlock_protective_stop().await.unwrap();
    d.close_safety_popup().await.unwrap();
    d.restart_safety().await.unwrap();
    d.popup("hello operator").await.unwrap();
    d.close_popup().await.unwrap();
    d.add_to_log("cell started").await.unwrap();
    assert_eq!(
        d.is_program_saved().await.unwrap(),
        (true, "/programs/cell.urp".into())
    );
    assert_eq!(
        d.polyscope_version().await.unwrap().version,
        vec![5, 15, 0, 1234]
    );
    assert_eq!(d.version().await.unwrap(), vec![5, 15, 0, 1234]);
    assert_eq!(d.get_robot_model().await.unwrap(), "UR5");
    assert!(d.get_serial_number().await.unwrap().starts_with("20"));
    assert!(d.is_in_remote_control().await.unwrap());
    assert_eq!(
        d.get_operational_mode().await.unwrap(),
        OperationalMode::Automatic
    );
    d.set_operational_mode(OperationalMode::Manual)
        .await
        .unwrap();
    d.clear_operational_mode().await.unwrap();
    d.set_user_role("OPERATOR").await.unwrap();
    assert_eq!(d.get_user_role().await.unwrap(), "PROGRAMMER");
    d.load_installation("default.installation").await.unwrap();
    assert!(matches!(
        d.load_installation("x.txt").await,
        Err(DashboardError::FileNotFound { .. })
    ));
    d.save_log().await.unwrap();
    d.shutdown().await.unwrap();
    // bad argument, unexpected reply, timeout
    assert!(matches!(
        d.popup("two\nlines").await,
        Err(DashboardError::InvalidArgument { .. })
    ));
    assert_eq!(d.command("garbage").await.unwrap(), "???");
    assert!(matches!(
        d.command("silent").await,
        Err(DashboardError::Timeout { .. })
    ));
    d.quit().await.unwrap();
}

#[tokio::test]
async fn bad_greeting_and_closed_connection() {
    let l = TcpListener::bind("127.0.0.34:0").await.unwrap();
    let addr = l.local_addr().unwrap().to_string();
    tokio::spawn(async move {
        let (mut s, _) = l.accept().await.unwrap();
        s.write_all(b"HTTP/1.1 400 Bad Request\n").await.unwrap();
        let (s2, _) = l.accept().await.unwrap();
        let (_r, mut w) = s2.into_split();
        w.write_all(b"Connected: Universal Robots Dashboard Server\n")
            .await
            .unwrap();
        drop(w);
        tokio::time::sleep(Duration::from_millis(50)).await;
    });
    assert!(matches!(
        DashboardClient::connect(&addr, Duration::from_secs(1)).await,
        Err(DashboardError::BadGreeting(_))
    ));
    let mut d = DashboardClient::connect(&addr, Duration::from_secs(1))
        .await
        .unwrap();
    let e = d.robot_mode().await.unwrap_err();
    assert!(
        matches!(e, DashboardError::Closed { .. } | DashboardError::Io { .. }),
        "{e}"
    );
}
