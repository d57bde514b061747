//! Subcommands. Each parses its arguments, calls the library and prints; errors carry
//! context naming the file and what failed.

/// `println!` that returns the write's error instead of panicking: a reader that goes away
/// (`teabud pose .. | head`) is a broken pipe, which `main` ends quietly on.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($arg)*)?
    }};
}

mod cloud_cmd;
mod detect_cmd;
mod eval_detect;
mod eval_extract;
mod eval_pose;
mod eval_scene;
mod eval_verify;
mod frames_cmd;
mod loss_cmd;
mod pose_cmd;
#[cfg(feature = "realsense")]
mod record_cmd;
mod replay;
mod svg;
mod synth;

use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use teabud::pose::init::Init;
use teabud::pose::refine::Refine;
use teabud::pose::{Denoise, Method, PoseParams};

#[derive(Parser)]
#[command(
    name = "teabud",
    version,
    about = "Tea bud (BL1) detection and 6-DOF pose for a picking robot"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect buds in one image with a YOLO ONNX model (tract).
    Detect(detect_cmd::DetectCmd),
    /// A detector's precision, recall, mAP50 and mAP50-95 on YOLO-labelled images (boxes or
    /// polygons), as the yolov5 trainer's validation counts them.
    EvalDetect(eval_detect::EvalDetectCmd),
    /// Estimate the pose of the bud in one cloud (denoising, voxel filter, OPVSM or PCA).
    Pose(pose_cmd::PoseCmd),
    /// Report the paper's loss, term by term, of a given vertex set on a cloud as given.
    Loss(loss_cmd::LossCmd),
    /// Run every cloud of a gt.json directory through each method and report accuracy.
    EvalPose(eval_pose::EvalPoseCmd),
    /// Synthetic detections through cloud extraction and pose, against their truth.
    EvalExtract(eval_extract::EvalExtractCmd),
    /// Rendered tea-field frames (true boxes) against the cloud generator: pose accuracy.
    EvalScene(eval_scene::EvalSceneCmd),
    /// Rendered tea-field frames cut with the boxes of true buds, older leaves and bare
    /// canopy: which the pose verification keeps as targets.
    EvalVerify(eval_verify::EvalVerifyCmd),
    /// Replay a recording through the whole pipeline: poses as JSON Lines / UDP, a summary.
    Replay(replay::ReplayCmd),
    /// The live service: the RealSense camera (`[source] input = "camera"`, feature
    /// `realsense`) or `[source] recording`, paced.
    Run(replay::RunCmd),
    /// Record the live RealSense camera to the directory format (`--frames N` or until
    /// SIGINT).
    #[cfg(feature = "realsense")]
    Record(record_cmd::RecordCmd),
    /// Replay a synthetic recording (lossless) and score it against its gt.json.
    EvalReplay(replay::EvalReplayCmd),
    /// The configuration file: print the documented default, or check a file.
    Config(replay::ConfigCmd),
    /// Recordings: what they hold, and export to the directory format.
    #[command(subcommand)]
    Frames(frames_cmd::FramesCmd),
    /// The cloud filters one at a time on PLY files (radius outlier, DBSCAN, voxel).
    #[command(subcommand)]
    Cloud(cloud_cmd::CloudCmd),
    /// Generate synthetic data with ground truth.
    #[command(subcommand)]
    Synth(synth::SynthCmd),
}

/// Pose parameters shared by `pose` and `eval-pose`.
#[derive(Args, Debug, Clone)]
pub struct PoseArgs {
    /// Graph size n (vertices v0..vn): 3 for BL1, 4 for BL2.
    #[arg(long, default_value_t = 3)]
    n: usize,
    /// Spare arms of the last start hypothesis (tried when no other has a confidently
    /// supported stem): the stem is chosen among all arms, the spares dropped. 0: not tried.
    #[arg(long = "spare-arms", default_value_t = PoseParams::default().spare_arms)]
    spare_arms: usize,
    /// Drop the points farther than this from the fitted graph and fit again, mm (0: off).
    #[arg(long = "trim-mm", default_value_t = PoseParams::default().trim * 1e3)]
    trim_mm: f64,
    /// Neighbours tried per query vertex.
    #[arg(long, default_value_t = PoseParams::default().k)]
    k: usize,
    /// Iteration limit T (loss evaluations over all starts).
    #[arg(long = "max-iterations", default_value_t = PoseParams::default().max_iterations)]
    max_iterations: usize,
    /// Time budget of the estimate, milliseconds: at it the best pose so far is returned,
    /// marked truncated.
    #[arg(long = "budget-ms", default_value_t = PoseParams::default().budget.as_secs_f64() * 1e3)]
    budget_ms: f64,
    /// Most points handed to the search (the grid grows until the cloud fits).
    #[arg(long = "max-points", default_value_t = PoseParams::default().max_points)]
    max_points: usize,
    /// Voxel cell "X,Y,Z" in metres.
    #[arg(long, default_value = "0.002,0.002,0.001", value_parser = parse_vec3)]
    voxel: [f32; 3],
    /// Start(s) of the search: `hypotheses` (default: up to four starts, the best-supported
    /// stem wins), `geodesic`, `tips`, `axis`, `multi`, or the paper's under its two
    /// readings: `paper` (equal spacing in point order), `paper-axis` (along the main axis).
    #[arg(long, value_enum, default_value_t = Init::Hypotheses)]
    init: Init,
    /// Refinement after the search: `junction` (default), `stem`, `stemaxis`, or `off`, the
    /// paper's frame.
    #[arg(long, value_enum, default_value_t = Refine::Junction)]
    refine: Refine,
    /// Picking point distance below the origin along the stem, millimetres.
    #[arg(long = "picking-mm", default_value_t = 5.0)]
    picking_mm: f64,
    /// World-up in the camera frame "x,y,z" (prior for telling the stem from the bud);
    /// "0,0,0" for none. Given, it counts as measured (`--up-prior` leans towards it); left
    /// out, image-up "0,-1,0" is a guess and Z is not leant.
    #[arg(long, value_parser = parse_vec3)]
    up: Option<[f32; 3]>,
    /// Depth denoising (a median along the rays, radius in mm) of clouds noisier than
    /// `--denoise-threshold-mm`; 0 turns it off.
    #[arg(long = "denoise-mm", default_value_t = 1.5)]
    denoise_mm: f32,
    /// Denoise only clouds whose estimated depth noise exceeds this (mm); 0: every cloud.
    #[arg(long = "denoise-threshold-mm", default_value_t = 1.5)]
    denoise_threshold_mm: f32,
    /// Depth of the stem's axis behind its visible surface, mm: the refined origin is moved
    /// this far away from the camera (0: keep it on the surface line).
    #[arg(long = "stem-axis-depth-mm", default_value_t = 1.1)]
    stem_axis_depth_mm: f64,
    /// Camera centre "x,y,z" in the cloud's frame (metres): the origin for camera-frame
    /// clouds; the refinement discounts depth noise along the rays from it.
    #[arg(long, default_value = "0,0,0", value_parser = parse_vec3)]
    viewpoint: [f32; 3],
    /// Leave a cloud that shows no stem to the search's guess (by default its pose comes from
    /// the bud and the leaf, `stem_hidden`).
    #[arg(long = "no-hidden-stem")]
    no_hidden_stem: bool,
    /// Lean the reported Z this share of the way towards a measured up (`--up` given, or the
    /// truth's; 0: not at all), a hidden stem's pose (from the bud and the leaf) too.
    #[arg(long = "up-prior", default_value_t = PoseParams::default().up_prior)]
    up_prior: f64,
    /// A stem found more than this many degrees from a measured up (`--up` given, or the
    /// truth's) is taken for a leaf or another object: the pose comes from the bud and the
    /// leaf (`stem_hidden`); 180: off.
    #[arg(long = "max-stem-tilt-deg", default_value_t = teabud::pose::MAX_STEM_TILT_DEG)]
    max_stem_tilt_deg: f64,
    /// The spread of a shoot's tilt from a measured up in the plane through the camera and
    /// its stem, degrees: a stem whose slope in depth its points leave unmeasured is leant
    /// towards up in that plane (0: off).
    #[arg(long = "view-prior-deg", default_value_t = teabud::pose::VIEW_PRIOR_DEG)]
    view_prior_deg: f64,
}

impl PoseArgs {
    fn params(&self, method: Method) -> anyhow::Result<PoseParams> {
        let max = teabud::config::MAX_BUDGET_MS;
        if !(self.budget_ms.is_finite() && (0.0..=max).contains(&self.budget_ms)) {
            anyhow::bail!(
                "--budget-ms {} must be a number of ms in 0..={max}",
                self.budget_ms
            );
        }
        let denoise = (self.denoise_mm != 0.0).then(|| Denoise {
            radius: self.denoise_mm / 1e3,
            threshold: self.denoise_threshold_mm / 1e3,
            ..Denoise::default()
        });
        let p = PoseParams {
            method,
            denoise,
            n: self.n,
            spare_arms: self.spare_arms,
            trim: self.trim_mm / 1e3,
            k: self.k,
            max_iterations: self.max_iterations,
            budget: Duration::from_secs_f64(self.budget_ms / 1e3),
            voxel_cell: self.voxel,
            max_points: self.max_points,
            init: self.init,
            refine: self.refine,
            picking_distance: self.picking_mm / 1e3,
            up: self
                .up
                .map_or(PoseParams::default().up, |u| u.map(|c| c as f64)),
            up_measured: self.up.is_some(),
            viewpoint: self.viewpoint.map(|c| c as f64),
            stem_axis_depth: self.stem_axis_depth_mm / 1e3,
            hidden_stem: !self.no_hidden_stem,
            up_prior: self.up_prior,
            max_stem_tilt: self.max_stem_tilt_deg.to_radians(),
            view_prior: self.view_prior_deg.to_radians(),
        };
        p.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(p)
    }
}

/// Parses "x,y,z" (metres).
pub fn parse_vec3(s: &str) -> Result<[f32; 3], String> {
    parse_floats(s, "x,y,z")
}

/// Parses `N` comma-separated finite numbers; `shape` names them in the error.
pub fn parse_floats<const N: usize>(s: &str, shape: &str) -> Result<[f32; N], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f32>()
                .map_err(|_| format!("`{t}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    match <[f32; N]>::try_from(v) {
        Ok(a) if a.iter().all(|c| c.is_finite()) => Ok(a),
        _ => Err(format!(
            "expected {N} finite numbers \"{shape}\", got `{s}`"
        )),
    }
}

/// Checks a `--noise` value (millimetres).
pub fn check_noise(noise: f64) -> anyhow::Result<()> {
    if noise.is_finite() && noise >= 0.0 {
        Ok(())
    } else {
        anyhow::bail!("--noise {noise} must be a non-negative number of millimetres")
    }
}

/// Parses and runs the command line.
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    // Logs (tracing) to stderr; RUST_LOG=teabud=debug shows spans per stage and every drop.
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::Pose(c) => c.run(),
        Command::Detect(c) => c.run(),
        Command::EvalDetect(c) => c.run(),
        Command::Loss(c) => c.run(),
        Command::EvalPose(c) => c.run(),
        Command::EvalVerify(c) => c.run(),
        Command::Synth(c) => c.run(),
        Command::Cloud(c) => c.run(),
        Command::EvalExtract(c) => c.run(),
        Command::Frames(c) => c.run(),
        Command::EvalScene(c) => c.run(),
        Command::Replay(c) => c.run(),
        Command::Run(c) => c.run(),
        #[cfg(feature = "realsense")]
        Command::Record(c) => c.run(),
        Command::EvalReplay(c) => c.run(),
        Command::Config(c) => c.run(),
    }
}
