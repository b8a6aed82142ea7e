//! Emulated spray-valve controller (Modbus RTU, default unit 1). Register map (also in
//! `docs/peripherals.md`):
//!
//! | table | addr | access | meaning |
//! |---|---|---|---|
//! | coil | 0 | rw | valve open (1) / closed (0) |
//! | holding | 0 | rw | flow setpoint, ml/min, 0..=5000 |
//! | holding | 1 | rw | flow ramp, ml/min per second, 1..=60000 (default 20000) |
//! | input | 0 | r | status: bit 0 open, bit 1 flow at setpoint |
//! | input | 1 | r | actual flow, ml/min (ramps towards the setpoint while open, to 0 when closed) |
//! | input | 2 | r | open cycles since power-up (wraps at 65536) |
//! | input | 3 | r | device type `0x5356` ("SV") |

use super::modbus_slave::{Exception, RegisterMap};
use std::time::Duration;

pub const COIL_OPEN: u16 = 0;
pub const HOLDING_FLOW_SETPOINT: u16 = 0;
pub const HOLDING_FLOW_RAMP: u16 = 1;
pub const INPUT_STATUS: u16 = 0;
pub const INPUT_FLOW: u16 = 1;
pub const INPUT_CYCLES: u16 = 2;
pub const INPUT_DEVICE_TYPE: u16 = 3;
pub const STATUS_OPEN: u16 = 1 << 0;
pub const STATUS_AT_SETPOINT: u16 = 1 << 1;
pub const DEVICE_TYPE: u16 = 0x5356;
pub const MAX_FLOW: u16 = 5000;

#[derive(Debug, Clone, PartialEq)]
pub struct SprayValve {
    pub open: bool,
    /// ml/min
    pub setpoint: u16,
    /// ml/min per second
    pub ramp: u16,
    /// ml/min
    pub flow: f64,
    pub cycles: u16,
}

impl Default for SprayValve {
    fn default() -> Self {
        SprayValve {
            open: false,
            setpoint: 0,
            ramp: 20000,
            flow: 0.0,
            cycles: 0,
        }
    }
}

impl RegisterMap for SprayValve {
    fn advance(&mut self, dt: Duration) {
        let target = if self.open { self.setpoint as f64 } else { 0.0 };
        let step = self.ramp as f64 * dt.as_secs_f64();
        self.flow = if self.flow < target {
            (self.flow + step).min(target)
        } else {
            (self.flow - step).max(target)
        };
    }

    fn read_coil(&self, addr: u16) -> Result<bool, Exception> {
        match addr {
            COIL_OPEN => Ok(self.open),
            _ => Err(Exception::IllegalDataAddress),
        }
    }

    fn write_coil(&mut self, addr: u16, value: bool) -> Result<(), Exception> {
        match addr {
            COIL_OPEN => {
                if value && !self.open {
                    self.cycles = self.cycles.wrapping_add(1);
                }
                self.open = value;
                Ok(())
            }
            _ => Err(Exception::IllegalDataAddress),
        }
    }

    fn read_holding(&self, addr: u16) -> Result<u16, Exception> {
        match addr {
            HOLDING_FLOW_SETPOINT => Ok(self.setpoint),
            HOLDING_FLOW_RAMP => Ok(self.ramp),
            _ => Err(Exception::IllegalDataAddress),
        }
    }

    fn write_holding(&mut self, addr: u16, value: u16) -> Result<(), Exception> {
        match addr {
            HOLDING_FLOW_SETPOINT if value <= MAX_FLOW => self.setpoint = value,
            HOLDING_FLOW_RAMP if (1..=60000).contains(&value) => self.ramp = value,
            HOLDING_FLOW_SETPOINT | HOLDING_FLOW_RAMP => return Err(Exception::IllegalDataValue),
            _ => return Err(Exception::IllegalDataAddress),
        }
        Ok(())
    }

    fn read_input(&self, addr: u16) -> Result<u16, Exception> {
        let target = if self.open { self.setpoint as f64 } else { 0.0 };
        match addr {
            INPUT_STATUS => {
                let mut status = 0;
                if self.open {
                    status |= STATUS_OPEN;
                }
                if (self.flow - target).abs() < 0.5 {
                    status |= STATUS_AT_SETPOINT;
                }
                Ok(status)
            }
            INPUT_FLOW => Ok(self.flow.round() as u16),
            INPUT_CYCLES => Ok(self.cycles),
            INPUT_DEVICE_TYPE => Ok(DEVICE_TYPE),
            _ => Err(Exception::IllegalDataAddress),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flow_ramps_while_open_and_falls_when_closed() {
        let mut v = SprayValve::default();
        v.write_holding(HOLDING_FLOW_SETPOINT, 3000).unwrap();
        v.write_holding(HOLDING_FLOW_RAMP, 10000).unwrap();
        v.advance(Duration::from_secs(1));
        assert_eq!(v.read_input(INPUT_FLOW), Ok(0), "closed: no flow");
        v.write_coil(COIL_OPEN, true).unwrap();
        v.write_coil(COIL_OPEN, true).unwrap();
        assert_eq!(v.read_input(INPUT_CYCLES), Ok(1), "one opening, not two");
        v.advance(Duration::from_millis(100));
        assert_eq!(v.read_input(INPUT_FLOW), Ok(1000));
        assert_eq!(v.read_input(INPUT_STATUS), Ok(STATUS_OPEN));
        v.advance(Duration::from_secs(1));
        assert_eq!(v.read_input(INPUT_FLOW), Ok(3000));
        assert_eq!(
            v.read_input(INPUT_STATUS),
            Ok(STATUS_OPEN | STATUS_AT_SETPOINT)
        );
        v.write_coil(COIL_OPEN, false).unwrap();
        v.advance(Duration::from_millis(250));
        assert_eq!(v.read_input(INPUT_FLOW), Ok(500));
        assert_eq!(
            v.write_holding(HOLDING_FLOW_SETPOINT, 5001),
            Err(Exception::IllegalDataValue)
        );
        assert_eq!(v.read_input(4), Err(Exception::IllegalDataAddress));
    }
}
