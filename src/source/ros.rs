//! What the two readers of librealsense's ROS recordings share ([`super::bag`] for ROS 1,
//! [`super::db3`] for ROS 2): how depth is paired with colour, and how the SDK's camera
//! descriptions map onto teabud's camera model.

use nalgebra::Isometry3;

use crate::cloud::camera::{Distortion, Extrinsics, Intrinsics};

/// A depth frame is paired with a colour frame at most this far from it in time.
pub const MAX_PAIR_SKEW_MS: f64 = 1000.0;

/// librealsense's names of its distortion models (`rs2_distortion_to_string`).
pub fn distortion_from_name(name: &str) -> Option<Distortion> {
    match name {
        "None" | "" => Some(Distortion::None),
        "Brown Conrady" => Some(Distortion::BrownConrady),
        "Inverse Brown Conrady" => Some(Distortion::InverseBrownConrady),
        "Kannala Brandt4" => Some(Distortion::KannalaBrandt4),
        _ => None,
    }
}

/// Intrinsics from a CameraInfo's size, K and D as librealsense fills them.
pub fn intrinsics_from(
    width: u32,
    height: u32,
    model: &str,
    k: &[f64],
    d: &[f64],
) -> Result<Intrinsics, String> {
    let model = distortion_from_name(model)
        .ok_or_else(|| format!("distortion model `{model}` is not supported"))?;
    if k.len() != 9 {
        return Err(format!("K has {} values, not 9", k.len()));
    }
    let mut coeffs = [0.0f32; 5];
    for (c, v) in coeffs.iter_mut().zip(d) {
        *c = *v as f32;
    }
    Ok(Intrinsics {
        width,
        height,
        fx: k[0] as f32,
        fy: k[4] as f32,
        ppx: k[2] as f32,
        ppy: k[5] as f32,
        model,
        coeffs,
    })
}

/// Extrinsics (column-major rotation, as librealsense) of an isometry.
pub fn extrinsics_of(iso: &Isometry3<f64>) -> Extrinsics {
    let r = iso.rotation.to_rotation_matrix();
    let m = r.matrix();
    let mut rotation = [0.0f32; 9];
    for c in 0..3 {
        for row in 0..3 {
            rotation[c * 3 + row] = m[(row, c)] as f32;
        }
    }
    let t = iso.translation.vector;
    Extrinsics {
        rotation,
        translation: [t.x as f32, t.y as f32, t.z as f32],
    }
}
