//! The validation report: pass/fail, every violation found (the first one first along the
//! path), the clearance profile; as JSON (serde) and as human-readable text.

use serde::Serialize;

/// Which singularity a singular sample is nearest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SingularityKind {
    /// Joints 4 and 6 aligned (sin θ5 = 0).
    Wrist,
    /// The arm stretched or folded (sin θ3 = 0).
    Elbow,
    /// The wrist centre in the plane of joints 1 and 2 (over the base).
    Shoulder,
    /// Not a UR arm: only the manipulability says it is singular.
    Unclassified,
}

impl SingularityKind {
    pub fn name(self) -> &'static str {
        match self {
            SingularityKind::Wrist => "wrist",
            SingularityKind::Elbow => "elbow",
            SingularityKind::Shoulder => "shoulder",
            SingularityKind::Unclassified => "unclassified",
        }
    }
}

/// What is wrong.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Problem {
    /// No IK solution: the pose is out of reach.
    Unreachable,
    /// The path would need another arm configuration (a shoulder/elbow/wrist branch flip).
    BranchFlip,
    JointLimit {
        joint: String,
        value: f64,
        lower: f64,
        upper: f64,
    },
    Singularity {
        singularity: SingularityKind,
        manipulability: f64,
        threshold: f64,
    },
    /// A pair closer than its margin: at a sample, or between two samples (`between_samples`,
    /// at `fraction` of the way from `sample` to the next one).
    Collision {
        pair: [String; 2],
        distance: f64,
        margin: f64,
        /// How far inside the margin (m): `margin − distance`.
        depth: f64,
        between_samples: bool,
        fraction: f64,
    },
    /// A timed quantity over its limit (joint velocity, acceleration, TCP speed).
    TimingLimit {
        quantity: String,
        value: f64,
        limit: f64,
    },
    /// The path could not be timed.
    Timing,
}

/// One violation: where (program step = segment, sample = waypoint of the dense path, time
/// along the timed path when it could be timed) and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Violation {
    pub step: usize,
    pub sample: usize,
    pub time: Option<f64>,
    #[serde(flatten)]
    pub problem: Problem,
    pub message: String,
}

/// Clearance along the path, one entry per sample.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ClearanceProfile {
    /// Arc length of the TCP path (m) at each sample.
    pub tcp_path_m: Vec<f64>,
    /// Time (s) at each sample, when the path was timed.
    pub time: Option<Vec<f64>>,
    /// Smallest distance (m) over the checked pairs, capped at `cap`.
    pub clearance_m: Vec<f64>,
    /// The pair at that distance (index into `pairs`), if below the cap.
    pub closest_pair: Vec<Option<usize>>,
    pub pairs: Vec<[String; 2]>,
    pub cap: f64,
}

/// The whole answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub program: String,
    pub pass: bool,
    pub samples: usize,
    pub segments: usize,
    /// Timed duration (s), when the path could be timed.
    pub duration: Option<f64>,
    pub first_violation: Option<Violation>,
    pub violations: Vec<Violation>,
    pub min_clearance_m: f64,
    pub clearance: ClearanceProfile,
    /// The program's I/O actions and dwells at their times along the timed path (empty when
    /// the path was not timed), in time order: what execution fires at which servo sample.
    pub events: Vec<crate::plan::TimedEvent>,
    /// Seconds spent (interpolation and IK, collision).
    pub seconds: f64,
}

impl Report {
    /// Human-readable summary.
    pub fn text(&self) -> String {
        let mut s = String::new();
        s += &format!(
            "program {}: {} ({} samples in {} segments{})\n",
            self.program,
            if self.pass { "PASS" } else { "FAIL" },
            self.samples,
            self.segments,
            self.duration
                .map_or(String::new(), |d| format!(", duration {d:.3} s"))
        );
        s += &format!(
            "minimum clearance {:.1} mm{}\n",
            self.min_clearance_m * 1000.0,
            if self.min_clearance_m >= self.clearance.cap {
                " (at or above the search cap)"
            } else {
                ""
            }
        );
        for e in &self.events {
            let what = match e.kind {
                crate::plan::EventKind::SetDigitalOut { pin, value } => {
                    format!("digital out {pin} = {}", if value { "on" } else { "off" })
                }
                crate::plan::EventKind::Dwell { seconds } => format!("dwell {seconds} s"),
            };
            s += &format!(
                "t = {:.3} s (servo sample {}, step {}): {what}\n",
                e.time, e.tick, e.step
            );
        }
        if let Some(v) = &self.first_violation {
            s += &format!("first violation: {}\n", describe(v));
        }
        let n = self.violations.len();
        if n > 1 {
            s += &format!("{n} violations:\n");
            for v in self.violations.iter().take(20) {
                s += &format!("  {}\n", describe(v));
            }
            if n > 20 {
                s += &format!("  … and {} more (see --json)\n", n - 20);
            }
        }
        s.trim_end().to_string()
    }
}

fn describe(v: &Violation) -> String {
    let at = match v.time {
        Some(t) => format!("step {}, sample {}, t = {t:.3} s", v.step, v.sample),
        None => format!("step {}, sample {}", v.step, v.sample),
    };
    format!("[{at}] {}", v.message)
}
