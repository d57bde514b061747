//! `teabud detect MODEL.onnx IMAGE.png`: one image through a YOLO model.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use teabud::detect::{DecodeParams, Detections, Detector, Model};
use teabud::source::image::{read_rgb_png, write_rgb_png};

use super::draw::Canvas;

#[derive(Args)]
pub struct DetectCmd {
    /// The model (ONNX, exported by ultralytics' yolov5 or ultralytics packages).
    model: PathBuf,
    /// The image (8-bit RGB PNG).
    image: PathBuf,
    /// Confidence threshold.
    #[arg(long, default_value_t = DecodeParams::default().confidence)]
    conf: f32,
    /// IoU threshold of NMS.
    #[arg(long, default_value_t = DecodeParams::default().iou)]
    iou: f32,
    /// Network input size "W,H" for models exported with dynamic axes.
    #[arg(long)]
    size: Option<String>,
    /// Print JSON: {"detections": [{"class_id", "class", "score", "box"}]}.
    #[arg(long)]
    json: bool,
    /// Write the image with the boxes drawn here (PNG).
    #[arg(long)]
    annotate: Option<PathBuf>,
    /// Write the raw model output here (little-endian f32), for cross-checks.
    #[arg(long = "raw-output", hide = true)]
    raw_output: Option<PathBuf>,
    /// Write the network input tensor here (little-endian f32), for cross-checks.
    #[arg(long = "raw-input", hide = true)]
    raw_input: Option<PathBuf>,
}

impl DetectCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        for (name, v) in [("--conf", self.conf), ("--iou", self.iou)] {
            if !(0.0..=1.0).contains(&v) {
                anyhow::bail!("{name} {v} must be in 0..1");
            }
        }
        let size = match &self.size {
            None => None,
            Some(s) => {
                let v = super::parse_floats::<2>(s, "W,H").map_err(anyhow::Error::msg)?;
                Some(v.map(|x| x as u32))
            }
        };
        let model = Model::load(&self.model, size, None)?;
        let (w, h, rgb) = read_rgb_png(&self.image)?;
        let mut detector = Detector::new(model);
        let params = DecodeParams {
            confidence: self.conf,
            iou: self.iou,
            ..DecodeParams::default()
        };
        let mut dets = Detections::new();
        detector.detect(&rgb, [w, h], &params, &mut dets)?;
        let dump = |path: &PathBuf, v: &[f32]| -> anyhow::Result<()> {
            let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            std::fs::write(path, bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
        };
        if let Some(p) = &self.raw_output {
            dump(p, detector.raw_output())?;
        }
        if let Some(p) = &self.raw_input {
            dump(p, detector.input_tensor())?;
        }
        let names = detector.model().names();
        let name = |c: u32| {
            names
                .get(c as usize)
                .cloned()
                .unwrap_or_else(|| format!("class{c}"))
        };
        if let Some(path) = &self.annotate {
            let mut canvas = Canvas::from_bytes(w, h, &rgb);
            for d in &dets {
                canvas.rect(d.bbox, [255, 40, 40]);
            }
            write_rgb_png(path, w, h, &canvas.rgb)?;
        }
        if self.json {
            let list: Vec<_> = dets
                .iter()
                .map(|d| serde_json::json!({"class_id": d.class_id, "class": name(d.class_id), "score": d.score, "box": d.bbox}))
                .collect();
            println!("{}", serde_json::json!({ "detections": list }));
        } else {
            let m = detector.model();
            println!(
                "{}: {:?} output, {} classes, input {}x{}; {} detections",
                self.model.display(),
                m.output_shape().layout,
                m.output_shape().classes,
                m.input_size()[0],
                m.input_size()[1],
                dets.len()
            );
            for d in &dets {
                println!(
                    "{:>12} {:.3} [{:.1}, {:.1}, {:.1}, {:.1}]",
                    name(d.class_id),
                    d.score,
                    d.bbox[0],
                    d.bbox[1],
                    d.bbox[2],
                    d.bbox[3]
                );
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}
