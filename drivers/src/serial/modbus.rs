//! Modbus RTU master over any byte stream (a serial port, a pty, an in-memory duplex):
//! framing `unit, function, data, CRC-16/MODBUS (low byte first)`, functions 0x01 read coils,
//! 0x03 read holding registers, 0x04 read input registers, 0x05 write single coil, 0x06 write
//! single register, 0x10 write multiple registers; timeouts, CRC errors and exception replies
//! are distinct errors.
//!
//! Why not `tokio-modbus` (evaluated for this, with its `rtu` feature): its RTU codec treats
//! a reply with a wrong CRC as line noise, drops bytes to resynchronise and keeps waiting, so
//! a corrupted reply surfaces as nothing at all (or, with a caller's timeout, as a timeout),
//! never as a CRC error; it also has no reply timeout of its own. Integrators need "CRC error
//! from unit 2" and "unit 2 did not answer within 200 ms" as different diagnoses (noise on the
//! RS-485 pair vs. a device that is off or mis-addressed), so the framing stays here: it is
//! small, and its byte layout is tested against the specification's reference frames.

use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// CRC-16/MODBUS (poly 0xA001 reflected, init 0xFFFF).
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in data {
        crc ^= b as u16;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// Appends the CRC (low byte first).
pub fn push_crc(frame: &mut Vec<u8>) {
    let c = crc16(frame);
    frame.extend_from_slice(&c.to_le_bytes());
}

#[derive(Debug, thiserror::Error)]
pub enum ModbusError {
    #[error("modbus unit {unit}: no reply to function 0x{function:02x} within {timeout:?}")]
    Timeout {
        unit: u8,
        function: u8,
        timeout: Duration,
    },
    #[error("modbus unit {unit}: CRC error in reply (computed 0x{computed:04x}, received 0x{received:04x})")]
    Crc {
        unit: u8,
        computed: u16,
        received: u16,
    },
    #[error("modbus unit {unit}: exception {code} ({}) for function 0x{function:02x}", exception_name(*.code))]
    Exception { unit: u8, function: u8, code: u8 },
    #[error("modbus: reply from unit {got}, expected {expected}")]
    WrongUnit { expected: u8, got: u8 },
    #[error("modbus unit {unit}: reply function 0x{got:02x}, expected 0x{expected:02x}")]
    WrongFunction { unit: u8, expected: u8, got: u8 },
    #[error("modbus unit {unit}: malformed reply: {what}")]
    Malformed { unit: u8, what: String },
    #[error("modbus: invalid request: {0}")]
    InvalidRequest(String),
    #[error("modbus i/o: {0}")]
    Io(#[from] std::io::Error),
}

pub fn exception_name(code: u8) -> &'static str {
    match code {
        1 => "illegal function",
        2 => "illegal data address",
        3 => "illegal data value",
        4 => "server device failure",
        5 => "acknowledge",
        6 => "server device busy",
        8 => "memory parity error",
        10 => "gateway path unavailable",
        11 => "gateway target failed to respond",
        _ => "unknown exception",
    }
}

/// A Modbus RTU master on one line.
pub struct ModbusRtu<S> {
    stream: S,
    pub timeout: Duration,
}

impl<S: AsyncRead + AsyncWrite + Unpin> ModbusRtu<S> {
    pub fn new(stream: S, timeout: Duration) -> Self {
        ModbusRtu { stream, timeout }
    }

    pub fn into_inner(self) -> S {
        self.stream
    }

    async fn transact(
        &mut self,
        unit: u8,
        function: u8,
        data: &[u8],
    ) -> Result<Vec<u8>, ModbusError> {
        let mut frame = Vec::with_capacity(data.len() + 4);
        frame.push(unit);
        frame.push(function);
        frame.extend_from_slice(data);
        push_crc(&mut frame);
        self.discard_stale().await;
        self.stream.write_all(&frame).await?;
        self.stream.flush().await?;
        let timeout = self.timeout;
        tokio::time::timeout(timeout, self.read_reply(unit, function))
            .await
            .map_err(|_| ModbusError::Timeout {
                unit,
                function,
                timeout,
            })?
    }

    /// Drops bytes already waiting on the line (a reply that came after its timeout, the rest
    /// of a corrupted frame), so they cannot be taken for the reply to the next request.
    async fn discard_stale(&mut self) {
        let mut junk = [0u8; 256];
        // `timeout` polls the read once before looking at the (zero) deadline: this takes
        // only what is already there and never waits.
        while let Ok(Ok(n)) =
            tokio::time::timeout(Duration::ZERO, self.stream.read(&mut junk)).await
        {
            if n == 0 {
                break;
            }
        }
    }

    async fn read_reply(&mut self, unit: u8, function: u8) -> Result<Vec<u8>, ModbusError> {
        let mut head = [0u8; 2];
        self.stream.read_exact(&mut head).await?;
        let mut frame = head.to_vec();
        let body_len = if head[1] & 0x80 != 0 {
            1
        } else {
            match head[1] {
                0x01..=0x04 => {
                    let mut n = [0u8; 1];
                    self.stream.read_exact(&mut n).await?;
                    frame.push(n[0]);
                    n[0] as usize
                }
                0x05 | 0x06 | 0x10 => 4,
                f => {
                    return Err(ModbusError::WrongFunction {
                        unit,
                        expected: function,
                        got: f,
                    })
                }
            }
        };
        let start = frame.len();
        frame.resize(start + body_len + 2, 0);
        self.stream.read_exact(&mut frame[start..]).await?;
        let n = frame.len();
        let computed = crc16(&frame[..n - 2]);
        let received = u16::from_le_bytes([frame[n - 2], frame[n - 1]]);
        if computed != received {
            return Err(ModbusError::Crc {
                unit,
                computed,
                received,
            });
        }
        if frame[0] != unit {
            return Err(ModbusError::WrongUnit {
                expected: unit,
                got: frame[0],
            });
        }
        if frame[1] == function | 0x80 {
            return Err(ModbusError::Exception {
                unit,
                function,
                code: frame[2],
            });
        }
        if frame[1] != function {
            return Err(ModbusError::WrongFunction {
                unit,
                expected: function,
                got: frame[1],
            });
        }
        frame.truncate(n - 2);
        Ok(frame.split_off(2))
    }

    async fn read_words(
        &mut self,
        unit: u8,
        f: u8,
        addr: u16,
        count: u16,
    ) -> Result<Vec<u16>, ModbusError> {
        if !(1..=125).contains(&count) {
            return Err(ModbusError::InvalidRequest(format!(
                "register count must be 1..=125, got {count}"
            )));
        }
        let mut d = addr.to_be_bytes().to_vec();
        d.extend_from_slice(&count.to_be_bytes());
        let r = self.transact(unit, f, &d).await?;
        if r.len() != 1 + 2 * count as usize || r[0] as usize != 2 * count as usize {
            return Err(ModbusError::Malformed {
                unit,
                what: format!(
                    "{} data bytes for {count} registers",
                    r.len().saturating_sub(1)
                ),
            });
        }
        Ok(r[1..]
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect())
    }

    /// 0x03
    pub async fn read_holding_registers(
        &mut self,
        unit: u8,
        addr: u16,
        count: u16,
    ) -> Result<Vec<u16>, ModbusError> {
        self.read_words(unit, 0x03, addr, count).await
    }

    /// 0x04
    pub async fn read_input_registers(
        &mut self,
        unit: u8,
        addr: u16,
        count: u16,
    ) -> Result<Vec<u16>, ModbusError> {
        self.read_words(unit, 0x04, addr, count).await
    }

    /// 0x01
    pub async fn read_coils(
        &mut self,
        unit: u8,
        addr: u16,
        count: u16,
    ) -> Result<Vec<bool>, ModbusError> {
        if !(1..=2000).contains(&count) {
            return Err(ModbusError::InvalidRequest(format!(
                "coil count must be 1..=2000, got {count}"
            )));
        }
        let mut d = addr.to_be_bytes().to_vec();
        d.extend_from_slice(&count.to_be_bytes());
        let r = self.transact(unit, 0x01, &d).await?;
        let nbytes = (count as usize).div_ceil(8);
        if r.len() != 1 + nbytes || r[0] as usize != nbytes {
            return Err(ModbusError::Malformed {
                unit,
                what: format!("{} data bytes for {count} coils", r.len().saturating_sub(1)),
            });
        }
        Ok((0..count as usize)
            .map(|i| r[1 + i / 8] & (1 << (i % 8)) != 0)
            .collect())
    }

    async fn write_echo(&mut self, unit: u8, f: u8, d: &[u8]) -> Result<(), ModbusError> {
        let r = self.transact(unit, f, d).await?;
        if r != d[..4] {
            return Err(ModbusError::Malformed {
                unit,
                what: format!(
                    "write reply {r:02x?} does not echo the request {:02x?}",
                    &d[..4]
                ),
            });
        }
        Ok(())
    }

    /// 0x05
    pub async fn write_single_coil(
        &mut self,
        unit: u8,
        addr: u16,
        value: bool,
    ) -> Result<(), ModbusError> {
        let mut d = addr.to_be_bytes().to_vec();
        d.extend_from_slice(if value { &[0xFF, 0x00] } else { &[0x00, 0x00] });
        self.write_echo(unit, 0x05, &d).await
    }

    /// 0x06
    pub async fn write_single_register(
        &mut self,
        unit: u8,
        addr: u16,
        value: u16,
    ) -> Result<(), ModbusError> {
        let mut d = addr.to_be_bytes().to_vec();
        d.extend_from_slice(&value.to_be_bytes());
        self.write_echo(unit, 0x06, &d).await
    }

    /// 0x10
    pub async fn write_multiple_registers(
        &mut self,
        unit: u8,
        addr: u16,
        values: &[u16],
    ) -> Result<(), ModbusError> {
        if values.is_empty() || values.len() > 123 {
            return Err(ModbusError::InvalidRequest(format!(
                "register count must be 1..=123, got {}",
                values.len()
            )));
        }
        let mut d = addr.to_be_bytes().to_vec();
        d.extend_from_slice(&(values.len() as u16).to_be_bytes());
        d.push((values.len() * 2) as u8);
        for v in values {
            d.extend_from_slice(&v.to_be_bytes());
        }
        self.write_echo(unit, 0x10, &d).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_reference_values() {
        // the classic example: 01 03 00 00 00 0A → CRC C5 CD (low byte first)
        let mut f = vec![0x01, 0x03, 0x00, 0x00, 0x00, 0x0A];
        push_crc(&mut f);
        assert_eq!(&f[6..], &[0xC5, 0xCD]);
        // CRC-16/MODBUS check value of "123456789" is 0x4B37
        assert_eq!(crc16(b"123456789"), 0x4B37);
    }

    /// A small device on the other end of a duplex: holding registers and coils.
    async fn device(mut s: tokio::io::DuplexStream, unit: u8, corrupt: bool, silent: bool) {
        let mut regs = [0u16; 64];
        let mut coils = [false; 64];
        let mut buf = vec![0u8; 256];
        loop {
            let Ok(n) = s.read(&mut buf).await else {
                return;
            };
            if n == 0 {
                return;
            }
            let req = &buf[..n];
            if silent || req[0] != unit {
                continue;
            }
            let addr = u16::from_be_bytes([req[2], req[3]]) as usize;
            let x = u16::from_be_bytes([req[4], req[5]]);
            let mut r = vec![unit, req[1]];
            match req[1] {
                0x03 => {
                    if addr + x as usize > regs.len() {
                        r = vec![unit, 0x83, 2];
                    } else {
                        r.push((2 * x) as u8);
                        for v in &regs[addr..addr + x as usize] {
                            r.extend_from_slice(&v.to_be_bytes());
                        }
                    }
                }
                0x01 => {
                    let nb = (x as usize).div_ceil(8);
                    r.push(nb as u8);
                    let mut bytes = vec![0u8; nb];
                    for i in 0..x as usize {
                        if coils[addr + i] {
                            bytes[i / 8] |= 1 << (i % 8);
                        }
                    }
                    r.extend(bytes);
                }
                0x05 => {
                    coils[addr] = x == 0xFF00;
                    r.extend_from_slice(&req[2..6]);
                }
                0x06 => {
                    regs[addr] = x;
                    r.extend_from_slice(&req[2..6]);
                }
                0x10 => {
                    for i in 0..x as usize {
                        regs[addr + i] = u16::from_be_bytes([req[7 + 2 * i], req[8 + 2 * i]]);
                    }
                    r.extend_from_slice(&req[2..6]);
                }
                _ => r = vec![unit, req[1] | 0x80, 1],
            }
            push_crc(&mut r);
            if corrupt {
                let l = r.len();
                r[l - 1] ^= 0x55;
            }
            if s.write_all(&r).await.is_err() {
                return;
            }
        }
    }

    fn master(unit: u8, corrupt: bool, silent: bool) -> ModbusRtu<tokio::io::DuplexStream> {
        let (a, b) = tokio::io::duplex(1024);
        tokio::spawn(device(b, unit, corrupt, silent));
        ModbusRtu::new(a, Duration::from_millis(200))
    }

    #[tokio::test]
    async fn read_write_round_trip() {
        let mut m = master(1, false, false);
        m.write_single_register(1, 3, 0xBEEF).await.unwrap();
        m.write_multiple_registers(1, 10, &[1, 2, 3]).await.unwrap();
        assert_eq!(
            m.read_holding_registers(1, 3, 1).await.unwrap(),
            vec![0xBEEF]
        );
        assert_eq!(
            m.read_holding_registers(1, 10, 3).await.unwrap(),
            vec![1, 2, 3]
        );
        m.write_single_coil(1, 9, true).await.unwrap();
        let c = m.read_coils(1, 8, 3).await.unwrap();
        assert_eq!(c, vec![false, true, false]);
        // exception reply: illegal data address
        let e = m.read_holding_registers(1, 60, 10).await.unwrap_err();
        assert!(matches!(e, ModbusError::Exception { code: 2, .. }), "{e}");
        assert!(e.to_string().contains("illegal data address"));
        // illegal function
        assert!(matches!(
            m.read_input_registers(1, 0, 1).await,
            Err(ModbusError::Exception { code: 1, .. })
        ));
        assert!(matches!(
            m.read_holding_registers(1, 0, 0).await,
            Err(ModbusError::InvalidRequest(_))
        ));
    }

    #[tokio::test]
    async fn crc_error_and_timeout_are_clear() {
        let mut m = master(1, true, false);
        assert!(matches!(
            m.read_holding_registers(1, 0, 2).await,
            Err(ModbusError::Crc { .. })
        ));
        let mut m = master(1, false, true);
        let e = m.read_holding_registers(1, 0, 2).await.unwrap_err();
        assert!(
            matches!(
                e,
                ModbusError::Timeout {
                    unit: 1,
                    function: 3,
                    ..
                }
            ),
            "{e}"
        );
        // a device that is gone: the other end closed
        let (a, b) = tokio::io::duplex(64);
        drop(b);
        let mut m = ModbusRtu::new(a, Duration::from_millis(100));
        assert!(m.read_holding_registers(1, 0, 1).await.is_err());
    }
}

/// Opens a serial port (8N1, no flow control) for Modbus RTU at `baud`.
pub fn open_serial(
    port: &str,
    baud: u32,
    timeout: Duration,
) -> Result<ModbusRtu<tokio_serial::SerialStream>, ModbusError> {
    use tokio_serial::SerialPortBuilderExt;
    let s = tokio_serial::new(port, baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
        .map_err(|e| ModbusError::Io(std::io::Error::other(format!("serial port {port}: {e}"))))?;
    Ok(ModbusRtu::new(s, timeout))
}

#[cfg(all(test, unix))]
mod pty_tests {
    use super::*;

    #[tokio::test]
    async fn over_a_pty_pair() {
        let (a, mut b) = tokio_serial::SerialStream::pair().expect("pty pair");
        // a tiny device: answers 0x06 by echo and 0x03 with register value 7
        tokio::spawn(async move {
            let mut buf = [0u8; 64];
            let mut have = Vec::new();
            loop {
                let Ok(n) = b.read(&mut buf).await else {
                    return;
                };
                if n == 0 {
                    return;
                }
                have.extend_from_slice(&buf[..n]);
                if have.len() < 8 {
                    continue;
                }
                let req: Vec<u8> = have.drain(..8).collect();
                let mut r = vec![req[0], req[1]];
                if req[1] == 0x03 {
                    r.extend_from_slice(&[2, 0, 7]);
                } else {
                    r.extend_from_slice(&req[2..6]);
                }
                push_crc(&mut r);
                let _ = b.write_all(&r).await;
            }
        });
        let mut m = ModbusRtu::new(a, Duration::from_millis(500));
        m.write_single_register(3, 1, 42).await.unwrap();
        assert_eq!(m.read_holding_registers(3, 1, 1).await.unwrap(), vec![7]);
        assert!(open_serial("/dev/does-not-exist", 9600, Duration::from_millis(10)).is_err());
    }
}
