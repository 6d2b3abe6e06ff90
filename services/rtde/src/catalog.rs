//! The controller's RTDE variables and their types, as UR's RTDE guide lists them (the
//! outputs a client may subscribe to, the inputs it may write). A client's recipe is
//! checked against the types the controller answers; a test server answers from here.

use std::fmt;

/// An RTDE value type, by its wire name. All big-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl VarType {
    pub fn name(self) -> &'static str {
        match self {
            VarType::Bool => "BOOL",
            VarType::Uint8 => "UINT8",
            VarType::Uint32 => "UINT32",
            VarType::Uint64 => "UINT64",
            VarType::Int32 => "INT32",
            VarType::Double => "DOUBLE",
            VarType::Vector3d => "VECTOR3D",
            VarType::Vector6d => "VECTOR6D",
            VarType::Vector6Int32 => "VECTOR6INT32",
            VarType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "BOOL" => VarType::Bool,
            "UINT8" => VarType::Uint8,
            "UINT32" => VarType::Uint32,
            "UINT64" => VarType::Uint64,
            "INT32" => VarType::Int32,
            "DOUBLE" => VarType::Double,
            "VECTOR3D" => VarType::Vector3d,
            "VECTOR6D" => VarType::Vector6d,
            "VECTOR6INT32" => VarType::Vector6Int32,
            "VECTOR6UINT32" => VarType::Vector6Uint32,
            _ => return None,
        })
    }

    /// Bytes on the wire.
    pub fn size(self) -> usize {
        match self {
            VarType::Bool | VarType::Uint8 => 1,
            VarType::Uint32 | VarType::Int32 => 4,
            VarType::Uint64 | VarType::Double => 8,
            VarType::Vector3d => 24,
            VarType::Vector6d => 48,
            VarType::Vector6Int32 | VarType::Vector6Uint32 => 24,
        }
    }
}

impl fmt::Display for VarType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

use VarType::*;

/// The controller's outputs (what it streams), apart from the numbered registers.
const OUTPUTS: &[(&str, VarType)] = &[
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
    ("actual_digital_input_bits", Uint64),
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
    ("actual_digital_output_bits", Uint64),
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
    ("euromap67_input_bits", Uint32),
    ("euromap67_output_bits", Uint32),
    ("euromap67_24V_voltage", Double),
    ("euromap67_24V_current", Double),
    ("tool_mode", Uint32),
    ("tool_analog_input_types", Uint32),
    ("tool_analog_input0", Double),
    ("tool_analog_input1", Double),
    ("tool_output_voltage", Int32),
    ("tool_output_current", Double),
    ("tool_temperature", Double),
    ("tcp_force_scalar", Double),
    ("output_bit_registers0_to_31", Uint32),
    ("output_bit_registers32_to_63", Uint32),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("tool_output_mode", Uint8),
    ("tool_digital_output0_mode", Uint8),
    ("tool_digital_output1_mode", Uint8),
    ("payload", Double),
    ("payload_cog", Vector3d),
    ("payload_inertia", Vector6d),
    ("script_control_line", Uint32),
    ("ft_raw_wrench", Vector6d),
    ("joint_position_deviation_ratio", Double),
    ("collision_detection_ratio", Double),
    ("time_scale_source", Int32),
];

/// What a client may write, apart from the numbered registers.
const INPUTS: &[(&str, VarType)] = &[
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

/// A numbered register `{prefix}{n}`: bit registers 64–127, int and double 0–47.
fn register(name: &str, prefixes: &[&str]) -> Option<VarType> {
    for p in prefixes {
        let Some(n) = name.strip_prefix(p) else { continue };
        let Ok(n) = n.parse::<u32>() else { return None };
        return match p.trim_start_matches("input_").trim_start_matches("output_") {
            "bit_register_" if (64..=127).contains(&n) => Some(Bool),
            "int_register_" if n <= 47 => Some(Int32),
            "double_register_" if n <= 47 => Some(Double),
            _ => None,
        };
    }
    None
}

/// The type of an output variable; None: the controller answers `NOT_FOUND`.
pub fn output(name: &str) -> Option<VarType> {
    OUTPUTS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t).or_else(|| {
        register(
            name,
            &[
                "output_bit_register_",
                "output_int_register_",
                "output_double_register_",
                "input_bit_register_",
                "input_int_register_",
                "input_double_register_",
            ],
        )
    })
}

/// The type of an input variable; None: `NOT_FOUND`.
pub fn input(name: &str) -> Option<VarType> {
    INPUTS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .or_else(|| register(name, &["input_bit_register_", "input_int_register_", "input_double_register_"]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recipe_of_the_drive_bridge_and_the_registers_are_known() {
        assert_eq!(output("actual_q"), Some(Vector6d));
        assert_eq!(output("runtime_state"), Some(Uint32));
        assert_eq!(output("robot_mode"), Some(Int32));
        assert_eq!(output("output_int_register_2"), Some(Int32));
        assert_eq!(output("input_bit_register_64"), Some(Bool), "inputs can be read back");
        assert_eq!(output("input_bit_register_63"), None, "bit registers start at 64");
        assert_eq!(output("output_double_register_48"), None);
        assert_eq!(output("actual_qdd"), None);
        assert_eq!(input("input_double_register_24"), Some(Double));
        assert_eq!(input("actual_q"), None, "an output is not an input");
        assert_eq!(input("input_int_register_x"), None);
    }

    /// What `ur_rtde` 1.6.5's `RTDEReceiveInterface` asks a 5.11 controller for (captured
    /// from its set-up package): a test server must serve every one or the client refuses.
    #[test]
    fn every_variable_ur_rtde_receives_is_served() {
        let asked = "timestamp,target_q,target_qd,target_qdd,target_current,target_moment,actual_q,actual_qd,\
            actual_current,joint_control_output,actual_TCP_pose,actual_TCP_speed,actual_TCP_force,target_TCP_pose,\
            target_TCP_speed,actual_digital_input_bits,joint_temperatures,actual_execution_time,robot_mode,joint_mode,\
            safety_mode,actual_tool_accelerometer,speed_scaling,target_speed_fraction,actual_momentum,actual_main_voltage,\
            actual_robot_voltage,actual_robot_current,actual_joint_voltage,actual_digital_output_bits,runtime_state,\
            standard_analog_input0,standard_analog_input1,standard_analog_output0,standard_analog_output1,\
            robot_status_bits,safety_status_bits,ft_raw_wrench,payload,payload_cog,payload_inertia,output_int_register_2,\
            output_int_register_12,output_int_register_13,output_int_register_14,output_int_register_15,\
            output_int_register_16,output_int_register_17,output_int_register_18,output_int_register_19,\
            output_double_register_12,output_double_register_13,output_double_register_14,output_double_register_15,\
            output_double_register_16,output_double_register_17,output_double_register_18,output_double_register_19";
        let missing: Vec<&str> = asked.split(',').map(str::trim).filter(|n| output(n).is_none()).collect();
        assert!(missing.is_empty(), "not in the catalogue: {missing:?}");
    }

    #[test]
    fn type_names_round_trip_and_sizes_match_the_guide() {
        for t in [Bool, Uint8, Uint32, Uint64, Int32, Double, Vector3d, Vector6d, Vector6Int32, Vector6Uint32] {
            assert_eq!(VarType::from_name(t.name()), Some(t));
        }
        assert_eq!(VarType::from_name("NOT_FOUND"), None);
        assert_eq!((Vector6d.size(), Vector6Int32.size(), Bool.size(), Uint64.size()), (48, 24, 1, 8));
    }
}
