//! Synthetic BL1 clouds as a depth camera sees them, with ground-truth vertices.
//!
//! A random [`Shoot`] is placed 0.2-0.5 m in front of a D435-like camera (depth aligned to
//! the 1280 x 720 colour stream, fx = fy = 910 px), tilted up to 25 degrees and seen from 0 to
//! 60 degrees above, at any azimuth. Its surfaces are splatted into a z-buffer, so only the
//! visible surface is measured, one point per pixel. Then, as a D4xx does:
//! - depth noise: Gaussian along the ray with sigma = `noise_mm` * (z / 0.35 m)^2 (stereo
//!   error grows with the square of the distance; `noise_mm` is its value at 0.35 m);
//! - 1 mm quantisation (the default depth unit);
//! - dropouts: 2 % of pixels at random, 25 % more at silhouette edges, 10 % more on the thin
//!   stem;
//! - flying pixels: 10 % of the edge pixels pushed 3-30 mm back (mixed foreground/background).
//!
//! Optionally a part of the shoot is hidden behind an occluder in front of it (a leaf edge of
//! another shoot, straight across the image at a random angle): a share of its pixels drawn
//! uniformly from [`CloudSynthParams::occlusion`] is not measured, and the new silhouette
//! gets the edge dropouts and flying pixels of any other. The occluder's own surface is
//! not in the cloud (the extraction's depth range leaves it out in front).
//!
//! Clouds hold 400 to 10 000 points (median about 2 000): a small shoot at 0.5 m covers only a
//! few hundred pixels.
//!
//! Ground truth is v0 (bifurcation, on the stem axis), v1 (stem end, on the axis), v2 (bud
//! tip), v3 (leaf tip), in metres in the camera frame.

use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::shoot::{Part, Shoot};
use crate::cloud::Point;

/// Camera and noise settings of the generator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudSynthParams {
    /// Depth noise (one sigma) at 0.35 m, millimetres.
    pub noise_mm: f64,
    /// Nearest and farthest bud distance, metres.
    pub distance_m: (f64, f64),
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Image size, pixels.
    pub size: (u32, u32),
    /// Depth unit, metres (quantisation step).
    pub depth_unit_m: f64,
    /// Lowest and highest camera elevation above the horizon, degrees.
    pub elevation_deg: (f64, f64),
    /// Least and most tilt of the shoot's growth axis from world-up, degrees (drawn
    /// uniformly).
    pub tilt_deg: (f64, f64),
    /// Least and most share of the shoot's pixels hidden behind an occluder (drawn
    /// uniformly); (0, 0): nothing hidden, and no random draw is made for it.
    pub occlusion: (f64, f64),
}

impl Default for CloudSynthParams {
    fn default() -> Self {
        Self {
            noise_mm: 1.0,
            distance_m: (0.2, 0.5),
            focal_px: 910.0,
            size: (1280, 720),
            depth_unit_m: 0.001,
            elevation_deg: (0.0, 60.0),
            tilt_deg: (0.0, 25.0),
            occlusion: (0.0, 0.0),
        }
    }
}

/// One synthetic cloud and its truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthCloud {
    /// Measured points, metres, camera frame, in pixel (row-major) order.
    pub points: Vec<Point>,
    /// True v0, v1, v2, v3, metres, camera frame.
    pub vertices: [Point; 4],
    /// Camera-to-bifurcation distance, metres.
    pub distance_m: f64,
    /// World-up in the camera frame (unit): what the robot knows from its hand-eye
    /// calibration and arm pose.
    pub up: [f64; 3],
}

/// The cloud of index `index` of the set `seed`: each cloud has its own random stream, so
/// any one can be regenerated alone.
pub fn generate_one(seed: u64, index: u64, params: &CloudSynthParams) -> SynthCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    generate(&mut rng, params)
}

/// A random cloud from `rng`.
pub fn generate(rng: &mut impl Rng, params: &CloudSynthParams) -> SynthCloud {
    let shoot = Shoot::random(rng);
    let dist = rng.random_range(params.distance_m.0..params.distance_m.1);

    let view = View::random(rng, dist, params.elevation_deg, params.tilt_deg);
    let to_cam = |local_mm: &Vector3<f64>| view.to_cam(local_mm);

    let (fx, w, h) = (params.focal_px, params.size.0 as i64, params.size.1 as i64);
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    // Samples 0.4 pixel apart at the nearest possible depth leave no pixel unhit.
    let spacing_mm = 0.4 * (dist - 0.05).max(0.05) / fx * 1e3;
    let mut samples = Vec::new();
    shoot.sample(spacing_mm, &mut samples);

    // Z-buffer over the bounding box of the projected samples.
    let proj: Vec<(i64, i64, f64, Part)> = samples
        .iter()
        .filter_map(|(p, part)| {
            let c = to_cam(p);
            (c.z > 0.05).then(|| {
                (
                    (fx * c.x / c.z + cx).round() as i64,
                    (fx * c.y / c.z + cy).round() as i64,
                    c.z,
                    *part,
                )
            })
        })
        .filter(|(u, v, _, _)| (0..w).contains(u) && (0..h).contains(v))
        .collect();
    let (u0, u1) = proj
        .iter()
        .fold((i64::MAX, i64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (v0, v1) = proj
        .iter()
        .fold((i64::MAX, i64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    let bw = (u1 - u0 + 1).max(0) as usize;
    let bh = (v1 - v0 + 1).max(0) as usize;
    let mut zbuf = vec![(f64::INFINITY, Part::Leaf); bw * bh];
    for &(u, v, z, part) in &proj {
        let cell = &mut zbuf[(v - v0) as usize * bw + (u - u0) as usize];
        if z < cell.0 {
            *cell = (z, part);
        }
    }

    if params.occlusion.1 > 0.0 {
        occlude(&mut zbuf, bw, params.occlusion, rng);
    }

    let mut points = Vec::new();
    measure(
        &zbuf,
        bw,
        bh,
        params.noise_mm,
        params.depth_unit_m,
        rng,
        |x, y, zm, _| {
            let (u, v) = ((x as i64 + u0) as f64, (y as i64 + v0) as f64);
            points.push([
                ((u - cx) / fx * zm) as f32,
                ((v - cy) / fx * zm) as f32,
                zm as f32,
            ]);
        },
    );
    let vertices = shoot.vertices().map(|v| {
        let c = to_cam(&v);
        [c.x as f32, c.y as f32, c.z as f32]
    });
    let v0 = &vertices[0];
    let distance_m = ((v0[0] * v0[0] + v0[1] * v0[1] + v0[2] * v0[2]) as f64).sqrt();
    SynthCloud {
        points,
        vertices,
        distance_m,
        up: view.up(),
    }
}

/// Hides a share drawn from `share` of the filled pixels of `zbuf` (`bw` wide): those beyond a
/// straight edge at a random angle, the edge placed at the share's quantile of the pixels'
/// positions across it.
fn occlude(zbuf: &mut [(f64, Part)], bw: usize, share: (f64, f64), rng: &mut impl Rng) {
    let f = uniform(rng, share);
    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let (dx, dy) = (a.cos(), a.sin());
    let across = |i: usize| (i % bw) as f64 * dx + (i / bw) as f64 * dy;
    let mut at: Vec<f64> = (0..zbuf.len())
        .filter(|&i| zbuf[i].0.is_finite())
        .map(across)
        .collect();
    if at.is_empty() || f <= 0.0 {
        return;
    }
    at.sort_by(f64::total_cmp);
    let keep = ((1.0 - f) * at.len() as f64).round() as usize;
    let Some(&edge) = at.get(keep) else {
        return;
    };
    for (i, cell) in zbuf.iter_mut().enumerate() {
        if cell.0.is_finite() && across(i) >= edge {
            cell.0 = f64::INFINITY;
        }
    }
}

/// A value drawn uniformly from `lo..hi`; `lo` when the range is empty.
fn uniform(rng: &mut impl Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Where a shoot stands and where the camera looks at it from.
#[derive(Debug, Clone, Copy)]
pub(super) struct View {
    to_world: Rotation3<f64>,
    cam: Vector3<f64>,
    right: Vector3<f64>,
    down: Vector3<f64>,
    fwd: Vector3<f64>,
}

impl View {
    /// A random shoot orientation (spun about its axis, tilted from up by `tilt_deg`) and a
    /// camera `dist` metres away, `elevation_deg` above the horizon, aimed within 4 % of
    /// `dist` of it.
    pub(super) fn random(
        rng: &mut impl Rng,
        dist: f64,
        elevation_deg: (f64, f64),
        tilt_deg: (f64, f64),
    ) -> Self {
        // Shoot frame -> world (z up): spin about the growth axis, then tilt it.
        let spin = Rotation3::from_axis_angle(
            &Vector3::z_axis(),
            rng.random_range(0.0..std::f64::consts::TAU),
        );
        let tilt_axis_angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let tilt_axis = Unit::new_normalize(Vector3::new(
            tilt_axis_angle.cos(),
            tilt_axis_angle.sin(),
            0.0,
        ));
        let tilt = Rotation3::from_axis_angle(&tilt_axis, uniform(rng, tilt_deg).to_radians());
        let to_world = tilt * spin;
        // World -> camera: looking north, pitched down by the elevation.
        let elev = uniform(rng, elevation_deg).to_radians();
        let fwd = Vector3::new(0.0, elev.cos(), -elev.sin());
        let right = Vector3::x();
        let down = fwd.cross(&right);
        let target = to_world * Vector3::new(0.0, 0.0, 10.0) * 1e-3;
        let off = (rng.random_range(-0.04..0.04), rng.random_range(-0.04..0.04));
        let cam = target - fwd * dist + right * (off.0 * dist) + down * (off.1 * dist);
        Self {
            to_world,
            cam,
            right,
            down,
            fwd,
        }
    }

    /// A point of the shoot's local frame (mm) in the camera frame (m).
    pub(super) fn to_cam(self, local_mm: &Vector3<f64>) -> Vector3<f64> {
        let w = self.to_world * local_mm * 1e-3 - self.cam;
        Vector3::new(self.right.dot(&w), self.down.dot(&w), self.fwd.dot(&w))
    }

    /// World-up (0, 0, 1) in camera coordinates.
    pub(super) fn up(&self) -> [f64; 3] {
        [self.right.z, self.down.z, self.fwd.z]
    }
}

/// The depth camera's measurement of a z-buffer (`bw` x `bh`, row-major, infinite where
/// empty): dropouts, flying pixels at edges, noise growing with distance squared, and
/// quantisation, as the module documentation describes. Calls `emit(x, y, z, part)` for each
/// measured pixel, in row-major order.
pub(super) fn measure(
    zbuf: &[(f64, Part)],
    bw: usize,
    bh: usize,
    noise_mm: f64,
    depth_unit_m: f64,
    rng: &mut impl Rng,
    mut emit: impl FnMut(usize, usize, f64, Part),
) {
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let at = |x: i64, y: i64| -> f64 {
        if x < 0 || y < 0 || x >= bw as i64 || y >= bh as i64 {
            f64::INFINITY
        } else {
            zbuf[y as usize * bw + x as usize].0
        }
    };
    for y in 0..bh as i64 {
        for x in 0..bw as i64 {
            let (z, part) = zbuf[y as usize * bw + x as usize];
            if !z.is_finite() {
                continue;
            }
            let edge = [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().any(|(dx, dy)| {
                let zn = at(x + dx, y + dy);
                !zn.is_finite() || (zn - z).abs() > 0.01
            });
            let drop =
                0.02 + if edge { 0.25 } else { 0.0 } + if part == Part::Stem { 0.10 } else { 0.0 };
            if rng.random::<f64>() < drop {
                continue;
            }
            let mut zm = z;
            if edge && rng.random::<f64>() < 0.10 {
                zm += rng.random_range(0.003..0.030);
            }
            let sigma = noise_mm * 1e-3 * (z / 0.35).powi(2);
            zm += sigma * unit.sample(rng);
            zm = (zm / depth_unit_m).round() * depth_unit_m;
            if zm <= 0.0 {
                continue;
            }
            emit(x as usize, y as usize, zm, part);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_sized_and_truthful() {
        let p = CloudSynthParams::default();
        let mut sizes = Vec::new();
        for i in 0..40 {
            let a = generate_one(7, i, &p);
            assert_eq!(a, generate_one(7, i, &p));
            // Small shoots at 0.5 m give a few hundred points, large ones at 0.2 m ~10 k.
            let len = a.points.len();
            assert!((300..=15_000).contains(&len), "cloud {i}: {len} points");
            sizes.push(len);
            assert!((0.15..0.6).contains(&a.distance_m), "{}", a.distance_m);
            // The true bifurcation lies close to the measured surface (within stem radius +
            // noise).
            let nearest = a
                .points
                .iter()
                .map(|q| crate::cloud::dist2(q, &a.vertices[0]).sqrt())
                .fold(f32::INFINITY, f32::min);
            assert!(
                nearest < 0.004,
                "cloud {i}: v0 {nearest} m from the surface"
            );
        }
        sizes.sort();
        let median = sizes[sizes.len() / 2];
        assert!((1000..=10_000).contains(&median), "median {median}");
        assert_ne!(generate_one(7, 0, &p), generate_one(8, 0, &p));
    }

    #[test]
    fn the_shoot_tilts_from_up_within_the_range_asked() {
        for (lo, hi) in [(0.0, 25.0), (25.0, 45.0), (40.0, 40.0)] {
            let p = CloudSynthParams {
                tilt_deg: (lo, hi),
                ..Default::default()
            };
            for i in 0..20 {
                let c = generate_one(11, i, &p);
                let [v0, v1, ..] = c.vertices;
                let z = Vector3::new(v0[0] - v1[0], v0[1] - v1[1], v0[2] - v1[2]).cast::<f64>();
                let tilt = z.normalize().dot(&Vector3::from(c.up)).acos().to_degrees();
                // The stem runs straight down the shoot's growth axis (f32 vertices).
                assert!(
                    tilt > lo - 0.05 && tilt < hi + 0.05,
                    "tilt {tilt:.1} for {lo}..{hi}"
                );
            }
        }
    }

    #[test]
    fn occlusion_hides_the_share_asked_and_only_when_asked() {
        let clear = CloudSynthParams::default();
        let hidden = CloudSynthParams {
            occlusion: (0.3, 0.3),
            ..clear
        };
        let mut shares = Vec::new();
        for i in 0..20 {
            let (a, b) = (generate_one(5, i, &clear), generate_one(5, i, &hidden));
            assert_eq!(a.vertices, b.vertices, "the truth stays");
            assert_eq!(b, generate_one(5, i, &hidden));
            shares.push(1.0 - b.points.len() as f64 / a.points.len() as f64);
        }
        shares.sort_by(f64::total_cmp);
        // 30 % of the pixels hidden; the new silhouette's dropouts take a little more.
        let median = shares[shares.len() / 2];
        assert!(
            (0.28..0.4).contains(&median),
            "median share hidden {median}"
        );
    }

    #[test]
    fn the_camera_looks_from_the_elevation_asked() {
        let above = CloudSynthParams {
            elevation_deg: (90.0, 90.0),
            ..Default::default()
        };
        for i in 0..5 {
            // Straight down: world-up points back at the camera.
            let up = generate_one(9, i, &above).up;
            assert!((up[2] + 1.0).abs() < 1e-9, "{up:?}");
        }
    }
}
