//! Byte layouts of the primary/secondary client interface (ports 30001/30002, 10 Hz robot
//! state) and the real-time interface (port 30003, 500 Hz), encoded from [`RobotState`].
//!
//! Sources: UR's "Client Interfaces" support article and its spreadsheet
//! (Client_Interface_V3.14andV5.9 / 5.10), the sub-package parsers of python-urx
//! (`urx/ursecmon.py`, `ParserUtils.parse`) and of the UR client library (`primary` package
//! parsers), and python-ur-control's real-time parser (message size 1140 for 5.9, 1220 for
//! 5.10 and later; `q_actual` at double 31, robot mode at double 94, program state at 131).
//! Everything is big-endian (network order).
//!
//! ## Primary/secondary (30001, 30002; read-only 30011, 30012)
//!
//! Every message: `int32 length` (whole message, header included), `uint8 type`, payload.
//!
//! * Version message, once at connect: type 20 (robot message), `uint64 timestamp` (µs),
//!   `int8 source` (-2), `int8 robot_message_type` = 3 (version), `int8 project_name_size`,
//!   project name ("URControl"), `uint8 major`, `uint8 minor`, `int32 bugfix`, `int32 build`,
//!   build date (the rest, ASCII).
//! * Robot state, 10 Hz: type 16, then sub-packages, each `int32 length` (its own header
//!   included), `uint8 sub_type`, payload:
//!
//! | sub | name | length | payload |
//! |---|---|---|---|
//! | 0 | robot mode data | 47 | `u64 timestamp` (µs), 7 × bool (real robot connected, real robot enabled, power on, emergency stopped, protective stopped, program running, program paused), `u8 robot_mode`, `u8 control_mode`, `f64 target_speed_fraction`, `f64 speed_scaling`, `f64 target_speed_fraction_limit`, `u8 reserved` |
//! | 1 | joint data | 251 | per joint: `f64 q_actual, q_target, qd_actual`, `f32 I_actual, V_actual, T_motor, T_micro`, `u8 joint_mode` |
//! | 2 | tool data | 37 | `i8 analog_input_range0, 1`, `f64 analog_input0, 1`, `f32 tool_voltage_48V`, `u8 tool_output_voltage`, `f32 tool_current, tool_temperature`, `u8 tool_mode` |
//! | 3 | masterboard data | 75 | `i32 digital_input_bits, digital_output_bits`, `i8 analog_input_range0, 1`, `f64 analog_input0, 1`, `i8 analog_output_domain0, 1`, `f64 analog_output0, 1`, `f32 masterboard_temperature, robot_voltage_48V, robot_current, master_io_current`, `u8 safety_mode`, `u8 in_reduced_mode`, `i8 euromap67_installed` (0: no euromap fields), `u32 reserved`, `u8 operational_mode_selector_input`, `u8 three_position_enabling_device_input`, `u8 reserved` |
//! | 4 | cartesian info | 101 | `f64 x, y, z, rx, ry, rz` (TCP in base), `f64 tcp_offset x … rz` |
//! | 5 | kinematics info | 225 | `u32 checksum[6]`, `f64 dh_theta[6], dh_a[6], dh_d[6], dh_alpha[6]`, `u32 calibration_status` |
//! | 6 | configuration data | 445 | per joint `f64 min_limit, max_limit`; per joint `f64 max_speed, max_acceleration`; `f64 v_joint_default, a_joint_default, v_tool_default, a_tool_default, eq_radius`; `f64 dh_a[6], dh_d[6], dh_alpha[6], dh_theta[6]`; `i32 masterboard_version, controller_box_type, robot_type, robot_sub_type` |
//! | 7 | force mode data | 61 | `f64 fx, fy, fz, frx, fry, frz`, `f64 robot_dexterity` |
//! | 8 | additional info | 9 | `bool teach_button_pressed, freedrive_button_enabled, io_enabled_freedrive`, `u8 reserved` |
//!
//! ## Real-time (30003; read-only 30013), 500 Hz: 1220 bytes (5.10+)
//!
//! `int32 message_size` (= 1220), then 152 `f64` (index: field): 0 time; 1-6 q target;
//! 7-12 qd target; 13-18 qdd target; 19-24 I target; 25-30 M target; 31-36 q actual;
//! 37-42 qd actual; 43-48 I actual; 49-54 I control; 55-60 tool vector actual (TCP pose);
//! 61-66 TCP speed actual; 67-72 TCP force; 73-78 tool vector target; 79-84 TCP speed target;
//! 85 digital input bits; 86-91 motor temperatures; 92 controller timer; 93 test value;
//! 94 robot mode; 95-100 joint modes; 101 safety mode; 102-107 reserved; 108-110 tool
//! accelerometer; 111-116 reserved; 117 speed scaling; 118 linear momentum norm; 119-120
//! reserved; 121 V main; 122 V robot; 123 I robot; 124-129 V actual; 130 digital outputs;
//! 131 program state; 132-134 elbow position; 135-137 elbow velocity; 138 safety status;
//! 139-141 reserved; 142 payload mass; 143-145 payload CoG; 146-151 payload inertia.

use super::state::{runtime_state, safety_mode, RobotState};

/// Primary-interface message types.
pub const MSG_ROBOT_STATE: u8 = 16;
pub const MSG_ROBOT_MESSAGE: u8 = 20;
/// Robot-message sub type: version.
pub const ROBOT_MESSAGE_VERSION: u8 = 3;
/// Size of one real-time message (5.10 and later).
pub const REALTIME_SIZE: usize = 1220;

/// UR5e DH parameters (UR's published table; every θ offset 0).
const DH_A: [f64; 6] = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
const DH_D: [f64; 6] = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
const DH_ALPHA: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// Joint mode "running" (urcl `JointMode::JOINT_RUNNING_MODE` = 253).
const JOINT_RUNNING: u8 = 253;
/// Joint mode "power off" (239).
const JOINT_POWER_OFF: u8 = 239;

/// Static robot data the state messages carry.
#[derive(Clone, Debug)]
pub struct RobotConfigData {
    pub limits: [(f64, f64); 6],
    pub max_speed: [f64; 6],
    pub max_acc: [f64; 6],
}

fn joint_mode(st: &RobotState) -> u8 {
    if st.robot_status_bits() & 1 == 1 {
        JOINT_RUNNING
    } else {
        JOINT_POWER_OFF
    }
}

fn f64s(out: &mut Vec<u8>, v: &[f64]) {
    for x in v {
        out.extend_from_slice(&x.to_be_bytes());
    }
}

/// Writes a sub-package: reserves its length, runs `body`, patches the length.
fn sub(out: &mut Vec<u8>, ty: u8, body: impl FnOnce(&mut Vec<u8>)) {
    let at = out.len();
    out.extend_from_slice(&[0; 4]);
    out.push(ty);
    body(out);
    let len = (out.len() - at) as i32;
    out[at..at + 4].copy_from_slice(&len.to_be_bytes());
}

/// The version message sent at connect.
pub fn version_message(st: &RobotState, major: u8, minor: u8, bugfix: i32, build: i32) -> Vec<u8> {
    let mut out = vec![0; 4];
    out.push(MSG_ROBOT_MESSAGE);
    out.extend_from_slice(&((st.timestamp * 1e6) as u64).to_be_bytes());
    out.push((-2i8) as u8);
    out.push(ROBOT_MESSAGE_VERSION);
    let name = b"URControl";
    out.push(name.len() as u8);
    out.extend_from_slice(name);
    out.push(major);
    out.push(minor);
    out.extend_from_slice(&bugfix.to_be_bytes());
    out.extend_from_slice(&build.to_be_bytes());
    out.extend_from_slice(b"14-12-2026, 00:00:00");
    let len = out.len() as i32;
    out[0..4].copy_from_slice(&len.to_be_bytes());
    out
}

/// One robot-state message (type 16, sub-packages 0-8) into `out` (cleared first).
pub fn robot_state_message(st: &RobotState, cfg: &RobotConfigData, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&[0; 4]);
    out.push(MSG_ROBOT_STATE);
    let powered = st.robot_status_bits() & 1 == 1;
    sub(out, 0, |o| {
        o.extend_from_slice(&((st.timestamp * 1e6) as u64).to_be_bytes());
        let e_stop = matches!(
            st.safety_mode,
            safety_mode::SYSTEM_EMERGENCY_STOP | safety_mode::ROBOT_EMERGENCY_STOP
        );
        o.extend_from_slice(&[
            1, // real robot connected
            1, // real robot enabled
            powered as u8,
            e_stop as u8,
            (st.safety_mode == safety_mode::PROTECTIVE_STOP) as u8,
            (st.runtime_state == runtime_state::PLAYING) as u8,
            (st.runtime_state == runtime_state::PAUSED) as u8,
            st.robot_mode.clamp(0, 255) as u8,
            0, // control mode: position
        ]);
        f64s(o, &[st.speed_slider, st.speed_scaling, 1.0]);
        o.push(0);
    });
    sub(out, 1, |o| {
        for k in 0..6 {
            f64s(o, &[st.actual_q[k], st.target_q[k], st.actual_qd[k]]);
            for f in [0.0f32, 48.0, 30.0, 30.0] {
                o.extend_from_slice(&f.to_be_bytes());
            }
            o.push(joint_mode(st));
        }
    });
    sub(out, 2, |o| {
        o.extend_from_slice(&[0, 0]);
        f64s(o, &[0.0, 0.0]);
        o.extend_from_slice(&24.0f32.to_be_bytes());
        o.push(0);
        o.extend_from_slice(&0.0f32.to_be_bytes());
        o.extend_from_slice(&30.0f32.to_be_bytes());
        o.push(0);
    });
    sub(out, 3, |o| {
        o.extend_from_slice(&((st.digital_inputs & 0xffff_ffff) as u32).to_be_bytes());
        o.extend_from_slice(&((st.digital_outputs & 0xffff_ffff) as u32).to_be_bytes());
        o.extend_from_slice(&[
            (st.analog_io_types & 1) as u8,
            (st.analog_io_types >> 1 & 1) as u8,
        ]);
        f64s(o, &st.analog_inputs);
        o.extend_from_slice(&[
            (st.analog_io_types >> 2 & 1) as u8,
            (st.analog_io_types >> 3 & 1) as u8,
        ]);
        f64s(o, &st.analog_outputs);
        for f in [35.0f32, if powered { 48.0 } else { 0.0 }, 0.5, 0.1] {
            o.extend_from_slice(&f.to_be_bytes());
        }
        o.push(st.safety_mode.clamp(0, 255) as u8);
        o.push((st.safety_mode == safety_mode::REDUCED) as u8);
        o.push(0); // no euromap67
        o.extend_from_slice(&0u32.to_be_bytes());
        o.extend_from_slice(&[0, 0, 0]);
    });
    sub(out, 4, |o| {
        f64s(o, &st.actual_tcp_pose);
        f64s(o, &st.tcp_offset);
    });
    sub(out, 5, |o| {
        for _ in 0..6 {
            o.extend_from_slice(&0u32.to_be_bytes());
        }
        f64s(o, &[0.0; 6]);
        f64s(o, &DH_A);
        f64s(o, &DH_D);
        f64s(o, &DH_ALPHA);
        o.extend_from_slice(&0u32.to_be_bytes());
    });
    sub(out, 6, |o| {
        for (lo, hi) in cfg.limits {
            f64s(o, &[lo, hi]);
        }
        for k in 0..6 {
            f64s(o, &[cfg.max_speed[k], cfg.max_acc[k]]);
        }
        f64s(o, &[1.05, 1.4, 0.25, 1.2, 0.0]);
        f64s(o, &DH_A);
        f64s(o, &DH_D);
        f64s(o, &DH_ALPHA);
        f64s(o, &[0.0; 6]);
        for v in [3i32, 2, 2, 2] {
            // masterboard version, controller box (e-Series), robot type UR5 (2), sub type
            o.extend_from_slice(&v.to_be_bytes());
        }
    });
    sub(out, 7, |o| {
        f64s(o, &st.external_force_torque);
        f64s(o, &[1.0]);
    });
    sub(out, 8, |o| {
        o.extend_from_slice(&[0, 0, 0, 0]);
    });
    let len = out.len() as i32;
    out[0..4].copy_from_slice(&len.to_be_bytes());
}

/// One real-time message (1220 bytes) into `out` (cleared first).
pub fn realtime_message(st: &RobotState, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&(REALTIME_SIZE as i32).to_be_bytes());
    let jm = joint_mode(st) as f64;
    let tcp_target = st.actual_tcp_pose;
    f64s(out, &[st.timestamp]);
    f64s(out, &st.target_q);
    f64s(out, &st.target_qd);
    f64s(out, &st.target_qdd);
    f64s(out, &[0.0; 6]); // I target
    f64s(out, &[0.0; 6]); // M target
    f64s(out, &st.actual_q);
    f64s(out, &st.actual_qd);
    f64s(out, &[0.0; 6]); // I actual
    f64s(out, &[0.0; 6]); // I control
    f64s(out, &st.actual_tcp_pose);
    f64s(out, &st.actual_tcp_speed);
    f64s(out, &st.external_force_torque);
    f64s(out, &tcp_target);
    f64s(out, &st.actual_tcp_speed);
    f64s(out, &[st.digital_inputs as f64]);
    f64s(out, &[30.0; 6]); // motor temperatures
    f64s(out, &[st.execution_time, 0.0, st.robot_mode as f64]);
    f64s(out, &[jm; 6]);
    f64s(out, &[st.safety_mode as f64]);
    f64s(out, &[0.0; 6]);
    f64s(out, &[0.0, 0.0, 9.81]); // tool accelerometer
    f64s(out, &[0.0; 6]);
    f64s(out, &[st.speed_scaling, 0.0, 0.0, 0.0, 48.0, 48.0, 0.5]);
    f64s(out, &[48.0; 6]); // joint voltages
    f64s(out, &[st.digital_outputs as f64, st.runtime_state as f64]);
    f64s(out, &st.elbow_position);
    f64s(out, &[0.0; 3]); // elbow velocity
    f64s(out, &[st.safety_mode as f64, 0.0, 0.0, 0.0]);
    f64s(out, &[st.payload]);
    f64s(out, &st.payload_cog);
    f64s(out, &[0.0; 6]); // payload inertia
    debug_assert_eq!(out.len(), REALTIME_SIZE);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RobotConfigData {
        RobotConfigData {
            limits: [(-6.0, 6.0); 6],
            max_speed: [3.0; 6],
            max_acc: [40.0; 6],
        }
    }

    #[test]
    fn sub_package_lengths_match_the_published_layout() {
        let st = RobotState::default();
        let mut out = Vec::new();
        robot_state_message(&st, &cfg(), &mut out);
        assert_eq!(
            i32::from_be_bytes(out[0..4].try_into().unwrap()) as usize,
            out.len()
        );
        assert_eq!(out[4], MSG_ROBOT_STATE);
        let mut at = 5;
        let mut seen = Vec::new();
        while at < out.len() {
            let len = i32::from_be_bytes(out[at..at + 4].try_into().unwrap()) as usize;
            seen.push((out[at + 4], len));
            at += len;
        }
        assert_eq!(at, out.len());
        assert_eq!(
            seen,
            vec![
                (0, 47),
                (1, 251),
                (2, 37),
                (3, 75),
                (4, 101),
                (5, 225),
                (6, 445),
                (7, 61),
                (8, 9)
            ]
        );
    }

    #[test]
    fn realtime_message_is_1220_bytes_with_q_at_double_31() {
        let st = RobotState {
            actual_q: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            robot_mode: 7,
            runtime_state: 2,
            ..Default::default()
        };
        let mut out = Vec::new();
        realtime_message(&st, &mut out);
        assert_eq!(out.len(), REALTIME_SIZE);
        let d = |i: usize| f64::from_be_bytes(out[4 + 8 * i..12 + 8 * i].try_into().unwrap());
        assert_eq!([d(31), d(32), d(33), d(34), d(35), d(36)], st.actual_q);
        assert_eq!(d(94), 7.0);
        assert_eq!(d(131), 2.0);
        assert_eq!(d(101), 1.0);
    }
}
