//! Point-pair-feature voting (Drost, Ulrich, Navab, Ilic 2010): global registration of a CAD
//! model in a partial scene with no initial pose.
//!
//! Every ordered pair of model points (m_r, m_i) with normals gives the feature
//! F = (‖d‖, ∠(n_r, d), ∠(n_i, d), ∠(n_r, n_i)), quantised into a dense table. A scene pair
//! (s_r, s_i) with the same feature suggests that s_r is m_r and that the model is turned about
//! the normal of s_r by α = α_m − α_s; each scene reference point votes in a (model reference,
//! α) accumulator and its peak is one pose. Poses are clustered and the clusters, ranked by their
//! summed votes, are the hypotheses.
//!
//! Written by hand: no maintained Rust crate implements PPF voting. Two robustness choices:
//! pairs that are (nearly) coplanar (both normals parallel and perpendicular to d) are not
//! stored or looked up, because on the large flat faces of industrial parts they fill a few
//! bins with millions of uninformative votes; and a scene feature near a bin edge also looks up
//! the neighbouring bin, so that sensor noise does not lose the match.

use super::icp::Model;
use super::kdtree::KdTree3;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Angular quantisation (rad) of the three feature angles; α uses twice as many bins over 2π.
const ANGLE_STEP: f64 = PI / 15.0;
const ALPHA_BINS: usize = 30;
/// Pairs within this angle of "coplanar" are skipped (see the module comment).
const COPLANAR: f64 = 0.2;
/// Feature bins with more model pairs than this vote with an evenly spaced subset of this size,
/// each weighted by the stride: on box-like parts a few angle combinations hold most pairs, and
/// voting with all of them costs seconds for the same peak.
const BUCKET_CAP: usize = 128;

/// A model prepared for voting: its points and normals (frame `part`), and the feature table.
pub struct PpfModel {
    points: Vec<Vector3<f64>>,
    normals: Vec<Vector3<f64>>,
    distance_step: f64,
    /// Largest model point distance (the diameter): scene pairs farther apart are skipped.
    diameter: f64,
    distance_bins: usize,
    /// `offsets[key]..offsets[key + 1]` indexes `entries` for feature key `key`.
    offsets: Vec<u32>,
    /// (model reference index, α_m) of each stored pair.
    entries: Vec<(u32, f32)>,
}

/// Voxel downsampling that keeps points whose normals point different ways apart (separate
/// cells per dominant normal axis and sign): a plain voxel mean merges the two faces of a thin
/// wall or the faces at an edge into one point with a meaningless normal, which ruins the
/// features. Returns points and unit normals (cell means).
pub fn downsample(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    voxel: f64,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    use std::collections::HashMap;
    // (voxel index, normal direction) → (sum of points, sum of normals, count)
    type Cell = (Vector3<f64>, Vector3<f64>, u32);
    let mut cells: HashMap<(i64, i64, i64, u8), Cell> = HashMap::new();
    let mut order = Vec::new();
    for (p, n) in points.iter().zip(normals) {
        let pv = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let nv = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
        if !pv.iter().chain(nv.iter()).all(|v| v.is_finite()) {
            continue;
        }
        let axis = nv.iamax();
        let dir = (axis as u8) * 2 + u8::from(nv[axis] < 0.0);
        let k = (
            (pv.x / voxel).floor() as i64,
            (pv.y / voxel).floor() as i64,
            (pv.z / voxel).floor() as i64,
            dir,
        );
        let e = cells.entry(k).or_insert_with(|| {
            order.push(k);
            (Vector3::zeros(), Vector3::zeros(), 0)
        });
        e.0 += pv;
        e.1 += nv;
        e.2 += 1;
    }
    let mut out_p = Vec::with_capacity(order.len());
    let mut out_n = Vec::with_capacity(order.len());
    for k in order {
        let (ps, ns, c) = cells[&k];
        let Some(n) = ns.try_normalize(1e-9) else {
            continue;
        };
        let p = ps / c as f64;
        out_p.push([p.x as f32, p.y as f32, p.z as f32]);
        out_n.push([n.x as f32, n.y as f32, n.z as f32]);
    }
    (out_p, out_n)
}

/// Bounding-box diagonal of `points` (0 for none).
fn bbox_diagonal(points: &[[f32; 3]]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let (lo, hi) = points.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| {
            let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            (lo.inf(&v), hi.sup(&v))
        },
    );
    (hi - lo).norm()
}

/// The frame that puts `p` at the origin with `n` along +x (T_g_frame for the frame of `p`).
fn to_local(p: &Vector3<f64>, n: &Vector3<f64>) -> Isometry3<f64> {
    let r = UnitQuaternion::rotation_between(n, &Vector3::x())
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI));
    Isometry3::from_parts(Translation3::from(-(r * p)), r)
}

/// Angle that turns the local-frame point `q` about +x into the x-y half plane with y > 0.
fn alpha(q: &Point3<f64>) -> f64 {
    (-q.z).atan2(q.y)
}

/// The raw feature (distance, three angles), or None for degenerate or coplanar pairs.
fn feature(
    p1: &Vector3<f64>,
    n1: &Vector3<f64>,
    p2: &Vector3<f64>,
    n2: &Vector3<f64>,
) -> Option<[f64; 4]> {
    let d = p2 - p1;
    let len = d.norm();
    if len < 1e-9 {
        return None;
    }
    let du = d / len;
    let ang = |a: &Vector3<f64>, b: &Vector3<f64>| a.dot(b).clamp(-1.0, 1.0).acos();
    let f = [len, ang(n1, &du), ang(n2, &du), ang(n1, n2)];
    let half = PI / 2.0;
    if (f[1] - half).abs() < COPLANAR && (f[2] - half).abs() < COPLANAR && f[3] < COPLANAR {
        return None;
    }
    Some(f)
}

impl PpfModel {
    /// Build from a model cloud (with unit outward normals), typically downsampled to about
    /// 3 % of the part diameter; `distance_step` is the distance quantisation (m).
    pub fn new(model: &Model, distance_step: f64) -> Self {
        let v = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let points: Vec<Vector3<f64>> = model.points.iter().map(v).collect();
        let normals: Vec<Vector3<f64>> = model
            .normals
            .iter()
            .map(|n| v(n).try_normalize(1e-12).unwrap_or_else(Vector3::z))
            .collect();
        let diameter = bbox_diagonal(&model.points);
        let distance_step = distance_step.max(1e-6);
        let distance_bins = (diameter / distance_step).floor() as usize + 2;
        let ab = (PI / ANGLE_STEP).round() as usize + 1;
        let cells = distance_bins * ab * ab * ab;
        let key = |f: &[f64; 4]| -> usize {
            let d = ((f[0] / distance_step).floor() as usize).min(distance_bins - 1);
            let a = |x: f64| ((x / ANGLE_STEP).floor() as usize).min(ab - 1);
            ((d * ab + a(f[1])) * ab + a(f[2])) * ab + a(f[3])
        };
        // (key, reference, α_m) for every ordered pair, computed in parallel per reference.
        let mut pairs: Vec<(u32, u32, f32)> = (0..points.len())
            .into_par_iter()
            .flat_map_iter(|r| {
                let tg = to_local(&points[r], &normals[r]);
                let (pr, nr) = (points[r], normals[r]);
                let (pts, nrm) = (&points, &normals);
                (0..pts.len()).filter_map(move |i| {
                    if i == r {
                        return None;
                    }
                    let f = feature(&pr, &nr, &pts[i], &nrm[i])?;
                    let a = alpha(&(tg * Point3::from(pts[i])));
                    Some((key(&f) as u32, r as u32, a as f32))
                })
            })
            .collect();
        pairs.par_sort_unstable_by_key(|p| p.0);
        let mut offsets = vec![0u32; cells + 1];
        for p in &pairs {
            offsets[p.0 as usize + 1] += 1;
        }
        for k in 0..cells {
            offsets[k + 1] += offsets[k];
        }
        let entries = pairs.drain(..).map(|p| (p.1, p.2)).collect();
        PpfModel {
            points,
            normals,
            distance_step,
            diameter,
            distance_bins,
            offsets,
            entries,
        }
    }

    /// Sample the model cloud (`part` frame, unit outward normals) at `relative_sampling` ×
    /// its bounding-box diagonal (Drost et al. use 0.05) and build the table with the same
    /// distance step. Scenes must be downsampled to [`PpfModel::sampling`] before voting.
    pub fn from_cloud(
        cloud: &cell_types::PointCloud,
        relative_sampling: f64,
    ) -> Result<Self, super::icp::IcpError> {
        Ok(Self::from_model(
            &Model::from_cloud(cloud)?,
            relative_sampling,
        ))
    }

    /// As [`PpfModel::from_cloud`], from an already loaded model (the part's dense ICP model).
    pub fn from_model(full: &Model, relative_sampling: f64) -> Self {
        let diameter = bbox_diagonal(&full.points);
        let step = (relative_sampling * diameter).max(1e-4);
        let (points, normals) = downsample(&full.points, &full.normals, step);
        let sampled = Model {
            points,
            normals,
            spacing: step,
        };
        Self::new(&sampled, step)
    }

    /// The sampling and distance step (m).
    pub fn sampling(&self) -> f64 {
        self.distance_step
    }

    /// The model's diameter (m).
    pub fn diameter(&self) -> f64 {
        self.diameter
    }

    /// Number of stored model pairs.
    pub fn pairs(&self) -> usize {
        self.entries.len()
    }

    /// Keys of the bins a scene feature looks up: its own and, per dimension, the neighbour
    /// when the value lies within a quarter bin of the edge.
    fn lookup_keys(&self, f: &[f64; 4], out: &mut Vec<usize>) {
        out.clear();
        let ab = (PI / ANGLE_STEP).round() as usize + 1;
        let dims = [
            (f[0] / self.distance_step, self.distance_bins),
            (f[1] / ANGLE_STEP, ab),
            (f[2] / ANGLE_STEP, ab),
            (f[3] / ANGLE_STEP, ab),
        ];
        let mut choice: [[Option<usize>; 2]; 4] = [[None; 2]; 4];
        for (k, &(x, n)) in dims.iter().enumerate() {
            let b = x.floor();
            let frac = x - b;
            let b = b as i64;
            let inside = |b: i64| (b >= 0 && (b as usize) < n).then_some(b as usize);
            choice[k][0] = inside(b.min(n as i64 - 1));
            choice[k][1] = if frac < 0.25 {
                inside(b - 1)
            } else if frac > 0.75 {
                inside(b + 1)
            } else {
                None
            };
        }
        for a in choice[0].iter().flatten() {
            for b in choice[1].iter().flatten() {
                for c in choice[2].iter().flatten() {
                    for d in choice[3].iter().flatten() {
                        out.push(((a * ab + b) * ab + c) * ab + d);
                    }
                }
            }
        }
    }
}

/// A voted pose and its support.
#[derive(Clone, Debug, PartialEq)]
pub struct VotedPose {
    pub t_scene_model: Isometry3<f64>,
    pub votes: f64,
}

/// Vote for poses of `model` in the scene (`points`, unit `normals` oriented toward the
/// sensor, KD-tree `tree` over `points`), using every `ref_step`-th scene point as reference.
/// Returns pose clusters, best first: each cluster's pose is the vote-weighted mean of its
/// members, its votes their sum. Poses within `cluster_distance` (m) and `cluster_angle` (rad)
/// are one cluster.
pub fn vote(
    model: &PpfModel,
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    tree: &KdTree3,
    ref_step: usize,
    cluster_distance: f64,
    cluster_angle: f64,
) -> Vec<VotedPose> {
    if model.points.len() < 3 || points.len() < 3 || model.entries.is_empty() {
        return Vec::new();
    }
    let v = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let nm = model.points.len();
    let refs: Vec<usize> = (0..points.len()).step_by(ref_step.max(1)).collect();
    let poses: Vec<VotedPose> = refs
        .par_iter()
        .map_init(
            || (vec![0u32; nm * ALPHA_BINS], Vec::new()),
            |(acc, keys), &r| {
                acc.iter_mut().for_each(|a| *a = 0);
                let pr = v(&points[r]);
                let nr = v(&normals[r]).try_normalize(1e-12)?;
                let tg = to_local(&pr, &nr);
                for (i, _) in tree.within(&points[r], model.diameter as f32) {
                    if i == r {
                        continue;
                    }
                    let pi = v(&points[i]);
                    let Some(ni) = v(&normals[i]).try_normalize(1e-12) else {
                        continue;
                    };
                    let Some(f) = feature(&pr, &nr, &pi, &ni) else {
                        continue;
                    };
                    let a_s = alpha(&(tg * Point3::from(pi)));
                    model.lookup_keys(&f, keys);
                    for &k in keys.iter() {
                        let (s, e) = (model.offsets[k] as usize, model.offsets[k + 1] as usize);
                        let stride = (e - s).div_ceil(BUCKET_CAP).max(1);
                        let w = stride as u32;
                        for &(m, a_m) in model.entries[s..e].iter().step_by(stride) {
                            let mut a = a_m as f64 - a_s;
                            if a < -PI {
                                a += 2.0 * PI;
                            } else if a >= PI {
                                a -= 2.0 * PI;
                            }
                            let b = (((a + PI) / (2.0 * PI) * ALPHA_BINS as f64) as usize)
                                .min(ALPHA_BINS - 1);
                            acc[m as usize * ALPHA_BINS + b] += w;
                        }
                    }
                }
                let (best, &n) = acc.iter().enumerate().max_by_key(|(_, &n)| n)?;
                if n == 0 {
                    return None;
                }
                let (m, b) = (best / ALPHA_BINS, best % ALPHA_BINS);
                let a = -PI + (b as f64 + 0.5) * 2.0 * PI / ALPHA_BINS as f64;
                let tm = to_local(&model.points[m], &model.normals[m]);
                let rx = Isometry3::rotation(Vector3::x() * a);
                Some(VotedPose {
                    t_scene_model: tg.inverse() * rx * tm,
                    votes: n as f64,
                })
            },
        )
        .flatten()
        .collect();
    cluster(poses, cluster_distance, cluster_angle)
}

/// Greedy clustering, strongest first; a cluster's pose is its members' vote-weighted mean.
fn cluster(mut poses: Vec<VotedPose>, distance: f64, angle: f64) -> Vec<VotedPose> {
    poses.sort_by(|a, b| b.votes.total_cmp(&a.votes));
    // (seed pose, members)
    let mut clusters: Vec<(Isometry3<f64>, Vec<VotedPose>)> = Vec::new();
    for p in poses {
        let home = clusters.iter_mut().find(|(seed, _)| {
            (seed.translation.vector - p.t_scene_model.translation.vector).norm() <= distance
                && seed.rotation.angle_to(&p.t_scene_model.rotation) <= angle
        });
        match home {
            Some((_, members)) => members.push(p),
            None => clusters.push((p.t_scene_model, vec![p])),
        }
    }
    let mut out: Vec<VotedPose> = clusters
        .into_iter()
        .map(|(seed, members)| {
            let w: f64 = members.iter().map(|m| m.votes).sum();
            let t = members
                .iter()
                .map(|m| m.t_scene_model.translation.vector * m.votes)
                .sum::<Vector3<f64>>()
                / w;
            // Quaternion mean (sign-aligned to the seed), fine for members this close.
            let q0 = seed.rotation.coords;
            let q = members
                .iter()
                .map(|m| {
                    let c = m.t_scene_model.rotation.coords;
                    if c.dot(&q0) < 0.0 {
                        -c * m.votes
                    } else {
                        c * m.votes
                    }
                })
                .sum::<nalgebra::Vector4<f64>>();
            let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q));
            VotedPose {
                t_scene_model: Isometry3::from_parts(Translation3::from(t), r),
                votes: w,
            }
        })
        .collect();
    out.sort_by(|a, b| b.votes.total_cmp(&a.votes));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::sample::sample_surface_spacing;
    use crate::pose::synth;

    #[test]
    fn features_are_invariant_and_alpha_recovers_the_rotation() {
        let p1 = Vector3::new(0.01, 0.02, 0.03);
        let n1 = Vector3::new(0.0, 0.6, 0.8);
        let p2 = Vector3::new(-0.02, 0.05, 0.0);
        let n2 = Vector3::new(1.0, 0.0, 0.0);
        let t = Isometry3::new(Vector3::new(0.3, -0.1, 0.5), Vector3::new(0.4, -1.1, 0.7));
        let f = feature(&p1, &n1, &p2, &n2).unwrap();
        let (q1, q2) = ((t * Point3::from(p1)).coords, (t * Point3::from(p2)).coords);
        let g = feature(&q1, &(t.rotation * n1), &q2, &(t.rotation * n2)).unwrap();
        for k in 0..4 {
            assert!((f[k] - g[k]).abs() < 1e-9);
        }
        // The pose rebuilt from the two local frames and α maps the model pair onto the scene.
        let tm = to_local(&p1, &n1);
        let ts = to_local(&q1, &(t.rotation * n1));
        let a = alpha(&(tm * Point3::from(p2))) - alpha(&(ts * Point3::from(q2)));
        let est = ts.inverse() * Isometry3::rotation(Vector3::x() * a) * tm;
        assert!((est.translation.vector - t.translation.vector).norm() < 1e-9);
        assert!(est.rotation.angle_to(&t.rotation) < 1e-9);
        // Coplanar pairs are skipped.
        let z = Vector3::z();
        assert!(feature(&p1, &z, &(p1 + Vector3::x() * 0.02), &z).is_none());
    }

    #[test]
    fn votes_find_the_exact_pose_of_the_full_model() {
        let mesh = synth::featured_block();
        let cloud = sample_surface_spacing(&mesh, 0.003, 100_000, 3, "part").unwrap();
        let ppf = PpfModel::from_cloud(&cloud, 0.04).unwrap();
        let full = Model::from_cloud(&cloud).unwrap();
        let (points, normals) = downsample(&full.points, &full.normals, ppf.sampling());
        let model = Model {
            points,
            normals,
            spacing: ppf.sampling(),
        };
        let t = Isometry3::new(Vector3::new(0.1, -0.05, 0.6), Vector3::new(0.3, 2.0, -0.4));
        let pts: Vec<[f32; 3]> = model.points.iter().map(|p| synth::apply(&t, p)).collect();
        let nrm: Vec<[f32; 3]> = model
            .normals
            .iter()
            .map(|n| {
                let m = t.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                [m.x as f32, m.y as f32, m.z as f32]
            })
            .collect();
        let tree = KdTree3::new(&pts);
        let t0 = std::time::Instant::now();
        let hyp = vote(&ppf, &pts, &nrm, &tree, 5, 0.02, 0.3);
        eprintln!("{} pairs, vote {:?}", ppf.pairs(), t0.elapsed());
        let best = &hyp[0].t_scene_model;
        // Bounded by the quantisation: α bins of 12° and one sample spacing.
        assert!((best.translation.vector - t.translation.vector).norm() < 0.01);
        assert!(best.rotation.angle_to(&t.rotation) < 8f64.to_radians());
    }
}
