//! Verification of a pose hypothesis: fitness, inlier RMSE and visible-surface coverage against
//! per-part thresholds, giving Found, NotFound (with the failed criterion) or Ambiguous (a
//! second hypothesis scores nearly as well at a pose that is not equivalent under the part's
//! symmetries). With the scene's [`DepthMap`], visible model points that would lie in front of
//! the measured surface count against the pose (free space), and points hidden behind it do not
//! count at all.

use super::freespace::{DepthMap, RayState};
use super::icp::{Model, Target};
use super::visibility::View;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Per-part acceptance thresholds (lengths in metres, angles in radians).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Thresholds {
    /// A visible model point is explained when a scene point lies within this distance.
    pub inlier_distance: f64,
    /// Minimum fraction of the visible model points explained (with the capture's depth map: of
    /// those on lines of sight it measured).
    pub min_fitness: f64,
    /// Maximum RMS distance of the explained points.
    pub max_rmse: f64,
    /// Minimum fraction of the whole model surface (all samples) seen and explained.
    pub min_coverage: f64,
    /// A second hypothesis within this much fitness of the best makes the result ambiguous.
    pub ambiguity_margin: f64,
    /// Poses closer than this (after symmetries) are the same detection.
    pub same_translation: f64,
    pub same_rotation: f64,
    /// A runner-up only competes (makes the result ambiguous) when its origin is within this
    /// distance (m) of the best one; farther away it explains other scene points (another
    /// instance). 0 lets [`super::localize::localize`] use the model's diameter.
    pub ambiguity_radius: f64,
    /// Maximum fraction of the visible model points that may lie in measured free space.
    pub max_free_space: f64,
    /// A model point is in free space when it is this much (m) in front of the measured
    /// surface on its ray (and occluded when this much behind).
    pub free_space_tolerance: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            inlier_distance: 0.002,
            min_fitness: 0.6,
            max_rmse: 0.0015,
            min_coverage: 0.1,
            ambiguity_margin: 0.05,
            same_translation: 0.005,
            same_rotation: 5f64.to_radians(),
            ambiguity_radius: 0.0,
            max_free_space: 0.03,
            free_space_tolerance: 0.004,
        }
    }
}

/// Scores of one pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Score {
    pub fitness: f64,
    pub rmse: f64,
    pub coverage: f64,
    pub visible_points: usize,
    /// Fraction of the visible (not occluded) model points in measured free space.
    pub free_space: f64,
    /// Visible model points hidden behind the measured surface (reported; they still count as
    /// unexplained in the fitness).
    pub occluded_points: usize,
    /// Visible model points whose line of sight the capture did not measure at all (outside the
    /// field of view, a projector shadow, a dropout): they are left out of the fitness.
    pub unmeasured_points: usize,
}

/// The decision.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum Verdict {
    Found,
    NotFound { reason: String },
    Ambiguous { reason: String },
}

impl Verdict {
    pub fn is_found(&self) -> bool {
        matches!(self, Verdict::Found)
    }
}

/// How far (in scene spacings) the nearest-point search of the inlier test reaches.
const SPACING_REACH: f64 = 1.0;

/// Score `model` at `t_scene_model` against `target` (no free-space check).
pub fn score(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    th: &Thresholds,
    view: Option<&View>,
) -> Score {
    score_with_depth(model, target, t_scene_model, th, view, None)
}

/// What the visible points of a model at one pose met in the scene (counts of points).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Tally {
    /// Predicted visible: in the image, facing the sensor, not hidden by the model itself.
    pub visible: usize,
    /// Explained by a scene point (within the inlier distance of its surface).
    pub explained: usize,
    /// Sum of the squared distances of the explained points (m²).
    #[serde(skip)]
    pub sum_d2: f64,
    /// Not explained, and behind the measured surface on their ray.
    pub occluded: usize,
    /// Not explained, and in front of the measured surface: where the sensor saw empty space.
    pub in_free_space: usize,
    /// Not explained, on a ray the capture did not measure.
    pub unmeasured: usize,
}

/// Classify the visible points of `model` at `t_scene_model` against `target` and, with
/// `depth`, against the measured depth along each ray (without it an unexplained point is
/// only unexplained).
pub fn tally(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    th: &Thresholds,
    view: Option<&View>,
    depth: Option<&DepthMap>,
) -> Tally {
    let visible = model.visible(t_scene_model, view);
    // A model point on the measured surface is up to about one scene spacing from the nearest
    // point of a voxel-downsampled scene (4.9 mm for the 1 m door), whatever the accuracy of the
    // pose: the search reaches that far, and the distance that decides is the one off the
    // scene's surface (along its normal), within `inlier_distance`. Without normals it is the
    // point-to-point distance within `inlier_distance`.
    let normals = target.normals.as_ref().or(target.capture_normals.as_ref());
    let reach = match normals {
        Some(_) => th.inlier_distance.max(SPACING_REACH * target.spacing),
        None => th.inlier_distance,
    };
    let d2max = (reach * reach) as f32;
    let off_max2 = th.inlier_distance * th.inlier_distance;
    // (hits, sum of squared distances, occluded, in free space, unmeasured)
    let (explained, sum_d2, occluded, in_free_space, unmeasured) = visible
        .par_iter()
        .map(|&i| {
            let p = model.points[i];
            let q = t_scene_model * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let hit = match target.tree.nearest(&[q.x as f32, q.y as f32, q.z as f32]) {
                Some((j, d2)) if d2 <= d2max => match normals {
                    Some(n) => {
                        let (s, n) = (target.points[j], n[j]);
                        let off: f64 = (0..3)
                            .map(|k| (q[k] - s[k] as f64) * n[k] as f64)
                            .sum::<f64>();
                        let off2 = if off.is_finite() {
                            off * off
                        } else {
                            d2 as f64
                        };
                        (off2 <= off_max2).then_some(off2)
                    }
                    None => Some(d2 as f64),
                },
                _ => None,
            };
            let state = match (hit, depth) {
                (None, Some(d)) => d.classify(&q, th.free_space_tolerance),
                _ => RayState::Consistent,
            };
            match (hit, state) {
                (Some(d2), _) => (1usize, d2, 0usize, 0usize, 0usize),
                (None, RayState::Occluded) => (0, 0.0, 1, 0, 0),
                (None, RayState::InFreeSpace) => (0, 0.0, 0, 1, 0),
                (None, RayState::Unknown) => (0, 0.0, 0, 0, 1),
                _ => (0, 0.0, 0, 0, 0),
            }
        })
        .reduce(
            || (0, 0.0, 0, 0, 0),
            |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3, a.4 + b.4),
        );
    // Occluded points stay in the fitness denominator: "hidden behind the measured surface"
    // is also what a pose sunk into the table or sliding off a real part looks like. Points on
    // rays the capture never measured leave it: nothing there says the part is absent, and a
    // part larger than the field of view (the 1 m door seen from 0.6 m) would otherwise fail
    // on what the sensor cannot see. `coverage` (explained over the whole model) still bounds
    // a pose that only grazes the measured region.
    Tally {
        visible: visible.len(),
        explained,
        sum_d2,
        occluded,
        in_free_space,
        unmeasured,
    }
}

/// Score `model` at `t_scene_model` against `target`; with `depth` (the measured depth along
/// each ray), model points in free space and occluded ones are counted.
pub fn score_with_depth(
    model: &Model,
    target: &Target,
    t_scene_model: &Isometry3<f64>,
    th: &Thresholds,
    view: Option<&View>,
    depth: Option<&DepthMap>,
) -> Score {
    let Tally {
        visible,
        explained: hits,
        sum_d2: sum,
        occluded,
        in_free_space: free,
        unmeasured,
    } = tally(model, target, t_scene_model, th, view, depth);
    let seen = visible - occluded;
    let judged = visible - unmeasured;
    Score {
        fitness: if judged == 0 {
            0.0
        } else {
            hits as f64 / judged as f64
        },
        rmse: if hits == 0 {
            0.0
        } else {
            (sum / hits as f64).sqrt()
        },
        coverage: hits as f64 / model.points.len().max(1) as f64,
        visible_points: visible,
        free_space: if seen == 0 {
            0.0
        } else {
            free as f64 / seen as f64
        },
        occluded_points: occluded,
        unmeasured_points: unmeasured,
    }
}

/// Whether two poses of a part are the same up to its symmetries (T_model_model, identity
/// implied).
pub fn same_pose(
    a: &Isometry3<f64>,
    b: &Isometry3<f64>,
    symmetries: &[Isometry3<f64>],
    th: &Thresholds,
) -> bool {
    std::iter::once(Isometry3::identity())
        .chain(symmetries.iter().copied())
        .any(|s| {
            let bs = b * s;
            let e = a.inverse() * bs;
            (a.translation.vector - bs.translation.vector).norm() <= th.same_translation
                && e.rotation.angle() <= th.same_rotation
        })
}

/// Check one score against the thresholds.
pub fn accept(s: &Score, th: &Thresholds) -> Result<(), String> {
    if s.fitness < th.min_fitness {
        return Err(format!(
            "fitness {:.3} below {:.3}",
            s.fitness, th.min_fitness
        ));
    }
    if s.rmse > th.max_rmse {
        return Err(format!(
            "inlier RMSE {:.2} mm above {:.2} mm",
            s.rmse * 1e3,
            th.max_rmse * 1e3
        ));
    }
    if s.free_space > th.max_free_space {
        return Err(format!(
            "{:.1} % of the visible model lies in front of the measured surface (free space; at most {:.1} %)",
            s.free_space * 100.0,
            th.max_free_space * 100.0
        ));
    }
    if s.coverage < th.min_coverage {
        return Err(format!(
            "coverage {:.3} below {:.3}",
            s.coverage, th.min_coverage
        ));
    }
    Ok(())
}

/// Decide among scored candidates: the best by fitness (then RMSE) is checked against the
/// thresholds; an accepted runner-up within `ambiguity_margin` at a pose not equivalent under
/// the symmetries makes the result ambiguous. Returns the best index (None without candidates).
pub fn decide(
    candidates: &[(Isometry3<f64>, Score)],
    symmetries: &[Isometry3<f64>],
    th: &Thresholds,
) -> (Option<usize>, Verdict) {
    if candidates.is_empty() {
        return (
            None,
            Verdict::NotFound {
                reason: "no pose hypothesis".into(),
            },
        );
    }
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    // Accepted candidates first (a high fitness in free space is no evidence), then fitness.
    order.sort_by(|&a, &b| {
        let (sa, sb) = (&candidates[a].1, &candidates[b].1);
        accept(sa, th)
            .is_err()
            .cmp(&accept(sb, th).is_err())
            .then(sb.fitness.total_cmp(&sa.fitness))
            .then(sa.rmse.total_cmp(&sb.rmse))
    });
    let best = order[0];
    if let Err(reason) = accept(&candidates[best].1, th) {
        return (Some(best), Verdict::NotFound { reason });
    }
    for &o in &order[1..] {
        let (t, s) = &candidates[o];
        let near = th.ambiguity_radius <= 0.0
            || (t.translation.vector - candidates[best].0.translation.vector).norm()
                <= th.ambiguity_radius;
        if accept(s, th).is_ok()
            && near
            && s.fitness >= candidates[best].1.fitness - th.ambiguity_margin
            && !same_pose(&candidates[best].0, t, symmetries, th)
        {
            let (dt, dr) = super::metrics::pose_error(t, &candidates[best].0);
            return (
                Some(best),
                Verdict::Ambiguous {
                    reason: format!(
                        "a second pose {:.1} mm / {:.1}° away scores fitness {:.3} vs {:.3}",
                        dt * 1e3,
                        dr.to_degrees(),
                        s.fitness,
                        candidates[best].1.fitness
                    ),
                },
            );
        }
    }
    (Some(best), Verdict::Found)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn s(f: f64) -> Score {
        Score {
            fitness: f,
            rmse: 0.0005,
            coverage: 0.3,
            visible_points: 100,
            free_space: 0.0,
            occluded_points: 0,
            unmeasured_points: 0,
        }
    }

    /// A model whose right half lies outside what the capture measured, and a scene of its left
    /// half: the unmeasured half leaves the fitness, the whole model stays in the coverage.
    #[test]
    fn points_the_capture_never_measured_leave_the_fitness() {
        let grid = |x0: i32, x1: i32, z: f32| -> Vec<[f32; 3]> {
            (x0..x1)
                .flat_map(|i| (-20..20).map(move |j| [i as f32 * 0.002, j as f32 * 0.002, z]))
                .collect()
        };
        let points = grid(-20, 20, 0.5);
        let model = Model {
            normals: vec![[0.0, 0.0, -1.0]; points.len()],
            points,
            spacing: 0.002,
        };
        let left = grid(-20, 0, 0.5);
        let target =
            Target::from_cloud(&cell_types::PointCloud::unordered(left.clone(), "camera")).unwrap();
        let view = View::default();
        let th = Thresholds::default();
        let at = Isometry3::identity();
        let without = score_with_depth(&model, &target, &at, &th, Some(&view), None);
        assert!((without.fitness - 0.5).abs() < 0.03, "{without:?}");
        // The capture measured the left half only.
        let depth = DepthMap::new(&left, &view, 0.004 / 0.5);
        let with = score_with_depth(&model, &target, &at, &th, Some(&view), Some(&depth));
        assert!(with.fitness > 0.95, "{with:?}");
        assert!((with.coverage - without.coverage).abs() < 1e-12);
        assert!(with.unmeasured_points > 700, "{with:?}");
        // Measured rays still judge: a capture that saw a surface 10 cm behind the whole model
        // (on the same rays) puts the unexplained half in free space, in the fitness.
        let behind: Vec<[f32; 3]> = model.points.iter().map(|p| p.map(|v| v * 1.2)).collect();
        let depth = DepthMap::new(&behind, &view, 0.004 / 0.5);
        let far = score_with_depth(&model, &target, &at, &th, Some(&view), Some(&depth));
        assert!(
            (far.fitness - 0.5).abs() < 0.03 && far.unmeasured_points == 0,
            "{far:?}"
        );
    }

    #[test]
    fn decisions() {
        let th = Thresholds::default();
        let a = Isometry3::translation(0.0, 0.0, 0.5);
        let b = Isometry3::new(
            Vector3::new(0.0, 0.0, 0.5),
            Vector3::z() * std::f64::consts::PI,
        );
        assert_eq!(decide(&[(a, s(0.9))], &[], &th).1, Verdict::Found);
        assert!(matches!(
            decide(&[(a, s(0.3))], &[], &th).1,
            Verdict::NotFound { .. }
        ));
        assert!(matches!(
            decide(&[(a, s(0.9)), (b, s(0.88))], &[], &th).1,
            Verdict::Ambiguous { .. }
        ));
        // The half turn is a symmetry: not ambiguous.
        let half = [Isometry3::rotation(Vector3::z() * std::f64::consts::PI)];
        assert_eq!(
            decide(&[(a, s(0.9)), (b, s(0.88))], &half, &th),
            (Some(0), Verdict::Found)
        );
        // A clearly worse runner-up is not ambiguous.
        assert_eq!(
            decide(&[(b, s(0.7)), (a, s(0.95))], &[], &th),
            (Some(1), Verdict::Found)
        );
        assert!(matches!(decide(&[], &[], &th).1, Verdict::NotFound { .. }));
    }
}
