//! Rigid transforms and the pose file form of DESIGN §3.
//!
//! A `Pose` held in a field named `T_a_b` maps coordinates in frame `b` to frame `a`
//! (p_a = T_a_b · p_b). The type itself does not carry frame names; the field or variable name
//! does, so every API that takes one names both frames.
//!
//! Files accept three forms and always write the first:
//! - `{ "translation": [x, y, z], "rotation": [qx, qy, qz, qw] }` (unit quaternion, x y z w order)
//! - `{ "matrix": [[r00, r01, r02, tx], …] }` (4×4 row-major homogeneous matrix)
//! - `{ "ur_pose": [x, y, z, rx, ry, rz] }` (UR's rotation-vector pose)

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// Tolerance on the orthonormality of a rotation matrix read from a file.
const MATRIX_ORTHONORMAL_TOL: f64 = 1e-6;

/// The rotation nearest to `m` (Frobenius norm, determinant +1), by SVD.
///
/// Why not `UnitQuaternion::from_matrix`: nalgebra's iteration starts at the identity and stops
/// at it when `m` is an exact half turn whose axis terms cancel (for example a camera looking
/// straight down built from basis vectors, or a matrix file of a 180° turn): it then returns the
/// identity, off by 180°, without an error.
pub fn rotation_from_matrix(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return UnitQuaternion::identity();
    };
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
}

/// A rigid transform (rotation and translation, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose(pub Isometry3<f64>);

/// Why a pose could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("{field}: value {index} is not finite ({value})")]
    NotFinite {
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("rotation: quaternion has zero length")]
    ZeroQuaternion,
    #[error("{field}: expected {expected} numbers, got {got}")]
    WrongLength {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("matrix: expected 4 rows of 4 numbers, got {0}")]
    MatrixShape(String),
    #[error("matrix: rotation part is not orthonormal with determinant +1 (error {0:.3e})")]
    NotRotation(f64),
    #[error("matrix: last row must be [0, 0, 0, 1], got {0:?}")]
    NotHomogeneous([f64; 4]),
    #[error("expected exactly one of `translation`+`rotation`, `matrix` or `ur_pose`{0}")]
    Form(String),
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), PoseError> {
    for (index, &value) in values.iter().enumerate() {
        if !value.is_finite() {
            return Err(PoseError::NotFinite {
                field,
                index,
                value,
            });
        }
    }
    Ok(())
}

impl Default for Pose {
    fn default() -> Self {
        Pose::identity()
    }
}

impl Pose {
    pub fn identity() -> Self {
        Pose(Isometry3::identity())
    }

    /// From a translation and a quaternion in x, y, z, w order; the quaternion is normalised.
    pub fn from_translation_quaternion(t: [f64; 3], q_xyzw: [f64; 4]) -> Result<Self, PoseError> {
        check_finite("translation", &t)?;
        check_finite("rotation", &q_xyzw)?;
        let q = Quaternion::new(q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]);
        let norm = q.norm();
        if norm < 1e-12 {
            return Err(PoseError::ZeroQuaternion);
        }
        let rotation = UnitQuaternion::from_quaternion(q);
        Ok(Pose(Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            rotation,
        )))
    }

    /// From UR's `[x, y, z, rx, ry, rz]` (rotation vector, radians).
    pub fn from_ur(p: [f64; 6]) -> Result<Self, PoseError> {
        check_finite("ur_pose", &p)?;
        let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5]));
        Ok(Pose(Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            rotation,
        )))
    }

    /// From a 4×4 homogeneous matrix (row-major rows). The rotation block must be orthonormal
    /// (to 1e-6) with determinant +1; it is then re-orthonormalised exactly.
    pub fn from_matrix_rows(rows: &[[f64; 4]; 4]) -> Result<Self, PoseError> {
        for row in rows {
            check_finite("matrix", row)?;
        }
        if rows[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(PoseError::NotHomogeneous(rows[3]));
        }
        let r = Matrix3::new(
            rows[0][0], rows[0][1], rows[0][2], rows[1][0], rows[1][1], rows[1][2], rows[2][0],
            rows[2][1], rows[2][2],
        );
        let err = (r.transpose() * r - Matrix3::identity()).abs().max();
        if err > MATRIX_ORTHONORMAL_TOL || r.determinant() < 0.0 {
            return Err(PoseError::NotRotation(
                err.max((r.determinant() - 1.0).abs()),
            ));
        }
        let rotation = rotation_from_matrix(&r);
        Ok(Pose(Isometry3::from_parts(
            Translation3::new(rows[0][3], rows[1][3], rows[2][3]),
            rotation,
        )))
    }

    pub fn from_isometry(iso: Isometry3<f64>) -> Self {
        Pose(iso)
    }

    pub fn iso(&self) -> &Isometry3<f64> {
        &self.0
    }

    pub fn translation(&self) -> [f64; 3] {
        let t = self.0.translation.vector;
        [t.x, t.y, t.z]
    }

    /// Quaternion in x, y, z, w order, with w ≥ 0 so that the written form is canonical.
    pub fn quaternion_xyzw(&self) -> [f64; 4] {
        let q = self.0.rotation.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.i, s * q.j, s * q.k, s * q.w]
    }

    /// UR's `[x, y, z, rx, ry, rz]`.
    pub fn to_ur(&self) -> [f64; 6] {
        let t = self.translation();
        let r = self.0.rotation.scaled_axis();
        [t[0], t[1], t[2], r.x, r.y, r.z]
    }

    pub fn matrix(&self) -> Matrix4<f64> {
        self.0.to_homogeneous()
    }

    pub fn matrix_rows(&self) -> [[f64; 4]; 4] {
        let m = self.matrix();
        let mut rows = [[0.0; 4]; 4];
        for (i, row) in rows.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = m[(i, j)];
            }
        }
        rows
    }

    pub fn inverse(&self) -> Pose {
        Pose(self.0.inverse())
    }

    /// Translation distance (m) and rotation angle (rad) between two poses.
    pub fn error_to(&self, other: &Pose) -> (f64, f64) {
        let d = self.0.inverse() * other.0;
        (
            (self.0.translation.vector - other.0.translation.vector).norm(),
            d.rotation.angle(),
        )
    }
}

impl std::ops::Mul for Pose {
    type Output = Pose;
    fn mul(self, rhs: Pose) -> Pose {
        Pose(self.0 * rhs.0)
    }
}

impl From<Isometry3<f64>> for Pose {
    fn from(iso: Isometry3<f64>) -> Self {
        Pose(iso)
    }
}

impl From<Pose> for Isometry3<f64> {
    fn from(p: Pose) -> Self {
        p.0
    }
}

impl fmt::Display for Pose {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = self.translation();
        let r = self.0.rotation.euler_angles();
        write!(
            f,
            "xyz = [{:.4}, {:.4}, {:.4}] m, rpy = [{:.3}, {:.3}, {:.3}] deg",
            t[0],
            t[1],
            t[2],
            r.0.to_degrees(),
            r.1.to_degrees(),
            r.2.to_degrees()
        )
    }
}

/// The written form.
#[derive(Serialize)]
struct PoseOut {
    translation: [f64; 3],
    rotation: [f64; 4],
}

impl Serialize for Pose {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        PoseOut {
            translation: self.translation(),
            rotation: self.quaternion_xyzw(),
        }
        .serialize(s)
    }
}

/// Every accepted key; lists are read as `Vec` so a wrong length gets its own message.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseIn {
    translation: Option<Vec<f64>>,
    rotation: Option<Vec<f64>>,
    matrix: Option<Vec<Vec<f64>>>,
    ur_pose: Option<Vec<f64>>,
}

fn fixed<const N: usize>(field: &'static str, v: &[f64]) -> Result<[f64; N], PoseError> {
    v.try_into().map_err(|_| PoseError::WrongLength {
        field,
        expected: N,
        got: v.len(),
    })
}

impl TryFrom<PoseIn> for Pose {
    type Error = PoseError;
    fn try_from(p: PoseIn) -> Result<Self, PoseError> {
        match (p.translation, p.rotation, p.matrix, p.ur_pose) {
            (Some(t), Some(r), None, None) => {
                Pose::from_translation_quaternion(fixed("translation", &t)?, fixed("rotation", &r)?)
            }
            (None, None, Some(m), None) => {
                if m.len() != 4 || m.iter().any(|r| r.len() != 4) {
                    let shape: Vec<usize> = m.iter().map(|r| r.len()).collect();
                    return Err(PoseError::MatrixShape(format!("rows of lengths {shape:?}")));
                }
                let mut rows = [[0.0; 4]; 4];
                for (i, r) in m.iter().enumerate() {
                    rows[i].copy_from_slice(r);
                }
                Pose::from_matrix_rows(&rows)
            }
            (None, None, None, Some(u)) => Pose::from_ur(fixed("ur_pose", &u)?),
            (Some(_), None, None, None) => Err(PoseError::Form(" (`rotation` is missing)".into())),
            (None, Some(_), None, None) => {
                Err(PoseError::Form(" (`translation` is missing)".into()))
            }
            (None, None, None, None) => Err(PoseError::Form(" (none given)".into())),
            _ => Err(PoseError::Form(" (several given)".into())),
        }
    }
}

impl<'de> Deserialize<'de> for Pose {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = PoseIn::deserialize(d)?;
        Pose::try_from(raw).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera looking down and toward -y, x axis along -x: an exact half turn whose
    /// iteration terms cancel, the case where nalgebra's `from_matrix` returns the identity.
    fn half_turn_look_down() -> Matrix3<f64> {
        let z = Vector3::new(0.0, -0.25, -0.55).normalize();
        let x = -Vector3::x();
        let y = z.cross(&x);
        Matrix3::from_columns(&[x, y, z])
    }

    #[test]
    fn rotation_from_matrix_is_exact_on_half_turns_and_projects_noise() {
        let m = half_turn_look_down();
        let q = rotation_from_matrix(&m);
        assert!((q.to_rotation_matrix().matrix() - m).abs().max() < 1e-12);
        assert!(
            (q.angle() - std::f64::consts::PI).abs() < 1e-9,
            "{}",
            q.angle()
        );
        for (i, axis) in [Vector3::x(), Vector3::new(1.0, 2.0, 3.0)]
            .into_iter()
            .enumerate()
        {
            let r =
                Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), 2.0 + i as f64);
            let noisy = r.matrix() + Matrix3::from_element(1e-8);
            let q = rotation_from_matrix(&noisy);
            assert!(q.angle_to(&UnitQuaternion::from_rotation_matrix(&r)) < 1e-7);
        }
    }

    #[test]
    fn a_half_turn_matrix_file_reads_as_the_half_turn() {
        let m = half_turn_look_down();
        let rows = [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)], 0.1],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)], -0.8],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)], 0.66],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let p = Pose::from_matrix_rows(&rows).unwrap();
        assert!((p.matrix().fixed_view::<3, 3>(0, 0) - m).abs().max() < 1e-12);
    }
    fn close(a: &Pose, b: &Pose) -> bool {
        let (dt, dr) = a.error_to(b);
        dt < 1e-12 && dr < 1e-9
    }

    #[test]
    fn three_forms_agree() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let p = Pose(Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.3), q));
        let json_tq = serde_json::to_string(&p).unwrap();
        let from_tq: Pose = serde_json::from_str(&json_tq).unwrap();
        let from_m: Pose =
            serde_json::from_value(serde_json::json!({ "matrix": p.matrix_rows() })).unwrap();
        let from_ur: Pose =
            serde_json::from_value(serde_json::json!({ "ur_pose": p.to_ur() })).unwrap();
        assert!(close(&p, &from_tq));
        assert!(close(&p, &from_m));
        assert!(close(&p, &from_ur));
    }

    #[test]
    fn quaternion_is_normalised() {
        let p: Pose =
            serde_json::from_str(r#"{"translation":[0,0,0],"rotation":[0,0,2,2]}"#).unwrap();
        let q = p.quaternion_xyzw();
        let n: f64 = q.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-15);
        assert!((p.0.rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn bad_poses_are_errors() {
        let cases = [
            (
                r#"{"translation":[0,0,0],"rotation":[0,0,0,0]}"#,
                "zero length",
            ),
            (
                r#"{"translation":[0,0],"rotation":[0,0,0,1]}"#,
                "expected 3 numbers, got 2",
            ),
            (r#"{"translation":[0,0,0]}"#, "`rotation` is missing"),
            (r#"{"ur_pose":[0,0,0,0,0]}"#, "expected 6 numbers"),
            (r#"{"matrix":[[1,0,0,0],[0,1,0,0],[0,0,1,0]]}"#, "4 rows"),
            (
                r#"{"matrix":[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
                "not orthonormal",
            ),
            (
                r#"{"matrix":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]}"#,
                "last row",
            ),
            (
                r#"{"translation":[0,0,0],"rotation":[0,0,0,1],"extra":1}"#,
                "unknown field",
            ),
        ];
        for (text, want) in cases {
            let err = serde_json::from_str::<Pose>(text).unwrap_err().to_string();
            assert!(err.contains(want), "{text}: {err}");
        }
        // JSON cannot hold NaN; the constructor still refuses it.
        assert!(matches!(
            Pose::from_translation_quaternion([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            Err(PoseError::NotFinite { .. })
        ));
    }

    #[test]
    fn composition_follows_frame_names() {
        // T_a_c = T_a_b · T_b_c: a point at the origin of c lands at b's offset plus c's offset.
        let t_a_b = Pose::from_ur([1.0, 0.0, 0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2]).unwrap();
        let t_b_c = Pose::from_ur([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
        let t_a_c = t_a_b * t_b_c;
        let t = t_a_c.translation();
        assert!((t[0] - 1.0).abs() < 1e-12 && (t[1] - 1.0).abs() < 1e-12);
    }
}
