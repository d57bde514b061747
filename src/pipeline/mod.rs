//! The service: a thread per stage joined by bounded crossbeam channels.
//!
//! ```text
//! source ──frames (queue)──▶ detect ──bud jobs──▶ workers × N ──results──▶ sink
//!   │  live: oldest waiting      │   (align,          (extract + pose,        (assemble frames,
//!   │  frame dropped, counted    │    detect)          per-bud budgets)        order, emit)
//!   └────────────────────────────┴── frame headers ─────────────────────────▶
//! ```
//!
//! Frames are never lost silently: the source counts every frame it reads (`captured`), a
//! frame waiting for the detector is dropped only under [`Policy::Live`] when a newer one
//! arrives (`dropped`), and every other frame reaches the sinks (`processed`), with its buds'
//! poses or the reason each has none. A stop request (SIGINT/SIGTERM in the binary) stops
//! the source; the frames in flight are finished and the sinks flushed.
//!
//! Each bud is one job, so the workers share a frame's buds and the frame's latency falls
//! with more workers. The pose search of a bud stops at `budget.pose_ms` or at what is left
//! of the frame's `budget.total_ms`, whichever comes first, and says it was cut short.

mod detect;
pub mod stats;

pub use crate::detect::stage::{Detect, DetectError};
pub use detect::ModelDetect;

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use tracing::{debug, info_span, warn};

use crate::cloud::Point;
use crate::cloud::align::Aligner;
use crate::cloud::camera::Intrinsics;
use crate::cloud::extract::{DepthView, Extractor};
use crate::config::{Config, Policy};
use crate::detect::{Detection, Detections};
use crate::pose::verify::{Evidence, verify};
use crate::pose::{Pose, PoseEstimator};
use crate::sink::{
    BudCloud, BudRecord, BudTimes, FrameOutput, FrameRecord, FrameTimes, PoseRecord, SCHEMA, Sink,
    TrackRecord,
};
use crate::source::{ColorImage, FrameSource, RgbdFrame};
use crate::track::{Observation, TrackState, TrackView, Tracker};
use stats::{Histogram, Misses, RunSummary, Stages};

/// Paced replay: a gap between two frames' timestamps longer than this (ms) is a
/// discontinuity, not a wait.
const MAX_PACING_GAP_MS: f64 = 10_000.0;

/// How one run is driven.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Drop policy.
    pub policy: Option<Policy>,
    /// Pace the source at its timestamps (a recording played as if live).
    pub realtime: bool,
    /// Pace the source at this many frames per second instead of its timestamps (a camera
    /// at that rate); implies pacing.
    pub fps: Option<f64>,
    /// Keep each bud's cloud and vertices in the outputs (for `--save-clouds`).
    pub keep_clouds: bool,
    /// World-up in the camera frame per frame `seq` (e.g. from the arm's pose, or a
    /// recording's ground truth); frames not in it use the config's.
    pub up_by_seq: HashMap<u64, [f64; 3]>,
    /// Stop after this many frames read.
    pub max_frames: Option<u64>,
    /// The frames come from the live camera (records say `source: live`); otherwise they
    /// are a replay (`source: replay`) of `recording`.
    pub live: bool,
    /// The recording replayed, named in every record.
    pub recording: Option<String>,
    /// Fault injection for tests: the worker panics on bud `(frame index, bud id)`.
    pub inject_panic: Option<(u64, usize)>,
}

/// A frame as read, with the instant it was read.
struct Captured {
    index: u64,
    frame: RgbdFrame,
    at: Instant,
    /// The host's wall clock at the same moment, ns since the Unix epoch.
    unix_ns: u64,
}

/// What the workers share of one frame.
struct FrameCtx {
    index: u64,
    depth: Vec<u16>,
    depth_scale: f32,
    /// The colour image the depth is aligned to, for extraction's colour step.
    color: Option<Arc<ColorImage>>,
    camera: Intrinsics,
    up: [f64; 3],
    /// Whether `up` is measured (the frame's own, the truth's, or the hand-eye transform's)
    /// rather than `[pose] up`, a guess: only a measured up is leant towards.
    up_measured: bool,
    deadline: Instant,
}

struct BudJob {
    ctx: Arc<FrameCtx>,
    id: usize,
    det: Detection,
}

struct Header {
    record: FrameRecord,
    at: Instant,
    color: Option<Arc<ColorImage>>,
    camera: Intrinsics,
    /// Detections of the frame: the bud results to wait for.
    buds: usize,
}

struct BudResult {
    index: u64,
    id: usize,
    record: BudRecord,
    cloud: Option<BudCloud>,
    pose: Option<Pose>,
    /// How far the bud got.
    reached: Reached,
}

/// How far a bud got through the worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reached {
    /// Its box gave no cloud: the pose stage did not run.
    NoCloud,
    /// The pose stage ran (a pose, a rejection, or no pose).
    Pose,
    /// The worker panicked on it (its record says so).
    Panicked,
}

enum ToSink {
    Header(Box<Header>),
    Bud(Box<BudResult>),
}

/// Everything the sink thread counts.
#[derive(Default)]
struct Tally {
    processed: u64,
    frame_errors: u64,
    bud_errors: u64,
    buds: u64,
    poses: u64,
    truncated: u64,
    queue: Histogram,
    detect: Histogram,
    extract: Histogram,
    pose: Histogram,
    latency: Histogram,
    misses: Misses,
    sink_error: Option<String>,
}

/// Runs `source` through detection, extraction and pose into `sinks` until the source ends
/// or `stop` is set. `config` must be valid ([`Config::validate`]).
pub fn run(
    source: Box<dyn FrameSource>,
    detect: Box<dyn Detect>,
    config: &Config,
    options: &RunOptions,
    sinks: Vec<Box<dyn Sink>>,
    stop: &AtomicBool,
) -> RunSummary {
    let started = Instant::now();
    let policy = options.policy.unwrap_or(config.pipeline.policy);
    let workers = config.pipeline.workers.max(1);
    let (frame_tx, frame_rx) = bounded::<Captured>(config.pipeline.queue.max(1));
    let (job_tx, job_rx) = bounded::<BudJob>(workers * 4);
    let (sink_tx, sink_rx) = bounded::<ToSink>(1024);
    let names: Vec<String> = detect.names().to_vec();

    // Set when the detection stage ends, however it ends (a panic included), so that the
    // source never waits for ever on a stage that is gone.
    let detector_gone = AtomicBool::new(false);
    let (source_end, detect_end, tally) = std::thread::scope(|s| {
        // Only the live policy drops waiting frames; a lossless source holds no receiver,
        // so its send fails when the detector's is gone.
        let drop_rx = (policy == Policy::Live).then(|| frame_rx.clone());
        let gone = &detector_gone;
        let source_thread =
            s.spawn(move || source_stage(source, frame_tx, drop_rx, policy, options, stop, gone));
        let detect_sink = sink_tx.clone();
        let detect_thread = s.spawn(move || {
            let _gone = SetOnDrop(gone);
            detect_stage(
                detect,
                frame_rx,
                job_tx,
                detect_sink,
                config,
                options,
                policy,
            )
        });
        for _ in 0..workers {
            let (jobs, out) = (job_rx.clone(), sink_tx.clone());
            s.spawn(move || worker_stage(jobs, out, config, policy, options));
        }
        drop((job_rx, sink_tx));
        let tally = sink_stage(sink_rx, sinks, &names, config, policy, stop);
        (source_thread.join(), detect_thread.join(), tally)
    });
    // A stage thread that died (a panic outside the per-frame and per-bud guards) ends the
    // run with its error; the frames it held are lost and said to be.
    let mut stage_error = None;
    let (captured, dropped, mut source_error) = source_end.unwrap_or_else(|p| {
        stage_error = Some(format!(
            "the source stage died: {}",
            panic_message(p.as_ref())
        ));
        (tally.processed, 0, None)
    });
    let hurried = detect_end.unwrap_or_else(|p| {
        stage_error.get_or_insert(format!(
            "the detection stage died: {}",
            panic_message(p.as_ref())
        ));
        0
    });
    if stage_error.is_none()
        && detector_gone.load(Ordering::Relaxed)
        && captured > tally.processed + dropped
    {
        source_error = Some("the detection stage ended before the source".into());
    }
    let wall_s = started.elapsed().as_secs_f64();
    RunSummary {
        captured,
        processed: tally.processed,
        dropped,
        frame_errors: tally.frame_errors,
        bud_errors: tally.bud_errors,
        buds: tally.buds,
        poses: tally.poses,
        truncated: tally.truncated,
        hurried,
        stages: Stages {
            queue: tally.queue.stat(),
            detect: tally.detect.stat(),
            extract: tally.extract.stat(),
            pose: tally.pose.stat(),
            latency: tally.latency.stat(),
        },
        misses: tally.misses,
        wall_s,
        fps: tally.processed as f64 / wall_s.max(1e-9),
        source_error,
        stage_error,
        sink_error: tally.sink_error,
        stopped: stop.load(Ordering::Relaxed),
    }
}

/// Reads frames, paces them (`--realtime`), and under the live policy makes room for a new
/// frame by dropping the oldest one waiting. Returns (captured, dropped, error).
#[allow(clippy::too_many_arguments)]
fn source_stage(
    mut source: Box<dyn FrameSource>,
    tx: Sender<Captured>,
    waiting: Option<Receiver<Captured>>,
    policy: Policy,
    options: &RunOptions,
    stop: &AtomicBool,
    detector_gone: &AtomicBool,
) -> (u64, u64, Option<String>) {
    let (mut captured, mut dropped, mut error) = (0u64, 0u64, None);
    // Pacing: the wall time and timestamp it started at, and the last frame's timestamp.
    let mut clock: Option<(Instant, f64, f64)> = None;
    while !stop.load(Ordering::Relaxed) && options.max_frames.is_none_or(|m| captured < m) {
        let frame = match source.next_frame() {
            None => break,
            Some(Err(e)) => {
                warn!(error = %e, "source stopped");
                error = Some(e.to_string());
                break;
            }
            Some(Ok(f)) => f,
        };
        if options.realtime || options.fps.is_some() {
            let ts = frame.depth_timestamp_ms;
            // A timestamp that jumps back, or ahead by more than MAX_PACING_GAP_MS (a
            // recording's discontinuity, or a corrupt stamp such as 1e300 ms), starts the
            // pacing afresh at this frame rather than waiting for ever.
            if options.fps.is_none()
                && let Some((_, ts0, prev)) = clock
                && !(ts >= prev && ts - prev <= MAX_PACING_GAP_MS && (ts - ts0).is_finite())
            {
                clock = None;
            }
            let (t0, ts0, _) = *clock.get_or_insert((Instant::now(), ts, ts));
            if let Some(c) = clock.as_mut() {
                c.2 = ts;
            }
            let after_s = match options.fps {
                Some(fps) => captured as f64 / fps,
                None => (ts - ts0) / 1e3,
            };
            let after = Duration::try_from_secs_f64(after_s.max(0.0)).unwrap_or(Duration::ZERO);
            let due = t0 + after;
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let mut item = Captured {
            index: captured,
            frame,
            at: Instant::now(),
            unix_ns: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
        };
        captured += 1;
        loop {
            match tx.try_send(item) {
                Ok(()) => break,
                Err(TrySendError::Disconnected(_)) => return (captured, dropped, error),
                Err(TrySendError::Full(back)) => match policy {
                    Policy::Live => {
                        if detector_gone.load(Ordering::Relaxed) {
                            return (captured, dropped, error);
                        }
                        item = back;
                        if let Some(Ok(old)) = waiting.as_ref().map(|w| w.try_recv()) {
                            debug!(index = old.index, "dropped: the detector is busy");
                            dropped += 1;
                        }
                    }
                    Policy::Lossless => {
                        if tx.send(back).is_err() {
                            return (captured, dropped, error);
                        }
                        break;
                    }
                },
            }
        }
    }
    (captured, dropped, error)
}

/// Aligns depth to colour when needed, detects, sends the frame's header to the sink and
/// one job per bud to the workers. Returns the frames detected in a hurry.
fn detect_stage(
    mut detect: Box<dyn Detect>,
    frames: Receiver<Captured>,
    jobs: Sender<BudJob>,
    sink: Sender<ToSink>,
    config: &Config,
    options: &RunOptions,
    policy: Policy,
) -> u64 {
    let mut aligner = Aligner::new();
    let mut dets = Detections::new();
    let mut hurried_frames = 0u64;
    let total = Duration::from_secs_f64(config.budget.total_ms / 1e3);
    let measured_up = config.measured_up();
    for Captured {
        index,
        mut frame,
        at,
        unix_ns,
    } in &frames
    {
        let _span = info_span!("detect", index, seq = frame.seq).entered();
        let t0 = Instant::now();
        // Behind: a frame waits for detection, or buds of an earlier one wait for a worker.
        let hurry = policy == Policy::Live && (!frames.is_empty() || !jobs.is_empty());
        // A detector that panics fails this frame (an error record), not the run.
        let detected = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            detect.detect(&frame, hurry, &mut dets)
        }));
        let mut error = match detected {
            Ok(Ok(hurried)) => {
                hurried_frames += u64::from(hurried);
                None
            }
            Ok(Err(e)) => Some(e.to_string()),
            Err(payload) => {
                let why = panic_message(payload.as_ref());
                warn!(index, %why, "frame failed: the detector panicked");
                Some(format!("the detector panicked: {why}"))
            }
        };
        if let Err(e) = frame.align_to_color(&mut aligner) {
            error.get_or_insert(format!("depth alignment: {e}"));
        }
        let camera = frame.color_intrinsics;
        if error.is_some() {
            dets.clear();
        }
        let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
        let record = FrameRecord {
            schema: SCHEMA,
            index,
            seq: frame.seq,
            capture_unix_ns: unix_ns,
            depth_timestamp_ms: frame.depth_timestamp_ms,
            color_timestamp_ms: frame.color_timestamp_ms,
            frame: if config.output.camera_to_base.is_some() {
                "base"
            } else {
                "camera"
            },
            source: if options.live { "live" } else { "replay" },
            recording: if options.live {
                None
            } else {
                options.recording.clone()
            },
            error,
            buds: Vec::new(),
            tracks: Vec::new(),
            times_ms: FrameTimes {
                queue: (t0 - at).as_secs_f64() * 1e3,
                detect: detect_ms,
                latency: 0.0,
            },
        };
        let header = Header {
            record,
            at,
            color: frame.color.clone(),
            camera,
            buds: dets.len(),
        };
        if sink.send(ToSink::Header(Box::new(header))).is_err() {
            return hurried_frames;
        }
        // The truth's or the frame's own up first, then the hand-eye transform's.
        let measured = options
            .up_by_seq
            .get(&frame.seq)
            .copied()
            .or(frame.up)
            .or(measured_up);
        let ctx = Arc::new(FrameCtx {
            index,
            depth: frame.depth,
            depth_scale: frame.depth_scale,
            color: frame.color,
            camera,
            up: measured.unwrap_or(config.pose.up),
            up_measured: measured.is_some(),
            // Live: the budget runs from capture. Lossless: from the start of detection, as
            // the wait before it is the replay reading ahead, not the camera's latency (so a
            // replay's poses do not depend on how far ahead it read).
            deadline: match policy {
                Policy::Live => at,
                Policy::Lossless => t0,
            } + total,
        });
        for (id, det) in dets.iter().enumerate() {
            let job = BudJob {
                ctx: Arc::clone(&ctx),
                id,
                det: *det,
            };
            if jobs.send(job).is_err() {
                return hurried_frames;
            }
        }
    }
    hurried_frames
}

/// The pose search's time limit under the lossless policy: none a search reaches, so that
/// it stops on its iteration limit alone and a replay's results do not depend on the
/// machine's speed or load (its time is still measured against `[budget]`).
const LOSSLESS_POSE_BUDGET: Duration = Duration::from_secs(3600);

/// A bud's record before extraction: the detection, nothing measured.
fn bud_record(id: usize, det: &Detection) -> BudRecord {
    BudRecord {
        id,
        class_id: det.class_id,
        class: String::new(),
        score: det.score,
        bbox: det.bbox,
        cloud_points: 0,
        points_used: 0,
        pose: None,
        loss: None,
        iterations: 0,
        truncated: false,
        trimmed: 0,
        stem_support: None,
        stem_hidden: false,
        no_pose: None,
        confidence: None,
        rejected: None,
        evidence: None,
        track_id: None,
        target: false,
        times_ms: BudTimes::default(),
    }
}

/// One worker's state: the extraction and pose buffers it reuses across buds.
struct Worker<'a> {
    config: &'a Config,
    policy: Policy,
    keep_clouds: bool,
    pose_budget: Duration,
    extractor: Extractor,
    estimator: PoseEstimator,
    cloud: Vec<Point>,
    scratch: Vec<f32>,
}

impl<'a> Worker<'a> {
    fn new(config: &'a Config, policy: Policy, keep_clouds: bool) -> Self {
        Self {
            config,
            policy,
            keep_clouds,
            pose_budget: Duration::from_secs_f64(config.budget.pose_ms / 1e3),
            extractor: Extractor::new(),
            estimator: PoseEstimator::new(),
            cloud: Vec::new(),
            scratch: Vec::new(),
        }
    }

    /// Extraction, pose and verification of one bud: its record, its cloud when kept, its
    /// camera-frame pose when it is a target.
    fn bud(&mut self, job: &BudJob) -> (BudRecord, Option<BudCloud>, Option<Pose>, Reached) {
        let (config, policy, keep_clouds, pose_budget) =
            (self.config, self.policy, self.keep_clouds, self.pose_budget);
        let t0 = Instant::now();
        let BudJob { ctx, id, det } = job;
        let (id, det) = (*id, *det);
        let view = DepthView {
            data: &ctx.depth,
            scale: ctx.depth_scale,
            rgb: ctx.color.as_deref().map(|c| c.rgb.as_slice()),
            up: Some(ctx.up),
        };
        let extracted = self.extractor.extract(
            view,
            &ctx.camera,
            det.bbox,
            &config.extract,
            &mut self.cloud,
        );
        let t1 = Instant::now();
        let mut record = bud_record(id, &det);
        record.times_ms.extract = (t1 - t0).as_secs_f64() * 1e3;
        let (mut kept, mut pose, mut reached) = (None, None, Reached::NoCloud);
        match extracted {
            Err(e) => record.no_pose = Some(format!("no cloud: {e}")),
            Ok(_) => {
                reached = Reached::Pose;
                record.cloud_points = self.cloud.len();
                // Live: the bud's budget, or what is left of the frame's, with 1 ms at least
                // so a late frame still gets the best of a short search. Lossless: the
                // iteration limit alone.
                let budget = match policy {
                    Policy::Live => {
                        let left = ctx.deadline.saturating_duration_since(t1);
                        pose_budget.min(left).max(Duration::from_millis(1))
                    }
                    Policy::Lossless => LOSSLESS_POSE_BUDGET,
                };
                // The pose stage's grid and cap are extraction's: after its denoising (which
                // moves points along their rays) the cloud is gridded again on the same cell.
                let params = crate::pose::PoseParams {
                    up: ctx.up,
                    up_measured: ctx.up_measured,
                    voxel_cell: config.extract.voxel_cell,
                    max_points: config.extract.max_points,
                    ..config.pose.params(budget)
                };
                match self.estimator.estimate(&self.cloud, &params) {
                    Ok(e) => {
                        record.points_used = e.points_used;
                        record.loss = e.loss;
                        record.iterations = e.iterations;
                        record.truncated = e.truncated;
                        record.trimmed = e.trimmed;
                        record.stem_support = e.stem_support;
                        record.stem_hidden = e.stem_hidden;
                        let focal = [ctx.camera.fx, ctx.camera.fy];
                        let used = self.estimator.used_cloud();
                        let ev = Evidence::measure(
                            used,
                            &e.vertices,
                            det.bbox,
                            focal,
                            &mut self.scratch,
                        );
                        let verdict = ev.map(|ev| {
                            verify(
                                det.score,
                                &ev,
                                e.stem_support,
                                e.stem_hidden,
                                &config.verify,
                            )
                        });
                        record.evidence = ev;
                        record.confidence = verdict.map(|v| v.confidence);
                        match (ev, verdict.and_then(|v| v.rejected.map(|r| (v, r)))) {
                            (Some(ev), Some((v, r))) => {
                                let why = r.describe(&ev, &config.verify, v.confidence);
                                record.rejected = Some(format!("{}: {why}", r.code()));
                            }
                            _ => {
                                record.pose = Some(pose_record(&e.pose, &e.picking_point));
                                pose = Some(e.pose);
                            }
                        }
                        if keep_clouds {
                            kept = Some(BudCloud {
                                points: self.estimator.used_cloud().to_vec(),
                                vertices: e.vertices.to_vec(),
                                extracted: self.cloud.clone(),
                            });
                        }
                    }
                    Err(e) => record.no_pose = Some(format!("no pose: {e}")),
                }
                record.times_ms.pose = t1.elapsed().as_secs_f64() * 1e3;
            }
        }
        (record, kept, pose, reached)
    }
}

/// Extraction and pose of one bud at a time, buffers reused across buds. A panic while a
/// bud is worked on (a bug, or `RunOptions::inject_panic`) becomes that bud's error record,
/// counted in the summary; the worker starts afresh and goes on.
fn worker_stage(
    jobs: Receiver<BudJob>,
    sink: Sender<ToSink>,
    config: &Config,
    policy: Policy,
    options: &RunOptions,
) {
    let mut worker = Worker::new(config, policy, options.keep_clouds);
    for job in jobs {
        let _span = info_span!("bud", index = job.ctx.index, id = job.id).entered();
        let inject = options.inject_panic == Some((job.ctx.index, job.id));
        let done = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            if inject {
                panic!("fault injected by RunOptions::inject_panic");
            }
            worker.bud(&job)
        }));
        let (record, kept, pose, reached) = match done {
            Ok(done) => done,
            Err(payload) => {
                let why = panic_message(payload.as_ref());
                warn!(index = job.ctx.index, id = job.id, %why, "bud failed: worker panicked");
                // Its buffers may be half-written: start afresh.
                worker = Worker::new(config, policy, options.keep_clouds);
                let mut record = bud_record(job.id, &job.det);
                record.no_pose = Some(format!("error: the worker panicked: {why}"));
                (record, None, None, Reached::Panicked)
            }
        };
        let result = BudResult {
            index: job.ctx.index,
            id: job.id,
            record,
            cloud: kept,
            pose,
            reached,
        };
        if sink.send(ToSink::Bud(Box::new(result))).is_err() {
            return;
        }
    }
}

/// Sets its flag when dropped: at a thread's end, whether it returns or panics.
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// The message a panic carried.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".into())
}

/// A camera-frame pose as a record.
fn pose_record(pose: &Pose, picking: &nalgebra::Vector3<f64>) -> PoseRecord {
    let q = pose.quaternion();
    let m = pose.rotation.matrix();
    PoseRecord {
        origin: pose.origin.into(),
        quaternion: [q.w, q.i, q.j, q.k],
        rotation: [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]]),
        picking_point: (*picking).into(),
    }
}

/// A pose record moved into the base frame.
fn to_base(p: &PoseRecord, t: &crate::config::Transform) -> PoseRecord {
    let r = t.matrix();
    let rot = nalgebra::Rotation3::from_matrix_unchecked(
        r * nalgebra::Matrix3::from_fn(|i, j| p.rotation[i][j]),
    );
    let pose = Pose {
        origin: t.apply(&p.origin.into()),
        rotation: rot,
    };
    pose_record(&pose, &t.apply(&p.picking_point.into()))
}

/// A frame waiting for its buds.
struct Pending {
    header: Header,
    buds: Vec<Option<BudResult>>,
    left: usize,
}

/// The tracker of a run, fed the frames in the order the sinks get them, in the frame the
/// records report poses in.
struct Tracking {
    tracker: Tracker,
    observations: Vec<Option<Observation>>,
    views: Vec<TrackView>,
    picking_m: f64,
}

impl Tracking {
    fn new(config: &Config) -> Self {
        Self {
            tracker: Tracker::new(config.track),
            observations: Vec::new(),
            views: Vec::new(),
            picking_m: config.pose.picking_mm / 1e3,
        }
    }

    /// Tracks the record's verified poses: each bud's `track_id`, `target` (only on a
    /// confirmed track), and the frame's `tracks` with their fused poses.
    fn track(&mut self, record: &mut FrameRecord) {
        self.observations.clear();
        self.observations.extend(record.buds.iter().map(|b| {
            b.pose.as_ref().map(|p| Observation {
                bbox: b.bbox,
                origin: p.origin.into(),
                x: [0, 1, 2].map(|r| p.rotation[r][0]).into(),
                z: [0, 1, 2].map(|r| p.rotation[r][2]).into(),
            })
        }));
        let time_s = record.depth_timestamp_ms / 1e3;
        if !self
            .tracker
            .update(time_s, &self.observations, &mut self.views)
        {
            return;
        }
        for b in record.buds.iter_mut() {
            b.target = false;
        }
        for v in &self.views {
            if let Some(i) = v.observation {
                let b = &mut record.buds[i];
                b.track_id = Some(v.id);
                b.target = v.state == TrackState::Confirmed;
            }
            let pose = Pose {
                origin: v.origin,
                rotation: v.rotation,
            };
            record.tracks.push(TrackRecord {
                id: v.id,
                state: v.state,
                age: v.age,
                hits: v.hits,
                misses: v.misses,
                bud: v.observation,
                pose: pose_record(&pose, &pose.picking_point(self.picking_m)),
            });
        }
    }
}

/// Assembles frames from their header and buds, counts, and hands complete frames to the
/// sinks (in input order under the lossless policy, as they complete under live).
fn sink_stage(
    results: Receiver<ToSink>,
    sinks: Vec<Box<dyn Sink>>,
    names: &[String],
    config: &Config,
    policy: Policy,
    stop: &AtomicBool,
) -> Tally {
    // A sink that fails is dropped (its first error reported); the others go on.
    let mut sinks: Vec<Option<Box<dyn Sink>>> = sinks.into_iter().map(Some).collect();
    let mut t = Tally::default();
    let mut pending: HashMap<u64, Pending> = HashMap::new();
    let mut ready: BTreeMap<u64, FrameOutput> = BTreeMap::new();
    let mut next = 0u64;
    let b = config.budget;
    let mut tracking = config.track.enabled.then(|| Tracking::new(config));
    for msg in results {
        let index = match msg {
            ToSink::Header(h) => {
                let n = h.buds;
                let index = h.record.index;
                pending.insert(
                    index,
                    Pending {
                        header: *h,
                        buds: (0..n).map(|_| None).collect(),
                        left: n,
                    },
                );
                index
            }
            ToSink::Bud(r) => {
                let index = r.index;
                if let Some(p) = pending.get_mut(&index) {
                    let id = r.id;
                    p.buds[id] = Some(*r);
                    p.left -= 1;
                }
                index
            }
        };
        if pending.get(&index).is_some_and(|p| p.left == 0) {
            let p = pending.remove(&index).expect("present");
            let out = assemble(p, names, config, &mut t);
            if out.record.times_ms.detect > b.detect_ms {
                t.misses.detect += 1;
            }
            // The frame budget's reference, as the workers' deadline (see detect_stage).
            let times = out.record.times_ms;
            let used = match policy {
                Policy::Live => times.latency,
                Policy::Lossless => times.latency - times.queue,
            };
            if used > b.total_ms {
                t.misses.total += 1;
            }
            // Tracked in the order the sinks get the frames.
            let mut deliver = |mut out: FrameOutput, t: &mut Tally| {
                if let Some(tr) = tracking.as_mut() {
                    tr.track(&mut out.record);
                }
                emit(&mut sinks, &out, t, stop);
            };
            match policy {
                Policy::Live => deliver(out, &mut t),
                Policy::Lossless => {
                    ready.insert(index, out);
                    while let Some(out) = ready.remove(&next) {
                        deliver(out, &mut t);
                        next += 1;
                    }
                }
            }
        }
    }
    // Anything still held (a gap cannot happen without drops, but never lose a frame).
    for mut out in std::mem::take(&mut ready).into_values() {
        if let Some(tr) = tracking.as_mut() {
            tr.track(&mut out.record);
        }
        emit(&mut sinks, &out, &mut t, stop);
    }
    for s in sinks.iter_mut().flatten() {
        if let Err(e) = s.flush() {
            t.sink_error.get_or_insert(e.to_string());
        }
    }
    t
}

/// Builds the frame's output and counts it.
fn assemble(p: Pending, names: &[String], config: &Config, t: &mut Tally) -> FrameOutput {
    let Pending { header, buds, .. } = p;
    let mut record = header.record;
    let (mut clouds, mut camera_poses) = (Vec::new(), Vec::new());
    for r in buds.into_iter().flatten() {
        let mut rec = r.record;
        rec.class = names
            .get(rec.class_id as usize)
            .cloned()
            .unwrap_or_else(|| format!("class{}", rec.class_id));
        t.extract.record(rec.times_ms.extract);
        if r.reached == Reached::Pose {
            t.pose.record(rec.times_ms.pose);
        }
        if rec.times_ms.extract > config.budget.extract_ms {
            t.misses.extract += 1;
        }
        if rec.times_ms.pose > config.budget.pose_ms {
            t.misses.pose += 1;
        }
        if let (Some(pose), Some(tf)) = (&rec.pose, &config.output.camera_to_base) {
            rec.pose = Some(to_base(pose, tf));
        }
        rec.target = rec.pose.is_some();
        t.buds += 1;
        t.bud_errors += u64::from(r.reached == Reached::Panicked);
        t.poses += u64::from(rec.pose.is_some());
        t.truncated += u64::from(rec.truncated);
        record.buds.push(rec);
        clouds.push(r.cloud);
        camera_poses.push(r.pose);
    }
    record.times_ms.latency = header.at.elapsed().as_secs_f64() * 1e3;
    t.processed += 1;
    t.frame_errors += u64::from(record.error.is_some());
    t.queue.record(record.times_ms.queue);
    t.detect.record(record.times_ms.detect);
    t.latency.record(record.times_ms.latency);
    FrameOutput {
        record,
        color: header.color,
        camera: header.camera,
        clouds,
        camera_poses,
    }
}

/// Hands a frame to every sink still working. A sink that fails is dropped from the run and
/// its error kept (the first one is reported); the others go on, so that a full disk under a
/// file sink does not take the arm's UDP feed with it. When no sink is left the run stops.
fn emit(sinks: &mut [Option<Box<dyn Sink>>], out: &FrameOutput, t: &mut Tally, stop: &AtomicBool) {
    for slot in sinks.iter_mut() {
        if let Some(s) = slot
            && let Err(e) = s.emit(out)
        {
            warn!(error = %e, "a sink failed; the others go on");
            t.sink_error.get_or_insert(e.to_string());
            *slot = None;
        }
    }
    if sinks.iter().all(Option::is_none) {
        stop.store(true, Ordering::Relaxed);
    }
}
