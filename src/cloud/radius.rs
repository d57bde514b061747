//! The radius outlier filter, with the semantics of Open3D's
//! `PointCloud.remove_radius_outlier(nb_points, radius)`: a point is kept when more than
//! `nb_points` points (itself included) lie strictly within `radius` of it. Equivalently, it
//! needs at least `nb_points` other points that close. `tools/crosscheck_open3d.py` checks
//! the kept set against Open3D itself.

use super::Point;
use super::grid::CellGrid;

/// The filter, with its reusable neighbour grid.
#[derive(Debug, Default, Clone)]
pub struct RadiusFilter {
    grid: CellGrid,
}

impl RadiusFilter {
    /// A filter with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets `keep[i]` (resized to `points.len()`) to whether point `i` survives; returns the
    /// number kept. `points` must be finite, `radius` positive.
    pub fn mask(
        &mut self,
        points: &[Point],
        radius: f64,
        nb_points: usize,
        keep: &mut Vec<bool>,
    ) -> usize {
        keep.clear();
        keep.resize(points.len(), false);
        if points.is_empty() {
            return 0;
        }
        self.grid.build(points, radius);
        let mut kept = 0;
        for (i, k) in keep.iter_mut().enumerate() {
            // Counting stops as soon as the point is known to stay.
            *k = self.grid.count_within(i, nb_points + 1) > nb_points;
            kept += usize::from(*k);
        }
        kept
    }

    /// The kept points, in input order, into `out` (cleared first); `keep` is scratch.
    pub fn filter(
        &mut self,
        points: &[Point],
        radius: f64,
        nb_points: usize,
        keep: &mut Vec<bool>,
        out: &mut Vec<Point>,
    ) {
        self.mask(points, radius, nb_points, keep);
        out.clear();
        out.extend(
            points
                .iter()
                .zip(keep.iter())
                .filter(|(_, k)| **k)
                .map(|(p, _)| *p),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open3d_semantics_on_a_line() {
        // The cases probed against Open3D 0.20: strict radius, self counted, kept when the
        // count exceeds nb_points.
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.5, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [3.25, 0.0, 0.0],
        ];
        let mut f = RadiusFilter::new();
        let mut keep = Vec::new();
        let kept = |f: &mut RadiusFilter, keep: &mut Vec<bool>, nb| {
            f.mask(&p, 1.0, nb, keep);
            keep.iter()
                .enumerate()
                .filter(|(_, k)| **k)
                .map(|(i, _)| i)
                .collect::<Vec<_>>()
        };
        assert_eq!(kept(&mut f, &mut keep, 1), [0, 1, 2, 3, 4]);
        assert_eq!(kept(&mut f, &mut keep, 2), [2]);
        assert_eq!(kept(&mut f, &mut keep, 3), Vec::<usize>::new());
        assert_eq!(f.mask(&[], 1.0, 1, &mut keep), 0);
    }
}
