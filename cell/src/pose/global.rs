//! Global registration with no initial pose: FPFH features (Rusu et al. 2009) on downsampled
//! model and scene, feature correspondences (nearest neighbour in feature space, optionally
//! mutual), and RANSAC over triples with edge-length and correspondence-distance pre-checks.
//! Returns several distinct hypotheses (T_scene_model), best first, for refinement and
//! verification (which also decides "ambiguous").

use super::icp::{kabsch_rotation, Model, Target};
use super::kdtree::KdTree3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// 33-bin Fast Point Feature Histogram.
pub type Fpfh = [f32; 33];

/// Pair feature (Open3D's convention): (θ-like angle atan2, φ, α, distance).
fn pair_feature(
    p1: &Vector3<f64>,
    n1: &Vector3<f64>,
    p2: &Vector3<f64>,
    n2: &Vector3<f64>,
) -> Option<[f64; 3]> {
    let mut dp = p2 - p1;
    let f4 = dp.norm();
    if f4 == 0.0 {
        return None;
    }
    let (mut a, mut b) = (*n1, *n2);
    let angle1 = n1.dot(&dp) / f4;
    let angle2 = n2.dot(&dp) / f4;
    let f3 = if angle1.abs().acos() > angle2.abs().acos() {
        a = *n2;
        b = *n1;
        dp = -dp;
        -angle2
    } else {
        angle1
    };
    let v = dp.cross(&a);
    let vn = v.norm();
    if vn == 0.0 {
        return None;
    }
    let v = v / vn;
    let w = a.cross(&v);
    let f2 = v.dot(&b);
    let f1 = w.dot(&b).atan2(a.dot(&b));
    Some([f1, f2, f3])
}

fn bin(v: f64, lo: f64, hi: f64) -> usize {
    (((v - lo) / (hi - lo) * 11.0).floor() as i64).clamp(0, 10) as usize
}

/// FPFH of every point (`points`, unit `normals`), neighbourhood radius `radius` (m).
pub fn fpfh(points: &[[f32; 3]], normals: &[[f32; 3]], radius: f64, tree: &KdTree3) -> Vec<Fpfh> {
    let v = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let neigh: Vec<Vec<(usize, f32)>> = points
        .par_iter()
        .map(|p| tree.within(p, radius as f32))
        .collect();
    let spfh: Vec<[f64; 33]> = (0..points.len())
        .into_par_iter()
        .map(|i| {
            let mut h = [0.0; 33];
            let nb = &neigh[i];
            let (p1, n1) = (v(&points[i]), v(&normals[i]));
            let mut cnt = 0usize;
            let mut feats = Vec::with_capacity(nb.len());
            for &(j, _) in nb {
                if j == i {
                    continue;
                }
                if let Some(f) = pair_feature(&p1, &n1, &v(&points[j]), &v(&normals[j])) {
                    feats.push(f);
                    cnt += 1;
                }
            }
            if cnt > 0 {
                let inc = 100.0 / cnt as f64;
                for f in feats {
                    h[bin(f[0], -std::f64::consts::PI, std::f64::consts::PI)] += inc;
                    h[11 + bin(f[1], -1.0, 1.0)] += inc;
                    h[22 + bin(f[2], -1.0, 1.0)] += inc;
                }
            }
            h
        })
        .collect();
    (0..points.len())
        .into_par_iter()
        .map(|i| {
            let mut h = spfh[i];
            let nb = &neigh[i];
            let mut sum = [0.0f64; 3];
            let mut acc = [0.0f64; 33];
            let mut k = 0;
            for &(j, d2) in nb {
                if j == i || d2 <= 0.0 {
                    continue;
                }
                let w = 1.0 / (d2 as f64).sqrt();
                for b in 0..33 {
                    acc[b] += w * spfh[j][b];
                }
                k += 1;
            }
            if k > 0 {
                for b in 0..33 {
                    h[b] += acc[b] / k as f64;
                }
            }
            for b in 0..33 {
                sum[b / 11] += h[b];
            }
            let mut out = [0f32; 33];
            for b in 0..33 {
                let s = sum[b / 11];
                out[b] = if s > 0.0 {
                    (h[b] * 100.0 / s) as f32
                } else {
                    0.0
                };
            }
            out
        })
        .collect()
}

/// Which global registration method a part uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GlobalMethod {
    /// Point-pair-feature voting ([`super::ppf`]): the robust choice for CAD parts on partial
    /// views.
    #[default]
    Ppf,
    /// FPFH features and RANSAC ([`register_global`]).
    Fpfh,
}

/// Global registration settings (lengths in metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GlobalConfig {
    pub method: GlobalMethod,
    /// PPF: every `ref_step`-th scene feature point is a voting reference.
    pub ref_step: usize,
    /// PPF: how many vote clusters are pre-scored (fitness and free space on the feature
    /// clouds) before the best `hypotheses` go to ICP.
    pub candidates: usize,
    /// PPF: model and scene sampling (and feature distance step) as a fraction of the part's
    /// bounding-box diagonal.
    pub ppf_sampling: f64,
    /// Voxel used for the feature clouds (model and scene).
    pub voxel: f64,
    /// FPFH radius (typically 5 voxels).
    pub feature_radius: f64,
    /// A correspondence is an inlier when the model point maps within this of its scene point.
    pub inlier_distance: f64,
    /// Edge-length similarity pre-check (0..1; 0.9 = edges within 10 %).
    pub edge_similarity: f64,
    pub max_iterations: usize,
    /// Keep only mutual nearest feature correspondences.
    pub mutual: bool,
    /// How many distinct hypotheses to return.
    pub hypotheses: usize,
    pub seed: u64,
}

impl Default for GlobalConfig {
    fn default() -> Self {
        GlobalConfig {
            method: GlobalMethod::Ppf,
            ref_step: 2,
            candidates: 60,
            ppf_sampling: 0.04,
            voxel: 0.004,
            feature_radius: 0.02,
            inlier_distance: 0.006,
            edge_similarity: 0.9,
            max_iterations: 100_000,
            mutual: false,
            hypotheses: 8,
            seed: 1,
        }
    }
}

/// A pose hypothesis and the number of feature correspondences it explains.
#[derive(Clone, Debug, PartialEq)]
pub struct Hypothesis {
    pub t_scene_model: Isometry3<f64>,
    pub inliers: usize,
    /// Fraction of the feature-cloud model points with a scene point within `inlier_distance`.
    pub fitness: f64,
}

fn fit(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    let n = src.len() as f64;
    let ms = src.iter().sum::<Vector3<f64>>() / n;
    let md = dst.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (d - md) * (s - ms).transpose();
    }
    let r = kabsch_rotation(&h)?;
    Some(Isometry3::from_parts(
        Translation3::from(md - r * ms),
        cell_types::pose::rotation_from_matrix(&r),
    ))
}

/// Feature correspondences model → scene (index pairs).
pub fn match_features(model: &[Fpfh], scene: &[Fpfh], mutual: bool) -> Vec<(usize, usize)> {
    if model.is_empty() || scene.is_empty() {
        return Vec::new();
    }
    let st: ImmutableKdTree<f32, 33> = match ImmutableKdTree::new_from_slice(scene) {
        Ok(t) => t,
        Err(_) => return Vec::new(),
    };
    let fwd: Vec<usize> = model
        .par_iter()
        .map(|f| {
            st.query(f)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .item as usize
        })
        .collect();
    if !mutual {
        return fwd.into_iter().enumerate().collect();
    }
    let mt: ImmutableKdTree<f32, 33> = match ImmutableKdTree::new_from_slice(model) {
        Ok(t) => t,
        Err(_) => return Vec::new(),
    };
    fwd.into_par_iter()
        .enumerate()
        .filter(|&(i, j)| {
            mt.query(&scene[j])
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .item as usize
                == i
        })
        .collect()
}

/// RANSAC over feature correspondences. `model` and `scene` are the feature clouds (points
/// with normals, downsampled to `cfg.voxel`); returns up to `cfg.hypotheses` distinct poses.
pub fn register_global(model: &Model, scene: &Target, cfg: &GlobalConfig) -> Vec<Hypothesis> {
    let Some(scene_normals) = scene.normals.as_ref() else {
        return Vec::new();
    };
    if model.points.len() < 3 || scene.points.len() < 3 {
        return Vec::new();
    }
    let model_tree = KdTree3::new(&model.points);
    let fm = fpfh(
        &model.points,
        &model.normals,
        cfg.feature_radius,
        &model_tree,
    );
    let fs = fpfh(
        &scene.points,
        scene_normals,
        cfg.feature_radius,
        &scene.tree,
    );
    let corr = match_features(&fm, &fs, cfg.mutual);
    if corr.len() < 3 {
        return Vec::new();
    }
    let v = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let src: Vec<Vector3<f64>> = corr.iter().map(|c| v(&model.points[c.0])).collect();
    let dst: Vec<Vector3<f64>> = corr.iter().map(|c| v(&scene.points[c.1])).collect();
    let thr2 = cfg.inlier_distance * cfg.inlier_distance;
    let sim = cfg.edge_similarity;
    let chunks = 64usize;
    let per = cfg.max_iterations.div_ceil(chunks);
    let count_inliers = |t: &Isometry3<f64>| -> usize {
        src.iter()
            .zip(&dst)
            .filter(|(s, d)| ((t * Point3::from(**s)).coords - **d).norm_squared() <= thr2)
            .count()
    };
    let mut found: Vec<(usize, Isometry3<f64>)> = (0..chunks)
        .into_par_iter()
        .flat_map_iter(|c| {
            let mut rng =
                ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(1_000_003).wrapping_add(c as u64));
            let mut local: Vec<(usize, Isometry3<f64>)> = Vec::new();
            for _ in 0..per {
                let idx = [
                    rng.random_range(0..corr.len()),
                    rng.random_range(0..corr.len()),
                    rng.random_range(0..corr.len()),
                ];
                if idx[0] == idx[1] || idx[1] == idx[2] || idx[0] == idx[2] {
                    continue;
                }
                // Edge-length pre-check.
                let mut ok = true;
                for (a, b) in [(0, 1), (1, 2), (0, 2)] {
                    let ls = (src[idx[a]] - src[idx[b]]).norm();
                    let ld = (dst[idx[a]] - dst[idx[b]]).norm();
                    if ls < 2.0 * cfg.voxel || ls.min(ld) < sim * ls.max(ld) {
                        ok = false;
                        break;
                    }
                }
                if !ok {
                    continue;
                }
                let s3 = [src[idx[0]], src[idx[1]], src[idx[2]]];
                let d3 = [dst[idx[0]], dst[idx[1]], dst[idx[2]]];
                let Some(t) = fit(&s3, &d3) else { continue };
                // Correspondence-distance pre-check on the sample itself.
                if (0..3).any(|k| ((t * Point3::from(s3[k])).coords - d3[k]).norm_squared() > thr2)
                {
                    continue;
                }
                let n = count_inliers(&t);
                if n >= 3 {
                    local.push((n, t));
                    local.sort_by_key(|h| std::cmp::Reverse(h.0));
                    local.truncate(32);
                }
            }
            local
        })
        .collect();
    found.sort_by_key(|h| std::cmp::Reverse(h.0));
    // Refit each on all its inliers, then keep distinct poses.
    let mut out: Vec<Hypothesis> = Vec::new();
    for (_, t) in found.into_iter().take(256) {
        let inl: Vec<usize> = (0..src.len())
            .filter(|&k| ((t * Point3::from(src[k])).coords - dst[k]).norm_squared() <= thr2)
            .collect();
        let s: Vec<_> = inl.iter().map(|&k| src[k]).collect();
        let d: Vec<_> = inl.iter().map(|&k| dst[k]).collect();
        let t = fit(&s, &d).unwrap_or(t);
        let distinct = out.iter().all(|h| {
            let e = h.t_scene_model.inverse() * t;
            e.translation.vector.norm() > 2.0 * cfg.inlier_distance || e.rotation.angle() > 0.2
        });
        if distinct {
            let fitness = {
                let hits = model
                    .points
                    .par_iter()
                    .filter(|p| {
                        let q = t * Point3::from(v(p));
                        scene
                            .tree
                            .nearest(&[q.x as f32, q.y as f32, q.z as f32])
                            .is_some_and(|r| (r.1 as f64) <= thr2)
                    })
                    .count();
                hits as f64 / model.points.len() as f64
            };
            out.push(Hypothesis {
                t_scene_model: t,
                inliers: count_inliers(&t),
                fitness,
            });
            if out.len() >= cfg.hypotheses.max(1) * 4 {
                break;
            }
        }
    }
    out.sort_by(|a, b| {
        b.fitness
            .total_cmp(&a.fitness)
            .then(b.inliers.cmp(&a.inliers))
    });
    out.truncate(cfg.hypotheses.max(1));
    out
}
