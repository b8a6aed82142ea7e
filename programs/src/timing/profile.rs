//! From the TOPP-RA grid solution to a continuous trajectory that respects the limits
//! everywhere (not only at grid points), and its 500 Hz samples.
//!
//! Between grid points the path acceleration `s_ddot = u_i` is constant, so `x = s_dot^2` is
//! linear in `s`. Inside one spline piece the joint acceleration `q'' x + q' u` is then a
//! quadratic in `s` and the joint speed `|q'| sqrt(x)` peaks where that acceleration vanishes:
//! both maxima over a segment are found in closed form ([`segment_ratios`]). Segments that still
//! exceed a limit are bisected and the problem is solved again; whatever tiny excess
//! remains is removed by a uniform time scaling (velocity scales with `1/λ`, acceleration with
//! `1/λ^2`), which also rounds the duration up to a whole number of sample periods.
//!
//! The sampled positions then respect the limits as a streaming client sees them: a first
//! difference `(q[k+1]-q[k])/dt` is a mean of the velocity over the period and a second difference
//! `(q[k+1]-2q[k]+q[k-1])/dt^2` a weighted mean of the acceleration over two periods (the
//! trajectory is C1 and at rest at both ends), so neither can exceed the continuous maxima.

use super::spline::JointSpline;
use super::toppra::{GridData, PathVelocityConstraint};

/// Per-segment ratios (max over joints and the segment) of |acceleration| / amax, of
/// |velocity| / vmax, and of the extra velocity constraints (`|a| s_dot / c`, checked at the
/// segment midpoint; grid points are enforced by the solver).
pub(crate) struct Ratios {
    pub acc: Vec<f64>,
    pub vel: Vec<f64>,
}

#[inline]
fn quad_roots(a: f64, b: f64, c: f64, out: &mut [f64; 2]) -> usize {
    // Roots of a t^2 + b t + c = 0.
    if a == 0.0 {
        if b == 0.0 {
            return 0;
        }
        out[0] = -c / b;
        return 1;
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return 0;
    }
    let sq = disc.sqrt();
    let qq = -0.5 * (b + b.signum() * sq);
    if qq == 0.0 {
        out[0] = 0.0;
        return 1;
    }
    out[0] = qq / a;
    out[1] = c / qq;
    2
}

pub(crate) fn segment_ratios(
    path: &JointSpline,
    g: &GridData,
    x: &[f64],
    vmax: &[f64],
    amax: &[f64],
    extra: &[&dyn PathVelocityConstraint],
) -> Ratios {
    let dof = path.dof();
    let n = g.s.len();
    let mut acc = vec![0.0; n - 1];
    let mut vel = vec![0.0; n - 1];
    let knots = path.knots();
    let (mut q, mut dq, mut ddq) = (vec![0.0; dof], vec![0.0; dof], vec![0.0; dof]);
    let mut pairs = Vec::new();
    for i in 0..n - 1 {
        let p = g.piece[i];
        let delta = g.s[i + 1] - g.s[i];
        let (xi, xn) = (x[i], x[i + 1]);
        let u = (xn - xi) / (2.0 * delta);
        let t0 = g.s[i] - knots[p];
        let (mut ra, mut rv) = (0.0f64, 0.0f64);
        for j in 0..dof {
            let [_, b, c, d] = path.coefficients(p, j);
            // Re-centred at s_i: q' = b1 + 2 c1 τ + 3 d τ^2, q'' = 2 c1 + 6 d τ.
            let b1 = b + t0 * (2.0 * c + 3.0 * d * t0);
            let c1 = c + 3.0 * d * t0;
            let qa = 15.0 * d * u;
            let qb = 6.0 * c1 * u + 6.0 * d * xi;
            let qc = 2.0 * c1 * xi + b1 * u;
            let acc_at = |t: f64| (qc + t * (qb + t * qa)).abs();
            let vel_at = |t: f64| {
                let xd = (xi + 2.0 * u * t).max(0.0);
                (b1 + t * (2.0 * c1 + 3.0 * d * t)).abs() * xd.sqrt()
            };
            let mut am = acc_at(0.0).max(acc_at(delta));
            if qa != 0.0 {
                let tv = -qb / (2.0 * qa);
                if tv > 0.0 && tv < delta {
                    am = am.max(acc_at(tv));
                }
            }
            let mut vm = vel_at(0.0).max(vel_at(delta));
            let mut roots = [0.0; 2];
            let k = quad_roots(qa, qb, qc, &mut roots);
            for &t in &roots[..k] {
                if t > 0.0 && t < delta {
                    vm = vm.max(vel_at(t));
                }
            }
            ra = ra.max(am / amax[j]);
            rv = rv.max(vm / vmax[j]);
        }
        if !extra.is_empty() {
            let sm = 0.5 * (g.s[i] + g.s[i + 1]);
            let xm = (0.5 * (xi + xn)).max(0.0);
            path.eval_in_piece(p, sm, &mut q, &mut dq, &mut ddq);
            pairs.clear();
            for c in extra {
                c.bounds(sm, &q, &dq, &mut pairs);
            }
            for &(ca, cc) in &pairs {
                let v = ca.abs() * xm.sqrt();
                if v > 0.0 {
                    rv = rv.max(if cc > 0.0 { v / cc } else { f64::INFINITY });
                }
            }
        }
        acc[i] = ra;
        vel[i] = rv;
    }
    Ratios { acc, vel }
}
