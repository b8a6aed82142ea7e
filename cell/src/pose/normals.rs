//! Normal estimation: PCA over the k nearest neighbours (the eigenvector of the smallest
//! eigenvalue of the neighbourhood covariance), oriented toward a viewpoint (the sensor origin
//! in the cloud's frame), so normals point out of the seen surface.

use super::kdtree::KdTree3;
use cell_types::PointCloud;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// Covariance of the points at `idx` and their centroid.
pub(crate) fn covariance(
    points: &[[f32; 3]],
    idx: impl Iterator<Item = usize>,
) -> (Matrix3<f64>, Vector3<f64>, usize) {
    let mut s = Vector3::zeros();
    let mut ss = Matrix3::zeros();
    let mut n = 0usize;
    for i in idx {
        let p = Vector3::new(
            points[i][0] as f64,
            points[i][1] as f64,
            points[i][2] as f64,
        );
        s += p;
        ss += p * p.transpose();
        n += 1;
    }
    if n == 0 {
        return (Matrix3::zeros(), Vector3::zeros(), 0);
    }
    let m = s / n as f64;
    (ss / n as f64 - m * m.transpose(), m, n)
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix.
pub(crate) fn smallest_eigenvector(c: &Matrix3<f64>) -> Vector3<f64> {
    let e = SymmetricEigen::new(*c);
    let mut k = 0;
    for i in 1..3 {
        if e.eigenvalues[i] < e.eigenvalues[k] {
            k = i;
        }
    }
    e.eigenvectors
        .column(k)
        .into_owned()
        .try_normalize(1e-300)
        .unwrap_or_else(Vector3::z)
}

/// Estimate normals for every point of `cloud` from its `k` nearest neighbours (k ≥ 3), oriented
/// toward `viewpoint` (in the cloud's frame). Invalid points get a zero normal. The normals are
/// stored in the cloud.
pub fn estimate_normals(cloud: &mut PointCloud, k: usize, viewpoint: [f64; 3]) {
    let k = k.max(3);
    let valid: Vec<usize> = (0..cloud.len())
        .filter(|&i| cloud.points[i].iter().all(|v| v.is_finite()))
        .collect();
    let pts: Vec<[f32; 3]> = valid.iter().map(|&i| cloud.points[i]).collect();
    let tree = KdTree3::new(&pts);
    let vp = Vector3::from(viewpoint);
    let est: Vec<[f32; 3]> = pts
        .par_iter()
        .map(|p| {
            let nn = tree.knn(p, k);
            let (c, _, n) = covariance(&pts, nn.iter().map(|r| r.0));
            let mut nrm = if n >= 3 {
                smallest_eigenvector(&c)
            } else {
                Vector3::z()
            };
            let to_view = vp - Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if nrm.dot(&to_view) < 0.0 {
                nrm = -nrm;
            }
            [nrm.x as f32, nrm.y as f32, nrm.z as f32]
        })
        .collect();
    let mut normals = vec![[0.0f32; 3]; cloud.len()];
    for (j, &i) in valid.iter().enumerate() {
        normals[i] = est[j];
    }
    cloud.normals = Some(normals);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_normals_face_the_viewpoint() {
        // Tilted plane z = 0.5 + 0.2x, seen from the origin: normal ∝ (0.2, 0, -1).
        let mut pts = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                let (x, y) = (i as f32 * 0.002, j as f32 * 0.002);
                pts.push([x, y, 0.5 + 0.2 * x]);
            }
        }
        let mut c = PointCloud::unordered(pts, "camera");
        estimate_normals(&mut c, 10, [0.0, 0.0, 0.0]);
        let want = Vector3::new(0.2, 0.0, -1.0).normalize();
        for n in c.normals.unwrap() {
            let n = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
            assert!((n - want).norm() < 1e-4, "{n:?}");
        }
    }
}
