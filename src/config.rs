//! The service's configuration file (TOML). Every section has defaults, so an empty file is
//! a valid config; unknown keys are errors (a misspelt key must not be silently ignored).
//!
//! ```toml
//! [extract]            # cloud extraction, see teabud::cloud::extract
//! behind_m = 0.06
//! radius_m = 0.003
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::cloud::extract::ExtractParams;
use crate::detect::DecodeParams;
use crate::pose::init::Init;
use crate::pose::refine::Refine;
use crate::pose::verify::VerifyParams;
use crate::pose::{Denoise, Method, PoseParams};

/// The default configuration file, every field with its default and what it does
/// (`teabud config --print-default`; a test checks it parses to [`Config::default`]).
pub const DEFAULT_TOML: &str = include_str!("../deploy/teabud.toml");

/// The longest budget a stage can be given, ms (an hour): longer is a typo, and would
/// overflow the deadline's arithmetic.
pub const MAX_BUDGET_MS: f64 = 3_600_000.0;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The detector.
    pub detect: DetectConfig,
    /// Cloud extraction (box -> bud cloud).
    pub extract: ExtractParams,
    /// Pose estimation of each bud's cloud.
    pub pose: PoseConfig,
    /// Which detections are picking targets: the geometric checks of each fitted pose.
    pub verify: VerifyParams,
    /// Time budgets per stage.
    pub budget: BudgetConfig,
    /// Threads, queues and the drop policy.
    pub pipeline: PipelineConfig,
    /// Where poses go and in which frame.
    pub output: OutputConfig,
    /// What `teabud run` reads.
    pub source: SourceConfig,
    /// The live RealSense camera (`[source] input = "camera"`, `teabud record`).
    pub camera: CameraConfig,
}

/// Where `teabud run` takes its frames from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceInput {
    /// `[source] recording`, played at its timestamps.
    #[default]
    Recording,
    /// The live RealSense camera of `[camera]` (a build with the `realsense` feature).
    Camera,
}

/// `[source]`: the frames of `teabud run`: a recording played in real time, or the camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// `recording` or `camera`.
    pub input: SourceInput,
    /// Recording played (directory format, .bag or .db3).
    pub recording: PathBuf,
    /// Times it is played (0: forever).
    pub repeat: u64,
}

impl Default for SourceConfig {
    fn default() -> Self {
        Self {
            input: SourceInput::Recording,
            recording: PathBuf::from("samples/field"),
            repeat: 1,
        }
    }
}

/// `[camera]`: the live RealSense D4xx (feature `realsense`): both streams' resolution and
/// rate, exposure, alignment, and how a camera that drops out is reconnected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Serial number of the camera to open; empty: the first one found.
    pub serial: String,
    /// Width of the colour and the depth stream, pixels.
    pub width: u32,
    /// Height of both streams, pixels.
    pub height: u32,
    /// Frame rate of both streams, frames per second.
    pub fps: u32,
    /// Colour sensor exposure, microseconds; 0: auto exposure.
    pub color_exposure_us: f32,
    /// Depth sensor exposure, microseconds; 0: auto exposure.
    pub depth_exposure_us: f32,
    /// Align depth to colour with librealsense's align block.
    pub align: bool,
    /// Waiting longer than this for a frame counts the camera as dropped, ms.
    pub frame_timeout_ms: u64,
    /// First wait before reconnecting a dropped camera, ms; doubled after each failed try.
    pub reconnect_initial_ms: u64,
    /// Longest wait between reconnection tries, ms.
    pub reconnect_max_ms: u64,
    /// Failed reconnection tries in a row before the source gives up (0: never).
    pub reconnect_attempts: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            serial: String::new(),
            width: 640,
            height: 480,
            fps: 30,
            color_exposure_us: 0.0,
            depth_exposure_us: 0.0,
            align: true,
            frame_timeout_ms: 1000,
            reconnect_initial_ms: 250,
            reconnect_max_ms: 8000,
            reconnect_attempts: 0,
        }
    }
}

impl CameraConfig {
    /// Checks the values; the message names each bad field.
    pub fn validate(&self) -> Result<(), String> {
        let mut bad = Vec::new();
        if !(1..=4096).contains(&self.width) || !(1..=4096).contains(&self.height) {
            bad.push(format!(
                "camera.width x height = {} x {} (must be 1..=4096 each)",
                self.width, self.height
            ));
        }
        if !(1..=300).contains(&self.fps) {
            bad.push(format!("camera.fps = {} (must be 1..=300)", self.fps));
        }
        for (name, v) in [
            ("color_exposure_us", self.color_exposure_us),
            ("depth_exposure_us", self.depth_exposure_us),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                bad.push(format!("camera.{name} = {v} (must be >= 0; 0: auto)"));
            }
        }
        if self.frame_timeout_ms == 0 {
            bad.push("camera.frame_timeout_ms = 0 (must be positive)".into());
        }
        if self.reconnect_initial_ms == 0 || self.reconnect_max_ms < self.reconnect_initial_ms {
            bad.push(format!(
                "camera.reconnect_initial_ms = {}, reconnect_max_ms = {} (need 0 < initial <= max)",
                self.reconnect_initial_ms, self.reconnect_max_ms
            ));
        }
        if bad.is_empty() {
            Ok(())
        } else {
            Err(bad.join("; "))
        }
    }
}

/// `[detect]`: the model and its decoding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectConfig {
    /// ONNX model (YOLOv5 or YOLOv8/11 layout); relative paths are relative to the working
    /// directory.
    pub model: PathBuf,
    /// Confidence threshold.
    pub confidence: f32,
    /// IoU threshold of the per-class NMS.
    pub iou: f32,
    /// Most detections per frame (at most 300).
    pub max_detections: usize,
    /// Class names when the model carries none (ultralytics exports carry them).
    pub class_names: Vec<String>,
    /// Mirror test-time augmentation: the model also sees the frame mirrored and the two
    /// views' boxes are fused (`confidence` then applies to the fused score). The mirrored
    /// view runs on a second thread; under the live policy it is skipped for a frame while
    /// the pipeline is behind (a frame waiting for detection, or buds for a worker).
    pub mirror: bool,
}

impl Default for DetectConfig {
    fn default() -> Self {
        let d = DecodeParams::default();
        Self {
            model: PathBuf::from("models/yolov5n-cbg-sim-352x288.onnx"),
            confidence: d.confidence,
            iou: d.iou,
            max_detections: d.max_detections,
            class_names: Vec::new(),
            mirror: d.mirror,
        }
    }
}

impl DetectConfig {
    /// The decoder's settings.
    pub fn decode(&self) -> DecodeParams {
        DecodeParams {
            confidence: self.confidence,
            iou: self.iou,
            max_detections: self.max_detections,
            mirror: self.mirror,
        }
    }
}

/// `[pose]`: the estimator (see `docs/pose.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseConfig {
    /// `opvsm` or `pca`.
    pub method: Method,
    /// Graph size n (3: BL1, 4: BL2).
    pub n: usize,
    /// Spare arms of the last start hypothesis (0: that hypothesis is not tried).
    pub spare_arms: usize,
    /// Drop the points farther than this from the fitted graph and fit again, mm (0: off).
    pub trim_mm: f64,
    /// Neighbours tried per query vertex.
    pub k: usize,
    /// Iteration limit T per bud.
    pub max_iterations: usize,
    /// Most points handed to the search.
    pub max_points: usize,
    /// Start of the search.
    pub init: Init,
    /// Refinement after the search (`off`: the paper's frame).
    pub refine: Refine,
    /// Picking point below the origin along the stem, mm.
    pub picking_mm: f64,
    /// World-up in the camera frame (the stem prior); overridden by `output.camera_to_base`
    /// when that is set (the base's +Z seen from the camera), and by a frame's own `up`
    /// when its source carries one (a recording's `frames.jsonl`).
    pub up: [f64; 3],
    /// Ray-median denoising radius for noisy clouds, mm (0: off).
    pub denoise_mm: f32,
    /// Denoise only clouds noisier than this, mm.
    pub denoise_threshold_mm: f32,
    /// Stem axis depth behind its visible surface, mm.
    pub stem_axis_depth_mm: f64,
    /// A cloud that shows no stem gets its pose from the bud and the leaf (`stem_hidden` in
    /// the output); false leaves the search's guess.
    pub hidden_stem: bool,
    /// How far the reported Z leans towards a measured up (`output.camera_to_base`, or the
    /// frame's own), as a share of the angle between them (0: not at all); `up` above is a
    /// guess and is not leant towards. A hidden stem's pose (from the bud and the leaf) is
    /// leant too.
    pub up_prior: f64,
    /// A stem found more than this from a measured up is taken for a leaf or another object,
    /// and the pose is built as for a hidden stem (`stem_hidden`), degrees; 180: off.
    pub max_stem_tilt_deg: f64,
    /// The spread of a shoot's tilt from a measured up (as for `up_prior`) in the plane
    /// through the camera and its stem, degrees: the reported stem is leant towards up in
    /// that plane by v / (v + prior^2) of the angle, v the variance of its slope in depth as
    /// its points measure it, before `up_prior`'s lean; 0: off.
    pub view_prior_deg: f64,
}

impl Default for PoseConfig {
    fn default() -> Self {
        // The estimator's defaults, in the file's units (written out so that the file's
        // decimal values parse to exactly these).
        let p = PoseParams::default();
        Self {
            method: p.method,
            n: p.n,
            spare_arms: p.spare_arms,
            trim_mm: p.trim * 1e3,
            k: p.k,
            max_iterations: p.max_iterations,
            max_points: p.max_points,
            init: p.init,
            refine: p.refine,
            picking_mm: 5.0,
            up: p.up,
            denoise_mm: 1.5,
            denoise_threshold_mm: 1.5,
            stem_axis_depth_mm: 1.1,
            hidden_stem: p.hidden_stem,
            up_prior: p.up_prior,
            max_stem_tilt_deg: crate::pose::MAX_STEM_TILT_DEG,
            view_prior_deg: crate::pose::VIEW_PRIOR_DEG,
        }
    }
}

impl PoseConfig {
    /// The estimator's parameters, with `budget` as its time budget.
    pub fn params(&self, budget: std::time::Duration) -> PoseParams {
        let d = Denoise::default();
        PoseParams {
            method: self.method,
            denoise: (self.denoise_mm > 0.0).then(|| Denoise {
                radius: self.denoise_mm / 1e3,
                threshold: self.denoise_threshold_mm / 1e3,
                ..d
            }),
            n: self.n,
            spare_arms: self.spare_arms,
            trim: self.trim_mm / 1e3,
            k: self.k,
            max_iterations: self.max_iterations,
            budget,
            max_points: self.max_points,
            init: self.init,
            refine: self.refine,
            picking_distance: self.picking_mm / 1e3,
            up: self.up,
            stem_axis_depth: self.stem_axis_depth_mm / 1e3,
            hidden_stem: self.hidden_stem,
            up_prior: self.up_prior,
            max_stem_tilt: self.max_stem_tilt_deg.to_radians(),
            view_prior: self.view_prior_deg.to_radians(),
            ..PoseParams::default()
        }
    }
}

/// `[budget]`: per-stage time budgets, milliseconds. A stage over its budget is counted as a
/// deadline miss; the pose search stops at its budget (or at what is left of the frame's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BudgetConfig {
    /// Detection of one frame.
    pub detect_ms: f64,
    /// Cloud extraction of one bud.
    pub extract_ms: f64,
    /// Pose of one bud (the search stops here and returns its best, marked truncated).
    pub pose_ms: f64,
    /// Capture to poses out, per frame.
    pub total_ms: f64,
}

impl Default for BudgetConfig {
    fn default() -> Self {
        Self {
            detect_ms: 60.0,
            extract_ms: 10.0,
            pose_ms: 20.0,
            total_ms: 200.0,
        }
    }
}

/// What to do when a stage is busy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// The freshest frame wins: a frame waiting for a busy stage is dropped (and counted)
    /// when a newer one arrives. For the robot.
    Live,
    /// Every frame is processed; a busy stage holds the source back. For evaluation.
    Lossless,
}

/// `[pipeline]`: threads and queues.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Policy of the live service (`teabud run`); `teabud replay` is lossless unless
    /// `--realtime`.
    pub policy: Policy,
    /// Extraction + pose worker threads.
    pub workers: usize,
    /// Frames that may wait for the detector. Live, the detector takes the oldest of them,
    /// so 1 lets the freshest frame win: on a loaded 2-core host it gave a lower frame
    /// latency than 2 (p99 225-279 against 269-352 ms) at 6 % fewer frames processed.
    /// Lossless, the replay takes as long with 1 as with 2.
    pub queue: usize,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            policy: Policy::Live,
            workers: 2,
            queue: 1,
        }
    }
}

/// A rigid transform, `p' = R p + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transform {
    /// Rotation matrix, rows.
    pub rotation: [[f64; 3]; 3],
    /// Translation, metres.
    pub translation: [f64; 3],
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Transform = Transform {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// The rotation as a matrix.
    pub fn matrix(&self) -> nalgebra::Matrix3<f64> {
        let r = self.rotation;
        nalgebra::Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        )
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &nalgebra::Vector3<f64>) -> nalgebra::Vector3<f64> {
        self.matrix() * p + nalgebra::Vector3::from(self.translation)
    }

    /// Checks that the rotation is proper (orthonormal, det +1, to 1e-4) and all is finite.
    pub fn validate(&self, name: &str) -> Result<(), String> {
        let m = self.matrix();
        let finite = m
            .iter()
            .chain(self.translation.iter())
            .all(|v| v.is_finite());
        let ortho = (m * m.transpose() - nalgebra::Matrix3::identity())
            .abs()
            .max();
        if !finite || ortho > 1e-4 || (m.determinant() - 1.0).abs() > 1e-4 {
            return Err(format!(
                "{name}.rotation is not a proper rotation (|R R^T - I| = {ortho:.2e}, det = {:.4})",
                m.determinant()
            ));
        }
        Ok(())
    }
}

/// `[output]`: where `teabud run` sends poses, and their frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Sinks of `teabud run`: `jsonl:-` (stdout), `jsonl:PATH`, `udp:HOST:PORT`.
    pub sinks: Vec<String>,
    /// Camera-to-robot-base transform (hand-eye calibration): when set, origins, rotations
    /// and picking points are reported in the base frame, and world-up for the stem prior is
    /// the base's +Z seen from the camera.
    pub camera_to_base: Option<Transform>,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            sinks: vec!["jsonl:-".into()],
            camera_to_base: None,
        }
    }
}

/// A config file that cannot be used, naming the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid TOML, or a key or value of the wrong kind (the message names it).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the parser says, with line and key.
        message: String,
    },
    /// A value out of its range.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field and the problem.
        message: String,
    },
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.into(),
                message,
            },
            ConfigError::Invalid { message, .. } => ConfigError::Invalid {
                path: path.into(),
                message,
            },
            other => other,
        })
    }

    /// Parses and validates config text (errors carry an empty path).
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: PathBuf::new(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate().map_err(|message| ConfigError::Invalid {
            path: PathBuf::new(),
            message,
        })?;
        Ok(config)
    }

    /// Checks every section; the message names each bad field.
    pub fn validate(&self) -> Result<(), String> {
        let mut bad = Vec::new();
        if let Err(e) = self.extract.validate() {
            bad.push(e.to_string());
        }
        let d = &self.detect;
        if !(0.0..=1.0).contains(&d.confidence) {
            bad.push(format!(
                "detect.confidence = {} (must be 0..=1)",
                d.confidence
            ));
        }
        if !(0.0..=1.0).contains(&d.iou) {
            bad.push(format!("detect.iou = {} (must be 0..=1)", d.iou));
        }
        if !(1..=crate::detect::decode::MAX_DETECTIONS).contains(&d.max_detections) {
            bad.push(format!(
                "detect.max_detections = {} (must be 1..={})",
                d.max_detections,
                crate::detect::decode::MAX_DETECTIONS
            ));
        }
        if let Err(e) = self.pose.params(std::time::Duration::ZERO).validate() {
            bad.push(e.to_string());
        }
        if let Err(e) = self.verify.validate() {
            bad.push(e.to_string());
        }
        let b = &self.budget;
        for (name, v) in [
            ("detect_ms", b.detect_ms),
            ("extract_ms", b.extract_ms),
            ("pose_ms", b.pose_ms),
            ("total_ms", b.total_ms),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= MAX_BUDGET_MS) {
                bad.push(format!(
                    "budget.{name} = {v} (must be a positive number of ms, at most {MAX_BUDGET_MS})"
                ));
            }
        }
        let p = &self.pipeline;
        if !(1..=64).contains(&p.workers) {
            bad.push(format!("pipeline.workers = {} (must be 1..=64)", p.workers));
        }
        if !(1..=64).contains(&p.queue) {
            bad.push(format!("pipeline.queue = {} (must be 1..=64)", p.queue));
        }
        for (i, spec) in self.output.sinks.iter().enumerate() {
            if let Err(e) = spec.parse::<crate::sink::OutputSpec>() {
                bad.push(format!("output.sinks[{i}]: {e}"));
            }
        }
        if let Some(t) = &self.output.camera_to_base
            && let Err(e) = t.validate("output.camera_to_base")
        {
            bad.push(e);
        }
        if let Err(e) = self.camera.validate() {
            bad.push(e);
        }
        if bad.is_empty() {
            Ok(())
        } else {
            Err(bad.join("; "))
        }
    }

    /// World-up in the camera frame for the stem prior: the base's +Z when the hand-eye
    /// transform is set, else `pose.up`.
    pub fn up(&self) -> [f64; 3] {
        self.measured_up().unwrap_or(self.pose.up)
    }

    /// World-up in the camera frame as the hand-eye transform measures it (the base's +Z);
    /// None without one (`pose.up` is a guess).
    pub fn measured_up(&self) -> Option<[f64; 3]> {
        // The base's Z axis in camera coordinates is the third row of R (R maps camera to
        // base, so R^T e_z).
        self.output.camera_to_base.as_ref().map(|t| t.rotation[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_is_default_and_values_override() {
        assert_eq!(Config::parse("").unwrap(), Config::default());
        let c = Config::parse("[extract]\nbehind_m = 0.08\nvoxel_cell = [0.002, 0.002, 0.002]\n")
            .unwrap();
        assert_eq!(c.extract.behind_m, 0.08);
        assert_eq!(c.extract.voxel_cell, [0.002; 3]);
        assert_eq!(c.extract.radius_m, ExtractParams::default().radius_m);
    }

    #[test]
    fn shipped_default_file_is_the_default() {
        assert_eq!(Config::parse(DEFAULT_TOML).unwrap(), Config::default());
        // Every section and field of the default appears in the shipped file, commented.
        let full = toml::to_string(&Config::default()).unwrap();
        for line in full.lines().filter(|l| l.contains(" = ")) {
            let key = line.split(" = ").next().unwrap();
            assert!(
                DEFAULT_TOML
                    .lines()
                    .any(|l| l.trim_start_matches("# ").starts_with(&format!("{key} ="))),
                "deploy/teabud.toml lacks `{key}`"
            );
        }
    }

    /// Every validator reports every bad field of its section, not the first only.
    #[test]
    fn every_bad_field_of_a_section_is_reported() {
        let e = Config::parse(
            "[extract]\nradius_m = -1\nfront_m = -1\nmax_points = 1\n\
             [pose]\nk = 0\nup_prior = 2\ntrim_mm = -1\n\
             [verify]\nmax_box_mm = 0\nmin_confidence = 3\n",
        )
        .unwrap_err()
        .to_string();
        for field in [
            "extract.radius_m",
            "extract.front_m",
            "extract.max_points",
            "pose.k",
            "pose.up_prior",
            "pose.trim_mm",
            "verify.max_box_mm",
            "verify.min_confidence",
        ] {
            assert!(e.contains(field), "{field}: {e}");
        }
    }

    #[test]
    fn bad_values_are_named() {
        let e = Config::parse(
            "[pipeline]\nworkers = 0\n[budget]\npose_ms = -1\ntotal_ms = 1e300\n[verify]\nmax_residual_mm = 0\n",
        )
        .unwrap_err()
        .to_string();
        for field in [
            "pipeline.workers",
            "budget.pose_ms",
            "budget.total_ms",
            "verify.max_residual_mm",
        ] {
            assert!(e.contains(field), "{field}: {e}");
        }
        let e = Config::parse(
            "[output.camera_to_base]\nrotation = [[1,0,0],[0,1,0],[0,0,-1]]\ntranslation = [0,0,0]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("output.camera_to_base.rotation"), "{e}");
        let e = Config::parse("[pose]\nk = 0\n").unwrap_err().to_string();
        assert!(e.contains("pose.k: 0"), "{e}");
        for tilt in ["0.0", "181.0", "nan"] {
            let e = Config::parse(&format!("[pose]\nmax_stem_tilt_deg = {tilt}\n"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("pose.max_stem_tilt_deg"), "{e}");
        }
        for prior in ["-1.0", "91.0", "nan"] {
            let e = Config::parse(&format!("[pose]\nview_prior_deg = {prior}\n"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("pose.view_prior_deg"), "{e}");
        }
        let e = Config::parse("[camera]\nfps = 0\nreconnect_max_ms = 1\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("camera.fps") && e.contains("camera.reconnect_initial_ms"),
            "{e}"
        );
        let c = Config::parse("[source]\ninput = \"camera\"\n[camera]\nwidth = 848\n").unwrap();
        assert_eq!(c.source.input, SourceInput::Camera);
        assert_eq!(c.camera.width, 848);
        let e = Config::parse("[pipeline]\npolicy = \"fast\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("policy"), "{e}");
    }

    #[test]
    fn errors_name_the_field() {
        let e = Config::parse("[extract]\nbehnd_m = 0.08\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("behnd_m"), "{e}");
        let e = Config::parse("[extract]\nradius_m = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("extract.radius_m"), "{e}");
        let e = Config::parse("[extract]\nradius_min_points = \"six\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("radius_min_points"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("teabud.toml");
        std::fs::write(&path, "[extract]\nmax_depth_m = 0.05\n").unwrap();
        let e = Config::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("teabud.toml") && e.contains("extract.max_depth_m"),
            "{e}"
        );
        assert!(
            Config::load(dir.path().join("missing.toml"))
                .unwrap_err()
                .to_string()
                .contains("missing.toml")
        );
    }
}
