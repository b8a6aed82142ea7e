//! Controller state visible to clients: modes, joint state, I/O and the RTDE registers.

/// `robot_mode` values (reference §6).
pub mod robot_mode {
    pub const NO_CONTROLLER: i32 = -1;
    pub const DISCONNECTED: i32 = 0;
    pub const CONFIRM_SAFETY: i32 = 1;
    pub const BOOTING: i32 = 2;
    pub const POWER_OFF: i32 = 3;
    pub const POWER_ON: i32 = 4;
    pub const IDLE: i32 = 5;
    pub const BACKDRIVE: i32 = 6;
    pub const RUNNING: i32 = 7;
    pub const UPDATING_FIRMWARE: i32 = 8;

    pub fn name(m: i32) -> &'static str {
        match m {
            NO_CONTROLLER => "NO_CONTROLLER",
            DISCONNECTED => "DISCONNECTED",
            CONFIRM_SAFETY => "CONFIRM_SAFETY",
            BOOTING => "BOOTING",
            POWER_OFF => "POWER_OFF",
            POWER_ON => "POWER_ON",
            IDLE => "IDLE",
            BACKDRIVE => "BACKDRIVE",
            RUNNING => "RUNNING",
            _ => "UPDATING_FIRMWARE",
        }
    }
}

/// `safety_mode` values (reference §6).
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const REDUCED: i32 = 2;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const RECOVERY: i32 = 4;
    pub const SAFEGUARD_STOP: i32 = 5;
    pub const SYSTEM_EMERGENCY_STOP: i32 = 6;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
    pub const VIOLATION: i32 = 8;
    pub const FAULT: i32 = 9;

    pub fn name(m: i32) -> &'static str {
        match m {
            NORMAL => "NORMAL",
            REDUCED => "REDUCED",
            PROTECTIVE_STOP => "PROTECTIVE_STOP",
            RECOVERY => "RECOVERY",
            SAFEGUARD_STOP => "SAFEGUARD_STOP",
            SYSTEM_EMERGENCY_STOP => "SYSTEM_EMERGENCY_STOP",
            ROBOT_EMERGENCY_STOP => "ROBOT_EMERGENCY_STOP",
            VIOLATION => "VIOLATION",
            FAULT => "FAULT",
            _ => "UNDEFINED_SAFETY_MODE",
        }
    }

    /// `safety_status_bits` for a mode (reference §4 bit layout).
    pub fn status_bits(m: i32) -> u32 {
        const STOPPED: u32 = 1 << 10;
        match m {
            NORMAL => 1,
            REDUCED => 1 << 1,
            PROTECTIVE_STOP => 1 << 2 | STOPPED,
            RECOVERY => 1 << 3,
            SAFEGUARD_STOP => 1 << 4 | STOPPED,
            SYSTEM_EMERGENCY_STOP => 1 << 5 | 1 << 7 | STOPPED,
            ROBOT_EMERGENCY_STOP => 1 << 6 | 1 << 7 | STOPPED,
            VIOLATION => 1 << 8 | STOPPED,
            FAULT => 1 << 9 | STOPPED,
            _ => STOPPED,
        }
    }
}

/// `runtime_state` values (reference §6).
pub mod runtime_state {
    pub const STOPPING: u32 = 0;
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
    pub const PAUSING: u32 = 3;
    pub const PAUSED: u32 = 4;
    pub const RESUMING: u32 = 5;
}

/// Everything a client can observe, copied out once per cycle (no heap data).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotState {
    /// Seconds since the controller started (cycle × 2 ms).
    pub timestamp: f64,
    pub cycle: u64,
    pub actual_q: [f64; 6],
    pub actual_qd: [f64; 6],
    pub target_q: [f64; 6],
    pub target_qd: [f64; 6],
    pub target_qdd: [f64; 6],
    /// TCP pose in `base`, `[x, y, z, rx, ry, rz]`.
    pub actual_tcp_pose: [f64; 6],
    pub actual_tcp_speed: [f64; 6],
    /// `T_flange_tcp` as a UR pose.
    pub tcp_offset: [f64; 6],
    pub elbow_position: [f64; 3],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    /// Speed slider (`target_speed_fraction`), 0..1.
    pub speed_slider: f64,
    /// Trajectory speed scaling actually applied (slider × limiter), 0..1.
    pub speed_scaling: f64,
    /// Digital outputs: bits 0-7 standard, 8-15 configurable, 16-17 tool.
    pub digital_outputs: u64,
    pub digital_inputs: u64,
    pub analog_outputs: [f64; 2],
    pub analog_inputs: [f64; 2],
    pub analog_io_types: u32,
    /// General-purpose bit registers 0..127.
    pub input_bits: u128,
    pub output_bits: u128,
    pub input_int: [i32; 48],
    pub output_int: [i32; 48],
    pub input_double: [f64; 48],
    pub output_double: [f64; 48],
    pub external_force_torque: [f64; 6],
    pub payload: f64,
    pub payload_cog: [f64; 3],
    pub script_line: u32,
    /// Wall time the last control cycle took (s).
    pub execution_time: f64,
}

impl Default for RobotState {
    fn default() -> Self {
        RobotState {
            timestamp: 0.0,
            cycle: 0,
            actual_q: [0.0; 6],
            actual_qd: [0.0; 6],
            target_q: [0.0; 6],
            target_qd: [0.0; 6],
            target_qdd: [0.0; 6],
            actual_tcp_pose: [0.0; 6],
            actual_tcp_speed: [0.0; 6],
            tcp_offset: [0.0; 6],
            elbow_position: [0.0; 3],
            robot_mode: robot_mode::POWER_OFF,
            safety_mode: safety_mode::NORMAL,
            runtime_state: runtime_state::STOPPED,
            speed_slider: 1.0,
            speed_scaling: 1.0,
            digital_outputs: 0,
            digital_inputs: 0,
            analog_outputs: [0.0; 2],
            analog_inputs: [0.0; 2],
            analog_io_types: 0,
            input_bits: 0,
            output_bits: 0,
            input_int: [0; 48],
            output_int: [0; 48],
            input_double: [0.0; 48],
            output_double: [0.0; 48],
            external_force_torque: [0.0; 6],
            payload: 0.0,
            payload_cog: [0.0; 3],
            script_line: 0,
            execution_time: 0.0,
        }
    }
}

impl RobotState {
    /// `safety_status_bits`.
    pub fn safety_status_bits(&self) -> u32 {
        safety_mode::status_bits(self.safety_mode)
    }

    /// `robot_status_bits`: bit0 power on, bit1 program running.
    pub fn robot_status_bits(&self) -> u32 {
        let powered = matches!(
            self.robot_mode,
            robot_mode::POWER_ON | robot_mode::IDLE | robot_mode::BACKDRIVE | robot_mode::RUNNING
        );
        (powered as u32) | ((self.runtime_state == runtime_state::PLAYING) as u32) << 1
    }
}
