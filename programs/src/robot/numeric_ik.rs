//! Numeric inverse kinematics for any chain: damped least squares (Levenberg–Marquardt with
//! adaptive damping) inside the joint limits, restarted from seeded random configurations.
//!
//! The error of a configuration is `e = [p_target − p(q); log(R_target · R(q)ᵀ)]` (metres,
//! radians, base frame); a step is `Δq = Jᵀ (J Jᵀ + λ I)⁻¹ e`, clamped into the limits, and kept
//! only if it lowers ‖e‖ (λ shrinks on success and grows on failure).

use super::kinematics::Chain;
use super::RobotError;
use nalgebra::{Isometry3, Matrix6, Matrix6xX, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Settings of [`NumericIk`].
#[derive(Clone, Debug)]
pub struct NumericIkOptions {
    /// Iterations per start.
    pub max_iterations: usize,
    /// Random starts after the given seed configuration.
    pub restarts: usize,
    /// Converged when the position error is below this (m)…
    pub position_tolerance: f64,
    /// …and the rotation error below this (rad).
    pub rotation_tolerance: f64,
    /// Seed of the random starts (deterministic).
    pub seed: u64,
    /// Range used for joints without limits (continuous): [−π, π].
    pub unlimited_range: f64,
}

impl Default for NumericIkOptions {
    fn default() -> Self {
        NumericIkOptions {
            max_iterations: 150,
            restarts: 40,
            position_tolerance: 1e-10,
            rotation_tolerance: 1e-10,
            seed: 1,
            unlimited_range: std::f64::consts::PI,
        }
    }
}

/// Numeric IK on one chain.
#[derive(Clone, Debug)]
pub struct NumericIk<'a> {
    pub chain: &'a Chain,
    pub options: NumericIkOptions,
}

/// The outcome of one [`NumericIk::solve`].
#[derive(Clone, Debug)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub position_error: f64,
    pub rotation_error: f64,
    /// Iterations used in all starts together.
    pub iterations: usize,
    /// Starts used (1 = converged from the first).
    pub starts: usize,
}

fn pose_error(target: &Isometry3<f64>, t: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - t.translation.vector;
    let dr = (target.rotation * t.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

impl<'a> NumericIk<'a> {
    pub fn new(chain: &'a Chain, options: NumericIkOptions) -> NumericIk<'a> {
        NumericIk { chain, options }
    }

    fn bounds(&self, i: usize) -> (f64, f64) {
        let (lo, hi) = self.chain.limits[i];
        let r = self.options.unlimited_range;
        (
            if lo.is_finite() { lo } else { -r },
            if hi.is_finite() { hi } else { r },
        )
    }

    fn converged(&self, e: &Vector6<f64>) -> bool {
        e.fixed_rows::<3>(0).norm() <= self.options.position_tolerance
            && e.fixed_rows::<3>(3).norm() <= self.options.rotation_tolerance
    }

    /// Damped least squares from `q` (modified in place) for at most `max_iterations`.
    /// Returns (converged, iterations, final error).
    fn descend(&self, target: &Isometry3<f64>, q: &mut [f64]) -> (bool, usize, Vector6<f64>) {
        let n = self.chain.dof();
        let mut jac = Matrix6xX::zeros(n);
        let mut trial = q.to_vec();
        let mut t = self.chain.fk_jacobian_into(q, &mut jac);
        let mut e = pose_error(target, &t);
        let mut err = e.norm();
        let mut lambda = 1e-2;
        for it in 0..self.options.max_iterations {
            if self.converged(&e) {
                return (true, it, e);
            }
            let jjt: Matrix6<f64> = &jac * jac.transpose() + Matrix6::identity() * lambda;
            let Some(chol) = jjt.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let y = chol.solve(&e);
            let dq = jac.transpose() * y;
            for i in 0..n {
                let (lo, hi) = self.bounds(i);
                trial[i] = (q[i] + dq[i]).clamp(lo, hi);
            }
            let t_new = self.chain.fk(&trial);
            let e_new = pose_error(target, &t_new);
            let err_new = e_new.norm();
            if err_new < err {
                q.copy_from_slice(&trial);
                t = self.chain.fk_jacobian_into(q, &mut jac);
                e = pose_error(target, &t);
                err = err_new;
                lambda = (lambda * 0.3).max(1e-12);
            } else {
                lambda *= 5.0;
                if lambda > 1e6 {
                    return (false, it + 1, e);
                }
            }
        }
        (self.converged(&e), self.options.max_iterations, e)
    }

    /// A random configuration within the limits.
    pub fn random_q(&self, rng: &mut impl Rng) -> Vec<f64> {
        (0..self.chain.dof())
            .map(|i| {
                let (lo, hi) = self.bounds(i);
                if hi > lo {
                    rng.random_range(lo..=hi)
                } else {
                    lo
                }
            })
            .collect()
    }

    /// One solution for `T_base_tip`, starting from `start` (or the middle of the limits), then
    /// from random configurations. `Ok(None)` when no start converged.
    pub fn solve(
        &self,
        t_base_tip: &Isometry3<f64>,
        start: Option<&[f64]>,
    ) -> Result<Option<IkSolution>, RobotError> {
        if t_base_tip.to_homogeneous().iter().any(|v| !v.is_finite()) {
            return Err(RobotError::PoseNotFinite);
        }
        let mut q: Vec<f64> = match start {
            Some(s) => {
                self.chain.check_q(s)?;
                s.iter()
                    .enumerate()
                    .map(|(i, &v)| {
                        let (lo, hi) = self.bounds(i);
                        v.clamp(lo, hi)
                    })
                    .collect()
            }
            None => (0..self.chain.dof())
                .map(|i| {
                    let (lo, hi) = self.bounds(i);
                    0.5 * (lo + hi)
                })
                .collect(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(self.options.seed);
        let mut iterations = 0;
        for start in 0..=self.options.restarts {
            if start > 0 {
                q = self.random_q(&mut rng);
            }
            let (ok, its, e) = self.descend(t_base_tip, &mut q);
            iterations += its;
            if ok {
                return Ok(Some(IkSolution {
                    q,
                    position_error: e.fixed_rows::<3>(0).norm(),
                    rotation_error: e.fixed_rows::<3>(3).norm(),
                    iterations,
                    starts: start + 1,
                }));
            }
        }
        Ok(None)
    }

    /// Distinct solutions (values more than 1e-6 rad apart) found from `starts` random starts.
    pub fn solve_many(
        &self,
        t_base_tip: &Isometry3<f64>,
        starts: usize,
    ) -> Result<Vec<Vec<f64>>, RobotError> {
        if t_base_tip.to_homogeneous().iter().any(|v| !v.is_finite()) {
            return Err(RobotError::PoseNotFinite);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.options.seed);
        let mut found: Vec<Vec<f64>> = Vec::new();
        for _ in 0..starts {
            let mut q = self.random_q(&mut rng);
            let (ok, _, _) = self.descend(t_base_tip, &mut q);
            if ok
                && !found
                    .iter()
                    .any(|f| f.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-6))
            {
                found.push(q);
            }
        }
        Ok(found)
    }
}
