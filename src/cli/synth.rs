use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use teabud::cloud::ply;
use teabud::eval::{GroundTruth, GtCloud};
use teabud::frame::ColorImage;
use teabud::pose::Pose;
use teabud::source::RgbdFrame;
use teabud::source::camera_file::CameraFile;
use teabud::source::dir::DirWriter;
use teabud::source::image::{depth_preview, write_rgb_bytes_png, write_rgb_png};

use teabud::sink::draw::Canvas;
use teabud::source::image::{DepthImage, write_depth_png};
use teabud::source::synth::boxes::{BoxSceneParams, box_scene};
use teabud::source::synth::clouds::{CloudSynthParams, generate_one};
use teabud::source::synth::scene::{Scene, SceneParams};
use teabud::source::synth::style::StyleFamily;

#[derive(Subcommand)]
pub enum SynthCmd {
    /// Synthetic BL1 clouds as a depth camera sees them, with gt.json.
    Clouds(CloudsCmd),
    /// Synthetic detections: aligned depth frames (16-bit PNG) with a shoot, foliage and
    /// other shoots, camera.json, and detections.json (detector-like box, true box and
    /// vertices per frame).
    Detections(DetectionsCmd),
    /// A synthetic tea-field recording (directory format) with ground truth (gt.json): a
    /// camera moving along a row of tea bushes with BL1 shoots.
    Scene(SceneCmd),
    /// A YOLO dataset of synthetic tea-field frames: images/, labels/, data.yaml.
    Dataset(DatasetCmd),
}

#[derive(Args)]
pub struct SceneCmd {
    /// Output directory (created).
    out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Random seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Depth noise, mm (one sigma at 0.35 m).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// The look: `classic` (the shipped sample's), `randomized` (drawn per recording from
    /// the training family) or `held-out` (a family no randomized look comes near).
    #[arg(long, value_enum, default_value_t = StyleFamily::Classic)]
    style: StyleFamily,
    /// Keep every Nth frame of the camera's path (1: every frame, 10 mm apart).
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Also draw a contact sheet of the first three frames here (PNG, half size): colour
    /// with the true boxes (white; grey when less than 30 % visible) and pose axes (X red,
    /// Y green, Z blue), the colourised depth beside it.
    #[arg(long = "contact-sheet")]
    contact_sheet: Option<PathBuf>,
}

#[derive(Args)]
pub struct DatasetCmd {
    /// Output directory (created).
    out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 500)]
    images: usize,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The look of each recording the frames come from (see `synth scene --style`).
    #[arg(long, value_enum, default_value_t = StyleFamily::Classic)]
    style: StyleFamily,
    /// Boxes of buds less visible than this share are not labelled.
    #[arg(long = "min-visible", default_value_t = 0.3)]
    min_visible: f64,
}

/// Writes one recording of `frames` frames (every `every`th of the path) with its gt.json.
pub fn write_scene(
    out: &std::path::Path,
    seed: u64,
    frames: usize,
    every: usize,
    params: &SceneParams,
) -> anyhow::Result<usize> {
    let every = every.max(1);
    let scene = Scene::new(seed, frames * every, params);
    let cam = params.camera;
    let camera = CameraFile {
        depth_scale: params.depth_unit_m as f32,
        depth: cam,
        color: cam,
        depth_to_color: Default::default(),
        aligned: true,
    };
    let mut writer = DirWriter::create(out, &camera)?;
    let mut gt_frames = Vec::new();
    for k in 0..frames {
        let f = scene.render(k * every);
        let frame = RgbdFrame {
            seq: k as u64,
            depth_timestamp_ms: f.timestamp_ms,
            color_timestamp_ms: Some(f.timestamp_ms),
            color: Some(std::sync::Arc::new(ColorImage {
                width: cam.width,
                height: cam.height,
                rgb: f.rgb,
            })),
            depth: f.depth,
            depth_scale: params.depth_unit_m as f32,
            depth_intrinsics: cam,
            color_intrinsics: cam,
            depth_to_color: Default::default(),
            aligned: true,
            up: Some(f.up),
        };
        writer.write(&frame)?;
        gt_frames.push(serde_json::json!({"seq": k, "timestamp_ms": f.timestamp_ms, "up": f.up, "buds": f.buds}));
    }
    writer.finish()?;
    let doc = serde_json::json!({"units": "m", "classes": ["bl1"], "noise_mm": params.noise_mm, "frames": gt_frames});
    let path = out.join("gt.json");
    std::fs::write(&path, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(scene.buds())
}

impl SceneCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        super::check_noise(self.noise)?;
        let params = SceneParams {
            noise_mm: self.noise,
            style: self.style,
            ..Default::default()
        };
        write_scene(&self.out, self.seed, self.frames, self.every, &params)?;
        eprintln!(
            "wrote {} frames and gt.json to {}",
            self.frames,
            self.out.display()
        );
        if let Some(path) = &self.contact_sheet {
            let scene = Scene::new(self.seed, self.frames * self.every.max(1), &params);
            let cam = params.camera;
            let mut sheet: Option<Canvas> = None;
            for k in 0..self.frames.min(3) {
                let f = scene.render(k * self.every.max(1));
                let mut colour = Canvas::from_bytes(cam.width, cam.height, &f.rgb);
                for b in &f.buds {
                    colour.rect(
                        b.bbox,
                        if b.visible >= 0.3 {
                            [255, 255, 255]
                        } else {
                            [150, 150, 150]
                        },
                    );
                    if let Some(pose) = Pose::from_vertices(&b.vertices) {
                        colour.axes(&pose, &cam, 0.012);
                    }
                }
                let depth = Canvas {
                    width: cam.width as usize,
                    height: cam.height as usize,
                    rgb: depth_preview(&f.depth),
                };
                let row = colour.beside(&depth);
                sheet = Some(match sheet {
                    None => row,
                    Some(s) => s.above(&row),
                });
            }
            if let Some(s) = sheet.map(|s| s.half()) {
                write_rgb_png(path, s.width as u32, s.height as u32, &s.rgb)?;
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}

impl DatasetCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        if !(0.0..=1.0).contains(&self.min_visible) {
            anyhow::bail!("--min-visible {} must be in 0..1", self.min_visible);
        }
        // Short recordings 8 cm between kept frames; whole recordings go to one side of the
        // split (the second of every five to validation, so even a small set has one), so
        // near-duplicate frames never straddle it.
        const PER_RECORDING: usize = 10;
        let params = SceneParams {
            style: self.style,
            ..SceneParams::default()
        };
        let cam = params.camera;
        let (w, h) = (cam.width as f32, cam.height as f32);
        for side in ["train", "val"] {
            for d in ["images", "labels"] {
                let dir = self.out.join(d).join(side);
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
        }
        let (mut n, mut boxes) = (0, 0);
        let mut recording = 0u64;
        while n < self.images {
            let scene = Scene::new(
                self.seed.wrapping_mul(1000).wrapping_add(recording),
                PER_RECORDING * 8,
                &params,
            );
            let side = if recording % 5 == 1 { "val" } else { "train" };
            for k in 0..PER_RECORDING {
                if n == self.images {
                    break;
                }
                let f = scene.render(k * 8);
                let name = format!("{:06}", n);
                let img = self
                    .out
                    .join("images")
                    .join(side)
                    .join(format!("{name}.png"));
                write_rgb_bytes_png(&img, cam.width, cam.height, &f.rgb)?;
                let mut label = String::new();
                for b in f.buds.iter().filter(|b| b.visible >= self.min_visible) {
                    let [x1, y1, x2, y2] = b.bbox;
                    if x2 - x1 < teabud::eval::MIN_LABEL_BOX_PX
                        || y2 - y1 < teabud::eval::MIN_LABEL_BOX_PX
                    {
                        continue;
                    }
                    label += &format!(
                        "{} {:.6} {:.6} {:.6} {:.6}\n",
                        b.class,
                        (x1 + x2) / 2.0 / w,
                        (y1 + y2) / 2.0 / h,
                        (x2 - x1) / w,
                        (y2 - y1) / h
                    );
                    boxes += 1;
                }
                let lab = self
                    .out
                    .join("labels")
                    .join(side)
                    .join(format!("{name}.txt"));
                std::fs::write(&lab, label)
                    .with_context(|| format!("writing {}", lab.display()))?;
                n += 1;
            }
            recording += 1;
        }
        let yaml = format!(
            "# teabud synth dataset --images {} --seed {} --min-visible {} --style {}\npath: {}\ntrain: images/train\nval: images/val\nnc: 1\nnames: [\"bl1\"]\n",
            self.images,
            self.seed,
            self.min_visible,
            clap::ValueEnum::to_possible_value(&self.style)
                .map(|v| v.get_name().to_string())
                .unwrap_or_default(),
            std::path::absolute(&self.out)
                .unwrap_or(self.out.clone())
                .display()
        );
        let path = self.out.join("data.yaml");
        std::fs::write(&path, yaml).with_context(|| format!("writing {}", path.display()))?;
        eprintln!(
            "wrote {n} images with {boxes} boxes to {}",
            self.out.display()
        );
        Ok(ExitCode::SUCCESS)
    }
}

#[derive(Args)]
pub struct DetectionsCmd {
    /// Output directory (created).
    out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 10)]
    n: u64,
    /// Random seed: the same seed gives the same files.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Depth noise, mm (one sigma at 0.35 m).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// Nearest and farthest shoot distance "MIN,MAX", metres.
    #[arg(long, default_value = "0.2,0.6")]
    distance: String,
}

/// One frame of detections.json.
#[derive(serde::Serialize)]
struct DetectionFrame {
    depth: String,
    /// Detector-like box [x1, y1, x2, y2], pixels.
    #[serde(rename = "box")]
    bbox: [f32; 4],
    truth_box: [f32; 4],
    /// Pixels with depth inside the box.
    valid_in_box: usize,
    v0: [f32; 3],
    v1: [f32; 3],
    v2: [f32; 3],
    v3: [f32; 3],
    up: [f64; 3],
    distance_m: f64,
}

impl DetectionsCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        let range: Vec<f64> = self
            .distance
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| {
                anyhow::anyhow!(
                    "--distance `{}`: expected \"MIN,MAX\" in metres",
                    self.distance
                )
            })?;
        let [lo, hi] = range[..] else {
            anyhow::bail!(
                "--distance `{}`: expected two numbers \"MIN,MAX\"",
                self.distance
            );
        };
        if !(lo > 0.05 && hi > lo) {
            anyhow::bail!("--distance {lo},{hi}: need 0.05 < MIN < MAX");
        }
        super::check_noise(self.noise)?;
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        let params = BoxSceneParams {
            noise_mm: self.noise,
            distance_m: (lo, hi),
            ..Default::default()
        };
        let camera = CameraFile {
            depth_scale: params.depth_unit_m as f32,
            depth: params.camera,
            color: params.camera,
            depth_to_color: Default::default(),
            aligned: true,
        };
        let path = self.out.join("camera.json");
        std::fs::write(&path, serde_json::to_string_pretty(&camera)?)
            .with_context(|| format!("writing {}", path.display()))?;
        let mut frames = Vec::new();
        for i in 0..self.n {
            let Some(s) = box_scene(self.seed, i, &params) else {
                continue;
            };
            let depth = format!("{i:06}.depth.png");
            let (w, h) = (params.camera.width, params.camera.height);
            write_depth_png(
                self.out.join(&depth),
                &DepthImage {
                    width: w,
                    height: h,
                    data: s.depth.clone(),
                },
            )?;
            let [u0, v0, u1, v1] = s.detection.map(|c| c.round().max(0.0) as usize);
            let valid_in_box = (v0..v1.min(h as usize))
                .flat_map(|v| (u0..u1.min(w as usize)).map(move |u| v * w as usize + u))
                .filter(|&k| s.depth[k] > 0)
                .count();
            let [a, b, c, d] = s.vertices;
            frames.push(DetectionFrame {
                depth,
                bbox: s.detection,
                truth_box: s.truth_box,
                valid_in_box,
                v0: a,
                v1: b,
                v2: c,
                v3: d,
                up: s.up,
                distance_m: s.distance_m,
            });
        }
        let path = self.out.join("detections.json");
        let doc = serde_json::json!({"units": "m", "camera": "camera.json", "frames": frames});
        std::fs::write(&path, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!(
            "wrote {} frames, camera.json and {}",
            frames.len(),
            path.display()
        );
        Ok(ExitCode::SUCCESS)
    }
}

#[derive(Args)]
pub struct CloudsCmd {
    /// Output directory (created).
    out: PathBuf,
    /// Number of clouds.
    #[arg(long, default_value_t = 100)]
    n: usize,
    /// Random seed: the same seed gives the same files.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Depth noise, mm (one sigma at 0.35 m; grows with distance squared).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// Least tilt of a shoot's growth axis from world-up, degrees.
    #[arg(long = "tilt-min-deg", default_value_t = CloudSynthParams::default().tilt_deg.0)]
    tilt_min_deg: f64,
    /// Most tilt of a shoot's growth axis from world-up, degrees (uniform between the two).
    #[arg(long = "tilt-max-deg", default_value_t = CloudSynthParams::default().tilt_deg.1)]
    tilt_max_deg: f64,
    /// Lowest camera elevation above the horizon, degrees (90: looking straight down).
    #[arg(long = "elevation-min-deg", default_value_t = CloudSynthParams::default().elevation_deg.0)]
    elevation_min_deg: f64,
    /// Highest camera elevation above the horizon, degrees (uniform between the two).
    #[arg(long = "elevation-max-deg", default_value_t = CloudSynthParams::default().elevation_deg.1)]
    elevation_max_deg: f64,
    /// Least share of a shoot's pixels hidden behind an occluder's straight edge, 0..1.
    #[arg(long = "occlusion-min", default_value_t = CloudSynthParams::default().occlusion.0)]
    occlusion_min: f64,
    /// Most share hidden (uniform between the two; 0 and 0: nothing hidden).
    #[arg(long = "occlusion-max", default_value_t = CloudSynthParams::default().occlusion.1)]
    occlusion_max: f64,
}

/// `(lo, hi)` when `0 <= lo <= hi <= max`, else an error naming the two flags.
fn range_flags(names: (&str, &str), lo: f64, hi: f64, max: f64) -> anyhow::Result<(f64, f64)> {
    if lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= max {
        Ok((lo, hi))
    } else {
        anyhow::bail!(
            "--{} {lo} and --{} {hi}: need 0 <= min <= max <= {max}",
            names.0,
            names.1
        )
    }
}

impl SynthCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        match self {
            SynthCmd::Clouds(c) => c.run(),
            SynthCmd::Detections(c) => c.run(),
            SynthCmd::Scene(c) => c.run(),
            SynthCmd::Dataset(c) => c.run(),
        }
    }
}

impl CloudsCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        super::check_noise(self.noise)?;
        let tilt = range_flags(
            ("tilt-min-deg", "tilt-max-deg"),
            self.tilt_min_deg,
            self.tilt_max_deg,
            90.0,
        )?;
        let elevation = range_flags(
            ("elevation-min-deg", "elevation-max-deg"),
            self.elevation_min_deg,
            self.elevation_max_deg,
            90.0,
        )?;
        let occlusion = range_flags(
            ("occlusion-min", "occlusion-max"),
            self.occlusion_min,
            self.occlusion_max,
            0.9,
        )?;
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        let params = CloudSynthParams {
            noise_mm: self.noise,
            tilt_deg: tilt,
            elevation_deg: elevation,
            occlusion,
            ..Default::default()
        };
        let mut gt = GroundTruth {
            units: "m".into(),
            clouds: Vec::with_capacity(self.n),
        };
        for i in 0..self.n {
            let c = generate_one(self.seed, i as u64, &params);
            let file = format!("cloud_{i:05}.ply");
            ply::write(
                self.out.join(&file),
                &c.points,
                None,
                ply::WriteFormat::BinaryLe,
            )?;
            let [v0, v1, v2, v3] = c.vertices;
            gt.clouds.push(GtCloud {
                file,
                v0,
                v1,
                v2,
                v3,
                noise_mm: Some(self.noise),
                distance_m: Some(c.distance_m),
                up: Some(c.up),
            });
        }
        let path = self.out.join("gt.json");
        std::fs::write(&path, serde_json::to_string_pretty(&gt)?)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} clouds and {}", self.n, path.display());
        Ok(ExitCode::SUCCESS)
    }
}
