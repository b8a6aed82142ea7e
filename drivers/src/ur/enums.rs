//! Controller enumerations (reference §6), with the numbers RTDE sends and the names the
//! dashboard server prints.

macro_rules! ur_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty { $($var:ident = $num:expr => $text:literal),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
        pub enum $name {
            $($var,)*
            /// A number the reference does not list.
            Unknown($repr),
        }
        impl $name {
            pub fn from_raw(v: $repr) -> Self {
                match v { $($num => $name::$var,)* o => $name::Unknown(o) }
            }
            pub fn raw(self) -> $repr {
                match self { $($name::$var => $num,)* $name::Unknown(o) => o }
            }
            /// The dashboard server's spelling (`"RUNNING"`), `None` for unknown values.
            pub fn name(self) -> Option<&'static str> {
                match self { $($name::$var => Some($text),)* $name::Unknown(_) => None }
            }
            /// Parses the dashboard spelling.
            pub fn from_name(s: &str) -> Option<Self> {
                match s { $($text => Some($name::$var),)* _ => None }
            }
        }
        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                match self.name() { Some(n) => f.write_str(n), None => write!(f, "UNKNOWN({})", self.raw()) }
            }
        }
    };
}

ur_enum!(
    /// `robot_mode`.
    RobotMode: i32 {
        NoController = -1 => "NO_CONTROLLER",
        Disconnected = 0 => "DISCONNECTED",
        ConfirmSafety = 1 => "CONFIRM_SAFETY",
        Booting = 2 => "BOOTING",
        PowerOff = 3 => "POWER_OFF",
        PowerOn = 4 => "POWER_ON",
        Idle = 5 => "IDLE",
        Backdrive = 6 => "BACKDRIVE",
        Running = 7 => "RUNNING",
        UpdatingFirmware = 8 => "UPDATING_FIRMWARE",
    }
);

ur_enum!(
    /// `safety_mode` (and `safety_status`, same numbers).
    SafetyMode: i32 {
        Normal = 1 => "NORMAL",
        Reduced = 2 => "REDUCED",
        ProtectiveStop = 3 => "PROTECTIVE_STOP",
        Recovery = 4 => "RECOVERY",
        SafeguardStop = 5 => "SAFEGUARD_STOP",
        SystemEmergencyStop = 6 => "SYSTEM_EMERGENCY_STOP",
        RobotEmergencyStop = 7 => "ROBOT_EMERGENCY_STOP",
        Violation = 8 => "VIOLATION",
        Fault = 9 => "FAULT",
        ValidateJointId = 10 => "VALIDATE_JOINT_ID",
        UndefinedSafetyMode = 11 => "UNDEFINED_SAFETY_MODE",
        AutomaticModeSafeguardStop = 12 => "AUTOMATIC_MODE_SAFEGUARD_STOP",
        SystemThreePositionEnablingStop = 13 => "SYSTEM_THREE_POSITION_ENABLING_STOP",
        TpThreePositionEnablingStop = 14 => "TP_THREE_POSITION_ENABLING_STOP",
        ImmiEmergencyStop = 15 => "IMMI_EMERGENCY_STOP",
        ImmiSafeguardStop = 16 => "IMMI_SAFEGUARD_STOP",
        ProfisafeWaitingForParameters = 17 => "PROFISAFE_WAITING_FOR_PARAMETERS",
        ProfisafeAutomaticModeSafeguardStop = 18 => "PROFISAFE_AUTOMATIC_MODE_SAFEGUARD_STOP",
        ProfisafeSafeguardStop = 19 => "PROFISAFE_SAFEGUARD_STOP",
        ProfisafeEmergencyStop = 20 => "PROFISAFE_EMERGENCY_STOP",
        SafetyApiSafeguardStop = 22 => "SAFETY_API_SAFEGUARD_STOP",
    }
);

ur_enum!(
    /// `runtime_state` (program state). A protective stop shows as `Paused`.
    RuntimeState: u32 {
        Stopping = 0 => "STOPPING",
        Stopped = 1 => "STOPPED",
        Playing = 2 => "PLAYING",
        Pausing = 3 => "PAUSING",
        Paused = 4 => "PAUSED",
        Resuming = 5 => "RESUMING",
    }
);

/// `robot_status_bits`.
pub mod robot_status_bits {
    pub const POWER_ON: u32 = 1 << 0;
    pub const PROGRAM_RUNNING: u32 = 1 << 1;
    pub const TEACH_BUTTON_PRESSED: u32 = 1 << 2;
    pub const POWER_BUTTON_PRESSED: u32 = 1 << 3;
}

/// `safety_status_bits`.
pub mod safety_status_bits {
    pub const NORMAL: u32 = 1 << 0;
    pub const REDUCED: u32 = 1 << 1;
    pub const PROTECTIVE_STOP: u32 = 1 << 2;
    pub const RECOVERY: u32 = 1 << 3;
    pub const SAFEGUARD_STOP: u32 = 1 << 4;
    pub const SYSTEM_EMERGENCY_STOP: u32 = 1 << 5;
    pub const ROBOT_EMERGENCY_STOP: u32 = 1 << 6;
    pub const EMERGENCY_STOP: u32 = 1 << 7;
    pub const VIOLATION: u32 = 1 << 8;
    pub const FAULT: u32 = 1 << 9;
    pub const STOPPED_DUE_TO_SAFETY: u32 = 1 << 10;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_and_names() {
        assert_eq!(RobotMode::from_raw(7), RobotMode::Running);
        assert_eq!(RobotMode::from_raw(-1), RobotMode::NoController);
        assert_eq!(RobotMode::from_name("IDLE"), Some(RobotMode::Idle));
        assert_eq!(RobotMode::from_raw(42), RobotMode::Unknown(42));
        assert_eq!(RobotMode::Unknown(42).to_string(), "UNKNOWN(42)");
        assert_eq!(SafetyMode::from_raw(3), SafetyMode::ProtectiveStop);
        assert_eq!(SafetyMode::from_raw(22), SafetyMode::SafetyApiSafeguardStop);
        assert_eq!(SafetyMode::from_raw(21), SafetyMode::Unknown(21));
        assert_eq!(RuntimeState::from_raw(4), RuntimeState::Paused);
        for v in -1..=8 {
            let m = RobotMode::from_raw(v);
            assert_eq!(m.raw(), v);
            assert_eq!(RobotMode::from_name(m.name().unwrap()), Some(m));
        }
    }
}
