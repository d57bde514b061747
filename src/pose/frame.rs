//! The bud's coordinate frame (paper section 2.2.2) and its comparison with ground truth.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::cloud::Point;

/// A 6-DOF pose in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Origin (v0, the bifurcation), metres.
    pub origin: Vector3<f64>,
    /// Columns X, Y, Z of the bud frame in camera coordinates; a proper rotation (det +1)
    /// that maps bud-frame vectors to the camera frame.
    pub rotation: Rotation3<f64>,
}

impl Pose {
    /// The frame from an origin, a growth direction `z` and a hint for X (the normal of the
    /// bud-leaf plane). X is made orthogonal to Z; when the hint is (nearly) parallel to Z or
    /// zero, any X orthogonal to Z is chosen, so the result is always a proper rotation.
    /// Returns `None` only when `z` is zero or not finite.
    pub fn from_axes(origin: Vector3<f64>, z: Vector3<f64>, x_hint: Vector3<f64>) -> Option<Self> {
        let zn = z.norm();
        if !(zn > 1e-12 && zn.is_finite()) {
            return None;
        }
        let z = z / zn;
        let mut x = x_hint - z * x_hint.dot(&z);
        let xn = x.norm();
        if !(xn.is_finite() && xn > 1e-9 * x_hint.norm() && xn > 1e-15) {
            // Fall back to the camera axis least aligned with Z.
            let a = if z.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            x = a - z * a.dot(&z);
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let m = Matrix3::from_columns(&[x, y, z]);
        Some(Self {
            origin,
            rotation: Rotation3::from_matrix_unchecked(m),
        })
    }

    /// The frame of a vertex set as the paper defines it: origin v0, Z = unit(v0 - v1),
    /// X = normal of the plane (v0, v2, v3).
    pub fn from_vertices(v: &[Point]) -> Option<Self> {
        let p = |i: usize| Vector3::new(v[i][0] as f64, v[i][1] as f64, v[i][2] as f64);
        let (v0, v1, v2, v3) = (p(0), p(1), p(2), p(3));
        Self::from_axes(v0, v0 - v1, (v2 - v0).cross(&(v3 - v0)))
    }

    /// The X axis (normal of the bud-leaf plane).
    pub fn x(&self) -> Vector3<f64> {
        self.rotation.matrix().column(0).into()
    }

    /// The Z axis (growth direction).
    pub fn z(&self) -> Vector3<f64> {
        self.rotation.matrix().column(2).into()
    }

    /// The rotation as a unit quaternion.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&self.rotation)
    }

    /// The picking point: `distance` metres down the stem from the origin.
    pub fn picking_point(&self, distance: f64) -> Vector3<f64> {
        self.origin - self.z() * distance
    }
}

/// Errors of an estimated pose against the true vertices (`docs/pose.md`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Deviation {
    /// Angle between estimated and true Z, degrees.
    pub z_deg: f64,
    /// Distance between estimated and true origins, metres.
    pub origin_m: f64,
    /// Angle between the X axes as lines (sign-free), degrees.
    pub plane_deg: f64,
    /// Whether X points to the same side as the true X (the leaf on the same side).
    pub x_same_side: bool,
}

/// Z-axis error bound of a correct pose, degrees.
pub const CORRECT_Z_DEG: f64 = 15.0;
/// Origin error bound of a correct pose, metres.
pub const CORRECT_ORIGIN_M: f64 = 0.005;

impl Deviation {
    /// Compares `est` with the pose of the true vertices.
    pub fn between(est: &Pose, truth: &Pose) -> Self {
        let ang = |c: f64| c.clamp(-1.0, 1.0).acos().to_degrees();
        Self {
            z_deg: ang(est.z().dot(&truth.z())),
            origin_m: (est.origin - truth.origin).norm(),
            plane_deg: ang(est.x().dot(&truth.x()).abs()),
            x_same_side: est.x().dot(&truth.x()) > 0.0,
        }
    }

    /// Z error <= 15 degrees and origin error <= 5 mm.
    pub fn correct(&self) -> bool {
        self.z_deg <= CORRECT_Z_DEG && self.origin_m <= CORRECT_ORIGIN_M
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn always_a_proper_rotation() {
        let mut s = 1u64;
        let mut r = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        for i in 0..2000 {
            let z = Vector3::new(r(), r(), r());
            // Hints parallel to Z, zero, tiny and random.
            let hint = match i % 4 {
                0 => z * 3.0,
                1 => Vector3::zeros(),
                2 => Vector3::new(r(), r(), r()) * 1e-20,
                _ => Vector3::new(r(), r(), r()),
            };
            let p = Pose::from_axes(Vector3::zeros(), z, hint).unwrap();
            let m = p.rotation.matrix();
            assert!((m.determinant() - 1.0).abs() < 1e-9, "{m}");
            assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-9);
            assert!((p.z() - z.normalize()).norm() < 1e-9);
            let q = p.quaternion();
            assert!((q.to_rotation_matrix().matrix() - m).norm() < 1e-9);
        }
        assert!(Pose::from_axes(Vector3::zeros(), Vector3::zeros(), Vector3::x()).is_none());
    }

    #[test]
    fn frame_of_vertices_and_errors() {
        // Stem along -y (so Z = +y... growth up the image is -y; here v1 below v0 in +y).
        let v = [
            [0.0, 0.0, 0.3],
            [0.0, 0.01, 0.3],
            [0.005, -0.01, 0.3],
            [-0.005, -0.01, 0.3],
        ];
        let p = Pose::from_vertices(&v).unwrap();
        assert!((p.z() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-6);
        // Plane of v0, v2, v3 is z = 0.3: its normal is the camera's z.
        assert!((p.x().z.abs() - 1.0).abs() < 1e-6);
        let pp = p.picking_point(0.005);
        assert!((pp - Vector3::new(0.0, 0.005, 0.3)).norm() < 1e-6);
        let e = Deviation::between(&p, &p);
        assert!(e.z_deg < 1e-3 && e.origin_m < 1e-9 && e.plane_deg < 1e-3 && e.correct());
        // X flipped is the same plane.
        let flipped = Pose::from_axes(p.origin, p.z(), -p.x()).unwrap();
        assert!(Deviation::between(&flipped, &p).plane_deg < 1e-3);
    }
}
