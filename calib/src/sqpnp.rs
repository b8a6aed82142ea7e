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

/// Eigenvalues of Ω below this count as its null space (the reference implementation's value).
const RANK_TOLERANCE: f64 = 1e-7;

/// Pose `T_camera_object` from object points and undistorted normalised image points
/// (x = X/Z, y = Y/Z), n ≥ 3.
pub fn sqpnp(obj: &[Vector3<f64>], norm: &[[f64; 2]]) -> Result<Isometry3<f64>, CalibError> {
    sqpnp_starts(obj, norm, true)
}

/// [`sqpnp`], where `more_starts` false tries only the null-space (or smallest) eigenvectors
/// of Ω. RANSAC's samples take that: a sample with an outlier has a large cost, which the
/// pruning rule below cannot stop, so every start ran 15 steps for a hypothesis that loses
/// anyway; a clean sample's minimum lies in the smallest eigenvector's basin in practice.
pub(crate) fn sqpnp_starts(
    obj: &[Vector3<f64>],
    norm: &[[f64; 2]],
    more_starts: bool,
) -> Result<Isometry3<f64>, CalibError> {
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
    let try_start = |e: V9, best: &mut Option<(f64, V9)>| {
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
                *best = Some((cost, r));
            }
        }
    };
    // The starts, as the paper's reference implementation takes them: the eigenvectors of Ω's
    // null space (a planar object adds three: the unobserved third column), or the smallest
    // one; then the next larger ones only while the best cost so far exceeds 3λ, about what
    // a rotation (|r|² = 3) near that eigenvector costs. Trying a fixed five both ways spent
    // most of a millisecond in starts that could not win.
    let null_dim = idx
        .iter()
        .filter(|&&i| eig.eigenvalues[i] < RANK_TOLERANCE)
        .count()
        .max(1);
    for &i in &idx[..null_dim] {
        try_start(eig.eigenvectors.column(i).into_owned(), &mut best);
    }
    if more_starts {
        for &i in &idx[null_dim..] {
            if best
                .as_ref()
                .is_some_and(|b| b.0 <= 3.0 * eig.eigenvalues[i])
            {
                break;
            }
            try_start(eig.eigenvectors.column(i).into_owned(), &mut best);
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
        let Some(delta) = sqp_step(omega, &r) else {
            break;
        };
        r += delta;
        // Quadratic convergence: one more step after this one would move r by about the
        // square of this step, far below double precision on unit-size entries.
        if delta.norm() < 1e-9 {
            break;
        }
    }
    nearest_rotation(&r)
}

/// One SQP step δ = Q x + N z: Q an orthonormal basis of range(Hᵀ) and N one of H's null
/// space, x from the linearised constraints H δ = −h and z minimising the objective along N.
/// Gram-Schmidt on H's rows makes H Q lower-triangular, so x is a forward substitution; N
/// comes from the columns of I − QQᵀ. This replaced an SVD and an eigen-decomposition per step
/// that made SQPnP cost about a millisecond; it is the minimal solver inside the estimator's
/// PnP-RANSAC. None where H is rank-deficient (r far from a rotation) or the step is singular.
fn sqp_step(omega: &M9, r: &V9) -> Option<V9> {
    let (h, jac) = constraints(r);
    let scale = jac.norm().max(f64::MIN_POSITIVE);
    let rows: [V9; 6] = std::array::from_fn(|k| jac.row(k).transpose());
    let mut q = [V9::zeros(); 6];
    for k in 0..6 {
        let mut v = rows[k];
        // Twice, for orthogonality to working precision ("twice is enough").
        for _ in 0..2 {
            for qj in &q[..k] {
                let c = qj.dot(&v);
                v.axpy(-c, qj, 1.0);
            }
        }
        let n = v.norm();
        if n < 1e-9 * scale {
            return None;
        }
        q[k] = v / n;
    }
    // (H Q)[k][j] = row k · q_j is zero for j > k: row k lies in span(q_0..q_k).
    let mut x = [0.0; 6];
    for k in 0..6 {
        let mut acc = -h[k];
        for j in 0..k {
            acc -= rows[k].dot(&q[j]) * x[j];
        }
        x[k] = acc / rows[k].dot(&q[k]);
    }
    let mut d0 = V9::zeros();
    for k in 0..6 {
        d0.axpy(x[k], &q[k], 1.0);
    }
    // Null space: the projector's columns with the largest parts outside what is taken.
    let projected: [V9; 9] = std::array::from_fn(|i| {
        let mut v = V9::zeros();
        v[i] = 1.0;
        for qj in &q {
            v.axpy(-qj[i], qj, 1.0);
        }
        v
    });
    let mut null = [V9::zeros(); 3];
    let mut used = [false; 9];
    for k in 0..3 {
        let mut pick: Option<(usize, V9, f64)> = None;
        for i in (0..9).filter(|&i| !used[i]) {
            let mut v = projected[i];
            for nj in &null[..k] {
                let c = nj.dot(&v);
                v.axpy(-c, nj, 1.0);
            }
            let n2 = v.norm_squared();
            if pick.as_ref().is_none_or(|p| n2 > p.2) {
                pick = Some((i, v, n2));
            }
        }
        let (i, v, n2) = pick?;
        if n2 < 1e-12 {
            return None;
        }
        used[i] = true;
        null[k] = v / n2.sqrt();
    }
    let on: [V9; 3] = std::array::from_fn(|k| omega * null[k]);
    let w = Matrix3::from_fn(|a, b| null[a].dot(&on[b]));
    let rd = r + d0;
    let g = Vector3::from_fn(|a, _| on[a].dot(&rd));
    let z = -(w.try_inverse()? * g);
    Some(d0 + null[0] * z[0] + null[1] * z[1] + null[2] * z[2])
}
