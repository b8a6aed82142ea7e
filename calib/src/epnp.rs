//! EPnP (Lepetit, Moreno-Noguer, Fua 2009): the object points as barycentric combinations of
//! 4 control points (3 for a planar object), the camera-frame control points from the null space
//! of a 2n × 12 (9) linear system, the null-space weights from the control points' mutual
//! distances (linearisations N = 1, 2, 3 followed by Gauss-Newton), and the pose from a rigid
//! registration of the reconstructed points. The solution with the smallest reprojection error
//! in normalised coordinates wins.

use crate::registration::register_points;
use crate::CalibError;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Point3, Vector3};

/// Pose `T_camera_object` from object points and undistorted normalised image points
/// (x = X/Z, y = Y/Z), n ≥ 4 (planar) or n ≥ 6 (general; EPnP works from 4 but is then
/// ill-conditioned).
pub fn epnp(obj: &[Vector3<f64>], norm: &[[f64; 2]]) -> Result<Isometry3<f64>, CalibError> {
    let n = obj.len();
    if n != norm.len() || n < 4 {
        return Err(CalibError::Input(format!(
            "EPnP needs at least 4 correspondences, got {n} object and {} image points",
            norm.len()
        )));
    }
    // Control points: centroid plus the principal axes scaled by the spread along them.
    let c0 = obj.iter().sum::<Vector3<f64>>() / n as f64;
    let mut cov = Matrix3::zeros();
    for p in obj {
        cov += (p - c0) * (p - c0).transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut axes: Vec<(f64, Vector3<f64>)> = (0..3)
        .map(|i| (eig.eigenvalues[i], eig.eigenvectors.column(i).into_owned()))
        .collect();
    axes.sort_by(|a, b| b.0.total_cmp(&a.0));
    if axes[1].0 <= 1e-18 * axes[0].0.max(1e-300) {
        return Err(CalibError::Degenerate(
            "EPnP: the object points are collinear".into(),
        ));
    }
    let planar = axes[2].0 <= 1e-14 * axes[0].0;
    let nc = if planar { 3 } else { 4 };
    let mut ctrl = vec![c0];
    for (lambda, axis) in axes.iter().take(nc - 1) {
        ctrl.push(c0 + axis * (lambda / n as f64).sqrt());
    }
    // Barycentric coordinates: p − c0 = Σ_j α_j (c_j − c0), α_0 = 1 − Σ α_j.
    let basis = Matrix3::from_columns(&[
        ctrl[1] - c0,
        ctrl[2] - c0,
        if planar { axes[2].1 } else { ctrl[3] - c0 },
    ]);
    let inv = basis
        .try_inverse()
        .ok_or_else(|| CalibError::Solver("EPnP: singular control points".into()))?;
    let alphas: Vec<Vec<f64>> = obj
        .iter()
        .map(|p| {
            let a = inv * (p - c0);
            let mut al = vec![1.0 - a.x - a.y - if planar { 0.0 } else { a.z }, a.x, a.y];
            if !planar {
                al.push(a.z);
            }
            al
        })
        .collect();
    // M x = 0 with x = the camera-frame control points stacked.
    let dim = 3 * nc;
    let mut m = DMatrix::zeros(2 * n, dim);
    for (i, (al, uv)) in alphas.iter().zip(norm).enumerate() {
        for (j, a) in al.iter().enumerate() {
            m[(2 * i, 3 * j)] = *a;
            m[(2 * i, 3 * j + 2)] = -a * uv[0];
            m[(2 * i + 1, 3 * j + 1)] = *a;
            m[(2 * i + 1, 3 * j + 2)] = -a * uv[1];
        }
    }
    let mtm = m.transpose() * &m;
    let e = mtm.symmetric_eigen();
    let mut idx: Vec<usize> = (0..dim).collect();
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let kernel: Vec<DVector<f64>> = idx
        .iter()
        .take(4)
        .map(|&i| e.eigenvectors.column(i).into_owned())
        .collect();

    let pairs: Vec<(usize, usize)> = (0..nc)
        .flat_map(|i| (i + 1..nc).map(move |j| (i, j)))
        .collect();
    let d2: Vec<f64> = pairs
        .iter()
        .map(|&(i, j)| (ctrl[i] - ctrl[j]).norm_squared())
        .collect();
    let point = |v: &DVector<f64>, j: usize| Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2]);

    let mut best: Option<(f64, Isometry3<f64>)> = None;
    let max_n = if planar { 3 } else { 4 };
    for nk in 1..=max_n {
        let Some(beta0) = linearized_betas(&kernel[..nk], &pairs, &d2, nc, &point) else {
            continue;
        };
        let beta = gauss_newton(&kernel[..nk], &pairs, &d2, nc, &point, beta0);
        let mut x = DVector::zeros(dim);
        for (b, k) in beta.iter().zip(&kernel) {
            x += k * *b;
        }
        let cam_ctrl: Vec<Vector3<f64>> = (0..nc).map(|j| point(&x, j)).collect();
        let mut cam: Vec<Vector3<f64>> = alphas
            .iter()
            .map(|al| al.iter().zip(&cam_ctrl).map(|(a, c)| c * *a).sum())
            .collect();
        // The null space has an arbitrary sign: points must lie in front of the camera.
        if cam.iter().filter(|p| p.z < 0.0).count() * 2 > n {
            cam.iter_mut().for_each(|p| *p = -*p);
        }
        let Ok(pose) = register_points(&cam, obj, None) else {
            continue;
        };
        let err = reprojection_norm(&pose, obj, norm);
        if best.as_ref().is_none_or(|b| err < b.0) {
            best = Some((err, pose));
        }
    }
    best.map(|b| b.1)
        .ok_or_else(|| CalibError::Solver("EPnP found no pose".into()))
}

/// Mean squared reprojection error in normalised image coordinates.
pub(crate) fn reprojection_norm(
    pose: &Isometry3<f64>,
    obj: &[Vector3<f64>],
    norm: &[[f64; 2]],
) -> f64 {
    let mut s = 0.0;
    for (p, uv) in obj.iter().zip(norm) {
        let q = pose * Point3::from(*p);
        if q.z <= 0.0 {
            s += 1e6;
            continue;
        }
        s += (q.x / q.z - uv[0]).powi(2) + (q.y / q.z - uv[1]).powi(2);
    }
    s / obj.len().max(1) as f64
}

/// Distance residuals ‖c_i − c_j‖² − d_ij² of x = Σ β_k v_k.
fn distance_residuals(
    kernel: &[DVector<f64>],
    pairs: &[(usize, usize)],
    d2: &[f64],
    beta: &[f64],
    point: &dyn Fn(&DVector<f64>, usize) -> Vector3<f64>,
) -> DVector<f64> {
    let mut x = DVector::zeros(kernel[0].len());
    for (b, k) in beta.iter().zip(kernel) {
        x += k * *b;
    }
    DVector::from_iterator(
        pairs.len(),
        pairs
            .iter()
            .zip(d2)
            .map(|(&(i, j), d)| (point(&x, i) - point(&x, j)).norm_squared() - d),
    )
}

/// Initial β by linearisation: the products β_a β_b as unknowns of a linear system in the
/// distance constraints, then β_a from the squares (signs from β_1 β_a).
fn linearized_betas(
    kernel: &[DVector<f64>],
    pairs: &[(usize, usize)],
    d2: &[f64],
    _nc: usize,
    point: &dyn Fn(&DVector<f64>, usize) -> Vector3<f64>,
) -> Option<Vec<f64>> {
    let nk = kernel.len();
    let monos: Vec<(usize, usize)> = (0..nk).flat_map(|a| (a..nk).map(move |b| (a, b))).collect();
    if monos.len() > pairs.len() {
        // Under-determined (N = 4 of the general case): start from the N = 3 answer.
        let mut b = linearized_betas(&kernel[..nk - 1], pairs, d2, _nc, point)?;
        b.push(0.0);
        return Some(b);
    }
    let mut l = DMatrix::zeros(pairs.len(), monos.len());
    for (r, &(i, j)) in pairs.iter().enumerate() {
        let dv: Vec<Vector3<f64>> = kernel.iter().map(|k| point(k, i) - point(k, j)).collect();
        for (c, &(a, b)) in monos.iter().enumerate() {
            let f = if a == b { 1.0 } else { 2.0 };
            l[(r, c)] = f * dv[a].dot(&dv[b]);
        }
    }
    let rhs = DVector::from_column_slice(d2);
    let sol = crate::se3::lstsq(&l, &rhs);
    let sq = |a: usize| {
        monos
            .iter()
            .position(|&m| m == (a, a))
            .map(|c| sol[c])
            .unwrap_or(0.0)
    };
    let b0 = sq(0).abs().sqrt();
    if !b0.is_finite() || b0 == 0.0 {
        return None;
    }
    let mut beta = vec![b0];
    for a in 1..nk {
        let cross = monos.iter().position(|&m| m == (0, a)).map(|c| sol[c]);
        let mag = sq(a).abs().sqrt();
        let sign = cross.map(|c| c.signum()).unwrap_or(1.0);
        beta.push(sign * mag);
    }
    beta.iter().all(|b| b.is_finite()).then_some(beta)
}

/// Gauss-Newton on β over the distance residuals (a few iterations converge).
fn gauss_newton(
    kernel: &[DVector<f64>],
    pairs: &[(usize, usize)],
    d2: &[f64],
    _nc: usize,
    point: &dyn Fn(&DVector<f64>, usize) -> Vector3<f64>,
    mut beta: Vec<f64>,
) -> Vec<f64> {
    let nk = kernel.len();
    let mut cost = distance_residuals(kernel, pairs, d2, &beta, point).norm_squared();
    for _ in 0..10 {
        let mut x = DVector::zeros(kernel[0].len());
        for (b, k) in beta.iter().zip(kernel) {
            x += k * *b;
        }
        let r = distance_residuals(kernel, pairs, d2, &beta, point);
        let mut jac = DMatrix::zeros(pairs.len(), nk);
        for (row, &(i, j)) in pairs.iter().enumerate() {
            let d = point(&x, i) - point(&x, j);
            for (a, k) in kernel.iter().enumerate() {
                jac[(row, a)] = 2.0 * d.dot(&(point(k, i) - point(k, j)));
            }
        }
        let step = crate::se3::lstsq(&jac, &(-r));
        let cand: Vec<f64> = beta.iter().zip(step.iter()).map(|(b, s)| b + s).collect();
        let c = distance_residuals(kernel, pairs, d2, &cand, point).norm_squared();
        if c.is_nan() || c >= cost {
            break;
        }
        let done = cost - c < 1e-30 + 1e-16 * cost;
        beta = cand;
        cost = c;
        if done {
            break;
        }
    }
    beta
}
