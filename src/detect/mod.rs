//! Detection: ultralytics YOLO ONNX models (YOLOv5 and YOLOv8/11 layouts) run with tract;
//! YOLOv5's letterbox; decoding with ultralytics' NMS semantics; boxes mapped back to the
//! image. The letterbox and the decoding are pure.

pub mod decode;
pub mod letterbox;
pub mod model;

pub use decode::{DecodeParams, Decoder, Detection, Detections, Layout, OutputShape};
pub use letterbox::Letterbox;
pub use model::{Model, ModelError};

/// A model with its buffers: an image in, its detections (image pixels) out.
pub struct Detector {
    model: Model,
    decoder: Decoder,
    tensor: Vec<f32>,
    output: Vec<f32>,
}

impl Detector {
    /// A detector for `model`.
    pub fn new(model: Model) -> Self {
        Self {
            model,
            decoder: Decoder::new(),
            tensor: Vec::new(),
            output: Vec::new(),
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
    /// boxes in image pixels.
    pub fn detect(
        &mut self,
        rgb: &[u8],
        size: [u32; 2],
        params: &DecodeParams,
        out: &mut Detections,
    ) -> Result<(), ModelError> {
        let lb = Letterbox::new(size, self.model.input_size());
        lb.fill(rgb, &mut self.tensor);
        self.model.run(&self.tensor, &mut self.output)?;
        self.decoder
            .decode(&self.output, self.model.output_shape(), params, out);
        for d in out.iter_mut() {
            d.bbox = lb.to_image(d.bbox);
        }
        Ok(())
    }
}
