//! RTDE server side (port 30004): output recipes for every output variable of the reference,
//! input recipes with ownership (`IN_USE`), using the codec of `drivers::ur::rtde`.

use super::state::RobotState;
use drivers::ur::rtde::types::Value as RV;
use drivers::ur::rtde::vars::{input_type, output_type};
use drivers::ur::rtde::VarType;

/// One output field, resolved at setup so streaming does not look names up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Out {
    Timestamp,
    TargetQ,
    TargetQd,
    TargetQdd,
    ActualQ,
    ActualQd,
    ActualTcpPose,
    TargetTcpPose,
    ActualTcpSpeed,
    TcpOffset,
    DigitalIn,
    DigitalOut,
    ConfDigitalIn,
    ConfDigitalOut,
    JointTemperatures,
    ExecTime,
    RobotMode,
    JointMode,
    SafetyMode,
    SafetyStatus,
    SpeedScaling,
    SpeedFraction,
    MainVoltage,
    RobotVoltage,
    RuntimeState,
    ElbowPosition,
    RobotStatusBits,
    SafetyStatusBits,
    AnalogIoTypes,
    AnalogIn(u8),
    AnalogOut(u8),
    Payload,
    PayloadCog,
    ScriptLine,
    /// general bit registers: word 0 = bits 0-31, 1 = 32-63 (output or input)
    BitWord {
        input: bool,
        word: u8,
    },
    Bit {
        input: bool,
        index: u8,
    },
    Int {
        input: bool,
        index: u8,
    },
    Double {
        input: bool,
        index: u8,
    },
    /// A variable the emulator does not model: its zero value of the right type.
    Zero(VarType),
}

fn reg(name: &str, prefix: &str) -> Option<u8> {
    name.strip_prefix(prefix).and_then(|s| s.parse().ok())
}

/// Resolves an output name; `None` if the reference has no such output.
pub fn resolve_output(name: &str) -> Option<(Out, VarType)> {
    let t = output_type(name)?;
    use Out::*;
    let o = match name {
        "timestamp" => Timestamp,
        "target_q" => TargetQ,
        "target_qd" => TargetQd,
        "target_qdd" => TargetQdd,
        "actual_q" => ActualQ,
        "actual_qd" => ActualQd,
        "actual_TCP_pose" => ActualTcpPose,
        "target_TCP_pose" => TargetTcpPose,
        "actual_TCP_speed" | "target_TCP_speed" => ActualTcpSpeed,
        "tcp_offset" => TcpOffset,
        "actual_digital_input_bits" => DigitalIn,
        "actual_digital_output_bits" => DigitalOut,
        "actual_configurable_digital_input_bits" => ConfDigitalIn,
        "actual_configurable_digital_output_bits" => ConfDigitalOut,
        "joint_temperatures" => JointTemperatures,
        "actual_execution_time" => ExecTime,
        "robot_mode" => RobotMode,
        "joint_mode" => JointMode,
        "safety_mode" => SafetyMode,
        "safety_status" => SafetyStatus,
        "speed_scaling" => SpeedScaling,
        "target_speed_fraction" => SpeedFraction,
        "actual_main_voltage" => MainVoltage,
        "actual_robot_voltage" => RobotVoltage,
        "runtime_state" => RuntimeState,
        "elbow_position" => ElbowPosition,
        "robot_status_bits" => RobotStatusBits,
        "safety_status_bits" => SafetyStatusBits,
        "analog_io_types" => AnalogIoTypes,
        "standard_analog_input0" => AnalogIn(0),
        "standard_analog_input1" => AnalogIn(1),
        "standard_analog_output0" => AnalogOut(0),
        "standard_analog_output1" => AnalogOut(1),
        "payload" => Payload,
        "payload_cog" => PayloadCog,
        "script_control_line" => ScriptLine,
        "output_bit_registers0_to_31" => BitWord {
            input: false,
            word: 0,
        },
        "output_bit_registers32_to_63" => BitWord {
            input: false,
            word: 1,
        },
        "input_bit_registers0_to_31" => BitWord {
            input: true,
            word: 0,
        },
        "input_bit_registers32_to_63" => BitWord {
            input: true,
            word: 1,
        },
        _ => {
            if let Some(i) = reg(name, "output_bit_register_") {
                Bit {
                    input: false,
                    index: i,
                }
            } else if let Some(i) = reg(name, "input_bit_register_") {
                Bit {
                    input: true,
                    index: i,
                }
            } else if let Some(i) = reg(name, "output_int_register_") {
                Int {
                    input: false,
                    index: i,
                }
            } else if let Some(i) = reg(name, "input_int_register_") {
                Int {
                    input: true,
                    index: i,
                }
            } else if let Some(i) = reg(name, "output_double_register_") {
                Double {
                    input: false,
                    index: i,
                }
            } else if let Some(i) = reg(name, "input_double_register_") {
                Double {
                    input: true,
                    index: i,
                }
            } else {
                Zero(t)
            }
        }
    };
    Some((o, t))
}

/// Appends the big-endian value of `o` to `buf` (no allocation beyond `buf`'s growth).
pub fn encode_output(o: Out, t: VarType, s: &RobotState, buf: &mut Vec<u8>) {
    use Out::*;
    let v = match o {
        Timestamp => RV::Double(s.timestamp),
        TargetQ => RV::Vector6d(s.target_q),
        TargetQd => RV::Vector6d(s.target_qd),
        TargetQdd => RV::Vector6d(s.target_qdd),
        ActualQ => RV::Vector6d(s.actual_q),
        ActualQd => RV::Vector6d(s.actual_qd),
        ActualTcpPose | TargetTcpPose => RV::Vector6d(s.actual_tcp_pose),
        ActualTcpSpeed => RV::Vector6d(s.actual_tcp_speed),
        TcpOffset => RV::Vector6d(s.tcp_offset),
        DigitalIn => RV::Uint64(s.digital_inputs),
        DigitalOut => RV::Uint64(s.digital_outputs),
        ConfDigitalIn => RV::Uint64(s.digital_inputs >> 8 & 0xff),
        ConfDigitalOut => RV::Uint64(s.digital_outputs >> 8 & 0xff),
        JointTemperatures => RV::Vector6d([30.0; 6]),
        ExecTime => RV::Double(s.execution_time),
        RobotMode => RV::Int32(s.robot_mode),
        JointMode => {
            // 253 RUNNING, 255 IDLE, 239 POWER_OFF (urcl joint modes)
            let m = match s.robot_mode {
                super::state::robot_mode::RUNNING => 253,
                super::state::robot_mode::IDLE | super::state::robot_mode::POWER_ON => 255,
                _ => 239,
            };
            RV::Vector6Int32([m; 6])
        }
        SafetyMode | SafetyStatus => RV::Int32(s.safety_mode),
        SpeedScaling => RV::Double(s.speed_scaling),
        SpeedFraction => RV::Double(s.speed_slider),
        MainVoltage => RV::Double(48.0),
        RobotVoltage => RV::Double(if s.robot_status_bits() & 1 == 1 {
            48.0
        } else {
            0.0
        }),
        RuntimeState => RV::Uint32(s.runtime_state),
        ElbowPosition => RV::Vector3d(s.elbow_position),
        RobotStatusBits => RV::Uint32(s.robot_status_bits()),
        SafetyStatusBits => RV::Uint32(s.safety_status_bits()),
        AnalogIoTypes => RV::Uint32(s.analog_io_types),
        AnalogIn(i) => RV::Double(s.analog_inputs[i as usize]),
        AnalogOut(i) => RV::Double(s.analog_outputs[i as usize]),
        Payload => RV::Double(s.payload),
        PayloadCog => RV::Vector3d(s.payload_cog),
        ScriptLine => RV::Uint32(s.script_line),
        BitWord { input, word } => {
            let b = if input { s.input_bits } else { s.output_bits };
            RV::Uint32((b >> (32 * word as u32)) as u32)
        }
        Bit { input, index } => {
            let b = if input { s.input_bits } else { s.output_bits };
            RV::Bool(b >> index & 1 == 1)
        }
        Int { input, index } => RV::Int32(if input {
            s.input_int[index as usize]
        } else {
            s.output_int[index as usize]
        }),
        Double { input, index } => RV::Double(if input {
            s.input_double[index as usize]
        } else {
            s.output_double[index as usize]
        }),
        Zero(t) => RV::zero(t),
    };
    debug_assert_eq!(v.var_type(), t);
    v.encode(buf);
}

/// One input field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum In {
    SpeedSliderMask,
    SpeedSliderFraction,
    StdDoMask,
    StdDo,
    ConfDoMask,
    ConfDo,
    ToolDoMask,
    ToolDo,
    AnalogMask,
    AnalogType,
    Analog(u8),
    BitWord(u8),
    Bit(u8),
    Int(u8),
    Double(u8),
    ExternalFt,
}

/// Resolves an input name; `None` if unknown.
pub fn resolve_input(name: &str) -> Option<(In, VarType)> {
    let t = input_type(name)?;
    let i = match name {
        "speed_slider_mask" => In::SpeedSliderMask,
        "speed_slider_fraction" => In::SpeedSliderFraction,
        "standard_digital_output_mask" => In::StdDoMask,
        "standard_digital_output" => In::StdDo,
        "configurable_digital_output_mask" => In::ConfDoMask,
        "configurable_digital_output" => In::ConfDo,
        "tool_digital_output_mask" => In::ToolDoMask,
        "tool_digital_output" => In::ToolDo,
        "standard_analog_output_mask" => In::AnalogMask,
        "standard_analog_output_type" => In::AnalogType,
        "standard_analog_output_0" => In::Analog(0),
        "standard_analog_output_1" => In::Analog(1),
        "input_bit_registers0_to_31" => In::BitWord(0),
        "input_bit_registers32_to_63" => In::BitWord(1),
        "external_force_torque" => In::ExternalFt,
        _ => {
            if let Some(k) = reg(name, "input_bit_register_") {
                In::Bit(k)
            } else if let Some(k) = reg(name, "input_int_register_") {
                In::Int(k)
            } else if let Some(k) = reg(name, "input_double_register_") {
                In::Double(k)
            } else {
                return None;
            }
        }
    };
    Some((i, t))
}

/// Input values written by RTDE clients, applied by the control loop each cycle.
#[derive(Clone, Copy, Debug)]
pub struct Inputs {
    pub input_bits: u128,
    pub input_int: [i32; 48],
    pub input_double: [f64; 48],
    pub external_ft: [f64; 6],
    pub slider_mask: u32,
    pub slider: f64,
    pub masks: [u8; 4],
    pub values: [u8; 4],
    pub analog_type: u8,
    pub analog: [f64; 2],
    /// Set when the mask-type inputs changed and must be applied once.
    pub dirty: bool,
}

impl Default for Inputs {
    fn default() -> Self {
        Inputs {
            input_bits: 0,
            input_int: [0; 48],
            input_double: [0.0; 48],
            external_ft: [0.0; 6],
            slider_mask: 0,
            slider: 1.0,
            masks: [0; 4],
            values: [0; 4],
            analog_type: 0,
            analog: [0.0; 2],
            dirty: false,
        }
    }
}

impl Inputs {
    pub fn set(&mut self, f: In, v: RV) {
        let u8v = |v: RV| match v {
            RV::Uint8(x) => x,
            _ => 0,
        };
        match (f, v) {
            (In::SpeedSliderMask, RV::Uint32(x)) => self.slider_mask = x,
            (In::SpeedSliderFraction, RV::Double(x)) => self.slider = x,
            (In::StdDoMask, v) => self.masks[0] = u8v(v),
            (In::StdDo, v) => self.values[0] = u8v(v),
            (In::ConfDoMask, v) => self.masks[1] = u8v(v),
            (In::ConfDo, v) => self.values[1] = u8v(v),
            (In::ToolDoMask, v) => self.masks[2] = u8v(v),
            (In::ToolDo, v) => self.values[2] = u8v(v),
            (In::AnalogMask, v) => self.masks[3] = u8v(v),
            (In::AnalogType, v) => self.analog_type = u8v(v),
            (In::Analog(i), RV::Double(x)) => self.analog[i as usize] = x,
            (In::BitWord(w), RV::Uint32(x)) => {
                let sh = 32 * w as u32;
                self.input_bits =
                    (self.input_bits & !((0xffff_ffffu128) << sh)) | ((x as u128) << sh);
            }
            (In::Bit(i), RV::Bool(b)) => {
                if b {
                    self.input_bits |= 1u128 << i;
                } else {
                    self.input_bits &= !(1u128 << i);
                }
            }
            (In::Int(i), RV::Int32(x)) => self.input_int[i as usize] = x,
            (In::Double(i), RV::Double(x)) => self.input_double[i as usize] = x,
            (In::ExternalFt, RV::Vector6d(x)) => self.external_ft = x,
            _ => {}
        }
        if !matches!(
            f,
            In::Bit(_) | In::BitWord(_) | In::Int(_) | In::Double(_) | In::ExternalFt
        ) {
            self.dirty = true;
        }
    }

    /// Applies the inputs to the controller state (registers always; masked outputs once).
    pub fn apply(&mut self, s: &mut RobotState) {
        s.input_bits = self.input_bits;
        s.input_int = self.input_int;
        s.input_double = self.input_double;
        s.external_force_torque = self.external_ft;
        if self.dirty {
            if self.slider_mask & 1 == 1 {
                s.speed_slider = self.slider.clamp(0.0, 1.0);
            }
            for (k, base) in [(0usize, 0u32), (1, 8), (2, 16)] {
                let m = (self.masks[k] as u64) << base;
                s.digital_outputs =
                    (s.digital_outputs & !m) | (((self.values[k] as u64) << base) & m);
            }
            for i in 0..2 {
                if self.masks[3] >> i & 1 == 1 {
                    s.analog_outputs[i] = self.analog[i].clamp(0.0, 1.0);
                }
            }
            self.masks = [0; 4];
            self.slider_mask = 0;
            self.dirty = false;
        }
    }
}
