//! `[[peripherals]]` entries of `cell.toml` (DESIGN §4):
//!
//! ```toml
//! [[peripherals]]
//! name = "spray_valve"
//! kind = "modbus_rtu"
//! port = "/dev/ttyUSB0"
//! baud = 115200
//! unit = 1
//! # timeout = 0.2   # seconds, optional
//! ```

use super::modbus::{open_serial, ModbusError, ModbusRtu};
use std::time::Duration;

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PeripheralConfig {
    pub name: String,
    pub kind: PeripheralKind,
    pub port: String,
    pub baud: u32,
    /// Modbus unit (slave) id, 1..=247.
    pub unit: u8,
    /// Reply timeout in seconds (default 0.2).
    #[serde(default = "default_timeout")]
    pub timeout: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PeripheralKind {
    ModbusRtu,
}

fn default_timeout() -> f64 {
    0.2
}

impl PeripheralConfig {
    /// Checks the values; the error names the peripheral and the field.
    pub fn validate(&self) -> Result<(), String> {
        let n = &self.name;
        if n.is_empty() {
            return Err("peripheral: `name` is empty".into());
        }
        if self.port.is_empty() {
            return Err(format!("peripheral {n:?}: `port` is empty"));
        }
        if !(1..=247).contains(&self.unit) {
            return Err(format!(
                "peripheral {n:?}: `unit` must be 1..=247, got {}",
                self.unit
            ));
        }
        if self.baud == 0 {
            return Err(format!("peripheral {n:?}: `baud` must be > 0"));
        }
        if !(self.timeout.is_finite() && self.timeout > 0.0) {
            return Err(format!(
                "peripheral {n:?}: `timeout` must be > 0 s, got {}",
                self.timeout
            ));
        }
        Ok(())
    }

    /// The entry as `cell.toml` declares it (`cell_types::cell::Peripheral`), with the default
    /// timeout; `kind` must be `modbus_rtu`.
    pub fn from_description(p: &cell_types::cell::Peripheral) -> Result<Self, String> {
        let kind = match p.kind.as_str() {
            "modbus_rtu" => PeripheralKind::ModbusRtu,
            other => {
                return Err(format!(
                    "peripheral {:?}: `kind` {other:?} is not supported (expected \"modbus_rtu\")",
                    p.name
                ))
            }
        };
        let c = PeripheralConfig {
            name: p.name.clone(),
            kind,
            port: p.port.clone(),
            baud: p.baud,
            unit: p.unit,
            timeout: default_timeout(),
        };
        c.validate()?;
        Ok(c)
    }

    /// Opens the line.
    pub fn open(&self) -> Result<ModbusRtu<tokio_serial::SerialStream>, ModbusError> {
        self.validate().map_err(ModbusError::InvalidRequest)?;
        open_serial(&self.port, self.baud, Duration::from_secs_f64(self.timeout))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_design_example_and_rejects_bad_values() {
        let p: PeripheralConfig = serde_json::from_str(
            r#"{"name":"spray_valve","kind":"modbus_rtu","port":"/dev/ttyUSB0","baud":115200,"unit":1}"#,
        )
        .unwrap();
        assert_eq!(p.kind, PeripheralKind::ModbusRtu);
        assert_eq!(p.timeout, 0.2);
        p.validate().unwrap();
        let mut q = p.clone();
        q.unit = 0;
        assert!(q.validate().unwrap_err().contains("unit"));
        let bad = serde_json::from_str::<PeripheralConfig>(
            r#"{"name":"x","kind":"canbus","port":"p","baud":1,"unit":1}"#,
        );
        assert!(bad.is_err());
        let mut q = p;
        q.port = "/dev/does-not-exist".into();
        assert!(q.open().is_err());
    }
}
