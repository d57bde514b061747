//! The frame type every source delivers, and the interface the pipeline pulls frames from.

use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;

use crate::cloud::camera::{Extrinsics, Intrinsics};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColorImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

/// One RGB-D frame: a depth image and the colour image paired with it.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// Position in the recording (0, 1, ..).
    pub seq: u64,
    /// The depth frame's timestamp, milliseconds (device clock).
    pub depth_timestamp_ms: f64,
    /// The colour frame's timestamp, milliseconds, if there is a colour frame.
    pub color_timestamp_ms: Option<f64>,
    /// Colour, shared between frames paired with the same colour frame.
    pub color: Option<Arc<ColorImage>>,
    /// Depth, raw units of `depth_scale`, row-major, 0 where invalid.
    pub depth: Vec<u16>,
    /// Metres per depth unit.
    pub depth_scale: f32,
    /// Depth stream intrinsics (the colour stream's when aligned).
    pub depth_intrinsics: Intrinsics,
    /// Colour stream intrinsics.
    pub color_intrinsics: Intrinsics,
    /// Depth-to-colour extrinsics.
    pub depth_to_color: Extrinsics,
    /// Depth already aligned to colour.
    pub aligned: bool,
    /// World-up in this frame's camera coordinates when the source knows it (a recording's
    /// `up`: the arm's pose at capture, or an IMU); the pose stage's stem prior. None: the
    /// config's (`pose.up`, or the base's +Z through `output.camera_to_base`).
    pub up: Option<[f64; 3]>,
}

impl RgbdFrame {
    /// Aligns the depth to the colour stream in place, as librealsense's align block does:
    /// the depth takes the colour camera's geometry, the extrinsics become the identity and
    /// `aligned` is set. Does nothing to a frame already aligned.
    pub fn align_to_color(
        &mut self,
        aligner: &mut crate::cloud::align::Aligner,
    ) -> Result<(), crate::cloud::align::AlignError> {
        if self.aligned {
            return Ok(());
        }
        let mut out = Vec::new();
        aligner.align(
            &self.depth,
            &self.depth_intrinsics,
            self.depth_scale,
            &self.depth_to_color,
            &self.color_intrinsics,
            &mut out,
        )?;
        self.depth = out;
        self.depth_intrinsics = self.color_intrinsics;
        self.depth_to_color = Default::default();
        self.aligned = true;
        Ok(())
    }
}

/// What a source knows about its streams before delivering frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StreamInfo {
    /// The recording's kind (`bag`, `db3`, `dir`, ...).
    pub kind: &'static str,
    /// Depth stream intrinsics.
    pub depth: Intrinsics,
    /// Colour stream intrinsics, if the recording has colour.
    pub color: Option<Intrinsics>,
    /// Metres per depth unit.
    pub depth_scale: f32,
    /// Depth-to-colour extrinsics.
    pub depth_to_color: Extrinsics,
    /// Depth already aligned to colour.
    pub aligned: bool,
}

/// A recording that cannot be read, naming the file and where.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The file cannot be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a recording teabud knows.
    #[error("{path}: not a recording teabud reads ({why})")]
    Unknown {
        /// The file.
        path: PathBuf,
        /// What was found.
        why: String,
    },
    /// Damaged or not as the format says, at a byte offset.
    #[error("{path}: at byte {offset}: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Byte offset in the file (of the record or chunk that is damaged).
        offset: u64,
        /// What is wrong.
        message: String,
    },
    /// A damaged sqlite recording (ROS 2), naming the message row where known.
    #[error("{path}: {message}")]
    Database {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where.
        message: String,
    },
    /// A device (the RealSense camera, or librealsense playing a file) that cannot be
    /// opened or stopped delivering, naming it and what failed.
    #[error("{device}: {message}")]
    Device {
        /// The camera (model and serial where known) or the file librealsense plays.
        device: String,
        /// What failed.
        message: String,
    },
    /// Readable, but missing something teabud needs (a stream, intrinsics).
    #[error("{path}: {message}")]
    Missing {
        /// The file.
        path: PathBuf,
        /// What is missing.
        message: String,
    },
}

/// A source of frames: recordings, the synthetic renderer, the camera.
pub trait FrameSource: Send {
    /// The streams.
    fn info(&self) -> &StreamInfo;
    /// The next frame, `None` at the end. After an error the source may still deliver
    /// nothing more; frames before the error were delivered.
    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>>;
}
