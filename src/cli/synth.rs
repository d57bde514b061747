use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use teabud::cloud::ply;
use teabud::eval::{GroundTruth, GtCloud};
use teabud::source::synth::clouds::{CloudSynthParams, generate_one};

#[derive(Subcommand)]
pub enum SynthCmd {
    /// Synthetic BL1 clouds as a depth camera sees them, with gt.json.
    Clouds(CloudsCmd),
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
        }
    }
}

impl CloudsCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        if !(self.noise.is_finite() && self.noise >= 0.0) {
            anyhow::bail!(
                "--noise {} must be a non-negative number of millimetres",
                self.noise
            );
        }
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
