//! Synthetic tea-field recordings: a row of tea bushes with BL1 shoots, seen by a D435-like
//! RGB-D camera moving along it as the robot does, with ground truth for every bud.
//!
//! The world (metres, z up): a row along x, 0.8 m wide, its canopy a bumpy surface near
//! z = 0 (leaf-sized bumps, 2 cm high) coloured as foliage with a procedural texture; the
//! ground 0.6 m below beside the row. On the canopy stand BL1 shoots (the buds to pick, the
//! same shoot geometry as [`super::shoot`]), about 80 per square metre, their stems rising
//! from the canopy, tilted up to 25 degrees; between them older leaves (blades 1.6-2.2 times
//! a young leaf, darker, lying flatter) and their stems as distractors.
//!
//! The camera: 640 x 480 colour with depth aligned to it (fx = fy = 615 px, a D435's colour
//! stream), looking across the row and down at 35-55 degrees from 0.4 m, so buds are 0.2 to
//! 0.6 m away; it moves 10 mm per frame along the row (0.3 m/s at 30 fps) with a few mm of
//! vibration. Depth is measured with the noise model of [`super::clouds`] (noise growing with
//! the square of the distance, 1 mm quantisation, dropouts at edges and on stems, flying
//! pixels); colour is the albedo of each surface, lit by a sun whose direction and strength
//! change per recording and slowly per frame (Lambert shading from the surface normals),
//! with sensor noise.
//!
//! Ground truth per frame, per bud: its pixel box (of its visible pixels), the share of its
//! pixels not hidden by something in front (`visible`), and v0..v3 in the camera frame.

use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::clouds::measure;
use super::shoot::{Part, Shoot};
use super::style::{Style, StyleFamily, uniform};
use crate::cloud::Point;
use crate::cloud::camera::Intrinsics;

/// Half width of the row, metres.
const ROW_HALF_WIDTH: f64 = 0.4;
/// Range of the camera's look-down angle, degrees.
pub const ELEVATION_DEG: (f64, f64) = (35.0, 55.0);
/// The ground beside the row, metres below the canopy.
const GROUND_Z: f64 = -0.6;
/// Shade of a pixel whose normal the depth does not give (an edge).
const FLAT_SHADE: f64 = 0.6;

/// Settings of a recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneParams {
    /// The camera (depth aligned to it).
    pub camera: Intrinsics,
    /// Depth noise (one sigma) at 0.35 m, millimetres.
    pub noise_mm: f64,
    /// Depth unit, metres.
    pub depth_unit_m: f64,
    /// BL1 shoots per square metre of canopy.
    pub buds_per_m2: f64,
    /// Camera travel per frame, metres.
    pub step_m: f64,
    /// Distance from the camera to the canopy point at the image centre, metres.
    pub view_distance_m: f64,
    /// The family each recording's look (colours, texture, light, clutter, shoot shapes)
    /// is drawn from.
    pub style: StyleFamily,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            camera: Intrinsics::pinhole(640, 480, 615.0, 615.0, 319.5, 239.5),
            noise_mm: 1.0,
            depth_unit_m: 0.001,
            buds_per_m2: 80.0,
            step_m: 0.01,
            view_distance_m: 0.4,
            style: StyleFamily::Classic,
        }
    }
}

/// One object standing in the scene.
#[derive(Debug, Clone)]
struct Object {
    shoot: Shoot,
    /// Local (mm, origin at v0, +z growth) to world rotation.
    rot: Rotation3<f64>,
    /// World position of v0, metres.
    v0: Vector3<f64>,
    /// A BL1 shoot to pick (else an older leaf, a distractor).
    bud: bool,
    /// Albedo tint multipliers.
    tint: [f64; 3],
}

impl Object {
    fn world(&self, local_mm: &Vector3<f64>) -> Vector3<f64> {
        self.v0 + self.rot * local_mm * 1e-3
    }
}

/// Truth of one bud in one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BudTruth {
    /// The bud's id in the recording (the same bud keeps it across frames).
    pub id: u32,
    /// Class index (0: BL1).
    pub class: u32,
    /// Box of its visible pixels `[x1, y1, x2, y2]`, pixel edges.
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
    /// Share of its pixels the camera sees (0..1): those not hidden by something in front,
    /// over all it would cover, the ones beyond the image border included (a bud the border
    /// cuts to a few pixels is not "fully visible").
    pub visible: f64,
    /// Visible pixels.
    pub pixels: usize,
    /// The box touches the image border (the bud may be cut off by it).
    pub truncated: bool,
    /// v0 (bifurcation), v1 (stem end), v2 (bud tip), v3 (leaf tip), metres, camera frame.
    pub vertices: [Point; 4],
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFrame {
    /// Depth, raw units, row-major, 0 where nothing was measured.
    pub depth: Vec<u16>,
    /// Colour, RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Per pixel: 0 for canopy and ground, 1 + index of the object in front otherwise.
    pub owner: Vec<u32>,
    /// The buds in view.
    pub buds: Vec<BudTruth>,
    /// World-up in the camera frame.
    pub up: [f64; 3],
    /// Timestamp, ms (30 fps).
    pub timestamp_ms: f64,
}

/// A recording: the row and the camera's path along it.
#[derive(Debug, Clone)]
pub struct Scene {
    params: SceneParams,
    style: Style,
    seed: u64,
    objects: Vec<Object>,
    elevation: f64,
    sun: Vector3<f64>,
    canopy_phase: [f64; 4],
    start_x: f64,
}

/// Canopy height at (x, y), metres: leaf-sized bumps on a gentle swell.
fn canopy(phase: &[f64; 4], x: f64, y: f64) -> f64 {
    0.012 * (x * 9.0 + phase[0]).sin() * (y * 7.0 + phase[1]).cos()
        + 0.006 * (x * 41.0 + phase[2]).sin() * (y * 37.0 + phase[3]).sin()
        - 0.03 * (y / ROW_HALF_WIDTH).powi(2)
}

impl Scene {
    /// The recording of `seed`, long enough for `frames` frames.
    pub fn new(seed: u64, frames: usize, params: &SceneParams) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0xA076_1D64_78BD_642F) ^ 0x5EED);
        // The style and the shapes it scales come from a stream of their own, so that the
        // classic family's recordings are the same as before styles existed.
        let mut style_rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9) ^ 0x57_11E);
        let style = Style::draw(params.style, &mut style_rng);
        let canopy_phase = [0, 1, 2, 3].map(|_| rng.random_range(0.0..std::f64::consts::TAU));
        let elevation = rng
            .random_range(ELEVATION_DEG.0..ELEVATION_DEG.1)
            .to_radians();
        let az: f64 = rng.random_range(-60.0f64..60.0).to_radians();
        let sun_el: f64 = rng.random_range(30.0f64..80.0).to_radians();
        let sun = Vector3::new(
            az.sin() * sun_el.cos(),
            -az.cos() * sun_el.cos(),
            sun_el.sin(),
        );
        let length = frames as f64 * params.step_m + 1.0;
        let start_x = 0.0;
        let area = length * 2.0 * ROW_HALF_WIDTH;
        let mut objects = Vec::new();
        let n_buds = (params.buds_per_m2 * area).round() as usize;
        let n_old = (style.old_leaves_per_m2 * area).round() as usize;
        for k in 0..n_buds + n_old {
            let bud = k < n_buds;
            let mut shoot = Shoot::random(&mut rng);
            shoot.bud_r *= uniform(&mut style_rng, style.bud_radius_scale);
            shoot.leaf_width *= uniform(&mut style_rng, style.leaf_width_scale);
            if !bud {
                let s = rng.random_range(style.old_leaf_scale.0..style.old_leaf_scale.1);
                shoot.leaf_len *= s;
                shoot.leaf_width *= s;
                shoot.bud_len = 1.0;
                shoot.bud_r = shoot.stem_r;
            }
            let x = rng.random_range(start_x - 0.5..start_x + length - 0.5);
            let y = rng.random_range(-ROW_HALF_WIDTH * 0.9..ROW_HALF_WIDTH * 0.9);
            let spin = Rotation3::from_axis_angle(
                &Vector3::z_axis(),
                rng.random_range(0.0..std::f64::consts::TAU),
            );
            let tilt_max = if bud { 25.0f64 } else { 70.0 };
            let ta: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let tilt = Rotation3::from_axis_angle(
                &Unit::new_normalize(Vector3::new(ta.cos(), ta.sin(), 0.0)),
                rng.random_range(0.0..tilt_max).to_radians(),
            );
            let rot = tilt * spin;
            // A young shoot stands out of the plucking surface: the lower end of its stem
            // segment where it leaves the foliage, 0-10 mm above the local canopy height (the
            // canopy's leaf-sized bumps are up to 18 mm); an older leaf lies on it.
            let axis = rot * Vector3::z();
            let ground = canopy(&canopy_phase, x, y);
            let lift = if bud {
                rng.random_range(0.0..0.010)
            } else {
                rng.random_range(-0.004..0.004)
            };
            let v0 = Vector3::new(x, y, ground + lift) + axis * (shoot.stem_len * 1e-3);
            let g = rng.random_range(0.85..1.15);
            let tint = [
                g * rng.random_range(0.9..1.1),
                g,
                g * rng.random_range(0.9..1.1),
            ];
            objects.push(Object {
                shoot,
                rot,
                v0,
                bud,
                tint,
            });
        }
        Self {
            params: *params,
            style,
            seed,
            objects,
            elevation,
            sun,
            canopy_phase,
            start_x,
        }
    }

    /// Number of BL1 shoots in the row.
    pub fn buds(&self) -> usize {
        self.objects.iter().filter(|o| o.bud).count()
    }

    /// Whether a [`SceneFrame::owner`] value is a BL1 shoot (else an older leaf, or 0: the
    /// canopy and ground).
    pub fn is_bud(&self, owner: u32) -> bool {
        owner > 0 && self.objects.get(owner as usize - 1).is_some_and(|o| o.bud)
    }

    /// The camera of frame `index`: position and its right, down, forward axes (world).
    fn camera(&self, index: usize, rng: &mut impl Rng) -> (Vector3<f64>, [Vector3<f64>; 3]) {
        let x = self.start_x + index as f64 * self.params.step_m;
        let pitch = self.elevation + rng.random_range(-0.3f64..0.3).to_radians();
        let yaw: f64 = rng.random_range(-0.5f64..0.5).to_radians();
        // Looking across the row (+y) and down.
        let fwd = Vector3::new(
            yaw.sin() * pitch.cos(),
            yaw.cos() * pitch.cos(),
            -pitch.sin(),
        );
        let right = Vector3::new(yaw.cos(), -yaw.sin(), 0.0);
        let down = fwd.cross(&right);
        let target = Vector3::new(x, 0.0, canopy(&self.canopy_phase, x, 0.0));
        let jitter = Vector3::new(
            rng.random_range(-0.002..0.002),
            rng.random_range(-0.002..0.002),
            rng.random_range(-0.002..0.002),
        );
        (
            target - fwd * self.params.view_distance_m + jitter,
            [right, down, fwd],
        )
    }

    /// Renders frame `index` (deterministic: the same seed and index give the same frame).
    pub fn render(&self, index: usize) -> SceneFrame {
        let p = &self.params;
        let st = &self.style;
        let cam = p.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.seed ^ (index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let (c, [right, down, fwd]) = self.camera(index, &mut rng);
        let to_cam = |wp: &Vector3<f64>| {
            let d = wp - c;
            Vector3::new(right.dot(&d), down.dot(&d), fwd.dot(&d))
        };
        // Per pixel: depth (z), part, owner, world point, albedo.
        let mut zbuf = vec![(f64::INFINITY, Part::Leaf); w * h];
        let mut owner = vec![0u32; w * h];
        let mut albedo = vec![[0.0f64; 3]; w * h];
        // Canopy and ground, ray cast per pixel.
        for v in 0..h {
            for u in 0..w {
                let r = cam.ray([u as f32, v as f32]);
                let dir = right * f64::from(r[0]) + down * f64::from(r[1]) + fwd;
                if dir.z >= -1e-6 {
                    continue;
                }
                // Fixed-point iteration onto the canopy height field.
                let mut t = (0.0 - c.z) / dir.z;
                let mut hit = None;
                for _ in 0..6 {
                    let q = c + dir * t;
                    if q.y.abs() > ROW_HALF_WIDTH {
                        break;
                    }
                    t = (canopy(&self.canopy_phase, q.x, q.y) - c.z) / dir.z;
                    hit = Some(c + dir * t);
                }
                let (q, color) = match hit {
                    Some(q) if q.y.abs() <= ROW_HALF_WIDTH => {
                        let tex = st.texture(&q);
                        (
                            q,
                            [0, 1, 2].map(|a| st.canopy[a] + st.canopy_texture[a] * tex),
                        )
                    }
                    _ => {
                        let t = (GROUND_Z - c.z) / dir.z;
                        let q = c + dir * t;
                        let tex = st.texture(&(q * 0.5));
                        let g = st.ground;
                        (q, [g[0] + 0.1 * tex, g[1] + 0.08 * tex, g[2] + 0.05 * tex])
                    }
                };
                let z = to_cam(&q).z;
                if z > 0.05 {
                    zbuf[v * w + u] = (z, Part::Leaf);
                    albedo[v * w + u] = color;
                }
            }
        }
        // Shoots and old leaves in view, splatted front to back by a z-buffer.
        let mut samples = Vec::new();
        // Per bud: the pixels it covers in the image, and how many it would cover beyond it.
        let mut covered: Vec<(u32, Vec<u32>, usize)> = Vec::new();
        let mut outside: Vec<(i64, i64)> = Vec::new();
        for (k, o) in self.objects.iter().enumerate() {
            let cc = to_cam(&o.v0);
            if cc.z < 0.1 || cc.z > 1.2 {
                continue;
            }
            let px = cam.project(&[cc.x as f32, cc.y as f32, cc.z as f32]);
            let margin = 80.0 / cc.z as f32 * 0.2;
            if px[0] < -margin
                || px[1] < -margin
                || px[0] > w as f32 + margin
                || px[1] > h as f32 + margin
            {
                continue;
            }
            let spacing_mm = 0.4 * (cc.z - 0.06).max(0.05) / f64::from(cam.fx) * 1e3;
            o.shoot.sample(spacing_mm, &mut samples);
            let mut mine = Vec::new();
            outside.clear();
            for (lp, part) in &samples {
                if !o.bud && *part == Part::Bud {
                    continue;
                }
                let wp = o.world(lp);
                let q = to_cam(&wp);
                if q.z <= 0.05 {
                    continue;
                }
                let pr = cam.project(&[q.x as f32, q.y as f32, q.z as f32]);
                let (uu, vv) = (pr[0].round() as i64, pr[1].round() as i64);
                if uu < 0 || vv < 0 || uu >= w as i64 || vv >= h as i64 {
                    if o.bud {
                        outside.push((uu, vv));
                    }
                    continue;
                }
                let i = vv as usize * w + uu as usize;
                if o.bud {
                    mine.push(i as u32);
                }
                if q.z < zbuf[i].0 {
                    zbuf[i] = (q.z, *part);
                    owner[i] = k as u32 + 1;
                    let base = match (part, o.bud) {
                        (Part::Bud, _) => st.bud,
                        (Part::Leaf, true) => st.young_leaf,
                        (Part::Leaf, false) => st.old_leaf,
                        (Part::Stem, true) => st.young_stem,
                        (Part::Stem, false) => st.old_stem,
                    };
                    let tex = 0.9 + 0.2 * st.texture(&(wp * 3.0));
                    albedo[i] = [0, 1, 2].map(|a| base[a] * o.tint[a] * tex);
                }
            }
            if o.bud {
                mine.sort_unstable();
                mine.dedup();
                outside.sort_unstable();
                outside.dedup();
                covered.push((k as u32 + 1, mine, outside.len()));
            }
        }
        // Colour: Lambert shading from normals of the ideal depth.
        let light = Vector3::new(
            right.dot(&self.sun),
            down.dot(&self.sun),
            fwd.dot(&self.sun),
        );
        let strength = 0.95 + 0.25 * ((index as f64) * 0.05 + self.seed as f64).sin();
        let point = |u: usize, v: usize| {
            let z = zbuf[v * w + u].0;
            let r = cam.ray([u as f32, v as f32]);
            Vector3::new(f64::from(r[0]) * z, f64::from(r[1]) * z, z)
        };
        let mut rgb = vec![0u8; w * h * 3];
        let noise = rand_distr::Normal::new(0.0, st.color_noise.max(1e-9)).expect("finite noise");
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let shade = if zbuf[i].0.is_finite() && u + 1 < w && v + 1 < h {
                    let (p0, pu, pv) = (point(u, v), point(u + 1, v), point(u, v + 1));
                    let n = (pu - p0).cross(&(pv - p0));
                    match n.try_normalize(1e-12) {
                        Some(n) if (pu - p0).norm() < 0.01 && (pv - p0).norm() < 0.01 => {
                            // Facing the camera (normals point to negative z).
                            let n = if n.z > 0.0 { -n } else { n };
                            st.ambient + st.diffuse * n.dot(&light).abs()
                        }
                        _ => FLAT_SHADE,
                    }
                } else {
                    FLAT_SHADE
                };
                for a in 0..3 {
                    let x = albedo[i][a] * shade * strength * 255.0
                        + rand_distr::Distribution::sample(&noise, &mut rng);
                    rgb[i * 3 + a] = x.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        // Truth from the ideal z-buffer (before dropouts).
        let mut visible_px: Vec<(u32, Vec<u32>)> = Vec::new();
        let mut buds = Vec::new();
        for (id, mine, beyond) in covered {
            let vis: Vec<u32> = mine
                .iter()
                .copied()
                .filter(|&i| owner[i as usize] == id)
                .collect();
            if vis.is_empty() {
                continue;
            }
            let mut b = [
                f32::INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NEG_INFINITY,
            ];
            for &i in &vis {
                let (uu, vv) = ((i as usize % w) as f32, (i as usize / w) as f32);
                b = [
                    b[0].min(uu),
                    b[1].min(vv),
                    b[2].max(uu + 1.0),
                    b[3].max(vv + 1.0),
                ];
            }
            let o = &self.objects[id as usize - 1];
            let vertices = o.shoot.vertices().map(|lv| {
                let q = to_cam(&o.world(&lv));
                [q.x as f32, q.y as f32, q.z as f32]
            });
            buds.push(BudTruth {
                id,
                class: 0,
                bbox: b,
                visible: vis.len() as f64 / (mine.len() + beyond) as f64,
                pixels: vis.len(),
                truncated: b[0] <= 0.0 || b[1] <= 0.0 || b[2] >= w as f32 || b[3] >= h as f32,
                vertices,
            });
            visible_px.push((id, vis));
        }
        // Depth as the camera measures it.
        let mut depth = vec![0u16; w * h];
        measure(
            &zbuf,
            w,
            h,
            p.noise_mm,
            p.depth_unit_m,
            &mut rng,
            |x, y, zm, _| {
                depth[y * w + x] = (zm / p.depth_unit_m).round().min(f64::from(u16::MAX)) as u16;
            },
        );
        let up = [right.z, down.z, fwd.z];
        SceneFrame {
            depth,
            rgb,
            owner,
            buds,
            up,
            timestamp_ms: index as f64 * 1000.0 / 30.0,
        }
    }
}
