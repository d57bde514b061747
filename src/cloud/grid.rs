//! A uniform cell grid for fixed-radius neighbour queries: the index behind the radius
//! outlier filter and DBSCAN.
//!
//! Why not a k-d tree (kiddo, or the nanoflann tree Open3D uses): both filters ask one
//! question, "which points lie within r of this one", with the same r for every point. With
//! cells at least r wide, the answer lies in the 27 cells around the query point, and since
//! x is the fastest-varying cell index, those are 9 contiguous runs of a cell-sorted array.
//! Building is a counting sort, O(n), into buffers that are kept between calls, so a warm
//! grid allocates nothing; a tree would allocate per query (kiddo's `within`) or per build.
//!
//! Distances are compared in f64 as `dx*dx + dy*dy + dz*dz < r*r` (strictly less), the
//! arithmetic Open3D does on its double-precision copy of the same f32 coordinates, so a
//! point on the boundary is decided the same way.

use super::Point;

/// Most cells the grid allocates per point before it widens its cells (a sparse cloud in a
/// large box would otherwise need a huge mostly empty grid).
const CELLS_PER_POINT: usize = 8;

/// The grid, with its buffers.
#[derive(Debug, Default, Clone)]
pub struct CellGrid {
    origin: [f32; 3],
    inv_cell: f32,
    dims: [usize; 3],
    r2: f64,
    /// `starts[c]..starts[c + 1]` indexes `order` / `sorted` for cell `c`.
    starts: Vec<u32>,
    /// Input index of each point, in cell order.
    order: Vec<u32>,
    /// The points in cell order (so neighbour scans read memory in sequence).
    sorted: Vec<Point>,
    /// Cell coordinates of each input point.
    coords: Vec<[u32; 3]>,
    /// Position of each input point in `sorted`.
    slot: Vec<u32>,
}

impl CellGrid {
    /// An empty grid.
    pub fn new() -> Self {
        Self::default()
    }

    /// Indexes `points` (all finite) for queries of radius `radius` metres (> 0).
    pub fn build(&mut self, points: &[Point], radius: f64) {
        self.r2 = radius * radius;
        self.starts.clear();
        self.order.clear();
        self.sorted.clear();
        self.coords.clear();
        self.slot.clear();
        if points.is_empty() {
            self.dims = [0; 3];
            self.starts.push(0);
            return;
        }
        let mut lo = points[0];
        let mut hi = points[0];
        for p in points {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        // Cells a hair wider than r, so f32 rounding of the cell index can never put a
        // neighbour two cells away. In f64, and at least the smallest normal f32, so that
        // any finite cloud and radius give a finite cell count (a radius of 1e-46 m or
        // points 1e20 m apart make the cells coarser, never overflow).
        let mut cell = f64::from(((radius as f32) * 1.0001).max(f32::MIN_POSITIVE));
        let max_cells = points.len().saturating_mul(CELLS_PER_POINT).max(4096);
        let dims = loop {
            let d = [0, 1, 2].map(|a| {
                let n = (f64::from(hi[a]) - f64::from(lo[a])) / cell;
                (n as usize).saturating_add(1)
            });
            if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= max_cells {
                break d;
            }
            cell *= 1.5;
        };
        self.origin = lo;
        self.inv_cell = 1.0 / cell as f32;
        self.dims = dims;
        let cells = dims[0] * dims[1] * dims[2];
        self.starts.resize(cells + 1, 0);
        for p in points {
            let c = self.coords_of(p);
            self.coords.push(c);
            let f = self.flat(c);
            self.starts[f + 1] += 1;
        }
        for c in 0..cells {
            self.starts[c + 1] += self.starts[c];
        }
        self.order.resize(points.len(), 0);
        self.sorted.resize(points.len(), [0.0; 3]);
        self.slot.resize(points.len(), 0);
        // Fill each cell from its start, in input order; `starts[c]` is moved to the end
        // of cell c meanwhile and shifted back after.
        for (i, p) in points.iter().enumerate() {
            let c = self.flat(self.coords[i]);
            let slot = self.starts[c] as usize;
            self.order[slot] = i as u32;
            self.sorted[slot] = *p;
            self.slot[i] = slot as u32;
            self.starts[c] += 1;
        }
        for c in (1..=cells).rev() {
            self.starts[c] = self.starts[c - 1];
        }
        self.starts[0] = 0;
    }

    #[inline]
    fn coords_of(&self, p: &Point) -> [u32; 3] {
        [0, 1, 2].map(|a| {
            let c = ((p[a] - self.origin[a]) * self.inv_cell) as usize;
            c.min(self.dims[a] - 1) as u32
        })
    }

    #[inline]
    fn flat(&self, c: [u32; 3]) -> usize {
        (c[2] as usize * self.dims[1] + c[1] as usize) * self.dims[0] + c[0] as usize
    }

    /// Calls `f` with the input index of every point strictly within the radius of point
    /// `i` (itself included) until `f` returns false. Returns false if stopped early.
    #[inline]
    pub fn for_each_neighbor(&self, i: usize, mut f: impl FnMut(u32) -> bool) -> bool {
        self.for_each_neighbor_where(i, &mut (), |_, _| true, |_, n| f(n))
    }

    /// As [`CellGrid::for_each_neighbor`], but only for points that pass `wanted`, which is
    /// asked first (cheaper than the distance when most points are not wanted); both
    /// closures see `state`.
    #[inline]
    pub fn for_each_neighbor_where<S: ?Sized>(
        &self,
        i: usize,
        state: &mut S,
        wanted: impl Fn(&S, u32) -> bool,
        mut f: impl FnMut(&mut S, u32) -> bool,
    ) -> bool {
        let c = self.coords[i];
        let q = self.sorted[self.slot[i] as usize];
        let [nx, ny, nz] = self.dims;
        let x0 = c[0].saturating_sub(1) as usize;
        let x1 = (c[0] as usize + 1).min(nx - 1);
        for z in c[2].saturating_sub(1) as usize..=(c[2] as usize + 1).min(nz - 1) {
            for y in c[1].saturating_sub(1) as usize..=(c[1] as usize + 1).min(ny - 1) {
                let row = (z * ny + y) * nx;
                let (s, e) = (
                    self.starts[row + x0] as usize,
                    self.starts[row + x1 + 1] as usize,
                );
                for k in s..e {
                    let n = self.order[k];
                    if !wanted(state, n) {
                        continue;
                    }
                    let p = &self.sorted[k];
                    let d = [
                        f64::from(p[0]) - f64::from(q[0]),
                        f64::from(p[1]) - f64::from(q[1]),
                        f64::from(p[2]) - f64::from(q[2]),
                    ];
                    if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < self.r2 && !f(state, n) {
                        return false;
                    }
                }
            }
        }
        true
    }

    /// Calls `f` with the input index and coordinates of every point in the cells up to
    /// `reach` cells away on each axis from point `i`'s (the 27 cells around it at reach 1)
    /// that comes after it in the grid's cell order: a superset of its later neighbours
    /// within `reach` cells' width, for callers with their own distance test. Asked for every
    /// point, each pair of points in such cells is proposed exactly once (half the work of a
    /// symmetric graph built from both ends). A grid built for radius r / `reach` proposes
    /// the neighbours within r from a smaller box: (2 reach + 1)^3 cells of r / reach, 58 %
    /// of the 27 cells' volume at reach 2.
    #[inline]
    pub fn for_each_later_candidate_within(
        &self,
        i: usize,
        reach: u32,
        mut f: impl FnMut(u32, &Point),
    ) {
        let first = self.slot[i] as usize + 1;
        let c = self.coords[i];
        let [nx, ny, nz] = self.dims;
        let x0 = c[0].saturating_sub(reach) as usize;
        let x1 = (c[0] as usize + reach as usize).min(nx - 1);
        let (y0, y1) = (
            c[1].saturating_sub(reach) as usize,
            (c[1] as usize + reach as usize).min(ny - 1),
        );
        for z in c[2].saturating_sub(reach) as usize..=(c[2] as usize + reach as usize).min(nz - 1)
        {
            for y in y0..=y1 {
                let row = (z * ny + y) * nx;
                let (s, e) = (
                    (self.starts[row + x0] as usize).max(first),
                    self.starts[row + x1 + 1] as usize,
                );
                for (&n, p) in self.order[s.min(e)..e]
                    .iter()
                    .zip(&self.sorted[s.min(e)..e])
                {
                    f(n, p);
                }
            }
        }
    }

    /// Number of points strictly within the radius of point `i` (itself included), counted
    /// up to `limit` (the count stops there: a filter only needs to know it is reached).
    #[inline]
    pub fn count_within(&self, i: usize, limit: usize) -> usize {
        let mut n = 0;
        self.for_each_neighbor(i, |_| {
            n += 1;
            n < limit
        });
        n
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// `n` points uniform in a 20 mm cube, from `seed`.
    fn cube_cloud(seed: u64, n: usize) -> Vec<Point> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.random_range(-0.01f32..0.01)))
            .collect()
    }

    /// The pairs `for_each_later_candidate_within(.., reach, ..)` proposes over every point,
    /// checked to be proposed once each, with the coordinates of the proposed point.
    fn proposed_pairs(
        grid: &CellGrid,
        points: &[Point],
        reach: u32,
    ) -> std::collections::BTreeSet<(usize, usize)> {
        let mut pairs = std::collections::BTreeSet::new();
        for i in 0..points.len() {
            grid.for_each_later_candidate_within(i, reach, |j, q| {
                assert_eq!(*q, points[j as usize]);
                let key = (i.min(j as usize), i.max(j as usize));
                assert!(i != j as usize && pairs.insert(key), "pair {key:?} twice");
            });
        }
        pairs
    }

    #[test]
    fn later_candidates_within_two_half_cells_propose_each_pair_within_r_once() {
        let points = cube_cloud(6, 800);
        let r = 0.004f32;
        let mut grid = CellGrid::new();
        grid.build(&points, f64::from(r) / 2.0);
        let pairs = proposed_pairs(&grid, &points, 2);
        let mut within = 0;
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                if crate::cloud::dist2(&points[i], &points[j]) <= r * r {
                    within += 1;
                    assert!(pairs.contains(&(i, j)), "{i}-{j} missed");
                }
            }
        }
        assert!(within > 1000, "{within} pairs within r: too sparse to test");
    }

    #[test]
    fn later_candidates_propose_each_neighbour_pair_once() {
        let points = cube_cloud(5, 600);
        let r = 0.003;
        let mut grid = CellGrid::new();
        grid.build(&points, r);
        let pairs = proposed_pairs(&grid, &points, 1);
        for i in 0..points.len() {
            grid.for_each_neighbor(i, |j| {
                let j = j as usize;
                assert!(
                    i == j || pairs.contains(&(i.min(j), i.max(j))),
                    "{i}-{j} missed"
                );
                true
            });
        }
    }

    #[test]
    fn neighbours_equal_a_brute_force_search() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let points: Vec<Point> = (0..1500)
            .map(|_| {
                [
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                    rng.random_range(0.3..0.33),
                ]
            })
            .collect();
        let mut grid = CellGrid::new();
        for radius in [0.001, 0.0025, 0.01] {
            grid.build(&points, radius);
            for i in (0..points.len()).step_by(7) {
                let mut got = Vec::new();
                grid.for_each_neighbor(i, |j| {
                    got.push(j);
                    true
                });
                got.sort();
                let want: Vec<u32> = (0..points.len() as u32)
                    .filter(|&j| {
                        let (a, b) = (&points[i], &points[j as usize]);
                        let d: f64 = (0..3)
                            .map(|k| (f64::from(a[k]) - f64::from(b[k])).powi(2))
                            .sum();
                        d < radius * radius
                    })
                    .collect();
                assert_eq!(got, want, "radius {radius}, point {i}");
                assert_eq!(grid.count_within(i, usize::MAX), want.len());
            }
        }
    }

    #[test]
    fn a_sparse_cloud_in_a_huge_box_gets_wider_cells() {
        let points = vec![
            [0.0, 0.0, 0.0],
            [1000.0, 1000.0, 1000.0],
            [0.0005, 0.0, 0.0],
        ];
        let mut grid = CellGrid::new();
        grid.build(&points, 0.001);
        assert!(grid.starts.len() <= 4097);
        assert_eq!(grid.count_within(0, usize::MAX), 2);
        assert_eq!(grid.count_within(1, usize::MAX), 1);
    }

    /// Points 1e20 m apart, a radius below f32's range, and both: a grid, not a panic or a
    /// hang.
    #[test]
    fn extreme_extents_and_radii_give_a_grid() {
        let far = vec![[0.0, 0.0, 0.0], [1e20, -1e20, 1e20], [1e-4, 0.0, 0.0]];
        let mut grid = CellGrid::new();
        for (points, radius) in [(&far, 0.002), (&far, 1e-46), (&far, 1e300)] {
            grid.build(points, radius);
            assert!(grid.starts.len() <= 4097, "radius {radius}");
            let near = grid.count_within(0, usize::MAX);
            assert!((1..=3).contains(&near), "radius {radius}: {near}");
        }
        grid.build(&far, 0.002);
        assert_eq!(grid.count_within(0, usize::MAX), 2);
        assert_eq!(grid.count_within(1, usize::MAX), 1);
    }
}
