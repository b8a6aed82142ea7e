//! Analytic inverse kinematics of the Universal Robots family (6R, joints 2, 3, 4 parallel,
//! joint 1 ⊥ 2, 4 ⊥ 5, 5 ⊥ 6, consecutive wrist axes intersecting).
//!
//! The solver works in standard DH frames (`T_06 = Π Rz(θᵢ)·Tz(dᵢ)·Tx(aᵢ)·Rx(αᵢ)`, α = (π/2, 0,
//! 0, π/2, −π/2, 0)). A [`UrIk`] adds the fixed transforms `T_base_dh0` and `T_dh6_tip` and the
//! joint signs and offsets, so it answers for any base/tip pair of a URDF chain around the six
//! joints (e.g. `base_link` → `tool0` or `base` → `flange`): `T_base_tip(q) = T_base_dh0 ·
//! T_06(θ) · T_dh6_tip` with `θᵢ = sᵢ·qᵢ + oᵢ`.
//!
//! Up to 8 solutions: 2 shoulder (q1) × 2 wrist (q5) × 2 elbow (q3). At the wrist singularity
//! (sin q5 ≈ 0, joints 2, 3, 4 and 6 parallel) q6 is free: it is set to 0 (or the value
//! given to [`UrIk::solve_into_q6`]) and q2, q3, q4 follow.

use super::kinematics::Chain;
use super::RobotError;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::{PI, TAU};

/// The six DH lengths of a UR arm (metres); α is fixed to (π/2, 0, 0, π/2, −π/2, 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UrParams {
    pub d1: f64,
    pub a2: f64,
    pub a3: f64,
    pub d4: f64,
    pub d5: f64,
    pub d6: f64,
}

impl UrParams {
    /// UR's published nominal DH parameters ("DH Parameters for calculations of kinematics
    /// and dynamics", universal-robots.com) for a named model.
    pub fn family(name: &str) -> Result<UrParams, RobotError> {
        let p = |d1, a2, a3, d4, d5, d6| UrParams {
            d1,
            a2,
            a3,
            d4,
            d5,
            d6,
        };
        Ok(match name.to_ascii_lowercase().as_str() {
            "ur3" => p(0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
            "ur5" => p(0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
            "ur10" => p(0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
            "ur3e" => p(0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
            "ur5e" => p(0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
            "ur10e" => p(0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
            "ur16e" => p(0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655),
            _ => return Err(RobotError::UnknownFamily(name.to_string())),
        })
    }

    /// The DH link transform `T_{i-1,i}(θ)` for joint `i` (1-based).
    pub fn link_transform(&self, i: usize, theta: f64) -> Isometry3<f64> {
        let (d, a, alpha) = match i {
            1 => (self.d1, 0.0, PI / 2.0),
            2 => (0.0, self.a2, 0.0),
            3 => (0.0, self.a3, 0.0),
            4 => (self.d4, 0.0, PI / 2.0),
            5 => (self.d5, 0.0, -PI / 2.0),
            _ => (self.d6, 0.0, 0.0),
        };
        let (s, c) = theta.sin_cos();
        // Rz(θ)·Tz(d)·Tx(a)·Rx(α)
        Isometry3::from_parts(
            Translation3::new(a * c, a * s, d),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta)
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
        )
    }

    /// `T_06(θ)` in DH frames.
    pub fn fk_dh(&self, theta: &[f64; 6]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, &th) in theta.iter().enumerate() {
            t *= self.link_transform(i + 1, th);
        }
        t
    }
}

/// How [`UrIk::solve_within_limits`] treats the ±2π copies of a solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Turns {
    /// One copy per solution: per joint, the copy within limits closest to zero (the value in
    /// [−π, π) itself where that is within limits).
    Nearest,
    /// Every combination of ±2π copies that lies within the limits.
    All,
}

/// Analytic UR IK for one base/tip pair.
#[derive(Clone, Debug)]
pub struct UrIk {
    pub params: UrParams,
    /// `T_base_dh0`: the DH base frame in the chain's base frame.
    pub t_base_dh0: Isometry3<f64>,
    /// `T_dh6_tip`: the chain tip in DH frame 6.
    pub t_dh6_tip: Isometry3<f64>,
    /// θᵢ = sign[i]·qᵢ + offset[i].
    pub sign: [f64; 6],
    pub offset: [f64; 6],
    /// Position limits of the six joints (`±inf` where none).
    pub limits: [(f64, f64); 6],
    /// Precomputed inverses.
    t_dh0_base: Isometry3<f64>,
    t_tip_dh6: Isometry3<f64>,
}

/// Values within this of ±1 are clamped before acos/asin; beyond it there is no solution.
const CLAMP: f64 = 1e-9;
/// |sin q5| below this is the wrist singularity.
const WRIST_SINGULAR: f64 = 1e-10;

#[inline]
fn wrap(a: f64) -> f64 {
    // to [-π, π)
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w >= PI {
        w - TAU
    } else {
        w
    }
}

#[inline]
fn clamp_unit(x: f64) -> Option<f64> {
    if x.abs() > 1.0 + CLAMP {
        None
    } else {
        Some(x.clamp(-1.0, 1.0))
    }
}

fn frame(x: Vector3<f64>, z: Vector3<f64>, o: Vector3<f64>) -> Isometry3<f64> {
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(o),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Closest point on line (p, u) to line (q, v), and the distance between the lines.
fn closest_on_first(
    p: Vector3<f64>,
    u: Vector3<f64>,
    q: Vector3<f64>,
    v: Vector3<f64>,
) -> (Vector3<f64>, f64) {
    let w = p - q;
    let (a, b, c, d, e) = (u.dot(&u), u.dot(&v), v.dot(&v), u.dot(&w), v.dot(&w));
    let den = a * c - b * b;
    let s = if den.abs() < 1e-15 {
        0.0
    } else {
        (b * e - c * d) / den
    };
    let t = if den.abs() < 1e-15 {
        e / c
    } else {
        (a * e - b * d) / den
    };
    let pc = p + u * s;
    let qc = q + v * t;
    (pc, (pc - qc).norm())
}

impl UrIk {
    /// A solver in DH frames: base = DH frame 0 (UR's `base`), tip = DH frame 6 (`tool0`),
    /// θ = q, limits ±2π.
    pub fn from_params(params: UrParams) -> UrIk {
        UrIk::assemble(
            params,
            Isometry3::identity(),
            Isometry3::identity(),
            [1.0; 6],
            [0.0; 6],
            [(-TAU, TAU); 6],
        )
    }

    fn assemble(
        params: UrParams,
        t_base_dh0: Isometry3<f64>,
        t_dh6_tip: Isometry3<f64>,
        sign: [f64; 6],
        offset: [f64; 6],
        limits: [(f64, f64); 6],
    ) -> UrIk {
        UrIk {
            params,
            t_base_dh0,
            t_dh6_tip,
            sign,
            offset,
            limits,
            t_dh0_base: t_base_dh0.inverse(),
            t_tip_dh6: t_dh6_tip.inverse(),
        }
    }

    /// Extract the DH parameters and frames from a URDF chain with the UR structure; with
    /// `family`, the named model's lengths are used and must agree with the chain (1e-6 m).
    /// The result is verified against the chain's FK on random configurations.
    pub fn from_chain(chain: &Chain, family: Option<&str>) -> Result<UrIk, RobotError> {
        let named = family.map(UrParams::family).transpose()?;
        if chain.motions.len() != 6 || chain.dof() != 6 {
            return Err(RobotError::NotUr(format!(
                "chain {} -> {} has {} joint motions and {} joint values, expected 6 revolute joints",
                chain.base_name,
                chain.tip_name,
                chain.motions.len(),
                chain.dof()
            )));
        }
        for (k, m) in chain.motions.iter().enumerate() {
            if m.prismatic || m.var != k || m.multiplier.abs() != 1.0 || m.offset != 0.0 {
                return Err(RobotError::NotUr(format!(
                    "joint {} ('{}') must be an independent revolute joint",
                    k + 1,
                    chain.joint_names.get(m.var).cloned().unwrap_or_default()
                )));
            }
        }
        // Joint axes at q = 0 in the base frame.
        let mut origins = [Vector3::zeros(); 6];
        let mut axes = [Vector3::zeros(); 6];
        let mut t = chain.fixed[0];
        for k in 0..6 {
            origins[k] = t.translation.vector;
            axes[k] =
                (t.rotation * chain.motions[k].axis.into_inner()) * chain.motions[k].multiplier;
            t *= chain.fixed[k + 1];
        }
        let tip0 = t;
        const TOL: f64 = 1e-6;
        let not_ur = |m: String| Err(RobotError::NotUr(m));
        let z0 = axes[0];
        let z1 = axes[1];
        for k in [2, 3] {
            if z1.cross(&axes[k]).norm() > TOL {
                return not_ur(format!(
                    "axes of joints 2, 3 and 4 are not parallel (joint {})",
                    k + 1
                ));
            }
        }
        if z0.dot(&z1).abs() > TOL {
            return not_ur("axes of joints 1 and 2 are not perpendicular".into());
        }
        let z4 = axes[4];
        let z5 = axes[5];
        if z1.dot(&z4).abs() > TOL || z4.dot(&z5).abs() > TOL {
            return not_ur("wrist axes (4 ⊥ 5 ⊥ 6) are not perpendicular".into());
        }
        let (o1, dist) = closest_on_first(origins[1], z1, origins[0], z0);
        if dist > TOL {
            return not_ur(format!(
                "axes of joints 1 and 2 do not intersect (distance {dist:.3e} m)"
            ));
        }
        let x1 = z0.cross(&z1).normalize();
        let (d1, o0) = match named {
            Some(p) => (p.d1, o1 - z0 * p.d1),
            None => {
                let o0 = origins[0] + z0 * (-origins[0]).dot(&z0);
                ((o1 - o0).dot(&z0), o0)
            }
        };
        let x0 = x1;
        let perp = |v: Vector3<f64>| v - z1 * v.dot(&z1);
        let v2 = perp(origins[2] - o1);
        let a2 = -v2.norm();
        if a2.abs() < 1e-4 {
            return not_ur("joints 2 and 3 share one axis".into());
        }
        let x2 = -v2 / v2.norm();
        let o2 = o1 + v2;
        let v3 = perp(origins[3] - o2);
        let a3 = -v3.norm();
        if a3.abs() < 1e-4 {
            return not_ur("joints 3 and 4 share one axis".into());
        }
        let x3 = -v3 / v3.norm();
        let o3 = o2 + v3;
        let (o4, dist) = closest_on_first(origins[3], z1, origins[4], z4);
        if dist > TOL {
            return not_ur(format!(
                "axes of joints 4 and 5 do not intersect (distance {dist:.3e} m)"
            ));
        }
        let d4 = (o4 - o3).dot(&z1);
        let x4 = z1.cross(&z4).normalize();
        let (o5, dist) = closest_on_first(origins[4], z4, origins[5], z5);
        if dist > TOL {
            return not_ur(format!(
                "axes of joints 5 and 6 do not intersect (distance {dist:.3e} m)"
            ));
        }
        let d5 = (o5 - o4).dot(&z4);
        let x5 = z5.cross(&z4).normalize();
        let d6 = match named {
            Some(p) => p.d6,
            None => (tip0.translation.vector - o5).dot(&z5),
        };
        let o6 = o5 + z5 * d6;
        let x6 = x5;
        let params = UrParams {
            d1,
            a2,
            a3,
            d4,
            d5,
            d6,
        };
        if let Some(p) = named {
            for (what, got, want) in [
                ("a2", a2, p.a2),
                ("a3", a3, p.a3),
                ("d4", d4, p.d4),
                ("d5", d5, p.d5),
            ] {
                if (got - want).abs() > 1e-6 {
                    return not_ur(format!(
                        "the chain's {what} = {got:.6} m differs from {} ({want:.6} m)",
                        family.unwrap_or_default()
                    ));
                }
            }
        }
        // DH z axes (z_{i-1} is joint i's axis) and x axes, frames 0..6.
        let zs = [z0, z1, z1, z1, z4, z5, z5];
        let xs = [x0, x1, x2, x3, x4, x5, x6];
        let mut sign = [1.0; 6];
        let mut offset = [0.0; 6];
        for i in 0..6 {
            sign[i] = if zs[i].dot(&axes[i]) > 0.0 { 1.0 } else { -1.0 };
            let (xa, xb, z) = (xs[i], xs[i + 1], zs[i]);
            offset[i] = xa.cross(&xb).dot(&z).atan2(xa.dot(&xb));
        }
        let t_base_dh0 = frame(x0, z0, o0);
        let t_base_dh6 = frame(x6, z5, o6);
        let t_dh6_tip = t_base_dh6.inverse() * tip0;
        let mut limits = [(f64::NEG_INFINITY, f64::INFINITY); 6];
        limits.copy_from_slice(&chain.limits);
        let ik = UrIk::assemble(params, t_base_dh0, t_dh6_tip, sign, offset, limits);

        // Verify: the DH model must reproduce the chain's FK.
        let mut worst: f64 = 0.0;
        for k in 0..16 {
            let q: [f64; 6] =
                std::array::from_fn(|i| ((k * 7 + i * 13) as f64 * 0.731).sin() * 3.0);
            let a = chain.fk(&q);
            let b = ik.fk(&q);
            worst = worst
                .max((a.translation.vector - b.translation.vector).norm())
                .max(a.rotation.angle_to(&b.rotation));
        }
        if worst > 1e-8 {
            return not_ur(format!(
                "the DH model extracted from {} -> {} differs from the chain's FK by {worst:.3e}",
                chain.base_name, chain.tip_name
            ));
        }
        Ok(ik)
    }

    /// `T_base_tip(q)` from the DH model.
    pub fn fk(&self, q: &[f64; 6]) -> Isometry3<f64> {
        let theta: [f64; 6] = std::array::from_fn(|i| self.sign[i] * q[i] + self.offset[i]);
        self.t_base_dh0 * self.params.fk_dh(&theta) * self.t_dh6_tip
    }

    /// All solutions (up to 8) for `T_base_tip`, each value wrapped to [−π, π), into `out`;
    /// returns how many. No allocation. Limits are not applied (see
    /// [`UrIk::solve_within_limits`]).
    pub fn solve_into(&self, t_base_tip: &Isometry3<f64>, out: &mut [[f64; 6]; 8]) -> usize {
        self.solve_into_q6(t_base_tip, 0.0, out)
    }

    /// [`UrIk::solve_into`] with the value that q6 takes at the wrist singularity (where
    /// joints 2, 3, 4 and 6 are parallel and q6 is free: q2, q3, q4 follow from it).
    pub fn solve_into_q6(
        &self,
        t_base_tip: &Isometry3<f64>,
        q6_singular: f64,
        out: &mut [[f64; 6]; 8],
    ) -> usize {
        let t06 = self.t_dh0_base * t_base_tip * self.t_tip_dh6;
        let UrParams { a2, a3, d4, d6, .. } = self.params;
        let r = t06.rotation.to_rotation_matrix();
        let r = r.matrix();
        let p = t06.translation.vector;
        let (x6, y6, z6) = (r.column(0), r.column(1), r.column(2));
        let p5 = p - z6 * d6;
        let rho = p5.x.hypot(p5.y);
        if rho < 1e-12 {
            return 0;
        }
        let Some(ratio) = clamp_unit(d4 / rho) else {
            return 0;
        };
        let phi = p5.y.atan2(p5.x);
        let asn = ratio.asin();
        let mut n = 0;
        for th1 in [phi + asn, phi + PI - asn] {
            let (s1, c1) = th1.sin_cos();
            let Some(c5) = clamp_unit((p.x * s1 - p.y * c1 - d4) / d6) else {
                continue;
            };
            let a5 = c5.acos();
            // z1 of frame 1 in frame 0
            let z1 = Vector3::new(s1, -c1, 0.0);
            let (x6z1, y6z1) = (x6.dot(&z1), y6.dot(&z1));
            for th5 in [a5, -a5] {
                let s5 = th5.sin();
                let th6 = if s5.abs() < WRIST_SINGULAR {
                    self.sign[5] * q6_singular + self.offset[5]
                } else {
                    (-y6z1 / s5).atan2(x6z1 / s5)
                };
                // T14 = T01⁻¹ · T06 · (T45 · T56)⁻¹
                let t01 = self.params.link_transform(1, th1);
                let t46 = self.params.link_transform(5, th5) * self.params.link_transform(6, th6);
                let t14 = t01.inverse() * t06 * t46.inverse();
                let (x, y) = (t14.translation.vector.x, t14.translation.vector.y);
                let Some(c3) = clamp_unit((x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3))
                else {
                    continue;
                };
                let r14 = t14.rotation * Vector3::x();
                let th234 = r14.y.atan2(r14.x);
                let a3c = c3.acos();
                for th3 in [a3c, -a3c] {
                    let s3 = th3.sin();
                    let th2 = y.atan2(x) - (a3 * s3).atan2(a2 + a3 * c3);
                    let th4 = th234 - th2 - th3;
                    let theta = [th1, th2, th3, th4, th5, th6];
                    out[n] =
                        std::array::from_fn(|i| wrap(self.sign[i] * (theta[i] - self.offset[i])));
                    n += 1;
                }
            }
        }
        n
    }

    /// All solutions as a vector (values in [−π, π)).
    pub fn solve(&self, t_base_tip: &Isometry3<f64>) -> Vec<[f64; 6]> {
        let mut out = [[0.0; 6]; 8];
        let n = self.solve_into(t_base_tip, &mut out);
        out[..n].to_vec()
    }

    /// Solutions within the joint limits: each solution's values are shifted by multiples of
    /// 2π into the limits (see [`Turns`]); solutions that cannot be are dropped, and
    /// duplicates (within 1e-9 rad) removed.
    pub fn solve_within_limits(
        &self,
        t_base_tip: &Isometry3<f64>,
        turns: Turns,
    ) -> Result<Vec<[f64; 6]>, RobotError> {
        let m = t_base_tip.to_homogeneous();
        if m.iter().any(|v| !v.is_finite()) {
            return Err(RobotError::PoseNotFinite);
        }
        let mut result: Vec<[f64; 6]> = Vec::new();
        for q in self.solve(t_base_tip) {
            let mut cands: Vec<Vec<f64>> = Vec::with_capacity(6);
            for (&qi, &(lo, hi)) in q.iter().zip(&self.limits) {
                let mut c: Vec<f64> = (-3..=3)
                    .map(|k| qi + k as f64 * TAU)
                    .filter(|v| *v >= lo - 1e-12 && *v <= hi + 1e-12)
                    // Joints without limits (continuous) keep the value in [−π, π) only.
                    .filter(|v| (lo.is_finite() && hi.is_finite()) || *v == qi)
                    .map(|v| v.clamp(lo, hi))
                    .collect();
                c.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
                if turns == Turns::Nearest {
                    c.truncate(1);
                }
                cands.push(c);
            }
            if cands.iter().any(Vec::is_empty) {
                continue;
            }
            let mut idx = [0usize; 6];
            loop {
                let s: [f64; 6] = std::array::from_fn(|i| cands[i][idx[i]]);
                if !result
                    .iter()
                    .any(|r| r.iter().zip(&s).all(|(a, b)| (a - b).abs() < 1e-9))
                {
                    result.push(s);
                }
                let mut i = 0;
                while i < 6 {
                    idx[i] += 1;
                    if idx[i] < cands[i].len() {
                        break;
                    }
                    idx[i] = 0;
                    i += 1;
                }
                if i == 6 {
                    break;
                }
            }
        }
        Ok(result)
    }
}
