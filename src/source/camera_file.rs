//! `camera.json`: what a recording knows about its camera (both streams' intrinsics, the
//! depth scale, the depth-to-colour extrinsics, whether depth is already aligned to colour).
//!
//! ```json
//! {"depth_scale": 0.001, "aligned": false,
//!  "depth": {"width": 640, "height": 480, "fx": 390.4, "fy": 390.4, "ppx": 331.4, "ppy": 242.2,
//!            "model": "brown_conrady", "coeffs": [0, 0, 0, 0, 0]},
//!  "color": {...same fields...},
//!  "depth_to_color": {"rotation": [9 values, column-major], "translation": [x, y, z]}}
//! ```
//! `model` is one of `none`, `brown_conrady`, `inverse_brown_conrady`, `kannala_brandt4`.
//! Other keys are ignored (files written by other tools may carry more).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::cloud::camera::{Extrinsics, Intrinsics};

/// The camera of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraFile {
    /// Metres per depth unit.
    pub depth_scale: f32,
    /// Depth stream intrinsics (equal to `color` when aligned).
    pub depth: Intrinsics,
    /// Colour stream intrinsics.
    pub color: Intrinsics,
    /// Depth-to-colour extrinsics.
    #[serde(default)]
    pub depth_to_color: Extrinsics,
    /// Depth already aligned to colour.
    #[serde(default)]
    pub aligned: bool,
}

/// A camera file that cannot be used, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum CameraFileError {
    /// Cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not the schema (the message names the key and line).
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl CameraFile {
    /// The camera of a recording's streams (colour falls back to depth when there is none).
    pub fn of(info: &crate::source::StreamInfo) -> Self {
        Self {
            depth_scale: info.depth_scale,
            depth: info.depth,
            color: info.color.unwrap_or(info.depth),
            depth_to_color: info.depth_to_color,
            aligned: info.aligned,
        }
    }

    /// Reads and checks a camera file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, CameraFileError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| CameraFileError::Io {
            path: path.into(),
            source,
        })?;
        let format = |message: String| CameraFileError::Format {
            path: path.into(),
            message,
        };
        let cam: CameraFile = serde_json::from_str(&text).map_err(|e| format(e.to_string()))?;
        cam.validate().map_err(format)?;
        Ok(cam)
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0) {
            return Err(format!(
                "depth_scale must be positive, got {}",
                self.depth_scale
            ));
        }
        self.depth.validate("depth").map_err(|e| e.to_string())?;
        self.color.validate("color").map_err(|e| e.to_string())?;
        self.depth_to_color
            .validate("depth_to_color")
            .map_err(|e| e.to_string())?;
        if self.aligned
            && (self.depth.width, self.depth.height) != (self.color.width, self.color.height)
        {
            return Err("aligned is true but depth and color differ in size".into());
        }
        Ok(())
    }
}
