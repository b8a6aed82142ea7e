//! Time parameterization of joint paths under velocity and acceleration limits.
//!
//! The path is the natural cubic spline through the waypoints with chord-length knots
//! ([`JointSpline`]); the motion "ends at rest" (zero path speed, hence zero joint velocity, at
//! both ends); the speed along it is time-optimal for the joint velocity
//! and acceleration limits (and optional velocity-type constraints such as a TCP speed), found by
//! TOPP-RA ([`toppra`](self) module docs) on a grid that contains every knot; the result is made
//! to respect the limits between grid points as well and sampled at a fixed period (500 Hz by
//! default) with the first sample at the start and the last one exactly at the end.
//!
//! ```
//! use programs::timing::{time_waypoints, JointLimits, TimingOptions};
//! let waypoints = vec![vec![0.0, 0.0], vec![0.5, 0.2], vec![1.0, -0.3]];
//! let limits = JointLimits { vmax: vec![1.0, 1.0], amax: vec![2.0, 2.0] };
//! let timed = time_waypoints(&waypoints, &limits, &TimingOptions::default()).unwrap();
//! let samples = timed.sample();
//! assert_eq!(samples.q.len(), (timed.duration / 0.002).round() as usize + 1);
//! ```

use crate::robot::{JointId, Robot};

mod profile;
pub mod spline;
pub mod toppra;

pub use spline::{JointSpline, DUPLICATE_TOLERANCE};
pub use toppra::PathVelocityConstraint;

/// Why a path could not be timed. Every variant names the offending item.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TimingError {
    #[error("waypoints: need at least 2 waypoints, got {got}")]
    TooFewWaypoints { got: usize },
    #[error("waypoints[{index}]: a waypoint needs at least one joint value")]
    EmptyWaypoint { index: usize },
    #[error("waypoints[{index}]: has {got} joint values, expected {expected} (like waypoints[0])")]
    WaypointLength {
        index: usize,
        expected: usize,
        got: usize,
    },
    #[error("waypoints[{index}][{joint}]: joint value must be finite, got {value}")]
    NonFiniteWaypoint {
        index: usize,
        joint: usize,
        value: f64,
    },
    #[error("waypoints: all waypoints are the same configuration, the path has zero length")]
    ZeroLengthPath,
    #[error("{field}: has {got} values, expected one per joint ({expected})")]
    LimitLength {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{field}[{joint}]: limit must be finite and > 0, got {value}")]
    BadLimit {
        field: &'static str,
        joint: usize,
        value: f64,
    },
    #[error("options: {0}")]
    BadOption(String),
    #[error("extra constraint at s = {s}: needs finite a and c >= 0, got a = {a}, c = {c}")]
    BadExtraConstraint { s: f64, a: f64, c: f64 },
    #[error("no admissible speed profile: the limits cannot be met at path position s = {s}")]
    Infeasible { s: f64 },
    #[error("the path speed is forced to zero at path position s = {s}: the end is never reached")]
    Stuck { s: f64 },
    #[error("duration {duration} s would need {samples} samples, more than the allowed {max}")]
    TooManySamples {
        duration: f64,
        samples: f64,
        max: usize,
    },
}

/// Per-joint limits, rad/s and rad/s², in the joint order of the waypoints.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    pub vmax: Vec<f64>,
    pub amax: Vec<f64>,
}

impl JointLimits {
    /// The velocity limit the robot description gives each of `joints` (π rad/s for one that
    /// gives none, or a limit that is not finite and positive) and `amax` for every joint: URDF
    /// has no acceleration limits.
    pub fn from_robot(robot: &Robot, joints: &[JointId], amax: f64) -> JointLimits {
        let vmax: Vec<f64> = joints
            .iter()
            .map(|&j| {
                robot.joints[j]
                    .limits
                    .map(|l| l.velocity)
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .unwrap_or(std::f64::consts::PI)
            })
            .collect();
        JointLimits {
            amax: vec![amax; vmax.len()],
            vmax,
        }
    }

    /// These limits with every velocity limit at most `vmax` (rad/s). A `vmax` that is not a
    /// positive number replaces every limit, so that [`validate`](Self::validate) refuses it
    /// instead of it being ignored (`f64::min` would drop a NaN).
    pub fn with_max_velocity(mut self, vmax: f64) -> JointLimits {
        for v in &mut self.vmax {
            *v = if vmax > 0.0 { v.min(vmax) } else { vmax };
        }
        self
    }

    /// Check lengths against `dof` and that every limit is finite and positive.
    pub fn validate(&self, dof: usize) -> Result<(), TimingError> {
        for (field, v) in [("vmax", &self.vmax), ("amax", &self.amax)] {
            if v.len() != dof {
                return Err(TimingError::LimitLength {
                    field,
                    expected: dof,
                    got: v.len(),
                });
            }
            if let Some(j) = v.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                return Err(TimingError::BadLimit {
                    field,
                    joint: j,
                    value: v[j],
                });
            }
        }
        Ok(())
    }
}

/// Solver and sampling settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingOptions {
    /// Target number of grid segments; the grid holds every knot and cuts each spline piece into
    /// equal parts no longer than `length / grid_segments` (so it can have a few more).
    pub grid_segments: usize,
    /// Sample period in seconds (0.002 = 500 Hz). The duration is a whole number of periods.
    pub dt: f64,
    /// How many times the segments that exceed a limit between their grid points are bisected
    /// and the problem re-solved before the final uniform time scaling.
    pub refine_iterations: usize,
    /// Refuse to sample more than this many points.
    pub max_samples: usize,
}

impl Default for TimingOptions {
    fn default() -> Self {
        TimingOptions {
            grid_segments: 1000,
            dt: 0.002,
            refine_iterations: 10,
            max_samples: 20_000_000,
        }
    }
}

/// Samples at a fixed period: `q[k]`, `qd[k]`, `qdd[k]` at `t = k · dt`, `k = 0..=K`.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    pub dt: f64,
    pub q: Vec<Vec<f64>>,
    pub qd: Vec<Vec<f64>>,
    pub qdd: Vec<Vec<f64>>,
}

/// A timed path: the spline, the grid and the squared path speed on it, the grid times.
#[derive(Debug, Clone)]
pub struct TimedPath {
    pub path: JointSpline,
    /// Grid positions `s_i` (chord length).
    pub grid: Vec<f64>,
    /// `s_dot(s_i)^2`, zero at both ends.
    pub x: Vec<f64>,
    /// Time at each grid point; `times[0] = 0`, last = `duration`.
    pub times: Vec<f64>,
    /// Total duration, a whole number of sample periods (s).
    pub duration: f64,
    /// Sample period (s).
    pub dt: f64,
    /// Uniform slow-down applied after the optimal solve (≥ 1): limit excess between grid points
    /// and the rounding to whole periods.
    pub time_scale: f64,
    /// Largest |velocity| / vmax and |acceleration| / amax along the final continuous trajectory.
    pub max_velocity_ratio: f64,
    pub max_acceleration_ratio: f64,
    /// How many bisect-and-re-solve rounds were needed (≤ `TimingOptions::refine_iterations`).
    pub refinements: usize,
}

/// Time the cubic spline through `waypoints` (see [`JointSpline::through`]).
pub fn time_waypoints(
    waypoints: &[Vec<f64>],
    limits: &JointLimits,
    options: &TimingOptions,
) -> Result<TimedPath, TimingError> {
    let path = JointSpline::through(waypoints)?;
    parameterize(path, limits, &[], options)
}

/// Time-optimal parameterization of `path` under `limits` and the extra velocity-type
/// constraints, then made exact between grid points and rounded to whole sample periods.
pub fn parameterize(
    path: JointSpline,
    limits: &JointLimits,
    extra: &[&dyn PathVelocityConstraint],
    options: &TimingOptions,
) -> Result<TimedPath, TimingError> {
    limits.validate(path.dof())?;
    if !(options.dt.is_finite() && options.dt > 0.0) {
        return Err(TimingError::BadOption(format!(
            "dt must be finite and > 0, got {}",
            options.dt
        )));
    }
    if options.grid_segments == 0 {
        return Err(TimingError::BadOption(
            "grid_segments must be at least 1".into(),
        ));
    }
    let (mut grid, mut piece) = toppra::make_grid(&path, options.grid_segments);
    const REFINE_TOL: f64 = 1e-4;
    let mut iter = 0;
    let (g, mut x, ratios) = loop {
        let g = toppra::grid_data(&path, grid, piece, &limits.vmax, extra)?;
        let x = toppra::solve(&g, &limits.amax)?;
        let ratios = profile::segment_ratios(&path, &g, &x, &limits.vmax, &limits.amax, extra);
        let segs = g.s.len() - 1;
        // An interior grid point where the speed drops to (almost) zero is a discretization
        // artifact (the limits never force a stop on a path with a tangent or curvature); the
        // grid is too coarse there for the greedy pass, and next to the end at rest it stalls.
        let xref = x.iter().cloned().fold(0.0, f64::max);
        let low = |k: usize| k > 0 && k < segs && x[k] <= 1e-6 * xref;
        // Small excesses (≤ REFINE_TOL) are left to the final uniform time scaling, which costs at most
        // REFINE_TOL / 2 of the duration; bisecting them all would multiply the grid.
        let bad = |i: usize| {
            ratios.acc[i] > 1.0 + REFINE_TOL
                || ratios.vel[i] > 1.0 + REFINE_TOL
                || low(i)
                || low(i + 1)
        };
        if iter >= options.refine_iterations || !(0..segs).any(bad) {
            break (g, x, ratios);
        }
        // Bisect every segment that exceeds a limit between its grid points or touches such a stop,
        // and solve again.
        let (mut ng, mut np) = (Vec::with_capacity(segs + 64), Vec::with_capacity(segs + 64));
        for i in 0..segs {
            ng.push(g.s[i]);
            np.push(g.piece[i]);
            if bad(i) {
                ng.push(0.5 * (g.s[i] + g.s[i + 1]));
                np.push(g.piece[i]);
            }
        }
        ng.push(g.s[segs]);
        grid = ng;
        piece = np;
        iter += 1;
    };
    let segs = g.s.len() - 1;
    let rv = ratios.vel.iter().cloned().fold(0.0, f64::max);
    let ra = ratios.acc.iter().cloned().fold(0.0, f64::max);
    if !(rv.is_finite() && ra.is_finite()) {
        return Err(TimingError::Infeasible { s: 0.0 });
    }
    // Times of the unscaled optimal profile.
    let mut times = vec![0.0; g.s.len()];
    for i in 0..segs {
        let den = x[i].sqrt() + x[i + 1].sqrt();
        if den <= 0.0 {
            return Err(TimingError::Stuck { s: g.s[i] });
        }
        times[i + 1] = times[i] + 2.0 * (g.s[i + 1] - g.s[i]) / den;
    }
    let lambda = 1.0f64.max(rv).max(ra.sqrt());
    let raw = times[segs] * lambda;
    let periods = (raw / options.dt * (1.0 - 1e-12)).ceil().max(1.0);
    if periods.is_nan() || periods > options.max_samples as f64 - 1.0 {
        return Err(TimingError::TooManySamples {
            duration: raw,
            samples: periods + 1.0,
            max: options.max_samples,
        });
    }
    let duration = periods * options.dt;
    let scale = duration / times[segs];
    for t in &mut times {
        *t *= scale;
    }
    times[segs] = duration;
    let inv2 = 1.0 / (scale * scale);
    for v in &mut x {
        *v *= inv2;
    }
    Ok(TimedPath {
        path,
        grid: g.s,
        x,
        times,
        duration,
        dt: options.dt,
        time_scale: scale,
        max_velocity_ratio: rv / scale,
        max_acceleration_ratio: ra * inv2,
        refinements: iter,
    })
}

impl TimedPath {
    /// Number of samples at the period `dt`: `duration / dt + 1`.
    pub fn sample_count(&self) -> usize {
        (self.duration / self.dt).round() as usize + 1
    }

    /// Path position, path speed and path acceleration at time `t` (clamped to the duration).
    pub fn path_state(&self, t: f64) -> (f64, f64, f64) {
        let t = t.clamp(0.0, self.duration);
        let i = (self.times.partition_point(|&ti| ti <= t).max(1) - 1).min(self.grid.len() - 2);
        self.state_in_segment(i, t)
    }

    fn state_in_segment(&self, i: usize, t: f64) -> (f64, f64, f64) {
        let delta = self.grid[i + 1] - self.grid[i];
        let u = (self.x[i + 1] - self.x[i]) / (2.0 * delta);
        let tau = t - self.times[i];
        let sd0 = self.x[i].sqrt();
        let s =
            (self.grid[i] + sd0 * tau + 0.5 * u * tau * tau).clamp(self.grid[i], self.grid[i + 1]);
        let sd = (sd0 + u * tau).max(0.0);
        (s, sd, u)
    }

    /// All samples `t = k · dt`, `k = 0..=K`: positions, velocities and accelerations. The first
    /// sample is the first waypoint and the last one the last waypoint, both at rest.
    pub fn sample(&self) -> Samples {
        let k_total = self.sample_count();
        let dof = self.path.dof();
        let mut out = Samples {
            dt: self.dt,
            q: Vec::with_capacity(k_total),
            qd: Vec::with_capacity(k_total),
            qdd: Vec::with_capacity(k_total),
        };
        let last_seg = self.grid.len() - 2;
        let mut i = 0;
        for k in 0..k_total {
            let (mut q, mut dq, mut ddq) = (vec![0.0; dof], vec![0.0; dof], vec![0.0; dof]);
            let t = if k == k_total - 1 {
                self.duration
            } else {
                k as f64 * self.dt
            };
            while i < last_seg && self.times[i + 1] <= t {
                i += 1;
            }
            let (mut s, mut sd, u) = self.state_in_segment(i, t);
            if k == 0 || k == k_total - 1 {
                // Exactly at the ends, at rest.
                s = if k == 0 { 0.0 } else { self.path.length() };
                sd = 0.0;
            }
            let p = self.path.piece_of(s);
            self.path.eval_in_piece(p, s, &mut q, &mut dq, &mut ddq);
            if k == 0 || k == k_total - 1 {
                let (first, last) = self.path.ends();
                q.copy_from_slice(if k == 0 { first } else { last });
            }
            let qd: Vec<f64> = dq.iter().map(|d| d * sd).collect();
            let qdd: Vec<f64> = dq
                .iter()
                .zip(&ddq)
                .map(|(d, dd)| dd * sd * sd + d * u)
                .collect();
            out.q.push(q);
            out.qd.push(qd);
            out.qdd.push(qdd);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::UrdfOptions;
    use std::path::Path;

    #[test]
    fn joint_limits_from_a_robot_take_its_velocities_and_pi_where_it_has_none() {
        let urdf = r#"<robot name="r">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="2.5"/></joint>
  <joint name="j2" type="continuous"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/></joint>
</robot>"#;
        let robot =
            Robot::from_urdf_str(urdf, Path::new("r.urdf"), &UrdfOptions::default()).unwrap();
        let id = |name: &str| robot.joints.iter().position(|j| j.name == name).unwrap();
        let limits = JointLimits::from_robot(&robot, &[id("j2"), id("j1")], 4.0);
        assert_eq!(limits.vmax, vec![std::f64::consts::PI, 2.5]);
        assert_eq!(limits.amax, vec![4.0, 4.0]);
        assert!(limits.validate(2).is_ok());
    }

    #[test]
    fn a_velocity_cap_lowers_the_faster_limits_and_a_bad_one_is_refused() {
        let limits = JointLimits {
            vmax: vec![0.5, 2.0],
            amax: vec![1.0, 1.0],
        };
        assert_eq!(limits.clone().with_max_velocity(1.0).vmax, vec![0.5, 1.0]);
        for bad in [f64::NAN, 0.0, -1.0] {
            let e = limits.clone().with_max_velocity(bad).validate(2);
            assert!(
                matches!(e, Err(TimingError::BadLimit { field: "vmax", .. })),
                "{bad}: {e:?}"
            );
        }
    }
}
