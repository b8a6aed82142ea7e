//! Exact nearest neighbours for ICP, started from what each point's search proved in the
//! previous iteration.
//!
//! Between ICP iterations a source point moves by a fraction of the sample spacing, so its new
//! nearest target point is its old one or close to it. A KD-tree query starts from the root
//! every time and cannot use that (kiddo has no query seeded with a known neighbour); this
//! module can, in two ways, both exact:
//!
//! - **Kept proof.** Every search also gives a lower bound `rest` on the distance from the
//!   query to every target point other than the nearest (and, after a grid search, the few
//!   next nearest, kept with it). When the query has since moved by `m`, every other point is
//!   still at least `rest − m` away (triangle inequality), so if the nearest of the kept points
//!   is no farther than that it is the nearest, found with a few distance evaluations. When
//!   `rest − m` exceeds the caller's maximum distance, no point is within it.
//! - **Walk.** Otherwise the search walks a graph of each target point's `K` nearest neighbours
//!   from the old nearest to whichever neighbour is closer to the query until none is, then
//!   *certifies* the result: if the best point `b` is at distance `d` from the query and `b`'s
//!   K-th neighbour is at distance `R ≥ 2d`, the ball of radius `d` around the query lies inside
//!   the ball of radius `R` around `b`, whose points were all examined, so `b` is the nearest.
//!   A walk that cannot be certified goes to a grid search ([`VoxelIndex`]), bounded by the
//!   walk's distance (and the caller's maximum) plus a margin, so that the nearest points it
//!   returns give a proof that lasts. A first search, with no previous neighbour, walks from the
//!   point that stands for the query's cell in the same grid.
//!
//! So the answer is always the exact nearest neighbour (ties aside), as a KD-tree gives it. The
//! KD-tree itself only answers a first search from an empty part of the grid.

use super::kdtree::KdTree3;
use super::voxel_index::VoxelIndex;
use rayon::prelude::*;
use std::sync::OnceLock;

/// Neighbours per target point: enough that on a surface sampled at spacing s the certified
/// radius R/2 (≈ 1.1 s) covers the source points that lie on the surface.
const K: usize = 12;

/// One target point's `K` nearest other points and the squared distance to the farthest (its
/// reach; 0 when it has fewer than `K` others, so that a walk ending there is never certified).
type Row = ([u32; K], f32);

/// Each target point's `K` nearest other points and the squared distance to the farthest, each
/// found the first time a walk reaches the point: a registration visits only the target points
/// near the model's surface, often half of them or fewer.
pub struct NeighbourGraph {
    rows: Vec<OnceLock<Row>>,
    /// The target points binned in cells of `radius`: for the rows' searches, the searches a
    /// walk cannot certify, and the walks' starts ([`Self::seeds`]).
    grid: VoxelIndex,
    /// A radius that holds the `K + 1` nearest of most points ([`knn_radius`]).
    radius: f32,
    /// Added to the radius of a grid search so that the proof it gives survives the query's
    /// next small moves: a quarter of the median reach (about half the sample spacing).
    margin: f32,
    /// Where a first search (no previous neighbour) starts its walk: per cell of `grid`, the
    /// point nearest the cell's centre, or for an empty cell next to a full one that one's
    /// (`u32::MAX` for the other empty cells). A start within a few graph steps of any query
    /// near the surface, so that a first search is usually a certified walk.
    seeds: Vec<u32>,
}

/// The walk start of every cell of `grid` (see [`NeighbourGraph::seeds`]). Only the full cells
/// and their neighbours are visited: most cells of a capture's bounding box are empty.
fn seeds(points: &[[f32; 3]], grid: &VoxelIndex) -> Vec<u32> {
    let mut seed = vec![u32::MAX; grid.cell_count()];
    let full: Vec<usize> = grid.full_cells().collect();
    for &c in &full {
        let centre = grid.centre(c);
        seed[c] = grid
            .cell_points(c)
            .iter()
            .copied()
            .min_by(|&i, &j| {
                dist2(&points[i as usize], &centre).total_cmp(&dist2(&points[j as usize], &centre))
            })
            .unwrap_or(u32::MAX);
    }
    // Queries lie off the surface too (a start a few millimetres out): an empty cell next to a
    // full one takes the seed of its first full neighbour in cell order.
    let [nx, ny, nz] = grid.dims();
    for &c in &full {
        let s = seed[c];
        let (x, y, z) = (c % nx, (c / nx) % ny, c / (nx * ny));
        for dz in z.saturating_sub(1)..(z + 2).min(nz) {
            for dy in y.saturating_sub(1)..(y + 2).min(ny) {
                for dx in x.saturating_sub(1)..(x + 2).min(nx) {
                    let n = (dz * ny + dy) * nx + dx;
                    if seed[n] == u32::MAX {
                        seed[n] = s;
                    }
                }
            }
        }
    }
    seed
}

/// Points besides the nearest that a grid search keeps for the next ones ([`Known`]).
const KEPT: usize = 4;

/// What the last search for one source point proved, kept between ICP iterations.
#[derive(Clone, Copy, Debug)]
pub struct Known {
    /// The query position of that search.
    q: [f32; 3],
    /// Its nearest target point (`u32::MAX`: no search yet).
    nearest: u32,
    /// The next nearest after it, when a grid search found them (`u32::MAX` marks the end): a
    /// query a few millimetres off the surface has several points at almost its nearest's
    /// distance, so a proof about the nearest alone fails at its first move, while one about
    /// these together lasts (the next search evaluates them all).
    kept: [u32; KEPT],
    /// A lower bound on the distance from `q` to every target point other than `nearest` and
    /// `kept`.
    rest: f32,
}

impl Known {
    /// Nothing known yet: the first search walks from a grid seed.
    pub const NOTHING: Known = Known {
        q: [0.0; 3],
        nearest: u32::MAX,
        kept: [u32::MAX; KEPT],
        rest: f32::NEG_INFINITY,
    };
}

/// A search radius that holds the `K + 1` nearest of most points (the 90th percentile of
/// their distance over a few hundred evenly spread points, KD-tree, with a quarter more) and
/// the median of that distance (the median reach). Both 0 when there are too few points.
fn knn_radius(points: &[[f32; 3]], tree: &KdTree3) -> (f32, f32) {
    if points.len() <= K + 1 {
        return (0.0, 0.0);
    }
    let step = (points.len() / 256).max(1);
    let mut far: Vec<f32> = (0..points.len())
        .into_par_iter()
        .step_by(step)
        .filter_map(|i| tree.knn(&points[i], K + 1).last().map(|r| r.1.sqrt()))
        .collect();
    if far.is_empty() {
        return (0.0, 0.0);
    }
    let mid = far.len() / 2;
    let median = *far.select_nth_unstable_by(mid, f32::total_cmp).1;
    let k = (far.len() * 9 / 10).min(far.len() - 1);
    (
        1.25 * *far.select_nth_unstable_by(k, f32::total_cmp).1,
        median,
    )
}

fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

impl NeighbourGraph {
    /// Build over `points` with their KD-tree. The rows are found later, as walks reach them
    /// ([`Self::row`]).
    ///
    /// Built in full with kiddo's `nearest_n` for every point, this graph took 16-25 ms for
    /// the 12 000 points of the refinement bench's target on the 2-core machine, as long as
    /// two of its registrations; Open3D builds its KD-tree (2.5 ms) inside every registration,
    /// so that build decided the ratio for a registration from scratch. Now the build is the
    /// grid and the seeds (1.5-2.5 ms there) and the rows cost about 4 ms of the first
    /// registration.
    pub fn new(points: &[[f32; 3]], tree: &KdTree3) -> Self {
        let (radius, median_reach) = knn_radius(points, tree);
        // With no radius (fewer than K + 1 points) any positive edge does: the grid is tiny.
        let grid = VoxelIndex::new(points, if radius > 0.0 { radius } else { 1.0 });
        NeighbourGraph {
            rows: (0..points.len()).map(|_| OnceLock::new()).collect(),
            seeds: seeds(points, &grid),
            grid,
            radius,
            margin: 0.25 * median_reach,
        }
    }

    /// Where a first search for `q` starts its walk, if its cell has a seed.
    fn seed(&self, q: &[f32; 3]) -> Option<u32> {
        if self.seeds.is_empty() {
            return None;
        }
        let s = self.seeds[self.grid.cell_of(q)];
        (s != u32::MAX).then_some(s)
    }

    /// Point `i`'s row, found on first use: its `K + 1` nearest (itself among them) from a
    /// grid scan within `radius`, exact because every point within the radius is examined. A
    /// point with fewer there (about 4 % of a sampled surface's, at its edges) scans again
    /// with the radius doubled; one still short after that is a stray or a point of a sparse
    /// patch, up to tens of radii from the rest (1 % of the refinement bench's scene), and
    /// asks the KD-tree, whose cost does not grow with the distance as a grid scan's does
    /// (scanning out to those distances made all the rows of that scene take 16.5 ms, one
    /// thread, instead of 10.7).
    #[inline]
    fn row(&self, i: u32, points: &[[f32; 3]], tree: &KdTree3) -> &Row {
        self.rows[i as usize].get_or_init(|| {
            let p = &points[i as usize];
            let mut row = [i; K];
            let mut near = [(u32::MAX, 0.0f32); K + 1];
            let mut count = 0;
            // a radius exists only for more than K + 1 points ([`knn_radius`])
            if self.radius > 0.0 {
                for radius in [self.radius, 2.0 * self.radius] {
                    count = self.grid.nearest_n_within(p, radius, &mut near);
                    if count == K + 1 {
                        break;
                    }
                }
                if count < K + 1 {
                    let found = tree.knn(p, K + 1);
                    count = found.len();
                    for (slot, &(j, d2)) in near.iter_mut().zip(&found) {
                        *slot = (j as u32, d2);
                    }
                }
            }
            if count < K + 1 {
                return (row, 0.0);
            }
            // The nearest come in no order but for the first and the last; the reach is the
            // farthest of those taken.
            let (mut n, mut reach2) = (0, 0.0f32);
            for &(j, d2) in &near {
                if j != i && n < K {
                    row[n] = j;
                    n += 1;
                    reach2 = reach2.max(d2);
                }
            }
            (row, if n < K { 0.0 } else { reach2 })
        })
    }

    /// The nearest of `points` (the graph's target points, with their KD-tree `tree`) to `q`
    /// if it is within `max` (not squared), as (index, squared distance); `None` when no point
    /// is. `known` is this source point's state from the previous search, updated.
    #[inline]
    pub fn nearest_within(
        &self,
        points: &[[f32; 3]],
        tree: &KdTree3,
        q: &[f32; 3],
        max: f32,
        known: &mut Known,
    ) -> Option<(u32, f32)> {
        let max2 = max * max;
        if known.nearest == u32::MAX {
            if let Some(seed) = self.seed(q) {
                // Walk from the point that stands for the query's cell, as from a previous
                // neighbour whose proof no longer holds.
                known.nearest = seed;
                known.rest = f32::NEG_INFINITY;
                return self.nearest_within(points, tree, q, max, known);
            }
            // No point in the query's cell: the two nearest anywhere.
            let found = tree.knn(q, 2);
            let &(j, d2) = found.first()?;
            *known = Known {
                q: *q,
                nearest: j as u32,
                kept: [u32::MAX; KEPT],
                rest: found.get(1).map_or(f32::INFINITY, |r| r.1.sqrt()),
            };
            return (d2 <= max2).then_some((j as u32, d2));
        }
        // What the kept proof still says after the query moved: every point but the nearest
        // and the kept ones is at least `rest` away, so the nearest of those, if no farther,
        // is the nearest of all. The slack covers f32 rounding of the distances (a few ulps of
        // the coordinates).
        let slack = 8.0 * f32::EPSILON * (q[0].abs() + q[1].abs() + q[2].abs() + known.rest);
        let rest = known.rest - dist2(q, &known.q).sqrt() - slack;
        let (mut best, mut best2) = (known.nearest, dist2(q, &points[known.nearest as usize]));
        for &k in known.kept.iter().take_while(|&&k| k != u32::MAX) {
            let d2 = dist2(q, &points[k as usize]);
            if d2 < best2 {
                (best, best2) = (k, d2);
            }
        }
        if rest >= 0.0 && best2 <= rest * rest {
            return (best2 <= max2).then_some((best, best2));
        }
        if rest > max {
            // Every other point is beyond `rest`, and these are too.
            return None;
        }
        let bound2 = match self.nearest_from(points, tree, q, best) {
            Ok((j, d2, rest)) => {
                *known = Known {
                    q: *q,
                    nearest: j,
                    kept: [u32::MAX; KEPT],
                    rest,
                };
                return (d2 <= max2).then_some((j, d2));
            }
            Err((b, bound2)) => {
                known.nearest = b;
                bound2
            }
        };
        // The walk's best bounds the nearest; beyond `max` none would be accepted. A hair of
        // margin in case the search rounds that point's distance up, and `margin` for the proof.
        let radius = (bound2.sqrt() * (1.0 + 1e-5)).min(max) + self.margin;
        let mut near = [(u32::MAX, 0.0f32); KEPT + 2];
        let n = self.grid.nearest_n_within(q, radius, &mut near);
        known.q = *q;
        known.kept = [u32::MAX; KEPT];
        // Every point not found is beyond the radius; with all the slots filled, beyond the
        // last one found, which is not kept.
        known.rest = if n == KEPT + 2 {
            near[KEPT + 1].1.sqrt()
        } else {
            radius
        };
        if n == 0 {
            return None;
        }
        known.nearest = near[0].0;
        for (slot, r) in known.kept.iter_mut().zip(&near[1..n.min(KEPT + 1)]) {
            *slot = r.0;
        }
        let d2 = near[0].1;
        (d2 <= max2).then_some((near[0].0, d2))
    }

    /// The nearest of `points` (the graph's target points) to `q`, walking from `start`:
    /// `Ok((index, squared distance, rest))` when certified exact, where `rest` is a lower
    /// bound on the distance (not squared) to every other point; otherwise `Err` with the
    /// closest point the walk found, whose distance bounds the nearest neighbour's for the
    /// grid search.
    #[inline]
    fn nearest_from(
        &self,
        points: &[[f32; 3]],
        tree: &KdTree3,
        q: &[f32; 3],
        start: u32,
    ) -> Result<(u32, f32, f32), (u32, f32)> {
        let d2 = |j: u32| dist2(&points[j as usize], q);
        let mut best = start;
        let mut best_d2 = d2(start);
        // Each step strictly decreases the distance, so the walk ends; the cap only bounds the
        // work for a query that moved far, which the grid search answers faster.
        for _ in 0..8 {
            let mut next = best;
            // The nearest of the neighbours examined from `best` (all of them when the walk
            // ends here): with `best`'s reach, a bound on every other point's distance.
            let mut second_d2 = f32::INFINITY;
            let (neighbours, reach2) = self.row(best, points, tree);
            for &j in neighbours {
                let d = d2(j);
                second_d2 = second_d2.min(d);
                if d < best_d2 {
                    best_d2 = d;
                    next = j;
                }
            }
            if next == best {
                let reach2 = *reach2;
                return if 4.0 * best_d2 <= reach2 {
                    // A point outside `best`'s K nearest is at least its reach R from `best`,
                    // so at least R − d from the query.
                    let rest = second_d2.sqrt().min(reach2.sqrt() - best_d2.sqrt());
                    Ok((best, best_d2, rest))
                } else {
                    Err((best, best_d2))
                };
            }
            best = next;
        }
        Err((best, best_d2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A wavy surface sampled at 1.5 mm with jitter, its KD-tree and graph.
    fn wavy(rng: &mut impl Rng) -> (Vec<[f32; 3]>, KdTree3, NeighbourGraph) {
        let mut points = Vec::new();
        for i in 0..80 {
            for j in 0..80 {
                let (x, y) = (i as f32 * 0.0015, j as f32 * 0.0015);
                let jitter = rng.random_range(-0.0003f32..0.0003);
                points.push([x + jitter, y, 0.004 * (x * 40.0).sin() + jitter]);
            }
        }
        let tree = KdTree3::new(&points);
        let graph = NeighbourGraph::new(&points, &tree);
        (points, tree, graph)
    }

    #[test]
    fn certified_walks_agree_with_the_kd_tree_and_bound_every_other_point() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (points, tree, graph) = wavy(&mut rng);
        let (mut icp_like, mut icp_like_certified, mut refused) = (0, 0, 0);
        for n in 0..5000 {
            let p = points[rng.random_range(0..points.len())];
            let near = n % 2 == 0;
            let off = if near { 0.0005 } else { 0.02 };
            let q = [
                p[0] + rng.random_range(-off..off),
                p[1] + rng.random_range(-off..off),
                p[2] + rng.random_range(-off..off),
            ];
            let random_start = n % 3 == 0;
            icp_like += usize::from(near && !random_start);
            let start = if random_start {
                rng.random_range(0..points.len()) as u32
            } else {
                tree.nearest(&p).unwrap().0 as u32
            };
            let (_, exact_d2) = tree.nearest(&q).unwrap();
            match graph.nearest_from(&points, &tree, &q, start) {
                Ok((j, d2, rest)) => {
                    icp_like_certified += usize::from(near && !random_start);
                    assert_eq!(
                        d2, exact_d2,
                        "query {n}: walk found {j} at {d2}, tree {exact_d2}"
                    );
                    if n % 10 == 0 {
                        let closest_other = (0..points.len())
                            .filter(|&k| k != j as usize)
                            .map(|k| dist2(&points[k], &q).sqrt())
                            .fold(f32::INFINITY, f32::min);
                        assert!(
                            rest <= closest_other,
                            "query {n}: rest {rest} > {closest_other}"
                        );
                    }
                }
                Err((_, bound)) => {
                    refused += 1;
                    assert!(bound >= exact_d2);
                }
            }
        }
        // Queries within half a spacing of the surface, started from the neighbour of a point
        // close by, are the ICP case: nearly all must be certified.
        assert!(
            icp_like_certified * 100 >= icp_like * 95,
            "certified {icp_like_certified} of {icp_like} ICP-like queries"
        );
        assert!(refused > 0, "far queries must sometimes go to the tree");
    }

    #[test]
    fn every_row_holds_the_exact_nearest_strays_and_edges_included() {
        // A surface with strays a few centimetres off it (as a capture's flying pixels are):
        // a stray's row comes from the KD-tree, an edge point's from a wider scan, the rest
        // from one scan; each must hold the point's K nearest others and their farthest.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut points, _, _) = wavy(&mut rng);
        for k in 0..20 {
            let far = 0.02 + 0.004 * k as f32;
            points.push([
                rng.random_range(0.0..0.12),
                rng.random_range(0.0..0.12),
                far,
            ]);
        }
        let tree = KdTree3::new(&points);
        let graph = NeighbourGraph::new(&points, &tree);
        for i in 0..points.len() {
            let (row, reach2) = graph.row(i as u32, &points, &tree);
            let mut exact: Vec<f32> = (0..points.len())
                .filter(|&j| j != i)
                .map(|j| dist2(&points[i], &points[j]))
                .collect();
            exact.sort_by(f32::total_cmp);
            let mut got: Vec<f32> = row
                .iter()
                .map(|&j| dist2(&points[i], &points[j as usize]))
                .collect();
            got.sort_by(f32::total_cmp);
            assert!(
                row.iter().all(|&j| j as usize != i),
                "point {i} is its own neighbour"
            );
            assert_eq!(got, exact[..K], "point {i}");
            assert_eq!(*reach2, exact[K - 1], "point {i}");
        }
    }

    #[test]
    fn a_target_too_small_for_the_graph_is_still_searched() {
        // Fewer than K + 1 points: no walk is ever certified, every search goes to the grid.
        let points: Vec<[f32; 3]> = (0..5).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        let tree = KdTree3::new(&points);
        let graph = NeighbourGraph::new(&points, &tree);
        let mut known = Known::NOTHING;
        for step in 0..30 {
            let q = [step as f32 * 0.0015, 0.002, 0.0];
            let got = graph.nearest_within(&points, &tree, &q, 0.02, &mut known);
            let (_, d2) = tree.nearest(&q).unwrap();
            // Distances, not indices: some queries are halfway between two points.
            assert_eq!(got.map(|r| r.1), Some(d2), "step {step}");
        }
    }

    #[test]
    fn searches_kept_between_moves_give_the_kd_trees_answer() {
        // Queries that drift as ICP's source points do (small steps, now and then a jump),
        // some near the surface, some off it, some beyond the maximum distance: every answer
        // must be the exact nearest within `max` or `None` exactly when there is none.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (points, tree, graph) = wavy(&mut rng);
        let max = 0.006f32;
        let (mut kept, mut total, mut none) = (0usize, 0usize, 0usize);
        for track in 0..300 {
            let p = points[rng.random_range(0..points.len())];
            let height = [0.0003f32, 0.003, 0.0065, 0.02][track % 4];
            let mut q = [p[0], p[1], p[2] + height];
            let mut known = Known::NOTHING;
            for step in 0..40 {
                let s = if step % 13 == 12 { 0.003 } else { 0.00002 };
                for v in &mut q {
                    *v += rng.random_range(-s..s);
                }
                let before = known;
                let got = graph.nearest_within(&points, &tree, &q, max, &mut known);
                total += 1;
                kept += usize::from(before.nearest != u32::MAX && before.q == known.q);
                let (j, d2) = tree.nearest(&q).unwrap();
                if d2 <= max * max {
                    let (gj, gd2) = got.unwrap_or_else(|| {
                        panic!("track {track} step {step}: none, tree {j} at {}", d2.sqrt())
                    });
                    assert_eq!(gd2, d2, "track {track} step {step}: {gj} vs {j}");
                } else {
                    none += 1;
                    assert!(
                        got.is_none(),
                        "track {track} step {step}: {got:?} beyond max"
                    );
                }
            }
        }
        assert!(none > 0);
        // Most small moves are answered by the kept proof, without a walk or a tree search.
        assert!(kept * 2 >= total, "kept proof used {kept} of {total} times");
    }
}
