//! Blend arcs at corners, with UR's blend semantics: a motion with blend radius `r` does not
//! stop at its target; the straight line into the corner and the line out of it are joined by
//! the circular arc tangent to both at distance `d` before and after the corner.
//!
//! The geometry works in any dimension: TCP position (3) for `movel`/`movep` corners, joint
//! space (the arm's joint count) for `movej` corners. It is shared by the offline planner
//! ([`crate::plan`]) and the controller emulator (`sim::controller::blend`), so the validated
//! path and the emulated controller blend the same way.
//!
//! Why the arc stays within `d` of the corner: it lies inside the triangle (c − d·u, c, c + d·w)
//! spanned by the two tangent points and the corner, and every point of that triangle is within
//! `d` of `c`. Its point nearest the corner (the middle) is `d · (1 − sin β) / cos β` from it,
//! `β` being half the interior angle.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OVector};
use std::f64::consts::PI;

/// Corners turning by less than this (rad) are straight on: no arc is needed.
pub const STRAIGHT_TURN: f64 = 1e-6;
/// Corners turning by more than π minus this (rad) reverse the direction: the motion must stop.
pub const REVERSAL_MARGIN: f64 = 1e-3;
/// Blend distances below this (path units) are no blend.
pub const MIN_DISTANCE: f64 = 1e-6;

/// The shape of a corner between the line `from → corner` and the line `corner → to`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CornerShape {
    /// One of the lines has no length.
    Degenerate,
    /// The lines continue each other: the path goes on without an arc and without a stop.
    Straight,
    /// The path turns back on itself: it must stop at the corner.
    Reversal,
    /// A real corner, turning by `turn` rad (0 < turn < π).
    Turn { turn: f64 },
}

fn unit<D: Dim>(v: OVector<f64, D>) -> Option<(OVector<f64, D>, f64)>
where
    DefaultAllocator: Allocator<D>,
{
    let n = v.norm();
    (n > 1e-12).then(|| (v / n, n))
}

/// Classify the corner at `corner`.
pub fn corner_shape<D: Dim>(
    from: &OVector<f64, D>,
    corner: &OVector<f64, D>,
    to: &OVector<f64, D>,
) -> CornerShape
where
    DefaultAllocator: Allocator<D>,
{
    let (Some((u, _)), Some((w, _))) = (unit(corner - from), unit(to - corner)) else {
        return CornerShape::Degenerate;
    };
    let turn = u.dot(&w).clamp(-1.0, 1.0).acos();
    if turn < STRAIGHT_TURN {
        CornerShape::Straight
    } else if turn > PI - REVERSAL_MARGIN {
        CornerShape::Reversal
    } else {
        CornerShape::Turn { turn }
    }
}

/// The blend distance UR uses for a corner: the requested `r`, but at most what is left of the
/// incoming line (`incoming`, after the blend at its own start) and half of the outgoing line
/// (`outgoing`, whose end may blend too), with 0.1 % to spare so lines keep a length.
pub fn blend_distance(r: f64, incoming: f64, outgoing: f64) -> f64 {
    r.min(incoming.min(outgoing / 2.0) * 0.999).max(0.0)
}

/// The arc replacing a corner: `point(u) = centre + ρ (cos(u/ρ) e1 + sin(u/ρ) e2)` for arc
/// length `u` in `0..=len`, from `start` (on the incoming line, `d` before the corner) to `end`
/// (on the outgoing line, `d` after it).
#[derive(Debug, Clone, PartialEq)]
pub struct CornerArc<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    pub centre: OVector<f64, D>,
    pub e1: OVector<f64, D>,
    pub e2: OVector<f64, D>,
    /// Arc radius ρ = d · tan β (β: half the interior angle).
    pub rho: f64,
    /// Arc length ρ · turn.
    pub len: f64,
    /// The blend distance `d`.
    pub distance: f64,
    /// Tangent points on the incoming and the outgoing line.
    pub start: OVector<f64, D>,
    pub end: OVector<f64, D>,
    /// How close the arc comes to the corner (its middle point's distance from it).
    pub min_corner_distance: f64,
}

impl<D: Dim> CornerArc<D>
where
    DefaultAllocator: Allocator<D>,
{
    /// The arc at distance `d` for the corner `from → corner → to`; `None` when the corner has
    /// no arc (straight on, a reversal, a line of no length, or `d` below [`MIN_DISTANCE`]).
    /// `d` is used as given: limit it with [`blend_distance`] first.
    pub fn new(
        from: &OVector<f64, D>,
        corner: &OVector<f64, D>,
        to: &OVector<f64, D>,
        d: f64,
    ) -> Option<CornerArc<D>> {
        let CornerShape::Turn { turn } = corner_shape(from, corner, to) else {
            return None;
        };
        if !(d.is_finite() && d >= MIN_DISTANCE) {
            return None;
        }
        let (u, _) = unit(corner - from)?;
        let (w, _) = unit(to - corner)?;
        let cos = u.dot(&w);
        let half_interior = (PI - turn) / 2.0;
        let rho = d * half_interior.tan();
        let start = corner - &u * d;
        let end = corner + &w * d;
        // The centre lies from the tangent point perpendicular to u, towards w.
        let (n, _) = unit(&w - &u * cos)?;
        let centre = &start + &n * rho;
        let e1 = -n;
        Some(CornerArc {
            centre,
            e1,
            e2: u,
            rho,
            len: rho * turn,
            distance: d,
            start,
            end,
            min_corner_distance: d * (1.0 - half_interior.sin()) / half_interior.cos(),
        })
    }

    /// The point at arc length `u` (clamped to the arc).
    pub fn point(&self, u: f64) -> OVector<f64, D> {
        let th = u.clamp(0.0, self.len) / self.rho;
        &self.centre + (&self.e1 * th.cos() + &self.e2 * th.sin()) * self.rho
    }

    /// The unit tangent at arc length `u`.
    pub fn tangent(&self, u: f64) -> OVector<f64, D> {
        let th = u.clamp(0.0, self.len) / self.rho;
        &self.e2 * th.cos() - &self.e1 * th.sin()
    }
}

/// For a joint-space corner, where `r` is a TCP distance (as UR defines it for `movej`): the
/// largest blend distance up to `max_d` (joint space) whose arc keeps the TCP within `0.9 r`
/// of the TCP at the corner, checked at 25 points of the arc (`tcp` maps joints to the TCP
/// position). Bisection, as the TCP distance grows with `d`; 0 when no arc fits.
pub fn joint_blend_distance<D: Dim>(
    from: &OVector<f64, D>,
    corner: &OVector<f64, D>,
    to: &OVector<f64, D>,
    r: f64,
    max_d: f64,
    tcp: impl Fn(&OVector<f64, D>) -> nalgebra::Vector3<f64>,
) -> f64
where
    DefaultAllocator: Allocator<D>,
{
    const POINTS: usize = 24;
    let x_corner = tcp(corner);
    let fits = |d: f64| match CornerArc::new(from, corner, to, d) {
        Some(arc) => (0..=POINTS).all(|k| {
            let q = arc.point(arc.len * k as f64 / POINTS as f64);
            (tcp(&q) - x_corner).norm() <= 0.9 * r
        }),
        None => false,
    };
    if !(r > 0.0 && max_d > 0.0) {
        return 0.0;
    }
    if fits(max_d) {
        return max_d;
    }
    let (mut lo, mut hi) = (0.0, max_d);
    for _ in 0..24 {
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DVector, Vector3};

    #[test]
    fn right_angle_arc_is_tangent_and_passes_at_the_expected_distance() {
        let (a, c, b) = (
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(0.3, 0.0, 0.0),
            Vector3::new(0.3, 0.3, 0.0),
        );
        let arc = CornerArc::new(&a, &c, &b, 0.02).unwrap();
        // 90°: ρ = d, length ρ π/2, nearest point d (√2 − 1) from the corner.
        assert!((arc.rho - 0.02).abs() < 1e-15);
        assert!((arc.len - 0.02 * std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert!((arc.min_corner_distance - 0.02 * (2f64.sqrt() - 1.0)).abs() < 1e-15);
        assert!((arc.point(0.0) - Vector3::new(0.28, 0.0, 0.0)).norm() < 1e-15);
        assert!((arc.point(arc.len) - Vector3::new(0.3, 0.02, 0.0)).norm() < 1e-15);
        assert!((arc.tangent(0.0) - Vector3::x()).norm() < 1e-12);
        assert!((arc.tangent(arc.len) - Vector3::y()).norm() < 1e-12);
        let mid = arc.point(arc.len / 2.0);
        assert!(((mid - c).norm() - arc.min_corner_distance).abs() < 1e-15);
        for k in 0..=100 {
            let p = arc.point(arc.len * k as f64 / 100.0);
            assert!((p - arc.centre).norm() - arc.rho < 1e-15);
            assert!((p - c).norm() <= 0.02 + 1e-15);
        }
    }

    #[test]
    fn straight_reversal_and_short_corners_have_no_arc() {
        let a = DVector::from_vec(vec![0.0, 0.0]);
        let c = DVector::from_vec(vec![1.0, 0.0]);
        assert_eq!(
            corner_shape(&a, &c, &DVector::from_vec(vec![2.0, 0.0])),
            CornerShape::Straight
        );
        assert_eq!(
            corner_shape(&a, &c, &DVector::from_vec(vec![0.5, 0.0])),
            CornerShape::Reversal
        );
        assert_eq!(corner_shape(&a, &c, &c), CornerShape::Degenerate);
        let b = DVector::from_vec(vec![1.0, 1.0]);
        assert!(CornerArc::new(&a, &c, &b, 1e-7).is_none());
        assert!(CornerArc::new(&a, &c, &b, 0.1).is_some());
        assert_eq!(blend_distance(0.05, 1.0, 0.06), 0.03 * 0.999);
        assert_eq!(blend_distance(0.05, 0.01, 1.0), 0.01 * 0.999);
        assert_eq!(blend_distance(0.05, 1.0, 1.0), 0.05);
    }

    #[test]
    fn joint_blend_distance_keeps_the_mapped_point_within_09_r() {
        // "TCP" = the first three coordinates scaled by 2. The arc points farthest from the
        // corner are its tangent points, 2 d away in TCP units: the answer is d = 0.9 r / 2.
        let a = DVector::from_vec(vec![0.0, 0.0, 0.0]);
        let c = DVector::from_vec(vec![1.0, 0.0, 0.0]);
        let b = DVector::from_vec(vec![1.0, 1.0, 0.0]);
        let tcp = |q: &DVector<f64>| Vector3::new(q[0], q[1], q[2]) * 2.0;
        let r = 0.05;
        let d = joint_blend_distance(&a, &c, &b, r, 0.5, tcp);
        assert!((d - 0.9 * r / 2.0).abs() < 1e-6, "{d}");
        assert_eq!(joint_blend_distance(&a, &c, &b, r, 0.01, tcp), 0.01);
        assert_eq!(joint_blend_distance(&a, &c, &b, 0.0, 0.5, tcp), 0.0);
    }
}
