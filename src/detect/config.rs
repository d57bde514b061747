//! `[detect]`: the model and how its output is decoded.

use std::path::PathBuf;

/// Most detections per frame that the decoder keeps (ultralytics' `max_det`).
pub const MAX_DETECTIONS: usize = 300;

/// What runs the model.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// tract, built in (pure Rust, CPU).
    Tract,
    /// ONNX Runtime, its shared library loaded at run time (the `onnxruntime` cargo
    /// feature): CPU, or CUDA and TensorRT on a controller with an NVIDIA GPU.
    Onnxruntime,
}

/// How a model is run: the backend and, for onnxruntime, its library, execution providers
/// and threads (`[detect]`'s `backend` and `onnxruntime_*` fields).
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    /// The backend.
    pub backend: Backend,
    /// onnxruntime's shared library; empty: `$ORT_DYLIB_PATH`, else `libonnxruntime.so` on
    /// the loader's search path.
    pub library: PathBuf,
    /// Execution providers in order of preference (`cpu`, `cuda`, `tensorrt`).
    pub providers: Vec<String>,
    /// Intra-op threads of one inference.
    pub threads: usize,
}

impl Default for Inference {
    fn default() -> Self {
        DetectConfig::default().inference()
    }
}

/// The execution providers onnxruntime can be asked for.
pub const PROVIDERS: [&str; 3] = ["cpu", "cuda", "tensorrt"];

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
        /// What runs the model: "tract" (built in) or "onnxruntime" (a build with the
        /// `onnxruntime` feature; the library loaded at run time, docs/deploy.md).
        pub backend: Backend = Backend::Tract;
        /// onnxruntime's shared library, e.g. the onnxruntime wheel's
        /// onnxruntime/capi/libonnxruntime.so.1.32.0; empty: $ORT_DYLIB_PATH, else
        /// libonnxruntime.so on the loader's search path.
        pub onnxruntime_library: PathBuf = PathBuf::new();
        /// onnxruntime's execution providers in order of preference: "cpu", "cuda",
        /// "tensorrt" (Jetson-class controllers: ["tensorrt", "cuda", "cpu"]). A GPU
        /// provider that cannot start (no GPU, no provider library) is an error at load,
        /// not a silent fall-back.
        pub onnxruntime_providers: Vec<String> = vec!["cpu".into()];
        /// onnxruntime's intra-op threads per inference (tract runs on one).
        pub onnxruntime_threads: usize = 1, in 1..=64;
    }
}

impl DetectConfig {
    /// How the model is run.
    pub fn inference(&self) -> Inference {
        Inference {
            backend: self.backend,
            library: self.onnxruntime_library.clone(),
            providers: self.onnxruntime_providers.clone(),
            threads: self.onnxruntime_threads,
        }
    }

    /// Checks the ranges and that every provider is one onnxruntime has.
    pub fn validate(&self) -> Result<(), crate::params::ParamErrors> {
        let mut bad = crate::params::ParamErrors::default();
        crate::params::Section::check_ranges(self, &mut bad);
        if self.onnxruntime_providers.is_empty() {
            bad.push(
                "detect",
                "onnxruntime_providers",
                "empty (\"cpu\" at least)".into(),
            );
        }
        for p in &self.onnxruntime_providers {
            if !PROVIDERS.contains(&p.as_str()) {
                bad.push(
                    "detect",
                    "onnxruntime_providers",
                    format!("{p:?} (one of {})", PROVIDERS.join(", ")),
                );
            }
        }
        bad.into_result()
    }
}
