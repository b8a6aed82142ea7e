//! A Modbus RTU slave (server) on a pty: frames requests, checks the CRC and the unit id,
//! answers from a [`RegisterMap`], and lets a test inject faults (corrupted reply CRC, a
//! silent device, the line going away).
//!
//! As on a real RS-485 line, a request with a bad CRC or for another unit gets no reply at
//! all, and an incomplete frame is discarded after an inter-frame gap of silence.

use super::pty_line;
use drivers::serial::modbus::{crc16, push_crc};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::task::JoinHandle;

/// Modbus exception codes a device answers with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Exception {
    IllegalFunction = 1,
    IllegalDataAddress = 2,
    IllegalDataValue = 3,
}

/// A device's data model. Unknown addresses answer [`Exception::IllegalDataAddress`], values
/// out of range [`Exception::IllegalDataValue`].
pub trait RegisterMap: Send + 'static {
    /// Lets the device's behaviour run for `dt` (motion, ramps); called before each request.
    fn advance(&mut self, dt: Duration);
    fn read_coil(&self, addr: u16) -> Result<bool, Exception>;
    fn write_coil(&mut self, addr: u16, value: bool) -> Result<(), Exception>;
    fn read_holding(&self, addr: u16) -> Result<u16, Exception>;
    fn write_holding(&mut self, addr: u16, value: u16) -> Result<(), Exception>;
    fn read_input(&self, addr: u16) -> Result<u16, Exception>;
}

/// Faults a test switches on while the device runs.
#[derive(Debug, Default)]
pub struct Faults {
    corrupt_replies: AtomicU32,
    silent: AtomicBool,
    replies: AtomicU64,
}

/// Silence after which a partial frame is dropped (RTU's t3.5, generously: a pty has no baud
/// timing and a loaded machine delivers bytes late).
const FRAME_GAP: Duration = Duration::from_millis(50);

/// A running emulated Modbus RTU device on its own pty.
pub struct ModbusDevice<M: RegisterMap> {
    map: Arc<Mutex<M>>,
    faults: Arc<Faults>,
    path: String,
    unit: u8,
    task: JoinHandle<()>,
}

impl<M: RegisterMap> ModbusDevice<M> {
    /// Creates the pty and starts serving `map` as unit `unit`; call inside a tokio runtime.
    pub fn spawn(unit: u8, map: M) -> std::io::Result<Self> {
        let line = pty_line()?;
        let map = Arc::new(Mutex::new(map));
        let faults = Arc::new(Faults::default());
        let path = line.path.clone();
        let task = tokio::spawn(serve(line, unit, map.clone(), faults.clone()));
        Ok(ModbusDevice {
            map,
            faults,
            path,
            unit,
            task,
        })
    }

    /// The port the driver opens.
    pub fn path(&self) -> &str {
        &self.path
    }

    pub fn unit(&self) -> u8 {
        self.unit
    }

    /// The device's state (ground truth for tests).
    pub fn state(&self) -> MutexGuard<'_, M> {
        self.map.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The next `n` replies go out with a wrong CRC.
    pub fn corrupt_next_replies(&self, n: u32) {
        self.faults.corrupt_replies.store(n, Ordering::SeqCst);
    }

    /// A silent device (powered off, cable still there): requests are read and dropped.
    pub fn set_silent(&self, silent: bool) {
        self.faults.silent.store(silent, Ordering::SeqCst);
    }

    /// Number of replies sent so far.
    pub fn replies(&self) -> u64 {
        self.faults.replies.load(Ordering::SeqCst)
    }

    /// Stops the device and closes its end of the line.
    pub fn shutdown(self) {
        self.task.abort();
    }
}

impl<M: RegisterMap> Drop for ModbusDevice<M> {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Length of a complete request frame starting at `buf`, when the function tells it; `None`
/// until enough bytes are there, `Some(None)` for a function whose length is unknown.
fn request_len(buf: &[u8]) -> Option<Option<usize>> {
    if buf.len() < 2 {
        return None;
    }
    match buf[1] {
        0x01..=0x06 => Some(Some(8)),
        0x0F | 0x10 => {
            if buf.len() < 7 {
                None
            } else {
                Some(Some(9 + buf[6] as usize))
            }
        }
        _ => Some(None),
    }
}

async fn serve<M: RegisterMap>(
    line: super::PtyLine,
    unit: u8,
    map: Arc<Mutex<M>>,
    faults: Arc<Faults>,
) {
    let super::PtyLine {
        device: mut stream,
        keep_open: _keep_open,
        ..
    } = line;
    let mut last = Instant::now();
    let mut have: Vec<u8> = Vec::new();
    let mut buf = [0u8; 512];
    loop {
        let read = if have.is_empty() {
            Ok(stream.read(&mut buf).await)
        } else {
            tokio::time::timeout(FRAME_GAP, stream.read(&mut buf)).await
        };
        match read {
            Ok(Ok(0)) | Ok(Err(_)) => {
                // No driver has the port open (EIO on a pty master): wait for one.
                tokio::time::sleep(Duration::from_millis(5)).await;
                continue;
            }
            Ok(Ok(n)) => have.extend_from_slice(&buf[..n]),
            Err(_) => {
                // Inter-frame gap: a frame of unknown length ends here, anything else is junk.
                if matches!(request_len(&have), Some(None)) {
                    let frame = std::mem::take(&mut have);
                    handle(&frame, unit, &map, &faults, &mut last, &mut stream).await;
                }
                have.clear();
                continue;
            }
        }
        while let Some(Some(len)) = request_len(&have) {
            if have.len() < len {
                break;
            }
            let frame: Vec<u8> = have.drain(..len).collect();
            handle(&frame, unit, &map, &faults, &mut last, &mut stream).await;
        }
    }
}

async fn handle<M: RegisterMap>(
    frame: &[u8],
    unit: u8,
    map: &Arc<Mutex<M>>,
    faults: &Faults,
    last: &mut Instant,
    stream: &mut tokio_serial::SerialStream,
) {
    let n = frame.len();
    if n < 4 || crc16(&frame[..n - 2]) != u16::from_le_bytes([frame[n - 2], frame[n - 1]]) {
        return;
    }
    if faults.silent.load(Ordering::SeqCst) || (frame[0] != unit && frame[0] != 0) {
        return;
    }
    let reply = {
        let mut m = map.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        m.advance(now - *last);
        *last = now;
        execute(&mut *m, &frame[..n - 2])
    };
    if frame[0] == 0 {
        return; // broadcast: executed, never answered
    }
    let mut r = vec![unit];
    match reply {
        Ok(pdu) => r.extend_from_slice(&pdu),
        Err(e) => r.extend_from_slice(&[frame[1] | 0x80, e as u8]),
    }
    push_crc(&mut r);
    if faults
        .corrupt_replies
        .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |c| c.checked_sub(1))
        .is_ok()
    {
        let l = r.len();
        r[l - 1] ^= 0xA5;
    }
    if stream.write_all(&r).await.is_ok() {
        let _ = stream.flush().await;
        faults.replies.fetch_add(1, Ordering::SeqCst);
    }
}

/// Executes one request (unit, function, data; CRC stripped); returns the reply PDU.
fn execute<M: RegisterMap>(m: &mut M, req: &[u8]) -> Result<Vec<u8>, Exception> {
    let f = req[1];
    let word = |i: usize| -> Result<u16, Exception> {
        req.get(i..i + 2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .ok_or(Exception::IllegalDataValue)
    };
    match f {
        0x01 | 0x03 | 0x04 => {
            let (addr, count) = (word(2)?, word(4)?);
            let max = if f == 0x01 { 2000 } else { 125 };
            if count == 0 || count > max {
                return Err(Exception::IllegalDataValue);
            }
            let addrs =
                (0..count).map(|i| addr.checked_add(i).ok_or(Exception::IllegalDataAddress));
            let mut r = vec![f];
            if f == 0x01 {
                let mut bytes = vec![0u8; (count as usize).div_ceil(8)];
                for (i, a) in addrs.enumerate() {
                    if m.read_coil(a?)? {
                        bytes[i / 8] |= 1 << (i % 8);
                    }
                }
                r.push(bytes.len() as u8);
                r.extend(bytes);
            } else {
                r.push((2 * count) as u8);
                for a in addrs {
                    let v = if f == 0x03 {
                        m.read_holding(a?)?
                    } else {
                        m.read_input(a?)?
                    };
                    r.extend_from_slice(&v.to_be_bytes());
                }
            }
            Ok(r)
        }
        0x05 => {
            let value = match word(4)? {
                0xFF00 => true,
                0x0000 => false,
                _ => return Err(Exception::IllegalDataValue),
            };
            m.write_coil(word(2)?, value)?;
            Ok(req[1..6].to_vec())
        }
        0x06 => {
            m.write_holding(word(2)?, word(4)?)?;
            Ok(req[1..6].to_vec())
        }
        0x10 => {
            let (addr, count) = (word(2)?, word(4)?);
            if count == 0 || count > 123 || req.len() != 7 + 2 * count as usize {
                return Err(Exception::IllegalDataValue);
            }
            // Every address must exist before anything is written, so a request that runs
            // off the map changes nothing (a value out of range still stops it part-way, as
            // on most real devices).
            for i in 0..count {
                let a = addr.checked_add(i).ok_or(Exception::IllegalDataAddress)?;
                m.read_holding(a)?;
            }
            for i in 0..count {
                m.write_holding(addr + i, word(7 + 2 * i as usize)?)?;
            }
            Ok(req[1..6].to_vec())
        }
        _ => Err(Exception::IllegalFunction),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::peripherals::spray_valve::SprayValve;

    #[test]
    fn request_framing_and_reply_pdus() {
        assert_eq!(request_len(&[1]), None);
        assert_eq!(request_len(&[1, 3]), Some(Some(8)));
        assert_eq!(request_len(&[1, 0x10, 0, 0, 0, 2]), None);
        assert_eq!(request_len(&[1, 0x10, 0, 0, 0, 2, 4]), Some(Some(13)));
        assert_eq!(request_len(&[1, 0x2B]), Some(None));
        let mut v = SprayValve::default();
        // 0x10 at 0, two registers: echo of address and count
        let req = [1, 0x10, 0, 0, 0, 2, 4, 0x03, 0xE8, 0x27, 0x10];
        assert_eq!(execute(&mut v, &req), Ok(vec![0x10, 0, 0, 0, 2]));
        assert_eq!((v.setpoint, v.ramp), (1000, 10000));
        // running off the map writes nothing
        let req = [1, 0x10, 0, 1, 0, 2, 4, 0, 5, 0, 6];
        assert_eq!(execute(&mut v, &req), Err(Exception::IllegalDataAddress));
        assert_eq!(v.ramp, 10000);
        // 0x03: byte count then big-endian words
        assert_eq!(
            execute(&mut v, &[1, 3, 0, 0, 0, 2]),
            Ok(vec![3, 4, 0x03, 0xE8, 0x27, 0x10])
        );
        // 0x05 with a value other than FF00/0000 is illegal
        assert_eq!(
            execute(&mut v, &[1, 5, 0, 0, 0x12, 0x34]),
            Err(Exception::IllegalDataValue)
        );
        // 0x01: coils packed LSB first
        execute(&mut v, &[1, 5, 0, 0, 0xFF, 0]).unwrap();
        assert_eq!(execute(&mut v, &[1, 1, 0, 0, 0, 1]), Ok(vec![1, 1, 1]));
        assert_eq!(
            execute(&mut v, &[1, 0x2B, 0]),
            Err(Exception::IllegalFunction)
        );
        assert_eq!(
            execute(&mut v, &[1, 3, 0xFF, 0xFF, 0, 2]),
            Err(Exception::IllegalDataAddress)
        );
    }
}
