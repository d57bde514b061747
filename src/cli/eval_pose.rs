use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use teabud::cloud::ply;
use teabud::cloud::voxel::VoxelFilter;
use teabud::eval::{GroundTruth, Summary, Trial, summarise};
use teabud::pose::init::Init;
use teabud::pose::refine::Refine;
use teabud::pose::{Method, PoseEstimator, PoseParams};

use super::PoseArgs;

#[derive(Args)]
pub struct EvalPoseCmd {
    /// Directory holding gt.json and its PLY files.
    dir: PathBuf,
    /// Methods to compare. `pca`: the baseline; `opvsm`: the settings of this command line
    /// (the shipped defaults); the paper's method (its loss, search and frame, no denoising)
    /// under the two readings of its equal-spacing start: `opvsm-paper` (equal spacing in
    /// the cloud's point order) and `opvsm-paper-axis` (equal spacing along the principal
    /// axis); `opvsm-axis`, `opvsm-tips`: other starts of ours; `opvsm-geo-stemaxis`,
    /// `opvsm-geo-stem`: the geodesic start with the stem-line refinements.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "pca,opvsm-paper,opvsm-paper-axis,opvsm"
    )]
    methods: Vec<String>,
    /// Evaluate only the first N clouds.
    #[arg(long)]
    limit: Option<usize>,
    /// Print JSON (one summary per method) instead of a table.
    #[arg(long)]
    json: bool,
    /// Use each cloud's `up` from gt.json (the robot's calibrated gravity direction) instead
    /// of `--up`.
    #[arg(long = "up-from-gt")]
    up_from_gt: bool,
    /// Also write one JSON line per method and cloud to this file: the cloud's file, its Z
    /// and origin errors, whether it is correct, and what the estimate reported about its
    /// stem (for studying which clouds a change wins or loses).
    #[arg(long = "per-cloud", value_name = "OUT.jsonl")]
    per_cloud: Option<PathBuf>,
    /// Hand each estimate the cloud as the service's extraction does: voxel-filtered on
    /// `--voxel` and capped at `--max-points` first (outside the timed estimate). Without it
    /// the estimate takes the whole PLY, up to thousands of points, and its own denoising
    /// and voxel filter run on all of them.
    #[arg(long)]
    extracted: bool,
    #[command(flatten)]
    pose: PoseArgs,
}

fn variant(name: &str, base: &PoseArgs) -> anyhow::Result<PoseParams> {
    let mut p = base.params(Method::Opvsm)?;
    match name {
        "pca" => p.method = Method::Pca,
        // The command line's settings (the shipped defaults unless overridden).
        "opvsm" => {}
        // The paper: equal-spacing start, roles as initialised, its frame.
        "opvsm-paper" => (p.init, p.refine, p.denoise) = (Init::Paper, Refine::Off, None),
        // The paper read as equal spacing along the cloud's principal axis (both ends tried
        // as v0's, the lower loss kept).
        "opvsm-paper-axis" => (p.init, p.refine, p.denoise) = (Init::PaperAxis, Refine::Off, None),
        "opvsm-axis" => (p.init, p.refine) = (Init::Axis, Refine::Off),
        "opvsm-tips" => (p.init, p.refine) = (Init::Tips, Refine::Off),
        "opvsm-geo" => (p.init, p.refine) = (Init::Geodesic, Refine::Off),
        "opvsm-geo-junction" => (p.init, p.refine) = (Init::Geodesic, Refine::Junction),
        "opvsm-hyp" => (p.init, p.refine) = (Init::Hypotheses, Refine::Junction),
        "opvsm-multi" => (p.init, p.refine) = (Init::Multi, Refine::Off),
        "opvsm-multi-junction" => (p.init, p.refine) = (Init::Multi, Refine::Junction),
        "opvsm-tips-junction" => (p.init, p.refine) = (Init::Tips, Refine::Junction),
        "opvsm-geo-stemaxis" => (p.init, p.refine) = (Init::Geodesic, Refine::StemAxis),
        "opvsm-geo-stem" => (p.init, p.refine) = (Init::Geodesic, Refine::Stem),
        other => anyhow::bail!("--methods: unknown method `{other}`"),
    }
    Ok(p)
}

impl EvalPoseCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let gt_path = self.dir.join("gt.json");
        let text =
            std::fs::read_to_string(&gt_path).with_context(|| format!("{}", gt_path.display()))?;
        let gt: GroundTruth =
            serde_json::from_str(&text).with_context(|| format!("{}", gt_path.display()))?;
        let take = self.limit.unwrap_or(usize::MAX);
        let mut clouds = Vec::new();
        let mut voxel = VoxelFilter::new();
        for c in gt.clouds.iter().take(take) {
            let pts = ply::read(self.dir.join(&c.file))?;
            let truth = c.pose().with_context(|| {
                format!(
                    "{}: {}: degenerate true vertices",
                    gt_path.display(),
                    c.file
                )
            })?;
            let up = if self.up_from_gt {
                Some(c.up.with_context(|| {
                    format!(
                        "{}: {}: no `up` for --up-from-gt",
                        gt_path.display(),
                        c.file
                    )
                })?)
            } else {
                None
            };
            let points = if self.extracted {
                let mut out = Vec::new();
                voxel.filter_capped(&pts.points, self.pose.voxel, self.pose.max_points, &mut out);
                out
            } else {
                pts.points
            };
            clouds.push((points, truth, up));
        }
        let mut est = PoseEstimator::new();
        let mut summaries: Vec<Summary> = Vec::new();
        let mut lines = String::new();
        for name in &self.methods {
            let params = variant(name, &self.pose)?;
            let mut trials: Vec<Trial> = Vec::with_capacity(clouds.len());
            for ((pts, truth, up), c) in clouds.iter().zip(&gt.clouds) {
                let params = PoseParams {
                    up: up.unwrap_or(params.up),
                    up_measured: params.up_measured || up.is_some(),
                    ..params
                };
                let result = est.estimate(pts, &params);
                let trial = Trial::of(&result, truth);
                if self.per_cloud.is_some() {
                    let d = trial.deviation;
                    let e = result.as_ref().ok();
                    lines.push_str(&serde_json::to_string(&serde_json::json!({
                        "method": name,
                        "file": c.file,
                        "correct": d.is_some_and(|d| d.correct()),
                        "z_deg": d.map(|d| d.z_deg),
                        "origin_mm": d.map(|d| d.origin_m * 1e3),
                        "stem_support": e.and_then(|e| e.stem_support),
                        "stem_hidden": e.map(|e| e.stem_hidden),
                        "trimmed": e.map(|e| e.trimmed),
                        "time_ms": e.map(|e| e.elapsed.as_secs_f64() * 1e3),
                        "iterations": e.map(|e| e.iterations),
                        "searches": e.map(|e| e.searches),
                        "fits": e.map(|e| e.fits),
                        "refits": e.map(|e| e.refits),
                        "hypothesis": e.and_then(|e| e.hypothesis),
                        "points_in": e.map(|e| e.points_in),
                        "points_used": e.map(|e| e.points_used),
                        "denoised": e.map(|e| e.denoised),
                        "truncated": e.map(|e| e.truncated),
                        "origin": e.map(|e| [e.pose.origin.x, e.pose.origin.y, e.pose.origin.z]),
                        "vertices": e.map(|e| e.vertices.to_vec()),
                        "z": e.map(|e| {
                            let z = e.pose.z();
                            [z.x, z.y, z.z]
                        }),
                        "error": result.as_ref().err().map(|e| e.to_string()),
                    }))?);
                    lines.push('\n');
                }
                trials.push(trial);
            }
            summaries.push(summarise(name, &trials));
        }
        if let Some(p) = &self.per_cloud {
            std::fs::write(p, lines).with_context(|| format!("writing {}", p.display()))?;
        }
        if self.json {
            outln!("{}", serde_json::to_string_pretty(&summaries)?);
            return Ok(ExitCode::SUCCESS);
        }
        outln!("{} clouds from {}", clouds.len(), self.dir.display());
        outln!(
            "{:<16} {:>8} {:>15} {:>17} {:>10} {:>7} {:>15} {:>7} {:>5}",
            "method",
            "correct",
            "Z deg med/p90",
            "origin mm med/p90",
            "plane med",
            "X side",
            "time ms med/p99",
            "points",
            "cut"
        );
        for s in &summaries {
            outln!(
                "{:<16} {:>7.1}% {:>7.2} /{:>6.2} {:>8.2} /{:>7.2} {:>10.2} {:>6.0}% {:>7.3} /{:>6.3} {:>7.0} {:>5}",
                s.method,
                s.correct_pct,
                s.z_deg.0,
                s.z_deg.1,
                s.origin_mm.0,
                s.origin_mm.1,
                s.plane_deg_median,
                s.x_side_pct,
                s.time_ms.0,
                s.time_ms.1,
                s.points_used_median,
                s.truncated
            );
        }
        outln!(
            "correct: Z error <= 15 deg and origin error <= 5 mm; failed estimates count as wrong; \
             X side: share of the correct poses whose X (bud-leaf plane normal) points to the true side"
        );
        Ok(ExitCode::SUCCESS)
    }
}
