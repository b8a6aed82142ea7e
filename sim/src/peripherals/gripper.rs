//! Emulated electric parallel gripper (Modbus RTU, default unit 2). Register map (also in
//! `docs/peripherals.md`):
//!
//! | table | addr | access | meaning |
//! |---|---|---|---|
//! | coil | 0 | rw | enable: the fingers move only while enabled |
//! | holding | 0 | rw | target opening, 0.1 mm, 0..=850 |
//! | holding | 1 | rw | speed, mm/s, 1..=150 (default 50) |
//! | holding | 2 | rw | grip force, N, 10..=100 (default 40) |
//! | input | 0 | r | status: bit 0 enabled, bit 1 moving, bit 2 at target |
//! | input | 1 | r | actual opening, 0.1 mm |
//! | input | 2 | r | device type `0x4752` ("GR") |

use super::modbus_slave::{Exception, RegisterMap};
use std::time::Duration;

pub const COIL_ENABLE: u16 = 0;
pub const HOLDING_TARGET: u16 = 0;
pub const HOLDING_SPEED: u16 = 1;
pub const HOLDING_FORCE: u16 = 2;
pub const INPUT_STATUS: u16 = 0;
pub const INPUT_POSITION: u16 = 1;
pub const INPUT_DEVICE_TYPE: u16 = 2;
pub const STATUS_ENABLED: u16 = 1 << 0;
pub const STATUS_MOVING: u16 = 1 << 1;
pub const STATUS_AT_TARGET: u16 = 1 << 2;
pub const DEVICE_TYPE: u16 = 0x4752;
/// Stroke in 0.1 mm.
pub const MAX_OPENING: u16 = 850;

#[derive(Debug, Clone, PartialEq)]
pub struct Gripper {
    pub enabled: bool,
    /// 0.1 mm
    pub target: u16,
    /// mm/s
    pub speed: u16,
    /// N
    pub force: u16,
    /// Actual opening, mm.
    pub position_mm: f64,
}

impl Default for Gripper {
    fn default() -> Self {
        Gripper {
            enabled: false,
            target: 0,
            speed: 50,
            force: 40,
            position_mm: 0.0,
        }
    }
}

impl Gripper {
    fn target_mm(&self) -> f64 {
        self.target as f64 / 10.0
    }

    fn at_target(&self) -> bool {
        (self.position_mm - self.target_mm()).abs() < 1e-9
    }
}

impl RegisterMap for Gripper {
    fn advance(&mut self, dt: Duration) {
        if !self.enabled {
            return;
        }
        let step = self.speed as f64 * dt.as_secs_f64();
        let t = self.target_mm();
        self.position_mm = if self.position_mm < t {
            (self.position_mm + step).min(t)
        } else {
            (self.position_mm - step).max(t)
        };
    }

    fn read_coil(&self, addr: u16) -> Result<bool, Exception> {
        match addr {
            COIL_ENABLE => Ok(self.enabled),
            _ => Err(Exception::IllegalDataAddress),
        }
    }

    fn write_coil(&mut self, addr: u16, value: bool) -> Result<(), Exception> {
        match addr {
            COIL_ENABLE => {
                self.enabled = value;
                Ok(())
            }
            _ => Err(Exception::IllegalDataAddress),
        }
    }

    fn read_holding(&self, addr: u16) -> Result<u16, Exception> {
        match addr {
            HOLDING_TARGET => Ok(self.target),
            HOLDING_SPEED => Ok(self.speed),
            HOLDING_FORCE => Ok(self.force),
            _ => Err(Exception::IllegalDataAddress),
        }
    }

    fn write_holding(&mut self, addr: u16, value: u16) -> Result<(), Exception> {
        let (slot, range) = match addr {
            HOLDING_TARGET => (&mut self.target, 0..=MAX_OPENING),
            HOLDING_SPEED => (&mut self.speed, 1..=150),
            HOLDING_FORCE => (&mut self.force, 10..=100),
            _ => return Err(Exception::IllegalDataAddress),
        };
        if !range.contains(&value) {
            return Err(Exception::IllegalDataValue);
        }
        *slot = value;
        Ok(())
    }

    fn read_input(&self, addr: u16) -> Result<u16, Exception> {
        match addr {
            INPUT_STATUS => {
                let mut status = 0;
                if self.enabled {
                    status |= STATUS_ENABLED;
                }
                if self.enabled && !self.at_target() {
                    status |= STATUS_MOVING;
                }
                if self.at_target() {
                    status |= STATUS_AT_TARGET;
                }
                Ok(status)
            }
            INPUT_POSITION => Ok((self.position_mm * 10.0).round() as u16),
            INPUT_DEVICE_TYPE => Ok(DEVICE_TYPE),
            _ => Err(Exception::IllegalDataAddress),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_towards_the_target_at_its_speed_only_when_enabled() {
        let mut g = Gripper::default();
        g.write_holding(HOLDING_TARGET, 300).unwrap();
        g.write_holding(HOLDING_SPEED, 20).unwrap();
        g.advance(Duration::from_secs(1));
        assert_eq!(g.read_input(INPUT_POSITION), Ok(0), "disabled: no motion");
        g.write_coil(COIL_ENABLE, true).unwrap();
        g.advance(Duration::from_millis(500));
        assert_eq!(g.read_input(INPUT_POSITION), Ok(100)); // 20 mm/s × 0.5 s = 10 mm
        assert_eq!(
            g.read_input(INPUT_STATUS),
            Ok(STATUS_ENABLED | STATUS_MOVING)
        );
        g.advance(Duration::from_secs(5));
        assert_eq!(g.read_input(INPUT_POSITION), Ok(300), "stops at the target");
        assert_eq!(
            g.read_input(INPUT_STATUS),
            Ok(STATUS_ENABLED | STATUS_AT_TARGET)
        );
        g.write_holding(HOLDING_TARGET, 250).unwrap();
        g.advance(Duration::from_millis(100));
        assert_eq!(g.read_input(INPUT_POSITION), Ok(280), "closing too");
        assert_eq!(
            g.write_holding(HOLDING_SPEED, 0),
            Err(Exception::IllegalDataValue)
        );
        assert_eq!(
            g.write_holding(HOLDING_FORCE, 101),
            Err(Exception::IllegalDataValue)
        );
        assert_eq!(g.read_holding(3), Err(Exception::IllegalDataAddress));
    }
}
