//! `teabud eval-detect MODEL IMAGES_DIR LABELS_DIR`: a detector's precision, recall, mAP50 and
//! mAP50-95 on labelled images, as the yolov5 trainer's validation counts them.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use teabud::detect::metrics::{self, Accumulator, Summary};
use teabud::detect::{DecodeParams, Detections, Detector, Model};
use teabud::source::image::read_rgb_image;

#[derive(Args)]
pub struct EvalDetectCmd {
    /// The model (ONNX, exported by ultralytics' yolov5 or ultralytics packages).
    model: PathBuf,
    /// The images (PNG or JPEG), every file of the directory with such an extension.
    images: PathBuf,
    /// YOLO labels, `STEM.txt` for image `STEM.jpg`: boxes (`class cx cy w h`) or polygons
    /// (`class x1 y1 x2 y2 ...`), normalised. An image without a label file has no objects.
    labels: PathBuf,
    /// Confidence threshold: the trainer's validation counts every detection from 0.001.
    #[arg(long, default_value_t = metrics::VAL_CONFIDENCE)]
    conf: f32,
    /// IoU threshold of NMS (the trainer's validation: 0.6).
    #[arg(long, default_value_t = metrics::VAL_IOU)]
    iou: f32,
    /// Mirror test-time augmentation, as the service runs it (`[detect] mirror`).
    #[arg(long)]
    mirror: bool,
    /// Network input size "W,H" for models exported with dynamic axes.
    #[arg(long)]
    size: Option<String>,
    /// Evaluate every Nth image only (sorted by name), for a quick look.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Print JSON: {"all": {...}, "per_class": [...], "agnostic": {...}}.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    backend: super::detect_cmd::BackendArgs,
}

/// The image files of `dir`, sorted by name.
fn image_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry
            .with_context(|| format!("reading {}", dir.display()))?
            .path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png")) {
            files.push(path);
        }
    }
    files.sort();
    anyhow::ensure!(
        !files.is_empty(),
        "{}: no images (.jpg, .jpeg, .png)",
        dir.display()
    );
    Ok(files)
}

impl EvalDetectCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        for (name, v) in [("--conf", self.conf), ("--iou", self.iou)] {
            anyhow::ensure!((0.0..=1.0).contains(&v), "{name} {v} must be in 0..1");
        }
        anyhow::ensure!(self.every >= 1, "--every 0: at least 1");
        let size = match &self.size {
            None => None,
            Some(s) => {
                let v = super::parse_floats::<2>(s, "W,H").map_err(anyhow::Error::msg)?;
                Some(v.map(|x| x as u32))
            }
        };
        let model = Model::load_with(&self.model, size, None, &self.backend.inference(1))?;
        let names = model.names().to_vec();
        let mut detector = Detector::new(model);
        let params = DecodeParams {
            confidence: self.conf,
            iou: self.iou,
            max_detections: DecodeParams::default().max_detections,
            mirror: self.mirror,
        };
        let files = image_files(&self.images)?;
        let (mut per_class, mut agnostic) = (Accumulator::new(false), Accumulator::new(true));
        let mut dets = Detections::new();
        for image in files.iter().step_by(self.every) {
            let (w, h, rgb) = read_rgb_image(image)?;
            // `NAME.txt` for `NAME.jpg`, where NAME may hold dots of its own.
            let mut name = image.file_stem().unwrap_or_default().to_os_string();
            name.push(".txt");
            let label_path = self.labels.join(name);
            let labels = match std::fs::read_to_string(&label_path) {
                Ok(text) => metrics::parse_labels(&text, [w, h])
                    .with_context(|| format!("{}", label_path.display()))?,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
                Err(e) => return Err(e).context(format!("reading {}", label_path.display())),
            };
            detector
                .detect(&rgb, [w, h], &params, &mut dets)
                .with_context(|| format!("detecting in {}", image.display()))?;
            per_class.add(&dets, &labels);
            agnostic.add(&dets, &labels);
        }
        let (all, agn) = (per_class.summary(), agnostic.summary());
        let name = |c: u32| {
            names
                .get(c as usize)
                .cloned()
                .unwrap_or_else(|| format!("class{c}"))
        };
        if self.json {
            let classes: Vec<_> = all
                .per_class
                .iter()
                .map(|m| {
                    let mut v = serde_json::to_value(m).unwrap_or_default();
                    v["class"] = name(m.class_id).into();
                    v
                })
                .collect();
            let strip = |s: &Summary| {
                let mut v = serde_json::to_value(s).unwrap_or_default();
                if let Some(o) = v.as_object_mut() {
                    o.remove("per_class");
                }
                v
            };
            let doc = serde_json::json!({
                "model": self.model.display().to_string(),
                "images": self.images.display().to_string(),
                "conf": self.conf, "iou": self.iou, "mirror": self.mirror,
                "all": strip(&all), "per_class": classes, "agnostic": strip(&agn),
            });
            outln!("{doc}");
        } else {
            outln!(
                "{} on {} images, {} labels ({}), conf {} NMS IoU {}{}",
                self.model.display(),
                all.images,
                all.labels,
                self.images.display(),
                self.conf,
                self.iou,
                if self.mirror { ", mirror" } else { "" }
            );
            outln!(
                "{:>14} {:>7} {:>7} {:>7} {:>7} {:>7} {:>9}",
                "class",
                "labels",
                "dets",
                "P",
                "R",
                "mAP50",
                "mAP50-95"
            );
            let row = |label: &str, labels, dets, p, r, m50, m| {
                format!("{label:>14} {labels:>7} {dets:>7} {p:>7.3} {r:>7.3} {m50:>7.3} {m:>9.3}")
            };
            for m in &all.per_class {
                outln!(
                    "{}",
                    row(
                        &name(m.class_id),
                        m.labels,
                        m.detections,
                        m.precision,
                        m.recall,
                        m.map50,
                        m.map50_95
                    )
                );
            }
            if all.per_class.len() > 1 {
                outln!(
                    "{}",
                    row(
                        "all",
                        all.labels,
                        all.detections,
                        all.precision,
                        all.recall,
                        all.map50,
                        all.map50_95
                    )
                );
            }
            outln!(
                "{}",
                row(
                    "class-agnostic",
                    agn.labels,
                    agn.detections,
                    agn.precision,
                    agn.recall,
                    agn.map50,
                    agn.map50_95
                )
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}
