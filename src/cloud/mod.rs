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

/// `x`'s rank in [`f32::total_cmp`]'s order, as an unsigned integer: sorting by these keys
/// sorts as that comparator does, without a comparator of its own.
#[inline]
pub fn order_bits(x: f32) -> u32 {
    let b = x.to_bits();
    if b >> 31 == 1 { !b } else { b | 0x8000_0000 }
}

/// `x.floor()`, bit for bit, inlined: x86-64's baseline (no SSE4.1 rounding instruction)
/// makes `f32::floor` a library call, and the voxel filter and the denoiser floor every
/// coordinate.
#[inline]
pub fn floor(x: f32) -> f32 {
    // Every f32 of magnitude 2^23 or more is an integer, and NaN stays NaN.
    if x.is_nan() || x.abs() >= 8_388_608.0 {
        return x;
    }
    // Truncation toward zero, exact below 2^23, then one down for a negative fraction;
    // copysign keeps floor(-0.0) = -0.0.
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t.copysign(x) }
}

/// [`order_bits`] of each coordinate.
#[inline]
pub fn point_order_bits(p: &Point) -> [u32; 3] {
    p.map(order_bits)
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

/// Appends `value` when `keep`, with no branch on `keep`: where a test passes at random (a
/// neighbour search's distance test), a mispredicted branch per candidate costs more than the
/// write.
#[inline(always)]
pub fn push_if<T: Copy>(out: &mut Vec<T>, value: T, keep: bool) {
    let len = out.len();
    out.push(value);
    out.truncate(len + usize::from(keep));
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn push_if_keeps_exactly_the_kept_values_in_order() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut out = vec![-1];
        let mut want = vec![-1];
        for i in 0..1000 {
            let keep = rng.random_bool(0.3);
            push_if(&mut out, i, keep);
            if keep {
                want.push(i);
            }
        }
        assert_eq!(out, want);
    }

    /// Special values, then random bit patterns (every magnitude, NaNs and infinities).
    fn values() -> Vec<f32> {
        let mut v = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            1.5,
            -1.5,
            2.0,
            -2.0,
            0.999_999_94,
            -0.999_999_94,
            8_388_607.5,
            -8_388_607.5,
            8_388_608.0,
            -8_388_608.0,
            16_777_217.0,
            3e9,
            -3e9,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        v.extend((0..20_000).map(|_| f32::from_bits(rng.random())));
        v.extend((0..20_000).map(|_| rng.random_range(-1e4f32..1e4)));
        v
    }

    #[test]
    fn floor_is_f32_floor_bit_for_bit() {
        for x in values() {
            if x.is_nan() {
                assert!(floor(x).is_nan());
            } else {
                assert_eq!(floor(x).to_bits(), x.floor().to_bits(), "{x:e}");
            }
        }
    }

    #[test]
    fn order_bits_order_as_total_cmp() {
        let v = values();
        for w in v.windows(2) {
            let (a, b) = (w[0], w[1]);
            assert_eq!(
                order_bits(a).cmp(&order_bits(b)),
                a.total_cmp(&b),
                "{a:e} {b:e}"
            );
        }
    }
}
