//! `teabud eval-verify`: which boxes the pose verification keeps, on rendered tea-field
//! frames cut with the boxes of true buds, of older leaves and of bare canopy.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use teabud::config::Config;
use teabud::eval::verify::{KindCounts, verify_check};
use teabud::source::synth::scene::SceneParams;
use teabud::source::synth::style::StyleFamily;

#[derive(Args)]
pub struct EvalVerifyCmd {
    /// Recordings (seeds SEED, SEED + 1, ..).
    #[arg(long, default_value_t = 6)]
    recordings: u64,
    /// Frames per recording (8 cm apart).
    #[arg(long, default_value_t = 6)]
    frames: usize,
    /// First seed.
    #[arg(long, default_value_t = 700)]
    seed: u64,
    /// Depth noise, mm (one sigma at 0.35 m).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// The look of the recordings (see `synth scene --style`).
    #[arg(long, value_enum, default_value_t = StyleFamily::Classic)]
    style: StyleFamily,
    /// Buds at least this visible are tried.
    #[arg(long = "min-visible", default_value_t = 0.5)]
    min_visible: f64,
    /// `[extract]`, `[pose]` and `[verify]` from this config file (default: built-in).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Time budget of each pose, ms: high by default so that no search is cut short and the
    /// counts do not depend on the machine's speed.
    #[arg(long = "budget-ms", default_value_t = 1000.0)]
    budget_ms: f64,
    /// Write every box (kind, box, evidence, confidence, rejection) here, one JSON a line.
    #[arg(long)]
    trials: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

impl EvalVerifyCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        super::check_noise(self.noise)?;
        anyhow::ensure!(
            self.budget_ms > 0.0 && self.budget_ms <= teabud::config::MAX_BUDGET_MS,
            "--budget-ms {} must be a positive number of ms, at most {}",
            self.budget_ms,
            teabud::config::MAX_BUDGET_MS
        );
        let config = match &self.config {
            Some(path) => Config::load(path)?,
            None => Config::default(),
        };
        let scene = SceneParams {
            noise_mm: self.noise,
            style: self.style,
            ..SceneParams::default()
        };
        let pose = config
            .pose
            .params(Duration::from_secs_f64(self.budget_ms / 1e3));
        let r = verify_check(
            self.seed,
            self.recordings,
            self.frames,
            self.min_visible,
            &scene,
            &config.extract,
            &pose,
            &config.verify,
        );
        if let Some(path) = &self.trials {
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .with_context(|| format!("creating {}", path.display()))?,
            );
            for t in &r.trials {
                writeln!(f, "{}", serde_json::to_string(t)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            f.flush()
                .with_context(|| format!("writing {}", path.display()))?;
        }
        if self.json {
            let doc = serde_json::json!({
                "seed": self.seed, "recordings": self.recordings, "frames": self.frames,
                "bud": r.bud, "older_leaf": r.older_leaf, "canopy": r.canopy,
            });
            outln!("{doc}");
        } else {
            outln!(
                "seeds {}..{}, {} frames each: boxes kept as targets / rejected / without a pose",
                self.seed,
                self.seed + self.recordings - 1,
                self.frames
            );
            let row = |name: &str, c: &KindCounts| {
                let pct = |n: usize| 100.0 * n as f64 / c.boxes.max(1) as f64;
                format!(
                    "{name:>12} {:>5} boxes: kept {:>5} ({:5.1} %), rejected {:>5} ({:5.1} %), no pose {:>4}",
                    c.boxes,
                    c.kept,
                    pct(c.kept),
                    c.rejected,
                    pct(c.rejected),
                    c.no_pose
                )
            };
            outln!("{}", row("true bud", &r.bud));
            outln!("{}", row("older leaf", &r.older_leaf));
            outln!("{}", row("canopy", &r.canopy));
        }
        Ok(ExitCode::SUCCESS)
    }
}
