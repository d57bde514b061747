//! Depth denoising along the viewing rays.
//!
//! A D4xx measures depth along each pixel's ray; its error is along that ray and several
//! times the lateral one. [`RayMedian`] replaces each point's range by the median range of the
//! points whose rays pass within `radius` of its own (laterally, at its depth) and whose range
//! is within `gate` of its own, keeping its ray: a median filter of the depth image, done on
//! the cloud (which may have lost its pixel grid). The gate keeps surfaces at different
//! depths (a leaf in front of a stem) from mixing.

use super::Point;

/// A ray-median depth filter with buffers reused across clouds.
#[derive(Debug, Default, Clone)]
pub struct RayMedian {
    keyed: Vec<(u64, u32)>,
    /// Sort scratch: each ray's cell key, its coordinates ([`super::order_bits`]), its index.
    sorting: Vec<(u64, [u32; 3], u32)>,
    rays: Vec<[f32; 3]>,
    window: Vec<f32>,
    /// Per cell: its run of `keyed`, its candidate spans and the median range of its first
    /// ray.
    cells: Vec<(u32, u32, Spans, f32)>,
    cell: f32,
}

/// Three runs of the keyed rays, `(start, end)` ([`RayMedian::spans`]).
type Spans = [(usize, usize); 3];

const BIAS: i64 = 1 << 20;
/// Most ranges one median is taken over.
const MAX_WINDOW: usize = 48;

impl RayMedian {
    /// An empty filter.
    pub fn new() -> Self {
        Self::default()
    }

    /// Indexes `points` seen from `eye` by ray. Returns false when no point is in front of
    /// the eye.
    fn prepare(&mut self, points: &[Point], eye: [f32; 3], radius: f32) -> bool {
        // Rays as (x/z, y/z, range) in the eye's frame.
        self.rays.clear();
        for p in points {
            let (x, y, z) = (p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]);
            let ok = z > 0.0 && x.is_finite() && y.is_finite();
            self.rays
                .push(if ok { [x / z, y / z, z] } else { [f32::NAN; 3] });
        }
        self.window.clear();
        self.window
            .extend(self.rays.iter().filter(|r| r[2].is_finite()).map(|r| r[2]));
        if self.window.is_empty() || radius.is_nan() || radius <= 0.0 {
            return false;
        }
        // The angular cell is the radius at the median depth.
        let mid = self.window.len() / 2;
        let z_med = *self.window.select_nth_unstable_by(mid, f32::total_cmp).1;
        self.cell = radius / z_med;
        // By cell, then by the ray itself, so the order (and any subsample of a cell) does not
        // depend on the order of the input points (the index decides only between equal rays,
        // whose medians are the same).
        self.sorting.clear();
        for (i, r) in self.rays.iter().enumerate() {
            if r[2].is_finite() {
                let key = self.key_of(r, 0, 0);
                self.sorting
                    .push((key, super::point_order_bits(r), i as u32));
            }
        }
        self.sorting.sort_unstable();
        self.keyed.clear();
        self.keyed
            .extend(self.sorting.iter().map(|&(key, _, i)| (key, i)));
        true
    }

    fn key_of(&self, r: &[f32; 3], da: i64, db: i64) -> u64 {
        let (ia, ib) = (
            super::floor(r[0] / self.cell) as i64,
            super::floor(r[1] / self.cell) as i64,
        );
        (((ia + da + BIAS) as u64) << 32) | ((ib + db + BIAS) as u64 & 0xFFFF_FFFF)
    }

    /// The three runs of `keyed` (rows of cells) around the cell of ray `r`: every ray that
    /// can lie within the radius of a ray in that cell. The same for every ray of one cell.
    fn spans(&self, r: &[f32; 3]) -> Spans {
        let mut spans: Spans = [(0, 0); 3];
        for (s, da) in spans.iter_mut().zip(-1..=1) {
            let (k0, k1) = (self.key_of(r, da, -1), self.key_of(r, da, 1));
            let lo = self.keyed.partition_point(|e| e.0 < k0);
            let hi = lo + self.keyed[lo..].partition_point(|e| e.0 <= k1);
            *s = (lo, hi);
        }
        spans
    }

    /// The median range of the rays within `radius` (laterally) and `gate` (in range) of
    /// ray `i` (itself included), among the candidates in `spans` (see [`Self::spans`]).
    fn median_range(&mut self, i: usize, spans: &Spans, radius: f32, gate: f32) -> f32 {
        let r = self.rays[i];
        let reach2 = (radius / r[2]) * (radius / r[2]);
        // Near the camera a radius holds a hundred rays or more: the median of an even
        // subsample of at most MAX_WINDOW of the candidates is as good and far cheaper.
        let candidates: usize = spans.iter().map(|s| s.1 - s.0).sum();
        let step = candidates.div_ceil(MAX_WINDOW).max(1);
        self.window.clear();
        for &(lo, hi) in spans {
            for &(_, j) in self.keyed[lo..hi].iter().step_by(step) {
                let q = &self.rays[j as usize];
                let (du, dv) = (q[0] - r[0], q[1] - r[1]);
                let near = (du * du + dv * dv <= reach2) & ((q[2] - r[2]).abs() <= gate);
                super::push_if(&mut self.window, q[2], near);
            }
        }
        if self.window.is_empty() {
            return r[2];
        }
        let m = self.window.len() / 2;
        *self.window.select_nth_unstable_by(m, f32::total_cmp).1
    }

    /// Filters `points` seen from `eye` into `out` (same order, same length). Points at or
    /// behind the eye, and non-finite ones, are copied unchanged.
    pub fn filter(
        &mut self,
        points: &[Point],
        eye: [f32; 3],
        radius: f32,
        gate: f32,
        out: &mut Vec<Point>,
    ) {
        self.filter_if_noisy(points, eye, radius, gate, 0.0, out);
    }

    /// Estimates the depth noise and, when it exceeds `threshold` (metres), filters into
    /// `out` (same order, same length). Returns the estimate and whether `out` was written.
    ///
    /// The estimate is the mean absolute change of range the filter makes to one ray per
    /// angular cell (the first by the ray's own coordinates), so it is cheap and does not
    /// depend on the order of the points.
    pub fn filter_if_noisy(
        &mut self,
        points: &[Point],
        eye: [f32; 3],
        radius: f32,
        gate: f32,
        threshold: f32,
        out: &mut Vec<Point>,
    ) -> (f32, bool) {
        if !self.prepare(points, eye, radius) {
            return (0.0, false);
        }
        self.cells.clear();
        // Cell by cell (`keyed` is sorted by cell): the candidate spans are the cell's. The
        // estimate takes the first ray of each cell; the filter every ray, at its own index.
        let (mut sum, mut n) = (0.0f64, 0usize);
        let mut k = 0;
        while k < self.keyed.len() {
            let (key, i) = self.keyed[k];
            let spans = self.spans(&self.rays[i as usize]);
            let end = k + self.keyed[k..].partition_point(|e| e.0 == key);
            let first = self.median_range(i as usize, &spans, radius, gate);
            sum += (first - self.rays[i as usize][2]).abs() as f64;
            n += 1;
            self.cells.push((k as u32, end as u32, spans, first));
            k = end;
        }
        let noise = (sum / n.max(1) as f64) as f32;
        if noise <= threshold {
            return (noise, false);
        }
        out.clear();
        out.extend_from_slice(points);
        for c in 0..self.cells.len() {
            let (k0, k1, spans, first) = self.cells[c];
            let (k0, k1) = (k0 as usize, k1 as usize);
            for k in k0..k1 {
                let i = self.keyed[k].1 as usize;
                let z = if k == k0 {
                    first
                } else {
                    self.median_range(i, &spans, radius, gate)
                };
                let r = self.rays[i];
                out[i] = [r[0] * z + eye[0], r[1] * z + eye[1], z + eye[2]];
            }
        }
        (noise, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fixed hash of a pixel, 24 bits.
    fn hash(i: u32, j: u32) -> u32 {
        (i.wrapping_mul(2654435761) ^ j.wrapping_mul(40503)).wrapping_mul(2246822519) >> 8
    }

    /// Uniform in -0.5..0.5 from [`hash`].
    fn jitter(h: u32) -> f32 {
        h as f32 / (1u32 << 24) as f32 - 0.5
    }

    #[test]
    fn flattens_noise_on_a_plane_and_keeps_rays() {
        // A plane at 0.3 m, 0.5 mm pixels, depth error uniform in +-2 mm (a fixed hash).
        let mut pts = Vec::new();
        for i in 0..60u32 {
            for j in 0..60u32 {
                let z = 0.3 + jitter(hash(i, j)) * 0.004;
                let (u, v) = (
                    (i as f32 - 30.0) * 0.5e-3 / 0.3,
                    (j as f32 - 30.0) * 0.5e-3 / 0.3,
                );
                pts.push([u * z, v * z, z]);
            }
        }
        let mut f = RayMedian::new();
        let mut out = Vec::new();
        f.filter(&pts, [0.0; 3], 0.0015, 0.01, &mut out);
        // Uniform +-2 mm has a mean absolute deviation of 1 mm.
        let mut again = Vec::new();
        let (noise, used) = f.filter_if_noisy(&pts, [0.0; 3], 0.0015, 0.01, 0.002, &mut again);
        assert!((0.0007..0.0013).contains(&noise), "{noise}");
        assert!(!used);
        assert!(
            f.filter_if_noisy(&pts, [0.0; 3], 0.0015, 0.01, 0.0005, &mut again)
                .1
        );
        assert_eq!(again, out);
        assert_eq!(out.len(), pts.len());
        let err = |c: &[Point]| c.iter().map(|p| (p[2] - 0.3).abs()).sum::<f32>() / c.len() as f32;
        assert!(
            err(&out) < 0.5 * err(&pts),
            "{} vs {}",
            err(&out),
            err(&pts)
        );
        for (a, b) in pts.iter().zip(&out) {
            // Same ray: x/z and y/z unchanged.
            assert!(
                (a[0] / a[2] - b[0] / b[2]).abs() < 1e-6
                    && (a[1] / a[2] - b[1] / b[2]).abs() < 1e-6
            );
        }
    }

    #[test]
    fn gate_keeps_surfaces_apart() {
        // Two interleaved surfaces 20 mm apart: a 10 mm gate must not mix them.
        let mut pts = Vec::new();
        for i in 0..40 {
            let z = if i % 2 == 0 { 0.30 } else { 0.32 };
            pts.push([i as f32 * 1e-4 * z, 0.0, z]);
        }
        let mut out = Vec::new();
        RayMedian::new().filter(&pts, [0.0; 3], 0.002, 0.01, &mut out);
        for (a, b) in pts.iter().zip(&out) {
            assert!((a[2] - b[2]).abs() < 1e-6);
        }
    }

    /// The filter by its definition, ray by ray: every ray's candidates are the rays of the
    /// 3 x 3 cells around its own, subsampled to at most MAX_WINDOW, and its range the median
    /// of those within the radius and gate.
    fn reference(f: &mut RayMedian, pts: &[Point], radius: f32, gate: f32) -> Vec<Point> {
        assert!(f.prepare(pts, [0.0; 3], radius));
        let mut out = pts.to_vec();
        for (i, o) in out.iter_mut().enumerate() {
            let r = f.rays[i];
            if !r[2].is_finite() {
                continue;
            }
            let spans = f.spans(&r);
            let z = f.median_range(i, &spans, radius, gate);
            *o = [r[0] * z, r[1] * z, z];
        }
        out
    }

    #[test]
    fn cell_by_cell_equals_ray_by_ray() {
        // A near shoot's density (many rays a cell, so the window is subsampled), two depth
        // layers, noise from a fixed hash, a few points behind the eye.
        let mut pts = Vec::new();
        for i in 0..90u32 {
            for j in 0..70u32 {
                let h = hash(i, j);
                let layer = if (i / 7 + j / 5) % 3 == 0 { 0.015 } else { 0.0 };
                let z = 0.2 + layer + jitter(h) * 0.006;
                let (u, v) = ((i as f32 - 45.0) * 2e-4, (j as f32 - 35.0) * 2e-4);
                pts.push([u * z, v * z, if h.is_multiple_of(997) { -z } else { z }]);
            }
        }
        let mut f = RayMedian::new();
        let mut out = Vec::new();
        f.filter(&pts, [0.0; 3], 0.0015, 0.01, &mut out);
        let want = reference(&mut f, &pts, 0.0015, 0.01);
        assert_eq!(out, want);
        assert!(out.iter().zip(&pts).filter(|(a, b)| a != b).count() > pts.len() / 2);
    }
}
