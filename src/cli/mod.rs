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
mod flags;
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
use teabud::pose::{Method, PoseParams};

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

/// Pose parameters shared by `pose` and `eval-pose`: the `[pose]` fields by their own names,
/// and what a cloud on its own needs besides (its voxel grid, viewpoint and up, a budget).
#[derive(Args, Debug, Clone)]
pub struct PoseArgs {
    #[command(flatten)]
    set: flags::PoseFlags,
    /// Time budget of each estimate, milliseconds: at it the best pose so far is returned,
    /// marked truncated. Left out, the iteration limit alone stops the search (as in a
    /// lossless replay), so the result is the same on any machine.
    #[arg(long = "budget-ms")]
    budget_ms: Option<f64>,
    /// Voxel cell "X,Y,Z" in metres (`[extract] voxel_cell` in the service).
    #[arg(long, default_value = "0.002,0.002,0.001", value_parser = parse_vec3)]
    voxel: [f32; 3],
    /// Most points handed to the search: the grid grows until the cloud fits (`[extract]
    /// max_points` in the service).
    #[arg(long = "max-points", default_value_t = teabud::cloud::extract::ExtractParams::default().max_points)]
    max_points: usize,
    /// World-up in the camera frame "x,y,z" (prior for telling the stem from the bud);
    /// "0,0,0" for none. Given, it counts as measured (`--up-prior` leans towards it); left
    /// out, `[pose] up` (image-up) is a guess and Z is not leant.
    #[arg(long, value_parser = parse_vec3)]
    up: Option<[f32; 3]>,
    /// Camera centre "x,y,z" in the cloud's frame (metres): the origin for camera-frame
    /// clouds; the refinement discounts depth noise along the rays from it.
    #[arg(long, default_value = "0,0,0", value_parser = parse_vec3)]
    viewpoint: [f32; 3],
}

/// The search's budget when none is given: long enough that only the iteration limit stops
/// it.
const UNTIMED: Duration = Duration::from_secs(3600);

impl PoseArgs {
    fn params(&self, method: Method) -> anyhow::Result<PoseParams> {
        let max = teabud::config::MAX_BUDGET_MS;
        let budget = match self.budget_ms {
            None => UNTIMED,
            Some(ms) if ms.is_finite() && (0.0..=max).contains(&ms) => {
                Duration::from_secs_f64(ms / 1e3)
            }
            Some(ms) => anyhow::bail!("--budget-ms {ms} must be a number of ms in 0..={max}"),
        };
        let config = teabud::config::Config::parse_with("", &self.set.0)
            .map_err(|e| anyhow::anyhow!("{}", e.to_string().trim_start_matches(": ")))?;
        let mut p = PoseParams {
            method,
            voxel_cell: self.voxel,
            max_points: self.max_points,
            viewpoint: self.viewpoint.map(|c| c as f64),
            ..config.pose.params(budget)
        };
        if let Some(up) = self.up {
            p.up = up.map(|c| c as f64);
            p.up_measured = true;
        }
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
    // The DDS library's warnings are about its own discovery bookkeeping (a peer without a
    // locator yet), and its socket layer's one error is on leaving, at shutdown, a multicast
    // group a loopback-only participant never joined: only its other errors by default
    // (RUST_LOG=rustdds=warn for everything).
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new(
                    "warn,rustdds=error,rustdds::network::udp_listener=off",
                )
            }),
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
