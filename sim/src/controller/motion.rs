//! Motion generation: time-scaled trapezoidal profiles for `movej`/`movel`.

/// A trapezoidal (or triangular) velocity profile of a normalised path `s: 0 → 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Profile {
    /// Total duration (s).
    pub duration: f64,
    /// Acceleration (= deceleration) time (s).
    pub t_acc: f64,
    /// Peak of ds/dt.
    pub v_peak: f64,
}

impl Profile {
    /// Profile for a path of length `dist` with speed `v` and acceleration `a` (same units
    /// as `dist`), or with total time `t` when `t > 0` (then `a` bounds the acceleration and
    /// is raised only if `t` could not be met otherwise).
    pub fn new(dist: f64, v: f64, a: f64, t: f64) -> Profile {
        let dist = dist.abs();
        if dist < 1e-12 {
            return Profile {
                duration: 0.0,
                t_acc: 0.0,
                v_peak: 0.0,
            };
        }
        let (v, a) = (v.max(1e-9), a.max(1e-9));
        let (vp, ta, dur) = if t > 0.0 {
            // need dist = vp (t - vp/a); smallest vp
            let disc = a * a * t * t - 4.0 * a * dist;
            if disc >= 0.0 {
                let vp = (a * t - disc.sqrt()) / 2.0;
                (vp, vp / a, t)
            } else {
                let a2 = 4.0 * dist / (t * t);
                (a2 * t / 2.0, t / 2.0, t)
            }
        } else if dist < v * v / a {
            let ta = (dist / a).sqrt();
            (a * ta, ta, 2.0 * ta)
        } else {
            (v, v / a, dist / v + v / a)
        };
        Profile {
            duration: dur,
            t_acc: ta,
            v_peak: vp / dist,
        }
    }

    /// `(s, ds/dt, d²s/dt²)` at time `t`.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        if self.duration <= 0.0 || t >= self.duration {
            return (1.0, 0.0, 0.0);
        }
        let t = t.max(0.0);
        let a = if self.t_acc > 0.0 {
            self.v_peak / self.t_acc
        } else {
            0.0
        };
        if t < self.t_acc {
            (0.5 * a * t * t, a * t, a)
        } else if t <= self.duration - self.t_acc {
            (
                0.5 * a * self.t_acc * self.t_acc + self.v_peak * (t - self.t_acc),
                self.v_peak,
                0.0,
            )
        } else {
            let r = self.duration - t;
            (1.0 - 0.5 * a * r * r, a * r, -a)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_reaches_one_and_respects_limits() {
        for &(d, v, a, t) in &[
            (1.0, 1.0, 2.0, 0.0),
            (0.1, 1.0, 2.0, 0.0),
            (2.0, 0.5, 1.0, 0.0),
            (1.0, 1.0, 1.0, 5.0),
            (1.0, 1.0, 1.0, 0.5),
        ] {
            let p = Profile::new(d, v, a, t);
            let (s, sd, _) = p.at(p.duration);
            assert_eq!((s, sd), (1.0, 0.0));
            if t > 0.0 {
                assert!((p.duration - t).abs() < 1e-12);
            } else {
                assert!(p.v_peak * d <= v + 1e-12);
            }
            // continuity at the phase joints and monotone s
            let mut last = 0.0;
            for k in 0..=1000 {
                let (s, _, _) = p.at(p.duration * k as f64 / 1000.0);
                assert!(s >= last - 1e-12 && s <= 1.0 + 1e-12);
                last = s;
            }
            let (s1, _, _) = p.at(p.t_acc - 1e-9);
            let (s2, _, _) = p.at(p.t_acc + 1e-9);
            assert!((s1 - s2).abs() < 1e-6);
        }
        // exact trapezoid: d=2, v=0.5, a=1 -> ta=0.5, T=4.5
        let p = Profile::new(2.0, 0.5, 1.0, 0.0);
        assert!((p.duration - 4.5).abs() < 1e-12 && (p.t_acc - 0.5).abs() < 1e-12);
    }
}
