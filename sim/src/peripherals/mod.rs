//! Emulated serial process devices, each on its own pseudo-terminal pair created in-process,
//! so the controller's serial drivers run unchanged against them: Modbus RTU slaves (a spray
//! valve controller, a gripper) and the structured-light projector/trigger controller's ASCII
//! line. Register maps and the line protocol are documented in `docs/peripherals.md`.
//!
//! Each device runs as a tokio task on the pty's master side; the driver opens the slave side
//! by its path (`/dev/pts/N`) exactly as it would open `/dev/ttyUSB0`.

pub mod gripper;
pub mod modbus_slave;
pub mod projector;
pub mod spray_valve;

use tokio_serial::{SerialPort, SerialStream};

/// One pty pair: the device's end and the path of the end the driver opens.
pub struct PtyLine {
    /// The emulated device reads and writes here (the pty master).
    pub device: SerialStream,
    /// Path of the pty slave, what the driver opens (`/dev/pts/N`).
    pub path: String,
    /// The slave end stays open for the emulator's lifetime, so the line does not hang up
    /// between the driver closing and reopening the port (a real cable stays plugged in too).
    pub keep_open: SerialStream,
}

/// Creates a pty pair (openpty via `tokio-serial`, raw mode).
pub fn pty_line() -> std::io::Result<PtyLine> {
    let (device, keep_open) = SerialStream::pair().map_err(std::io::Error::other)?;
    let path = keep_open
        .name()
        .ok_or_else(|| std::io::Error::other("pty slave has no path"))?;
    Ok(PtyLine {
        device,
        path,
        keep_open,
    })
}
