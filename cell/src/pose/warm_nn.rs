//! Exact nearest neighbours for ICP, started from each point's neighbour of the previous
//! iteration.
//!
//! Between ICP iterations a source point moves by a fraction of the sample spacing, so its new
//! nearest target point is its old one or close to it. A KD-tree query starts from the root
//! every time and cannot use that (kiddo has no query seeded with a known neighbour); this
//! graph of each target point's `K` nearest neighbours can. From the previous neighbour the
//! search walks to whichever graph neighbour is closer to the query until none is, then
//! *certifies* the result: if the best point `b` is at distance `d` from the query and `b`'s
//! K-th neighbour is at distance `R ≥ 2d`, the ball of radius `d` around the query lies inside
//! the ball of radius `R` around `b`, whose points were all examined, so `b` is the exact
//! nearest neighbour. A walk that cannot be certified returns `None` and the caller asks the
//! KD-tree, so the answer is always the exact nearest neighbour (ties aside).

use super::kdtree::KdTree3;
use rayon::prelude::*;

/// Neighbours per target point: enough that on a surface sampled at spacing s the certified
/// radius R/2 (≈ 1.1 s) covers the source points that lie on the surface.
const K: usize = 12;

/// Each target point's `K` nearest other points and the squared distance to the farthest.
pub struct NeighbourGraph {
    neighbours: Vec<[u32; K]>,
    reach2: Vec<f32>,
}

impl NeighbourGraph {
    /// Build over `points` with their KD-tree (in parallel). Points with fewer than `K` others
    /// get reach 0, so that a walk ending there is never certified.
    pub fn new(points: &[[f32; 3]], tree: &KdTree3) -> Self {
        let rows: Vec<([u32; K], f32)> = points
            .par_iter()
            .enumerate()
            .with_min_len(256)
            .map(|(i, p)| {
                let mut row = [i as u32; K];
                let mut reach2 = 0.0;
                let found = tree.knn(p, K + 1);
                if found.len() == K + 1 {
                    let mut n = 0;
                    for &(j, d2) in &found {
                        if j != i && n < K {
                            row[n] = j as u32;
                            n += 1;
                            reach2 = d2;
                        }
                    }
                    if n < K {
                        reach2 = 0.0;
                    }
                }
                (row, reach2)
            })
            .collect();
        let (neighbours, reach2) = rows.into_iter().unzip();
        NeighbourGraph { neighbours, reach2 }
    }

    /// The nearest of `points` (the graph's target points) to `q`, walking from `start`:
    /// `Ok((index, squared distance))` when certified exact; otherwise `Err` with the closest
    /// point the walk found, whose distance bounds the nearest neighbour's for the KD-tree.
    #[inline]
    pub fn nearest_from(
        &self,
        points: &[[f32; 3]],
        q: &[f32; 3],
        start: u32,
    ) -> Result<(u32, f32), (u32, f32)> {
        let d2 = |j: u32| {
            let p = &points[j as usize];
            let (x, y, z) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
            x * x + y * y + z * z
        };
        let mut best = start;
        let mut best_d2 = d2(start);
        // Each step strictly decreases the distance, so the walk ends; the cap only bounds the
        // work for a query that moved far, which the KD-tree answers faster.
        for _ in 0..8 {
            let mut next = best;
            for &j in &self.neighbours[best as usize] {
                let d = d2(j);
                if d < best_d2 {
                    best_d2 = d;
                    next = j;
                }
            }
            if next == best {
                return if 4.0 * best_d2 <= self.reach2[best as usize] {
                    Ok((best, best_d2))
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

    #[test]
    fn certified_walks_agree_with_the_kd_tree_and_uncertified_ones_are_refused() {
        // A wavy sampled surface and queries near it, started from a random or a nearby point.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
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
            match graph.nearest_from(&points, &q, start) {
                Ok((j, d2)) => {
                    icp_like_certified += usize::from(near && !random_start);
                    assert_eq!(
                        d2, exact_d2,
                        "query {n}: walk found {j} at {d2}, tree {exact_d2}"
                    );
                }
                Err((_, bound)) => {
                    refused += 1;
                    assert!(bound >= exact_d2);
                    let (_, d2) = tree.nearest_within(&q, bound).unwrap();
                    assert_eq!(d2, exact_d2, "query {n}: bounded search");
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
}
