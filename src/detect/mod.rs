//! Detection: the letterbox of YOLOv5 and the decoding of ultralytics YOLO outputs (both
//! layouts) with their NMS. Pure; the ONNX inference with tract comes with the detector
//! issue.

pub mod decode;
pub mod letterbox;

pub use decode::{DecodeParams, Decoder, Detection, Detections, Layout, OutputShape};
pub use letterbox::Letterbox;
