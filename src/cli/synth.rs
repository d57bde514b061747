use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use teabud::cloud::ply;
use teabud::eval::{GroundTruth, GtCloud};
use teabud::source::camera_file::CameraFile;
use teabud::source::image::{DepthImage, write_depth_png};
use teabud::source::synth::boxes::{BoxSceneParams, box_scene};
use teabud::source::synth::clouds::{CloudSynthParams, generate_one};

#[derive(Subcommand)]
pub enum SynthCmd {
    /// Synthetic BL1 clouds as a depth camera sees them, with gt.json.
    Clouds(CloudsCmd),
    /// Synthetic detections: aligned depth frames (16-bit PNG) with a shoot, foliage and
    /// other shoots, camera.json, and detections.json (detector-like box, true box and
    /// vertices per frame).
    Detections(DetectionsCmd),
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
}

impl SynthCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        match self {
            SynthCmd::Clouds(c) => c.run(),
            SynthCmd::Detections(c) => c.run(),
        }
    }
}

impl CloudsCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        super::check_noise(self.noise)?;
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        let params = CloudSynthParams {
            noise_mm: self.noise,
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
