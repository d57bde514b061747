//! Principal axes of a cloud, and the PCA pose baseline the paper did not compare against.
//!
//! The baseline (as Li et al. use it for the growth direction): Z is the cloud's principal
//! axis, oriented from the sparse tail (the stem) towards the bulk (bud and leaf), told by the
//! sign of the third moment along the axis; X is the axis of least spread; the origin is the
//! centroid.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use super::frame::Pose;
use crate::cloud::Point;

/// Centroid and principal axes of a cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axes {
    /// Mean of the points.
    pub centroid: Vector3<f64>,
    /// Variances along the axes, largest first (m^2).
    pub variances: [f64; 3],
    /// Unit axes, in the order of `variances`.
    pub axes: [Vector3<f64>; 3],
}

/// The principal axes of `points` (not empty, finite).
pub fn principal_axes(points: &[Point]) -> Axes {
    let n = points.len().max(1) as f64;
    let mut c = Vector3::zeros();
    for p in points {
        c += Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    }
    c /= n;
    let mut m = Matrix3::zeros();
    for p in points {
        let d = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - c;
        m += d * d.transpose();
    }
    m /= n;
    let e = SymmetricEigen::new(m);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
    // Eigenvector signs are arbitrary, and rounding (a shuffled cloud) could flip them: make
    // each axis's largest component positive.
    let axis = |i: usize| -> Vector3<f64> {
        let v: Vector3<f64> = e.eigenvectors.column(order[i]).into();
        let big = (0..3)
            .max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()))
            .unwrap_or(0);
        if v[big] < 0.0 { -v } else { v }
    };
    Axes {
        centroid: c,
        variances: [0, 1, 2].map(|i| e.eigenvalues[order[i]].max(0.0)),
        axes: [axis(0), axis(1), axis(2)],
    }
}

/// The PCA baseline pose of `points` (at least 3 points, not collinear).
pub fn pca_pose(points: &[Point]) -> Option<Pose> {
    pca_pose_with(points, &principal_axes(points))
}

/// [`pca_pose`] with the principal axes of `points` already computed.
pub fn pca_pose_with(points: &[Point], a: &Axes) -> Option<Pose> {
    let m3: f64 = points
        .iter()
        .map(|p| {
            let s =
                (Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - a.centroid).dot(&a.axes[0]);
            s * s * s
        })
        .sum();
    // A long sparse tail on the +axis side makes m3 positive: that tail is the stem.
    let z = if m3 > 0.0 { -a.axes[0] } else { a.axes[0] };
    Pose::from_axes(a.centroid, z, a.axes[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_of_a_box_and_the_tail_rule() {
        // A dense blob at +y... growth should point from the thin tail to the blob.
        let mut pts = Vec::new();
        for i in 0..200 {
            let t = i as f32 / 200.0;
            pts.push([0.0, 0.03 * t, 0.3]); // stem: a thin line from y = 0 to y = 30 mm
        }
        for i in 0..40 {
            for j in 0..40 {
                pts.push([
                    i as f32 * 0.0005 - 0.01,
                    -0.002 - j as f32 * 0.0005,
                    0.3 + i as f32 * 0.00001,
                ]);
            }
        }
        let a = principal_axes(&pts);
        assert!(a.variances[0] >= a.variances[1] && a.variances[1] >= a.variances[2]);
        let p = pca_pose(&pts).unwrap();
        assert!(
            p.z().y < -0.5,
            "Z should point from the stem (+y) to the blob: {}",
            p.z()
        );
    }
}
