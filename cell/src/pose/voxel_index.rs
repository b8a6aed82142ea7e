//! A uniform grid over a point set, for the nearest points within a small radius.
//!
//! Written here rather than taken from a crate because of one measured case: the ICP searches
//! that the neighbour graph cannot answer ([`super::warm_nn`]) ask for the few nearest scene
//! points within about a centimetre of a query a few millimetres off a sampled surface. kiddo's
//! bounded query took 1.3-1.6 µs for that on the 2-core machine (and nabo 1.0-1.3 µs, tried),
//! because the ball crosses several of its 32-point leaves. Here the points are stored in cell
//! order, so the ball's cells along each grid row are one contiguous run of points and the
//! search is a few short linear scans. Every point within the radius lies in a cell the
//! radius's box overlaps, and all of those are scanned, so the answer is exact. The neighbour
//! graph's build takes each target point's 13 nearest from the same scan, for the same reason
//! (kiddo's `nearest_n` made that build as long as two registrations).

/// Points binned into cubic cells of edge `cell`, stored cell by cell.
pub struct VoxelIndex {
    origin: [f32; 3],
    cell: f32,
    dims: [usize; 3],
    /// Start of each cell's run in `points`/`index` (one more entry than cells).
    start: Vec<u32>,
    /// The points, in cell order, and each one's index in the caller's slice.
    points: Vec<[f32; 3]>,
    index: Vec<u32>,
}

/// A point found: its index in the caller's slice and its squared distance to the query.
pub type Found = (u32, f32);

/// At most this many cells (4 bytes each), whatever the extent of the points: a larger extent
/// gets larger cells.
const MAX_CELLS: f32 = 2.0e6;

impl VoxelIndex {
    /// Bin `points` (all finite) in cells of edge at least `cell` (m). An empty slice or a
    /// non-positive edge gives an index that finds nothing.
    pub fn new(points: &[[f32; 3]], cell: f32) -> Self {
        let mut grid = VoxelIndex {
            origin: [0.0; 3],
            cell: 1.0,
            dims: [0; 3],
            start: vec![0],
            points: Vec::new(),
            index: Vec::new(),
        };
        if points.is_empty() || cell.is_nan() || cell <= 0.0 {
            return grid;
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in points {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let volume = (0..3).map(|a| (hi[a] - lo[a]).max(cell)).product::<f32>();
        let cell = cell.max((volume / MAX_CELLS).cbrt());
        grid.origin = lo;
        grid.cell = cell;
        grid.dims = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / cell) as usize + 1);
        let cells = grid.cell_count();
        // Counting sort by cell.
        let of: Vec<usize> = points.iter().map(|p| grid.cell_of(p)).collect();
        let mut start = vec![0u32; cells + 1];
        for &c in &of {
            start[c + 1] += 1;
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let mut next = start.clone();
        grid.points = vec![[0.0; 3]; points.len()];
        grid.index = vec![0; points.len()];
        for (i, (p, &c)) in points.iter().zip(&of).enumerate() {
            let k = next[c] as usize;
            next[c] += 1;
            grid.points[k] = *p;
            grid.index[k] = i as u32;
        }
        grid.start = start;
        grid
    }

    pub fn cell_count(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The cell holding `q`, clamped to the grid (a point outside it gets the nearest cell).
    pub fn cell_of(&self, q: &[f32; 3]) -> usize {
        let k = [0, 1, 2].map(|a| {
            let x = ((q[a] - self.origin[a]) / self.cell).max(0.0) as usize;
            x.min(self.dims[a].saturating_sub(1))
        });
        (k[2] * self.dims[1] + k[1]) * self.dims[0] + k[0]
    }

    /// The centre of cell `c`.
    pub fn centre(&self, c: usize) -> [f32; 3] {
        let k = [
            c % self.dims[0],
            (c / self.dims[0]) % self.dims[1],
            c / (self.dims[0] * self.dims[1]),
        ];
        [0, 1, 2].map(|a| self.origin[a] + (k[a] as f32 + 0.5) * self.cell)
    }

    /// The cells that hold at least one point, in cell order.
    pub fn full_cells(&self) -> impl Iterator<Item = usize> + '_ {
        self.start
            .windows(2)
            .enumerate()
            .filter(|(_, w)| w[0] < w[1])
            .map(|(c, _)| c)
    }

    /// Indices of the points in cell `c`.
    pub fn cell_points(&self, c: usize) -> &[u32] {
        &self.index[self.start[c] as usize..self.start[c + 1] as usize]
    }

    /// Calls `visit(index, squared distance)` for every point in the cells that the box of
    /// half-width `radius` about `q` overlaps: a superset of the points within `radius`.
    #[inline]
    fn scan(&self, q: &[f32; 3], radius: f32, mut visit: impl FnMut(u32, f32)) {
        if self.points.is_empty() {
            return;
        }
        // A thousandth of a cell of padding, so that rounding in the cell arithmetic never
        // leaves out a cell the ball touches.
        let range = |a: usize| -> Option<(usize, usize)> {
            let lo = ((q[a] - radius - self.origin[a]) / self.cell - 1e-3).floor();
            let hi = ((q[a] + radius - self.origin[a]) / self.cell + 1e-3).floor();
            let top = (self.dims[a] - 1) as f32;
            if hi < 0.0 || lo > top || lo.is_nan() || hi.is_nan() {
                return None;
            }
            Some((lo.max(0.0) as usize, hi.min(top) as usize))
        };
        let (Some((x0, x1)), Some((y0, y1)), Some((z0, z1))) = (range(0), range(1), range(2))
        else {
            return;
        };
        for z in z0..=z1 {
            for y in y0..=y1 {
                let row = (z * self.dims[1] + y) * self.dims[0];
                let (a, b) = (
                    self.start[row + x0] as usize,
                    self.start[row + x1 + 1] as usize,
                );
                for (k, p) in self.points[a..b].iter().enumerate() {
                    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                    visit(self.index[a + k], dx * dx + dy * dy + dz * dz);
                }
            }
        }
    }

    /// The `N` nearest points within `radius` (not squared) of `q`, written to the front of
    /// `out`: the nearest first, the farthest of them last, the others in no order (what the
    /// neighbour graph needs: a row's members and its reach; a search's nearest, the points
    /// kept with it and the bound past them). Returns how many were found (at most `N`).
    /// Among equally distant points the choice is arbitrary.
    ///
    /// The scan visits the cells in grid order, not by distance, so about a third of what it
    /// sees lies within the radius, in no order. Kept in sorted order as they came (an
    /// insertion per point), those points cost a mispredicted branch and a shift each: that
    /// was most of the neighbour graph's row searches. Here every point seen is written to a
    /// buffer and kept (the count advances) only when within the bound, with no branch; when
    /// the buffer fills, its `N` nearest are selected and the bound tightens to the farthest
    /// of them; at the end the `N` nearest are selected and the two ends placed, with no sort
    /// (sorting them took about a third of the selection's time again).
    pub fn nearest_n_within<const N: usize>(
        &self,
        q: &[f32; 3],
        radius: f32,
        out: &mut [Found; N],
    ) -> usize {
        const {
            assert!(
                N < SELECT_BUFFER,
                "more nearest asked than the buffer holds"
            )
        };
        if N == 0 {
            return 0;
        }
        let by_distance = |a: &Found, b: &Found| a.1.total_cmp(&b.1);
        let mut buf = [(0u32, 0.0f32); SELECT_BUFFER];
        let mut len = 0;
        let mut bound2 = radius * radius;
        self.scan(q, radius, |i, d2| {
            buf[len] = (i, d2);
            len += usize::from(d2 <= bound2);
            if len == SELECT_BUFFER {
                buf.select_nth_unstable_by(N - 1, by_distance);
                len = N;
                bound2 = buf[N - 1].1;
            }
        });
        let found = &mut buf[..len];
        if len > N {
            found.select_nth_unstable_by(N - 1, by_distance);
        }
        let n = len.min(N);
        let found = &mut found[..n];
        // After a selection the farthest is already last; the nearest comes to the front.
        let mut swap_to = |k: usize, pick: fn(f32, f32) -> bool, range: std::ops::Range<usize>| {
            let mut at = k;
            for j in range {
                if pick(found[j].1, found[at].1) {
                    at = j;
                }
            }
            found.swap(k, at);
        };
        if n > 1 {
            swap_to(n - 1, |a, b| a > b, 0..n - 1);
            swap_to(0, |a, b| a < b, 1..n - 1);
        }
        out[..n].copy_from_slice(found);
        n
    }
}

/// Points within the bound that [`VoxelIndex::nearest_n_within`] holds before it selects:
/// more than a neighbour-graph row's scan usually finds (a few tens), so that it selects once.
const SELECT_BUFFER: usize = 96;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The distances found, sorted, after checking that the nearest is first and the
    /// farthest last.
    fn sorted_ends(found: &[Found]) -> Vec<f32> {
        let mut d2: Vec<f32> = found.iter().map(|r| r.1).collect();
        if let (Some(&first), Some(&last)) = (d2.first(), d2.last()) {
            assert!(d2.iter().all(|&d| first <= d && d <= last), "{d2:?}");
        }
        d2.sort_by(f32::total_cmp);
        d2
    }

    #[test]
    fn the_nearest_within_a_radius_match_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // A jittered sampled surface, some stray points, and queries on, off and outside it.
        let mut points = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (i as f32 * 0.0015, j as f32 * 0.0015);
                points.push([
                    x,
                    y,
                    0.003 * (y * 50.0).cos() + rng.random_range(-3e-4..3e-4),
                ]);
            }
        }
        for _ in 0..50 {
            points.push([0.0, 0.0, 0.0].map(|_: f32| rng.random_range(-0.02f32..0.11)));
        }
        let grid = VoxelIndex::new(&points, 0.0066);
        for n in 0..3000 {
            let q = [0.0; 3].map(|_: f32| rng.random_range(-0.03f32..0.12));
            let radius = [0.002f32, 0.006, 0.011, 0.04][n % 4];
            let mut brute: Vec<(u32, f32)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let d2 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>();
                    (i as u32, d2)
                })
                .filter(|r| r.1 <= radius * radius)
                .collect();
            brute.sort_by(|a, b| a.1.total_cmp(&b.1));
            // As the walks' fallback asks: the nearest and the five after it. A 4 cm ball on
            // the surface holds ~2000 points, so the selection buffer fills many times.
            let mut out = [(u32::MAX, 0.0f32); 6];
            let found = grid.nearest_n_within(&q, radius, &mut out);
            let want: Vec<f32> = brute.iter().take(6).map(|r| r.1).collect();
            assert_eq!(sorted_ends(&out[..found]), want, "query {n}");
        }
        // The 13 nearest within a radius, against the same brute force.
        for n in 0..1000 {
            let q = [0.0; 3].map(|_: f32| rng.random_range(-0.03f32..0.12));
            let radius = [0.002f32, 0.006, 0.011][n % 3];
            let mut brute: Vec<f32> = points
                .iter()
                .map(|p| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>())
                .filter(|&d2| d2 <= radius * radius)
                .collect();
            brute.sort_by(f32::total_cmp);
            brute.truncate(13);
            let mut out = [(u32::MAX, 0.0f32); 13];
            let found = grid.nearest_n_within(&q, radius, &mut out);
            assert_eq!(sorted_ends(&out[..found]), brute, "query {n}");
            for r in &out[..found] {
                let p = points[r.0 as usize];
                let d2 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>();
                assert_eq!(d2, r.1, "query {n}: the index and the distance agree");
            }
        }
        // Every point is in exactly one cell.
        let total: usize = (0..grid.cell_count())
            .map(|c| grid.cell_points(c).len())
            .sum();
        assert_eq!(total, points.len());
        let mut out = [(u32::MAX, 0.0f32); 2];
        assert_eq!(
            VoxelIndex::new(&[], 0.01).nearest_n_within(&[0.0; 3], 1.0, &mut out),
            0
        );
    }
}
