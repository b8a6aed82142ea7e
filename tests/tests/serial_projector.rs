//! The projector / trigger controller's ASCII line (`drivers::sensor::projector`) against its
//! emulator on a pty pair (`sim::peripherals::projector`): every command, device refusals,
//! a malformed reply, a timeout.

use drivers::sensor::projector::{open_serial, Projector, ProjectorError, ProjectorStatus};
use sim::peripherals::projector::ProjectorDevice;
use std::time::{Duration, Instant};
use tokio_serial::SerialStream;

fn connect(dev: &ProjectorDevice) -> Projector<SerialStream> {
    open_serial(dev.path(), 115200, Duration::from_millis(300)).unwrap()
}

async fn bounded<T>(f: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(Duration::from_secs(10), f)
        .await
        .expect("the driver call hung")
}

#[tokio::test]
async fn every_command() {
    let dev = ProjectorDevice::spawn(24).unwrap();
    let mut p = connect(&dev);
    let id = p.id().await.unwrap();
    assert_eq!(
        (id.model.as_str(), id.serial.as_str(), id.firmware.as_str()),
        ("CELL-SLP1", "SN000042", "1.3.0")
    );
    assert_eq!(p.pattern_count().await.unwrap(), 24);
    p.set_pattern(7).await.unwrap();
    assert_eq!(p.pattern().await.unwrap(), 7);
    p.set_exposure(Duration::from_micros(2500)).await.unwrap();
    assert_eq!(p.exposure().await.unwrap(), Duration::from_micros(2500));
    assert_eq!(
        p.status().await.unwrap(),
        ProjectorStatus {
            busy: false,
            triggers: 0
        }
    );
    // TRIG answers when the exposure is over
    p.set_exposure(Duration::from_millis(50)).await.unwrap();
    let t0 = Instant::now();
    assert_eq!(p.trigger(Duration::from_millis(50)).await.unwrap(), 1);
    assert!(t0.elapsed() >= Duration::from_millis(50));
    assert_eq!(p.status().await.unwrap().triggers, 1);
    // a whole sequence
    p.run_sequence(0..4, Duration::from_micros(1000))
        .await
        .unwrap();
    let fired = dev.state().fired.clone();
    assert_eq!(
        fired,
        vec![(7, 50_000), (0, 1000), (1, 1000), (2, 1000), (3, 1000)]
    );
    assert_eq!(p.send("STAT?").await.unwrap(), "READY 5");
}

#[tokio::test]
async fn device_refusals_are_distinct_errors() {
    let dev = ProjectorDevice::spawn(8).unwrap();
    let mut p = connect(&dev);
    let e = p.set_pattern(8).await.unwrap_err();
    assert!(matches!(e, ProjectorError::Device { code: 3, .. }), "{e}");
    assert!(e.to_string().contains("PAT 8"), "{e}");
    let e = p.set_exposure(Duration::from_micros(50)).await.unwrap_err();
    assert!(matches!(e, ProjectorError::Device { code: 3, .. }), "{e}");
    let e = p.send("FOCUS 3").await.unwrap_err();
    assert!(matches!(e, ProjectorError::Device { code: 1, .. }), "{e}");
    let e = p.send("PAT x").await.unwrap_err();
    assert!(matches!(e, ProjectorError::Device { code: 2, .. }), "{e}");
    let e = p.send(&"A".repeat(200)).await.unwrap_err();
    assert!(matches!(e, ProjectorError::Device { code: 4, .. }), "{e}");
    assert!(matches!(
        p.send("PAT 1\nTRIG").await,
        Err(ProjectorError::InvalidArgument(_))
    ));
    assert!(matches!(
        p.set_exposure(Duration::ZERO).await,
        Err(ProjectorError::InvalidArgument(_))
    ));
    // refused commands changed nothing, and the line still works
    assert_eq!(p.pattern().await.unwrap(), 0);
    assert_eq!(dev.state().exposure_us, 10_000);
}

#[tokio::test]
async fn malformed_reply_is_a_clear_error() {
    let dev = ProjectorDevice::spawn(8).unwrap();
    let mut p = connect(&dev);
    dev.garble_next_replies(1);
    let e = bounded(p.pattern()).await.unwrap_err();
    assert!(matches!(e, ProjectorError::Malformed { .. }), "{e}");
    assert!(e.to_string().contains("PAT?"), "{e}");
    dev.garble_next_replies(1);
    let e = bounded(p.trigger(Duration::ZERO)).await.unwrap_err();
    assert!(matches!(e, ProjectorError::Malformed { .. }), "{e}");
    // then the line is fine again
    assert_eq!(p.pattern_count().await.unwrap(), 8);
}

#[tokio::test]
async fn silent_or_gone_controller_times_out_never_hangs() {
    let dev = ProjectorDevice::spawn(8).unwrap();
    let mut p = connect(&dev);
    p.set_pattern(2).await.unwrap();
    dev.set_silent(true);
    let t0 = Instant::now();
    let e = bounded(p.trigger(Duration::from_millis(10)))
        .await
        .unwrap_err();
    assert!(matches!(e, ProjectorError::Timeout { .. }), "{e}");
    assert!(e.to_string().contains("TRIG"), "{e}");
    assert!(t0.elapsed() >= Duration::from_millis(300));
    dev.set_silent(false);
    // the late/lost replies do not confuse the next command
    assert_eq!(p.pattern().await.unwrap(), 2);
    dev.shutdown();
    let e = bounded(p.pattern()).await.unwrap_err();
    assert!(
        matches!(
            e,
            ProjectorError::Timeout { .. } | ProjectorError::Io(_) | ProjectorError::Closed(_)
        ),
        "{e}"
    );
}
