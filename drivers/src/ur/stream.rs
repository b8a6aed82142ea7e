//! Servo streaming: a time-parameterized joint trajectory streamed with `servoj` at 500 Hz from
//! a deadline-driven loop on a dedicated thread. Everything the loop needs is allocated before
//! it starts; the loop itself does not allocate. Late cycles (woken after the deadline by more
//! than a threshold), missed cycles (a whole period skipped) and underruns (a robot cycle that
//! applied no new setpoint) are counted and reported, with the period error and the
//! setpoint → acknowledge latency.
//!
//! The loop's thread asks for real-time scheduling (`SCHED_FIFO`, [`StreamOptions::
//! realtime_priority`]), as real-time robot clients do, so that ordinary processes cannot take
//! the core between deadlines; its previous scheduling is restored when the loop ends.

use super::control::{ControlError, ServoStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Joint samples at a fixed time step, from t = 0 (first sample) to (n-1)·dt (last sample).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTrajectory {
    pub dt: f64,
    pub q: Vec<[f64; 6]>,
}

impl JointTrajectory {
    pub fn new(dt: f64, q: Vec<[f64; 6]>) -> Result<Self, ControlError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ControlError::InvalidArgument(format!(
                "trajectory dt must be > 0, got {dt}"
            )));
        }
        if q.is_empty() {
            return Err(ControlError::InvalidArgument("empty trajectory".into()));
        }
        if let Some(i) = q.iter().position(|s| s.iter().any(|x| !x.is_finite())) {
            return Err(ControlError::InvalidArgument(format!(
                "trajectory sample {i} is not finite"
            )));
        }
        Ok(JointTrajectory { dt, q })
    }

    pub fn duration(&self) -> f64 {
        (self.q.len() - 1) as f64 * self.dt
    }

    /// Linear interpolation at time `t` (clamped to the ends). Does not allocate.
    pub fn sample(&self, t: f64) -> [f64; 6] {
        if t <= 0.0 {
            return self.q[0];
        }
        let x = t / self.dt;
        let i = x.floor() as usize;
        if i + 1 >= self.q.len() {
            return self.q[self.q.len() - 1];
        }
        let f = x - i as f64;
        let (a, b) = (&self.q[i], &self.q[i + 1]);
        std::array::from_fn(|k| a[k] + f * (b[k] - a[k]))
    }
}

/// Settings of the streaming loop.
#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// Control period, 2 ms for 500 Hz.
    pub period: Duration,
    /// The loop sleeps until this long before each deadline, then spins.
    pub spin: Duration,
    /// A cycle that starts later than this after its deadline counts as late.
    pub late_threshold: Duration,
    /// Extra cycles holding the last sample, so the robot settles on it.
    pub hold_cycles: usize,
    /// `SCHED_FIFO` priority for the loop's thread (1-99; Linux's own per-CPU threads use 99);
    /// `None` keeps the thread's scheduling. When the OS refuses (no `CAP_SYS_NICE` or
    /// `RLIMIT_RTPRIO`), the loop runs at normal priority, logs a warning and the report says so.
    pub realtime_priority: Option<i32>,
    /// What a wake-up a whole period or more late does to the rest of the trajectory.
    pub on_late: LatePolicy,
    /// Set by the caller to end the stream before the trajectory does (an operator's abort):
    /// the loop checks it every cycle and ends with [`ControlError::StreamStopped`]. One stream
    /// over a whole program with this flag, rather than a stream per chunk with a check between
    /// them, leaves no gap between chunks in which no setpoint is written: servoj would hold
    /// the last one, the robot would stop short at speed and then restart, and at the joints'
    /// acceleration limits it would leave the path.
    pub stop: Option<Arc<AtomicBool>>,
}

/// What the loop does after it wakes up one or more whole periods late (a stalled host).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LatePolicy {
    /// Write the next sample and move every later deadline back by the delay: the robot pauses
    /// on the path and the trajectory ends that much later. `servoj` holds the last setpoint
    /// while none comes, so this keeps the TCP on the programmed path (what a process path such
    /// as a spray pass needs); it is also what ur_rtde's `initPeriod`/`waitPeriod` loop does.
    #[default]
    Delay,
    /// Skip the samples whose deadlines passed and write the one due now: the timing is kept,
    /// but the robot goes straight from where it held to the new setpoint, cutting across a
    /// curved path.
    Skip,
}

/// What one late wake-up does: deadlines counted missed, samples skipped, deadlines moved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Late {
    missed: u64,
    skip: u64,
    shift: u64,
}

impl LatePolicy {
    /// For a wake-up `lateness` after its deadline, with `remaining` samples after the one due.
    fn apply(self, lateness: Duration, period: Duration, remaining: u64) -> Late {
        let passed = (lateness.as_nanos() / period.as_nanos()) as u64;
        match self {
            // the next sample goes now; every later deadline moves back by the passed ones
            LatePolicy::Delay => Late {
                missed: passed,
                skip: 0,
                shift: passed,
            },
            // the samples whose deadlines passed are dropped, but the last one is always written
            LatePolicy::Skip => {
                let skip = passed.min(remaining);
                Late {
                    missed: skip,
                    skip,
                    shift: 0,
                }
            }
        }
    }
}

impl StreamOptions {
    /// Checks the settings before anything moves.
    pub fn validate(&self) -> Result<(), ControlError> {
        if self.period.is_zero() {
            return Err(ControlError::InvalidArgument(
                "stream period must be > 0".into(),
            ));
        }
        if let Some(p) = self.realtime_priority {
            if !(1..=99).contains(&p) {
                return Err(ControlError::InvalidArgument(format!(
                    "realtime_priority must be 1-99 (SCHED_FIFO), got {p}"
                )));
            }
        }
        Ok(())
    }
}

impl Default for StreamOptions {
    fn default() -> Self {
        StreamOptions {
            period: Duration::from_micros(2000),
            spin: Duration::from_micros(300),
            late_threshold: Duration::from_micros(100),
            hold_cycles: 10,
            realtime_priority: Some(80),
            on_late: LatePolicy::Delay,
            stop: None,
        }
    }
}

/// Summary statistics in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Stats {
    pub count: usize,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
}

impl Stats {
    /// Sorts `v` in place.
    pub fn of(v: &mut [f64]) -> Stats {
        if v.is_empty() {
            return Stats::default();
        }
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Stats {
            count: v.len(),
            p50: q(0.5),
            p99: q(0.99),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

/// What a stream did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StreamReport {
    /// Setpoints written.
    pub cycles: u64,
    /// Cycles whose start was later than `late_threshold` after the deadline.
    pub late_cycles: u64,
    /// Deadlines passed over because the loop woke a whole period or more late. Under
    /// [`LatePolicy::Delay`] their samples are still written, later; under
    /// [`LatePolicy::Skip`] they are dropped.
    pub missed_cycles: u64,
    /// Robot cycles (RTDE packages) in which the applied setpoint did not advance.
    pub underruns: u64,
    /// |actual − nominal| interval between consecutive writes, µs.
    pub period_error_us: Stats,
    /// Start of a cycle after its deadline, µs.
    pub wake_latency_us: Stats,
    /// Setpoint write → acknowledgement seen in the RTDE state, µs.
    pub ack_latency_us: Stats,
    /// The same in control periods.
    pub ack_latency_cycles: Stats,
    /// The error that ended the stream early, if any.
    pub error: Option<String>,
    pub seconds: f64,
    /// The `SCHED_FIFO` priority the loop ran at; `None` when not asked for or refused.
    pub realtime_priority: Option<i32>,
}

const RING: usize = 1024;

/// Pre-allocated streaming loop.
pub struct ServoStreamer {
    opts: StreamOptions,
    period_err: Vec<f64>,
    wake: Vec<f64>,
    ack_us: Vec<f64>,
    sent_at: Vec<Option<Instant>>,
    sent_seq: Vec<i32>,
    cycles: u64,
    late: u64,
    missed: u64,
    underruns: u64,
    seconds: f64,
    realtime_priority: Option<i32>,
}

impl ServoStreamer {
    /// Allocates for a trajectory of `duration` seconds.
    pub fn new(duration: f64, opts: StreamOptions) -> Self {
        let n = (duration / opts.period.as_secs_f64()).ceil() as usize + opts.hold_cycles + 2;
        ServoStreamer {
            period_err: Vec::with_capacity(n),
            wake: Vec::with_capacity(n),
            ack_us: Vec::with_capacity(n),
            sent_at: vec![None; RING],
            sent_seq: vec![0; RING],
            cycles: 0,
            late: 0,
            missed: 0,
            underruns: 0,
            seconds: 0.0,
            realtime_priority: None,
            opts,
        }
    }

    /// Runs the loop on the calling thread (which must not be a tokio runtime thread): writes
    /// `traj` sampled at the control period, deadline by deadline. Does not allocate.
    pub fn run(
        &mut self,
        handle: &tokio::runtime::Handle,
        servo: &mut ServoStream,
        traj: &JointTrajectory,
    ) -> Result<(), ControlError> {
        self.opts.validate()?;
        self.realtime_priority = None;
        let previous = match self.opts.realtime_priority {
            Some(p) => match realtime::enter(p) {
                Ok(previous) => {
                    self.realtime_priority = Some(p);
                    Some(previous)
                }
                Err(e) => {
                    tracing::warn!(target: "ur_stream", "SCHED_FIFO {p} refused ({e}); streaming at normal priority");
                    None
                }
            },
            None => None,
        };
        let t0 = Instant::now();
        let r = self.run_inner(handle, servo, traj);
        self.seconds = t0.elapsed().as_secs_f64();
        if let Some(previous) = previous {
            realtime::leave(previous);
        }
        r
    }

    fn run_inner(
        &mut self,
        handle: &tokio::runtime::Handle,
        servo: &mut ServoStream,
        traj: &JointTrajectory,
    ) -> Result<(), ControlError> {
        let period = self.opts.period;
        let p_s = period.as_secs_f64();
        let total = (traj.duration() / p_s).ceil() as u64 + self.opts.hold_cycles as u64 + 1;
        let start = Instant::now() + period;
        let mut k: u64 = 0;
        // deadlines passed over by a late wake-up under `LatePolicy::Delay`
        let mut shifted: u64 = 0;
        let mut prev_write: Option<Instant> = None;
        let mut last_pkg = servo.state().seq;
        let mut last_ack = servo.state().data.servo_ack;
        let mut first_seq: Option<i32> = None;
        while k < total {
            if self
                .opts
                .stop
                .as_ref()
                .is_some_and(|s| s.load(Ordering::Acquire))
            {
                return Err(ControlError::StreamStopped { written: k });
            }
            let deadline = start + period.mul_f64((k + shifted) as f64);
            // sleep coarsely, then spin to the deadline
            let now = Instant::now();
            if deadline > now + self.opts.spin {
                std::thread::sleep(deadline - now - self.opts.spin);
            }
            while Instant::now() < deadline {
                std::hint::spin_loop();
            }
            let woke = Instant::now();
            let lateness = woke - deadline;
            let late = self.opts.on_late.apply(lateness, period, total - 1 - k);
            self.missed += late.missed;
            shifted += late.shift;
            k += late.skip;
            if lateness > self.opts.late_threshold {
                self.late += 1;
            }
            if self.wake.len() < self.wake.capacity() {
                self.wake.push(lateness.as_secs_f64() * 1e6);
            }
            let q = traj.sample(k as f64 * p_s);
            let t_write = Instant::now();
            let seq = servo.set_blocking(handle, &q)?;
            first_seq.get_or_insert(seq);
            let slot = (seq as u32 as usize) % RING;
            self.sent_at[slot] = Some(t_write);
            self.sent_seq[slot] = seq;
            if let Some(p) = prev_write {
                let err = ((t_write - p).as_secs_f64() - p_s).abs() * 1e6;
                if self.period_err.len() < self.period_err.capacity() {
                    self.period_err.push(err);
                }
            }
            prev_write = Some(t_write);
            self.cycles += 1;

            // what the robot applied
            let snap = servo.state();
            if snap.seq != last_pkg {
                let ack = snap.data.servo_ack;
                let started = first_seq.is_some_and(|f| ack.wrapping_sub(f) >= 0);
                if ack != last_ack {
                    let slot = (ack as u32 as usize) % RING;
                    if self.sent_seq[slot] == ack {
                        if let Some(t) = self.sent_at[slot].take() {
                            let lat = snap.received.saturating_duration_since(t).as_secs_f64();
                            if self.ack_us.len() < self.ack_us.capacity() {
                                self.ack_us.push(lat * 1e6);
                            }
                        }
                    }
                } else if started && seq.wrapping_sub(ack) > 0 {
                    self.underruns += 1;
                }
                last_ack = ack;
                last_pkg = snap.seq;
                if snap.data.error_code == super::control::error_code::SERVO_TIMEOUT {
                    return Err(ControlError::ServoTimeout);
                }
                if snap.data.safety_mode == 3 {
                    return Err(ControlError::ProtectiveStop(
                        super::SafetyMode::ProtectiveStop,
                    ));
                }
                if snap.data.error_code == super::control::error_code::WATCHDOG {
                    return Err(ControlError::WatchdogStopped(servo.watchdog_timeout()));
                }
            }
            k += 1;
        }
        Ok(())
    }

    pub fn report(&self) -> StreamReport {
        let p = self.opts.period.as_secs_f64() * 1e6;
        let mut cyc: Vec<f64> = self.ack_us.iter().map(|x| x / p).collect();
        StreamReport {
            cycles: self.cycles,
            late_cycles: self.late,
            missed_cycles: self.missed,
            underruns: self.underruns,
            period_error_us: Stats::of(&mut self.period_err.clone()),
            wake_latency_us: Stats::of(&mut self.wake.clone()),
            ack_latency_us: Stats::of(&mut self.ack_us.clone()),
            ack_latency_cycles: Stats::of(&mut cyc),
            error: None,
            seconds: self.seconds,
            realtime_priority: self.realtime_priority,
        }
    }
}

/// Per-thread real-time scheduling through pthreads. Written by hand over `libc`: the
/// scheduling crates set process-wide policy or need a thread handle of their own. Public for
/// the simulated controller's threads, which stand for a real-time controller.
pub mod realtime {
    /// A thread's scheduling before [`enter`], for [`leave`].
    pub struct Previous {
        policy: libc::c_int,
        param: libc::sched_param,
    }

    /// Puts the calling thread under `SCHED_FIFO` at `priority`.
    pub fn enter(priority: i32) -> std::io::Result<Previous> {
        // SAFETY: pthread_self is always valid for the calling thread; the out-pointers point
        // at live locals.
        unsafe {
            let me = libc::pthread_self();
            let mut policy = 0;
            let mut param: libc::sched_param = std::mem::zeroed();
            let e = libc::pthread_getschedparam(me, &mut policy, &mut param);
            if e != 0 {
                return Err(std::io::Error::from_raw_os_error(e));
            }
            let mut rt: libc::sched_param = std::mem::zeroed();
            rt.sched_priority = priority;
            let e = libc::pthread_setschedparam(me, libc::SCHED_FIFO, &rt);
            if e != 0 {
                return Err(std::io::Error::from_raw_os_error(e));
            }
            Ok(Previous { policy, param })
        }
    }

    /// Restores the calling thread's scheduling from before [`enter`].
    pub fn leave(previous: Previous) {
        // SAFETY: as in `enter`; restoring a policy the thread had cannot be refused.
        unsafe {
            libc::pthread_setschedparam(libc::pthread_self(), previous.policy, &previous.param);
        }
    }

    /// The calling thread's policy and priority.
    #[cfg(test)]
    pub fn current() -> (libc::c_int, i32) {
        // SAFETY: as in `enter`.
        unsafe {
            let mut policy = 0;
            let mut param: libc::sched_param = std::mem::zeroed();
            libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param);
            (policy, param.sched_priority)
        }
    }
}

/// Streams `traj` through `servo` on a dedicated thread and returns the stream (for a stop) and
/// the report; on an error the report says what happened before it.
pub async fn stream_trajectory(
    mut servo: ServoStream,
    traj: JointTrajectory,
    opts: StreamOptions,
) -> (
    ServoStream,
    Result<StreamReport, (ControlError, StreamReport)>,
) {
    let handle = tokio::runtime::Handle::current();
    let (tx, rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("servo-stream".into())
        .spawn(move || {
            let mut s = ServoStreamer::new(traj.duration(), opts);
            let r = s.run(&handle, &mut servo, &traj);
            let mut rep = s.report();
            let out = match r {
                Ok(()) => Ok(rep),
                Err(e) => {
                    rep.error = Some(e.to_string());
                    Err((e, rep))
                }
            };
            let _ = tx.send((servo, out));
        })
        .expect("spawn the streaming thread");
    rx.await.expect("streaming thread ended without a result")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_wake_up_delays_the_rest_or_skips_ahead_as_chosen() {
        let period = Duration::from_millis(2);
        // 9.5 ms late: four whole deadlines passed
        let late = Duration::from_micros(9500);
        assert_eq!(
            LatePolicy::Delay.apply(late, period, 100),
            Late {
                missed: 4,
                skip: 0,
                shift: 4
            }
        );
        assert_eq!(
            LatePolicy::Skip.apply(late, period, 100),
            Late {
                missed: 4,
                skip: 4,
                shift: 0
            }
        );
        // skipping never passes the last sample; delaying never drops one
        assert_eq!(LatePolicy::Skip.apply(late, period, 2).skip, 2);
        assert_eq!(LatePolicy::Delay.apply(late, period, 2).shift, 4);
        // under a period late is on time for both
        let small = Duration::from_micros(1999);
        for p in [LatePolicy::Delay, LatePolicy::Skip] {
            assert_eq!(
                p.apply(small, period, 100),
                Late {
                    missed: 0,
                    skip: 0,
                    shift: 0
                }
            );
        }
    }

    #[test]
    fn options_out_of_range_are_refused_before_streaming() {
        assert!(StreamOptions::default().validate().is_ok());
        for p in [0, 100, -5] {
            let o = StreamOptions {
                realtime_priority: Some(p),
                ..Default::default()
            };
            let e = o.validate().unwrap_err().to_string();
            assert!(e.contains("realtime_priority must be 1-99"), "{e}");
        }
        let o = StreamOptions {
            period: Duration::ZERO,
            ..Default::default()
        };
        assert!(o.validate().is_err());
    }

    /// Entering sets SCHED_FIFO at the priority, leaving restores what the thread had. Where the
    /// OS refuses real-time scheduling, the refusal must be a permission error.
    #[test]
    fn realtime_scheduling_is_entered_and_restored() {
        std::thread::spawn(|| {
            let before = realtime::current();
            match realtime::enter(10) {
                Ok(previous) => {
                    assert_eq!(realtime::current(), (libc::SCHED_FIFO, 10));
                    realtime::leave(previous);
                    assert_eq!(realtime::current(), before);
                }
                Err(e) => assert_eq!(e.raw_os_error(), Some(libc::EPERM), "{e}"),
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn sampling_is_exact_at_knots_and_linear_between() {
        let t = JointTrajectory::new(0.01, vec![[0.0; 6], [1.0; 6], [3.0; 6]]).unwrap();
        assert_eq!(t.duration(), 0.02);
        assert_eq!(t.sample(0.0), [0.0; 6]);
        assert_eq!(t.sample(0.01), [1.0; 6]);
        assert!((t.sample(0.015)[3] - 2.0).abs() < 1e-12);
        assert_eq!(t.sample(1.0), [3.0; 6]);
        assert_eq!(t.sample(-1.0), [0.0; 6]);
        assert!(JointTrajectory::new(0.0, vec![[0.0; 6]]).is_err());
        assert!(JointTrajectory::new(0.01, vec![]).is_err());
        assert!(JointTrajectory::new(0.01, vec![[f64::NAN; 6]]).is_err());
    }

    #[test]
    fn stats_percentiles() {
        let mut v: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        let s = Stats::of(&mut v);
        assert_eq!(s.max, 100.0);
        assert_eq!(s.p50, 51.0);
        assert_eq!(s.p99, 99.0);
        assert_eq!(Stats::of(&mut []).count, 0);
    }
}
