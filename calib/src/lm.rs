//! Levenberg-Marquardt on a manifold state with a numeric (central-difference) Jacobian and an
//! optional Huber loss applied per residual block (e.g. one image corner = 2 residuals).

use nalgebra::{DMatrix, DVector};

/// Robust loss on the norm of each residual block.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    Squared,
    /// Huber with threshold `delta` (in residual units, e.g. pixels).
    Huber(f64),
    /// Cauchy with scale `c`.
    Cauchy(f64),
}

impl Loss {
    /// ρ(s) for a block of squared norm s (so that ρ(s) = s for small s).
    fn rho(&self, s: f64) -> f64 {
        match *self {
            Loss::Squared => s,
            Loss::Huber(d) => {
                let r = s.sqrt();
                if r <= d {
                    s
                } else {
                    2.0 * d * r - d * d
                }
            }
            Loss::Cauchy(c) => c * c * (1.0 + s / (c * c)).ln(),
        }
    }
    /// IRLS weight ρ'(s).
    fn weight(&self, s: f64) -> f64 {
        match *self {
            Loss::Squared => 1.0,
            Loss::Huber(d) => {
                let r = s.sqrt();
                if r <= d {
                    1.0
                } else {
                    d / r
                }
            }
            Loss::Cauchy(c) => 1.0 / (1.0 + s / (c * c)),
        }
    }
}

pub struct LmOptions {
    pub max_iter: usize,
    pub loss: Loss,
    /// Residuals per block for the robust loss.
    pub block: usize,
    /// Step for the central differences.
    pub h: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iter: 100,
            loss: Loss::Squared,
            block: 1,
            h: 1e-6,
        }
    }
}

pub struct LmResult<S> {
    pub state: S,
    pub residual: DVector<f64>,
    /// Jacobian at the optimum (residuals × parameters).
    pub jacobian: DMatrix<f64>,
    /// IRLS weights per residual at the optimum.
    pub weights: DVector<f64>,
    pub cost: f64,
    pub iterations: usize,
}

impl<S> LmResult<S> {
    /// Standard deviations of the parameters: σ̂²·diag((JᵀWJ)⁻¹), σ̂² = Σ w r² / (m − p).
    pub fn std_devs(&self) -> Vec<f64> {
        let (m, p) = self.jacobian.shape();
        let mut jw = self.jacobian.clone();
        for i in 0..m {
            let w = self.weights[i].sqrt();
            jw.row_mut(i).scale_mut(w);
        }
        let h = jw.transpose() * &jw;
        let rss: f64 = (0..m)
            .map(|i| self.weights[i] * self.residual[i] * self.residual[i])
            .sum::<f64>();
        let dof = (m as f64 - p as f64).max(1.0);
        let s2 = rss / dof;
        match h.clone().try_inverse() {
            Some(inv) => (0..p).map(|k| (s2 * inv[(k, k)]).max(0.0).sqrt()).collect(),
            None => {
                let pinv = h
                    .pseudo_inverse(1e-12)
                    .unwrap_or_else(|_| DMatrix::zeros(p, p));
                (0..p)
                    .map(|k| (s2 * pinv[(k, k)]).max(0.0).sqrt())
                    .collect()
            }
        }
    }
}

fn weights(r: &DVector<f64>, loss: Loss, block: usize) -> (DVector<f64>, f64) {
    let mut w = DVector::from_element(r.len(), 1.0);
    let mut cost = 0.0;
    for (b, chunk) in r.as_slice().chunks(block).enumerate() {
        let s: f64 = chunk.iter().map(|v| v * v).sum();
        cost += loss.rho(s);
        let wb = loss.weight(s);
        for k in 0..chunk.len() {
            w[b * block + k] = wb;
        }
    }
    (w, cost)
}

/// Minimise Σ ρ(‖r_b(x)‖²) over the state; `retract(x, δ)` applies a parameter step.
pub fn minimize<S, R, T>(
    x0: S,
    dim: usize,
    residual: R,
    retract: T,
    opts: &LmOptions,
) -> LmResult<S>
where
    S: Clone,
    R: Fn(&S) -> DVector<f64>,
    T: Fn(&S, &[f64]) -> S,
{
    let mut x = x0;
    let mut r = residual(&x);
    let (mut w, mut cost) = weights(&r, opts.loss, opts.block);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let m = r.len();
    let jac = |x: &S| -> DMatrix<f64> {
        let mut j = DMatrix::zeros(m, dim);
        let mut d = vec![0.0; dim];
        for k in 0..dim {
            d[k] = opts.h;
            let rp = residual(&retract(x, &d));
            d[k] = -opts.h;
            let rm = residual(&retract(x, &d));
            d[k] = 0.0;
            for i in 0..m {
                j[(i, k)] = (rp[i] - rm[i]) / (2.0 * opts.h);
            }
        }
        j
    };
    let mut j = jac(&x);
    for it in 0..opts.max_iter {
        iterations = it + 1;
        let mut jw = j.clone();
        let mut rw = r.clone();
        for i in 0..r.len() {
            let s = w[i].sqrt();
            jw.row_mut(i).scale_mut(s);
            rw[i] *= s;
        }
        let h = jw.transpose() * &jw;
        let g = jw.transpose() * &rw;
        if g.amax() < 1e-14 {
            break;
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut ha = h.clone();
            for k in 0..dim {
                ha[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let step = match ha.cholesky() {
                Some(c) => c.solve(&(-&g)),
                None => {
                    lambda *= 10.0;
                    continue;
                }
            };
            let xn = retract(&x, step.as_slice());
            let rn = residual(&xn);
            let (wn, cn) = weights(&rn, opts.loss, opts.block);
            if cn.is_finite() && cn <= cost {
                let rel = (cost - cn) / cost.max(1e-300);
                let small_step = step.amax() < 1e-13;
                x = xn;
                r = rn;
                w = wn;
                cost = cn;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if rel < 1e-15 || small_step {
                    j = jac(&x);
                    return LmResult {
                        state: x,
                        residual: r,
                        jacobian: j,
                        weights: w,
                        cost,
                        iterations,
                    };
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
        j = jac(&x);
    }
    LmResult {
        state: x,
        residual: r,
        jacobian: j,
        weights: w,
        cost,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_exponential_exactly() {
        // y = a·exp(b·t), noise-free: the minimiser is exact.
        let ts: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
        let ys: Vec<f64> = ts.iter().map(|t| 2.0 * (0.7 * t).exp()).collect();
        let res = minimize(
            vec![1.0, 0.0],
            2,
            |p: &Vec<f64>| {
                DVector::from_iterator(
                    ts.len(),
                    ts.iter().zip(&ys).map(|(t, y)| p[0] * (p[1] * t).exp() - y),
                )
            },
            |p, d| vec![p[0] + d[0], p[1] + d[1]],
            &LmOptions::default(),
        );
        assert!((res.state[0] - 2.0).abs() < 1e-9 && (res.state[1] - 0.7).abs() < 1e-9);
    }

    #[test]
    fn huber_resists_outlier() {
        // Mean of values with one gross outlier.
        let v = [1.0, 1.1, 0.9, 1.05, 0.95, 50.0];
        let f = |p: &Vec<f64>| DVector::from_iterator(v.len(), v.iter().map(|x| p[0] - x));
        let opts = LmOptions {
            loss: Loss::Huber(0.2),
            ..Default::default()
        };
        let res = minimize(vec![0.0], 1, f, |p, d| vec![p[0] + d[0]], &opts);
        assert!((res.state[0] - 1.0).abs() < 0.1, "{}", res.state[0]);
    }
}
