//! The camera model of librealsense: stream intrinsics with their lens distortion, the depth
//! scale, and the extrinsics between streams.
//!
//! [`Intrinsics::project`] and [`Intrinsics::deproject`] follow librealsense's published
//! `rs2_project_point_to_pixel` / `rs2_deproject_pixel_to_point` (`rsutil.h`) term for term, in
//! f32 as the SDK computes them, so clouds and aligned depth agree with what the SDK gives.
//! `tests/fixtures/realsense/projection.json` holds the SDK's own answers for every model
//! (written by `tools/make_realsense_fixtures.py`) and the tests compare against them.

use serde::{Deserialize, Serialize};

use super::Point;

/// Lens distortion models of librealsense (`rs2_distortion`) that teabud supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Distortion {
    /// Rectified image: no distortion (`RS2_DISTORTION_NONE`).
    #[default]
    None,
    /// Brown-Conrady (`RS2_DISTORTION_BROWN_CONRADY`): projection distorts, deprojection
    /// undistorts iteratively. D4xx colour streams report it (often with zero coefficients).
    BrownConrady,
    /// Inverse Brown-Conrady (`RS2_DISTORTION_INVERSE_BROWN_CONRADY`): the coefficients map
    /// distorted to undistorted coordinates, so projection distorts in librealsense's
    /// "modified" order (radial, then tangential on the scaled coordinates).
    InverseBrownConrady,
    /// Kannala-Brandt fisheye with four coefficients (`RS2_DISTORTION_KANNALA_BRANDT4`).
    KannalaBrandt4,
}

/// The least focal length per pixel of image size: half the size over tan(85 degrees).
const MIN_FOCAL_PER_PIXEL: f32 = 0.5 / 11.430;

/// Intrinsics of one video stream, as `rs2_intrinsics`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (pixel centres are at integer coordinates).
    pub ppx: f32,
    /// Principal point y, pixels.
    pub ppy: f32,
    /// Distortion model.
    pub model: Distortion,
    /// The five distortion coefficients, librealsense's order (k1, k2, p1, p2, k3 for
    /// Brown-Conrady; k1..k4 then 0 for Kannala-Brandt4).
    pub coeffs: [f32; 5],
}

/// A bad camera model value, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("camera model: {field}: {problem}")]
pub struct CameraError {
    /// The offending field, e.g. `depth.fx`.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

fn bad(field: &str, problem: impl Into<String>) -> CameraError {
    CameraError {
        field: field.to_string(),
        problem: problem.into(),
    }
}

impl Intrinsics {
    /// A pinhole camera without distortion.
    pub fn pinhole(width: u32, height: u32, fx: f32, fy: f32, ppx: f32, ppy: f32) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            ppx,
            ppy,
            model: Distortion::None,
            coeffs: [0.0; 5],
        }
    }

    /// Checks the values; `name` prefixes the field in the error (`"color"`, `"depth"`).
    pub fn validate(&self, name: &str) -> Result<(), CameraError> {
        let f = |field: &str| format!("{name}.{field}");
        if self.width == 0 || self.height == 0 {
            return Err(bad(&f("width/height"), "image size must be positive"));
        }
        for (field, v, size) in [("fx", self.fx, self.width), ("fy", self.fy, self.height)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    &f(field),
                    format!("focal length must be positive, got {v}"),
                ));
            }
            // A focal length this short gives a field of view over 170 degrees (no D4xx
            // stream comes near), and points kilometres wide from a pixel's depth.
            let least = size as f32 * MIN_FOCAL_PER_PIXEL;
            if v < least {
                return Err(bad(
                    &f(field),
                    format!(
                        "focal length {v} px is below {least:.1} px: a field of view over 170 degrees"
                    ),
                ));
            }
        }
        for (field, v) in [("ppx", self.ppx), ("ppy", self.ppy)] {
            if !v.is_finite() {
                return Err(bad(&f(field), format!("must be finite, got {v}")));
            }
        }
        if let Some(c) = self.coeffs.iter().find(|c| !c.is_finite()) {
            return Err(bad(&f("coeffs"), format!("must be finite, got {c}")));
        }
        Ok(())
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The pixel a camera-frame point projects to (`rs2_project_point_to_pixel`).
    pub fn project(&self, point: &Point) -> [f32; 2] {
        let mut x = point[0] / point[2];
        let mut y = point[1] / point[2];
        let c = &self.coeffs;
        match self.model {
            Distortion::None => {}
            Distortion::InverseBrownConrady => {
                let r2 = x * x + y * y;
                let f = 1.0 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2;
                x *= f;
                y *= f;
                let dx = x + 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
                let dy = y + 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
                x = dx;
                y = dy;
            }
            Distortion::BrownConrady => {
                let r2 = x * x + y * y;
                let f = 1.0 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2;
                let dx = x * f + 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
                let dy = y * f + 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
                x = dx;
                y = dy;
            }
            Distortion::KannalaBrandt4 => {
                let r = (x * x + y * y).sqrt().max(f32::EPSILON);
                let theta = r.atan();
                let t2 = theta * theta;
                let series = 1.0 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3])));
                let rd = theta * series;
                x *= rd / r;
                y *= rd / r;
            }
        }
        [x * self.fx + self.ppx, y * self.fy + self.ppy]
    }

    /// The normalised ray (x/z, y/z) through a pixel: `rs2_deproject_pixel_to_point` at unit
    /// depth.
    pub fn ray(&self, pixel: [f32; 2]) -> [f32; 2] {
        let mut x = (pixel[0] - self.ppx) / self.fx;
        let mut y = (pixel[1] - self.ppy) / self.fy;
        let (xo, yo) = (x, y);
        let c = &self.coeffs;
        // With all coefficients zero the Brown-Conrady iterations return their start exactly
        // (not so Kannala-Brandt, which is a fisheye even then).
        let brown = matches!(
            self.model,
            Distortion::BrownConrady | Distortion::InverseBrownConrady
        );
        let model = if brown && c.iter().all(|&k| k == 0.0) {
            Distortion::None
        } else {
            self.model
        };
        match model {
            Distortion::None => {}
            // Both Brown-Conrady flavours undistort by the SDK's fixed 10 iterations.
            Distortion::InverseBrownConrady => {
                for _ in 0..10 {
                    let r2 = x * x + y * y;
                    let icdist = 1.0 / (1.0 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2);
                    let xq = x / icdist;
                    let yq = y / icdist;
                    let delta_x = 2.0 * c[2] * xq * yq + c[3] * (r2 + 2.0 * xq * xq);
                    let delta_y = 2.0 * c[3] * xq * yq + c[2] * (r2 + 2.0 * yq * yq);
                    x = (xo - delta_x) * icdist;
                    y = (yo - delta_y) * icdist;
                }
            }
            Distortion::BrownConrady => {
                for _ in 0..10 {
                    let r2 = x * x + y * y;
                    let icdist = 1.0 / (1.0 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2);
                    let delta_x = 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
                    let delta_y = 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
                    x = (xo - delta_x) * icdist;
                    y = (yo - delta_y) * icdist;
                }
            }
            Distortion::KannalaBrandt4 => {
                let rd = (x * x + y * y).sqrt().max(f32::EPSILON);
                let mut theta = rd;
                let mut t2 = rd * rd;
                for _ in 0..4 {
                    let f =
                        theta * (1.0 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3])))) - rd;
                    if f.abs() < f32::EPSILON {
                        break;
                    }
                    let df = 1.0
                        + t2 * (3.0 * c[0]
                            + t2 * (5.0 * c[1] + t2 * (7.0 * c[2] + 9.0 * t2 * c[3])));
                    theta -= f / df;
                    t2 = theta * theta;
                }
                let r = theta.tan();
                x *= r / rd;
                y *= r / rd;
            }
        }
        [x, y]
    }

    /// The camera-frame point at `depth` metres (z) seen through `pixel`
    /// (`rs2_deproject_pixel_to_point`).
    pub fn deproject(&self, pixel: [f32; 2], depth: f32) -> Point {
        let [x, y] = self.ray(pixel);
        [depth * x, depth * y, depth]
    }

    /// Fills `rays` with the ray of every pixel centre, row-major (`width * height` entries):
    /// the per-pixel undistortion done once per camera instead of once per point.
    pub fn ray_table(&self, rays: &mut Vec<[f32; 2]>) {
        rays.clear();
        rays.reserve(self.pixels());
        for v in 0..self.height {
            for u in 0..self.width {
                rays.push(self.ray([u as f32, v as f32]));
            }
        }
    }
}

/// A rigid transform between two streams' frames, as `rs2_extrinsics`: `to = R * from + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrinsics {
    /// Rotation, **column-major** as librealsense stores it.
    pub rotation: [f32; 9],
    /// Translation, metres.
    pub translation: [f32; 3],
}

impl Default for Extrinsics {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Extrinsics {
    /// No motion.
    pub const IDENTITY: Self = Self {
        rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        translation: [0.0; 3],
    };

    /// Moves a point (`rs2_transform_point_to_point`).
    #[inline]
    pub fn transform(&self, p: &Point) -> Point {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0] * p[0] + r[3] * p[1] + r[6] * p[2] + t[0],
            r[1] * p[0] + r[4] * p[1] + r[7] * p[2] + t[1],
            r[2] * p[0] + r[5] * p[1] + r[8] * p[2] + t[2],
        ]
    }

    /// Checks that the rotation is a proper rotation (orthonormal within 1e-3, det +1) and
    /// every value finite; `name` prefixes the field in the error.
    pub fn validate(&self, name: &str) -> Result<(), CameraError> {
        if self
            .rotation
            .iter()
            .chain(&self.translation)
            .any(|v| !v.is_finite())
        {
            return Err(bad(
                &format!("{name}.rotation/translation"),
                "values must be finite",
            ));
        }
        let m = nalgebra::Matrix3::from_column_slice(&self.rotation.map(f64::from));
        let err = (m.transpose() * m - nalgebra::Matrix3::identity())
            .abs()
            .max();
        if err > 1e-3 || m.determinant() < 0.0 {
            return Err(bad(
                &format!("{name}.rotation"),
                format!(
                    "not a proper rotation (|R^T R - I| = {err:.2e}, det = {:.4})",
                    m.determinant()
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(model: Distortion, coeffs: [f32; 5]) -> Intrinsics {
        Intrinsics {
            model,
            coeffs,
            ..Intrinsics::pinhole(640, 480, 615.0, 615.5, 321.0, 238.0)
        }
    }

    #[test]
    fn every_model_round_trips_within_a_hundredth_of_a_pixel() {
        let models = [
            with(Distortion::None, [0.0; 5]),
            with(
                Distortion::BrownConrady,
                [0.12, -0.25, 0.0012, -0.0008, 0.09],
            ),
            with(
                Distortion::InverseBrownConrady,
                [-0.055, 0.065, 0.0007, 0.0011, -0.021],
            ),
            with(
                Distortion::KannalaBrandt4,
                [-0.0047, 0.0389, -0.0367, 0.0059, 0.0],
            ),
        ];
        for cam in models {
            let mut worst = 0.0f32;
            for v in (0..480).step_by(16) {
                for u in (0..640).step_by(16) {
                    let px = [u as f32 + 0.25, v as f32 + 0.75];
                    let p = cam.deproject(px, 0.4);
                    let back = cam.project(&p);
                    worst = worst.max((back[0] - px[0]).abs().max((back[1] - px[1]).abs()));
                }
            }
            assert!(worst < 0.01, "{:?}: worst round trip {worst} px", cam.model);
        }
    }

    #[test]
    fn extrinsics_are_column_major_like_librealsense() {
        // 90 degrees about z: x -> y. Column-major: first column is R * e_x = e_y.
        let e = Extrinsics {
            rotation: [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            translation: [0.0, 0.0, 1.0],
        };
        assert_eq!(e.transform(&[1.0, 0.0, 0.0]), [0.0, 1.0, 1.0]);
        assert!(e.validate("t").is_ok());
        let mirror = Extrinsics {
            rotation: [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            ..e
        };
        assert!(
            mirror
                .validate("depth_to_color")
                .unwrap_err()
                .to_string()
                .contains("depth_to_color.rotation")
        );
    }

    #[test]
    fn bad_intrinsics_name_the_field() {
        let mut cam = Intrinsics::pinhole(640, 480, 615.0, 615.0, 320.0, 240.0);
        cam.fy = 0.0;
        assert!(
            cam.validate("color")
                .unwrap_err()
                .to_string()
                .contains("color.fy")
        );
        cam.fy = 615.0;
        cam.coeffs[2] = f32::NAN;
        assert!(
            cam.validate("depth")
                .unwrap_err()
                .to_string()
                .contains("depth.coeffs")
        );
        // Positive but absurd: a field of view near 180 degrees.
        cam.coeffs[2] = 0.0;
        cam.fx = 1e-30;
        let e = cam.validate("color").unwrap_err().to_string();
        assert!(e.contains("color.fx") && e.contains("170 degrees"), "{e}");
        // A wide lens is fine (fx = 28 px at 640: 170 degrees).
        cam.fx = 30.0;
        assert!(cam.validate("color").is_ok());
    }
}
