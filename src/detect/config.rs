//! `[detect]`: the model and how its output is decoded.

use std::path::PathBuf;

/// Most detections per frame that the decoder keeps (ultralytics' `max_det`).
pub const MAX_DETECTIONS: usize = 300;

crate::section! {
    /// The detector: the ONNX model and the decoding of its output.
    pub struct DetectConfig("detect") {
        /// ONNX model, YOLOv5 [1, N, 5+nc] or YOLOv8/11 [1, 4+nc, N] output (ultralytics
        /// export); a relative path is relative to the working directory.
        pub model: PathBuf = PathBuf::from("models/yolov5n-cbg-sim-352x288.onnx");
        /// Confidence threshold (objectness x class score for YOLOv5; with mirror, of the
        /// fused score). 0.2 with the mirror gave the shipped model the precision that one
        /// view has at ultralytics' 0.25, and more recall; without the mirror use 0.25.
        pub confidence: f32 = 0.2, in 0.0..=1.0;
        /// IoU threshold of the per-class non-maximum suppression.
        pub iou: f32 = 0.45, in 0.0..=1.0;
        /// Most detections kept per frame.
        pub max_detections: usize = MAX_DETECTIONS, in 1..=MAX_DETECTIONS;
        /// Class names for models that carry none in their metadata (ultralytics exports do).
        pub class_names: Vec<String> = Vec::new();
        /// Mirror test-time augmentation: the model also sees the frame mirrored left to
        /// right; a bud found in both views keeps the score-weighted mean box and the mean
        /// score, a bud found in one view half its score. The mirrored view runs on a second
        /// thread (one more core while detecting). Under the live policy it is skipped for a
        /// frame while the pipeline is behind (a frame waiting for detection, or buds for a
        /// worker): the summary's `hurried`.
        pub mirror: bool = true;
    }
}
