//! Rigid point-set registration (Kabsch/Horn with the SVD): the pose that maps one set of
//! corresponding 3-D points onto another in least squares. Used by EPnP (control points in the
//! camera frame) and by the 3-D–3-D hand-eye variant (board corners measured in the cloud).

use crate::se3::iso;
use crate::CalibError;
use nalgebra::{Isometry3, Matrix3, Vector3};

/// `T_a_b` minimising Σ‖a_i − T_a_b · b_i‖² (optionally weighted), at least 3 non-collinear pairs.
pub fn register_points(
    a: &[Vector3<f64>],
    b: &[Vector3<f64>],
    weights: Option<&[f64]>,
) -> Result<Isometry3<f64>, CalibError> {
    if a.len() != b.len() {
        return Err(CalibError::Input(format!(
            "registration: {} points against {}",
            a.len(),
            b.len()
        )));
    }
    if a.len() < 3 {
        return Err(CalibError::Input(format!(
            "registration needs at least 3 point pairs, got {}",
            a.len()
        )));
    }
    if let Some(i) = a
        .iter()
        .chain(b)
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(CalibError::Input(format!(
            "registration: point {} is not finite",
            i % a.len()
        )));
    }
    let w: Vec<f64> = match weights {
        Some(w) if w.len() == a.len() => w.to_vec(),
        Some(w) => {
            return Err(CalibError::Input(format!(
                "registration: {} weights for {} points",
                w.len(),
                a.len()
            )))
        }
        None => vec![1.0; a.len()],
    };
    let sw: f64 = w.iter().sum();
    if sw.is_nan() || sw <= 0.0 {
        return Err(CalibError::Input(
            "registration: weights sum to zero".into(),
        ));
    }
    let ca = a.iter().zip(&w).map(|(p, w)| p * *w).sum::<Vector3<f64>>() / sw;
    let cb = b.iter().zip(&w).map(|(p, w)| p * *w).sum::<Vector3<f64>>() / sw;
    let mut h = Matrix3::zeros();
    for ((pa, pb), wi) in a.iter().zip(b).zip(&w) {
        h += (pb - cb) * (pa - ca).transpose() * *wi;
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(CalibError::Solver("registration: SVD failed".into()));
    };
    // Rank below 2: the points are collinear (or coincide) and the rotation about their line
    // is free.
    let s = svd.singular_values;
    let mut sorted = [s[0], s[1], s[2]];
    sorted.sort_by(|x, y| y.total_cmp(x));
    if sorted[1] <= 1e-12 * sorted[0].max(1e-300) {
        return Err(CalibError::Degenerate(
            "registration: the points are collinear".into(),
        ));
    }
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    Ok(iso(&r, &(ca - r * cb)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn recovers_a_rigid_motion_exactly() {
        let t = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.7),
            UnitQuaternion::from_euler_angles(0.3, -0.5, 1.1),
        );
        let b: Vec<Vector3<f64>> = (0..10)
            .map(|i| {
                let f = i as f64;
                Vector3::new(f.sin(), (2.0 * f).cos(), 0.1 * f)
            })
            .collect();
        let a: Vec<Vector3<f64>> = b
            .iter()
            .map(|p| t * nalgebra::Point3::from(*p))
            .map(|p| p.coords)
            .collect();
        let est = register_points(&a, &b, None).unwrap();
        let (dt, dr) = crate::se3::pose_error(&est, &t);
        assert!(dt < 1e-12 && dr < 1e-12, "{dt} {dr}");
    }

    #[test]
    fn collinear_points_are_refused() {
        let b: Vec<Vector3<f64>> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        let e = register_points(&b, &b, None).unwrap_err();
        assert!(e.to_string().contains("collinear"), "{e}");
    }
}
