//! Detection: ultralytics YOLO ONNX models (YOLOv5 and YOLOv8/11 layouts) run with tract or
//! onnxruntime; YOLOv5's letterbox; decoding with ultralytics' NMS semantics; boxes mapped
//! back to the image; mirror test-time augmentation. The letterbox, the decoding and the
//! fusion are pure.

pub mod config;
pub mod decode;
pub mod letterbox;
pub mod metrics;
pub mod model;
#[cfg(feature = "onnxruntime")]
pub mod ort;
pub mod stage;
pub mod tta;

pub use config::{Backend, DetectConfig, Inference};
pub use decode::{DecodeParams, Decoder, Detection, Detections, Layout, OutputShape};
pub use letterbox::Letterbox;
pub use model::{Model, ModelError};
pub use tta::Fuser;

/// A model with its buffers: an image in, its detections (image pixels) out.
///
/// [`Detector::detect`] runs both views itself when `mirror` is on. A caller with a core to
/// spare splits it: [`Detector::prepare`], then the mirrored input
/// ([`Detector::mirrored_input`]) run by a clone of the model elsewhere while
/// [`Detector::run`] runs this view, then [`Detector::finish`].
pub struct Detector {
    model: Model,
    decoder: Decoder,
    fuser: Fuser,
    letterbox: Option<Letterbox>,
    tensor: Vec<f32>,
    output: Vec<f32>,
    mirrored_tensor: Vec<f32>,
    mirrored_output: Vec<f32>,
}

impl Detector {
    /// A detector for `model`.
    pub fn new(model: Model) -> Self {
        Self {
            model,
            decoder: Decoder::new(),
            fuser: Fuser::new(),
            letterbox: None,
            tensor: Vec::new(),
            output: Vec::new(),
            mirrored_tensor: Vec::new(),
            mirrored_output: Vec::new(),
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The raw output of the last run (for cross-checks).
    pub fn raw_output(&self) -> &[f32] {
        &self.output
    }

    /// The network input of the last run.
    pub fn input_tensor(&self) -> &[f32] {
        &self.tensor
    }

    /// Detects in packed RGB8 `rgb` of `size` (width, height) into `out` (cleared first),
    /// boxes in image pixels. With `params.mirror`, both views run here, one after the other.
    pub fn detect(
        &mut self,
        rgb: &[u8],
        size: [u32; 2],
        params: &DecodeParams,
        out: &mut Detections,
    ) -> Result<(), ModelError> {
        out.clear();
        self.prepare(rgb, size);
        self.run()?;
        if !params.mirror {
            self.finish(None, params, out);
            return Ok(());
        }
        let mut input = std::mem::take(&mut self.mirrored_tensor);
        let mut output = std::mem::take(&mut self.mirrored_output);
        self.mirrored_input(&mut input);
        let run = self.model.run(&input, &mut output);
        if run.is_ok() {
            self.finish(Some(&mut output), params, out);
        }
        (self.mirrored_tensor, self.mirrored_output) = (input, output);
        run
    }

    /// Letterboxes packed RGB8 `rgb` of `size` (width, height) into the network input.
    pub fn prepare(&mut self, rgb: &[u8], size: [u32; 2]) {
        let lb = Letterbox::new(size, self.model.input_size());
        lb.fill(rgb, &mut self.tensor);
        self.letterbox = Some(lb);
    }

    /// The prepared input mirrored left to right, into `out`.
    pub fn mirrored_input(&self, out: &mut Vec<f32>) {
        tta::mirror_input(&self.tensor, self.model.input_size(), out);
    }

    /// Runs the model on the prepared input.
    pub fn run(&mut self) -> Result<(), ModelError> {
        self.model.run(&self.tensor, &mut self.output)
    }

    /// Decodes the last run into `out` (cleared first), fused with `mirrored`, the model's
    /// raw output for [`Detector::mirrored_input`] (mapped back here), when given; boxes in
    /// image pixels.
    pub fn finish(
        &mut self,
        mirrored: Option<&mut [f32]>,
        params: &DecodeParams,
        out: &mut Detections,
    ) {
        let shape = self.model.output_shape();
        match mirrored {
            Some(m) => {
                tta::unmirror_output(m, shape, self.model.input_size()[0]);
                self.fuser
                    .fuse(&mut self.decoder, &self.output, m, shape, params, out);
            }
            None => self.decoder.decode(&self.output, shape, params, out),
        }
        if let Some(lb) = &self.letterbox {
            for d in out.iter_mut() {
                d.bbox = lb.to_image(d.bbox);
            }
        }
    }
}
