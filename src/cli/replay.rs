//! `teabud replay`, `teabud run`, `teabud eval-replay`, `teabud config`: the service.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use clap::{Args, ValueEnum};
use teabud::cloud::ply::{self, WriteFormat};
use teabud::config::{Config, Policy};
use teabud::detect::{Detector, Model};
use teabud::eval::{
    GroundTruth, GtCloud, MatchedBud, SceneTruth, TrackedBud, TruthDetect, score_replay,
    score_tracks,
};
use teabud::pipeline::stats::{RunSummary, Stat};
use teabud::pipeline::{Detect, ModelDetect, RunOptions};
use teabud::sink::annotate::Annotate;
use teabud::sink::clouds::SaveClouds;
use teabud::sink::collect::Collect;
use teabud::sink::progress::Progress;
use teabud::sink::{FrameOutput, OutputSpec, Sink, SinkError};
use teabud::source::repeat::Repeat;

use super::flags::ConfigFlags;

/// Which detector a replay uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DetectorKind {
    /// The ONNX model of the config (`detect.model`, or `--detect-model`).
    Model,
    /// The recording's true boxes (its `gt.json`): measures the stages after detection.
    Truth,
}

/// Options shared by `replay` and `eval-replay`.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// The recording (directory format, ROS 1 .bag, ROS 2 .db3).
    recording: PathBuf,
    /// Config file (TOML); defaults apply to everything it leaves out.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Detector.
    #[arg(long, value_enum, default_value_t = DetectorKind::Model)]
    detector: DetectorKind,
    /// Play the recording this many times in a row (soak runs, steady memory).
    #[arg(long = "loop", default_value_t = 1)]
    repeat: u64,
    /// Stop after this many frames.
    #[arg(long = "max-frames")]
    max_frames: Option<u64>,
    /// Any config field, over the file's value.
    #[command(flatten)]
    set: ConfigFlags,
}

#[derive(Args)]
pub struct ReplayCmd {
    #[command(flatten)]
    args: ReplayArgs,
    /// Where poses go (repeatable): `jsonl:-` (stdout), `jsonl:PATH`, `udp:HOST:PORT`,
    /// `ros2:TOPIC` (docs/ros2.md).
    #[arg(long = "output", default_value = "jsonl:-")]
    outputs: Vec<String>,
    /// Pace the recording at its timestamps under the live policy (frames that arrive while
    /// the detector is busy are dropped, as on the robot).
    #[arg(long)]
    realtime: bool,
    /// Like `--realtime`, but paced at this frame rate instead of the recording's timestamps
    /// (a camera running at that rate).
    #[arg(long)]
    fps: Option<f64>,
    /// Write each frame with boxes, pose axes and picking points here (PNG per frame).
    #[arg(long)]
    annotate: Option<PathBuf>,
    /// Write each bud's cloud with its fitted graph here (PLY per bud).
    #[arg(long = "save-clouds")]
    save_clouds: Option<PathBuf>,
    /// Write the closing summary here as JSON.
    #[arg(long = "summary-json")]
    summary_json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
pub struct RunCmd {
    /// Config file (TOML): `[source]` picks the camera (`[camera]`) or a recording.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Any config field, over the file's value.
    #[command(flatten)]
    set: ConfigFlags,
}

#[derive(Args)]
pub struct EvalReplayCmd {
    #[command(flatten)]
    args: ReplayArgs,
    /// True buds less visible than this are not counted (the YOLO labels' threshold).
    #[arg(long = "min-visible", default_value_t = 0.3)]
    min_visible: f64,
    /// Break the matched buds' wrong poses down by what their cloud holds against the true
    /// shoot (another object, no stem, foreign points, Z or origin off); JSON key `misses`.
    #[arg(long)]
    breakdown: bool,
    /// Write each matched bud's cloud, as extracted from the frame (`fSEQ_budID.ply`), and its
    /// truth and world-up (`gt.json`) to this directory: the format of `teabud synth clouds`,
    /// so `teabud eval-pose DIR --up-from-gt` studies the pose stage on the detector's cuts.
    /// Matched buds whose pose failed have no cloud kept and are left out.
    #[arg(long = "save-matched")]
    save_matched: Option<PathBuf>,
    /// Print the scores as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct ConfigCmd {
    /// Print the default configuration, every field documented.
    #[arg(long = "print-default")]
    print_default: bool,
    /// Check a config file (with the flags below over it) and print the configuration in
    /// effect, every default filled in.
    #[arg(long)]
    check: Option<PathBuf>,
    /// Any config field, over the checked file's value.
    #[command(flatten)]
    set: ConfigFlags,
}

fn load_config(path: Option<&Path>, set: &ConfigFlags) -> anyhow::Result<Config> {
    Ok(Config::load_with(path, &set.0)?)
}

/// Stop flag set by SIGINT/SIGTERM; a second signal exits at once.
fn stop_on_signals() -> anyhow::Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&stop))?;
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    Ok(stop)
}

impl ReplayArgs {
    fn setup(&self) -> anyhow::Result<(Config, Box<dyn Detect>, Option<SceneTruth>)> {
        let config = load_config(self.config.as_deref(), &self.set)?;
        config.validate()?;
        let gt = self.recording.join("gt.json");
        let truth = if gt.is_file() {
            Some(SceneTruth::load(&gt).map_err(anyhow::Error::msg)?)
        } else {
            None
        };
        let detect: Box<dyn Detect> = match self.detector {
            DetectorKind::Model => model_detect(&config)?,
            DetectorKind::Truth => {
                let t = truth.as_ref().with_context(|| {
                    format!(
                        "--detector truth needs {} (a synthetic recording's truth)",
                        gt.display()
                    )
                })?;
                Box::new(TruthDetect::new(t, 0.3))
            }
        };
        Ok((config, detect, truth))
    }

    fn source(&self) -> anyhow::Result<Box<dyn teabud::source::FrameSource>> {
        Ok(Box::new(Repeat::open(&self.recording, self.repeat)?))
    }
}

fn model_detect(config: &Config) -> anyhow::Result<Box<dyn Detect>> {
    let names = (!config.detect.class_names.is_empty()).then_some(&config.detect.class_names[..]);
    let model = Model::load_with(
        &config.detect.model,
        None,
        names,
        &config.detect.inference(),
    )
    .with_context(|| "loading the detector (detect.model)")?;
    Ok(Box::new(ModelDetect::new(
        Detector::new(model),
        config.detect.decode(),
    )))
}

impl ReplayCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let (config, detect, _) = self.args.setup()?;
        let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
        for o in &self.outputs {
            sinks.push(o.parse::<OutputSpec>()?.open(&config.ros2)?);
        }
        if let Some(dir) = &self.annotate {
            sinks.push(Box::new(Annotate::new(dir)?));
        }
        if let Some(dir) = &self.save_clouds {
            sinks.push(Box::new(SaveClouds::new(dir)?));
        }
        let total = frame_count(&self.args.recording).map(|n| n * self.args.repeat.max(1));
        let total = match (total, self.args.max_frames) {
            (Some(t), Some(m)) => Some(t.min(m)),
            (t, m) => t.or(m),
        };
        if !self.quiet {
            sinks.push(Box::new(Progress::new(total)));
        }
        if let Some(f) = self.fps
            && !(f.is_finite() && f > 0.0)
        {
            anyhow::bail!("--fps {f} must be a positive number");
        }
        let paced = self.realtime || self.fps.is_some();
        let options = RunOptions {
            policy: Some(if paced {
                Policy::Live
            } else {
                Policy::Lossless
            }),
            realtime: self.realtime,
            fps: self.fps,
            keep_clouds: self.save_clouds.is_some(),
            max_frames: self.args.max_frames,
            recording: Some(self.args.recording.display().to_string()),
            ..Default::default()
        };
        let stop = stop_on_signals()?;
        let summary =
            teabud::pipeline::run(self.args.source()?, detect, &config, &options, sinks, &stop);
        finish(&summary, self.summary_json.as_deref())
    }
}

impl RunCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let config = load_config(self.config.as_deref(), &self.set)?;
        let detect = model_detect(&config)?;
        let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
        for o in &config.output.sinks {
            sinks.push(o.parse::<OutputSpec>()?.open(&config.ros2)?);
        }
        // A recording is paced at its timestamps; the camera paces itself.
        let live = config.source.input == teabud::config::SourceInput::Camera;
        let options = RunOptions {
            realtime: !live,
            live,
            recording: (!live).then(|| config.source.recording.display().to_string()),
            ..Default::default()
        };
        let stop = stop_on_signals()?;
        // Under systemd (Type=notify): ready once the model is loaded, before the source
        // opens. The watchdog is fed from its own thread for as long as the process runs, so
        // a camera that is away (the source waiting for it, at start or after a drop-out)
        // neither fails the start nor gets the unit killed; the status line counts the
        // frames and poses that reached the sinks.
        let counts = Arc::new(Counts::default());
        sinks.push(Box::new(CountSink(Arc::clone(&counts))));
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        let done = std::sync::atomic::AtomicBool::new(false);
        let summary = std::thread::scope(|s| {
            if let Some(period) = sd_notify::watchdog_enabled() {
                let (counts, done) = (&counts, &done);
                s.spawn(move || feed_watchdog(period / 2, counts, done));
            }
            let summary = teabud::source::open_input(&config, &stop).map(|source| {
                source.map(|source| {
                    teabud::pipeline::run(source, detect, &config, &options, sinks, &stop)
                })
            });
            done.store(true, std::sync::atomic::Ordering::Relaxed);
            summary
        });
        let summary = match summary.context("opening the source ([source] in the config)")? {
            Some(summary) => summary,
            None => {
                eprintln!("stopped while waiting for the camera");
                return Ok(std::process::ExitCode::SUCCESS);
            }
        };
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        finish(&summary, None)
    }
}

/// Frames and poses that reached the sinks, for the systemd status line.
#[derive(Default)]
struct Counts {
    frames: std::sync::atomic::AtomicU64,
    poses: std::sync::atomic::AtomicU64,
}

/// Counts what reaches the sinks.
struct CountSink(Arc<Counts>);

impl Sink for CountSink {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        use std::sync::atomic::Ordering::Relaxed;
        let poses = frame.record.poses();
        self.0.frames.fetch_add(1, Relaxed);
        self.0.poses.fetch_add(poses as u64, Relaxed);
        Ok(())
    }
}

/// Feeds systemd's watchdog (`WatchdogSec=`) every `every` until `done`, with a status line:
/// the process's liveness, not the flow of frames (a camera away while the source retries
/// must not get the unit killed).
fn feed_watchdog(
    every: std::time::Duration,
    counts: &Counts,
    done: &std::sync::atomic::AtomicBool,
) {
    use std::sync::atomic::Ordering::Relaxed;
    let tick = std::time::Duration::from_millis(100).min(every);
    let mut last = std::time::Instant::now();
    while !done.load(Relaxed) {
        std::thread::sleep(tick);
        if last.elapsed() >= every {
            last = std::time::Instant::now();
            let status = format!(
                "{} frames, {} poses",
                counts.frames.load(Relaxed),
                counts.poses.load(Relaxed)
            );
            let _ = sd_notify::notify(&[
                sd_notify::NotifyState::Watchdog,
                sd_notify::NotifyState::Status(&status),
            ]);
        }
    }
}

/// A frame's buds as tracking is scored: track, target, and both poses in the camera frame
/// (the fused pose only when the records are in the camera frame).
fn tracked_buds(f: &FrameOutput) -> Vec<TrackedBud> {
    let fused = |id: u64| {
        let t = f.record.tracks.iter().find(|t| t.id == id)?;
        (f.record.frame == "camera").then(|| {
            let r = t.pose.rotation;
            teabud::pose::Pose {
                origin: t.pose.origin.into(),
                rotation: nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_fn(
                    |i, j| r[i][j],
                )),
            }
        })
    };
    f.record
        .buds
        .iter()
        .zip(&f.camera_poses)
        .map(|(b, p)| TrackedBud {
            track: b.track_id,
            target: b.target,
            single: *p,
            fused: b.track_id.and_then(fused),
        })
        .collect()
}

impl EvalReplayCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let (config, detect, truth) = self.args.setup()?;
        let truth = truth.with_context(|| {
            format!(
                "{}: no gt.json (eval-replay needs a recording with ground truth)",
                self.args.recording.display()
            )
        })?;
        let out = Arc::new(Mutex::new(Vec::new()));
        let options = RunOptions {
            policy: Some(Policy::Lossless),
            up_by_seq: truth.frames.iter().map(|f| (f.seq, f.up)).collect(),
            max_frames: self.args.max_frames,
            keep_clouds: self.breakdown || self.save_matched.is_some(),
            recording: Some(self.args.recording.display().to_string()),
            ..Default::default()
        };
        let stop = stop_on_signals()?;
        let summary = teabud::pipeline::run(
            self.args.source()?,
            detect,
            &config,
            &options,
            vec![Box::new(Collect(Arc::clone(&out)))],
            &stop,
        );
        let frames = out.lock().expect("not poisoned");
        let scored: Vec<_> = frames
            .iter()
            .map(|f| {
                let dets = f
                    .record
                    .buds
                    .iter()
                    .zip(&f.camera_poses)
                    .zip(&f.clouds)
                    .map(|((b, p), c)| (b.bbox, b.score, *p, c.as_ref().map(|c| &c.points[..])))
                    .collect();
                (f.record.seq, dets)
            })
            .collect();
        let score = score_replay(&truth, &scored, self.min_visible);
        let tracked: Vec<(u64, Vec<TrackedBud>)> = frames
            .iter()
            .map(|f| (f.record.seq, tracked_buds(f)))
            .collect();
        let tracking = config
            .track
            .enabled
            .then(|| score_tracks(&truth, &tracked, &score.pairs, self.min_visible))
            .flatten();
        if let Some(dir) = &self.save_matched {
            let n = save_matched(dir, &truth, &frames, &score.pairs)?;
            eprintln!("{n} matched clouds and their truth: {}", dir.display());
        }
        if self.json {
            outln!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "precision": score.precision, "recall": score.recall,
                    "published_precision": score.published_precision,
                    "pose_correct_rate": score.pose_correct_rate, "score": score,
                    "tracking": tracking, "summary": summary,
                }))?
            );
        } else {
            outln!(
                "{} frames, {} true buds, {} detections, {} matched (IoU >= 0.5)",
                score.frames,
                score.truth_buds,
                score.detections,
                score.matched
            );
            outln!(
                "precision {:.3}  recall {:.3}  correct poses {:.1} % of matched ({:.1} % of all true buds)",
                score.precision,
                score.recall,
                100.0 * score.pose_correct_rate,
                100.0 * score.pose_correct_of_truth
            );
            outln!(
                "published poses (targets, not rejected) {}: {:.1} % on a true bud",
                score.published,
                100.0 * score.published_precision
            );
            outln!(
                "matched poses: origin error median {:.2} mm, Z error median {:.2} deg",
                score.origin_mm_median,
                score.z_deg_median
            );
            if let Some(t) = &tracking {
                outln!(
                    "tracking: {} true buds; identity switches {} ({:.1} per 100), fragmentations {} ({:.1} per 100), MOTA {:.3}",
                    t.true_buds,
                    t.id_switches,
                    t.id_switches_per_100,
                    t.fragmentations,
                    t.fragmentations_per_100,
                    t.mota
                );
                outln!(
                    "  on {} matched buds with a track: correct poses {:.1} % single-frame, {:.1} % fused",
                    t.compared,
                    100.0 * t.single_correct_rate,
                    100.0 * t.fused_correct_rate
                );
            }
            if let Some(m) = &score.misses {
                outln!("the matched buds' poses, by what their cloud holds (--breakdown):");
                for (label, n) in m.rows() {
                    outln!("  {n:5}  {label}");
                }
            }
            print_summary(&summary);
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// Writes the matched buds' extracted clouds and their truth as `teabud eval-pose` reads
/// them; returns how many.
fn save_matched(
    dir: &Path,
    truth: &SceneTruth,
    frames: &[FrameOutput],
    pairs: &[MatchedBud],
) -> anyhow::Result<usize> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let by_seq: std::collections::HashMap<u64, &FrameOutput> =
        frames.iter().map(|f| (f.record.seq, f)).collect();
    let truth_by_seq: std::collections::HashMap<u64, _> =
        truth.frames.iter().map(|f| (f.seq, f)).collect();
    let mut gt = GroundTruth {
        units: "m".into(),
        clouds: Vec::new(),
    };
    for m in pairs.iter().filter(|m| m.counted) {
        let (Some(f), Some(t)) = (by_seq.get(&m.seq), truth_by_seq.get(&m.seq)) else {
            continue;
        };
        let Some(Some(cloud)) = f.clouds.get(m.detection) else {
            continue;
        };
        let file = format!("f{:06}_bud{:02}.ply", m.seq, f.record.buds[m.detection].id);
        let path = dir.join(&file);
        ply::write(&path, &cloud.extracted, None, WriteFormat::BinaryLe)
            .with_context(|| format!("writing {}", path.display()))?;
        let [v0, v1, v2, v3] = t.buds[m.truth].vertices;
        gt.clouds.push(GtCloud {
            file,
            v0,
            v1,
            v2,
            v3,
            noise_mm: None,
            distance_m: None,
            up: Some(t.up),
        });
    }
    let path = dir.join("gt.json");
    std::fs::write(&path, serde_json::to_string_pretty(&gt)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(gt.clouds.len())
}

impl ConfigCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        if let Some(p) = &self.check {
            let c = Config::load_with(Some(p), &self.set.0)?;
            print!("{}", toml::to_string(&c)?);
            eprintln!("{}: valid", p.display());
        } else if self.print_default {
            print!("{}", teabud::config::default_toml());
        } else {
            anyhow::bail!("nothing to do: --print-default or --check FILE");
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// Frames in a directory recording (for the progress bar), if it is one.
fn frame_count(path: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(path.join("frames.jsonl")).ok()?;
    Some(text.lines().filter(|l| !l.trim().is_empty()).count() as u64)
}

fn finish(summary: &RunSummary, json: Option<&Path>) -> anyhow::Result<ExitCode> {
    print_summary(summary);
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(summary)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(e) = &summary.stage_error {
        anyhow::bail!("{e}");
    }
    if let Some(e) = &summary.sink_error {
        anyhow::bail!("an output failed: {e}");
    }
    if let Some(e) = &summary.source_error {
        eprintln!("teabud: the recording stopped early: {e}");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

fn print_summary(s: &RunSummary) {
    let row = |name: &str, st: &Stat| {
        eprintln!(
            "  {name:<8} {:>7} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            st.n, st.p50, st.p95, st.p99, st.max
        )
    };
    eprintln!(
        "frames: {} captured, {} processed, {} dropped{}{}; {} buds{}, {} poses ({} cut short by the budget); {:.1} frames/s over {:.1} s",
        s.captured,
        s.processed,
        s.dropped,
        if s.frame_errors > 0 {
            format!(" ({} failed)", s.frame_errors)
        } else {
            String::new()
        },
        if s.hurried > 0 {
            format!(
                ", {} detected without the mirror (the pipeline was behind)",
                s.hurried
            )
        } else {
            String::new()
        },
        s.buds,
        if s.bud_errors > 0 {
            format!(" ({} failed: a worker panicked)", s.bud_errors)
        } else {
            String::new()
        },
        s.poses,
        s.truncated,
        s.fps,
        s.wall_s
    );
    eprintln!("  stage          n   p50 ms   p95 ms   p99 ms   max ms");
    row("queue", &s.stages.queue);
    row("detect", &s.stages.detect);
    row("extract", &s.stages.extract);
    row("pose", &s.stages.pose);
    row("latency", &s.stages.latency);
    let m = s.misses;
    eprintln!(
        "deadline misses: detect {}, extract {}, pose {}, frame {}{}",
        m.detect,
        m.extract,
        m.pose,
        m.total,
        if s.stopped {
            "; stopped by a signal"
        } else {
            ""
        }
    );
}
