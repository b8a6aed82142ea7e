//! Small rigid-motion helpers shared by the solvers (nalgebra, f64).

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

/// Skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Closest rotation (Frobenius norm) to a 3×3 matrix, determinant +1.
pub fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let u = svd.u.expect("svd u");
    let vt = svd.v_t.expect("svd v_t");
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

/// The rotation nearest to `m` (see `cell_types::pose::rotation_from_matrix`).
pub fn rot_from_matrix(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    cell_types::pose::rotation_from_matrix(m)
}

pub fn iso(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(*t), rot_from_matrix(r))
}

pub fn rmat(p: &Isometry3<f64>) -> Matrix3<f64> {
    *p.rotation.to_rotation_matrix().matrix()
}

/// `p · exp(δ)` with δ = [ω; v] (rotation vector then translation, in the frame of `p`).
pub fn retract(p: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    let w = Vector3::new(d[0], d[1], d[2]);
    let v = Vector3::new(d[3], d[4], d[5]);
    p * Isometry3::from_parts(Translation3::from(v), UnitQuaternion::from_scaled_axis(w))
}

/// Chordal mean of poses (rotation: projection of the mean matrix; translation: mean).
pub fn mean_pose(poses: &[Isometry3<f64>]) -> Isometry3<f64> {
    let mut m = Matrix3::zeros();
    let mut t = Vector3::zeros();
    for p in poses {
        m += rmat(p);
        t += p.translation.vector;
    }
    let n = poses.len().max(1) as f64;
    iso(&(m / n), &(t / n))
}

/// Least-squares solution of `A x = b` (SVD, minimum norm).
pub fn lstsq(a: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let svd = a.clone().svd(true, true);
    let smax = svd.singular_values.max();
    svd.solve(b, smax * 1e-13)
        .unwrap_or_else(|_| DVector::zeros(a.ncols()))
}

/// Right singular vector of the smallest singular value(s); returns the `k` last ones.
pub fn null_vectors(a: &DMatrix<f64>, k: usize) -> Vec<DVector<f64>> {
    let n = a.ncols();
    if a.nrows() >= n {
        let svd = a.clone().svd(false, true);
        let vt = svd.v_t.expect("svd v_t");
        let mut idx: Vec<usize> = (0..n).collect();
        idx.sort_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
        return idx.iter().take(k).map(|&i| vt.row(i).transpose()).collect();
    }
    // Short matrices: eigen-decomposition of AᵀA also yields the null space.
    let ata = a.transpose() * a;
    let eig = ata.symmetric_eigen();
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    idx.iter()
        .take(k)
        .map(|&i| eig.eigenvectors.column(i).into_owned())
        .collect()
}

/// Translation (m) and rotation (rad) distance between two poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        (a.rotation.inverse() * b.rotation).angle(),
    )
}
