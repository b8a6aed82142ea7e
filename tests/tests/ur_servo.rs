//! A 10 s servo stream (`servoj` at 500 Hz from `drivers::ur::stream`) of a smooth joint
//! trajectory against the emulated UR5e over loopback TCP: the path the robot actually took
//! (RTDE `actual_q`) matches the commanded one.

use cell_e2e::*;
use drivers::ur::control::{seq_reached, ServoParams, ServoStream, UrControl};
use drivers::ur::stream::{stream_trajectory, JointTrajectory, StreamOptions};
use std::f64::consts::PI;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// (controller timestamp s, actual_q rad) from one RTDE package.
type Sample = (f64, [f64; 6]);

/// Smooth, at rest at both ends: q0 + A·sin²(πt/T) + B·sin(4πt/T)·sin²(πt/T).
fn trajectory(q0: [f64; 6], duration: f64, dt: f64) -> JointTrajectory {
    let a = [0.5, -0.3, 0.4, 0.3, -0.4, 0.6];
    let b = [0.1, 0.05, -0.1, 0.1, 0.1, -0.1];
    let n = (duration / dt).round() as usize;
    let q = (0..=n)
        .map(|i| {
            let t = i as f64 * dt;
            let s2 = (PI * t / duration).sin().powi(2);
            let w = (4.0 * PI * t / duration).sin();
            std::array::from_fn(|k| q0[k] + a[k] * s2 + b[k] * w * s2)
        })
        .collect();
    JointTrajectory::new(dt, q).unwrap()
}

/// Distance (max-abs over joints) from `p` to the segment `a`–`b` (projection in joint space).
fn segment_distance(p: &[f64; 6], a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..6 {
        num += (p[k] - a[k]) * (b[k] - a[k]);
        den += (b[k] - a[k]).powi(2);
    }
    let t = if den > 0.0 {
        (num / den).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c: [f64; 6] = std::array::from_fn(|k| a[k] + t * (b[k] - a[k]));
    max_abs_diff(p, &c)
}

/// Largest distance from a point of `from` to the polyline `to`, searching `to` forward only
/// (both are traversed in order) within `window` segments of the previous match. The polyline
/// makes the measure independent of the sampling (packages the recorder did not see).
fn monotone_path_error(from: &[[f64; 6]], to: &[[f64; 6]], window: usize) -> f64 {
    let mut j = 0usize;
    let mut worst = 0.0f64;
    for p in from {
        let end = (j + window).min(to.len() - 1);
        let (mut best, mut best_j) = (max_abs_diff(p, &to[j]), j);
        for jj in j..end {
            let d = segment_distance(p, &to[jj], &to[jj + 1]);
            if d < best {
                best = d;
                best_j = jj;
            }
        }
        j = best_j;
        worst = worst.max(best);
    }
    worst
}

/// The tests of this file run one at a time: each measures a servo stream's timing, and run
/// side by side (the test harness's default) their real-time threads and emulators crowd the
/// 2-core machine until the streams stall (a 10 s stream once ran 12.4 s, 922 cycles missed).
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

async fn one_at_a_time() -> tokio::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().await
}

/// Records `(timestamp, actual_q)` of every RTDE state package from `start` to `finish`.
struct Recorder {
    samples: Arc<Mutex<Vec<Sample>>>,
    done: Arc<AtomicBool>,
    task: tokio::task::JoinHandle<()>,
}

impl Recorder {
    fn start(ctl: &UrControl) -> Self {
        let samples: Arc<Mutex<Vec<Sample>>> = Arc::default();
        let done = Arc::new(AtomicBool::new(false));
        let task = {
            let (rec, done, mut rx) = (samples.clone(), done.clone(), ctl.subscribe_all());
            tokio::spawn(async move {
                while !done.load(Ordering::Acquire) {
                    let s = match rx.recv().await {
                        Ok(s) => s.data,
                        Err(e) => panic!("recorder: {e}"),
                    };
                    rec.lock().unwrap().push((s.timestamp, s.actual_q));
                }
            })
        };
        Recorder {
            samples,
            done,
            task,
        }
    }

    async fn finish(self) -> Vec<Sample> {
        self.done.store(true, Ordering::Release);
        self.task.await.unwrap();
        std::mem::take(&mut *self.samples.lock().unwrap())
    }
}

/// Ends the servo stream and waits until the robot acknowledged the stop.
async fn stop_and_wait(ctl: &UrControl, servo: ServoStream) {
    let stop = servo.stop(4.0).await.unwrap();
    let mut rx = ctl.subscribe();
    tokio::time::timeout(
        Duration::from_secs(1),
        rx.wait_for(|s| seq_reached(s.data.ack_seq, stop)),
    )
    .await
    .expect("stop acknowledged")
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ten_second_servo_stream_follows_the_commanded_path() {
    let _serial = one_at_a_time().await;
    let h = start_emulator(EmuOptions::new(71)).await;
    let (ctl, _d) = bring_up(&h, control_config(&h, Duration::from_millis(250))).await;
    let q0 = ctl.rtde().latest().data.target_q;
    let traj = trajectory(q0, 10.0, 0.002);
    assert_eq!(traj.q.len(), 5001);

    // record the actual joints through RTDE while streaming
    let recorder = Recorder::start(&ctl);
    let servo = ctl
        .servo(ServoParams::default())
        .await
        .expect("servo starts");
    // hold the last sample for 0.6 s so the robot settles on it (servoj follows with a
    // time constant of about lookahead·300/gain = 0.1 s)
    let opts = StreamOptions {
        hold_cycles: 300,
        ..Default::default()
    };
    let (servo, res) = stream_trajectory(servo, traj.clone(), opts).await;
    let report = match res {
        Ok(r) => r,
        Err((e, r)) => panic!("stream ended early: {e}; {r:?}"),
    };
    eprintln!("stream report: {report:?}");
    tokio::time::sleep(Duration::from_millis(20)).await;
    stop_and_wait(&ctl, servo).await;
    let rec = recorder.finish().await;

    // every sample was written, those after a late wake-up included (LatePolicy::Delay)
    assert_eq!(
        report.cycles, 5301,
        "{} setpoints written, {} deadlines missed",
        report.cycles, report.missed_cycles
    );
    assert!(report.error.is_none());
    // state packages seen by the recorder (500 Hz; it may miss some on a loaded machine)
    assert!(rec.len() > 2500, "{} state packages recorded", rec.len());
    let actual: Vec<[f64; 6]> = rec.iter().map(|r| r.1).collect();
    // path error both ways: every point the robot passed lies near the commanded path, and
    // every commanded point was passed near (so the whole path was covered)
    let e_actual = monotone_path_error(&actual, &traj.q, 250);
    let e_cover = monotone_path_error(&traj.q, &actual, 250);
    eprintln!("path error: actual→commanded {e_actual:e} rad, commanded→actual {e_cover:e} rad");
    // bound: 2 mrad (0.11°) on every joint, at joint speeds up to 0.3 rad/s
    assert!(
        e_actual < 2e-3,
        "actual path off the commanded one by {e_actual:e} rad"
    );
    assert!(
        e_cover < 2e-3,
        "commanded path not covered: {e_cover:e} rad"
    );
    // ends where commanded, at rest
    let s = h.state();
    let end = *traj.q.last().unwrap();
    assert!(
        max_abs_diff(&s.actual_q, &end) < 1e-4,
        "{:?} vs {end:?}",
        s.actual_q
    );
    assert!(s.actual_qd.iter().all(|v| v.abs() < 1e-6));
    // the robot applied the setpoints as they came (time lag from the lookahead only):
    // the largest excursion of joint 0 happens within 0.25 s of the commanded one
    let t_peak_cmd = traj
        .q
        .iter()
        .enumerate()
        .max_by(|a, b| (a.1[0]).total_cmp(&b.1[0]))
        .unwrap()
        .0 as f64
        * 0.002;
    let i_peak = (0..rec.len())
        .max_by(|&a, &b| rec[a].1[0].total_cmp(&rec[b].1[0]))
        .unwrap();
    let t_start = rec
        .iter()
        .find(|r| max_abs_diff(&r.1, &q0) > 1e-7)
        .expect("robot moved")
        .0;
    let lag = rec[i_peak].0 - t_start - t_peak_cmd;
    eprintln!("peak lag {lag:.4} s");
    assert!((-0.05..0.25).contains(&lag), "peak lag {lag} s");
    ctl.close().await;
    h.shutdown();
}

/// A circle of radius `r` (rad) in joints 0 and 3, once round in `duration` s, starting and
/// ending at rest: the angle along it follows 2π·(t/T − sin(2πt/T)/2π).
fn circle(q0: [f64; 6], r: f64, duration: f64, dt: f64) -> JointTrajectory {
    let n = (duration / dt).round() as usize;
    let q = (0..=n)
        .map(|i| {
            let u = i as f64 * dt / duration;
            let phi = 2.0 * PI * u - (2.0 * PI * u).sin();
            let mut q = q0;
            q[0] += r * (phi.cos() - 1.0);
            q[3] += r * phi.sin();
            q
        })
        .collect();
    JointTrajectory::new(dt, q).unwrap()
}

/// The demo's servo settings: tight tracking (time constant 9 ms).
const DEMO_SERVO: ServoParams = ServoParams {
    time: 0.002,
    lookahead: 0.03,
    gain: 1000.0,
};

/// Streams a 4 s circle of radius 0.2 rad in joints 0 and 3 at the demo's servo settings while
/// `stall` runs (it waits 2 s, then holds something up), and checks that the robot's recorded
/// path and the commanded one stay within 1 mrad of each other both ways.
async fn circle_stays_on_its_path_through(
    ctl: &UrControl,
    stall: impl std::future::Future<Output = ()>,
) {
    let q0 = ctl.rtde().latest().data.target_q;
    // peak joint speed r·4π/T = 0.63 rad/s: 150 ms there is an arc of 0.47 rad, whose chord
    // lies 5.5 mrad inside the circle
    let traj = circle(q0, 0.2, 4.0, 0.002);
    let recorder = Recorder::start(ctl);
    let servo = ctl.servo(DEMO_SERVO).await.expect("servo starts");
    let opts = StreamOptions {
        hold_cycles: 100,
        ..Default::default()
    };
    let ((servo, res), ()) = tokio::join!(stream_trajectory(servo, traj.clone(), opts), stall);
    let report = match res {
        Ok(r) => r,
        Err((e, r)) => panic!("stream ended early: {e}; {r:?}"),
    };
    eprintln!("stream report: {report:?}");
    stop_and_wait(ctl, servo).await;
    let rec = recorder.finish().await;

    let actual: Vec<[f64; 6]> = rec.iter().map(|r| r.1).collect();
    let e_actual = monotone_path_error(&actual, &traj.q, 250);
    let e_cover = monotone_path_error(&traj.q, &actual, 250);
    eprintln!("path error: actual→commanded {e_actual:e} rad, commanded→actual {e_cover:e} rad");
    assert!(e_actual < 1e-3, "robot left the path by {e_actual:e} rad");
    assert!(e_cover < 1e-3, "path not covered: {e_cover:e} rad");
}

/// The emulator's control thread held up for 150 ms mid-stream (as a loaded host does to it)
/// runs the cycles it owes with the setpoints each of them would have read, so the robot keeps
/// to the path instead of cutting straight across to the setpoint written last.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_controller_cycle_keeps_the_robot_on_the_path() {
    let _serial = one_at_a_time().await;
    let h = start_emulator(EmuOptions::new(72)).await;
    let (ctl, _d) = bring_up(&h, control_config(&h, Duration::from_millis(250))).await;
    let late_before = h.loop_stats().late_cycles;
    let stall = async {
        tokio::time::sleep(Duration::from_millis(2000)).await;
        h.with_controller(|_| std::thread::sleep(Duration::from_millis(150)));
    };
    circle_stays_on_its_path_through(&ctl, stall).await;
    // the stall happened: the control thread ran late
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let late = h.loop_stats().late_cycles - late_before;
    assert!(late >= 50, "only {late} late controller cycles: no stall");
    ctl.close().await;
    h.shutdown();
}

/// Every worker of the caller's tokio runtime held up for 150 ms mid-stream (a blocking call
/// in an async task, as a loaded controller process may make) does not hold up the emulator:
/// it stands for a separate machine, so its servers run on a runtime of their own and read each
/// setpoint when it arrives. Otherwise a burst read after the stall is applied in one cycle and
/// the robot cuts across the path.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_held_up_caller_runtime_does_not_hold_up_the_emulator() {
    let _serial = one_at_a_time().await;
    let h = start_emulator(EmuOptions::new(73)).await;
    let (ctl, _d) = bring_up(&h, control_config(&h, Duration::from_millis(250))).await;
    let stall = async {
        tokio::time::sleep(Duration::from_millis(2000)).await;
        // one blocking task per worker (the test body itself runs on its own thread)
        let hold = || tokio::spawn(async { std::thread::sleep(Duration::from_millis(150)) });
        let (a, b) = (hold(), hold());
        a.await.unwrap();
        b.await.unwrap();
    };
    circle_stays_on_its_path_through(&ctl, stall).await;
    ctl.close().await;
    h.shutdown();
}

/// `StreamOptions::stop` ends a stream mid-trajectory (an operator's abort): the loop reports
/// how many samples it wrote, and the robot comes to rest where it was stopped, not at the end.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_stopped_by_its_flag_ends_mid_trajectory() {
    let _serial = one_at_a_time().await;
    let h = start_emulator(EmuOptions::new(74)).await;
    let (ctl, _d) = bring_up(&h, control_config(&h, Duration::from_millis(250))).await;
    let q0 = ctl.rtde().latest().data.target_q;
    let traj = circle(q0, 0.2, 4.0, 0.002);
    let servo = ctl.servo(DEMO_SERVO).await.expect("servo starts");
    let flag = Arc::new(AtomicBool::new(false));
    let opts = StreamOptions {
        stop: Some(flag.clone()),
        ..Default::default()
    };
    let stopper = async {
        tokio::time::sleep(Duration::from_millis(1000)).await;
        flag.store(true, Ordering::Release);
    };
    let ((servo, res), ()) = tokio::join!(stream_trajectory(servo, traj.clone(), opts), stopper);
    let written = match res {
        Err((drivers::ur::control::ControlError::StreamStopped { written }, _)) => written,
        other => panic!(
            "expected a stopped stream, got {:?}",
            other.map(|r| r.cycles)
        ),
    };
    // 1 s of a 4 s trajectory at 500 Hz, give or take the start-up and the host's timing
    assert!((300..=700).contains(&written), "{written} samples written");
    stop_and_wait(&ctl, servo).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let q = ctl.rtde().latest().data.actual_q;
    let end = traj.q.last().unwrap();
    assert!(
        max_abs_diff(&q, end) > 0.05,
        "the robot reached the end of the trajectory: {q:?}"
    );
    let at_stop = traj.q[written as usize - 1];
    assert!(
        max_abs_diff(&q, &at_stop) < 0.05,
        "the robot is {} rad from where the stream stopped",
        max_abs_diff(&q, &at_stop)
    );
    ctl.close().await;
    h.shutdown();
}
