//! `teabud detect MODEL.onnx IMAGE`: one image (PNG or JPEG) through a YOLO model.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use teabud::detect::{Backend, DecodeParams, Detections, Detector, Inference, Model};
use teabud::source::image::{read_rgb_image, write_rgb_png};

use teabud::sink::draw::Canvas;

#[derive(Args)]
pub struct DetectCmd {
    /// The model (ONNX, exported by ultralytics' yolov5 or ultralytics packages).
    model: PathBuf,
    /// The image: 8-bit RGB PNG, or JPEG.
    image: PathBuf,
    /// Confidence threshold [default: 0.25, ultralytics' own; with --mirror the service's
    /// 0.2, applied to the fused score].
    #[arg(long)]
    conf: Option<f32>,
    /// Mirror test-time augmentation, as the service runs it (`[detect] mirror`). Off here by
    /// default, so that the boxes are ultralytics' own for cross-checks.
    #[arg(long)]
    mirror: bool,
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
    /// Time this many further runs on the same image and report the median and p90 of the
    /// inference alone and of the whole detection (letterbox, inference, decoding).
    #[arg(long, default_value_t = 0)]
    repeat: usize,
    /// Threads of one inference (tract: a build with `--features multithread`).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    backend: BackendArgs,
    /// Write the raw model output here (little-endian f32), for cross-checks.
    #[arg(long = "raw-output", hide = true)]
    raw_output: Option<PathBuf>,
    /// Write the network input tensor here (little-endian f32), for cross-checks.
    #[arg(long = "raw-input", hide = true)]
    raw_input: Option<PathBuf>,
}

/// What runs the model (`[detect] backend` and its `onnxruntime_*` fields in the service).
#[derive(Args)]
pub struct BackendArgs {
    /// tract (built in) or onnxruntime (a build with `--features onnxruntime`).
    #[arg(long, value_enum, default_value_t = Inference::default().backend)]
    pub backend: Backend,
    /// onnxruntime's shared library [default: $ORT_DYLIB_PATH, else libonnxruntime.so on the
    /// loader's search path].
    #[arg(long = "onnxruntime-library")]
    pub library: Option<PathBuf>,
    /// onnxruntime's execution providers in order of preference: cpu, cuda, tensorrt.
    #[arg(
        long = "onnxruntime-providers",
        value_delimiter = ',',
        default_values_t = Inference::default().providers
    )]
    pub providers: Vec<String>,
}

impl BackendArgs {
    /// The inference settings, `threads` per inference.
    pub fn inference(&self, threads: usize) -> Inference {
        Inference {
            backend: self.backend,
            library: self.library.clone().unwrap_or_default(),
            providers: self.providers.clone(),
            threads,
        }
    }
}

/// ultralytics' default confidence threshold (`conf_thres`), for a single view.
const ULTRALYTICS_CONF: f32 = 0.25;

impl DetectCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let conf = self.conf.unwrap_or(if self.mirror {
            DecodeParams::default().confidence
        } else {
            ULTRALYTICS_CONF
        });
        for (name, v) in [("--conf", conf), ("--iou", self.iou)] {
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
        if self.backend.backend == Backend::Tract {
            set_threads(self.threads)?;
        }
        let model = Model::load_with(
            &self.model,
            size,
            None,
            &self.backend.inference(self.threads),
        )?;
        let (w, h, rgb) = read_rgb_image(&self.image)?;
        let mut detector = Detector::new(model);
        let params = DecodeParams {
            confidence: conf,
            iou: self.iou,
            max_detections: DecodeParams::default().max_detections,
            mirror: self.mirror,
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
        let timing = (self.repeat > 0).then(|| {
            let input = detector.input_tensor().to_vec();
            let mut out = Vec::new();
            let (mut infer, mut full) = (Vec::new(), Vec::new());
            let mut scratch = Detections::new();
            for _ in 0..self.repeat {
                let t = std::time::Instant::now();
                let _ = detector.model().run(&input, &mut out);
                infer.push(t.elapsed().as_secs_f64() * 1e3);
                let t = std::time::Instant::now();
                let _ = detector.detect(&rgb, [w, h], &params, &mut scratch);
                full.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let q = |v: &[f64], p| teabud::eval::percentile(v, p);
            serde_json::json!({"runs": self.repeat, "threads": self.threads,
                "backend": detector.model().backend(),
                "inference_ms_median": q(&infer, 0.5), "inference_ms_p90": q(&infer, 0.9),
                "detect_ms_median": q(&full, 0.5), "detect_ms_p90": q(&full, 0.9)})
        });
        if let Some(t) = &timing {
            eprintln!("timing: {t}");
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
                let text = format!("{} {:.2}", name(d.class_id), d.score);
                canvas.label(
                    d.bbox[0],
                    d.bbox[1] - 10.0,
                    &text,
                    [255, 255, 255],
                    [200, 30, 30],
                );
            }
            write_rgb_png(path, w, h, &canvas.rgb)?;
        }
        if self.json {
            let list: Vec<_> = dets
                .iter()
                .map(|d| serde_json::json!({"class_id": d.class_id, "class": name(d.class_id), "score": d.score, "box": d.bbox}))
                .collect();
            let mut doc = serde_json::json!({ "detections": list });
            if let Some(t) = timing {
                doc["timing"] = t;
            }
            outln!("{doc}");
        } else {
            let m = detector.model();
            outln!(
                "{}: {:?} output, {} classes, input {}x{}; {} detections",
                self.model.display(),
                m.output_shape().layout,
                m.output_shape().classes,
                m.input_size()[0],
                m.input_size()[1],
                dets.len()
            );
            for d in &dets {
                outln!(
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

/// Sets tract's matrix-multiplication executor to `n` threads.
#[cfg(feature = "multithread")]
fn set_threads(n: usize) -> anyhow::Result<()> {
    use tract_linalg::multithread::{Executor, set_default_executor};
    match n {
        0 => anyhow::bail!("--threads 0: at least one thread"),
        1 => set_default_executor(Executor::SingleThread),
        n => set_default_executor(Executor::multithread(n)),
    }
    Ok(())
}

/// Without the `multithread` feature tract runs on the calling thread only.
#[cfg(not(feature = "multithread"))]
fn set_threads(n: usize) -> anyhow::Result<()> {
    if n != 1 {
        anyhow::bail!(
            "--threads {n}: this build runs tract on one thread; rebuild with `--features multithread`"
        );
    }
    Ok(())
}
