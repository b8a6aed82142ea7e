//! The table of every RTDE output and input variable of the reference (§4, §5), with its type.
//!
//! Register families are expanded: `output_int_register_0..=47`, `output_double_register_0..=47`,
//! `output_bit_register_64..=127`, and the input registers, which can also be read back as
//! outputs. Names with leading zeros (`output_int_register_05`) are not valid.

use super::types::VarType;
use std::borrow::Cow;

use VarType::*;

/// Fixed-name output variables (robot → client), reference §4.
pub const OUTPUTS_FIXED: &[(&str, VarType)] = &[
    ("timestamp", Double),
    ("target_q", Vector6d),
    ("target_qd", Vector6d),
    ("target_qdd", Vector6d),
    ("target_current", Vector6d),
    ("target_moment", Vector6d),
    ("actual_q", Vector6d),
    ("actual_qd", Vector6d),
    ("actual_current", Vector6d),
    ("actual_current_window", Vector6d),
    ("joint_control_output", Vector6d),
    ("actual_TCP_pose", Vector6d),
    ("actual_TCP_speed", Vector6d),
    ("actual_TCP_force", Vector6d),
    ("target_TCP_pose", Vector6d),
    ("target_TCP_speed", Vector6d),
    ("tcp_offset", Vector6d),
    ("actual_digital_input_bits", Uint64),
    ("actual_digital_output_bits", Uint64),
    ("actual_configurable_digital_input_bits", Uint64),
    ("actual_configurable_digital_output_bits", Uint64),
    ("joint_temperatures", Vector6d),
    ("actual_execution_time", Double),
    ("robot_mode", Int32),
    ("joint_mode", Vector6Int32),
    ("safety_mode", Int32),
    ("safety_status", Int32),
    ("actual_tool_accelerometer", Vector3d),
    ("speed_scaling", Double),
    ("target_speed_fraction", Double),
    ("actual_momentum", Double),
    ("actual_main_voltage", Double),
    ("actual_robot_voltage", Double),
    ("actual_robot_current", Double),
    ("actual_joint_voltage", Vector6d),
    ("runtime_state", Uint32),
    ("elbow_position", Vector3d),
    ("elbow_velocity", Vector3d),
    ("robot_status_bits", Uint32),
    ("safety_status_bits", Uint32),
    ("analog_io_types", Uint32),
    ("standard_analog_input0", Double),
    ("standard_analog_input1", Double),
    ("standard_analog_output0", Double),
    ("standard_analog_output1", Double),
    ("io_current", Double),
    ("tool_mode", Uint32),
    ("tool_analog_input_types", Uint32),
    ("tool_analog_input0", Double),
    ("tool_analog_input1", Double),
    ("tool_output_voltage", Int32),
    ("tool_output_current", Double),
    ("tool_temperature", Double),
    ("tool_output_mode", Uint8),
    ("tool_digital_output0_mode", Uint8),
    ("tool_digital_output1_mode", Uint8),
    ("tcp_force_scalar", Double),
    ("joint_position_deviation_ratio", Double),
    ("collision_detection_ratio", Double),
    ("ft_raw_wrench", Vector6d),
    ("payload", Double),
    ("payload_cog", Vector3d),
    ("payload_inertia", Vector6d),
    ("script_control_line", Uint32),
    ("target_TCP_acceleration", Vector6d),
    ("actual_TCP_acceleration", Vector6d),
    ("encoder0_raw", Int32),
    ("encoder1_raw", Int32),
    ("euromap67_input_bits", Uint32),
    ("euromap67_output_bits", Uint32),
    ("output_bit_registers0_to_31", Uint32),
    ("output_bit_registers32_to_63", Uint32),
    // input registers read back as outputs
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
];

/// Fixed-name input variables (client → robot), reference §5.
pub const INPUTS_FIXED: &[(&str, VarType)] = &[
    ("speed_slider_mask", Uint32),
    ("speed_slider_fraction", Double),
    ("standard_digital_output_mask", Uint8),
    ("standard_digital_output", Uint8),
    ("configurable_digital_output_mask", Uint8),
    ("configurable_digital_output", Uint8),
    ("tool_digital_output_mask", Uint8),
    ("tool_digital_output", Uint8),
    ("standard_analog_output_mask", Uint8),
    ("standard_analog_output_type", Uint8),
    ("standard_analog_output_0", Double),
    ("standard_analog_output_1", Double),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("external_force_torque", Vector6d),
];

/// Register family: (name prefix, index range, type).
type Family = (&'static str, std::ops::RangeInclusive<u32>, VarType);

const OUTPUT_FAMILIES: &[Family] = &[
    ("output_bit_register_", 64..=127, Bool),
    ("output_int_register_", 0..=47, Int32),
    ("output_double_register_", 0..=47, Double),
    ("input_bit_register_", 64..=127, Bool),
    ("input_int_register_", 0..=47, Int32),
    ("input_double_register_", 0..=47, Double),
];

const INPUT_FAMILIES: &[Family] = &[
    ("input_bit_register_", 64..=127, Bool),
    ("input_int_register_", 0..=47, Int32),
    ("input_double_register_", 0..=47, Double),
];

fn parse_index(s: &str) -> Option<u32> {
    if s.is_empty() || (s.len() > 1 && s.starts_with('0')) || !s.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    s.parse().ok()
}

fn lookup(name: &str, fixed: &[(&str, VarType)], families: &[Family]) -> Option<VarType> {
    if let Some(&(_, t)) = fixed.iter().find(|(n, _)| *n == name) {
        return Some(t);
    }
    families.iter().find_map(|(prefix, range, t)| {
        let idx = parse_index(name.strip_prefix(prefix)?)?;
        range.contains(&idx).then_some(*t)
    })
}

/// Type of an output variable (robot → client), or `None` if the name is unknown.
pub fn output_type(name: &str) -> Option<VarType> {
    lookup(name, OUTPUTS_FIXED, OUTPUT_FAMILIES)
}

/// Type of an input variable (client → robot), or `None` if the name is unknown.
pub fn input_type(name: &str) -> Option<VarType> {
    lookup(name, INPUTS_FIXED, INPUT_FAMILIES)
}

fn expand(
    fixed: &[(&'static str, VarType)],
    families: &[Family],
) -> Vec<(Cow<'static, str>, VarType)> {
    let mut v: Vec<_> = fixed.iter().map(|&(n, t)| (Cow::Borrowed(n), t)).collect();
    for (prefix, range, t) in families {
        for i in range.clone() {
            v.push((Cow::Owned(format!("{prefix}{i}")), *t));
        }
    }
    v
}

/// Every output variable name with its type (register families expanded).
pub fn output_variables() -> Vec<(Cow<'static, str>, VarType)> {
    expand(OUTPUTS_FIXED, OUTPUT_FAMILIES)
}

/// Every input variable name with its type (register families expanded).
pub fn input_variables() -> Vec<(Cow<'static, str>, VarType)> {
    expand(INPUTS_FIXED, INPUT_FAMILIES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_example_types() {
        // reference §3: timestamp,actual_q,robot_mode → DOUBLE,VECTOR6D,INT32
        assert_eq!(output_type("timestamp"), Some(Double));
        assert_eq!(output_type("actual_q"), Some(Vector6d));
        assert_eq!(output_type("robot_mode"), Some(Int32));
        assert_eq!(output_type("runtime_state"), Some(Uint32));
        assert_eq!(output_type("actual_digital_input_bits"), Some(Uint64));
        assert_eq!(output_type("joint_mode"), Some(Vector6Int32));
        assert_eq!(output_type("tool_output_mode"), Some(Uint8));
    }

    #[test]
    fn register_families() {
        for i in 0..=47 {
            assert_eq!(
                output_type(&format!("output_int_register_{i}")),
                Some(Int32)
            );
            assert_eq!(
                output_type(&format!("output_double_register_{i}")),
                Some(Double)
            );
            assert_eq!(output_type(&format!("input_int_register_{i}")), Some(Int32));
            assert_eq!(input_type(&format!("input_int_register_{i}")), Some(Int32));
            assert_eq!(
                input_type(&format!("input_double_register_{i}")),
                Some(Double)
            );
            assert_eq!(input_type(&format!("output_int_register_{i}")), None);
        }
        assert_eq!(output_type("output_int_register_48"), None);
        assert_eq!(output_type("output_int_register_05"), None);
        assert_eq!(output_type("output_int_register_"), None);
        assert_eq!(output_type("output_int_register_+1"), None);
        assert_eq!(output_type("output_bit_register_63"), None);
        assert_eq!(output_type("output_bit_register_64"), Some(Bool));
        assert_eq!(input_type("input_bit_register_127"), Some(Bool));
        assert_eq!(input_type("input_bit_register_128"), None);
        assert_eq!(input_type("actual_q"), None);
        assert_eq!(input_type("standard_digital_output"), Some(Uint8));
        assert_eq!(input_type("external_force_torque"), Some(Vector6d));
    }

    #[test]
    fn expanded_tables_are_unique_and_consistent() {
        let outs = output_variables();
        let ins = input_variables();
        // 74 fixed outputs + 64 + 48 + 48 output registers + 64 + 48 + 48 input registers
        assert_eq!(outs.len(), OUTPUTS_FIXED.len() + 2 * (64 + 48 + 48));
        assert_eq!(ins.len(), INPUTS_FIXED.len() + 64 + 48 + 48);
        let mut names = std::collections::HashSet::new();
        for (n, t) in &outs {
            assert!(names.insert(n.clone()), "duplicate {n}");
            assert_eq!(output_type(n), Some(*t));
        }
        names.clear();
        for (n, t) in &ins {
            assert!(names.insert(n.clone()), "duplicate {n}");
            assert_eq!(input_type(n), Some(*t));
        }
    }
}
