//! TOPP-RA: time-optimal path parameterization by reachability analysis (Pham & Pham, "A New
//! Approach to Time-Optimal Path Parameterization Based on Reachability Analysis", IEEE T-RO
//! 2018), implemented here by hand: no Rust crate provides it.
//!
//! Canonical form: on a grid `s_0 < … < s_N` the unknowns are `x_i = s_dot(s_i)^2` and the
//! piecewise-constant path acceleration `u_i = s_ddot` on `[s_i, s_{i+1}]`, with
//! `x_{i+1} = x_i + 2 Δ_i u_i`. Joint acceleration `q'' x + q' u` and joint velocity
//! `|q'| sqrt(x)` are then linear in `(u, x)` and in `x` respectively. Constraints use toppra's
//! *interpolation* discretization: stage `i` enforces the acceleration limits at `s_i` with
//! `(u_i, x_i)` and at `s_{i+1}` with `(u_i, x_i + 2 Δ_i u_i)`, so they hold at both ends of every
//! segment.
//!
//! Backward pass: the controllable sets `K_i = [lo_i, hi_i]` (all `x_i` from which the end at rest
//! is still reachable), each the projection onto `x` of a 2-variable polygon, computed in closed
//! form by Fourier–Motzkin elimination of `u` (all pairs of a lower and an upper bound on `u`).
//! Forward pass: greedy, the largest admissible `u_i` that keeps `x_{i+1}` inside `K_{i+1}`,
//! which is time-optimal for the discretized problem.

use super::spline::JointSpline;
use super::TimingError;

/// A generic velocity-type constraint along the path: for every returned pair `(a, c)`,
/// `|a| · s_dot <= c` must hold at path position `s`.
///
/// A TCP speed limit on a process segment is `a = |J_v(q) · q'(s)|` (the linear part of the
/// Jacobian times the path tangent) and `c = v_tcp` for the `s` inside that segment.
pub trait PathVelocityConstraint: Sync {
    /// Push the `(a, c)` pairs that hold at `s` (joint values `q`, tangent `dq_ds`) onto `out`.
    fn bounds(&self, s: f64, q: &[f64], dq_ds: &[f64], out: &mut Vec<(f64, f64)>);
}

impl<F> PathVelocityConstraint for F
where
    F: Fn(f64, &[f64], &[f64], &mut Vec<(f64, f64)>) + Sync,
{
    fn bounds(&self, s: f64, q: &[f64], dq_ds: &[f64], out: &mut Vec<(f64, f64)>) {
        self(s, q, dq_ds, out)
    }
}

/// Upper bound on `x = s_dot^2` used where nothing else bounds it (a path point where every
/// joint has zero tangent and curvature); keeps the arithmetic finite.
pub(crate) const X_CAP: f64 = 1e12;

/// Path derivatives sampled on the grid.
pub(crate) struct GridData {
    pub s: Vec<f64>,
    /// Spline piece of segment `i` (`[s_i, s_{i+1}]` lies inside one piece).
    pub piece: Vec<usize>,
    /// `q'(s_i)` and `q''(s_i)`, `dof` per grid point. At a knot that ends segment `i` the values
    /// from the piece of segment `i` and of segment `i+1` agree (C2 spline).
    pub d1: Vec<f64>,
    pub d2: Vec<f64>,
    /// Velocity-type bound `x <= xmax_i` from joint velocity limits and extra constraints.
    pub xmax: Vec<f64>,
}

/// The grid: every knot of the spline, and each piece cut into equal sub-segments so that the
/// step is at most `length / target_segments`.
pub(crate) fn make_grid(path: &JointSpline, target_segments: usize) -> (Vec<f64>, Vec<usize>) {
    let step = path.length() / target_segments.max(1) as f64;
    let knots = path.knots();
    let mut s = Vec::with_capacity(target_segments + path.pieces() + 1);
    let mut piece = Vec::with_capacity(target_segments + path.pieces());
    for p in 0..path.pieces() {
        let (a, b) = (knots[p], knots[p + 1]);
        let m = (((b - a) / step) * (1.0 - 1e-12)).ceil().max(1.0) as usize;
        for k in 0..m {
            s.push(a + (b - a) * k as f64 / m as f64);
            piece.push(p);
        }
    }
    s.push(path.length());
    (s, piece)
}

pub(crate) fn grid_data(
    path: &JointSpline,
    grid: Vec<f64>,
    piece: Vec<usize>,
    vmax: &[f64],
    extra: &[&dyn PathVelocityConstraint],
) -> Result<GridData, TimingError> {
    let dof = path.dof();
    let n = grid.len();
    let mut d1 = vec![0.0; n * dof];
    let mut d2 = vec![0.0; n * dof];
    let mut xmax = vec![X_CAP; n];
    let mut q = vec![0.0; dof];
    let mut pairs = Vec::new();
    for i in 0..n {
        let p = if i < n - 1 {
            piece[i]
        } else {
            path.pieces() - 1
        };
        let (a, b) = (
            &mut d1[i * dof..(i + 1) * dof],
            &mut d2[i * dof..(i + 1) * dof],
        );
        path.eval_in_piece(p, grid[i], &mut q, a, b);
        let mut xm = X_CAP;
        for j in 0..dof {
            let t = a[j] * a[j];
            if t > 0.0 {
                xm = xm.min(vmax[j] * vmax[j] / t);
            }
        }
        pairs.clear();
        for c in extra {
            c.bounds(grid[i], &q, a, &mut pairs);
        }
        for &(ca, cc) in &pairs {
            if cc.is_nan() || cc < 0.0 || !ca.is_finite() {
                return Err(TimingError::BadExtraConstraint {
                    s: grid[i],
                    a: ca,
                    c: cc,
                });
            }
            if ca != 0.0 {
                xm = xm.min(cc * cc / (ca * ca));
            }
        }
        xmax[i] = xm;
    }
    Ok(GridData {
        s: grid,
        piece,
        d1,
        d2,
        xmax,
    })
}

/// One row `a u + b x <= c` of a stage polygon.
#[derive(Clone, Copy, Debug)]
struct Row {
    a: f64,
    b: f64,
    c: f64,
}

/// Rows of stage `i` except those involving `K_{i+1}`: acceleration limits at both segment ends,
/// velocity at `s_{i+1}`, and `x >= 0`, `x <= xmax_i`.
fn stage_rows(g: &GridData, i: usize, amax: &[f64], rows: &mut Vec<Row>) {
    let dof = amax.len();
    let delta = g.s[i + 1] - g.s[i];
    rows.clear();
    for (j, &lim) in amax.iter().enumerate() {
        // At s_i: q' u + q'' x.
        let (p1, p2) = (g.d1[i * dof + j], g.d2[i * dof + j]);
        rows.push(Row {
            a: p1,
            b: p2,
            c: lim,
        });
        rows.push(Row {
            a: -p1,
            b: -p2,
            c: lim,
        });
        // At s_{i+1}: q' u + q'' (x + 2Δu).
        let (n1, n2) = (g.d1[(i + 1) * dof + j], g.d2[(i + 1) * dof + j]);
        let a = n1 + 2.0 * delta * n2;
        rows.push(Row { a, b: n2, c: lim });
        rows.push(Row {
            a: -a,
            b: -n2,
            c: lim,
        });
    }
    rows.push(Row {
        a: 0.0,
        b: 1.0,
        c: g.xmax[i],
    });
    rows.push(Row {
        a: 2.0 * delta,
        b: 1.0,
        c: g.xmax[i + 1],
    });
    rows.push(Row {
        a: 0.0,
        b: -1.0,
        c: 0.0,
    });
}

/// `[min x, max x]` over `{(u, x) : rows}` by eliminating `u`; `None` if empty.
fn project_x(rows: &[Row]) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut bound = |beta: f64, gamma: f64| -> bool {
        // beta x <= gamma
        if beta > 0.0 {
            hi = hi.min(gamma / beta);
        } else if beta < 0.0 {
            lo = lo.max(gamma / beta);
        } else if gamma < -1e-12 * (1.0 + gamma.abs()) {
            return false;
        }
        true
    };
    for r in rows.iter().filter(|r| r.a == 0.0) {
        if !bound(r.b, r.c) {
            return None;
        }
    }
    for k in rows.iter().filter(|r| r.a < 0.0) {
        for m in rows.iter().filter(|r| r.a > 0.0) {
            // (c_k - b_k x)/a_k <= (c_m - b_m x)/a_m, multiplied by a_m·(-a_k) > 0.
            let beta = k.b * m.a - m.b * k.a;
            let gamma = k.c * m.a - m.c * k.a;
            if !bound(beta, gamma) {
                return None;
            }
        }
    }
    if lo > hi {
        // Tolerate round-off: an empty interval by a relative hair is a single point.
        if lo - hi <= 1e-9 * (1.0 + hi.abs()) {
            return Some((hi, hi));
        }
        return None;
    }
    Some((lo, hi))
}

/// Solve TOPP-RA on the grid. Returns `x_i = s_dot^2` at every grid point, starting and ending at rest.
pub(crate) fn solve(g: &GridData, amax: &[f64]) -> Result<Vec<f64>, TimingError> {
    let n = g.s.len();
    let mut lo = vec![0.0; n];
    let mut hi = vec![0.0; n];
    let mut rows = Vec::with_capacity(4 * amax.len() + 5);
    // Backward pass: controllable sets, K_N = {0} (end at rest).
    for i in (0..n - 1).rev() {
        stage_rows(g, i, amax, &mut rows);
        let delta = g.s[i + 1] - g.s[i];
        rows.push(Row {
            a: 2.0 * delta,
            b: 1.0,
            c: hi[i + 1],
        });
        rows.push(Row {
            a: -2.0 * delta,
            b: -1.0,
            c: -lo[i + 1],
        });
        match project_x(&rows) {
            Some((l, h)) => {
                lo[i] = l.max(0.0);
                hi[i] = h.min(X_CAP);
            }
            None => return Err(TimingError::Infeasible { s: g.s[i] }),
        }
    }
    if lo[0] > 0.0 {
        return Err(TimingError::Infeasible { s: 0.0 });
    }
    // Forward pass: greedy, start at rest.
    let mut x = vec![0.0; n];
    for i in 0..n - 1 {
        stage_rows(g, i, amax, &mut rows);
        let delta = g.s[i + 1] - g.s[i];
        let xi = x[i];
        let mut umax = (hi[i + 1] - xi) / (2.0 * delta);
        for r in rows.iter().filter(|r| r.a > 0.0) {
            umax = umax.min((r.c - r.b * xi) / r.a);
        }
        let next = (xi + 2.0 * delta * umax).clamp(lo[i + 1], hi[i + 1]);
        x[i + 1] = next.max(0.0);
    }
    x[n - 1] = 0.0;
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_of_a_box() {
        // 0 <= x <= 2, -1 <= u <= 1, x + u <= 2.5 -> x in [0, 2].
        let rows = [
            Row {
                a: 0.0,
                b: 1.0,
                c: 2.0,
            },
            Row {
                a: 0.0,
                b: -1.0,
                c: 0.0,
            },
            Row {
                a: 1.0,
                b: 0.0,
                c: 1.0,
            },
            Row {
                a: -1.0,
                b: 0.0,
                c: 1.0,
            },
            Row {
                a: 1.0,
                b: 1.0,
                c: 2.5,
            },
        ];
        assert_eq!(project_x(&rows), Some((0.0, 2.0)));
        // u >= 1 and u <= 2 - x -> x <= 1.
        let rows = [
            Row {
                a: -1.0,
                b: 0.0,
                c: -1.0,
            },
            Row {
                a: 1.0,
                b: 1.0,
                c: 2.0,
            },
        ];
        assert_eq!(project_x(&rows), Some((f64::NEG_INFINITY, 1.0)));
        // u >= 1 and u <= -1: empty.
        let rows = [
            Row {
                a: -1.0,
                b: 0.0,
                c: -1.0,
            },
            Row {
                a: 1.0,
                b: 0.0,
                c: -1.0,
            },
        ];
        assert_eq!(project_x(&rows), None);
    }
}
