//! Faults of `cell serve` against the simulated cell over its TCP interfaces (issue 11).
//!
//! Sensor timeout: the flange camera hangs (its driver ignores the capture timeout and would
//! deliver an hour later). The job fails in the capture stage with an error naming the sensor
//! and the timeout, nothing moves, the journal records the job failed, the hung capture is
//! cancelled (the sensor is free again) and the cell stays READY: the next job runs.
//!
//! `cell serve` killed mid-job and restarted runs real processes, so it lives in
//! `cell/tests/serve_kill.rs` (only the `cell` package's tests get the binary).

use cell::serve::{Environment, ServeConfig, Service};
use cell_e2e::*;
use cell_types::Intrinsics;
use drivers::sensor::{BoxFuture, Frame, Health, Sensor, SensorError, SensorInfo, SensorSettings};
use serde_json::Value;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const TOKEN: &str = "faults-token";
const HOME: [f64; 6] = SWING_HOME;
const WATCHDOG: Duration = Duration::from_millis(100);
/// The capture timeout of these jobs (the default, 10 s, would only make the test slower).
const CAPTURE_TIMEOUT: Duration = Duration::from_secs(1);

/// Sets its flag when dropped: tells the test the hung capture was cancelled.
struct DropFlag(Arc<AtomicBool>);

impl Drop for DropFlag {
    fn drop(&mut self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// A sensor whose device hangs: every capture ignores the timeout it is given and would
/// deliver the real sensor's frame only after an hour.
struct HungSensor {
    inner: Box<dyn Sensor>,
    captures: Arc<AtomicUsize>,
    cancelled: Arc<AtomicBool>,
}

impl Sensor for HungSensor {
    fn info(&self) -> SensorInfo {
        self.inner.info()
    }
    fn intrinsics(&self) -> Intrinsics {
        self.inner.intrinsics()
    }
    fn settings(&self) -> SensorSettings {
        self.inner.settings()
    }
    fn set_settings(&mut self, settings: SensorSettings) -> Result<(), SensorError> {
        self.inner.set_settings(settings)
    }
    fn health(&self) -> Health {
        // the device says it is fine: only the capture shows the fault
        self.inner.health()
    }
    fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        self.captures.fetch_add(1, Ordering::SeqCst);
        let flag = DropFlag(self.cancelled.clone());
        Box::pin(async move {
            let _flag = flag;
            tokio::time::sleep(Duration::from_secs(3600)).await;
            self.inner.capture(timeout).await
        })
    }
}

fn config(cell: &Path) -> ServeConfig {
    let mut c = ServeConfig::new(cell.to_path_buf(), TOKEN.into());
    c.api_bind = "127.0.0.1:0".parse().unwrap();
    c.journal = cell.parent().unwrap().join("journal/jobs.jsonl");
    c.watchdog = WATCHDOG;
    c.connect_timeout = Duration::from_secs(10);
    c.jobs.capture_timeout = CAPTURE_TIMEOUT;
    c
}

/// Runs `program` as a job to its end: the job's id, its record and the fastest joint speed
/// (rad/s) the emulator showed meanwhile.
async fn run_job_watching_speed(
    s: &Service,
    emu: &sim::controller::EmulatorHandle,
    program: &str,
) -> (String, Value, f64) {
    let id = start_job(s, TOKEN, program).await;
    let mut max_speed = 0.0f64;
    let j = wait_job_end(s, &id, Duration::from_secs(120), || {
        max_speed = emu
            .state()
            .actual_qd
            .iter()
            .fold(max_speed, |m, v| m.max(v.abs()));
    })
    .await;
    (id, j, max_speed)
}

fn stage_names(j: &Value) -> Vec<String> {
    j["stages"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["stage"].as_str().map(String::from))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sensor_that_never_delivers_fails_the_job_in_capture_and_nothing_moves() {
    let dir = scratch("serve-faults-capture");
    std::fs::write(dir.join("short.toml"), swing_program("short", 0.1, 1, 1.0)).unwrap();
    let cell = demo_cell_in(&dir, |t| {
        t + &format!(
            "\n[[programs]]\nname = \"short\"\nfile = \"{}\"\ntool = \"spray_gun\"\n",
            dir.join("short.toml").display()
        )
    });
    write_truth_calibration(&cell, None, 0.05);
    let desc = cell_types::cell::CellDescription::load(&cell).unwrap();
    let sim = sim::cell::SimCell::start(
        &desc,
        None,
        sim::controller::EmulatorConfig::ephemeral(loopback(86)),
    )
    .await
    .unwrap();
    let Environment::Given {
        controller,
        mut sensors,
    } = Service::sim_environment(&sim).unwrap()
    else {
        unreachable!()
    };
    // The box program captures with the cell's flange camera, `zivid`: it hangs.
    let captures = Arc::new(AtomicUsize::new(0));
    let cancelled = Arc::new(AtomicBool::new(false));
    let zivid = sensors.iter_mut().find(|s| s.name == "zivid").unwrap();
    zivid.device = Arc::new(tokio::sync::Mutex::new(Box::new(HungSensor {
        inner: Box::new(sim.sensor("zivid").unwrap()),
        captures: captures.clone(),
        cancelled: cancelled.clone(),
    })));
    let device = zivid.device.clone();
    let s = Service::start(
        config(&cell),
        Environment::Given {
            controller,
            sensors,
        },
    )
    .await
    .expect("serve starts");
    assert!(s.ready_after().is_some(), "{:#}", s.status());
    let emu = sim.emulator();
    // joints as the service reads them over RTDE, and the emulator's own
    let q0 = s.control().status().actual_q;
    let q0_truth = emu.state().actual_q;

    let t0 = Instant::now();
    let (id, j, max_speed) = run_job_watching_speed(&s, emu, "box_spray").await;
    let took = t0.elapsed();
    eprintln!("capture-timeout job ended after {took:?} (loaded machine)");
    assert_eq!(j["state"], "failed", "{j:#}");
    assert_eq!(j["outcome"]["kind"], "capture", "{j:#}");
    let error = j["outcome"]["error"].as_str().unwrap();
    assert!(error.starts_with("capture: "), "{error}");
    assert!(error.contains("sensor `zivid`"), "{error}");
    assert!(error.contains("capture timeout of 1 s"), "{error}");
    // the capture was asked for once and waited for at least the timeout, not an hour
    assert_eq!(captures.load(Ordering::SeqCst), 1);
    assert!(took >= CAPTURE_TIMEOUT, "{took:?}");
    assert!(took < Duration::from_secs(100), "{took:?}");
    // no stage after the capture ran: nothing was validated, timed or streamed
    let stages = stage_names(&j);
    assert!(
        !stages
            .iter()
            .any(|s| ["capture", "localize", "validate", "time", "execute"].contains(&s.as_str())),
        "{stages:?}"
    );
    // nothing moved
    assert_eq!(max_speed, 0.0, "the robot moved during the job");
    let q1 = s.control().status().actual_q;
    assert!(max_abs_diff(&q0, &q1) < 1e-6, "{q0:?} -> {q1:?}");
    assert!(max_abs_diff(&q0_truth, &emu.state().actual_q) < 1e-6);
    // the hung capture was cancelled and the sensor is free for the next job
    let t1 = Instant::now();
    while !cancelled.load(Ordering::SeqCst) {
        assert!(
            t1.elapsed() < Duration::from_secs(5),
            "the hung capture was never cancelled"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(device.try_lock().is_ok(), "the sensor is still held");
    // the journal on disk says the same
    {
        let journal = s.journal();
        let j = journal.lock().unwrap();
        let rec = j.job(&id).unwrap();
        assert_eq!(rec.state, cell::jobs::Event::Failed);
        assert_eq!(rec.outcome["kind"], "capture", "{:#}", rec.outcome);
    }
    let (code, list) = http(s.api_addr(), "GET", "/api/jobs", None, "").await;
    assert_eq!(code, 200);
    assert_eq!(list["jobs"][0]["id"], id.as_str(), "{list:#}");
    assert_eq!(list["jobs"][0]["state"], "failed", "{list:#}");

    // the cell stays ready and the next job (no capture) runs to success
    let t1 = Instant::now();
    while s.status()["state"] != "ready" {
        assert!(t1.elapsed() < Duration::from_secs(10), "{:#}", s.status());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (_, j, max_speed) = run_job_watching_speed(&s, emu, "short").await;
    assert_eq!(j["state"], "succeeded", "{j:#}");
    assert!(stage_names(&j).contains(&"execute".to_string()), "{j:#}");
    assert!(max_speed > 0.1, "the short program did not move the robot");
    assert!(max_abs_diff(&emu.state().actual_q, &HOME) < 1e-3);
    s.shutdown("test").await;
    sim.shutdown();
}
