//! SQPnP (Terzakis & Lourakis, ECCV 2020): PnP as the minimisation of rᵀ Ω r over rotation
//! matrices (r = the rotation's 9 entries, row-major), Ω the 9 × 9 matrix of the object-space
//! error with the optimal translation eliminated; solved by sequential quadratic programming on
//! the six orthonormality constraints, started from the nearest rotations to the eigenvectors of
//! Ω's smallest eigenvalues (both signs), keeping the best solution with the points in front.
//! Works for planar and non-planar objects from 3 points on; the answer is the global minimum
//! of the object-space error whenever one of the starts lies in its basin, which the paper shows
//! holds for the eigenvector starts.

use crate::se3::{iso, project_to_so3};
use crate::CalibError;
use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, Vector3};

type M9 = SMatrix<f64, 9, 9>;
type V9 = SVector<f64, 9>;
type M39 = SMatrix<f64, 3, 9>;

/// Pose `T_camera_object` from object points and undistorted normalised image points
/// (x = X/Z, y = Y/Z), n ≥ 3.
pub fn sqpnp(obj: &[Vector3<f64>], norm: &[[f64; 2]]) -> Result<Isometry3<f64>, CalibError> {
    let n = obj.len();
    if n != norm.len() || n < 3 {
        return Err(CalibError::Input(format!(
            "SQPnP needs at least 3 correspondences, got {n} object and {} image points",
            norm.len()
        )));
    }
    // Work about the object centroid for conditioning; shift the translation back at the end.
    let c = obj.iter().sum::<Vector3<f64>>() / n as f64;
    let pts: Vec<Vector3<f64>> = obj.iter().map(|p| p - c).collect();
    let a_of = |p: &Vector3<f64>| {
        let mut a = M39::zeros();
        for row in 0..3 {
            a[(row, 3 * row)] = p.x;
            a[(row, 3 * row + 1)] = p.y;
            a[(row, 3 * row + 2)] = p.z;
        }
        a
    };
    // Orthogonal projector onto the complement of each viewing ray.
    let projs: Vec<Matrix3<f64>> = norm
        .iter()
        .map(|uv| {
            let x = Vector3::new(uv[0], uv[1], 1.0);
            Matrix3::identity() - x * x.transpose() / x.norm_squared()
        })
        .collect();
    let sum_m: Matrix3<f64> = projs.iter().sum();
    let inv_m = sum_m
        .try_inverse()
        .ok_or_else(|| CalibError::Degenerate("SQPnP: all viewing rays are parallel".into()))?;
    let mut qa = M39::zeros();
    for (m, p) in projs.iter().zip(&pts) {
        qa += m * a_of(p);
    }
    // t = T r minimises the object-space error for a given rotation.
    let t_of_r: M39 = -(inv_m * qa);
    let mut omega = M9::zeros();
    for (m, p) in projs.iter().zip(&pts) {
        let b = a_of(p) + t_of_r;
        omega += b.transpose() * m * b;
    }
    omega = (omega + omega.transpose()) * 0.5;

    let eig = omega.symmetric_eigen();
    let mut idx: Vec<usize> = (0..9).collect();
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let mut best: Option<(f64, V9)> = None;
    // A planar object adds three near-zero eigenvalues (the unobserved third column), so the
    // smallest five are tried.
    for &i in idx.iter().take(5) {
        let e = eig.eigenvectors.column(i).into_owned();
        for sign in [1.0, -1.0] {
            let r0 = nearest_rotation(&(e * sign * 3f64.sqrt()));
            let r = sqp(&omega, r0);
            let rm = to_mat(&r);
            let t = t_of_r * r;
            // Cheirality: most points in front of the camera.
            let front = pts.iter().filter(|p| (rm * *p + t).z > 0.0).count();
            if front * 2 <= n {
                continue;
            }
            let cost = (r.transpose() * omega * r)[0];
            if best.as_ref().is_none_or(|b| cost < b.0) {
                best = Some((cost, r));
            }
        }
    }
    let (_, r) = best.ok_or_else(|| {
        CalibError::Solver("SQPnP: no solution with the points in front of the camera".into())
    })?;
    let rm = to_mat(&r);
    let t = t_of_r * r - rm * c;
    Ok(iso(&rm, &t))
}

fn to_mat(r: &V9) -> Matrix3<f64> {
    Matrix3::new(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8])
}

fn to_vec(m: &Matrix3<f64>) -> V9 {
    V9::from_iterator((0..3).flat_map(|i| (0..3).map(move |j| m[(i, j)])))
}

fn nearest_rotation(r: &V9) -> V9 {
    to_vec(&project_to_so3(&to_mat(r)))
}

/// Orthonormality constraints h(r) = 0 (three unit rows, three orthogonal row pairs) and their
/// Jacobian.
fn constraints(r: &V9) -> (SVector<f64, 6>, SMatrix<f64, 6, 9>) {
    let row = |i: usize| Vector3::new(r[3 * i], r[3 * i + 1], r[3 * i + 2]);
    let (r0, r1, r2) = (row(0), row(1), row(2));
    let h = SVector::<f64, 6>::from([
        r0.norm_squared() - 1.0,
        r1.norm_squared() - 1.0,
        r2.norm_squared() - 1.0,
        r0.dot(&r1),
        r0.dot(&r2),
        r1.dot(&r2),
    ]);
    let mut jac = SMatrix::<f64, 6, 9>::zeros();
    let put = |jac: &mut SMatrix<f64, 6, 9>, k: usize, i: usize, v: &Vector3<f64>| {
        for c in 0..3 {
            jac[(k, 3 * i + c)] += v[c];
        }
    };
    put(&mut jac, 0, 0, &(2.0 * r0));
    put(&mut jac, 1, 1, &(2.0 * r1));
    put(&mut jac, 2, 2, &(2.0 * r2));
    put(&mut jac, 3, 0, &r1);
    put(&mut jac, 3, 1, &r0);
    put(&mut jac, 4, 0, &r2);
    put(&mut jac, 4, 2, &r0);
    put(&mut jac, 5, 1, &r2);
    put(&mut jac, 5, 2, &r1);
    (h, jac)
}

/// SQP iterations: min (r+δ)ᵀΩ(r+δ) s.t. h(r) + H δ = 0, solved in the null space of H.
fn sqp(omega: &M9, mut r: V9) -> V9 {
    for _ in 0..15 {
        let (h, jac) = constraints(&r);
        let svd = jac.transpose().svd(true, false);
        let Some(u) = svd.u else { break };
        // Columns 0..6 of U span range(Hᵀ); 6..9 its null space (H has full row rank near SO(3)).
        let mut range = SMatrix::<f64, 9, 6>::zeros();
        let mut null = SMatrix::<f64, 9, 3>::zeros();
        let mut order: Vec<usize> = (0..6).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        for (k, &i) in order.iter().enumerate() {
            range.set_column(k, &u.column(i));
        }
        // Complete the basis: the null space of H is orthogonal to range(Hᵀ).
        let proj = M9::identity() - range * range.transpose();
        let pe = proj.symmetric_eigen();
        let mut pidx: Vec<usize> = (0..9).collect();
        pidx.sort_by(|&a, &b| pe.eigenvalues[b].total_cmp(&pe.eigenvalues[a]));
        for (k, &i) in pidx.iter().take(3).enumerate() {
            null.set_column(k, &pe.eigenvectors.column(i));
        }
        let Some(d0) = (jac * range).try_inverse().map(|m| -(range * (m * h))) else {
            break;
        };
        let a = null.transpose() * omega * null;
        let b = null.transpose() * omega * (r + d0);
        let Some(z) = a.try_inverse().map(|ai| -(ai * b)) else {
            break;
        };
        let delta = d0 + null * z;
        r += delta;
        if delta.norm() < 1e-12 {
            break;
        }
    }
    nearest_rotation(&r)
}
