//! Depth-to-colour alignment in software, as librealsense's `align` processing block does it
//! (`align_z_to_other`), for recordings whose depth is not aligned.
//!
//! Each valid depth pixel is seen as a square: its top-left and bottom-right corners are
//! deprojected at the pixel's depth, moved by the depth-to-colour extrinsics and projected
//! into the colour image, and every colour pixel of the rectangle between the two receives
//! the depth. Where several depth pixels land on one colour pixel the nearest depth wins.
//! Footprints that leave the colour image are dropped, as the SDK drops them. The result has
//! the colour stream's size and intrinsics and holds raw depth units, like the SDK's.
//!
//! librealsense has two implementations that differ in the last pixel, and both are here
//! ([`AlignVariant`]): the generic C++ one (`align_images`, what ARM builds of the SDK run)
//! and the SSSE3 one of x86 builds (`image_transform`, what realsense-viewer and the PyPI
//! pyrealsense2 wheel give on a PC). The SSE one clips footprints at the image border pixel
//! by pixel instead of dropping them, adds in a different order, ignores Brown-Conrady
//! coefficients on both sides, and uses only the top-left corner when the depth camera is
//! the finer one. The tests check `Sse` bit for bit against pyrealsense2 2.59.1 on the real
//! D435 recording (all 307 200 pixels equal), and `Reference` within one pixel of it.
//!
//! The corner rays of the depth image are computed once per camera and reused; the output
//! buffer is the caller's, so aligning a stream allocates nothing per frame.

use super::Point;
use super::camera::{Extrinsics, Intrinsics};

/// The depth frame given does not match its intrinsics.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("depth frame has {got} pixels, its intrinsics say {width}x{height} = {expected}")]
pub struct AlignError {
    /// Pixels in the buffer.
    pub got: usize,
    /// Width the intrinsics give.
    pub width: u32,
    /// Height the intrinsics give.
    pub height: u32,
    /// `width * height`.
    pub expected: usize,
}

/// Which of librealsense's two alignment implementations to reproduce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlignVariant {
    /// The generic C++ implementation (`align_images` in `align.cpp`; ARM builds of the SDK).
    Reference,
    /// The SSSE3 implementation of x86 builds (`sse-align.cpp`): the default, because it is
    /// the one verified bit for bit against the SDK.
    #[default]
    Sse,
}

/// Aligns depth frames to colour; keeps the depth camera's corner rays between frames.
#[derive(Debug, Default, Clone)]
pub struct Aligner {
    variant: AlignVariant,
    camera: Option<Intrinsics>,
    /// Ray of the corner (u - 0.5, v - 0.5) for u in 0..=width, v in 0..=height, row-major.
    corners: Vec<[f32; 2]>,
}

impl Aligner {
    /// An aligner of the default variant with nothing cached yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// An aligner of the given variant.
    pub fn with_variant(variant: AlignVariant) -> Self {
        Self {
            variant,
            ..Self::default()
        }
    }

    /// Aligns `depth` (raw units, `depth_camera` size, row-major) to the colour stream into
    /// `out` (resized to the colour size; 0 where no depth lands).
    pub fn align(
        &mut self,
        depth: &[u16],
        depth_camera: &Intrinsics,
        depth_scale: f32,
        depth_to_color: &Extrinsics,
        color_camera: &Intrinsics,
        out: &mut Vec<u16>,
    ) -> Result<(), AlignError> {
        let (w, h) = (depth_camera.width as usize, depth_camera.height as usize);
        if depth.len() != w * h {
            return Err(AlignError {
                got: depth.len(),
                width: depth_camera.width,
                height: depth_camera.height,
                expected: w * h,
            });
        }
        if self.camera.as_ref() != Some(depth_camera) {
            self.corners.clear();
            self.corners.reserve((w + 1) * (h + 1));
            for v in 0..=h {
                for u in 0..=w {
                    // Exactly the SDK's corner coordinates, x - 0.5 and x + 0.5.
                    let pixel = [u as f32 - 0.5, v as f32 - 0.5];
                    self.corners.push(match self.variant {
                        AlignVariant::Reference => depth_camera.ray(pixel),
                        AlignVariant::Sse => sse::corner_ray(depth_camera, pixel),
                    });
                }
            }
            self.camera = Some(*depth_camera);
        }
        let (cw, ch) = (color_camera.width as i64, color_camera.height as i64);
        out.clear();
        out.resize(color_camera.pixels(), 0);
        if self.variant == AlignVariant::Sse {
            sse::align(
                &self.corners,
                depth,
                depth_camera,
                depth_scale,
                depth_to_color,
                color_camera,
                out,
            );
            return Ok(());
        }
        let to_color = |ray: [f32; 2], z: f32| -> (i64, i64) {
            let p: Point = [z * ray[0], z * ray[1], z];
            let q = color_camera.project(&depth_to_color.transform(&p));
            // `static_cast<int>(x + 0.5f)` in the SDK: truncation toward zero, not floor.
            ((q[0] + 0.5) as i64, (q[1] + 0.5) as i64)
        };
        for y in 0..h {
            for x in 0..w {
                let raw = depth[y * w + x];
                if raw == 0 {
                    continue;
                }
                let z = depth_scale * raw as f32;
                let (x0, y0) = to_color(self.corners[y * (w + 1) + x], z);
                let (x1, y1) = to_color(self.corners[(y + 1) * (w + 1) + x + 1], z);
                if x0 < 0 || y0 < 0 || x1 >= cw || y1 >= ch {
                    continue;
                }
                for cy in y0..=y1 {
                    let row = &mut out[(cy * cw) as usize..((cy + 1) * cw) as usize];
                    for cx in x0..=x1 {
                        let o = &mut row[cx as usize];
                        if *o == 0 || raw < *o {
                            *o = raw;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// The SSSE3 path of x86 librealsense builds, in scalar code with the same operations in
/// the same order (so f32 rounding is identical).
mod sse {
    use super::*;

    /// The SDK's precomputed corner ray: pinhole, plus the *forward* inverse-Brown-Conrady
    /// polynomial for such a depth camera; other models' coefficients are not used.
    pub(super) fn corner_ray(cam: &Intrinsics, pixel: [f32; 2]) -> [f32; 2] {
        let mut x = (pixel[0] - cam.ppx) / cam.fx;
        let mut y = (pixel[1] - cam.ppy) / cam.fy;
        if cam.model == crate::cloud::camera::Distortion::InverseBrownConrady {
            let c = &cam.coeffs;
            let r2 = x * x + y * y;
            let f = 1.0 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2;
            let ux = x * f + 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
            let uy = y * f + 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
            x = ux;
            y = uy;
        }
        [x, y]
    }

    /// `rs2_fov` in degrees.
    fn fov(cam: &Intrinsics) -> [f32; 2] {
        let deg = 57.295_78_f32;
        [
            ((cam.ppx + 0.5).atan2(cam.fx) + (cam.width as f32 - (cam.ppx + 0.5)).atan2(cam.fx))
                * deg,
            ((cam.ppy + 0.5).atan2(cam.fy) + (cam.height as f32 - (cam.ppy + 0.5)).atan2(cam.fy))
                * deg,
        ]
    }

    /// `get_texture_map_sse` for one pixel: the colour pixel a depth corner lands on. No
    /// distortion is applied for any colour model teabud supports (the SDK distorts only
    /// for modified Brown-Conrady there).
    fn texture(ray: [f32; 2], raw: u16, scale: f32, to: &Intrinsics, e: &Extrinsics) -> (i32, i32) {
        let d = raw as f32 * scale;
        let (px, py) = (d * ray[0], d * ray[1]);
        let (r, t) = (&e.rotation, &e.translation);
        let x = r[0] * px + (r[3] * py + (r[6] * d + t[0]));
        let y = r[1] * px + (r[4] * py + (r[7] * d + t[1]));
        let z = r[2] * px + (r[5] * py + (r[8] * d + t[2]));
        let u = (x / z) * to.fx + to.ppx;
        let v = (y / z) * to.fy + to.ppy;
        // Truncation toward zero, as the SDK converts (checked: rounding to nearest differs
        // from its output in a third of the pixels).
        ((u + 0.5) as i32, (v + 0.5) as i32)
    }

    pub(super) fn align(
        corners: &[[f32; 2]],
        depth: &[u16],
        from: &Intrinsics,
        scale: f32,
        e: &Extrinsics,
        to: &Intrinsics,
        out: &mut [u16],
    ) {
        let (w, h) = (from.width as usize, from.height as usize);
        let (fd, ft) = (fov(from), fov(to));
        let per_angle =
            |c: &Intrinsics, f: [f32; 2]| [c.width as f32 / f[0], c.height as f32 / f[1]];
        let (pd, pt) = (per_angle(from, fd), per_angle(to, ft));
        let special = (from.width, from.height, to.width, to.height) == (640, 240, 320, 180)
            || (from.width, from.height, to.width, to.height) == (640, 480, 640, 360);
        let both_corners = pd[0] < pt[0] || pd[1] < pt[1] || special;
        let (tw, th) = (to.width as i32, to.height as i32);
        for y in 0..h {
            for x in 0..w {
                let raw = depth[y * w + x];
                if raw == 0 {
                    continue;
                }
                let (x0, y0) = texture(corners[y * (w + 1) + x], raw, scale, to, e);
                let (x1, y1) = if both_corners {
                    texture(corners[(y + 1) * (w + 1) + x + 1], raw, scale, to, e)
                } else {
                    (x0, y0)
                };
                for cy in y0.max(0)..=y1.min(th - 1) {
                    for cx in x0.max(0)..=x1.min(tw - 1) {
                        let o = &mut out[(cy * tw + cx) as usize];
                        if *o == 0 || raw < *o {
                            *o = raw;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_cameras_keep_surfaces_and_holes() {
        let cam = Intrinsics::pinhole(64, 48, 60.0, 60.0, 31.5, 23.5);
        let mut depth = vec![500u16; 64 * 48];
        for y in 20..26 {
            for x in 30..36 {
                depth[y * 64 + x] = 0;
            }
        }
        for variant in [AlignVariant::Reference, AlignVariant::Sse] {
            let mut out = Vec::new();
            Aligner::with_variant(variant)
                .align(&depth, &cam, 0.001, &Extrinsics::IDENTITY, &cam, &mut out)
                .unwrap();
            // A footprint may spill one pixel over its edge, never more.
            for y in 2..46 {
                for x in 2..62 {
                    let want = if (21..25).contains(&y) && (31..35).contains(&x) {
                        0
                    } else if (19..27).contains(&y) && (29..37).contains(&x) {
                        continue;
                    } else {
                        500
                    };
                    assert_eq!(out[y * 64 + x], want, "{variant:?}: pixel ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn the_nearest_depth_wins_and_a_short_buffer_is_an_error() {
        // A colour camera with half the focal length: 2x2 depth pixels land on one colour
        // pixel, and the smallest non-zero depth of them must win.
        let depth_cam = Intrinsics::pinhole(8, 8, 8.0, 8.0, 3.5, 3.5);
        let color_cam = Intrinsics::pinhole(4, 4, 4.0, 4.0, 1.5, 1.5);
        let mut depth = vec![900u16; 64];
        depth[2 * 8 + 2] = 500;
        depth[2 * 8 + 3] = 0;
        let mut out = Vec::new();
        let mut a = Aligner::new();
        a.align(
            &depth,
            &depth_cam,
            0.001,
            &Extrinsics::IDENTITY,
            &color_cam,
            &mut out,
        )
        .unwrap();
        assert_eq!(out.len(), 16);
        assert_eq!(out[4 + 1], 500);
        assert_eq!(out[4 + 2], 900);
        let err = a
            .align(
                &depth[..60],
                &depth_cam,
                0.001,
                &Extrinsics::IDENTITY,
                &color_cam,
                &mut out,
            )
            .unwrap_err();
        assert_eq!(err.expected, 64);
    }
}
