//! Synthetic RGB-D detections: a depth frame with one BL1 shoot in front of foliage, other
//! shoots beside and behind it, and a detector-like box around it, with ground truth. The
//! test bed of cloud extraction: every depth pixel knows which object it measured.
//!
//! The camera is a D435's colour stream at 640 x 480 (depth aligned to it, fx = fy = 615
//! px); the shoot stands 0.2-0.6 m away, placed and measured exactly as in
//! [`super::clouds`] (same shoots, views, noise, dropouts and flying pixels). Behind it a
//! bumpy foliage surface 3-15 cm back, tilted up to 30 degrees; beside it up to two other
//! shoots 1-6 cm deeper and 1.5-4 cm to the side. The detection box is the true box of the
//! shoot's visible pixels with each side moved by a Gaussian 8 % of the box size.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::clouds::{CloudSynthParams, View, measure};
use super::shoot::{Part, Shoot};
use crate::cloud::Point;
use crate::cloud::camera::Intrinsics;

/// What a pixel of a [`BoxScene`] measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Owner {
    /// Nothing (no depth).
    None = 0,
    /// The detected shoot.
    Target = 1,
    /// Foliage behind.
    Background = 2,
    /// Another shoot.
    Distractor = 3,
}

/// Settings of the box-scene generator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxSceneParams {
    /// Depth noise (one sigma) at 0.35 m, millimetres.
    pub noise_mm: f64,
    /// Nearest and farthest shoot distance, metres.
    pub distance_m: (f64, f64),
    /// The camera (depth aligned to it).
    pub camera: Intrinsics,
    /// Depth unit, metres.
    pub depth_unit_m: f64,
    /// Gap between the shoot and the foliage behind it, metres.
    pub background_gap_m: (f64, f64),
    /// Other shoots near the target (0 to this many).
    pub max_distractors: usize,
    /// Sigma of the detection box's side errors, as a share of the box size.
    pub box_jitter: f64,
}

impl Default for BoxSceneParams {
    fn default() -> Self {
        Self {
            noise_mm: 1.0,
            distance_m: (0.2, 0.6),
            camera: Intrinsics::pinhole(640, 480, 615.0, 615.0, 319.5, 239.5),
            depth_unit_m: 0.001,
            background_gap_m: (0.03, 0.15),
            max_distractors: 2,
            box_jitter: 0.08,
        }
    }
}

/// One synthetic detection and its truth.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxScene {
    /// Depth, raw units of `depth_unit_m`, row-major, 0 where nothing was measured.
    pub depth: Vec<u16>,
    /// The camera.
    pub camera: Intrinsics,
    /// Metres per depth unit.
    pub depth_scale: f32,
    /// The detector's box `[x1, y1, x2, y2]`, pixels.
    pub detection: [f32; 4],
    /// The true box of the shoot's visible pixels.
    pub truth_box: [f32; 4],
    /// What each pixel measured (as `Owner as u8`).
    pub owner: Vec<u8>,
    /// True v0, v1, v2, v3 of the detected shoot, metres, camera frame.
    pub vertices: [Point; 4],
    /// World-up in the camera frame.
    pub up: [f64; 3],
    /// Camera-to-bifurcation distance, metres.
    pub distance_m: f64,
}

/// The scene of index `index` of the set `seed` (each has its own random stream), or `None`
/// in the rare case the shoot falls outside the image.
pub fn box_scene(seed: u64, index: u64, params: &BoxSceneParams) -> Option<BoxScene> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03));
    let cam = params.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut zbuf = vec![(f64::INFINITY, Part::Leaf); w * h];
    let mut owner = vec![Owner::None as u8; w * h];

    let shoot = Shoot::random(&mut rng);
    let dist = rng.random_range(params.distance_m.0..params.distance_m.1);
    // The generator's camera elevations and shoot tilts.
    let d = CloudSynthParams::default();
    let view = View::random(&mut rng, dist, d.elevation_deg, d.tilt_deg);
    let spacing_mm = 0.4 * (dist - 0.05).max(0.05) / f64::from(cam.fx) * 1e3;
    let mut samples = Vec::new();
    shoot.sample(spacing_mm, &mut samples);
    let offset = Vector3::zeros();
    splat(
        &samples,
        &view,
        &offset,
        &cam,
        &mut zbuf,
        &mut owner,
        Owner::Target,
    );

    for _ in 0..rng.random_range(0..=params.max_distractors) {
        let other = Shoot::random(&mut rng);
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let offset = Vector3::new(
            side * rng.random_range(0.015..0.04),
            rng.random_range(-0.02..0.02),
            rng.random_range(0.01..0.06),
        );
        samples.clear();
        other.sample(spacing_mm, &mut samples);
        splat(
            &samples,
            &view,
            &offset,
            &cam,
            &mut zbuf,
            &mut owner,
            Owner::Distractor,
        );
    }

    // Foliage: z = z0 + a x + b y over the image plane's rays, plus leaf-sized bumps.
    let v0 = view.to_cam(&Vector3::zeros());
    let z0 = v0.z + rng.random_range(params.background_gap_m.0..params.background_gap_m.1);
    let tilt: f64 = rng.random_range(0.0..30f64).to_radians();
    let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let (a, b) = (tilt.tan() * dir.cos(), tilt.tan() * dir.sin());
    let phase: [f64; 2] = [rng.random_range(0.0..6.3), rng.random_range(0.0..6.3)];
    for v in 0..h {
        for u in 0..w {
            let ray = cam.ray([u as f32, v as f32]);
            let (rx, ry) = (f64::from(ray[0]), f64::from(ray[1]));
            // Relative to the shoot's line of sight, so the tilt pivots about it.
            let denom = 1.0 - a * (rx - v0.x / v0.z) - b * (ry - v0.y / v0.z);
            if denom <= 0.2 {
                continue;
            }
            let (x, y) = (rx * z0, ry * z0);
            let bump = 0.006 * (x * 180.0 + phase[0]).sin() * (y * 140.0 + phase[1]).sin();
            let z = z0 / denom + bump;
            let cell = &mut zbuf[v * w + u];
            if z > 0.05 && z < cell.0 {
                *cell = (z, Part::Leaf);
                owner[v * w + u] = Owner::Background as u8;
            }
        }
    }

    let mut bounds = [
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    for (i, &o) in owner.iter().enumerate() {
        if o == Owner::Target as u8 {
            let (u, v) = ((i % w) as f32, (i / w) as f32);
            bounds = [
                bounds[0].min(u),
                bounds[1].min(v),
                bounds[2].max(u + 1.0),
                bounds[3].max(v + 1.0),
            ];
        }
    }
    if !bounds[0].is_finite() {
        return None;
    }

    let mut depth = vec![0u16; w * h];
    let mut measured = vec![Owner::None as u8; w * h];
    measure(
        &zbuf,
        w,
        h,
        params.noise_mm,
        params.depth_unit_m,
        &mut rng,
        |x, y, zm, _| {
            depth[y * w + x] = (zm / params.depth_unit_m).round().min(f64::from(u16::MAX)) as u16;
            measured[y * w + x] = owner[y * w + x];
        },
    );

    let size = [bounds[2] - bounds[0], bounds[3] - bounds[1]];
    let jitter = Normal::new(0.0, params.box_jitter).expect("finite jitter");
    let mut detection = [0.0f32; 4];
    for (k, d) in detection.iter_mut().enumerate() {
        let e = jitter.sample(&mut rng) as f32 * size[k % 2];
        let limit = if k % 2 == 0 { w as f32 } else { h as f32 };
        *d = (bounds[k] + e).clamp(0.0, limit);
    }
    if detection[2] <= detection[0] || detection[3] <= detection[1] {
        detection = bounds;
    }

    let vertices = shoot.vertices().map(|v| {
        let c = view.to_cam(&v);
        [c.x as f32, c.y as f32, c.z as f32]
    });
    Some(BoxScene {
        depth,
        camera: cam,
        depth_scale: params.depth_unit_m as f32,
        detection,
        truth_box: bounds,
        owner: measured,
        vertices,
        up: view.up(),
        distance_m: v0.norm(),
    })
}

/// Splats shoot samples (local mm) into the frame's z-buffer, moved by `offset` metres in
/// the camera frame.
fn splat(
    samples: &[(Vector3<f64>, Part)],
    view: &View,
    offset: &Vector3<f64>,
    cam: &Intrinsics,
    zbuf: &mut [(f64, Part)],
    owner: &mut [u8],
    who: Owner,
) {
    let (w, h) = (cam.width as i64, cam.height as i64);
    for (p, part) in samples {
        let c = view.to_cam(p) + offset;
        if c.z <= 0.05 {
            continue;
        }
        let px = cam.project(&[c.x as f32, c.y as f32, c.z as f32]);
        let (u, v) = (px[0].round() as i64, px[1].round() as i64);
        if !(0..w).contains(&u) || !(0..h).contains(&v) {
            continue;
        }
        let i = (v * w + u) as usize;
        if c.z < zbuf[i].0 {
            zbuf[i] = (c.z, *part);
            owner[i] = who as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_truthful() {
        let p = BoxSceneParams::default();
        for i in 0..6 {
            let s = box_scene(3, i, &p).expect("shoot in view");
            assert_eq!(Some(&s), box_scene(3, i, &p).as_ref());
            let (w, h) = (p.camera.width as usize, p.camera.height as usize);
            assert_eq!(s.depth.len(), w * h);
            let target: Vec<usize> = (0..w * h)
                .filter(|&k| s.owner[k] == Owner::Target as u8)
                .collect();
            assert!(
                target.len() > 200,
                "scene {i}: {} target pixels",
                target.len()
            );
            // Every measured target pixel lies in the true box and has depth.
            for &k in &target {
                let (u, v) = ((k % w) as f32, (k / w) as f32);
                assert!(
                    u >= s.truth_box[0]
                        && u < s.truth_box[2]
                        && v >= s.truth_box[1]
                        && v < s.truth_box[3]
                );
                assert!(s.depth[k] > 0);
            }
            // The true v0 projects inside the true box.
            let px = p.camera.project(&s.vertices[0]);
            assert!(
                px[0] >= s.truth_box[0] - 2.0 && px[0] <= s.truth_box[2] + 2.0,
                "{px:?} {:?}",
                s.truth_box
            );
            assert!((0.15..0.7).contains(&s.distance_m));
        }
    }
}
