//! DBSCAN with the clusters and labels of Open3D's `PointCloud.cluster_dbscan(eps,
//! min_points)`.
//!
//! A point is a core point when at least `min_points` points (itself included) lie strictly
//! within `eps`. Clusters are the connected groups of core points (cores within `eps` of each
//! other), plus the non-core points within `eps` of one of their cores; everything else is
//! noise (label -1). A border point near cores of two clusters goes to the cluster created
//! first, and clusters are numbered in the order of their lowest-index core point: exactly
//! what Open3D's loop over the points in index order produces, so the labels are equal, not
//! only the partition. (`tools/crosscheck_open3d.py` checks it against Open3D.)

use super::Point;
use super::grid::CellGrid;

/// Label of a point in no cluster.
pub const NOISE: i32 = -1;

/// DBSCAN with reusable buffers.
#[derive(Debug, Default, Clone)]
pub struct Dbscan {
    grid: CellGrid,
    core: Vec<bool>,
    stack: Vec<u32>,
}

impl Dbscan {
    /// A clusterer with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Labels every point (`labels` resized to `points.len()`): 0, 1, .. for clusters, -1
    /// for noise. Returns the number of clusters. `points` must be finite, `eps` positive.
    pub fn run(
        &mut self,
        points: &[Point],
        eps: f64,
        min_points: usize,
        labels: &mut Vec<i32>,
    ) -> usize {
        const UNSET: i32 = i32::MIN;
        labels.clear();
        labels.resize(points.len(), UNSET);
        self.grid.build(points, eps);
        let grid = &self.grid;
        self.core.clear();
        self.core
            .extend((0..points.len()).map(|i| grid.count_within(i, min_points) >= min_points));
        let mut clusters = 0;
        for seed in 0..points.len() {
            if labels[seed] != UNSET || !self.core[seed] {
                continue;
            }
            let label = clusters as i32;
            clusters += 1;
            labels[seed] = label;
            self.stack.clear();
            self.stack.push(seed as u32);
            while let Some(c) = self.stack.pop() {
                let (core, stack) = (&self.core, &mut self.stack);
                // Only unlabelled points can change: skip the others before measuring.
                self.grid.for_each_neighbor_where(
                    c as usize,
                    labels.as_mut_slice(),
                    |labels, n| labels[n as usize] == UNSET,
                    |labels, n| {
                        labels[n as usize] = label;
                        if core[n as usize] {
                            stack.push(n);
                        }
                        true
                    },
                );
            }
        }
        for l in labels.iter_mut() {
            if *l == UNSET {
                *l = NOISE;
            }
        }
        clusters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open3d_semantics_on_a_line() {
        // Probed against Open3D 0.20: strict eps, self counted, border points join.
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.5, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [3.25, 0.0, 0.0],
        ];
        let mut d = Dbscan::new();
        let mut labels = Vec::new();
        assert_eq!(d.run(&p, 0.5, 2, &mut labels), 1);
        assert_eq!(labels, [-1, -1, -1, 0, 0]);
        assert_eq!(d.run(&p, 0.51, 2, &mut labels), 2);
        assert_eq!(labels, [0, 0, 0, 1, 1]);
        assert_eq!(d.run(&p, 0.51, 3, &mut labels), 1);
        assert_eq!(labels, [0, 0, 0, -1, -1]);
    }

    #[test]
    fn a_border_point_goes_to_the_first_cluster() {
        // Two groups of cores with a non-core point between them: point 0 (the border
        // point) is reached from cluster 0 (cores 1, 2) and cluster 1 (cores 3, 4).
        let p = [
            [0.0, 0.0, 0.0],
            [-0.9, 0.0, 0.0],
            [-1.5, 0.0, 0.0],
            [0.9, 0.0, 0.0],
            [1.5, 0.0, 0.0],
            [-1.6, 0.0, 0.0],
            [1.6, 0.0, 0.0],
            [-1.7, 0.0, 0.0],
            [1.7, 0.0, 0.0],
        ];
        let mut labels = Vec::new();
        assert_eq!(Dbscan::new().run(&p, 1.0, 4, &mut labels), 2);
        assert_eq!(labels, [0, 0, 0, 1, 1, 0, 1, 0, 1]);
    }
}
