//! The execute and monitor stages: a joint move to the program's start, the timed path streamed
//! with `servoj` at 500 Hz (`drivers::ur::stream`), the robot's actual joints recorded from RTDE
//! meanwhile, and afterwards the tracking error of the path the robot took against the
//! commanded one.
//!
//! The path is streamed in chunks of one second: the streaming loop runs on its own thread and
//! cannot be interrupted from outside, so an abort is honoured at the next chunk boundary (the
//! stream is then stopped with `stopj`). Consecutive chunks continue the same servo stream; the
//! hand-over costs about one control period, in which the robot holds its last setpoint (a
//! pause of 2 ms along the path, not a deviation from it).

use super::pipeline::{JobError, Stage};
use super::runtime::{CellRuntime, JobLimits};
use drivers::ur::control::{seq_reached, ControlError, ServoParams};
use drivers::ur::stream::{stream_trajectory, JointTrajectory, StreamOptions, StreamReport};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Control periods the last setpoint is held so the robot settles on it (servoj follows with a
/// time constant of about lookahead · 300 / gain = 0.1 s).
const HOLD_CYCLES: usize = 200;
/// Deceleration of the stop that ends (or aborts) the stream, rad/s².
const STOP_ACC: f64 = 4.0;

/// One RTDE state package seen while executing.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StateSample {
    /// Controller time (s).
    pub time: f64,
    pub actual_q: [f64; 6],
    pub safety_mode: i32,
}

/// What the execute stage hands to the monitor.
pub struct Streamed {
    pub report: StreamReport,
    pub approach_s: f64,
    pub recorded: Vec<StateSample>,
}

/// What the robot did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Execution {
    pub stream: StreamReport,
    /// Largest distance (rad, any joint) from a point of the executed joint path to the
    /// commanded polyline, and from a commanded point to the executed polyline (coverage).
    pub tracking_error_rad: f64,
    pub coverage_error_rad: f64,
    /// Largest |actual − commanded| (rad) at the end, at rest.
    pub final_error_rad: f64,
    pub state_samples: usize,
    /// The recorded states (not serialized: thousands of samples).
    #[serde(skip)]
    pub recorded: Vec<StateSample>,
}

fn motion_error(stage: Stage, e: ControlError) -> JobError {
    match e {
        ControlError::ProtectiveStop(m) => JobError::ProtectiveStop {
            stage,
            message: format!("safety mode {m}"),
        },
        e => JobError::Motion(e.to_string()),
    }
}

/// `movej` to `q` and wait until it is done.
pub async fn move_joints(rt: &CellRuntime, q: &[f64; 6], stage: Stage) -> Result<(), JobError> {
    let l = &rt.limits;
    let now = rt.control.status().actual_q;
    let travel = now
        .iter()
        .zip(q)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let m = rt
        .control
        .move_j(*q, l.move_acceleration, l.move_speed)
        .await
        .map_err(|e| motion_error(stage, e))?;
    // trapezoid time plus slack for a loaded controller
    let expected = travel / l.move_speed + l.move_speed / l.move_acceleration;
    rt.control
        .wait(&m, Duration::from_secs_f64(2.0 * expected + 5.0))
        .await
        .map_err(|e| motion_error(stage, e))
}

/// Execute: move to the start, stream `trajectory` (samples every `dt` s), stop.
pub async fn stream(
    rt: &CellRuntime,
    trajectory: &[[f64; 6]],
    dt: f64,
    abort: &watch::Receiver<bool>,
) -> Result<Streamed, JobError> {
    let Some(first) = trajectory.first() else {
        return Err(JobError::Program("empty trajectory".into()));
    };
    let t0 = Instant::now();
    move_joints(rt, first, Stage::Execute).await?;
    let approach_s = t0.elapsed().as_secs_f64();

    let recorded: Arc<Mutex<Vec<StateSample>>> = Arc::default();
    let done = Arc::new(AtomicBool::new(false));
    let recorder = {
        // every package, not the newest: a recorder woken late would otherwise skip the
        // packages in between, and the gap would read as the robot cutting across the path
        let (rec, done, mut rx) = (recorded.clone(), done.clone(), rt.control.subscribe_all());
        tokio::spawn(async move {
            while !done.load(Ordering::Acquire) {
                let s = match rx.recv().await {
                    Ok(s) => s.data,
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!("execute: the recorder lost {n} state packages");
                        continue;
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => break,
                };
                if let Ok(mut r) = rec.lock() {
                    r.push(StateSample {
                        time: s.timestamp,
                        actual_q: s.actual_q,
                        safety_mode: s.safety_mode,
                    });
                }
            }
        })
    };
    let result = stream_program(rt, trajectory, dt, abort).await;
    // let the recorder see the robot at rest after the stop
    tokio::time::sleep(Duration::from_millis(50)).await;
    done.store(true, Ordering::Release);
    let _ = tokio::time::timeout(Duration::from_millis(200), recorder).await;
    let recorded = recorded.lock().map(|r| r.clone()).unwrap_or_default();
    let report = result?;
    Ok(Streamed {
        report,
        approach_s,
        recorded,
    })
}

async fn stream_program(
    rt: &CellRuntime,
    trajectory: &[[f64; 6]],
    dt: f64,
    abort: &watch::Receiver<bool>,
) -> Result<StreamReport, JobError> {
    let traj = JointTrajectory::new(dt, trajectory.to_vec())
        .map_err(|e| JobError::Program(e.to_string()))?;
    let servo = rt
        .control
        .servo(ServoParams {
            time: dt,
            lookahead: rt.limits.servo_lookahead,
            gain: rt.limits.servo_gain,
        })
        .await
        .map_err(|e| motion_error(Stage::Execute, e))?;
    // One stream over the whole program: an abort is a flag the loop checks every cycle.
    let stop_flag = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (flag, mut abort) = (stop_flag.clone(), abort.clone());
        tokio::spawn(async move {
            if abort.wait_for(|a| *a).await.is_ok() {
                flag.store(true, Ordering::Release);
            }
        })
    };
    let opts = StreamOptions {
        period: Duration::from_secs_f64(dt),
        hold_cycles: HOLD_CYCLES,
        stop: Some(stop_flag),
        ..Default::default()
    };
    let (servo, res) = stream_trajectory(servo, traj, opts).await;
    watcher.abort();
    let (total, failure) = match res {
        Ok(r) => (r, None),
        Err((ControlError::StreamStopped { .. }, r)) => {
            (r, Some(JobError::Aborted(Stage::Execute)))
        }
        Err((e, r)) => (r, Some(motion_error(Stage::Execute, e))),
    };
    let stop = servo.stop(STOP_ACC).await;
    if let Ok(seq) = stop {
        let mut rx = rt.control.subscribe();
        let _ = tokio::time::timeout(
            Duration::from_secs(1),
            rx.wait_for(|s| seq_reached(s.data.ack_seq, seq)),
        )
        .await;
    }
    if let Some(e) = failure {
        return Err(e);
    }
    stop.map_err(|e| motion_error(Stage::Execute, e))?;
    Ok(total)
}

fn max_abs<const N: usize>(v: &[f64; N]) -> f64 {
    v.iter().map(|x| x.abs()).fold(0.0, f64::max)
}

fn euclidean<const N: usize>(v: &[f64; N]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn diff<const N: usize>(a: &[f64; N], b: &[f64; N]) -> [f64; N] {
    std::array::from_fn(|k| a[k] - b[k])
}

/// Distance (under `norm`) from `p` to the segment `a`–`b` (orthogonal projection).
fn segment_distance<const N: usize>(
    p: &[f64; N],
    a: &[f64; N],
    b: &[f64; N],
    norm: fn(&[f64; N]) -> f64,
) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..N {
        num += (p[k] - a[k]) * (b[k] - a[k]);
        den += (b[k] - a[k]).powi(2);
    }
    let t = if den > 0.0 {
        (num / den).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c: [f64; N] = std::array::from_fn(|k| a[k] + t * (b[k] - a[k]));
    norm(&diff(p, &c))
}

/// Largest distance from a point of `from` to the polyline `to`, both traversed in order: the
/// match only moves forward, within `window` segments of the previous one, so a path that
/// crosses itself is not matched against a later pass. Independent of timing (servo lag) and of
/// which state packages were seen.
fn polyline_error<const N: usize>(
    from: &[[f64; N]],
    to: &[[f64; N]],
    window: usize,
    norm: fn(&[f64; N]) -> f64,
) -> f64 {
    if to.is_empty() {
        return f64::INFINITY;
    }
    let mut j = 0usize;
    let mut worst = 0.0f64;
    let mut dist: Vec<f64> = Vec::with_capacity(window.min(to.len()));
    for p in from {
        let end = (j + window).min(to.len() - 1);
        dist.clear();
        dist.push(norm(&diff(p, &to[j])));
        for jj in j..end {
            dist.push(segment_distance(p, &to[jj], &to[jj + 1], norm));
        }
        let best = dist.iter().copied().fold(f64::INFINITY, f64::min);
        // The earliest segment as close as the best one (within MATCH_TOL) is the match: a path
        // that comes back over itself (out and back, a raster) passes the same point again
        // later, and jumping to that later pass would leave everything in between unmatched.
        let first = dist
            .iter()
            .position(|&d| d <= best + MATCH_TOL)
            .unwrap_or(0);
        j = (j + first.saturating_sub(1)).min(to.len() - 1);
        worst = worst.max(best);
    }
    worst
}

/// Distances this close to the best match count as the same match (rad or m): far below the
/// tracking limits, far above rounding.
const MATCH_TOL: f64 = 1e-6;

/// [`polyline_error`] of joint paths, largest joint difference (rad).
pub fn path_error(from: &[[f64; 6]], to: &[[f64; 6]], window: usize) -> f64 {
    polyline_error(from, to, window, max_abs)
}

/// [`polyline_error`] of point paths, Euclidean distance (m).
pub fn path_error_euclidean(from: &[[f64; 3]], to: &[[f64; 3]], window: usize) -> f64 {
    polyline_error(from, to, window, euclidean)
}

/// Monitor: protective stops seen, tracking error against `limits`.
pub fn monitor(
    streamed: Streamed,
    trajectory: &[[f64; 6]],
    limits: &JobLimits,
) -> Result<Execution, JobError> {
    let rec = &streamed.recorded;
    if let Some(s) = rec.iter().find(|s| s.safety_mode == 3) {
        return Err(JobError::ProtectiveStop {
            stage: Stage::Monitor,
            message: format!("seen at controller time {:.3} s", s.time),
        });
    }
    let actual: Vec<[f64; 6]> = rec.iter().map(|s| s.actual_q).collect();
    let window = 500;
    let tracking = path_error(&actual, trajectory, window);
    let coverage = path_error(trajectory, &actual, window);
    let final_error = match (actual.last(), trajectory.last()) {
        (Some(a), Some(b)) => max_abs(&diff(a, b)),
        _ => f64::INFINITY,
    };
    let limit = limits.max_tracking_error_rad;
    let worst = tracking.max(coverage);
    // NaN (no samples to compare) fails too.
    if worst.is_nan() || worst > limit {
        // which way the paths differ, and whether the recording has a hole, tell a robot that
        // left its path from a recorder that missed part of it
        let gap = rec
            .windows(2)
            .map(|w| w[1].time - w[0].time)
            .fold(0.0, f64::max);
        tracing::warn!(
            "monitor: actual→commanded {tracking:.5} rad, commanded→actual {coverage:.5} rad, \
             {} state samples, largest gap between them {gap:.4} s",
            rec.len()
        );
        return Err(JobError::Tracking {
            error_rad: worst,
            limit_rad: limit,
        });
    }
    Ok(Execution {
        stream: streamed.report,
        tracking_error_rad: tracking,
        coverage_error_rad: coverage,
        final_error_rad: final_error,
        state_samples: rec.len(),
        recorded: streamed.recorded,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_out_and_back_path_is_matched_pass_by_pass() {
        // 0 → 0.1 → 0 on joint 0, at rest at both ends (the same point twice), sampled finely
        // as commanded and coarsely as the robot reports it. Each pass carries its own tiny
        // offset on joint 1 (0.1 µrad), so the later pass is the nearer one for half the
        // points: a matcher that jumps to it leaves the rest of the path unmatched.
        let leg = |n: usize, out: f64, back: f64| -> Vec<[f64; 6]> {
            let q = |i: usize, o: f64| [0.1 * i as f64 / n as f64, o, 0.0, 0.0, 0.0, 0.0];
            let mut v: Vec<[f64; 6]> = (0..=n).map(|i| q(i, out)).collect();
            v.extend((0..=n).rev().map(|i| q(i, back)));
            v
        };
        let mut commanded = vec![[0.0; 6]; 50];
        commanded.extend(leg(200, 0.0, 1e-7));
        commanded.extend(vec![[0.0; 6]; 100]);
        let mut actual = vec![[0.0; 6]; 20];
        actual.extend(leg(37, 1e-7, 0.0));
        actual.extend(vec![[0.0; 6]; 30]);
        assert!(path_error(&actual, &commanded, 500) < 1e-6);
        assert!(path_error(&commanded, &actual, 500) < 1e-6);
        // a robot that turned back 0.02 rad early leaves the tip of the commanded path uncovered
        let short: Vec<[f64; 6]> = actual
            .iter()
            .map(|q| [q[0].min(0.08), q[1], 0.0, 0.0, 0.0, 0.0])
            .collect();
        assert!((path_error(&commanded, &short, 500) - 0.02).abs() < 1e-6);
        assert!(path_error(&short, &commanded, 500) < 1e-6);
    }

    #[test]
    fn path_error_is_zero_on_the_path_and_measures_offsets() {
        let line: Vec<[f64; 6]> = (0..=100)
            .map(|i| [i as f64 * 0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
            .collect();
        // resampled along the same line: no error, whatever the sampling
        let resampled: Vec<[f64; 6]> = (0..=37)
            .map(|i| [i as f64 / 37.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .collect();
        assert!(path_error(&resampled, &line, 50) < 1e-12);
        // offset by 2 mrad on joint 2
        let off: Vec<[f64; 6]> = line
            .iter()
            .map(|q| [q[0], 0.0, 0.002, 0.0, 0.0, 0.0])
            .collect();
        assert!((path_error(&off, &line, 50) - 0.002).abs() < 1e-12);
        // stopping short leaves the end uncovered by 0.5 rad
        let short = &line[..51];
        assert!(path_error(short, &line, 50) < 1e-12);
        assert!((path_error(&line, short, 50) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn euclidean_path_error_of_a_corner() {
        // an L-shaped path, and one that cuts the corner at 45°, 1 cm from it
        let l = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]];
        let cut = [
            [0.0, 0.0, 0.0],
            [0.99, 0.0, 0.0],
            [1.0, 0.01, 0.0],
            [1.0, 1.0, 0.0],
        ];
        let e = path_error_euclidean(&cut, &l, 10);
        assert!(e < 1e-12, "{e}"); // every cut point lies on the L (the vertices do)
                                   // the corner itself is 1/√2 cm from the cut
        let c = path_error_euclidean(&l, &cut, 10);
        assert!((c - 0.01 / 2f64.sqrt()).abs() < 1e-12, "{c}");
    }
}
