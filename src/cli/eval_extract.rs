//! `teabud eval-extract`: synthetic detections (depth frames with a shoot, foliage behind
//! and other shoots beside it, and a detector-like box) through cloud extraction and pose,
//! against their truth.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use serde::Serialize;
use teabud::cloud::extract::{ExtractParams, Extractor};
use teabud::cloud::ply::{self, WriteFormat};
use teabud::eval::{ExtractTrial, Summary, extraction_trial, percentile, summarise};
use teabud::pose::{Method, PoseEstimator};
use teabud::source::synth::boxes::{BoxSceneParams, Owner, box_scene};

use super::PoseArgs;

#[derive(Args)]
pub struct EvalExtractCmd {
    /// Number of scenes.
    #[arg(long, default_value_t = 200)]
    scenes: u64,
    /// Random seed of the scene set.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Depth noise, mm (one sigma at 0.35 m).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// Use the true box instead of the jittered detector-like one.
    #[arg(long = "truth-box")]
    truth_box: bool,
    /// Extraction parameters from this TOML file's `[extract]` section (default: built-in).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the first scenes' extracted clouds here as PLY, coloured by what each point
    /// measured (green shoot, grey foliage, orange other shoots).
    #[arg(long = "save-clouds")]
    save_clouds: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    pose: PoseArgs,
}

#[derive(Serialize)]
struct Report {
    scenes: usize,
    extracted: usize,
    no_cloud: BTreeMap<String, usize>,
    precision_mean: f64,
    recall_mean: f64,
    extract_ms: (f64, f64),
    points_in_range_median: f64,
    cluster_points_median: f64,
    pose: Summary,
    ideal: Summary,
}

impl EvalExtractCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let params = match &self.config {
            Some(path) => teabud::config::Config::load(path)?.extract,
            None => ExtractParams::default(),
        };
        params.validate()?;
        super::check_noise(self.noise)?;
        let pose = self.pose.params(Method::Opvsm)?;
        let scene_params = BoxSceneParams {
            noise_mm: self.noise,
            ..BoxSceneParams::default()
        };
        if let Some(dir) = &self.save_clouds {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let (mut extractor, mut estimator) = (Extractor::new(), PoseEstimator::new());
        let mut trials: Vec<ExtractTrial> = Vec::new();
        for i in 0..self.scenes {
            let Some(mut scene) = box_scene(self.seed, i, &scene_params) else {
                continue;
            };
            if self.truth_box {
                scene.detection = scene.truth_box;
            }
            let t = extraction_trial(&scene, &params, &pose, &mut extractor, &mut estimator);
            if let (Some(dir), true) = (&self.save_clouds, i < 10) {
                let px = extractor.cluster_pixels();
                let colors: Vec<[u8; 3]> = px
                    .iter()
                    .map(|&k| match scene.owner[k as usize] {
                        o if o == Owner::Target as u8 => [40, 170, 60],
                        o if o == Owner::Distractor as u8 => [230, 140, 30],
                        _ => [150, 150, 150],
                    })
                    .collect();
                let path = dir.join(format!("scene_{i:03}.ply"));
                ply::write(
                    &path,
                    extractor.cluster_points(),
                    Some(&colors),
                    WriteFormat::BinaryLe,
                )?;
            }
            trials.push(t);
        }
        let ok: Vec<&ExtractTrial> = trials.iter().filter(|t| t.outcome.is_ok()).collect();
        let mut no_cloud = BTreeMap::new();
        for t in &trials {
            if let Err(e) = &t.outcome {
                let name = format!("{e:?}");
                let kind = name
                    .split([' ', '(', '{'])
                    .next()
                    .unwrap_or("?")
                    .to_string();
                *no_cloud.entry(kind).or_insert(0) += 1;
            }
        }
        let mean = |f: fn(&ExtractTrial) -> f64| {
            ok.iter().map(|t| f(t)).sum::<f64>() / ok.len().max(1) as f64
        };
        let times: Vec<f64> = trials.iter().map(|t| t.extract_ms).collect();
        let stat = |f: fn(&teabud::cloud::extract::ExtractStats) -> usize| {
            let v: Vec<f64> = ok
                .iter()
                .map(|t| f(t.outcome.as_ref().expect("ok")) as f64)
                .collect();
            percentile(&v, 0.5)
        };
        let pose_trials: Vec<_> = trials.iter().map(|t| t.pose).collect();
        let ideal_trials: Vec<_> = trials.iter().map(|t| t.ideal).collect();
        let report = Report {
            scenes: trials.len(),
            extracted: ok.len(),
            no_cloud,
            precision_mean: mean(|t| t.precision),
            recall_mean: mean(|t| t.recall),
            extract_ms: (percentile(&times, 0.5), percentile(&times, 0.99)),
            points_in_range_median: stat(|s| s.in_range),
            cluster_points_median: stat(|s| s.cluster_points),
            pose: summarise("extracted", &pose_trials),
            ideal: summarise("ideal", &ideal_trials),
        };
        if self.json {
            outln!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            outln!(
                "{} scenes (seed {}, noise {} mm, {} box): {} clouds extracted, no cloud: {:?}",
                report.scenes,
                self.seed,
                self.noise,
                if self.truth_box {
                    "true"
                } else {
                    "detector-like"
                },
                report.extracted,
                report.no_cloud
            );
            outln!(
                "cluster precision {:.1} %, recall {:.1} %; points in range median {}, cluster median {}",
                100.0 * report.precision_mean,
                100.0 * report.recall_mean,
                report.points_in_range_median,
                report.cluster_points_median
            );
            outln!(
                "extraction time median {:.2} ms, p99 {:.2} ms",
                report.extract_ms.0,
                report.extract_ms.1
            );
            for s in [&report.pose, &report.ideal] {
                outln!(
                    "pose from {:9} cloud: {:5.1} % correct, Z median {:.1} deg, origin median {:.1} mm",
                    s.method,
                    s.correct_pct,
                    s.z_deg.0,
                    s.origin_mm.0
                );
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}
