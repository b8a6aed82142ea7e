//! The emulated controller: one deterministic 2 ms cycle of script, motion and safety.
//!
//! [`Controller::step`] is the whole real-time cycle. It is deterministic (no clocks, no
//! randomness: the same inputs give the same states) and its motion and safety part does
//! not allocate; the URScript evaluator allocates only for list/string values it creates.

// Per-joint loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

use super::blend::BlendPath;
use super::kinematics::{ArmKinematics, ContactMonitor};
use super::motion::Profile;
use super::script::builtins::{bind, iso_to_pose, pose_to_iso};
use super::script::{parse, Host, Interpreter, Outcome, Status, Value, Wait};
use super::state::{robot_mode, runtime_state, safety_mode, RobotState};
use nalgebra::{Isometry3, SVector, Vector3};
use std::collections::VecDeque;
use std::f64::consts::PI;

/// Control period (s): 500 Hz.
pub const DT: f64 = 0.002;

/// Static controller parameters.
#[derive(Clone, Debug)]
pub struct ControllerConfig {
    pub initial_q: [f64; 6],
    /// UR5e: π rad/s on every joint.
    pub joint_max_speed: [f64; 6],
    /// Joint acceleration bound (rad/s²).
    pub joint_max_acc: [f64; 6],
    /// Robot mode at start: `POWER_OFF` (as a real controller boots) or `RUNNING`.
    pub start_mode: i32,
    /// Time a `power on` / `brake release` takes (s).
    pub mode_transition_s: f64,
    /// A protective stop can be unlocked this long after it happened (real robot: 5 s).
    pub unlock_delay_s: f64,
    pub remote_control: bool,
    /// Where `load <file>` looks (a `.script` file, or a `.urp` with a `.script` beside it).
    pub programs_dir: Option<std::path::PathBuf>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            initial_q: [0.0, -PI / 2.0, PI / 2.0, -PI / 2.0, -PI / 2.0, 0.0],
            joint_max_speed: [PI; 6],
            joint_max_acc: [40.0; 6],
            start_mode: robot_mode::POWER_OFF,
            mode_transition_s: 0.05,
            unlock_delay_s: 5.0,
            remote_control: true,
            programs_dir: None,
        }
    }
}

/// A text message (script errors, `textmsg`, popups, safety events).
#[derive(Clone, Debug, PartialEq)]
pub struct TextMsg {
    pub timestamp: f64,
    /// 0 EXCEPTION, 1 ERROR, 2 WARNING, 3 INFO (RTDE levels).
    pub level: u8,
    pub source: String,
    pub message: String,
}

/// A protective stop caused by contact.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactEvent {
    pub timestamp: f64,
    pub q: [f64; 6],
    pub pairs: Vec<(String, String)>,
}

/// Where a move goes.
#[derive(Clone, Copy, Debug)]
enum Goal {
    Joint([f64; 6]),
    /// TCP pose in `base`.
    Cart(Isometry3<f64>),
}

/// A `movej`/`movel`/`movep` command, as queued.
#[derive(Clone, Copy, Debug)]
struct MoveCmd {
    goal: Goal,
    a: f64,
    v: f64,
    t: f64,
    /// Blend radius (m).
    r: f64,
    movep: bool,
    id: u64,
}

#[derive(Clone, Copy, Debug)]
enum Motion {
    Idle,
    /// A blended sequence of moves: `Controller::jpath` or `Controller::cpath`.
    Path,
    Joint {
        q0: [f64; 6],
        dq: [f64; 6],
        prof: Profile,
        time: f64,
        a: f64,
        v: f64,
    },
    Linear {
        x0: Isometry3<f64>,
        x1: Isometry3<f64>,
        prof: Profile,
        time: f64,
        a: f64,
        v: f64,
    },
    Servo {
        target: [f64; 6],
        track: f64,
    },
    Speed {
        qd: [f64; 6],
        a: f64,
    },
    Stop {
        qd0: [f64; 6],
        duration: f64,
        time: f64,
    },
}

/// The controller.
pub struct Controller {
    pub cfg: ControllerConfig,
    kin: Box<dyn ArmKinematics>,
    monitor: Option<Box<dyn ContactMonitor>>,
    pub st: RobotState,
    motion: Motion,
    motion_id: u64,
    motion_running: bool,
    motion_owner: Option<usize>,
    program: Option<Interpreter>,
    program_name: String,
    loaded: Option<(String, String)>,
    secondary: Vec<Interpreter>,
    in_secondary: bool,
    tcp: Isometry3<f64>,
    pending_mode: Option<(i32, u64)>,
    start_when_running: bool,
    stop_cycle: u64,
    tolerated: Vec<(String, String)>,
    /// Bounded log of text messages (newest last).
    pub messages: VecDeque<TextMsg>,
    /// Total messages ever logged (for readers that poll).
    pub message_count: u64,
    pub contact_log: Vec<ContactEvent>,
    pub popup: Option<String>,
    pub operational_mode: Option<String>,
    pub user_role: String,
    limits: [(f64, f64); 6],
    /// The blended joint-space path (`movej` with `r`) when `motion` is `Motion::Path`.
    jpath: Option<BlendPath<6>>,
    /// The blended Cartesian path (`movel`/`movep` with `r`, TCP position in `base`).
    cpath: Option<BlendPath<3>>,
    /// A move that starts when the current blended path ends (it cannot blend into it:
    /// another space).
    pending: Option<MoveCmd>,
    /// Id of the move being executed (for [`Wait::MotionStarted`]).
    active_move: u64,
}

fn vec6(v: &Value, what: &str) -> Result<[f64; 6], String> {
    v.as_vec6().map_err(|e| format!("{what}: {e}"))
}

impl Controller {
    pub fn new(
        cfg: ControllerConfig,
        kin: Box<dyn ArmKinematics>,
        monitor: Option<Box<dyn ContactMonitor>>,
    ) -> Self {
        let limits = kin.limits();
        let mut st = RobotState {
            robot_mode: cfg.start_mode,
            ..Default::default()
        };
        st.actual_q = cfg.initial_q;
        st.target_q = cfg.initial_q;
        let mut c = Controller {
            cfg,
            kin,
            monitor,
            st,
            motion: Motion::Idle,
            motion_id: 0,
            motion_running: false,
            motion_owner: None,
            program: None,
            program_name: String::new(),
            loaded: None,
            secondary: Vec::new(),
            in_secondary: false,
            tcp: Isometry3::identity(),
            pending_mode: None,
            start_when_running: false,
            stop_cycle: 0,
            tolerated: Vec::new(),
            messages: VecDeque::with_capacity(256),
            message_count: 0,
            contact_log: Vec::new(),
            popup: None,
            operational_mode: None,
            user_role: "PROGRAMMER".into(),
            limits,
            jpath: None,
            cpath: None,
            pending: None,
            active_move: 0,
        };
        c.update_tcp();
        c
    }

    pub fn log(&mut self, level: u8, source: &str, message: impl Into<String>) {
        let message = message.into();
        tracing::debug!(level, source, %message, "controller message");
        if self.messages.len() >= 256 {
            self.messages.pop_front();
        }
        self.messages.push_back(TextMsg {
            timestamp: self.st.timestamp,
            level,
            source: source.into(),
            message,
        });
        self.message_count += 1;
    }

    fn update_tcp(&mut self) {
        let flange = self.kin.fk(&self.st.actual_q);
        self.st.actual_tcp_pose = iso_to_pose(&(flange * self.tcp));
        self.st.tcp_offset = iso_to_pose(&self.tcp);
    }

    /// Name of the running/paused program ("" when none).
    pub fn program_name(&self) -> &str {
        &self.program_name
    }

    pub fn loaded_program(&self) -> Option<&str> {
        self.loaded.as_ref().map(|(p, _)| p.as_str())
    }

    // ---------------------------------------------------------------- programs

    /// Accepts URScript text from a script port: a `def` program replaces the running one,
    /// a `sec` program runs beside it. Errors are logged as text messages and returned.
    pub fn submit_script(&mut self, text: &str) -> Result<(), String> {
        if !self.cfg.remote_control {
            let m = "script rejected: the robot is in local control mode".to_string();
            self.log(1, "URControl", m.clone());
            return Err(m);
        }
        let program = match parse(text) {
            Ok(p) => p,
            Err(e) => {
                let m = format!("Compile error: {e}");
                self.log(1, "URControl", m.clone());
                return Err(m);
            }
        };
        let is_sec = program.body.len() == 1
            && matches!(&program.body[0].kind, super::script::ast::StmtKind::Def(f) if f.kind == super::script::ast::FuncKind::Sec);
        let interp = match Interpreter::new(&program) {
            Ok(i) => i,
            Err(e) => {
                let m = format!("Compile error: {e}");
                self.log(1, "URControl", m.clone());
                return Err(m);
            }
        };
        if is_sec {
            self.secondary.push(interp);
            return Ok(());
        }
        self.start_program(interp)
    }

    fn start_program(&mut self, interp: Interpreter) -> Result<(), String> {
        if self.st.safety_mode != safety_mode::NORMAL {
            let m = format!(
                "cannot start program: safety mode is {}",
                safety_mode::name(self.st.safety_mode)
            );
            self.log(1, "URControl", m.clone());
            return Err(m);
        }
        match self.st.robot_mode {
            robot_mode::RUNNING => {}
            robot_mode::IDLE | robot_mode::POWER_ON => {
                // the controller releases the brakes itself when a program starts
                self.brake_release();
                self.start_when_running = true;
            }
            m => {
                let msg = format!(
                    "cannot start program: robot mode is {}",
                    robot_mode::name(m)
                );
                self.log(1, "URControl", msg.clone());
                return Err(msg);
            }
        }
        self.stop_program_inner();
        self.program_name = interp.name().to_string();
        self.program = Some(interp);
        self.st.runtime_state = if self.start_when_running {
            runtime_state::PAUSED
        } else {
            runtime_state::PLAYING
        };
        Ok(())
    }

    fn stop_program_inner(&mut self) {
        if let Some(mut p) = self.program.take() {
            p.end_all(self);
        }
        self.abort_motion();
        self.st.runtime_state = runtime_state::STOPPED;
        self.start_when_running = false;
    }

    fn abort_motion(&mut self) {
        self.jpath = None;
        self.cpath = None;
        self.pending = None;
        self.motion = Motion::Idle;
        self.motion_running = false;
        self.motion_owner = None;
        self.st.target_qd = [0.0; 6];
        self.st.target_qdd = [0.0; 6];
        self.st.actual_qd = [0.0; 6];
    }

    // ---------------------------------------------------------------- dashboard actions

    pub fn power_on(&mut self) -> bool {
        match self.st.robot_mode {
            robot_mode::POWER_OFF => {
                self.st.robot_mode = robot_mode::POWER_ON;
                self.pending_mode =
                    Some((robot_mode::IDLE, self.st.cycle + self.transition_cycles()));
                true
            }
            robot_mode::POWER_ON | robot_mode::IDLE | robot_mode::RUNNING => true,
            _ => false,
        }
    }

    pub fn power_off(&mut self) {
        self.stop_program_inner();
        self.st.robot_mode = robot_mode::POWER_OFF;
        self.pending_mode = None;
    }

    pub fn brake_release(&mut self) -> bool {
        match self.st.robot_mode {
            robot_mode::IDLE => {
                self.pending_mode = Some((
                    robot_mode::RUNNING,
                    self.st.cycle + self.transition_cycles(),
                ));
                true
            }
            robot_mode::POWER_ON => {
                // finish powering on first, then release
                self.pending_mode = Some((
                    robot_mode::RUNNING,
                    self.st.cycle + 2 * self.transition_cycles(),
                ));
                true
            }
            robot_mode::RUNNING => true,
            _ => false,
        }
    }

    fn transition_cycles(&self) -> u64 {
        (self.cfg.mode_transition_s / DT).round().max(1.0) as u64
    }

    /// `play`: resume a paused program or start the loaded one.
    pub fn play(&mut self) -> bool {
        if self.st.safety_mode != safety_mode::NORMAL || !self.cfg.remote_control {
            return false;
        }
        if self.program.is_some() && self.st.runtime_state == runtime_state::PAUSED {
            if self.st.robot_mode != robot_mode::RUNNING {
                return false;
            }
            self.replan_after_pause();
            self.st.runtime_state = runtime_state::PLAYING;
            return true;
        }
        if self.program.is_some() && self.st.runtime_state == runtime_state::PLAYING {
            return true;
        }
        let Some((path, src)) = self.loaded.clone() else {
            return false;
        };
        let Ok(p) = parse(&src) else {
            self.log(1, "URControl", format!("cannot play {path}: compile error"));
            return false;
        };
        match Interpreter::new(&p) {
            Ok(i) => self.start_program(i).is_ok(),
            Err(e) => {
                self.log(1, "URControl", format!("Compile error: {e}"));
                false
            }
        }
    }

    pub fn pause(&mut self) -> bool {
        if self.program.is_some() && self.st.runtime_state == runtime_state::PLAYING {
            self.st.runtime_state = runtime_state::PAUSED;
            self.halt_in_place();
            true
        } else {
            false
        }
    }

    pub fn stop(&mut self) -> bool {
        if self.program.is_some() {
            self.stop_program_inner();
            true
        } else {
            false
        }
    }

    /// `load <file>`: Ok(reply) or Err(reply).
    pub fn load(&mut self, file: &str) -> Result<String, String> {
        let Some(dir) = self.cfg.programs_dir.clone() else {
            return Err(format!("File not found: {file}"));
        };
        let path = dir.join(file);
        if !path.is_file() {
            return Err(format!("File not found: {file}"));
        }
        let script = if path.extension().is_some_and(|e| e == "urp") {
            path.with_extension("script")
        } else {
            path.clone()
        };
        let src = std::fs::read_to_string(&script)
            .map_err(|_| format!("Error while loading program: {file}"))?;
        if parse(&src).is_err() {
            return Err(format!("Error while loading program: {file}"));
        }
        self.stop_program_inner();
        self.loaded = Some((path.display().to_string(), src));
        self.program_name = file.to_string();
        Ok(format!("Loading program: {file}"))
    }

    pub fn unlock_protective_stop(&mut self) -> Result<(), String> {
        if self.st.safety_mode != safety_mode::PROTECTIVE_STOP {
            return Err("Failed to execute: unlock protective stop".into());
        }
        let since = (self.st.cycle - self.stop_cycle) as f64 * DT;
        if since < self.cfg.unlock_delay_s {
            return Err("Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking".into());
        }
        self.st.safety_mode = safety_mode::NORMAL;
        // contacts present now are tolerated until they separate, so the robot can back off
        if let Some(m) = &self.monitor {
            self.tolerated = m.contacts(&self.st.actual_q);
        }
        self.log(3, "URControl", "protective stop released");
        Ok(())
    }

    /// `restart safety`: clears faults and violations; the robot goes to POWER_OFF.
    pub fn restart_safety(&mut self) {
        self.stop_program_inner();
        self.st.safety_mode = safety_mode::NORMAL;
        self.st.robot_mode = robot_mode::POWER_OFF;
        self.pending_mode = None;
    }

    // ---------------------------------------------------------------- the cycle

    /// One 2 ms control cycle.
    pub fn step(&mut self) {
        self.st.cycle += 1;
        self.st.timestamp = self.st.cycle as f64 * DT;
        if let Some((m, at)) = self.pending_mode {
            if self.st.cycle >= at {
                self.st.robot_mode = m;
                self.pending_mode = None;
                if m == robot_mode::RUNNING && self.start_when_running {
                    self.start_when_running = false;
                    if self.program.is_some() {
                        self.st.runtime_state = runtime_state::PLAYING;
                    }
                }
            } else if m == robot_mode::RUNNING
                && self.st.robot_mode == robot_mode::POWER_ON
                && self.st.cycle + self.transition_cycles() >= at
            {
                self.st.robot_mode = robot_mode::IDLE;
            }
        }
        let can_move =
            self.st.robot_mode == robot_mode::RUNNING && self.st.safety_mode == safety_mode::NORMAL;
        if can_move && self.st.runtime_state == runtime_state::PLAYING {
            if let Some(mut p) = self.program.take() {
                let status = p.tick(self).clone();
                self.st.script_line = p.current_line;
                match status {
                    Status::Running => self.program = Some(p),
                    Status::Finished => {
                        self.st.runtime_state = runtime_state::STOPPED;
                        self.program = Some(p);
                        self.program = None;
                    }
                    Status::Halted => {
                        self.log(3, &self.program_name.clone(), "halt");
                        self.stop_program_inner();
                    }
                    Status::Error(e) => {
                        let name = self.program_name.clone();
                        self.log(1, &name, e.to_string());
                        self.stop_program_inner();
                    }
                }
            }
        }
        if !self.secondary.is_empty() {
            let mut secs = std::mem::take(&mut self.secondary);
            self.in_secondary = true;
            secs.retain_mut(|s| match s.tick(self).clone() {
                Status::Running => true,
                Status::Error(e) => {
                    let n = s.name().to_string();
                    self.log(1, &n, e.to_string());
                    false
                }
                _ => false,
            });
            self.in_secondary = false;
            self.secondary = secs;
        }
        // A paused program's motion waits for `play` (which re-plans it from where the robot
        // is): neither a dashboard `pause` nor unlocking a protective stop resumes it. Without
        // this, an unlocked arm carried on along the interrupted move, back into the obstacle.
        let paused = self.program.is_some() && self.st.runtime_state != runtime_state::PLAYING;
        if can_move && !paused {
            self.step_motion();
            if !self.motion_running {
                if let Some(m) = self.pending.take() {
                    self.start_move(m);
                }
            }
        } else {
            self.st.actual_qd = [0.0; 6];
            self.st.target_qd = [0.0; 6];
        }
        let before = pose_to_iso(&self.st.actual_tcp_pose);
        self.update_tcp();
        // TCP speed from the pose change over the cycle: [v; ω] in base
        let after = pose_to_iso(&self.st.actual_tcp_pose);
        let v = (after.translation.vector - before.translation.vector) / DT;
        let w = (after.rotation * before.rotation.inverse()).scaled_axis() / DT;
        self.st.actual_tcp_speed = [v.x, v.y, v.z, w.x, w.y, w.z];
    }

    fn halt_in_place(&mut self) {
        // a blended path resumes from rest
        if let Some(p) = self.jpath.as_mut() {
            p.v = 0.0;
        }
        if let Some(p) = self.cpath.as_mut() {
            p.v = 0.0;
        }
        self.st.actual_qd = [0.0; 6];
        self.st.target_qd = [0.0; 6];
        self.st.target_qdd = [0.0; 6];
    }

    /// After a pause or protective stop: moves are re-planned from where the robot is to
    /// their original goal; servo/speed commands end.
    fn replan_after_pause(&mut self) {
        let q = self.st.actual_q;
        match self.motion {
            Motion::Joint { q0, dq, a, v, .. } => {
                let mut goal = [0.0; 6];
                for k in 0..6 {
                    goal[k] = q0[k] + dq[k];
                }
                self.plan_joint(goal, a, v, 0.0);
            }
            Motion::Linear { x1, a, v, .. } => {
                let x0 = self.kin.fk(&q) * self.tcp;
                self.plan_linear(x0, x1, a, v, 0.0);
            }
            Motion::Idle | Motion::Path => {}
            _ => {
                self.motion = Motion::Idle;
                self.motion_running = false;
            }
        }
    }

    fn plan_joint(&mut self, goal: [f64; 6], a: f64, v: f64, t: f64) {
        let q0 = self.st.actual_q;
        let mut dq = [0.0; 6];
        let mut dmax: f64 = 0.0;
        let mut vlim = f64::INFINITY;
        let mut alim = f64::INFINITY;
        for k in 0..6 {
            dq[k] = goal[k] - q0[k];
            dmax = dmax.max(dq[k].abs());
        }
        // the leading joint moves at v, a; no joint may exceed its own limits
        for k in 0..6 {
            if dq[k].abs() > 1e-12 {
                vlim = vlim.min(self.cfg.joint_max_speed[k] * dmax / dq[k].abs());
                alim = alim.min(self.cfg.joint_max_acc[k] * dmax / dq[k].abs());
            }
        }
        let prof = Profile::new(dmax, v.min(vlim), a.min(alim), t);
        self.motion = Motion::Joint {
            q0,
            dq,
            prof,
            time: 0.0,
            a,
            v,
        };
        self.motion_running = true;
    }

    fn plan_linear(&mut self, x0: Isometry3<f64>, x1: Isometry3<f64>, a: f64, v: f64, t: f64) {
        let lin = (x1.translation.vector - x0.translation.vector).norm();
        let ang = (x1.rotation * x0.rotation.inverse()).angle();
        // translation sets the timing; a pure reorientation uses v, a as rad/s, rad/s²
        let prof = if lin > 1e-6 {
            Profile::new(lin, v, a, t)
        } else {
            Profile::new(ang, v, a, t)
        };
        self.motion = Motion::Linear {
            x0,
            x1,
            prof,
            time: 0.0,
            a,
            v,
        };
        self.motion_running = true;
    }

    fn finish_motion(&mut self) {
        self.motion = Motion::Idle;
        self.motion_running = false;
        self.jpath = None;
        self.cpath = None;
    }

    /// Path speed and acceleration for a joint-space line `dq` such that the leading joint
    /// moves at `v`, `a` (UR semantics) and no joint exceeds its own limits.
    fn joint_path_limits(&self, dq: &[f64; 6], v: f64, a: f64) -> (f64, f64) {
        let norm = dq.iter().map(|x| x * x).sum::<f64>().sqrt();
        let lead = dq.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if lead < 1e-12 {
            return (v, a);
        }
        let (mut vp, mut ap) = (v * norm / lead, a * norm / lead);
        for k in 0..6 {
            if dq[k].abs() > 1e-12 {
                vp = vp.min(self.cfg.joint_max_speed[k] * norm / dq[k].abs());
                ap = ap.min(self.cfg.joint_max_acc[k] * norm / dq[k].abs());
            }
        }
        (vp, ap)
    }

    /// Queues a move: blended into the running path when that path's last move has a blend
    /// radius and goes through the same space, after it when not (other space), else started
    /// now. Returns what the program waits for.
    fn queue_move(&mut self, m: MoveCmd) -> Wait {
        let wait = if m.r > 0.0 {
            Wait::MotionStarted(m.id)
        } else {
            Wait::Motion(m.id)
        };
        if matches!(self.motion, Motion::Path) {
            let joint_open = self.jpath.as_ref().is_some_and(|p| p.blend_next > 0.0);
            let cart_open = self.cpath.as_ref().is_some_and(|p| p.blend_next > 0.0);
            match m.goal {
                Goal::Joint(goal) if joint_open => self.append_joint(goal, &m),
                Goal::Cart(x1) if cart_open => self.append_cart(x1, &m),
                _ => self.pending = Some(m),
            }
            return wait;
        }
        self.start_move(m);
        wait
    }

    fn start_move(&mut self, m: MoveCmd) {
        self.active_move = m.id;
        self.jpath = None;
        self.cpath = None;
        match m.goal {
            Goal::Joint(goal) if m.r > 0.0 => {
                let q0 = self.st.actual_q;
                let mut dq = [0.0; 6];
                for k in 0..6 {
                    dq[k] = goal[k] - q0[k];
                }
                let (mut v, a) = self.joint_path_limits(&dq, m.v, m.a);
                let len = dq.iter().map(|x| x * x).sum::<f64>().sqrt();
                if m.t > 0.0 {
                    v = v.min(len / m.t);
                }
                let rot = (Default::default(), Default::default());
                self.jpath = Some(BlendPath::line(
                    SVector::from(q0),
                    SVector::from(goal),
                    v,
                    a,
                    m.id,
                    rot,
                    m.r,
                    false,
                ));
                self.motion = Motion::Path;
                self.motion_running = true;
            }
            Goal::Joint(goal) => self.plan_joint(goal, m.a, m.v, m.t),
            Goal::Cart(x1) => {
                let x0 = self.kin.fk(&self.st.actual_q) * self.tcp;
                let lin = (x1.translation.vector - x0.translation.vector).norm();
                if m.r > 0.0 && lin > 1e-6 {
                    let v = if m.t > 0.0 { m.v.min(lin / m.t) } else { m.v };
                    self.cpath = Some(BlendPath::line(
                        x0.translation.vector,
                        x1.translation.vector,
                        v,
                        m.a,
                        m.id,
                        (x0.rotation, x1.rotation),
                        m.r,
                        m.movep,
                    ));
                    self.motion = Motion::Path;
                    self.motion_running = true;
                } else {
                    // no blend radius, or a pure reorientation: one exact profile
                    let t = if m.movep { 0.0 } else { m.t };
                    self.plan_linear(x0, x1, m.a, m.v, t);
                }
            }
        }
    }

    fn append_cart(&mut self, x1: Isometry3<f64>, m: &MoveCmd) {
        let Some(p) = self.cpath.as_mut() else { return };
        let corner = p.end();
        let lin = (x1.translation.vector - corner).norm();
        let v = if m.t > 0.0 && lin > 0.0 {
            m.v.min(lin / m.t)
        } else {
            m.v
        };
        let r = m.r;
        p.append(x1.translation.vector, v, m.a, m.id, x1.rotation, r, None);
    }

    fn append_joint(&mut self, goal: [f64; 6], m: &MoveCmd) {
        let Some(p) = self.jpath.as_ref() else { return };
        let corner: [f64; 6] = p.end().into();
        let mut dq = [0.0; 6];
        for k in 0..6 {
            dq[k] = goal[k] - corner[k];
        }
        let (mut v, a) = self.joint_path_limits(&dq, m.v, m.a);
        let len = dq.iter().map(|x| x * x).sum::<f64>().sqrt();
        if m.t > 0.0 {
            v = v.min(len / m.t);
        }
        // r is a TCP distance: the largest joint-space blend distance whose arc keeps the
        // TCP within 0.9 r of the TCP at the via point (bisection over sampled arcs)
        let r = p.blend_next;
        let next = SVector::from(goal);
        let x_corner = self.kin.fk(&corner).translation.vector;
        let fits = |d: f64, p: &BlendPath<6>| {
            let pts = p.preview_blend(&next, d, 24);
            !pts.is_empty()
                && pts.iter().all(|q| {
                    let q: [f64; 6] = (*q).into();
                    (self.kin.fk(&q).translation.vector - x_corner).norm() <= 0.9 * r
                })
        };
        let hi_cap = p.last_line_remaining().min(len / 2.0) * 0.999;
        let (mut lo, mut hi) = (0.0, hi_cap);
        if fits(hi, p) {
            lo = hi;
        } else {
            for _ in 0..24 {
                let mid = 0.5 * (lo + hi);
                if fits(mid, p) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
        }
        let d = lo;
        let rot = Default::default();
        if let Some(p) = self.jpath.as_mut() {
            p.append(next, v, a, m.id, rot, m.r, Some(d));
        }
    }

    /// One cycle along the blended path: `(q, qd)` or an error message.
    fn step_path(&mut self, scale: f64) -> Result<([f64; 6], [f64; 6]), String> {
        let q = self.st.actual_q;
        let mut qn = q;
        if let Some(p) = self.jpath.as_mut() {
            let (mut s, mut v) = p.plan_step(DT, scale);
            qn = p.sample(s).0.into();
            for _ in 0..3 {
                let mut ratio: f64 = 1.0;
                for k in 0..6 {
                    ratio = ratio.max((qn[k] - q[k]).abs() / DT / self.cfg.joint_max_speed[k]);
                }
                if ratio <= 1.0 + 1e-9 {
                    break;
                }
                let ds = (s - p.s) / ratio;
                s = p.s + ds;
                v = ds / DT;
                qn = p.sample(s).0.into();
            }
            p.commit(s, v);
            self.active_move = p.head_id();
        } else if let Some(p) = self.cpath.as_mut() {
            let (mut s, mut v) = p.plan_step(DT, scale);
            let mut sol = None;
            for _ in 0..3 {
                let (pos, rot) = p.sample(s);
                let x =
                    Isometry3::from_parts(nalgebra::Translation3::from(Vector3::from(pos)), rot);
                let Some(qs) = self.kin.ik_near(&(x * self.tcp.inverse()), &q) else {
                    break;
                };
                let mut ratio: f64 = 1.0;
                for k in 0..6 {
                    ratio = ratio.max((qs[k] - q[k]).abs() / DT / self.cfg.joint_max_speed[k]);
                }
                sol = Some(qs);
                if ratio <= 1.0 + 1e-9 {
                    break;
                }
                // joint speed limit: slow the path down for this cycle
                let ds = (s - p.s) / ratio;
                s = p.s + ds;
                v = ds / DT;
                sol = None;
            }
            let Some(qs) = sol else {
                return Err(
                    "movel: inverse kinematics failed: the target is not reachable along the blended path"
                        .into(),
                );
            };
            p.commit(s, v);
            self.active_move = p.head_id();
            qn = qs;
        }
        let mut qd = [0.0; 6];
        for k in 0..6 {
            qd[k] = (qn[k] - q[k]) / DT;
        }
        Ok((qn, qd))
    }

    fn step_motion(&mut self) {
        let scale = self.st.speed_slider.clamp(0.0, 1.0);
        self.st.speed_scaling = scale;
        let q = self.st.actual_q;
        let mut qn = q;
        let mut qd = [0.0; 6];
        let mut qdd = [0.0; 6];
        match self.motion {
            Motion::Idle => {}
            Motion::Path => match self.step_path(scale) {
                Ok((q, v)) => {
                    qn = q;
                    qd = v;
                    let done = self.jpath.as_ref().map(|p| p.finished()).unwrap_or(true)
                        && self.cpath.as_ref().map(|p| p.finished()).unwrap_or(true);
                    if done {
                        qd = [0.0; 6];
                        self.finish_motion();
                    }
                }
                Err(e) => {
                    self.log(1, "URControl", e);
                    self.abort_and_stop_program();
                    return;
                }
            },
            Motion::Joint {
                q0,
                dq,
                prof,
                ref mut time,
                ..
            } => {
                *time += DT * scale;
                let (s, sd, sdd) = prof.at(*time);
                for k in 0..6 {
                    qn[k] = q0[k] + s * dq[k];
                    qd[k] = sd * dq[k] * scale;
                    qdd[k] = sdd * dq[k] * scale * scale;
                }
                if *time >= prof.duration {
                    for k in 0..6 {
                        qn[k] = q0[k] + dq[k];
                    }
                    qd = [0.0; 6];
                    qdd = [0.0; 6];
                    self.finish_motion();
                }
            }
            Motion::Linear {
                x0,
                x1,
                prof,
                ref mut time,
                ..
            } => {
                let mut dt = DT * scale;
                let mut sol = None;
                for _ in 0..3 {
                    let (s, _, _) = prof.at(*time + dt);
                    let x = x0.lerp_slerp(&x1, s);
                    let flange = x * self.tcp.inverse();
                    match self.kin.ik_near(&flange, &q) {
                        Some(qs) => {
                            // joint speed limit: slow the path down when needed
                            let mut ratio: f64 = 1.0;
                            for k in 0..6 {
                                let v = (qs[k] - q[k]).abs() / DT;
                                ratio = ratio.max(v / self.cfg.joint_max_speed[k]);
                            }
                            if ratio > 1.0 + 1e-9 {
                                dt /= ratio;
                                continue;
                            }
                            sol = Some(qs);
                            break;
                        }
                        None => break,
                    }
                }
                match sol {
                    Some(qs) => {
                        *time += dt;
                        qn = qs;
                        for k in 0..6 {
                            qd[k] = (qn[k] - q[k]) / DT;
                        }
                        if *time >= prof.duration {
                            qd = [0.0; 6];
                            self.finish_motion();
                        }
                    }
                    None => {
                        self.log(1, "URControl", "movel: inverse kinematics failed: the target is not reachable along a straight line");
                        self.abort_and_stop_program();
                        return;
                    }
                }
            }
            Motion::Servo { target, track } => {
                for k in 0..6 {
                    let vmax = self.cfg.joint_max_speed[k] * scale;
                    let amax = self.cfg.joint_max_acc[k];
                    let vprev = self.st.actual_qd[k];
                    let mut v = ((target[k] - q[k]) / track).clamp(-vmax, vmax);
                    v = v.clamp(vprev - amax * DT, vprev + amax * DT);
                    // never overshoot the target within one cycle
                    let step = v * DT;
                    let err = target[k] - q[k];
                    let step = if err.abs() < step.abs() && err.signum() == step.signum() {
                        err
                    } else {
                        step
                    };
                    qn[k] = q[k] + step;
                    qd[k] = step / DT;
                    qdd[k] = (qd[k] - vprev) / DT;
                }
            }
            Motion::Speed { qd: target, a } => {
                for k in 0..6 {
                    let vprev = self.st.actual_qd[k];
                    let goal = (target[k] * scale)
                        .clamp(-self.cfg.joint_max_speed[k], self.cfg.joint_max_speed[k]);
                    let v = goal.clamp(vprev - a * DT, vprev + a * DT);
                    qn[k] = q[k] + v * DT;
                    qd[k] = v;
                    qdd[k] = (v - vprev) / DT;
                }
            }
            Motion::Stop {
                qd0,
                duration,
                ref mut time,
            } => {
                *time += DT;
                let f = if duration > 0.0 {
                    (1.0 - *time / duration).max(0.0)
                } else {
                    0.0
                };
                for k in 0..6 {
                    qd[k] = qd0[k] * f;
                    qn[k] = q[k] + qd[k] * DT;
                }
                if f <= 0.0 {
                    qd = [0.0; 6];
                    self.finish_motion();
                }
            }
        }
        // joint limits → fault
        for k in 0..6 {
            let (lo, hi) = self.limits[k];
            if !(qn[k] >= lo - 1e-9 && qn[k] <= hi + 1e-9) {
                self.st.safety_mode = safety_mode::FAULT;
                self.log(
                    0,
                    "Safety",
                    format!(
                        "joint limit violation: joint {} at {:.4} rad is outside [{:.4}, {:.4}]",
                        k, qn[k], lo, hi
                    ),
                );
                self.abort_and_stop_program();
                return;
            }
        }
        // contacts → protective stop
        if let Some(m) = &self.monitor {
            let mut pairs = m.contacts(&qn);
            self.tolerated.retain(|p| pairs.contains(p));
            pairs.retain(|p| !self.tolerated.contains(p));
            if !pairs.is_empty() {
                self.st.actual_q = qn;
                self.st.target_q = qn;
                self.protective_stop(pairs);
                return;
            }
        }
        self.st.actual_q = qn;
        self.st.target_q = qn;
        self.st.actual_qd = qd;
        self.st.target_qd = qd;
        self.st.target_qdd = qdd;
    }

    fn abort_and_stop_program(&mut self) {
        self.abort_motion();
        if let Some(mut p) = self.program.take() {
            p.end_all(self);
        }
        self.st.runtime_state = runtime_state::STOPPED;
    }

    /// Contact: motion halts, safety mode PROTECTIVE_STOP, the program pauses.
    pub fn protective_stop(&mut self, pairs: Vec<(String, String)>) {
        self.halt_in_place();
        self.st.safety_mode = safety_mode::PROTECTIVE_STOP;
        self.stop_cycle = self.st.cycle;
        if self.program.is_some() {
            self.st.runtime_state = runtime_state::PAUSED;
        }
        let desc: Vec<String> = pairs.iter().map(|(a, b)| format!("{a}-{b}")).collect();
        self.log(
            1,
            "Safety",
            format!(
                "PROTECTIVE STOP: collision detected between {}",
                desc.join(", ")
            ),
        );
        self.contact_log.push(ContactEvent {
            timestamp: self.st.timestamp,
            q: self.st.actual_q,
            pairs,
        });
    }

    fn claim_motion(&mut self, thread: usize) -> Result<u64, String> {
        if self.in_secondary {
            return Err("motion commands are not allowed in a secondary program".into());
        }
        if let Some(o) = self.motion_owner {
            if o != thread && self.motion_running {
                return Err("another thread is already controlling the robot".into());
            }
        }
        self.motion_owner = Some(thread);
        self.motion_id += 1;
        Ok(self.motion_id)
    }

    fn joint_goal(&self, v: &Value) -> Result<[f64; 6], String> {
        match v {
            Value::Pose(p) => {
                let flange = pose_to_iso(p) * self.tcp.inverse();
                self.kin
                    .ik_near(&flange, &self.st.target_q)
                    .ok_or_else(|| "inverse kinematics failed: pose not reachable".to_string())
            }
            v => vec6(v, "joint positions"),
        }
    }

    fn register_index(v: &Option<Value>, n: usize, what: &str) -> Result<usize, String> {
        let i = v.as_ref().map(|v| v.as_i64()).transpose()?.unwrap_or(-1);
        if i < 0 || i as usize >= n {
            return Err(format!(
                "{what}: register index {i} out of range 0..{}",
                n - 1
            ));
        }
        Ok(i as usize)
    }

    fn digital_out(
        &mut self,
        base: u32,
        count: u32,
        args: &[(Option<String>, Value)],
        f: &str,
    ) -> Result<Option<Outcome>, String> {
        let a = bind(f, &["n", "b"], 2, args)?;
        let n = a[0].as_ref().map(|v| v.as_i64()).transpose()?.unwrap_or(-1);
        if n < 0 || n >= count as i64 {
            return Err(format!("{f}: output {n} out of range 0..{}", count - 1));
        }
        let b = a[1]
            .as_ref()
            .map(|v| v.truthy())
            .transpose()?
            .unwrap_or(false);
        let bit = 1u64 << (base + n as u32);
        if b {
            self.st.digital_outputs |= bit;
        } else {
            self.st.digital_outputs &= !bit;
        }
        Ok(Some(Outcome::Value(Value::None)))
    }
}

fn opt_f(v: &Option<Value>, default: f64) -> Result<f64, String> {
    v.as_ref()
        .map(|v| v.as_f64())
        .transpose()
        .map(|x| x.unwrap_or(default))
}

impl Host for Controller {
    fn call(
        &mut self,
        thread: usize,
        name: &str,
        args: &[(Option<String>, Value)],
        _line: u32,
    ) -> Result<Option<Outcome>, String> {
        let val = |v: Value| Ok(Some(Outcome::Value(v)));
        match name {
            "movej" => {
                let a = bind(name, &["q", "a", "v", "t", "r"], 1, args)?;
                let goal = self.joint_goal(a[0].as_ref().expect("bound"))?;
                let r = opt_f(&a[4], 0.0)?;
                if r.is_nan() || r < 0.0 {
                    return Err(format!("movej: blend radius r = {r} must be >= 0"));
                }
                let id = self.claim_motion(thread)?;
                let wait = self.queue_move(MoveCmd {
                    goal: Goal::Joint(goal),
                    a: opt_f(&a[1], 1.4)?,
                    v: opt_f(&a[2], 1.05)?,
                    t: opt_f(&a[3], 0.0)?,
                    r,
                    movep: false,
                    id,
                });
                Ok(Some(Outcome::Block(wait)))
            }
            "movel" | "movep" => {
                let params: &[&str] = if name == "movel" {
                    &["pose", "a", "v", "t", "r"]
                } else {
                    &["pose", "a", "v", "r"]
                };
                let a = bind(name, params, 1, args)?;
                let target = match a[0].as_ref().expect("bound") {
                    Value::Pose(p) => pose_to_iso(p),
                    v => self.kin.fk(&vec6(v, name)?) * self.tcp,
                };
                let (t, r) = if name == "movel" {
                    (opt_f(&a[3], 0.0)?, opt_f(&a[4], 0.0)?)
                } else {
                    (0.0, opt_f(&a[3], 0.0)?)
                };
                if r.is_nan() || r < 0.0 {
                    return Err(format!("{name}: blend radius r = {r} must be >= 0"));
                }
                let id = self.claim_motion(thread)?;
                let wait = self.queue_move(MoveCmd {
                    goal: Goal::Cart(target),
                    a: opt_f(&a[1], 1.2)?,
                    v: opt_f(&a[2], 0.25)?,
                    t,
                    r,
                    movep: name == "movep",
                    id,
                });
                Ok(Some(Outcome::Block(wait)))
            }
            "servoj" => {
                let a = bind(
                    name,
                    &["q", "a", "v", "t", "lookahead_time", "gain"],
                    1,
                    args,
                )?;
                let target = vec6(a[0].as_ref().expect("bound"), name)?;
                let t = opt_f(&a[3], DT)?;
                let look = opt_f(&a[4], 0.1)?;
                let gain = opt_f(&a[5], 300.0)?;
                if !(0.03..=0.2).contains(&look) {
                    return Err(format!("servoj: lookahead_time {look} outside [0.03, 0.2]"));
                }
                if !(100.0..=2000.0).contains(&gain) {
                    return Err(format!("servoj: gain {gain} outside [100, 2000]"));
                }
                self.claim_motion(thread)?;
                // tracking time constant: longer lookahead and lower gain follow more softly
                let track = (look * 300.0 / gain).max(DT);
                self.motion = Motion::Servo { target, track };
                self.motion_running = true;
                let cycles = (t / DT).round().max(1.0) as u64;
                Ok(Some(Outcome::Block(Wait::Cycle(self.st.cycle + cycles))))
            }
            "speedj" => {
                let a = bind(name, &["qd", "a", "t"], 2, args)?;
                let qd = vec6(a[0].as_ref().expect("bound"), name)?;
                let acc = opt_f(&a[1], 1.4)?.clamp(1e-6, self.cfg.joint_max_acc[0]);
                self.claim_motion(thread)?;
                self.motion = Motion::Speed { qd, a: acc };
                self.motion_running = true;
                let cycles = match &a[2] {
                    Some(t) => (t.as_f64()? / DT).round().max(1.0) as u64,
                    None => 1,
                };
                Ok(Some(Outcome::Block(Wait::Cycle(self.st.cycle + cycles))))
            }
            "stopj" | "stopl" => {
                let a = bind(name, &["a", "aRot"], 1, args)?;
                let acc = opt_f(&a[0], 1.0)?.max(1e-6);
                let id = self.claim_motion(thread)?;
                let qd0 = self.st.actual_qd;
                let duration = if name == "stopj" {
                    qd0.iter().fold(0.0f64, |m, v| m.max(v.abs())) / acc
                } else {
                    (self.st.actual_tcp_speed[0].powi(2)
                        + self.st.actual_tcp_speed[1].powi(2)
                        + self.st.actual_tcp_speed[2].powi(2))
                    .sqrt()
                        / acc
                };
                self.motion = Motion::Stop {
                    qd0,
                    duration,
                    time: 0.0,
                };
                self.motion_running = true;
                Ok(Some(Outcome::Block(Wait::Motion(id))))
            }
            "sync" => Ok(Some(Outcome::Block(Wait::Cycle(self.st.cycle + 1)))),
            "sleep" => {
                let a = bind(name, &["t"], 1, args)?;
                let t = opt_f(&a[0], 0.0)?;
                if t < 0.0 {
                    return Err("sleep: negative time".into());
                }
                let cycles = (t / DT).round().max(1.0) as u64;
                Ok(Some(Outcome::Block(Wait::Cycle(self.st.cycle + cycles))))
            }
            "get_actual_joint_positions" | "get_target_joint_positions" => {
                val(Value::list6(&self.st.actual_q))
            }
            "get_actual_joint_speeds" | "get_target_joint_speeds" => {
                val(Value::list6(&self.st.actual_qd))
            }
            "get_actual_tcp_pose" | "get_target_tcp_pose" => {
                val(Value::Pose(self.st.actual_tcp_pose))
            }
            "get_forward_kin" => {
                let a = bind(name, &["q", "tcp"], 0, args)?;
                let q = match &a[0] {
                    Some(v) => vec6(v, name)?,
                    None => self.st.actual_q,
                };
                let tcp = match &a[1] {
                    Some(v) => pose_to_iso(&v.as_pose()?),
                    None => self.tcp,
                };
                val(Value::Pose(iso_to_pose(&(self.kin.fk(&q) * tcp))))
            }
            "get_inverse_kin" => {
                let a = bind(
                    name,
                    &[
                        "x",
                        "qnear",
                        "maxPositionError",
                        "maxOrientationError",
                        "tcp",
                    ],
                    1,
                    args,
                )?;
                let x = pose_to_iso(&a[0].as_ref().expect("bound").as_pose()?);
                let seed = match &a[1] {
                    Some(v) => vec6(v, name)?,
                    None => self.st.actual_q,
                };
                let q = self
                    .kin
                    .ik_near(&(x * self.tcp.inverse()), &seed)
                    .ok_or("get_inverse_kin: no solution")?;
                val(Value::list6(&q))
            }
            "is_steady" => val(Value::Bool(
                self.st.actual_qd.iter().all(|v| v.abs() < 1e-9),
            )),
            "get_steptime" => val(Value::Float(DT)),
            "get_controller_temp" => val(Value::Float(35.0)),
            "read_input_integer_register" | "read_output_integer_register" => {
                let a = bind(name, &["address"], 1, args)?;
                let i = Self::register_index(&a[0], 48, name)?;
                let r = if name.starts_with("read_input") {
                    &self.st.input_int
                } else {
                    &self.st.output_int
                };
                val(Value::Int(r[i] as i64))
            }
            "read_input_float_register" | "read_output_float_register" => {
                let a = bind(name, &["address"], 1, args)?;
                let i = Self::register_index(&a[0], 48, name)?;
                let r = if name.starts_with("read_input") {
                    &self.st.input_double
                } else {
                    &self.st.output_double
                };
                val(Value::Float(r[i]))
            }
            "read_input_boolean_register" | "read_output_boolean_register" => {
                let a = bind(name, &["address"], 1, args)?;
                let i = Self::register_index(&a[0], 128, name)?;
                let r = if name.starts_with("read_input") {
                    self.st.input_bits
                } else {
                    self.st.output_bits
                };
                val(Value::Bool(r >> i & 1 == 1))
            }
            "write_output_integer_register" => {
                let a = bind(name, &["address", "value"], 2, args)?;
                let i = Self::register_index(&a[0], 48, name)?;
                let v = a[1].as_ref().expect("bound").as_i64()?;
                self.st.output_int[i] = i32::try_from(v)
                    .map_err(|_| format!("{name}: {v} does not fit in a 32-bit integer"))?;
                val(Value::None)
            }
            "write_output_float_register" => {
                let a = bind(name, &["address", "value"], 2, args)?;
                let i = Self::register_index(&a[0], 48, name)?;
                self.st.output_double[i] = a[1].as_ref().expect("bound").as_f64()?;
                val(Value::None)
            }
            "write_output_boolean_register" => {
                let a = bind(name, &["address", "value"], 2, args)?;
                let i = Self::register_index(&a[0], 128, name)?;
                if a[1].as_ref().expect("bound").truthy()? {
                    self.st.output_bits |= 1u128 << i;
                } else {
                    self.st.output_bits &= !(1u128 << i);
                }
                val(Value::None)
            }
            "set_standard_digital_out" | "set_digital_out" => self.digital_out(0, 8, args, name),
            "set_configurable_digital_out" => self.digital_out(8, 8, args, name),
            "set_tool_digital_out" => self.digital_out(16, 2, args, name),
            "get_standard_digital_out"
            | "get_standard_digital_in"
            | "get_configurable_digital_in"
            | "get_tool_digital_in" => {
                let a = bind(name, &["n"], 1, args)?;
                let n = a[0].as_ref().expect("bound").as_i64()?;
                let base = if name.contains("configurable") {
                    8
                } else if name.contains("tool") {
                    16
                } else {
                    0
                };
                if !(0..8).contains(&n) {
                    return Err(format!("{name}: index {n} out of range"));
                }
                let bits = if name.contains("_out") {
                    self.st.digital_outputs
                } else {
                    self.st.digital_inputs
                };
                val(Value::Bool(bits >> (base + n) & 1 == 1))
            }
            "set_standard_analog_out" => {
                let a = bind(name, &["n", "f"], 2, args)?;
                let n = Self::register_index(&a[0], 2, name)?;
                self.st.analog_outputs[n] = opt_f(&a[1], 0.0)?.clamp(0.0, 1.0);
                val(Value::None)
            }
            "set_tcp" => {
                let a = bind(name, &["pose"], 1, args)?;
                self.tcp = pose_to_iso(&a[0].as_ref().expect("bound").as_pose()?);
                self.update_tcp();
                val(Value::None)
            }
            "set_payload" | "set_target_payload" => {
                let a = bind(name, &["m", "cog", "inertia", "transition_time"], 1, args)?;
                self.st.payload = opt_f(&a[0], 0.0)?;
                if let Some(Value::List(c)) = &a[1] {
                    if c.len() == 3 {
                        for k in 0..3 {
                            self.st.payload_cog[k] = c[k].as_f64()?;
                        }
                    }
                }
                val(Value::None)
            }
            "textmsg" => {
                let a = bind(name, &["s1", "s2"], 1, args)?;
                let s = format!(
                    "{}{}",
                    a[0].as_ref().expect("bound"),
                    a[1].as_ref().map(|v| v.to_string()).unwrap_or_default()
                );
                let src = self.program_name.clone();
                self.log(3, &src, s);
                val(Value::None)
            }
            "popup" => {
                let a = bind(
                    name,
                    &["s", "title", "warning", "error", "blocking"],
                    1,
                    args,
                )?;
                let s = a[0].as_ref().expect("bound").to_string();
                let level = if a[3].as_ref().is_some_and(|v| v.truthy().unwrap_or(false)) {
                    1
                } else if a[2].as_ref().is_some_and(|v| v.truthy().unwrap_or(false)) {
                    2
                } else {
                    3
                };
                self.popup = Some(s.clone());
                self.log(level, "popup", s);
                val(Value::None)
            }
            _ => Ok(None),
        }
    }

    fn wait_done(&mut self, wait: Wait) -> bool {
        match wait {
            Wait::None => true,
            Wait::Cycle(c) => self.st.cycle >= c,
            Wait::Motion(id) => id != self.motion_id || !self.motion_running,
            Wait::MotionStarted(id) => {
                id != self.motion_id || !self.motion_running || self.active_move >= id
            }
            Wait::Thread(_) => true,
        }
    }

    fn thread_ended(&mut self, thread: usize) {
        if self.motion_owner == Some(thread) && !self.in_secondary {
            // a thread that ends keeps no motion running: a servo/speed command stops
            if matches!(self.motion, Motion::Servo { .. } | Motion::Speed { .. }) {
                let qd0 = self.st.actual_qd;
                let duration =
                    qd0.iter().fold(0.0f64, |m, v| m.max(v.abs())) / self.cfg.joint_max_acc[0];
                self.motion = Motion::Stop {
                    qd0,
                    duration,
                    time: 0.0,
                };
            }
            self.motion_owner = None;
        }
    }
}
