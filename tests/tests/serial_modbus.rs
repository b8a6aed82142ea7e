//! Modbus RTU end to end: the controller's Modbus master (`drivers::serial`) opened from a
//! `[[peripherals]]` entry against the emulated spray valve and gripper (`sim::peripherals`),
//! each on its own pty pair.

use cell_types::cell::Peripheral;
use drivers::serial::config::PeripheralConfig;
use drivers::serial::modbus::{ModbusError, ModbusRtu};
use sim::peripherals::gripper::{self, Gripper};
use sim::peripherals::modbus_slave::ModbusDevice;
use sim::peripherals::spray_valve::{self, SprayValve};
use std::time::{Duration, Instant};
use tokio_serial::SerialStream;

/// Opens the device's line the way the cell does: from its `cell.toml` entry.
fn open(name: &str, port: &str, unit: u8) -> ModbusRtu<SerialStream> {
    let entry = Peripheral {
        name: name.into(),
        kind: "modbus_rtu".into(),
        port: port.into(),
        baud: 115200,
        unit,
    };
    PeripheralConfig::from_description(&entry)
        .unwrap()
        .open()
        .unwrap()
}

/// Upper bound for any one call: an error must come back well before it.
const NO_HANG: Duration = Duration::from_secs(10);

async fn bounded<T>(f: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(NO_HANG, f)
        .await
        .expect("the driver call hung")
}

#[tokio::test]
async fn spray_valve_registers_and_coils() {
    let dev = ModbusDevice::spawn(1, SprayValve::default()).unwrap();
    let mut m = open("spray_valve", dev.path(), 1);
    let u = 1;
    let ids = bounded(m.read_input_registers(u, spray_valve::INPUT_DEVICE_TYPE, 1)).await;
    assert_eq!(ids.unwrap(), vec![spray_valve::DEVICE_TYPE]);

    // holding registers: single and multiple writes, read back
    m.write_single_register(u, spray_valve::HOLDING_FLOW_SETPOINT, 1200)
        .await
        .unwrap();
    m.write_multiple_registers(u, spray_valve::HOLDING_FLOW_RAMP, &[30000])
        .await
        .unwrap();
    assert_eq!(
        m.read_holding_registers(u, 0, 2).await.unwrap(),
        vec![1200, 30000]
    );
    assert_eq!(dev.state().setpoint, 1200);
    assert_eq!(dev.state().ramp, 30000);

    // coil: open the valve, the flow ramps to the setpoint
    assert_eq!(
        m.read_coils(u, spray_valve::COIL_OPEN, 1).await.unwrap(),
        vec![false]
    );
    m.write_single_coil(u, spray_valve::COIL_OPEN, true)
        .await
        .unwrap();
    assert_eq!(
        m.read_coils(u, spray_valve::COIL_OPEN, 1).await.unwrap(),
        vec![true]
    );
    let deadline = Instant::now() + Duration::from_secs(5);
    let status = loop {
        let r = m.read_input_registers(u, 0, 3).await.unwrap();
        if r[1] == 1200 || Instant::now() > deadline {
            break r;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    assert_eq!(
        status,
        vec![
            spray_valve::STATUS_OPEN | spray_valve::STATUS_AT_SETPOINT,
            1200,
            1
        ],
        "status, flow, cycles"
    );
    // close: the flow falls back to zero, the cycle count stays
    m.write_single_coil(u, spray_valve::COIL_OPEN, false)
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r = m.read_input_registers(u, 0, 3).await.unwrap();
        if r[1] == 0 {
            assert_eq!(r, vec![spray_valve::STATUS_AT_SETPOINT, 0, 1]);
            break;
        }
        assert!(Instant::now() < deadline, "flow never fell: {r:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    // the device's own refusals are exceptions with their names
    let e = m
        .write_single_register(u, spray_valve::HOLDING_FLOW_SETPOINT, 6000)
        .await
        .unwrap_err();
    assert!(matches!(e, ModbusError::Exception { code: 3, .. }), "{e}");
    assert!(e.to_string().contains("illegal data value"), "{e}");
    let e = m.read_input_registers(u, 3, 2).await.unwrap_err();
    assert!(matches!(e, ModbusError::Exception { code: 2, .. }), "{e}");
    assert_eq!(
        dev.state().setpoint,
        1200,
        "a refused write changes nothing"
    );
}

#[tokio::test]
async fn gripper_moves_at_its_speed_and_reports_status() {
    let dev = ModbusDevice::spawn(2, Gripper::default()).unwrap();
    let mut m = open("gripper", dev.path(), 2);
    let u = 2;
    assert_eq!(
        m.read_input_registers(u, gripper::INPUT_DEVICE_TYPE, 1)
            .await
            .unwrap(),
        vec![gripper::DEVICE_TYPE]
    );
    // a target without enable does not move
    m.write_multiple_registers(u, gripper::HOLDING_TARGET, &[500, 10, 60])
        .await
        .unwrap();
    assert_eq!(
        m.read_holding_registers(u, 0, 3).await.unwrap(),
        vec![500, 10, 60]
    );
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(m.read_input_registers(u, 0, 2).await.unwrap(), vec![0, 0]);

    m.write_single_coil(u, gripper::COIL_ENABLE, true)
        .await
        .unwrap();
    let t0 = Instant::now();
    let first = m.read_input_registers(u, 0, 2).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let second = m.read_input_registers(u, 0, 2).await.unwrap();
    let elapsed = t0.elapsed().as_secs_f64();
    assert_eq!(first[0], gripper::STATUS_ENABLED | gripper::STATUS_MOVING);
    assert_eq!(second[0], gripper::STATUS_ENABLED | gripper::STATUS_MOVING);
    assert!(second[1] > first[1], "{first:?} → {second:?}");
    // 10 mm/s = 100 units of 0.1 mm per second, never faster
    assert!(
        (second[1] as f64) <= 100.0 * elapsed + 1.0,
        "{} after {elapsed} s",
        second[1]
    );

    // faster, then it arrives and says so
    m.write_single_register(u, gripper::HOLDING_SPEED, 150)
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r = m.read_input_registers(u, 0, 2).await.unwrap();
        if r[0] & gripper::STATUS_AT_TARGET != 0 {
            assert_eq!(
                r,
                vec![gripper::STATUS_ENABLED | gripper::STATUS_AT_TARGET, 500]
            );
            break;
        }
        assert!(Instant::now() < deadline, "never arrived: {r:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!((dev.state().position_mm - 50.0).abs() < 1e-9);
    // out of range and unknown register
    assert!(matches!(
        m.write_single_register(u, gripper::HOLDING_TARGET, 851)
            .await,
        Err(ModbusError::Exception { code: 3, .. })
    ));
    assert!(matches!(
        m.read_coils(u, 1, 1).await,
        Err(ModbusError::Exception { code: 2, .. })
    ));
}

#[tokio::test]
async fn crc_error_injected_by_the_device_is_a_clear_error_and_the_line_recovers() {
    let dev = ModbusDevice::spawn(1, SprayValve::default()).unwrap();
    let mut m = open("spray_valve", dev.path(), 1);
    m.write_single_register(1, 0, 42).await.unwrap();
    dev.corrupt_next_replies(1);
    let e = bounded(m.read_holding_registers(1, 0, 1))
        .await
        .unwrap_err();
    assert!(matches!(e, ModbusError::Crc { unit: 1, .. }), "{e}");
    assert!(e.to_string().contains("CRC error"), "{e}");
    // the next exchange is clean again
    assert_eq!(m.read_holding_registers(1, 0, 1).await.unwrap(), vec![42]);
    dev.corrupt_next_replies(1);
    let e = bounded(m.write_single_coil(1, 0, true)).await.unwrap_err();
    assert!(matches!(e, ModbusError::Crc { .. }), "{e}");
    assert!(dev.state().open, "the write itself reached the device");
}

#[tokio::test]
async fn wrong_unit_id_times_out() {
    let dev = ModbusDevice::spawn(1, SprayValve::default()).unwrap();
    let mut m = open("spray_valve", dev.path(), 1);
    let t0 = Instant::now();
    let e = bounded(m.read_holding_registers(7, 0, 1))
        .await
        .unwrap_err();
    assert!(
        matches!(
            e,
            ModbusError::Timeout {
                unit: 7,
                function: 3,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        t0.elapsed() >= Duration::from_millis(200),
        "waited the timeout"
    );
    assert!(e.to_string().contains("no reply"), "{e}");
    assert_eq!(dev.replies(), 0, "no unit 7 on this line");
    // the right unit still answers
    assert_eq!(m.read_holding_registers(1, 0, 1).await.unwrap(), vec![0]);
}

#[tokio::test]
async fn device_gone_is_a_timeout_or_a_line_error_never_a_hang() {
    let dev = ModbusDevice::spawn(2, Gripper::default()).unwrap();
    let mut m = open("gripper", dev.path(), 2);
    m.write_single_coil(2, 0, true).await.unwrap();
    // powered off, cable still in: silence → timeout
    dev.set_silent(true);
    let e = bounded(m.read_input_registers(2, 0, 2)).await.unwrap_err();
    assert!(matches!(e, ModbusError::Timeout { unit: 2, .. }), "{e}");
    let e = bounded(m.write_single_register(2, 0, 10))
        .await
        .unwrap_err();
    assert!(
        matches!(
            e,
            ModbusError::Timeout {
                unit: 2,
                function: 6,
                ..
            }
        ),
        "{e}"
    );
    dev.set_silent(false);
    // a device that was off never saw the write
    assert_eq!(m.read_holding_registers(2, 0, 1).await.unwrap(), vec![0]);
    // emulator stopped, its end of the line closed: an error, promptly
    dev.shutdown();
    let t0 = Instant::now();
    let e = bounded(m.read_input_registers(2, 0, 2)).await.unwrap_err();
    assert!(
        matches!(e, ModbusError::Timeout { .. } | ModbusError::Io(_)),
        "{e}"
    );
    assert!(t0.elapsed() < Duration::from_secs(2));
}
