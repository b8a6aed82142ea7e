//! The geometric path: a natural cubic spline through joint-space waypoints.
//!
//! * Knots: **chord length** in joint space, `s_0 = 0`, `s_{k+1} = s_k + |q_{k+1} - q_k|_2`
//!   (radians of joint-space Euclidean distance). Chord-length knots keep unevenly spaced
//!   waypoints from overshooting the way uniform knots would.
//! * End conditions: **natural**, `d²q/ds² = 0` at both ends (`scipy.interpolate.CubicSpline(ss,
//!   qs, bc_type="natural")`, i.e. toppra's `SplineInterpolator(ss, qs, bc_type="natural")` with the
//!   same knots, which is what `bench/toppra_compare.py` uses). "Ends at rest" is imposed on the
//!   motion, not on the geometry: the path speed `s_dot` is zero at both ends, so the robot starts
//!   and stops with zero joint velocity. (A clamped spline, `dq/ds = 0` at the ends, was rejected:
//!   on densely sampled paths it bends the last knot interval into a hook that the robot must
//!   crawl through, and it stalls grid-based solvers, toppra included.) Two waypoints give the
//!   straight joint-space line between them.
//! * Consecutive waypoints closer than [`DUPLICATE_TOLERANCE`] (joint-space distance) are
//!   **merged** (the later one is dropped): a path has no dwell, so a repeated waypoint carries no
//!   geometry, and it would give a zero-length knot interval.

use super::TimingError;

/// Consecutive waypoints at most this far apart (joint-space Euclidean norm, rad) are merged.
pub const DUPLICATE_TOLERANCE: f64 = 1e-9;

/// A C2 cubic spline `q(s)` through joint waypoints, natural (`q''(s) = 0`) at both ends.
#[derive(Debug, Clone)]
pub struct JointSpline {
    dof: usize,
    /// Knot positions `s_k`, strictly increasing, `knots[0] == 0`.
    knots: Vec<f64>,
    /// Per piece `p` and joint `j`: `[a, b, c, d]` with `q_j(s) = a + b t + c t^2 + d t^3`,
    /// `t = s - knots[p]`; laid out as `coef[(p * dof + j) * 4 ..]`.
    coef: Vec<f64>,
    /// The waypoints actually used (after merging duplicates), for exact end values.
    first: Vec<f64>,
    last: Vec<f64>,
    merged_duplicates: usize,
}

impl JointSpline {
    /// Build the spline through `waypoints` (each `[q1, …, qn]` in radians).
    ///
    /// Errors: fewer than 2 waypoints, rows of different lengths, non-finite values, or a path
    /// whose waypoints are all the same configuration.
    pub fn through(waypoints: &[Vec<f64>]) -> Result<Self, TimingError> {
        if waypoints.len() < 2 {
            return Err(TimingError::TooFewWaypoints {
                got: waypoints.len(),
            });
        }
        let dof = waypoints[0].len();
        if dof == 0 {
            return Err(TimingError::EmptyWaypoint { index: 0 });
        }
        for (i, w) in waypoints.iter().enumerate() {
            if w.len() != dof {
                return Err(TimingError::WaypointLength {
                    index: i,
                    expected: dof,
                    got: w.len(),
                });
            }
            if let Some(j) = w.iter().position(|v| !v.is_finite()) {
                return Err(TimingError::NonFiniteWaypoint {
                    index: i,
                    joint: j,
                    value: w[j],
                });
            }
        }
        // Chord-length knots, merging consecutive duplicates.
        let mut pts: Vec<&[f64]> = vec![&waypoints[0]];
        let mut knots = vec![0.0];
        let mut merged = 0;
        for w in &waypoints[1..] {
            let prev = pts[pts.len() - 1];
            let d = prev
                .iter()
                .zip(w.iter())
                .map(|(a, b)| (b - a) * (b - a))
                .sum::<f64>()
                .sqrt();
            if d <= DUPLICATE_TOLERANCE {
                merged += 1;
                continue;
            }
            pts.push(w);
            knots.push(knots[knots.len() - 1] + d);
        }
        if pts.len() < 2 {
            return Err(TimingError::ZeroLengthPath);
        }
        let n = pts.len();
        let h: Vec<f64> = knots.windows(2).map(|k| k[1] - k[0]).collect();
        let mut coef = vec![0.0; (n - 1) * dof * 4];
        // Moments M_k = q''(s_k) from the natural tridiagonal system (Thomas algorithm; the
        // matrix is strictly diagonally dominant, so no pivoting is needed).
        let mut diag = vec![0.0; n];
        let mut upper = vec![0.0; n];
        let mut lower = vec![0.0; n];
        let mut rhs = vec![0.0; n];
        let mut m = vec![0.0; n];
        for j in 0..dof {
            let y = |k: usize| pts[k][j];
            // Natural end: M_0 = 0.
            diag[0] = 1.0;
            upper[0] = 0.0;
            rhs[0] = 0.0;
            for k in 1..n - 1 {
                lower[k] = h[k - 1];
                diag[k] = 2.0 * (h[k - 1] + h[k]);
                upper[k] = h[k];
                rhs[k] = 6.0 * ((y(k + 1) - y(k)) / h[k] - (y(k) - y(k - 1)) / h[k - 1]);
            }
            // Natural end: M_{n-1} = 0.
            lower[n - 1] = 0.0;
            diag[n - 1] = 1.0;
            rhs[n - 1] = 0.0;
            // Forward elimination.
            let mut cp = vec![0.0; n];
            let mut dp = vec![0.0; n];
            cp[0] = upper[0] / diag[0];
            dp[0] = rhs[0] / diag[0];
            for k in 1..n {
                let den = diag[k] - lower[k] * cp[k - 1];
                cp[k] = if k < n - 1 { upper[k] / den } else { 0.0 };
                dp[k] = (rhs[k] - lower[k] * dp[k - 1]) / den;
            }
            m[n - 1] = dp[n - 1];
            for k in (0..n - 1).rev() {
                m[k] = dp[k] - cp[k] * m[k + 1];
            }
            for p in 0..n - 1 {
                let hp = h[p];
                let c = &mut coef[(p * dof + j) * 4..(p * dof + j) * 4 + 4];
                c[0] = y(p);
                c[1] = (y(p + 1) - y(p)) / hp - hp * (2.0 * m[p] + m[p + 1]) / 6.0;
                c[2] = m[p] / 2.0;
                c[3] = (m[p + 1] - m[p]) / (6.0 * hp);
            }
        }
        Ok(JointSpline {
            dof,
            knots,
            coef,
            first: pts[0].to_vec(),
            last: pts[n - 1].to_vec(),
            merged_duplicates: merged,
        })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// Knot positions (chord length), starting at 0.
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// Path length `s_end` (the last knot).
    pub fn length(&self) -> f64 {
        self.knots[self.knots.len() - 1]
    }

    /// Number of cubic pieces (waypoints used − 1).
    pub fn pieces(&self) -> usize {
        self.knots.len() - 1
    }

    /// How many consecutive duplicate waypoints were merged.
    pub fn merged_duplicates(&self) -> usize {
        self.merged_duplicates
    }

    /// First and last waypoint used.
    pub fn ends(&self) -> (&[f64], &[f64]) {
        (&self.first, &self.last)
    }

    /// Index of the piece containing `s` (clamped to the path).
    pub fn piece_of(&self, s: f64) -> usize {
        let p = self.knots.partition_point(|&k| k <= s);
        p.saturating_sub(1).min(self.pieces() - 1)
    }

    /// The polynomial coefficients `[a, b, c, d]` of joint `j` on piece `p` (local `t = s - s_p`).
    #[inline]
    pub fn coefficients(&self, p: usize, j: usize) -> [f64; 4] {
        let c = &self.coef[(p * self.dof + j) * 4..(p * self.dof + j) * 4 + 4];
        [c[0], c[1], c[2], c[3]]
    }

    /// `q(s)`, `q'(s)` and `q''(s)` written into the three slices (each `dof` long).
    pub fn eval(&self, s: f64, q: &mut [f64], dq: &mut [f64], ddq: &mut [f64]) {
        let p = self.piece_of(s);
        self.eval_in_piece(p, s, q, dq, ddq);
    }

    /// As [`eval`](Self::eval) on a known piece `p` (no search).
    #[inline]
    pub fn eval_in_piece(&self, p: usize, s: f64, q: &mut [f64], dq: &mut [f64], ddq: &mut [f64]) {
        let t = s - self.knots[p];
        for j in 0..self.dof {
            let [a, b, c, d] = self.coefficients(p, j);
            q[j] = a + t * (b + t * (c + t * d));
            dq[j] = b + t * (2.0 * c + 3.0 * d * t);
            ddq[j] = 2.0 * c + 6.0 * d * t;
        }
    }

    /// Joint positions `q(s)`.
    pub fn position(&self, s: f64) -> Vec<f64> {
        let (mut q, mut dq, mut ddq) = (
            vec![0.0; self.dof],
            vec![0.0; self.dof],
            vec![0.0; self.dof],
        );
        self.eval(s, &mut q, &mut dq, &mut ddq);
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_waypoints_and_is_natural() {
        let w = vec![
            vec![0.0, 1.0],
            vec![0.5, -0.2],
            vec![1.5, 0.3],
            vec![1.0, 1.0],
        ];
        let sp = JointSpline::through(&w).unwrap();
        let (mut q, mut dq, mut ddq) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
        for (k, &s) in sp.knots().iter().enumerate() {
            sp.eval(s, &mut q, &mut dq, &mut ddq);
            for j in 0..2 {
                assert!((q[j] - w[k][j]).abs() < 1e-12, "knot {k} joint {j}");
            }
        }
        sp.eval(0.0, &mut q, &mut dq, &mut ddq);
        assert!(ddq.iter().all(|v| v.abs() < 1e-12));
        sp.eval(sp.length(), &mut q, &mut dq, &mut ddq);
        assert!(ddq.iter().all(|v| v.abs() < 1e-9));
        // C2 continuity at interior knots.
        for p in 1..sp.pieces() {
            let s = sp.knots()[p];
            let (mut q0, mut d0, mut dd0) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
            sp.eval_in_piece(p - 1, s, &mut q0, &mut d0, &mut dd0);
            sp.eval_in_piece(p, s, &mut q, &mut dq, &mut ddq);
            for j in 0..2 {
                assert!((q0[j] - q[j]).abs() < 1e-12);
                assert!((d0[j] - dq[j]).abs() < 1e-10);
                assert!((dd0[j] - ddq[j]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn two_waypoints_give_the_straight_line() {
        let sp = JointSpline::through(&[vec![0.0, 1.0], vec![2.0, 1.0]]).unwrap();
        assert_eq!(sp.length(), 2.0);
        for k in 0..=20 {
            let s = 2.0 * k as f64 / 20.0;
            let q = sp.position(s);
            assert!((q[0] - s).abs() < 1e-12 && (q[1] - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn matches_a_known_natural_spline() {
        // Natural spline through (0,0), (1,1), (2,0): M = [0, -3, 0], so on [0, 1]
        // q(s) = 1.5 s - 0.5 s^3, q'(1) = 0.
        let sp = JointSpline::through(&[vec![0.0, 0.0], vec![1.0, 1.0], vec![2.0, 0.0]]).unwrap();
        // Chord knots: sqrt(2) apart; compare joint 1 against joint 0 as parameter instead.
        let (mut q, mut dq, mut ddq) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
        let h = 2f64.sqrt();
        for k in 0..=10 {
            let s = h * k as f64 / 10.0;
            sp.eval(s, &mut q, &mut dq, &mut ddq);
            let t = s / h;
            assert!(
                (q[0] - t).abs() < 1e-12,
                "joint 0 is linear in s (symmetric data)"
            );
            assert!((q[1] - (1.5 * t - 0.5 * t * t * t)).abs() < 1e-12);
        }
    }

    #[test]
    fn duplicates_are_merged_and_bad_input_rejected() {
        let sp = JointSpline::through(&[vec![0.0], vec![0.0], vec![1.0], vec![1.0]]).unwrap();
        assert_eq!(sp.merged_duplicates(), 2);
        assert_eq!(sp.pieces(), 1);
        assert!(matches!(
            JointSpline::through(&[vec![0.0]]),
            Err(TimingError::TooFewWaypoints { got: 1 })
        ));
        assert!(matches!(
            JointSpline::through(&[vec![0.0], vec![0.0, 1.0]]),
            Err(TimingError::WaypointLength {
                index: 1,
                expected: 1,
                got: 2
            })
        ));
        assert!(matches!(
            JointSpline::through(&[vec![0.0], vec![f64::NAN]]),
            Err(TimingError::NonFiniteWaypoint {
                index: 1,
                joint: 0,
                ..
            })
        ));
        assert!(matches!(
            JointSpline::through(&[vec![1.0], vec![1.0]]),
            Err(TimingError::ZeroLengthPath)
        ));
    }
}
