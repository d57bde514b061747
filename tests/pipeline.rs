//! The service's pipeline: every frame accounted for, bounded latency under the live policy,
//! deterministic lossless replays, and a graceful stop on SIGTERM.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use teabud::config::{Config, Policy};
use teabud::detect::Detections;
use teabud::eval::{SceneTruth, TruthDetect};
use teabud::pipeline::{Detect, DetectError, RunOptions, run};
use teabud::sink::{FrameOutput, Sink, SinkError};
use teabud::source::{FrameSource, RgbdFrame, SourceError, StreamInfo};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field")
}

/// The sample's frames played `n` times over, `step_ms` apart.
struct Frames {
    info: StreamInfo,
    frames: Vec<RgbdFrame>,
    left: usize,
    next: usize,
    step_ms: f64,
}

impl Frames {
    fn new(n: usize, step_ms: f64) -> Self {
        let mut src = teabud::source::open(sample()).unwrap();
        let info = src.info().clone();
        let mut frames = Vec::new();
        while let Some(f) = src.next_frame() {
            frames.push(f.unwrap());
        }
        Self {
            info,
            frames,
            left: n,
            next: 0,
            step_ms,
        }
    }
}

impl FrameSource for Frames {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let mut f = self.frames[self.next % self.frames.len()].clone();
        f.depth_timestamp_ms = self.next as f64 * self.step_ms;
        self.next += 1;
        Some(Ok(f))
    }
}

/// The true boxes, slowed down by `delay` per frame, noting whether each frame came in a
/// hurry (and reporting it as detected in one).
struct Slow {
    inner: TruthDetect,
    delay: Duration,
    hurries: Arc<Mutex<Vec<bool>>>,
}

impl Detect for Slow {
    fn names(&self) -> &[String] {
        self.inner.names()
    }

    fn detect(
        &mut self,
        frame: &RgbdFrame,
        hurry: bool,
        out: &mut Detections,
    ) -> Result<bool, DetectError> {
        self.hurries.lock().unwrap().push(hurry);
        std::thread::sleep(self.delay);
        self.inner.detect(frame, hurry, out)?;
        Ok(hurry)
    }
}

fn truth() -> SceneTruth {
    SceneTruth::load(&sample().join("gt.json")).unwrap()
}

#[derive(Clone, Default)]
struct Collect(Arc<Mutex<Vec<FrameOutput>>>);

impl Sink for Collect {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        self.0.lock().unwrap().push(frame.clone());
        Ok(())
    }
}

/// A lossless run of `source` through `detect` with the default config, `options` on top,
/// into a collecting sink.
fn lossless(
    source: Box<dyn FrameSource>,
    detect: Box<dyn Detect>,
    options: RunOptions,
) -> (teabud::pipeline::stats::RunSummary, Vec<FrameOutput>) {
    lossless_with(source, detect, options, Vec::new())
}

/// [`lossless`] with `sinks` ahead of the collecting one.
fn lossless_with(
    source: Box<dyn FrameSource>,
    detect: Box<dyn Detect>,
    options: RunOptions,
    mut sinks: Vec<Box<dyn Sink>>,
) -> (teabud::pipeline::stats::RunSummary, Vec<FrameOutput>) {
    let out = Collect::default();
    let options = RunOptions {
        policy: Some(Policy::Lossless),
        ..options
    };
    sinks.push(Box::new(out.clone()));
    let s = run(
        source,
        detect,
        &Config::default(),
        &options,
        sinks,
        &AtomicBool::new(false),
    );
    let frames = out.0.lock().unwrap().clone();
    (s, frames)
}

fn slow(ms: u64) -> Box<dyn Detect> {
    Box::new(Slow {
        inner: TruthDetect::new(&truth(), 0.3),
        delay: Duration::from_millis(ms),
        hurries: Arc::default(),
    })
}

#[test]
fn lossless_processes_every_frame_in_order() {
    let out = Collect::default();
    let options = RunOptions {
        policy: Some(Policy::Lossless),
        ..Default::default()
    };
    let s = run(
        Box::new(Frames::new(12, 33.0)),
        slow(0),
        &Config::default(),
        &options,
        vec![Box::new(out.clone())],
        &AtomicBool::new(false),
    );
    assert_eq!((s.captured, s.processed, s.dropped), (12, 12, 0));
    let frames = out.0.lock().unwrap();
    let index: Vec<u64> = frames.iter().map(|f| f.record.index).collect();
    assert_eq!(index, (0..12).collect::<Vec<_>>());
    // Every true box of the sample is a bud of its frame, with a pose or a reason.
    let t = truth();
    for f in frames.iter() {
        let want = t.frames[f.record.seq as usize]
            .buds
            .iter()
            .filter(|b| b.labelled(0.3))
            .count();
        assert_eq!(f.record.buds.len(), want);
        // A pose, a reason for none, or a pose fitted and rejected as not a shoot's.
        assert!(f.record.buds.iter().all(|b| {
            let fitted = b.pose.is_some() || b.rejected.is_some();
            fitted != b.no_pose.is_some() && !(b.pose.is_some() && b.rejected.is_some())
        }));
        // A trim drops a minority of the cloud, and only before a pose.
        assert!(
            f.record
                .buds
                .iter()
                .all(|b| b.trimmed == 0 || (b.no_pose.is_none() && b.trimmed < b.cloud_points))
        );
        // Every fitted pose says how clearly its stem was seen, in -1..1; no pose, no value.
        assert!(
            f.record
                .buds
                .iter()
                .all(|b| match (b.no_pose.is_none(), b.stem_support) {
                    (true, Some(s)) => (-1.0..=1.0).contains(&s),
                    (false, None) => true,
                    _ => false,
                })
        );
    }
    assert_eq!(
        s.buds,
        frames
            .iter()
            .map(|f| f.record.buds.len() as u64)
            .sum::<u64>()
    );
}

#[test]
fn a_slow_detector_under_the_live_policy_drops_frames_and_keeps_latency_bounded() {
    // Frames every 5 ms, a detector taking 40 ms: lossless would fall ever further behind
    // (the 60th frame would wait about 2 s); live drops what it cannot process.
    let mut config = Config::default();
    config.pipeline.queue = 1;
    let options = RunOptions {
        policy: Some(Policy::Live),
        realtime: true,
        ..Default::default()
    };
    let s = run(
        Box::new(Frames::new(60, 5.0)),
        slow(40),
        &config,
        &options,
        vec![Box::new(Collect::default())],
        &AtomicBool::new(false),
    );
    assert_eq!(s.captured, 60);
    assert_eq!(s.captured, s.processed + s.dropped);
    assert!(s.dropped > 20, "{s:?}");
    // Bounded: a frame waits for at most one frame in the detector and its own detection,
    // plus its buds; a generous bound (the lossless backlog would be ~2000 ms).
    assert!(
        s.stages.queue.max < 400.0,
        "queue max {} ms",
        s.stages.queue.max
    );
    assert!(
        s.stages.latency.max < 1000.0,
        "latency max {} ms",
        s.stages.latency.max
    );
}

#[test]
fn the_detector_is_hurried_only_when_live_and_behind_and_each_hurry_is_counted() {
    // Frames every 5 ms, a detector taking 20 ms: live, a frame is nearly always waiting.
    for (policy, step_ms) in [
        (Policy::Live, 5.0),
        (Policy::Lossless, 5.0),
        (Policy::Live, 200.0),
    ] {
        // Each bud's pose cut at 2 ms, so that with 200 ms between frames the buds of a frame
        // are done long before the next, even on a loaded machine (with the full pose budget
        // the 18 buds of a frame took more than 80 ms there on the test profile's build).
        let mut config = Config::default();
        config.budget.pose_ms = 2.0;
        // Live and behind: 60 frames 5 ms apart leave the 20 ms detector about fifteen to
        // take, and still several on a loaded machine (one waiting slot: it takes as many
        // frames as its detections fit in the stream's 300 ms).
        let frames = if policy == Policy::Live && step_ms < 10.0 {
            60
        } else {
            12
        };
        let hurried = Arc::new(Mutex::new(Vec::new()));
        let detect = Box::new(Slow {
            inner: TruthDetect::new(&truth(), 0.3),
            delay: Duration::from_millis(20),
            hurries: Arc::clone(&hurried),
        });
        let options = RunOptions {
            policy: Some(policy),
            realtime: true,
            ..Default::default()
        };
        let s = run(
            Box::new(Frames::new(frames, step_ms)),
            detect,
            &config,
            &options,
            vec![Box::new(Collect::default())],
            &AtomicBool::new(false),
        );
        let flags = hurried.lock().unwrap();
        let n = flags.iter().filter(|&&h| h).count() as u64;
        assert_eq!(flags.len() as u64, s.processed, "{policy:?}");
        assert_eq!(s.hurried, n, "{policy:?}");
        match (policy, step_ms) {
            (Policy::Live, 5.0) => assert!(n >= 3, "{n} of {} hurried", flags.len()),
            // Lossless never hurries; live with time to spare (200 ms a frame, 20 ms to
            // detect, a few ms of buds) has nothing waiting.
            _ => assert!(
                n <= u64::from(policy == Policy::Live),
                "{policy:?} step {step_ms}: {n} hurried"
            ),
        }
    }
}

#[test]
fn a_stop_request_finishes_the_frames_in_flight() {
    let stop = Arc::new(AtomicBool::new(false));
    let out = Collect::default();
    let flag = Arc::clone(&stop);
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    let options = RunOptions {
        policy: Some(Policy::Live),
        realtime: true,
        ..Default::default()
    };
    let s = run(
        Box::new(Frames::new(100_000, 20.0)),
        slow(10),
        &Config::default(),
        &options,
        vec![Box::new(out.clone())],
        &stop,
    );
    stopper.join().unwrap();
    assert!(s.stopped);
    assert!(s.captured < 100_000 && s.captured > 0);
    assert_eq!(s.captured, s.processed + s.dropped);
    assert_eq!(out.0.lock().unwrap().len() as u64, s.processed);
}

fn teabud() -> Command {
    Command::new(env!("CARGO_BIN_EXE_teabud"))
}

/// The records with every timing field removed.
fn without_timing(path: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("times_ms");
            v.as_object_mut().unwrap().remove("capture_unix_ns");
            for b in v["buds"].as_array_mut().unwrap() {
                b.as_object_mut().unwrap().remove("times_ms");
            }
            v
        })
        .collect()
}

#[test]
fn lossless_replays_are_identical_apart_from_timing() {
    let dir = tempfile::tempdir().unwrap();
    // A pose budget no search reaches here, so no result depends on the machine's speed.
    let config = dir.path().join("teabud.toml");
    std::fs::write(&config, "[budget]\npose_ms = 5000.0\ntotal_ms = 60000.0\n").unwrap();
    let mut runs = Vec::new();
    for k in 0..2 {
        let out = dir.path().join(format!("run{k}.jsonl"));
        let o = teabud()
            .args([
                "replay",
                sample().to_str().unwrap(),
                "--detector",
                "truth",
                "--quiet",
            ])
            .args(["--config", config.to_str().unwrap()])
            .args(["--output", &format!("jsonl:{}", out.display())])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("4 captured, 4 processed, 0 dropped"), "{err}");
        runs.push(without_timing(&out));
    }
    assert_eq!(runs[0].len(), 4);
    assert!(runs[0].iter().any(|f| f["buds"][0]["pose"].is_object()));
    assert_eq!(runs[0], runs[1]);
}

/// The default config and the shipped model, lossless: the same records run after run and
/// with one worker or two, whatever the machine's load (the searches stop on their
/// iteration limit, not on the clock).
#[test]
fn lossless_replays_with_the_default_config_reproduce_with_any_worker_count() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = Vec::new();
    for (k, workers) in [1, 2, 2].into_iter().enumerate() {
        let config = dir.path().join(format!("teabud{k}.toml"));
        std::fs::write(&config, format!("[pipeline]\nworkers = {workers}\n")).unwrap();
        let out = dir.path().join(format!("run{k}.jsonl"));
        let o = teabud()
            .args(["replay", sample().to_str().unwrap(), "--quiet"])
            .args(["--config", config.to_str().unwrap()])
            .args(["--output", &format!("jsonl:{}", out.display())])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        runs.push(without_timing(&out));
    }
    assert_eq!(runs[0].len(), 4);
    assert!(runs[0].iter().any(|f| f["buds"][0]["pose"].is_object()));
    assert_eq!(runs[0], runs[1], "1 worker against 2");
    assert_eq!(runs[1], runs[2], "2 workers twice");
}

#[test]
fn sigterm_mid_run_loses_no_pose_already_computed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("poses.jsonl");
    let summary = dir.path().join("summary.json");
    let mut child = teabud()
        .args([
            "replay",
            sample().to_str().unwrap(),
            "--detector",
            "truth",
            "--quiet",
        ])
        .args(["--loop", "0", "--realtime"])
        .args(["--output", &format!("jsonl:{}", out.display())])
        .args(["--summary-json", summary.to_str().unwrap()])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for a few frames, then SIGTERM.
    for _ in 0..300 {
        let lines = std::fs::read_to_string(&out).map_or(0, |t| t.lines().count());
        if lines >= 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let records = without_timing(&out);
    assert!(s["stopped"].as_bool().unwrap());
    assert_eq!(s["processed"].as_u64().unwrap(), records.len() as u64);
    assert_eq!(
        s["captured"].as_u64().unwrap(),
        s["processed"].as_u64().unwrap() + s["dropped"].as_u64().unwrap()
    );
    let poses: u64 = records
        .iter()
        .map(|r| {
            r["buds"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|b| b["pose"].is_object())
                .count() as u64
        })
        .sum();
    assert_eq!(s["poses"].as_u64().unwrap(), poses);
}

/// The Z of every pose of the sample's first two frames (true boxes, lossless, budgets no
/// search reaches), with `up_prior`, the frames' own up or none, and a hand-eye transform
/// whose base +Z is the sample's up, or none.
fn pose_zs(up_prior: f64, frame_up: bool, hand_eye: bool) -> Vec<[f64; 3]> {
    let mut config = Config::default();
    config.pose.up_prior = up_prior;
    config.budget.pose_ms = 5000.0;
    config.budget.total_ms = 60000.0;
    let mut src = Frames::new(2, 33.0);
    let up = src.frames[0]
        .up
        .expect("the sample's frames carry their up");
    if !frame_up {
        for f in &mut src.frames {
            f.up = None;
        }
    }
    if hand_eye {
        // Rows x, y, z of camera-to-base; z is the up, x any unit vector across it.
        let z = nalgebra::Vector3::from(up).normalize();
        let x = nalgebra::Vector3::x().cross(&z).normalize();
        let y = z.cross(&x);
        config.output.camera_to_base = Some(teabud::config::Transform {
            rotation: [x.into(), y.into(), z.into()],
            translation: [0.0; 3],
        });
    }
    let out = Collect::default();
    let options = RunOptions {
        policy: Some(Policy::Lossless),
        ..Default::default()
    };
    run(
        Box::new(src),
        slow(0),
        &config,
        &options,
        vec![Box::new(out.clone())],
        &AtomicBool::new(false),
    );
    let frames = out.0.lock().unwrap();
    frames
        .iter()
        .flat_map(|f| f.camera_poses.iter().flatten().map(|p| p.z().into()))
        .collect()
}

#[test]
fn z_leans_towards_up_only_when_up_is_measured() {
    let leans = |frame_up, hand_eye| {
        let (with, without) = (
            pose_zs(0.2, frame_up, hand_eye),
            pose_zs(0.0, frame_up, hand_eye),
        );
        assert_eq!(with.len(), without.len());
        assert!(with.len() > 10, "{} poses", with.len());
        with != without
    };
    assert!(leans(true, false), "the frames' own up is measured");
    assert!(leans(false, true), "so is the hand-eye transform's");
    assert!(!leans(false, false), "[pose] up alone is a guess");
}

/// Paced replay of timestamps 1e300 ms apart (a corrupt recording): each gap is a
/// discontinuity, not a wait, and the run ends with every frame.
#[test]
fn paced_replay_of_absurd_timestamps_ends() {
    let options = RunOptions {
        realtime: true,
        ..Default::default()
    };
    let (s, frames) = lossless(Box::new(Frames::new(4, 1e300)), slow(0), options);
    assert_eq!((s.captured, s.processed), (4, 4));
    assert_eq!(frames.len(), 4);
}

/// A worker that panics on one bud: that bud's record says so, the frame completes, the
/// summary counts it, and every other bud and frame is as in a run without the fault.
#[test]
fn a_worker_panic_fails_one_bud_and_the_run_goes_on() {
    let run_with = |inject: Option<(u64, usize)>| {
        let options = RunOptions {
            inject_panic: inject,
            ..Default::default()
        };
        let (s, frames) = lossless(Box::new(Frames::new(4, 33.0)), slow(0), options);
        (s, frames.into_iter().map(|f| f.record).collect::<Vec<_>>())
    };
    let (clean, base) = run_with(None);
    let (s, faulty) = run_with(Some((1, 0)));
    assert_eq!((s.captured, s.processed, s.bud_errors), (4, 4, 1));
    assert_eq!(clean.bud_errors, 0);
    let failed = &faulty[1].buds[0];
    assert!(failed.pose.is_none(), "{failed:?}");
    assert!(
        failed.no_pose.as_deref().unwrap().contains("panicked"),
        "{failed:?}"
    );
    // Everything else as without the fault (lossless: the records reproduce), tracking
    // aside: the bud without a pose changes what the tracker sees.
    let strip = |mut f: Vec<teabud::sink::FrameRecord>| {
        for r in &mut f {
            r.times_ms = Default::default();
            r.capture_unix_ns = 0;
            r.tracks.clear();
            for b in &mut r.buds {
                b.times_ms = Default::default();
                (b.track_id, b.target) = (None, false);
            }
        }
        f
    };
    let (mut a, b) = (strip(base), strip(faulty));
    a[1].buds[0] = b[1].buds[0].clone();
    assert_eq!(a, b);
}

/// The true boxes, except that detection panics on the second frame.
struct PanicsOnce {
    inner: TruthDetect,
    calls: usize,
}

impl Detect for PanicsOnce {
    fn names(&self) -> &[String] {
        self.inner.names()
    }

    fn detect(
        &mut self,
        frame: &RgbdFrame,
        hurry: bool,
        out: &mut Detections,
    ) -> Result<bool, DetectError> {
        self.calls += 1;
        if self.calls == 2 {
            panic!("injected detector fault");
        }
        self.inner.detect(frame, hurry, out)
    }
}

/// A detector that panics on a frame fails that frame (its record says why) and the run
/// goes on with the next.
#[test]
fn a_detector_panic_fails_one_frame_and_the_run_goes_on() {
    let detect = Box::new(PanicsOnce {
        inner: TruthDetect::new(&truth(), 0.3),
        calls: 0,
    });
    let (s, frames) = lossless(
        Box::new(Frames::new(4, 33.0)),
        detect,
        RunOptions::default(),
    );
    assert_eq!((s.captured, s.processed, s.frame_errors), (4, 4, 1));
    let error = frames[1].record.error.as_deref().unwrap_or_default();
    assert!(error.contains("detector panicked"), "{error}");
    assert!(frames[1].record.buds.is_empty());
    assert!(!frames[2].record.buds.is_empty() && frames[2].record.error.is_none());
}

/// The sample's frames, then a panic in the source itself.
struct PanickingSource(Frames);

impl FrameSource for PanickingSource {
    fn info(&self) -> &StreamInfo {
        self.0.info()
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        match self.0.next_frame() {
            None => panic!("injected source fault"),
            f => f,
        }
    }
}

/// A stage thread that dies ends the run with its error, and the frames before it are
/// delivered: no hang, no lost result.
#[test]
fn a_source_that_dies_ends_the_run_with_its_error() {
    let source = Box::new(PanickingSource(Frames::new(3, 33.0)));
    let (s, frames) = lossless(source, slow(0), RunOptions::default());
    let e = s.stage_error.as_deref().unwrap_or_default();
    assert!(
        e.contains("source stage died") && e.contains("injected source fault"),
        "{e}"
    );
    assert_eq!(s.processed, 3);
    assert_eq!(frames.len(), 3);
}

/// A sink that fails after two frames.
struct Failing(usize);

impl Sink for Failing {
    fn emit(&mut self, _: &FrameOutput) -> Result<(), SinkError> {
        self.0 += 1;
        if self.0 > 2 {
            return Err(SinkError::Spec("disk full".into()));
        }
        Ok(())
    }
}

/// A failing sink is dropped and reported; the other sinks get every frame.
#[test]
fn a_failing_sink_is_dropped_and_the_others_go_on() {
    let (s, frames) = lossless_with(
        Box::new(Frames::new(6, 33.0)),
        slow(0),
        RunOptions::default(),
        vec![Box::new(Failing(0))],
    );
    assert_eq!((s.captured, s.processed), (6, 6));
    assert_eq!(frames.len(), 6);
    assert!(
        s.sink_error
            .as_deref()
            .unwrap_or_default()
            .contains("disk full")
    );
}

/// The sample's frames as a camera that delivers `frames` of them, drops out and stays away;
/// `away` counts its failed opens since.
struct GoneCamera {
    frames: Frames,
    left: usize,
    away: Arc<std::sync::atomic::AtomicU32>,
}

impl teabud::source::live::Device for GoneCamera {
    fn open(&mut self) -> Result<(), SourceError> {
        if self.left > 0 {
            return Ok(());
        }
        self.away.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Err(SourceError::Device {
            device: "gone camera".into(),
            message: "unplugged".into(),
        })
    }

    fn close(&mut self) {}

    fn read(&mut self) -> Result<Option<RgbdFrame>, teabud::source::live::Fault> {
        if self.left == 0 {
            return Err(teabud::source::live::Fault::Dropped("unplugged".into()));
        }
        self.left -= 1;
        Ok(self.frames.next_frame().and_then(Result::ok))
    }

    fn info(&self) -> &StreamInfo {
        self.frames.info()
    }
}

/// Sets `stop` (what SIGTERM sets) once it has seen `after` frames.
struct StopAfter {
    after: usize,
    seen: usize,
    stop: Arc<AtomicBool>,
}

impl Sink for StopAfter {
    fn emit(&mut self, _: &FrameOutput) -> Result<(), SinkError> {
        self.seen += 1;
        if self.seen >= self.after {
            self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        Ok(())
    }
}

/// A detector that panics on every second frame.
struct PanicsEveryOther(TruthDetect, usize);

impl Detect for PanicsEveryOther {
    fn names(&self) -> &[String] {
        self.0.names()
    }

    fn detect(
        &mut self,
        frame: &RgbdFrame,
        hurry: bool,
        out: &mut Detections,
    ) -> Result<bool, DetectError> {
        self.1 += 1;
        if self.1.is_multiple_of(2) {
            panic!("injected detector fault");
        }
        self.0.detect(frame, hurry, out)
    }
}

/// SIGTERM (the stop flag its handler sets) while the service is in each fault — a worker
/// that panicked, a detector that keeps panicking, a sink that failed, a camera that is away
/// with the source waiting to reconnect — ends the run in bounded time under both policies,
/// with every frame read either delivered or counted as dropped. (The run is in a thread:
/// a hang fails the test after a minute instead of hanging CI.)
#[test]
fn sigterm_during_each_fault_ends_the_run_and_accounts_for_every_frame() {
    use teabud::source::live::LiveSource;
    use teabud::source::retry::Backoff;
    let faults = [
        "worker panic",
        "detector panic",
        "failing sink",
        "camera away",
    ];
    for policy in [Policy::Lossless, Policy::Live] {
        for fault in faults {
            let stop = Arc::new(AtomicBool::new(false));
            let away = Arc::new(std::sync::atomic::AtomicU32::new(0));
            let out = Collect::default();
            let mut sinks: Vec<Box<dyn Sink>> = vec![Box::new(out.clone())];
            let mut detect = slow(0);
            let mut options = RunOptions {
                policy: Some(policy),
                realtime: policy == Policy::Live,
                ..Default::default()
            };
            let endless = || Box::new(Frames::new(usize::MAX, 20.0));
            let mut source: Box<dyn FrameSource> = endless();
            let stop_after = |n| {
                Box::new(StopAfter {
                    after: n,
                    seen: 0,
                    stop: Arc::clone(&stop),
                })
            };
            match fault {
                "worker panic" => {
                    options.inject_panic = Some((1, 0));
                    sinks.push(stop_after(3));
                }
                "detector panic" => {
                    detect = Box::new(PanicsEveryOther(TruthDetect::new(&truth(), 0.3), 0));
                    sinks.push(stop_after(4));
                }
                "failing sink" => {
                    sinks.insert(0, Box::new(Failing(0)));
                    sinks.push(stop_after(4));
                }
                _ => {
                    let camera = GoneCamera {
                        frames: Frames::new(usize::MAX, 20.0),
                        left: 3,
                        away: Arc::clone(&away),
                    };
                    let backoff = Backoff {
                        initial: Duration::from_millis(5),
                        max: Duration::from_millis(50),
                        attempts: 0,
                    };
                    source = Box::new(
                        LiveSource::start(camera, backoff, Arc::clone(&stop))
                            .unwrap()
                            .unwrap(),
                    );
                    options.live = true;
                }
            }
            let (done_tx, done_rx) = std::sync::mpsc::channel();
            let flag = Arc::clone(&stop);
            std::thread::spawn(move || {
                let s = run(source, detect, &Config::default(), &options, sinks, &flag);
                let _ = done_tx.send(s);
            });
            if fault == "camera away" {
                // SIGTERM once the source has been waiting through a few failed reopens (or
                // after a minute, when the run failed before: the checks below then say so).
                let t = std::time::Instant::now();
                while away.load(std::sync::atomic::Ordering::Relaxed) < 3
                    && t.elapsed() < Duration::from_secs(60)
                {
                    std::thread::sleep(Duration::from_millis(5));
                }
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
            }
            let s = done_rx
                .recv_timeout(Duration::from_secs(60))
                .unwrap_or_else(|_| panic!("{policy:?}, {fault}: the run did not end"));
            let what = format!("{policy:?}, {fault}: {s:?}");
            assert!(s.stopped || fault == "camera away", "{what}");
            assert_eq!(s.captured, s.processed + s.dropped, "{what}");
            assert_eq!(out.0.lock().unwrap().len() as u64, s.processed, "{what}");
            match fault {
                "worker panic" if policy == Policy::Lossless => {
                    assert_eq!(s.bud_errors, 1, "{what}")
                }
                "detector panic" => assert!(s.frame_errors >= 1, "{what}"),
                "failing sink" => assert!(s.sink_error.is_some(), "{what}"),
                "camera away" => assert_eq!(s.captured, 3, "{what}"),
                _ => {}
            }
        }
    }
}
