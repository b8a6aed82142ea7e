//! Blended motion: consecutive moves with a blend radius `r` become one path of straight
//! lines joined by tangent circular arcs, followed at a speed that does not drop to zero at
//! the via points.
//!
//! The path lives in ℝᴺ: N = 3 for `movel`/`movep` (TCP position; the orientation is
//! interpolated per segment) and N = 6 for `movej` (joint space). Geometry: a corner at `c`
//! between the incoming direction `u` and the outgoing direction `w` is replaced by the arc
//! tangent to both lines at distance `d` before and after `c`. That arc lies inside the
//! triangle (c − d·u, c, c + d·w), whose points are all within `d` of `c`: the path deviates
//! from the corner by at most `d`.
//!
//! Speed is planned online, one cycle at a time, so a move appended while the robot runs (the
//! controller's one-move lookahead) needs no re-planning: the path speed accelerates with the
//! segment's `a` towards its `v`, and brakes so that it can still reach every stop point ahead
//! (a sharp corner or the end) at rest and every slower segment at that segment's speed.

use nalgebra::{SVector, UnitQuaternion};

/// Shape of one segment.
#[derive(Clone, Copy, Debug)]
enum Geom<const N: usize> {
    Line {
        p0: SVector<f64, N>,
        p1: SVector<f64, N>,
    },
    /// Point at arc length `u`: `centre + rho (cos(u/rho) e1 + sin(u/rho) e2)`.
    Arc {
        centre: SVector<f64, N>,
        e1: SVector<f64, N>,
        e2: SVector<f64, N>,
        rho: f64,
    },
}

/// One segment of a [`BlendPath`].
#[derive(Clone, Copy, Debug)]
pub struct Segment<const N: usize> {
    geom: Geom<N>,
    /// Arc length (path units: m, or rad in joint space).
    pub len: f64,
    /// Path length before this segment.
    pub start: f64,
    /// Speed and acceleration bounds along the path.
    pub v: f64,
    pub a: f64,
    /// The path speed must be zero at the end of this segment (sharp corner or path end).
    pub stop_at_end: bool,
    /// The move command this segment belongs to (an arc belongs to the move it leads into).
    pub id: u64,
    /// Orientation at the segment's start and end (Cartesian paths).
    pub rot: (UnitQuaternion<f64>, UnitQuaternion<f64>),
}

impl<const N: usize> Segment<N> {
    fn point(&self, u: f64) -> SVector<f64, N> {
        let f = if self.len > 0.0 {
            (u / self.len).clamp(0.0, 1.0)
        } else {
            1.0
        };
        match self.geom {
            Geom::Line { p0, p1 } => {
                if f >= 1.0 {
                    p1
                } else {
                    p0 + (p1 - p0) * f
                }
            }
            Geom::Arc {
                centre,
                e1,
                e2,
                rho,
            } => {
                let th = f * self.len / rho;
                centre + (e1 * th.cos() + e2 * th.sin()) * rho
            }
        }
    }

    fn end(&self) -> SVector<f64, N> {
        self.point(self.len)
    }
}

/// A path of lines and tangent arcs, and where the robot is on it.
#[derive(Clone, Debug)]
pub struct BlendPath<const N: usize> {
    segs: Vec<Segment<N>>,
    /// Arc length travelled.
    pub s: f64,
    /// Path speed ds/dt now.
    pub v: f64,
    /// Blend distance requested for the corner at the end of the path (the last move's `r`,
    /// in path units), 0 when the last move does not blend.
    pub blend_next: f64,
    /// Constant speed through arcs (`movep`): no centripetal slow-down.
    pub constant_speed: bool,
}

/// Smallest segment length kept (path units).
const EPS: f64 = 1e-9;

impl<const N: usize> BlendPath<N> {
    /// A path with one line from `from` to `to`.
    #[allow(clippy::too_many_arguments)]
    pub fn line(
        from: SVector<f64, N>,
        to: SVector<f64, N>,
        v: f64,
        a: f64,
        id: u64,
        rot: (UnitQuaternion<f64>, UnitQuaternion<f64>),
        blend_next: f64,
        constant_speed: bool,
    ) -> Self {
        let len = (to - from).norm();
        BlendPath {
            segs: vec![Segment {
                geom: Geom::Line { p0: from, p1: to },
                len,
                start: 0.0,
                v: v.max(1e-9),
                a: a.max(1e-9),
                stop_at_end: true,
                id,
                rot,
            }],
            s: 0.0,
            v: 0.0,
            blend_next,
            constant_speed,
        }
    }

    /// Total path length.
    pub fn length(&self) -> f64 {
        self.segs.last().map(|s| s.start + s.len).unwrap_or(0.0)
    }

    /// The move id of the segment the robot is on.
    pub fn head_id(&self) -> u64 {
        self.segs[self.index_at(self.s)].id
    }

    /// Whether the robot is at the end, at rest.
    pub fn finished(&self) -> bool {
        self.s >= self.length() - EPS && self.v == 0.0
    }

    /// The goal of the last move.
    pub fn end(&self) -> SVector<f64, N> {
        self.segs
            .last()
            .map(|s| s.end())
            .unwrap_or_else(SVector::zeros)
    }

    /// The orientation at the end.
    pub fn end_rotation(&self) -> UnitQuaternion<f64> {
        self.segs
            .last()
            .map(|s| s.rot.1)
            .unwrap_or_else(UnitQuaternion::identity)
    }

    /// Distance left on the last line ahead of the robot (0 when the last segment is an arc).
    pub fn last_line_remaining(&self) -> f64 {
        match self.segs.last() {
            Some(
                seg @ Segment {
                    geom: Geom::Line { .. },
                    ..
                },
            ) => (seg.start + seg.len - self.s.max(seg.start)).max(0.0),
            _ => 0.0,
        }
    }

    fn index_at(&self, s: f64) -> usize {
        // the segment containing s; a point at a segment end belongs to the next one
        let mut i = 0;
        while i + 1 < self.segs.len() && s >= self.segs[i].start + self.segs[i].len {
            i += 1;
        }
        i
    }

    /// Point and orientation at arc length `s`.
    pub fn sample(&self, s: f64) -> (SVector<f64, N>, UnitQuaternion<f64>) {
        let i = self.index_at(s);
        let seg = &self.segs[i];
        let u = (s - seg.start).clamp(0.0, seg.len);
        let f = if seg.len > 0.0 { u / seg.len } else { 1.0 };
        let rot = seg.rot.0.slerp(&seg.rot.1, f);
        (seg.point(u), rot)
    }

    /// The arc that would replace the corner at the end of the path for a next line in
    /// direction `w` at blend distance `d`, as sample points (for checking a blend in
    /// another space, e.g. the TCP deviation of a joint-space blend). Empty when no arc fits.
    pub fn preview_blend(
        &self,
        next: &SVector<f64, N>,
        d: f64,
        samples: usize,
    ) -> Vec<SVector<f64, N>> {
        let Some((arc, _, _)) = self.blend_geometry(next, d) else {
            return Vec::new();
        };
        (0..=samples)
            .map(|k| arc.point(arc.len * k as f64 / samples.max(1) as f64))
            .collect()
    }

    /// Arc segment (with placeholder speeds), the incoming line's new end and the outgoing
    /// line's start for a corner at the end of the path.
    fn blend_geometry(
        &self,
        next: &SVector<f64, N>,
        d: f64,
    ) -> Option<(Segment<N>, SVector<f64, N>, SVector<f64, N>)> {
        let last = self.segs.last()?;
        let Geom::Line { p0, p1 } = last.geom else {
            return None;
        };
        let (u, w) = ((p1 - p0), (next - p1));
        let (lu, lw) = (u.norm(), w.norm());
        if lu < EPS || lw < EPS || d < 1e-6 {
            return None;
        }
        let (u, w) = (u / lu, w / lw);
        let cos = u.dot(&w).clamp(-1.0, 1.0);
        // interior angle at the corner: π − turn angle
        let turn = cos.acos();
        if !(1e-6..=std::f64::consts::PI - 1e-3).contains(&turn) {
            return None; // straight on (no arc needed) or a reversal (must stop)
        }
        let half_interior = (std::f64::consts::PI - turn) / 2.0;
        let rho = d * half_interior.tan();
        let a_pt = p1 - u * d;
        let b_pt = p1 + w * d;
        // centre: from the tangent point, perpendicular to u towards w
        let n = w - u * cos;
        let n = n / n.norm();
        let centre = a_pt + n * rho;
        let e1 = (a_pt - centre) / rho;
        let e2 = u;
        let len = rho * turn;
        let arc = Segment {
            geom: Geom::Arc {
                centre,
                e1,
                e2,
                rho,
            },
            len,
            start: 0.0,
            v: 0.0,
            a: 0.0,
            stop_at_end: false,
            id: 0,
            rot: (UnitQuaternion::identity(), UnitQuaternion::identity()),
        };
        Some((arc, a_pt, b_pt))
    }

    /// Appends a line to `next` for move `id`, blending the corner with distance
    /// `min(self.blend_next, what fits)`; `blend_next` becomes this move's `r`.
    #[allow(clippy::too_many_arguments)]
    pub fn append(
        &mut self,
        next: SVector<f64, N>,
        v: f64,
        a: f64,
        id: u64,
        rot_end: UnitQuaternion<f64>,
        blend_next: f64,
        d_override: Option<f64>,
    ) {
        let (v, a) = (v.max(1e-9), a.max(1e-9));
        let corner = self.end();
        let rot_corner = self.end_rotation();
        let new_len = (next - corner).norm();
        // the blend may not start behind the robot, nor use more than half of the new line
        // (its own end may blend too)
        let fit = self.last_line_remaining().min(new_len / 2.0) * 0.999;
        let d = d_override.unwrap_or(self.blend_next).min(fit);
        let geometry = if self.blend_next > 0.0 {
            self.blend_geometry(&next, d)
        } else {
            None
        };
        let total_rot = rot_corner;
        match geometry {
            Some((mut arc, a_pt, b_pt)) => {
                let last = self.segs.len() - 1;
                let (l_start, l_len, l_rot0, l_rot1, p0) = {
                    let l = &self.segs[last];
                    let Geom::Line { p0, .. } = l.geom else {
                        unreachable!("blend_geometry checked a line")
                    };
                    (l.start, l.len, l.rot.0, l.rot.1, p0)
                };
                // shorten the incoming line; its orientation at the cut point
                let cut_len = (l_len - d).max(0.0);
                let rot_a = l_rot0.slerp(&l_rot1, if l_len > 0.0 { cut_len / l_len } else { 1.0 });
                let rot_b =
                    total_rot.slerp(&rot_end, if new_len > 0.0 { d / new_len } else { 1.0 });
                {
                    let l = &mut self.segs[last];
                    l.geom = Geom::Line { p0, p1: a_pt };
                    l.len = cut_len;
                    l.rot.1 = rot_a;
                    l.stop_at_end = false;
                }
                let prev_v = self.segs[last].v;
                let rho = match arc.geom {
                    Geom::Arc { rho, .. } => rho,
                    _ => f64::INFINITY,
                };
                arc.start = l_start + cut_len;
                arc.v = prev_v.min(v);
                arc.a = a.min(self.segs[last].a);
                if !self.constant_speed {
                    // centripetal acceleration v²/ρ within the path acceleration
                    arc.v = arc.v.min((arc.a * rho).sqrt());
                }
                arc.id = id;
                arc.rot = (rot_a, rot_b);
                let arc_end = arc.start + arc.len;
                self.segs.push(arc);
                self.segs.push(Segment {
                    geom: Geom::Line { p0: b_pt, p1: next },
                    len: (next - b_pt).norm(),
                    start: arc_end,
                    v,
                    a,
                    stop_at_end: true,
                    id,
                    rot: (rot_b, rot_end),
                });
            }
            None => {
                // straight on keeps the speed; any other corner without an arc is a stop
                let last = self.segs.len() - 1;
                let straight = {
                    let l = &self.segs[last];
                    match l.geom {
                        Geom::Line { p0, p1 } => {
                            let (u, w) = (p1 - p0, next - p1);
                            u.norm() > EPS
                                && w.norm() > EPS
                                && u.dot(&w) / (u.norm() * w.norm()) > 1.0 - 1e-9
                        }
                        _ => false,
                    }
                };
                if straight && self.blend_next > 0.0 {
                    self.segs[last].stop_at_end = false;
                }
                let start = self.length();
                self.segs.push(Segment {
                    geom: Geom::Line {
                        p0: corner,
                        p1: next,
                    },
                    len: new_len,
                    start,
                    v,
                    a,
                    stop_at_end: true,
                    id,
                    rot: (total_rot, rot_end),
                });
            }
        }
        self.blend_next = blend_next;
    }

    /// The path position and speed after `dt` with the speeds scaled by `scale` (speed
    /// slider), without moving: `(s, v)`.
    pub fn plan_step(&self, dt: f64, scale: f64) -> (f64, f64) {
        let i = self.index_at(self.s);
        let seg = &self.segs[i];
        let a = seg.a;
        let mut cap = seg.v * scale;
        // braking: every segment end ahead must be reachable at its entry speed
        for (j, sj) in self.segs.iter().enumerate().skip(i) {
            let end = sj.start + sj.len;
            let dist = end - self.s;
            if dist < 0.0 {
                continue;
            }
            let v_end = if sj.stop_at_end {
                0.0
            } else {
                self.segs.get(j + 1).map(|n| n.v * scale).unwrap_or(0.0)
            };
            cap = cap.min((v_end * v_end + 2.0 * a * dist).sqrt());
            if sj.stop_at_end {
                break;
            }
        }
        let v = cap.min(self.v + a * dt).max(0.0);
        let mut s = self.s + v * dt;
        // a stop point within this step: arrive exactly, at rest
        let mut v_out = v;
        for sj in self.segs.iter().skip(i) {
            let end = sj.start + sj.len;
            if sj.stop_at_end && end >= self.s {
                if s >= end - EPS || (end - self.s) < 1e-12 {
                    s = end;
                    v_out = 0.0;
                }
                break;
            }
        }
        (s.min(self.length()), v_out)
    }

    /// Moves to `(s, v)` (from [`BlendPath::plan_step`], maybe slowed down).
    pub fn commit(&mut self, s: f64, v: f64) {
        self.s = s;
        self.v = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn id() -> (UnitQuaternion<f64>, UnitQuaternion<f64>) {
        (UnitQuaternion::identity(), UnitQuaternion::identity())
    }

    #[test]
    fn arc_is_tangent_and_within_d_of_the_corner() {
        let mut p = BlendPath::line(
            Vector3::zeros(),
            Vector3::new(0.3, 0.0, 0.0),
            0.25,
            1.2,
            1,
            id(),
            0.05,
            true,
        );
        p.append(
            Vector3::new(0.3, 0.3, 0.0),
            0.25,
            1.2,
            2,
            UnitQuaternion::identity(),
            0.0,
            None,
        );
        assert_eq!(p.segs.len(), 3);
        let corner = Vector3::new(0.3, 0.0, 0.0);
        let mut min_d = f64::INFINITY;
        let n = 1000;
        for k in 0..=n {
            let s = p.length() * k as f64 / n as f64;
            let (x, _) = p.sample(s);
            let d = (x - corner).norm();
            min_d = min_d.min(d);
            if s > p.segs[1].start && s < p.segs[2].start {
                assert!(d <= 0.05 + 1e-12, "{d}");
            }
        }
        // 90° arc with d = 0.05: ρ = 0.05, closest point 0.05 (√2 − 1) from the corner
        assert!((min_d - 0.05 * (2f64.sqrt() - 1.0)).abs() < 1e-4, "{min_d}");
        // continuity at both joints
        for j in [1, 2] {
            let s = p.segs[j].start;
            let (a, _) = p.sample(s - 1e-9);
            let (b, _) = p.sample(s + 1e-9);
            assert!((a - b).norm() < 1e-6);
        }
        assert_eq!(p.end(), Vector3::new(0.3, 0.3, 0.0));
        assert!((p.length() - (0.25 + 0.25 + 0.05 * std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
    }

    #[test]
    fn speed_stays_up_through_the_blend_and_ends_at_rest() {
        let mut p = BlendPath::line(
            Vector3::zeros(),
            Vector3::new(0.3, 0.0, 0.0),
            0.25,
            1.2,
            1,
            id(),
            0.05,
            true,
        );
        p.append(
            Vector3::new(0.3, 0.3, 0.0),
            0.25,
            1.2,
            2,
            UnitQuaternion::identity(),
            0.0,
            None,
        );
        let mut min_mid = f64::INFINITY;
        for _ in 0..10_000 {
            let (s, v) = p.plan_step(0.002, 1.0);
            p.commit(s, v);
            if s > 0.2 && s < 0.4 {
                min_mid = min_mid.min(v);
            }
            assert!(v <= 0.25 + 1e-12);
            if p.finished() {
                break;
            }
        }
        assert!(p.finished());
        assert!(
            (min_mid - 0.25).abs() < 1e-9,
            "constant speed through the arc: {min_mid}"
        );
        assert_eq!(p.sample(p.s).0, Vector3::new(0.3, 0.3, 0.0));
    }

    #[test]
    fn without_blend_the_corner_is_a_stop() {
        let mut p = BlendPath::line(
            Vector3::zeros(),
            Vector3::new(0.1, 0.0, 0.0),
            0.25,
            1.2,
            1,
            id(),
            0.0,
            false,
        );
        p.append(
            Vector3::new(0.1, 0.1, 0.0),
            0.25,
            1.2,
            2,
            UnitQuaternion::identity(),
            0.0,
            None,
        );
        let mut stopped_at_corner = false;
        for _ in 0..10_000 {
            let (s, v) = p.plan_step(0.002, 1.0);
            p.commit(s, v);
            if (s - 0.1).abs() < 1e-12 && v == 0.0 {
                stopped_at_corner = true;
            }
            if p.finished() {
                break;
            }
        }
        assert!(stopped_at_corner && p.finished());
    }
}
