//! Closed-form hand-eye solvers.
//!
//! Both setups reduce to one equation per view i, `a_i · X · c_i = Y`, with
//! `c_i = T_camera_target_i` and
//! - eye-in-hand: `a_i = T_base_flange_i`, `X = T_flange_camera`, `Y = T_base_target`;
//! - eye-to-hand: `a_i = T_flange_base_i = T_base_flange_i⁻¹`, `X = T_base_camera`,
//!   `Y = T_flange_target`.
//!
//! AX=XB methods (Tsai-Lenz, Park-Martin, Horaud, Andreff, Daniilidis) use motion pairs
//! `A_ij = a_i⁻¹ a_j`, `B_ij = c_i c_j⁻¹` (so `A_ij X = X B_ij`) and then average `Y`; AX=ZB
//! methods (Shah, Li) use `A_i = a_i`, `B_i = c_i⁻¹`, `Z = Y` directly.

use crate::se3::{iso, lstsq, mean_pose, null_vectors, project_to_so3, rmat, skew};
use crate::CalibError;
use cell_types::Pose;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4,
};
use serde::{Deserialize, Serialize};

/// Where the camera is mounted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Setup {
    /// Camera on the flange: unknown `T_flange_camera`, with `T_base_target`.
    EyeInHand,
    /// Camera fixed in the cell: unknown `T_base_camera`, with `T_flange_target`.
    EyeToHand,
}

impl Setup {
    /// Name of the camera transform this setup solves for.
    pub fn camera_key(&self) -> &'static str {
        match self {
            Setup::EyeInHand => "T_flange_camera",
            Setup::EyeToHand => "T_base_camera",
        }
    }
    /// Name of the target transform this setup solves for.
    pub fn target_key(&self) -> &'static str {
        match self {
            Setup::EyeInHand => "T_base_target",
            Setup::EyeToHand => "T_flange_target",
        }
    }
    /// Frame in which the robot motions' rotation axes are expressed (for messages).
    fn motion_frame(&self) -> &'static str {
        match self {
            Setup::EyeInHand => "flange",
            Setup::EyeToHand => "base",
        }
    }
    /// `a_i` of the common equation `a_i X c_i = Y`.
    pub(crate) fn a(&self, t_base_flange: &Isometry3<f64>) -> Isometry3<f64> {
        match self {
            Setup::EyeInHand => *t_base_flange,
            Setup::EyeToHand => t_base_flange.inverse(),
        }
    }
}

/// Closed-form method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Tsai,
    Park,
    Horaud,
    Andreff,
    Daniilidis,
    Shah,
    Li,
}

impl Method {
    pub const ALL: [Method; 7] = [
        Method::Tsai,
        Method::Park,
        Method::Horaud,
        Method::Andreff,
        Method::Daniilidis,
        Method::Shah,
        Method::Li,
    ];
    pub fn name(&self) -> &'static str {
        match self {
            Method::Tsai => "tsai",
            Method::Park => "park",
            Method::Horaud => "horaud",
            Method::Andreff => "andreff",
            Method::Daniilidis => "daniilidis",
            Method::Shah => "shah",
            Method::Li => "li",
        }
    }
    pub fn parse(s: &str) -> Option<Method> {
        Method::ALL.iter().copied().find(|m| m.name() == s)
    }
    fn is_axzb(&self) -> bool {
        matches!(self, Method::Shah | Method::Li)
    }
}

/// One robot pose with the target pose observed there.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosePair {
    #[serde(rename = "T_base_flange")]
    pub t_base_flange: Pose,
    #[serde(rename = "T_camera_target")]
    pub t_camera_target: Pose,
}

/// Motion filtering and degeneracy thresholds.
#[derive(Clone, Copy, Debug)]
pub struct HandEyeOptions {
    /// Motion pairs rotating less than this (rad) are dropped.
    pub min_rotation: f64,
    /// Motion pairs rotating more than this (rad, near 180°) are dropped.
    pub max_rotation: f64,
    /// Degeneracy: at least two motions of at least `min_rotation` whose axes differ by this (rad).
    pub min_axis_angle: f64,
}

impl Default for HandEyeOptions {
    fn default() -> Self {
        HandEyeOptions {
            min_rotation: 3f64.to_radians(),
            max_rotation: 177f64.to_radians(),
            min_axis_angle: 10f64.to_radians(),
        }
    }
}

/// Result of a closed-form solve.
#[derive(Clone, Debug)]
pub struct HandEyeSolution {
    pub setup: Setup,
    pub method: Method,
    /// `T_flange_camera` (eye-in-hand) or `T_base_camera` (eye-to-hand): see `setup.camera_key()`.
    pub camera: Isometry3<f64>,
    /// `T_base_target` (eye-in-hand) or `T_flange_target` (eye-to-hand): `setup.target_key()`.
    pub target: Isometry3<f64>,
    /// Motion pairs used (AX=XB) or views used (AX=ZB).
    pub motions_used: usize,
    /// Motion pairs dropped for too little rotation or rotation near 180°.
    pub motions_dropped: usize,
}

/// Per-view consistency residual of a pose-pair solution: `a_i X c_i` against `Y`.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PairResidual {
    pub view: usize,
    pub mm: f64,
    pub deg: f64,
}

/// A motion pair A X = X B.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Motion {
    pub a: Isometry3<f64>,
    pub b: Isometry3<f64>,
}

/// Check the input pairs: count and finiteness.
pub fn validate_pairs(pairs: &[PosePair]) -> Result<(), CalibError> {
    if pairs.len() < 3 {
        return Err(CalibError::Input(format!(
            "pairs: {} given, at least 3 views are needed (better 10-20, tilted about two axes)",
            pairs.len()
        )));
    }
    for (i, p) in pairs.iter().enumerate() {
        for (name, pose) in [
            ("T_base_flange", &p.t_base_flange),
            ("T_camera_target", &p.t_camera_target),
        ] {
            let ok = pose.translation().iter().all(|v| v.is_finite())
                && pose.quaternion_xyzw().iter().all(|v| v.is_finite());
            if !ok {
                return Err(CalibError::Input(format!(
                    "pairs[{i}].{name}: pose is not finite"
                )));
            }
        }
    }
    Ok(())
}

pub(crate) fn motions(
    a: &[Isometry3<f64>],
    c: &[Isometry3<f64>],
    opts: &HandEyeOptions,
) -> (Vec<Motion>, usize) {
    let mut out = Vec::new();
    let mut dropped = 0;
    for i in 0..a.len() {
        for j in i + 1..a.len() {
            let ma = a[i].inverse() * a[j];
            let mb = c[i] * c[j].inverse();
            let ang = ma.rotation.angle();
            if ang < opts.min_rotation || ang > opts.max_rotation {
                dropped += 1;
                continue;
            }
            out.push(Motion { a: ma, b: mb });
        }
    }
    (out, dropped)
}

/// Refuse motions that do not rotate about two non-parallel axes by enough.
pub(crate) fn check_degeneracy(
    a: &[Isometry3<f64>],
    setup: Setup,
    opts: &HandEyeOptions,
) -> Result<(), CalibError> {
    let mut axes: Vec<(Vector3<f64>, f64)> = Vec::new();
    let mut max_angle: f64 = 0.0;
    for i in 0..a.len() {
        for j in i + 1..a.len() {
            let m = a[i].inverse() * a[j];
            let ang = m.rotation.angle();
            max_angle = max_angle.max(ang);
            if ang >= opts.min_rotation && ang <= opts.max_rotation {
                if let Some(ax) = m.rotation.axis() {
                    axes.push((ax.into_inner(), ang));
                }
            }
        }
    }
    if axes.is_empty() {
        return Err(CalibError::Degenerate(format!(
            "the robot barely rotates between views (largest relative rotation {:.2}°, at least {:.1}° needed): \
             add views that tilt the {} by 15-30° about two different axes",
            max_angle.to_degrees(),
            opts.min_rotation.to_degrees(),
            match setup { Setup::EyeInHand => "camera", Setup::EyeToHand => "target" }
        )));
    }
    let mut best: f64 = 0.0;
    for (i, (ai, _)) in axes.iter().enumerate() {
        for (aj, _) in &axes[i + 1..] {
            let s = ai.cross(aj).norm().min(1.0).asin();
            best = best.max(s);
        }
    }
    if best < opts.min_axis_angle.sin().asin() {
        // Report the dominant axis.
        let mut m = Matrix3::zeros();
        for (ax, ang) in &axes {
            m += ax * ax.transpose() * *ang;
        }
        let eig = m.symmetric_eigen();
        let k = eig.eigenvalues.imax();
        let ax = eig.eigenvectors.column(k);
        return Err(CalibError::Degenerate(format!(
            "all robot motions rotate about nearly the same axis [{:.3}, {:.3}, {:.3}] in the {} frame \
             (largest axis spread {:.1}°, at least {:.1}° needed): the hand-eye rotation about that axis is \
             unobservable; add views tilted by 15-30° about an axis perpendicular to it",
            ax[0], ax[1], ax[2], setup.motion_frame(), best.to_degrees(), opts.min_axis_angle.to_degrees()
        )));
    }
    Ok(())
}

/// Solve hand-eye from pose pairs with one closed-form method.
pub fn solve_pairs(
    setup: Setup,
    pairs: &[PosePair],
    method: Method,
    opts: &HandEyeOptions,
) -> Result<HandEyeSolution, CalibError> {
    validate_pairs(pairs)?;
    let a: Vec<Isometry3<f64>> = pairs
        .iter()
        .map(|p| setup.a(p.t_base_flange.iso()))
        .collect();
    let c: Vec<Isometry3<f64>> = pairs.iter().map(|p| *p.t_camera_target.iso()).collect();
    solve_generic(setup, &a, &c, method, opts)
}

pub(crate) fn solve_generic(
    setup: Setup,
    a: &[Isometry3<f64>],
    c: &[Isometry3<f64>],
    method: Method,
    opts: &HandEyeOptions,
) -> Result<HandEyeSolution, CalibError> {
    check_degeneracy(a, setup, opts)?;
    let (x, y, used, dropped) = if method.is_axzb() {
        let binv: Vec<Isometry3<f64>> = c.iter().map(|ci| ci.inverse()).collect();
        let (x, z) = match method {
            Method::Shah => shah(a, &binv),
            _ => li(a, &binv),
        };
        (x, z, a.len(), 0)
    } else {
        let (ms, dropped) = motions(a, c, opts);
        if ms.len() < 2 {
            return Err(CalibError::Degenerate(format!(
                "only {} motion pairs rotate between {:.1}° and {:.1}°; add views tilted about two axes",
                ms.len(),
                opts.min_rotation.to_degrees(),
                opts.max_rotation.to_degrees()
            )));
        }
        let x = match method {
            Method::Tsai => tsai(&ms),
            Method::Park => park(&ms),
            Method::Horaud => horaud(&ms),
            Method::Andreff => andreff(&ms),
            _ => daniilidis(&ms),
        };
        let ys: Vec<Isometry3<f64>> = a.iter().zip(c).map(|(ai, ci)| ai * x * ci).collect();
        (x, mean_pose(&ys), ms.len(), dropped)
    };
    if !(x.translation.vector.iter().all(|v| v.is_finite())
        && y.translation.vector.iter().all(|v| v.is_finite()))
    {
        return Err(CalibError::Solver(format!(
            "{} produced a non-finite result",
            method.name()
        )));
    }
    Ok(HandEyeSolution {
        setup,
        method,
        camera: x,
        target: y,
        motions_used: used,
        motions_dropped: dropped,
    })
}

/// Per-view residuals of `a_i X c_i` against `Y`.
pub fn pair_residuals(sol: &HandEyeSolution, pairs: &[PosePair]) -> Vec<PairResidual> {
    pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let yi = sol.setup.a(p.t_base_flange.iso()) * sol.camera * p.t_camera_target.iso();
            let (t, r) = crate::se3::pose_error(&yi, &sol.target);
            PairResidual {
                view: i,
                mm: t * 1e3,
                deg: r.to_degrees(),
            }
        })
        .collect()
}

/// Translation of AX=XB given the rotation: (R_A − I) t = R t_B − t_A.
fn translation_axxb(ms: &[Motion], r: &Matrix3<f64>) -> Vector3<f64> {
    let n = ms.len();
    let mut m = DMatrix::zeros(3 * n, 3);
    let mut b = DVector::zeros(3 * n);
    for (k, mo) in ms.iter().enumerate() {
        let ra = rmat(&mo.a);
        let lhs = ra - Matrix3::identity();
        let rhs = r * mo.b.translation.vector - mo.a.translation.vector;
        for i in 0..3 {
            for j in 0..3 {
                m[(3 * k + i, j)] = lhs[(i, j)];
            }
            b[3 * k + i] = rhs[i];
        }
    }
    let t = lstsq(&m, &b);
    Vector3::new(t[0], t[1], t[2])
}

fn tsai(ms: &[Motion]) -> Isometry3<f64> {
    let n = ms.len();
    let mut m = DMatrix::zeros(3 * n, 3);
    let mut b = DVector::zeros(3 * n);
    let mrp = |q: &UnitQuaternion<f64>| -> Vector3<f64> {
        // 2 sin(θ/2) n = 2 · vector part of the unit quaternion (w ≥ 0).
        let q = if q.w < 0.0 {
            -q.into_inner()
        } else {
            q.into_inner()
        };
        2.0 * q.vector().into_owned()
    };
    for (k, mo) in ms.iter().enumerate() {
        let pa = mrp(&mo.a.rotation);
        let pb = mrp(&mo.b.rotation);
        let s = skew(&(pa + pb));
        let d = pb - pa;
        for i in 0..3 {
            for j in 0..3 {
                m[(3 * k + i, j)] = s[(i, j)];
            }
            b[3 * k + i] = d[i];
        }
    }
    let pp = lstsq(&m, &b);
    let pp = Vector3::new(pp[0], pp[1], pp[2]);
    let p = 2.0 * pp / (1.0 + pp.norm_squared()).sqrt();
    let p2 = p.norm_squared();
    let r = (1.0 - p2 / 2.0) * Matrix3::identity()
        + 0.5 * (p * p.transpose() + (4.0 - p2).max(0.0).sqrt() * skew(&p));
    let r = project_to_so3(&r);
    iso(&r, &translation_axxb(ms, &r))
}

fn park(ms: &[Motion]) -> Isometry3<f64> {
    // α_i = R β_i with α = log R_A, β = log R_B: R = argmax Σ αᵀ R β (Kabsch via SVD).
    let mut h = Matrix3::zeros();
    for mo in ms {
        let alpha = mo.a.rotation.scaled_axis();
        let beta = mo.b.rotation.scaled_axis();
        h += alpha * beta.transpose();
    }
    let r = project_to_so3(&h);
    iso(&r, &translation_axxb(ms, &r))
}

fn qvec(q: &UnitQuaternion<f64>) -> Vector4<f64> {
    Vector4::new(q.w, q.i, q.j, q.k)
}

/// Left multiplication matrix: p ⊗ q = L(p) q (scalar first).
fn qleft(p: &Vector4<f64>) -> Matrix4<f64> {
    let (w, x, y, z) = (p[0], p[1], p[2], p[3]);
    Matrix4::new(w, -x, -y, -z, x, w, -z, y, y, z, w, -x, z, -y, x, w)
}

/// Right multiplication matrix: q ⊗ p = R(p) q (scalar first).
fn qright(p: &Vector4<f64>) -> Matrix4<f64> {
    let (w, x, y, z) = (p[0], p[1], p[2], p[3]);
    Matrix4::new(w, -x, -y, -z, x, w, z, -y, y, -z, w, x, z, y, -x, w)
}

/// Quaternions of A and B with equal-signed scalar parts.
fn aligned_quats(mo: &Motion) -> (Vector4<f64>, Vector4<f64>) {
    let mut qa = qvec(&mo.a.rotation);
    let mut qb = qvec(&mo.b.rotation);
    if qa[0] < 0.0 {
        qa = -qa;
    }
    if qb[0] < 0.0 {
        qb = -qb;
    }
    (qa, qb)
}

fn horaud(ms: &[Motion]) -> Isometry3<f64> {
    // Horaud-Dornaika: min Σ ‖q_A q − q q_B‖² → eigenvector of the smallest eigenvalue.
    let mut s = Matrix4::zeros();
    for mo in ms {
        let (qa, qb) = aligned_quats(mo);
        let d = qleft(&qa) - qright(&qb);
        s += d.transpose() * d;
    }
    let eig = s.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    let q = eig.eigenvectors.column(k);
    let uq = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    let r = *uq.to_rotation_matrix().matrix();
    iso(&r, &translation_axxb(ms, &r))
}

fn andreff(ms: &[Motion]) -> Isometry3<f64> {
    // Andreff: linear in [vec(R); t; 1] (column-major vec):
    //   (I⊗R_A − R_Bᵀ⊗I) vec R = 0,   (t_Bᵀ⊗I) vec R + (I − R_A) t − t_A = 0.
    let n = ms.len();
    let mut m = DMatrix::zeros(12 * n, 13);
    for (k, mo) in ms.iter().enumerate() {
        let ra = rmat(&mo.a);
        let rb = rmat(&mo.b);
        let ta = mo.a.translation.vector;
        let tb = mo.b.translation.vector;
        let i3 = Matrix3::<f64>::identity();
        let r0 = 12 * k;
        // Rotation block: 9 rows.
        for bi in 0..3 {
            for bj in 0..3 {
                // block (bi, bj) of I⊗R_A is δ_ij R_A; of R_Bᵀ⊗I is R_B[bj, bi] I.
                for i in 0..3 {
                    for j in 0..3 {
                        let v = if bi == bj { ra[(i, j)] } else { 0.0 } - rb[(bj, bi)] * i3[(i, j)];
                        m[(r0 + 3 * bi + i, 3 * bj + j)] = v;
                    }
                }
            }
        }
        // Translation block: 3 rows.
        for i in 0..3 {
            for bj in 0..3 {
                m[(r0 + 9 + i, 3 * bj + i)] = tb[bj];
            }
            for j in 0..3 {
                m[(r0 + 9 + i, 9 + j)] = i3[(i, j)] - ra[(i, j)];
            }
            m[(r0 + 9 + i, 12)] = -ta[i];
        }
    }
    let v = &null_vectors(&m, 1)[0];
    let v = v / v[12];
    let r = Matrix3::from_column_slice(&v.as_slice()[0..9]);
    let r = project_to_so3(&r);
    // Translation re-solved with the orthonormalised rotation (consistent pair).
    iso(&r, &translation_axxb(ms, &r))
}

fn daniilidis(ms: &[Motion]) -> Isometry3<f64> {
    // Dual-quaternion formulation: per motion
    // [a−b, [a+b]×, 0, 0; a'−b', [a'+b']×, a−b, [a+b]×] [q; q'] = 0.
    let n = ms.len();
    let mut t = DMatrix::zeros(6 * n, 8);
    for (k, mo) in ms.iter().enumerate() {
        let (qa, qb) = aligned_quats(mo);
        let dual = |q: &Vector4<f64>, tr: &Vector3<f64>| -> Vector4<f64> {
            // q' = ½ (0, t) ⊗ q
            0.5 * qleft(&Vector4::new(0.0, tr.x, tr.y, tr.z)) * q
        };
        let qa_d = dual(&qa, &mo.a.translation.vector);
        let qb_d = dual(&qb, &mo.b.translation.vector);
        let a = qa.fixed_rows::<3>(1).into_owned();
        let b = qb.fixed_rows::<3>(1).into_owned();
        let ad = qa_d.fixed_rows::<3>(1).into_owned();
        let bd = qb_d.fixed_rows::<3>(1).into_owned();
        let s1 = skew(&(a + b));
        let s2 = skew(&(ad + bd));
        for i in 0..3 {
            let r = 6 * k + i;
            t[(r, 0)] = a[i] - b[i];
            t[(r + 3, 0)] = ad[i] - bd[i];
            t[(r + 3, 4)] = a[i] - b[i];
            for j in 0..3 {
                t[(r, 1 + j)] = s1[(i, j)];
                t[(r + 3, 1 + j)] = s2[(i, j)];
                t[(r + 3, 5 + j)] = s1[(i, j)];
            }
        }
    }
    let vs = null_vectors(&t, 2);
    let (v1, v2) = (&vs[0], &vs[1]);
    let u1 = v1.rows(0, 4).into_owned();
    let w1 = v1.rows(4, 4).into_owned();
    let u2 = v2.rows(0, 4).into_owned();
    let w2 = v2.rows(4, 4).into_owned();
    // λ1 v1 + λ2 v2 with qᵀq = 1, qᵀq' = 0; s = λ1/λ2.
    let a = u1.dot(&w1);
    let b = u1.dot(&w2) + u2.dot(&w1);
    let c = u2.dot(&w2);
    let norm = |s: f64| s * s * u1.dot(&u1) + 2.0 * s * u1.dot(&u2) + u2.dot(&u2);
    let (l1, l2) = if a.abs() < 1e-14 * (b.abs() + c.abs()).max(1e-300) {
        // Degenerate quadratic: b s + c = 0, or v1 alone.
        if b.abs() > 1e-300 {
            let s = -c / b;
            let l2 = 1.0 / norm(s).sqrt();
            (s * l2, l2)
        } else {
            (1.0 / u1.norm(), 0.0)
        }
    } else {
        let disc = (b * b - 4.0 * a * c).max(0.0).sqrt();
        let s1 = (-b + disc) / (2.0 * a);
        let s2 = (-b - disc) / (2.0 * a);
        let s = if norm(s1) > norm(s2) { s1 } else { s2 };
        let l2 = 1.0 / norm(s).sqrt();
        (s * l2, l2)
    };
    let q = u1 * l1 + u2 * l2;
    let qd = w1 * l1 + w2 * l2;
    // t = 2 q' ⊗ q*
    let qc = Vector4::new(q[0], -q[1], -q[2], -q[3]);
    let tq = 2.0 * qleft(&Vector4::new(qd[0], qd[1], qd[2], qd[3])) * qc;
    let uq = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    let r = *uq.to_rotation_matrix().matrix();
    iso(&r, &Vector3::new(tq[1], tq[2], tq[3]))
}

/// Translations of AX=ZB given both rotations: R_A t_X − t_Z = R_Z t_B − t_A.
fn translation_axzb(
    a: &[Isometry3<f64>],
    b: &[Isometry3<f64>],
    rz: &Matrix3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let n = a.len();
    let mut m = DMatrix::zeros(3 * n, 6);
    let mut rhs = DVector::zeros(3 * n);
    for k in 0..n {
        let ra = rmat(&a[k]);
        let r = rz * b[k].translation.vector - a[k].translation.vector;
        for i in 0..3 {
            for j in 0..3 {
                m[(3 * k + i, j)] = ra[(i, j)];
            }
            m[(3 * k + i, 3 + i)] = -1.0;
            rhs[3 * k + i] = r[i];
        }
    }
    let s = lstsq(&m, &rhs);
    (
        Vector3::new(s[0], s[1], s[2]),
        Vector3::new(s[3], s[4], s[5]),
    )
}

fn shah(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> (Isometry3<f64>, Isometry3<f64>) {
    // R_A R_X R_Bᵀ = R_Z  ⇒  (R_B ⊗ R_A) vec R_X = vec R_Z; the top singular pair of
    // K = Σ R_B ⊗ R_A gives vec R_X (right) and vec R_Z (left).
    let mut k = DMatrix::zeros(9, 9);
    for (ai, bi) in a.iter().zip(b) {
        let ra = rmat(ai);
        let rb = rmat(bi);
        k += rb.kronecker(&ra);
    }
    let svd = k.svd(true, true);
    let i = svd.singular_values.imax();
    let u = svd.u.expect("u").column(i).into_owned();
    let v = svd.v_t.expect("v_t").row(i).transpose();
    let mut rx = Matrix3::from_column_slice(v.as_slice());
    let mut rz = Matrix3::from_column_slice(u.as_slice());
    if rx.determinant() < 0.0 {
        rx = -rx;
        rz = -rz;
    }
    let rx = project_to_so3(&rx);
    let rz = project_to_so3(&rz);
    let (tx, tz) = translation_axzb(a, b, &rz);
    (iso(&rx, &tx), iso(&rz, &tz))
}

fn li(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> (Isometry3<f64>, Isometry3<f64>) {
    // Li, Wang & Wu (2010): one linear system in [vec R_X; vec R_Z; t_X; t_Z] (24 unknowns):
    //   (I⊗R_A) vec R_X − (R_Bᵀ⊗I) vec R_Z = 0
    //   R_A t_X − t_Z − (t_Bᵀ⊗I) vec R_Z = −t_A
    let n = a.len();
    let mut m = DMatrix::zeros(12 * n, 24);
    let mut rhs = DVector::zeros(12 * n);
    for k in 0..n {
        let ra = rmat(&a[k]);
        let rb = rmat(&b[k]);
        let ta = a[k].translation.vector;
        let tb = b[k].translation.vector;
        let r0 = 12 * k;
        for bi in 0..3 {
            for i in 0..3 {
                for j in 0..3 {
                    m[(r0 + 3 * bi + i, 3 * bi + j)] = ra[(i, j)];
                }
                for bj in 0..3 {
                    m[(r0 + 3 * bi + i, 9 + 3 * bj + i)] = -rb[(bj, bi)];
                }
            }
        }
        for i in 0..3 {
            for j in 0..3 {
                m[(r0 + 9 + i, 18 + j)] = ra[(i, j)];
            }
            m[(r0 + 9 + i, 21 + i)] = -1.0;
            for bj in 0..3 {
                m[(r0 + 9 + i, 9 + 3 * bj + i)] = -tb[bj];
            }
            rhs[r0 + 9 + i] = -ta[i];
        }
    }
    let s = lstsq(&m, &rhs);
    let rx = project_to_so3(&Matrix3::from_column_slice(&s.as_slice()[0..9]));
    let rz = project_to_so3(&Matrix3::from_column_slice(&s.as_slice()[9..18]));
    // Translations re-solved with the orthonormalised rotations.
    let (tx, tz) = translation_axzb(a, b, &rz);
    (iso(&rx, &tx), iso(&rz, &tz))
}
