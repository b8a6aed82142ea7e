//! Collision and clearance at every sample of the path.

use super::report::{Problem, Violation};
use super::{Scene, ValidateOptions};
use crate::plan::Plan;
use rayon::prelude::*;

/// Per-sample results, kept for the continuous check.
pub struct SampleChecks {
    /// `lower_bounds[i][k]`: lower bound on the distance of pair `k` at sample `i` (exact below
    /// the clearance cap).
    pub lower_bounds: Vec<Vec<f64>>,
    /// Smallest distance at each sample, capped at the clearance cap.
    pub clearance: Vec<f64>,
    pub closest: Vec<Option<usize>>,
    /// One violation per pair and run of consecutive colliding samples (at its first sample).
    pub violations: Vec<Violation>,
}

/// Check every sample of `plan`.
pub fn check_samples(plan: &Plan, scene: &Scene, options: &ValidateOptions) -> SampleChecks {
    let model = &scene.model;
    let cap = options
        .clearance_cap
        .max(options.margin)
        .max(options.part_margin);
    let lower_bounds: Vec<Vec<f64>> = plan
        .samples
        .par_iter()
        .map_init(Vec::new, |buf, s| {
            let poses = scene.link_poses(&s.q);
            model.pair_lower_bounds(&poses, cap, buf);
            buf.clone()
        })
        .collect();
    let pairs = model.checked_pairs();
    let mut clearance = Vec::with_capacity(lower_bounds.len());
    let mut closest = Vec::with_capacity(lower_bounds.len());
    let mut violations = Vec::new();
    let mut colliding_prev = vec![false; model.pair_count()];
    for (i, lbs) in lower_bounds.iter().enumerate() {
        let mut best = (options.clearance_cap, None);
        for (k, &d) in lbs.iter().enumerate() {
            if d < best.0 {
                best = (d, Some(k));
            }
            let m = scene.margin(k, options);
            let hit = d < m || (m == 0.0 && d <= 0.0);
            if hit && !colliding_prev[k] {
                let s = &plan.samples[i];
                let depth = if d <= 0.0 {
                    m + model.pair_penetration(&scene.link_poses(&s.q), k)
                } else {
                    m - d
                };
                violations.push(Violation {
                    step: s.step,
                    sample: i,
                    time: None,
                    problem: Problem::Collision {
                        pair: pairs[k].clone(),
                        distance: d,
                        margin: m,
                        depth,
                        between_samples: false,
                        fraction: 0.0,
                    },
                    message: format!(
                        "collision at sample {i}: {} / {} {} (distance {:.1} mm, margin {:.1} mm, depth {:.1} mm)",
                        pairs[k][0],
                        pairs[k][1],
                        if d <= 0.0 { "touch or overlap" } else { "inside the margin" },
                        d * 1e3,
                        m * 1e3,
                        depth * 1e3
                    ),
                });
            }
            colliding_prev[k] = hit;
        }
        clearance.push(best.0);
        closest.push(best.1);
    }
    SampleChecks {
        lower_bounds,
        clearance,
        closest,
        violations,
    }
}
