//! The detection stage's interface: a frame in, its detections out. The pipeline drives
//! any [`Detect`]: a model ([`crate::pipeline::ModelDetect`]), or the true boxes in
//! evaluation.

use super::Detections;
use crate::frame::RgbdFrame;

/// Why the detection stage failed a frame (recorded in its output; the run goes on).
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The detector sees colour, and the frame has none.
    #[error("the frame has no colour image")]
    NoColour,
    /// The model failed on the frame.
    #[error(transparent)]
    Model(#[from] crate::detect::ModelError),
    /// The mirrored view's thread is gone (it panicked); later frames run both views on the
    /// detection thread.
    #[error("the mirrored view's thread stopped")]
    MirrorStopped,
}

/// The detection stage: a frame in, its detections (colour pixels) out.
pub trait Detect: Send {
    /// Class names, by class id.
    fn names(&self) -> &[String];
    /// Detects the buds of `frame` into `out` (cleared first). `hurry`: the pipeline is
    /// behind (live policy: a frame waits for detection, or buds of an earlier frame wait
    /// for a worker), so optional work (the mirrored view) is skipped.
    /// Returns whether the frame was detected in a hurry. An error fails the frame
    /// (recorded in its output), not the run.
    fn detect(
        &mut self,
        frame: &RgbdFrame,
        hurry: bool,
        out: &mut Detections,
    ) -> Result<bool, DetectError>;
}
