//! The timed program ([`Trajectory`]): the motions between the plan's rest points, each timed
//! on its own ([`crate::timing`]: the spline through its samples, time-optimal, at rest at both
//! ends), the rests of the dwells in between, and the program's I/O actions at their times
//! ([`TimedEvent`]), so that execution can fire them at the right servo sample.
//!
//! Every motion and every rest lasts a whole number of sample periods, so the servo samples of
//! the whole trajectory are the samples of its parts put end to end, and a rest point is exactly
//! on a sample. A dwell is rounded up to whole periods (the controller runs in periods of the
//! same length; a dwell that is a multiple of the period, as in practice, is kept exactly).

use super::EventKind;
use crate::timing::{Samples, TimedPath};
use serde::Serialize;

/// One motion between two rest points: plan samples `first..=last`, starting at `start`.
#[derive(Debug, Clone)]
pub struct TimedPiece {
    pub timed: TimedPath,
    pub first: usize,
    pub last: usize,
    /// Start time in the whole trajectory (s), a whole number of periods.
    pub start: f64,
}

/// The arm at rest at plan sample `sample` from `start` for `seconds` (a dwell).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rest {
    pub step: usize,
    pub sample: usize,
    pub start: f64,
    pub seconds: f64,
}

/// An I/O action or dwell of the program at its time: `time` (s) and `tick`, the index of the
/// servo sample it belongs to (`time = tick · dt` at rest points).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TimedEvent {
    pub step: usize,
    /// The plan sample it happens at.
    pub sample: usize,
    pub time: f64,
    pub tick: usize,
    #[serde(flatten)]
    pub kind: EventKind,
}

/// The timed program: its motions and rests in time order.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub pieces: Vec<TimedPiece>,
    pub rests: Vec<Rest>,
    /// Total duration (s), a whole number of periods.
    pub duration: f64,
    /// Sample period (s).
    pub dt: f64,
    /// Largest |velocity| / vmax and |acceleration| / amax over all motions.
    pub max_velocity_ratio: f64,
    pub max_acceleration_ratio: f64,
    /// The joints at the start (the trajectory may consist of rests only).
    pub start_q: Vec<f64>,
}

/// Whole sample periods in `t` (s), for values that are whole periods up to rounding.
pub(crate) fn periods(t: f64, dt: f64) -> usize {
    (t / dt).round() as usize
}

impl Trajectory {
    /// Number of servo samples: `duration / dt + 1`.
    pub fn sample_count(&self) -> usize {
        periods(self.duration, self.dt) + 1
    }

    /// All samples `t = k · dt`, `k = 0..=K`: the first at the start and the last at the end,
    /// both at rest; during a rest the position holds with zero velocity and acceleration.
    pub fn sample(&self) -> Samples {
        let dof = self.start_q.len();
        let mut out = Samples {
            dt: self.dt,
            q: Vec::with_capacity(self.sample_count()),
            qd: Vec::with_capacity(self.sample_count()),
            qdd: Vec::with_capacity(self.sample_count()),
        };
        let hold = |out: &mut Samples, q: &[f64], n: usize| {
            for _ in 0..n {
                out.q.push(q.to_vec());
                out.qd.push(vec![0.0; dof]);
                out.qdd.push(vec![0.0; dof]);
            }
        };
        hold(&mut out, &self.start_q, 1);
        // Pieces and rests in time order (a rest at a piece's start comes first).
        let (mut p, mut r) = (0, 0);
        while p < self.pieces.len() || r < self.rests.len() {
            let rest_first = r < self.rests.len()
                && (p >= self.pieces.len() || self.rests[r].start <= self.pieces[p].start + 1e-12);
            if rest_first {
                let q = out
                    .q
                    .last()
                    .cloned()
                    .unwrap_or_else(|| self.start_q.clone());
                hold(&mut out, &q, periods(self.rests[r].seconds, self.dt));
                r += 1;
            } else {
                let s = self.pieces[p].timed.sample();
                // Its first sample is the previous part's last one.
                out.q.extend(s.q.into_iter().skip(1));
                out.qd.extend(s.qd.into_iter().skip(1));
                out.qdd.extend(s.qdd.into_iter().skip(1));
                p += 1;
            }
        }
        out
    }
}
