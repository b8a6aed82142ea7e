//! The continuous check between consecutive samples.
//!
//! Between samples the arm moves linearly in joint space. A point of a body carried by joints
//! `j` moves at most `Σ_j |Δq_j| · R_j` ([`Scene::sweep_bound`]; `R_j` bounds the point's
//! distance from joint `j`'s axis), so a pair whose distance at one end of the interval exceeds
//! its margin plus both bodies' sweep bounds keeps its margin all the way. Intervals that this
//! cannot prove are bisected (the bound halves with the interval) until the bound is below
//! `sweep_tolerance`; a midpoint closer than the margin is a collision between the samples.
//! Conservative: a real contact between samples is always found; a clearance within
//! `sweep_tolerance` of the margin may be accepted.

use super::discrete::SampleChecks;
use super::report::{Problem, Violation};
use super::{Scene, ValidateOptions};
use crate::plan::Plan;
use rayon::prelude::*;

struct Hit {
    interval: usize,
    pair: usize,
    fraction: f64,
    distance: f64,
}

fn lerp(a: &[f64], b: &[f64], f: f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + (y - x) * f).collect()
}

/// Bisect the interval `qa → qb` for pair `k`; the first fraction (of the whole sample
/// interval) where it is closer than `m`, with the distance there.
#[allow(clippy::too_many_arguments)]
fn bisect(
    scene: &Scene,
    k: usize,
    m: f64,
    qa: &[f64],
    qb: &[f64],
    la: f64,
    lb: f64,
    tol: f64,
) -> Option<(f64, f64)> {
    let (a, b, _) = scene.model.pair_bodies(k);
    // (fraction at a, fraction at b, distance bound at a, at b); depth-first, earliest first.
    let mut stack = vec![(0.0f64, 1.0f64, la, lb)];
    while let Some((fa, fb, da, db)) = stack.pop() {
        let xa = lerp(qa, qb, fa);
        let xb = lerp(qa, qb, fb);
        let delta = scene.sweep_bound(a, &xa, &xb) + scene.sweep_bound(b, &xa, &xb);
        if da.max(db) - delta >= m || delta < tol {
            continue;
        }
        let fm = 0.5 * (fa + fb);
        let xm = lerp(qa, qb, fm);
        let dm = scene
            .model
            .pair_lower_bound(&scene.link_poses(&xm), k, m + delta);
        if dm < m || (m == 0.0 && dm <= 0.0) {
            return Some((fm, dm));
        }
        // Later half first on the stack so the earlier half is searched first.
        stack.push((fm, fb, dm, db));
        stack.push((fa, fm, da, dm));
    }
    None
}

/// Collisions between consecutive samples that the samples themselves do not show.
pub fn check_between(
    plan: &Plan,
    scene: &Scene,
    disc: &SampleChecks,
    options: &ValidateOptions,
) -> Vec<Violation> {
    let model = &scene.model;
    let n = plan.samples.len();
    if n < 2 {
        return vec![];
    }
    let pairs = model.checked_pairs();
    let nb = model.bodies().len();
    let mut hits: Vec<Hit> = (0..n - 1)
        .into_par_iter()
        .flat_map_iter(|i| {
            let (qa, qb) = (&plan.samples[i].q, &plan.samples[i + 1].q);
            let sweep: Vec<f64> = (0..nb).map(|b| scene.sweep_bound(b, qa, qb)).collect();
            let (la, lb) = (&disc.lower_bounds[i], &disc.lower_bounds[i + 1]);
            let mut out = Vec::new();
            for k in 0..model.pair_count() {
                let m = scene.margin(k, options);
                let at_sample = |d: f64| d < m || (m == 0.0 && d <= 0.0);
                if at_sample(la[k]) || at_sample(lb[k]) {
                    continue; // a discrete violation already says it
                }
                let (a, b, _) = model.pair_bodies(k);
                if la[k].max(lb[k]) - (sweep[a] + sweep[b]) >= m {
                    continue;
                }
                if let Some((fraction, distance)) =
                    bisect(scene, k, m, qa, qb, la[k], lb[k], options.sweep_tolerance)
                {
                    out.push(Hit {
                        interval: i,
                        pair: k,
                        fraction,
                        distance,
                    });
                }
            }
            out
        })
        .collect();
    hits.sort_by_key(|h| (h.pair, h.interval));
    let mut out = Vec::new();
    let mut last: Option<(usize, usize)> = None;
    for h in hits {
        // One report per pair and run of consecutive intervals.
        let cont = last.is_some_and(|(p, i)| p == h.pair && i + 1 == h.interval);
        last = Some((h.pair, h.interval));
        if cont {
            continue;
        }
        let m = scene.margin(h.pair, options);
        let s = &plan.samples[h.interval];
        let depth = m - h.distance.max(0.0);
        out.push(Violation {
            step: s.step,
            sample: h.interval,
            time: None,
            problem: Problem::Collision {
                pair: pairs[h.pair].clone(),
                distance: h.distance,
                margin: m,
                depth,
                between_samples: true,
                fraction: h.fraction,
            },
            message: format!(
                "collision between samples {} and {} ({:.0}% of the way): {} / {} (distance {:.1} mm, margin {:.1} mm)",
                h.interval,
                h.interval + 1,
                h.fraction * 100.0,
                pairs[h.pair][0],
                pairs[h.pair][1],
                h.distance * 1e3,
                m * 1e3
            ),
        });
    }
    out
}
