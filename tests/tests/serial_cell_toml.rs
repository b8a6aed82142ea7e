//! `cell.toml` to working devices: a `[[peripherals]]` Modbus RTU entry opens the emulated
//! spray valve, and a `kind = "replay"` `[[sensors]]` entry with `source` replays a
//! recording made from another sensor.

use cell_types::cell::CellDescription;
use drivers::sensor::from_description;
use drivers::sensor::record::Recorder;
use drivers::sensor::replay::{ReplayOptions, ReplaySensor};
use drivers::serial::config::PeripheralConfig;
use sim::peripherals::modbus_slave::ModbusDevice;
use sim::peripherals::spray_valve::{SprayValve, DEVICE_TYPE, INPUT_DEVICE_TYPE};
use std::time::Duration;

#[tokio::test]
async fn peripherals_and_replay_sensors_from_cell_toml() {
    let dir = std::env::temp_dir().join(format!("serial_cell_toml_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();

    // a recording to replay: the frames of a replayed PNG16 depth folder
    let depth_dir = dir.join("depth_src");
    std::fs::create_dir_all(depth_dir.join("depth")).unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(16, 12, |u, v| {
        image::Luma([500 + (u + v) as u16])
    })
    .save(depth_dir.join("depth/0.png"))
    .unwrap();
    let k = cell_types::Intrinsics::pinhole(200.0, 200.0, 7.5, 5.5);
    std::fs::write(
        depth_dir.join("intrinsics.json"),
        serde_json::to_string(&k).unwrap(),
    )
    .unwrap();
    let mut source = ReplaySensor::open("src", &depth_dir, ReplayOptions::default()).unwrap();
    let mut rec = Recorder::create(dir.join("captures")).unwrap();
    rec.record(&mut source, 1, Duration::from_secs(5))
        .await
        .unwrap();

    let valve = ModbusDevice::spawn(3, SprayValve::default()).unwrap();
    let urdf = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/ur5e/ur5e.urdf"
    );
    let toml = format!(
        r#"
[robot]
urdf = "{urdf}"
base_link = "base_link"
flange_link = "tool0"

[robot.controller]
host = "127.0.0.1"

[[sensors]]
name = "bench_camera"
kind = "replay"
mount = "world"
source = "captures"
settings = {{ loop = true }}

[[peripherals]]
name = "spray_valve"
kind = "modbus_rtu"
port = "{port}"
baud = 115200
unit = 3
"#,
        port = valve.path()
    );
    let path = dir.join("cell.toml");
    std::fs::write(&path, &toml).unwrap();
    let cell = CellDescription::load(&path).unwrap();

    let p = PeripheralConfig::from_description(&cell.peripherals[0]).unwrap();
    let mut m = p.open().unwrap();
    assert_eq!(
        m.read_input_registers(p.unit, INPUT_DEVICE_TYPE, 1)
            .await
            .unwrap(),
        vec![DEVICE_TYPE]
    );

    let mut cam = from_description(cell.sensor("bench_camera").unwrap(), &dir).unwrap();
    let f = cam.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!((f.cloud.width, f.cloud.height), (16, 12));
    assert_eq!(f.cloud.points[0][2], 0.5);
    // loop = true: the single frame again
    assert!(cam.capture(Duration::from_secs(5)).await.is_ok());

    // a peripheral kind the drivers do not have is refused by name
    let mut other = cell.peripherals[0].clone();
    other.kind = "canopen".into();
    let e = PeripheralConfig::from_description(&other).unwrap_err();
    assert!(e.contains("spray_valve") && e.contains("canopen"), "{e}");
}
