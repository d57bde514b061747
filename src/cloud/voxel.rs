//! The paper's voxel filter (section 3.2.2) and the cap on the size of the cloud handed to
//! OPVSM.
//!
//! Grid: 2 mm x 2 mm x 1 mm by default (x, y, z of the camera frame; depth is finer because
//! the camera's depth resolution is). Each occupied cell keeps **the input point nearest to
//! the cell's centre**, not the centroid: OPVSM's vertices must stay real measured points.
//!
//! The grid is anchored half a cell below the cloud's minimum corner, so translating a cloud
//! translates the result, and depths quantised to the depth unit (1 mm on a D4xx, the z cell
//! by default) fall on cell centres rather than on cell boundaries, where the last bit of a
//! coordinate would decide the cell; output points are ordered by cell (x-major), so the result does not depend on the
//! order of the input points. Ties on the distance to the centre are broken by the
//! coordinates themselves, for the same reason.
//!
//! **The cap.** [`VoxelFilter::filter_capped`] guarantees at most `cap` output points: when
//! the base grid leaves more, every cell edge is grown by [`GROWTH`] and the filter re-run
//! (from the raw input, so the kept points are still nearest their cell's centre) until the
//! cloud fits. The grid actually used is reported, so the caller can log it.

use super::Point;

/// Factor applied to every cell edge per round while a cloud is over the cap.
pub const GROWTH: f32 = 1.25;
/// Rounds of growth before giving up on the grid and subsampling (never reached on clouds of
/// physical size: 1.25^40 is a 7500x larger cell).
const MAX_ROUNDS: usize = 40;

/// What one capped voxel pass did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelOutcome {
    /// Points given to the filter.
    pub points_in: usize,
    /// Points kept.
    pub points_out: usize,
    /// Cell edge lengths actually used, metres.
    pub cell: [f32; 3],
    /// How many times the grid was grown to meet the cap.
    pub growth_rounds: usize,
}

/// A voxel filter with reusable scratch buffers (no allocation per frame once warm).
#[derive(Debug, Default, Clone)]
pub struct VoxelFilter {
    /// The kept entry of each occupied cell, in the order the cells were first met.
    cells: Vec<Entry>,
    /// Open-addressing table from a cell's key to its place in `cells` ([`EMPTY`]: none).
    table: Vec<u32>,
}

/// A point's cell, then its distance to the cell's centre and its coordinates, as integers
/// ([`super::order_bits`]): the least entry of a cell in this field order is the point the
/// cell keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Entry {
    key: u64,
    d2: u32,
    coords: [u32; 3],
    index: u32,
}

/// An empty slot of [`VoxelFilter::table`].
const EMPTY: u32 = u32::MAX;

impl VoxelFilter {
    /// A filter with empty scratch buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Filters `points` on a grid of `cell` (metres) into `out` (cleared first).
    ///
    /// Non-finite points are skipped. `cell` must be positive and finite.
    pub fn filter(&mut self, points: &[Point], cell: [f32; 3], out: &mut Vec<Point>) {
        self.grid(points, cell);
        self.emit(points, out);
    }

    /// Fills `cells` with each occupied cell's kept entry; returns how many cells there are.
    /// One pass with a hash table: a cell's entry is replaced by a lesser one (nearer the
    /// centre, ties by the coordinates; the index decides only between equal points, which
    /// give the same output), so the result does not depend on the order of the points.
    fn grid(&mut self, points: &[Point], cell: [f32; 3]) -> usize {
        self.cells.clear();
        let Some(corner) = min_corner(points) else {
            return 0;
        };
        let min = [0, 1, 2].map(|a| corner[a] - 0.5 * cell[a]);
        // At most half full, so probes stay short.
        let size = (2 * points.len()).next_power_of_two().max(16);
        self.table.clear();
        self.table.resize(size, EMPTY);
        let mask = size - 1;
        let shift = 64 - size.trailing_zeros();
        for (i, p) in points.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                continue;
            }
            let mut k = [0u64; 3];
            let mut d2 = 0.0f32;
            for a in 0..3 {
                let rel = (p[a] - min[a]) / cell[a];
                let cell_index = super::floor(rel).max(0.0);
                // 21 bits per axis: two million cells an axis, far beyond any bud cloud; a
                // larger extent saturates into the last cell instead of wrapping.
                k[a] = (cell_index as u64).min((1 << 21) - 1);
                let centre = (cell_index + 0.5) * cell[a];
                let off = (p[a] - min[a]) - centre;
                d2 += off * off;
            }
            let e = Entry {
                key: (k[0] << 42) | (k[1] << 21) | k[2],
                d2: super::order_bits(d2),
                coords: super::point_order_bits(p),
                index: i as u32,
            };
            // Fibonacci hashing: the top bits of the key times 2^64 / golden ratio.
            let mut slot = (e.key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> shift) as usize;
            loop {
                match self.table[slot] {
                    EMPTY => {
                        self.table[slot] = self.cells.len() as u32;
                        self.cells.push(e);
                        break;
                    }
                    c => {
                        let kept = &mut self.cells[c as usize];
                        if kept.key == e.key {
                            if e < *kept {
                                *kept = e;
                            }
                            break;
                        }
                    }
                }
                slot = (slot + 1) & mask;
            }
        }
        self.cells.len()
    }

    /// The kept points of `cells` into `out`, ordered by cell (x-major).
    fn emit(&mut self, points: &[Point], out: &mut Vec<Point>) {
        self.cells.sort_unstable_by_key(|e| e.key);
        out.clear();
        out.extend(self.cells.iter().map(|e| points[e.index as usize]));
    }

    /// Filters on `cell`, growing the grid by [`GROWTH`] until at most `cap` points remain.
    ///
    /// `cap` must be at least 1. Non-finite points are skipped.
    pub fn filter_capped(
        &mut self,
        points: &[Point],
        cell: [f32; 3],
        cap: usize,
        out: &mut Vec<Point>,
    ) -> VoxelOutcome {
        let cap = cap.max(1);
        let mut size = cell;
        let mut rounds = 0;
        loop {
            // A grid over the cap is only counted.
            if self.grid(points, size) <= cap {
                self.emit(points, out);
                break;
            }
            if rounds == MAX_ROUNDS {
                self.emit(points, out);
                // Unreachable for physical clouds; keep the promise anyway with an even,
                // order-preserving subsample.
                let n = out.len();
                let kept: Vec<Point> = (0..cap).map(|i| out[i * n / cap]).collect();
                *out = kept;
                break;
            }
            size = size.map(|s| s * GROWTH);
            rounds += 1;
        }
        VoxelOutcome {
            points_in: points.len(),
            points_out: out.len(),
            cell: size,
            growth_rounds: rounds,
        }
    }
}

fn min_corner(points: &[Point]) -> Option<Point> {
    let mut min = [f32::INFINITY; 3];
    let mut any = false;
    for p in points.iter().filter(|p| p.iter().all(|c| c.is_finite())) {
        any = true;
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
        }
    }
    any.then_some(min)
}

/// The paper's grid: 2 mm x 2 mm x 1 mm.
pub const PAPER_CELL: [f32; 3] = [0.002, 0.002, 0.001];
/// The paper's cap on the cloud handed to OPVSM.
pub const PAPER_CAP: usize = 800;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_point_nearest_cell_centre() {
        // The minimum corner (0,0,0) is the centre of the first cell
        // [-1,1)x[-1,1)x[-0.5,0.5) mm, which holds three points.
        let pts = vec![
            [0.0009, 0.0009, 0.0004],
            [0.0, 0.0, 0.0],
            [0.0001, -0.0000, 0.0001],
            [0.0012, 0.0, 0.0], // next cell in x
        ];
        let mut f = VoxelFilter::new();
        let mut out = Vec::new();
        f.filter(&pts, PAPER_CELL, &mut out);
        assert_eq!(out, vec![[0.0, 0.0, 0.0], [0.0012, 0.0, 0.0]]);
    }

    /// The filter as a sort of every point by (cell, distance to the centre, coordinates),
    /// keeping each cell's first.
    fn by_sorting(points: &[Point], cell: [f32; 3]) -> Vec<Point> {
        let Some(corner) = min_corner(points) else {
            return Vec::new();
        };
        let min = [0, 1, 2].map(|a| corner[a] - 0.5 * cell[a]);
        let mut keyed: Vec<(u64, f32, Point)> = points
            .iter()
            .filter(|p| p.iter().all(|c| c.is_finite()))
            .map(|p| {
                let mut key = 0u64;
                let mut d2 = 0.0f32;
                for a in 0..3 {
                    let i = ((p[a] - min[a]) / cell[a]).floor().max(0.0);
                    key = (key << 21) | (i as u64).min((1 << 21) - 1);
                    let off = (p[a] - min[a]) - (i + 0.5) * cell[a];
                    d2 += off * off;
                }
                (key, d2, *p)
            })
            .collect();
        keyed.sort_by(|a, b| {
            a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then_with(|| {
                (0..3)
                    .map(|i| a.2[i].total_cmp(&b.2[i]))
                    .fold(std::cmp::Ordering::Equal, std::cmp::Ordering::then)
            })
        });
        keyed.dedup_by_key(|e| e.0);
        keyed.into_iter().map(|e| e.2).collect()
    }

    #[test]
    fn hashing_keeps_what_sorting_keeps() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut f = VoxelFilter::new();
        let mut out = Vec::new();
        for round in 0..40 {
            // Points on a coarse lattice (many ties on the distance to a centre, and
            // duplicates), then noise, in clouds of 10 to 5 000 points.
            let n = rng.random_range(10..5000);
            let pitch = [0.0005f32, 0.001, 0.0][round % 3];
            let pts: Vec<Point> = (0..n)
                .map(|_| {
                    [0, 1, 2].map(|_| {
                        let c = rng.random_range(-0.02f32..0.02);
                        if pitch > 0.0 {
                            (c / pitch).round() * pitch
                        } else {
                            c
                        }
                    })
                })
                .collect();
            let cell = [PAPER_CELL, [0.003, 0.003, 0.002], [0.0007, 0.0011, 0.0005]][round % 3];
            f.filter(&pts, cell, &mut out);
            assert_eq!(out, by_sorting(&pts, cell), "round {round}");
        }
    }

    #[test]
    fn order_of_input_does_not_matter() {
        let pts: Vec<Point> = (0..500)
            .map(|i| {
                let t = i as f32 * 0.37;
                [
                    t.sin() * 0.02,
                    t.cos() * 0.015,
                    0.3 + (t * 0.7).sin() * 0.005,
                ]
            })
            .collect();
        let mut rev = pts.clone();
        rev.reverse();
        let mut f = VoxelFilter::new();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        f.filter(&pts, PAPER_CELL, &mut a);
        f.filter(&rev, PAPER_CELL, &mut b);
        assert_eq!(a, b);
        assert!(a.len() < pts.len());
    }

    #[test]
    fn cap_is_enforced_by_growing_the_grid() {
        // A dense 60 x 60 mm sheet at 0.5 mm pitch: ~900 cells of 2x2 mm, more than 800.
        let mut pts = Vec::new();
        for i in 0..120 {
            for j in 0..120 {
                pts.push([i as f32 * 0.0005, j as f32 * 0.0005, 0.3]);
            }
        }
        let mut f = VoxelFilter::new();
        let mut out = Vec::new();
        let o = f.filter_capped(&pts, PAPER_CELL, 800, &mut out);
        assert!(out.len() <= 800, "{}", out.len());
        assert!(o.growth_rounds >= 1);
        assert!(o.cell[0] > PAPER_CELL[0]);
        for p in &out {
            assert!(pts.contains(p), "voxel output must be input points");
        }
        let o2 = f.filter_capped(&pts, PAPER_CELL, 100_000, &mut out);
        assert_eq!(o2.growth_rounds, 0);
    }

    #[test]
    fn empty_and_non_finite_inputs() {
        let mut f = VoxelFilter::new();
        let mut out = vec![[1.0, 1.0, 1.0]];
        f.filter(&[], PAPER_CELL, &mut out);
        assert!(out.is_empty());
        f.filter(
            &[[f32::NAN, 0.0, 0.0], [0.0, f32::INFINITY, 0.0]],
            PAPER_CELL,
            &mut out,
        );
        assert!(out.is_empty());
    }
}
