//! `teabud eval-scene`: is the tea-field renderer realistic? Pose accuracy on clouds cut
//! from its frames with the true boxes, against the cloud-level generator's clouds seen by
//! the same camera.

use std::process::ExitCode;

use clap::Args;
use teabud::cloud::extract::ExtractParams;
use teabud::eval::scene_check;
use teabud::pose::Method;
use teabud::source::synth::scene::SceneParams;

use super::PoseArgs;

#[derive(Args)]
pub struct EvalSceneCmd {
    /// Recordings (seeds SEED, SEED + 1, ..).
    #[arg(long, default_value_t = 10)]
    recordings: u64,
    /// Frames per recording (8 cm apart).
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// First seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Depth noise, mm (one sigma at 0.35 m).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// Only buds at least this visible.
    #[arg(long = "min-visible", default_value_t = 0.9)]
    min_visible: f64,
    /// Extraction parameters from this TOML file's `[extract]` section (default: built-in).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    pose: PoseArgs,
}

impl EvalSceneCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        super::check_noise(self.noise)?;
        let scene = SceneParams {
            noise_mm: self.noise,
            ..SceneParams::default()
        };
        let pose = self.pose.params(Method::Opvsm)?;
        let extract = match &self.config {
            Some(path) => teabud::config::Config::load(path)?.extract,
            None => ExtractParams::default(),
        };
        let r = scene_check(
            self.seed,
            self.recordings,
            self.frames,
            self.min_visible,
            &scene,
            &extract,
            &pose,
        );
        if self.json {
            outln!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            outln!(
                "{} buds (visible >= {}, 0.2-0.6 m), {} without a cloud",
                r.buds,
                self.min_visible,
                r.no_cloud
            );
            for s in [&r.rendered, &r.cut.own_only, &r.ideal, &r.generated] {
                outln!(
                    "{:34} {:5.1} % correct, Z median {:.1} deg, origin median {:.1} mm",
                    s.method,
                    s.correct_pct,
                    s.z_deg.0,
                    s.origin_mm.0
                );
            }
            outln!(
                "difference to the generator: {:+.1} points cut with the true boxes, {:+.1} points cut perfectly",
                r.rendered.correct_pct - r.generated.correct_pct,
                r.ideal.correct_pct - r.generated.correct_pct
            );
            let c = &r.cut;
            outln!(
                "the cut: {} of {} cuts hold another shoot's points, {} an older leaf's; \
                 wrong but right on their own points alone: {} with another shoot, {} with an \
                 older leaf; {:.1} % of a bud's measured points missed (mean)",
                c.with_other_bud,
                r.buds,
                c.with_older_leaf,
                c.lost_to_other_bud,
                c.lost_to_older_leaf,
                c.own_missed_pct
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}
