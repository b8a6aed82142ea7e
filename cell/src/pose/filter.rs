//! Cloud filters: invalid-point removal, box crop, voxel downsampling and statistical outlier
//! removal. Every filter returns an unordered cloud (height 1) in the input's frame; normals and
//! colours follow their points.

use super::kdtree::KdTree3;
use cell_types::PointCloud;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;

/// The sub-cloud at `indices` (in that order), keeping normals and colours.
pub fn select(cloud: &PointCloud, indices: &[usize]) -> PointCloud {
    let points: Vec<[f32; 3]> = indices.iter().map(|&i| cloud.points[i]).collect();
    let mut out = PointCloud::unordered(points, cloud.frame.clone());
    out.normals = cloud
        .normals
        .as_ref()
        .map(|n| indices.iter().map(|&i| n[i]).collect());
    out.colors = cloud
        .colors
        .as_ref()
        .map(|c| indices.iter().map(|&i| c[i]).collect());
    out
}

fn finite(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

/// Drop points with a non-finite coordinate (the holes of an ordered cloud).
pub fn remove_invalid(cloud: &PointCloud) -> PointCloud {
    select(cloud, &valid_indices(cloud))
}

/// The indices of `cloud`'s valid points, ascending.
pub fn valid_indices(cloud: &PointCloud) -> Vec<usize> {
    (0..cloud.len())
        .filter(|&i| finite(&cloud.points[i]))
        .collect()
}

/// An oriented box: `t_cloud_box` places the box frame in the cloud's frame; the box spans
/// `min..=max` in its own frame (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct CropBox {
    pub t_cloud_box: Isometry3<f64>,
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl CropBox {
    /// An axis-aligned box in the cloud's frame.
    pub fn aligned(min: [f64; 3], max: [f64; 3]) -> Self {
        CropBox {
            t_cloud_box: Isometry3::identity(),
            min,
            max,
        }
    }

    pub fn contains(&self, p_cloud: &[f32; 3]) -> bool {
        let p = self.t_cloud_box.inverse_transform_point(&Point3::new(
            p_cloud[0] as f64,
            p_cloud[1] as f64,
            p_cloud[2] as f64,
        ));
        (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }
}

/// Points inside `bx` (invalid points are dropped), in their original order.
pub fn crop(cloud: &PointCloud, bx: &CropBox) -> PointCloud {
    select(cloud, &crop_indices(cloud, bx))
}

/// The indices of `cloud`'s valid points inside `bx`, ascending.
pub fn crop_indices(cloud: &PointCloud, bx: &CropBox) -> Vec<usize> {
    (0..cloud.len())
        .into_par_iter()
        .filter(|&i| finite(&cloud.points[i]) && bx.contains(&cloud.points[i]))
        .collect()
}

/// One point per occupied voxel of edge `voxel` (m): the centroid of the voxel's points, their
/// mean normal (renormalised) and mean colour. Invalid points are dropped. Output order is by
/// voxel key, so the result does not depend on the input order.
pub fn voxel_downsample(cloud: &PointCloud, voxel: f64) -> PointCloud {
    assert!(voxel > 0.0, "voxel size must be positive");
    let inv = 1.0 / voxel;
    // Key: 21 bits per axis, offset so that any cloud within ±(2^20·voxel) of the origin fits.
    let key = |p: &[f32; 3]| -> u64 {
        let mut k = 0u64;
        for c in p {
            let v = ((*c as f64 * inv).floor() as i64 + (1 << 20)).clamp(0, (1 << 21) - 1) as u64;
            k = (k << 21) | v;
        }
        k
    };
    let mut keyed: Vec<(u64, u32)> = (0..cloud.len())
        .into_par_iter()
        .filter(|&i| finite(&cloud.points[i]))
        .map(|i| (key(&cloud.points[i]), i as u32))
        .collect();
    keyed.par_sort_unstable();
    // Run boundaries.
    let mut starts: Vec<usize> = Vec::new();
    for i in 0..keyed.len() {
        if i == 0 || keyed[i].0 != keyed[i - 1].0 {
            starts.push(i);
        }
    }
    starts.push(keyed.len());
    let runs: Vec<(usize, usize)> = starts.windows(2).map(|w| (w[0], w[1])).collect();
    let normals = cloud.normals.as_ref();
    let colors = cloud.colors.as_ref();
    type Voxel = ([f32; 3], Option<[f32; 3]>, Option<[u8; 3]>);
    let out: Vec<Voxel> = runs
        .par_iter()
        .map(|&(a, b)| {
            let n = (b - a) as f64;
            let mut s = [0.0f64; 3];
            let mut sn = [0.0f64; 3];
            let mut sc = [0.0f64; 3];
            for &(_, i) in &keyed[a..b] {
                let i = i as usize;
                for (acc, &v) in s.iter_mut().zip(&cloud.points[i]) {
                    *acc += v as f64;
                }
                if let Some(nn) = normals {
                    for k in 0..3 {
                        sn[k] += nn[i][k] as f64;
                    }
                }
                if let Some(cc) = colors {
                    for k in 0..3 {
                        sc[k] += cc[i][k] as f64;
                    }
                }
            }
            let p = [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32];
            let nrm = normals.map(|_| {
                let l = (sn[0] * sn[0] + sn[1] * sn[1] + sn[2] * sn[2])
                    .sqrt()
                    .max(1e-30);
                [(sn[0] / l) as f32, (sn[1] / l) as f32, (sn[2] / l) as f32]
            });
            let col = colors.map(|_| sc.map(|v| (v / n).round().clamp(0.0, 255.0) as u8));
            (p, nrm, col)
        })
        .collect();
    let mut res = PointCloud::unordered(out.iter().map(|v| v.0).collect(), cloud.frame.clone());
    if normals.is_some() {
        res.normals = Some(out.iter().map(|v| v.1.unwrap_or([0.0, 0.0, 1.0])).collect());
    }
    if colors.is_some() {
        res.colors = Some(out.iter().map(|v| v.2.unwrap_or([0; 3])).collect());
    }
    res
}

/// Statistical outlier removal: a point is kept when its mean distance to its `k` nearest
/// neighbours is at most `mean + std_ratio · std` of that statistic over the cloud. Returns the
/// filtered cloud and the kept indices.
pub fn remove_statistical_outliers(
    cloud: &PointCloud,
    k: usize,
    std_ratio: f64,
) -> (PointCloud, Vec<usize>) {
    let valid: Vec<usize> = (0..cloud.len())
        .filter(|&i| finite(&cloud.points[i]))
        .collect();
    let pts: Vec<[f32; 3]> = valid.iter().map(|&i| cloud.points[i]).collect();
    if pts.len() <= k {
        return (select(cloud, &valid), valid);
    }
    let tree = KdTree3::new(&pts);
    let mean_d: Vec<f64> = pts
        .par_iter()
        .map(|p| {
            let nn = tree.knn(p, k + 1); // includes the point itself
            nn.iter().skip(1).map(|r| (r.1 as f64).sqrt()).sum::<f64>() / k as f64
        })
        .collect();
    let n = mean_d.len() as f64;
    let mean = mean_d.iter().sum::<f64>() / n;
    let std = (mean_d.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let limit = mean + std_ratio * std;
    let kept: Vec<usize> = valid
        .iter()
        .zip(&mean_d)
        .filter(|(_, d)| **d <= limit)
        .map(|(i, _)| *i)
        .collect();
    (select(cloud, &kept), kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, step: f32) -> PointCloud {
        let mut pts = Vec::new();
        for i in 0..n {
            for j in 0..n {
                pts.push([i as f32 * step, j as f32 * step, 0.0]);
            }
        }
        PointCloud::unordered(pts, "camera")
    }

    #[test]
    fn voxel_gives_centroids() {
        // 10×10 grid at 1 mm, 5 mm voxels (offset so no point sits on a boundary):
        // 4 voxels of 25 points each.
        let mut c = grid(10, 0.001);
        for p in &mut c.points {
            p[0] += 0.0002;
            p[1] += 0.0002;
        }
        c.points.push([f32::NAN, 0.0, 0.0]);
        c.width += 1;
        let d = voxel_downsample(&c, 0.005);
        assert_eq!(d.len(), 4);
        let mut xs: Vec<f32> = d.points.iter().map(|p| p[0]).collect();
        xs.sort_by(f32::total_cmp);
        assert!(
            (xs[0] - 0.0022).abs() < 1e-6 && (xs[3] - 0.0072).abs() < 1e-6,
            "{xs:?}"
        );
    }

    #[test]
    fn crop_keeps_the_box() {
        let c = grid(10, 0.01);
        let bx = CropBox::aligned([0.015, 0.015, -1.0], [0.045, 0.035, 1.0]);
        let out = crop(&c, &bx);
        assert_eq!(out.len(), 3 * 2);
        // Rotated box: 90° about z maps box x to cloud y.
        let rot = CropBox {
            t_cloud_box: Isometry3::rotation(nalgebra::Vector3::z() * std::f64::consts::FRAC_PI_2),
            min: [0.015, -0.035, -1.0],
            max: [0.045, -0.015, 1.0],
        };
        // Box-frame x in [0.015, 0.045] is cloud y; box-frame y = -cloud x in [-0.035, -0.015].
        assert_eq!(crop(&c, &rot).len(), 2 * 3);
    }

    #[test]
    fn outliers_are_removed() {
        let mut c = grid(20, 0.001);
        c.points.push([0.5, 0.5, 0.5]);
        c.points.push([-0.3, 0.1, 0.2]);
        c.width += 2;
        let (out, kept) = remove_statistical_outliers(&c, 8, 2.0);
        assert_eq!(out.len(), 400);
        assert!(!kept.contains(&400) && !kept.contains(&401));
    }
}
