//! Point clouds: the f32 cloud type, PLY input/output and the voxel filter.
//!
//! Clouds are in metres in the camera frame of librealsense: x right, y down, z forward.
//! Everything here except [`ply`]'s file helpers is pure: plain data in, plain data out.

pub mod align;
pub mod camera;
pub mod dbscan;
pub mod denoise;
pub mod extract;
pub mod grid;
pub mod ply;
pub mod radius;
pub mod voxel;

pub use voxel::{VoxelFilter, VoxelOutcome};

/// A point in metres, camera frame (x right, y down, z forward).
pub type Point = [f32; 3];

/// A point cloud: positions in metres, camera frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// The points, in the order they were read or produced.
    pub points: Vec<Point>,
}

impl PointCloud {
    /// Wraps a vector of points.
    pub fn new(points: Vec<Point>) -> Self {
        Self { points }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Index of the first point with a NaN or infinite coordinate, if any.
    pub fn first_non_finite(&self) -> Option<usize> {
        first_non_finite(&self.points)
    }
}

/// Index of the first point with a NaN or infinite coordinate, if any.
pub fn first_non_finite(points: &[Point]) -> Option<usize> {
    points.iter().position(|p| !p.iter().all(|c| c.is_finite()))
}

/// A hash of every coordinate's bits (FNV-1a over 32-bit words): tells a cloud from another.
pub fn fingerprint(cloud: &[Point]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64 ^ cloud.len() as u64;
    for p in cloud {
        for c in p {
            h = (h ^ c.to_bits() as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// Squared Euclidean distance.
#[inline]
pub fn dist2(a: &Point, b: &Point) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}
