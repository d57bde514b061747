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

pub use crate::cloud::extract::ExtractParams;
pub use crate::detect::DetectConfig;
use crate::params::{
    Field, NonNegative, ParamErrors, Positive, PositiveAtMost, Section, render_value,
};
pub use crate::pose::PoseConfig;
pub use crate::pose::verify::VerifyParams;
pub use crate::track::TrackParams;

/// The longest budget a stage can be given, ms (an hour): longer is a typo, and would
/// overflow the deadline's arithmetic.
pub const MAX_BUDGET_MS: f64 = 3_600_000.0;

/// The whole configuration: one section per stage, each declared once with
/// [`section!`](crate::section) (doc, type, default, range), from which the documented
/// default file ([`default_toml`]) and the command-line flags follow.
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
    /// Buds tracked across frames.
    pub track: TrackParams,
    /// Time budgets per stage.
    pub budget: BudgetConfig,
    /// Threads, queues and the drop policy.
    pub pipeline: PipelineConfig,
    /// Where poses go and in which frame.
    pub output: OutputConfig,
    /// ROS 2 output: DDS domain, frame ids, network.
    pub ros2: crate::sink::ros2::Ros2Config,
    /// What `teabud run` reads.
    pub source: SourceConfig,
    /// The live RealSense camera (`[source] input = "camera"`, `teabud record`).
    pub camera: CameraConfig,
}

/// One section's declaration, as the generated file and the flags read it.
#[derive(Debug, Clone, Copy)]
pub struct SectionInfo {
    /// Its name in the file.
    pub name: &'static str,
    /// Its doc, one entry per line.
    pub doc: &'static [&'static str],
    /// Its fields, in declaration order.
    pub fields: &'static [Field],
}

fn info<S: Section>() -> SectionInfo {
    SectionInfo {
        name: S::NAME,
        doc: S::DOC,
        fields: S::FIELDS,
    }
}

/// Every section, in the order of [`Config`] and of the file.
pub fn sections() -> [SectionInfo; 11] {
    [
        info::<DetectConfig>(),
        info::<ExtractParams>(),
        info::<PoseConfig>(),
        info::<VerifyParams>(),
        info::<TrackParams>(),
        info::<BudgetConfig>(),
        info::<PipelineConfig>(),
        info::<OutputConfig>(),
        info::<crate::sink::ros2::Ros2Config>(),
        info::<SourceConfig>(),
        info::<CameraConfig>(),
    ]
}

/// The documented default configuration file, generated from the declarations: every
/// section and field with its doc, range and default (`teabud config --print-default`;
/// `deploy/teabud.toml` is this text, a test checks it).
pub fn default_toml() -> String {
    let defaults = toml::Value::try_from(Config::default()).expect("the default serialises");
    let mut out = String::from(
        "# teabud configuration: every field with its default. `teabud config --print-default`\n\
         # prints this file; every section and field may be left out (the default applies), and\n\
         # each field has a flag `--SECTION-FIELD VALUE` (underscores as dashes) on `teabud\n\
         # replay`, `run`, `eval-replay` and `config --check`. Unknown keys are errors. Units\n\
         # are in the names (_m metres, _mm millimetres, _ms milliseconds, _us microseconds).\n",
    );
    for section in sections() {
        out.push('\n');
        for line in section.doc {
            out.push_str(&format!("#{line}\n"));
        }
        out.push_str(&format!("[{}]\n", section.name));
        let table = defaults.get(section.name).and_then(|v| v.as_table());
        for field in section.fields {
            for line in field.doc {
                out.push_str(&format!("#{line}\n"));
            }
            if let Some(range) = (field.range)() {
                out.push_str(&format!("# Range: {range}.\n"));
            }
            match table.and_then(|t| t.get(field.key)) {
                Some(v) => out.push_str(&format!("{} = {}\n", field.key, render_value(v))),
                None => out.push_str(&format!("# {} is unset by default.\n", field.key)),
            }
        }
    }
    out
}

/// A value given on the command line for one field, `--SECTION-FIELD VALUE`.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// The section (`pose`).
    pub section: &'static str,
    /// The field (`max_points`).
    pub key: &'static str,
    /// The value, as the field's type reads it.
    pub value: toml::Value,
}

crate::section! {
    /// What teabud run reads: "recording" (the recording below, played at its
    /// timestamps, `repeat` times) or "camera" (the live RealSense of `[camera]`; needs a build
    /// with the `realsense` feature, see docs/deploy.md).
    pub struct SourceConfig("source") {
        /// recording or camera.
        pub input: SourceInput = SourceInput::Recording;
        /// The recording played (directory format, .bag or .db3).
        pub recording: PathBuf = PathBuf::from("samples/field");
        /// Times it is played (0: forever).
        pub repeat: u64 = 1;
    }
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

crate::section! {
    /// The live RealSense D4xx (feature `realsense`; `teabud record`, `[source] input =
    /// "camera"`): both streams' resolution and rate, exposure, alignment, and how a camera
    /// that drops out is reconnected.
    pub struct CameraConfig("camera") {
        /// Serial number of the camera to open; empty: the first one found.
        pub serial: String = String::new();
        /// Width of the colour (RGB8) and the depth (Z16) stream, pixels.
        pub width: u32 = 640, in 1..=4096;
        /// Height of both streams, pixels.
        pub height: u32 = 480, in 1..=4096;
        /// Frame rate of both streams, frames per second.
        pub fps: u32 = 30, in 1..=300;
        /// Colour sensor exposure, microseconds; 0: auto exposure.
        pub color_exposure_us: f32 = 0.0, in NonNegative;
        /// Depth sensor exposure, microseconds; 0: auto exposure.
        pub depth_exposure_us: f32 = 0.0, in NonNegative;
        /// Align depth to colour in librealsense (its align block); false: raw depth,
        /// aligned later.
        pub align: bool = true;
        /// No frame for this long counts the camera as dropped: it is closed and reconnected,
        /// ms.
        pub frame_timeout_ms: u64 = 1000, in Positive;
        /// First wait before reconnecting a dropped camera, ms; doubled after each failed
        /// try up to reconnect_max_ms.
        pub reconnect_initial_ms: u64 = 250, in Positive;
        /// Longest wait between reconnection tries, ms.
        pub reconnect_max_ms: u64 = 8000, in Positive;
        /// Failed reconnection tries in a row before the source gives up (0: never).
        pub reconnect_attempts: u32 = 0;
    }
}

impl CameraConfig {
    /// Checks the values; the error names each bad field.
    pub fn validate(&self) -> Result<(), ParamErrors> {
        let mut bad = ParamErrors::default();
        self.check_ranges(&mut bad);
        if self.reconnect_max_ms < self.reconnect_initial_ms {
            bad.push(
                "camera",
                "reconnect_initial_ms",
                format!(
                    "{} with reconnect_max_ms = {} (need initial <= max)",
                    self.reconnect_initial_ms, self.reconnect_max_ms
                ),
            );
        }
        bad.into_result()
    }
}

crate::section! {
    /// Per-stage time budgets, ms. Over budget counts a deadline miss for that stage. Under
    /// the live policy the pose search stops at pose_ms (or at what is left of total_ms) and
    /// returns its best, truncated; lossless replays stop it at pose.max_iterations only, so
    /// that their results are the same on any machine.
    pub struct BudgetConfig("budget"): Copy {
        /// Detection of one frame.
        pub detect_ms: f64 = 60.0, in PositiveAtMost(MAX_BUDGET_MS);
        /// Cloud extraction of one bud.
        pub extract_ms: f64 = 10.0, in PositiveAtMost(MAX_BUDGET_MS);
        /// Pose of one bud (the search stops here and returns its best, marked truncated).
        pub pose_ms: f64 = crate::pose::config::DEFAULT_BUDGET_MS,
            in PositiveAtMost(MAX_BUDGET_MS);
        /// Capture to poses out, per frame.
        pub total_ms: f64 = 200.0, in PositiveAtMost(MAX_BUDGET_MS);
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

crate::section! {
    /// Threads, queues and the drop policy.
    pub struct PipelineConfig("pipeline"): Copy {
        /// live: the freshest frame wins (frames waiting for a busy detector are dropped,
        /// counted); lossless: every frame processed (backpressure). teabud run uses this;
        /// teabud replay is lossless unless --realtime.
        pub policy: Policy = Policy::Live;
        /// Extraction + pose worker threads.
        pub workers: usize = 2, in 1..=64;
        /// Frames that may wait for the detector. Live, the detector takes the oldest of
        /// them: 1 lets the freshest frame win (on a loaded 2-core host, frame latency p99
        /// 225-279 ms against 269-352 ms with 2, at 6 % fewer frames processed). Lossless,
        /// a replay takes as long with 1 as with 2.
        pub queue: usize = 1, in 1..=64;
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

    /// Checks that the rotation is proper (orthonormal, det +1, to 1e-4) and all is finite;
    /// the error says what is wrong with `rotation`.
    pub fn validate(&self) -> Result<(), String> {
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
                "not a proper rotation (|R R^T - I| = {ortho:.2e}, det = {:.4})",
                m.determinant()
            ));
        }
        Ok(())
    }
}

crate::section! {
    /// Where teabud run sends poses, and in which frame.
    pub struct OutputConfig("output") {
        /// Sinks of teabud run: "jsonl:-" (stdout), "jsonl:PATH", "udp:HOST:PORT" (one JSON
        /// datagram per frame, for the arm controller), "ros2:TOPIC" (ROS 2 messages, the
        /// ros2 section). teabud replay takes --output instead.
        pub sinks: Vec<String> = vec!["jsonl:-".into()];
        /// Camera-to-robot-base transform (hand-eye calibration), p_base = R p_camera + t.
        /// When set, poses and picking points are reported in the base frame, and world-up
        /// for the stem prior is the base's +Z seen from the camera. Rows of R, then t in
        /// metres, e.g. camera_to_base = { rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
        /// [0.0, 0.0, 1.0]], translation = [0.0, 0.0, 0.0] }
        pub camera_to_base: Option<Transform> = None;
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
    /// Values out of their ranges.
    #[error("{path}: {errors}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Each bad field and its problem.
        errors: ParamErrors,
    },
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        Self::load_with(Some(path.as_ref()), &[])
    }

    /// Reads a config file (or none: the defaults), sets the command line's values over it,
    /// and validates the result. Errors name the file, or `command line` for a flag's value.
    pub fn load_with(path: Option<&Path>, overrides: &[Override]) -> Result<Self, ConfigError> {
        let (text, place) = match path {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|source| ConfigError::Io {
                    path: p.into(),
                    source,
                })?,
                p.to_path_buf(),
            ),
            None => (String::new(), PathBuf::new()),
        };
        let place = if overrides.is_empty() {
            place
        } else if place.as_os_str().is_empty() {
            PathBuf::from("command line")
        } else {
            PathBuf::from(format!("{} with the command line", place.display()))
        };
        Self::parse_with(&text, overrides).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: place,
                message,
            },
            ConfigError::Invalid { errors, .. } => ConfigError::Invalid {
                path: place,
                errors,
            },
            other => other,
        })
    }

    /// Parses and validates config text (errors carry an empty path).
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        Self::parse_with(text, &[])
    }

    /// Parses config text, sets `overrides` over it, validates (errors carry an empty path).
    pub fn parse_with(text: &str, overrides: &[Override]) -> Result<Self, ConfigError> {
        let parse_error = |message: String| ConfigError::Parse {
            path: PathBuf::new(),
            message,
        };
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| parse_error(e.to_string().trim_end().to_string()))?;
        for o in overrides {
            let section = table
                .entry(o.section)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            match section {
                toml::Value::Table(t) => {
                    t.insert(o.key.to_string(), o.value.clone());
                }
                _ => {
                    return Err(parse_error(format!(
                        "`{}` is not a table, cannot set {}.{}",
                        o.section, o.section, o.key
                    )));
                }
            }
        }
        let config: Config = if overrides.is_empty() {
            // From the text, so that the parser's message carries the line and the key.
            toml::from_str(text)
        } else {
            Config::deserialize(toml::Value::Table(table))
        }
        .map_err(|e| parse_error(e.to_string().trim_end().to_string()))?;
        config.validate().map_err(|errors| ConfigError::Invalid {
            path: PathBuf::new(),
            errors,
        })?;
        Ok(config)
    }

    /// Checks every section; the error names each bad field.
    pub fn validate(&self) -> Result<(), ParamErrors> {
        let mut bad = ParamErrors::default();
        for r in [
            self.detect.validate(),
            self.extract.validate(),
            self.pose.params(std::time::Duration::ZERO).validate(),
            self.verify.validate(),
            self.track.validate(),
            self.ros2.validate(),
        ] {
            bad.0.extend(r.err().map(|e| e.0).unwrap_or_default());
        }
        self.budget.check_ranges(&mut bad);
        self.pipeline.check_ranges(&mut bad);
        bad.0.extend(
            self.camera
                .validate()
                .err()
                .map(|e| e.0)
                .unwrap_or_default(),
        );
        if self.extract.max_points < self.pose.n + 1 {
            bad.push(
                "extract",
                "max_points",
                format!(
                    "{} (the pose search needs at least pose.n + 1 = {})",
                    self.extract.max_points,
                    self.pose.n + 1
                ),
            );
        }
        for (i, spec) in self.output.sinks.iter().enumerate() {
            if let Err(e) = spec.parse::<crate::sink::OutputSpec>() {
                bad.push("output", "sinks", format!("[{i}] {e}"));
            }
        }
        if let Some(t) = &self.output.camera_to_base
            && let Err(e) = t.validate()
        {
            bad.push("output", "camera_to_base.rotation", e);
        }
        bad.into_result()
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

    /// `deploy/teabud.toml` is the generated default, and it parses to the default; to
    /// refresh it after changing a declaration: `teabud config --print-default >
    /// deploy/teabud.toml`.
    #[test]
    fn shipped_default_file_is_the_generated_default() {
        let generated = default_toml();
        assert_eq!(Config::parse(&generated).unwrap(), Config::default());
        assert!(
            include_str!("../deploy/teabud.toml") == generated,
            "deploy/teabud.toml differs from the declarations: \
             teabud config --print-default > deploy/teabud.toml"
        );
        // Every declared field appears, with its doc, under its section.
        for section in sections() {
            let start = generated.find(&format!("\n[{}]\n", section.name)).unwrap();
            for field in section.fields {
                assert!(
                    generated[start..].contains(&format!("\n{} = ", field.key))
                        || generated[start..].contains(&format!("# {} is unset", field.key)),
                    "{}.{}",
                    section.name,
                    field.key
                );
                assert!(
                    !field.doc.is_empty(),
                    "{}.{} has no doc",
                    section.name,
                    field.key
                );
            }
        }
    }

    /// A flag's value sets its field as the file's line would.
    #[test]
    fn overrides_set_fields_as_the_file_does() {
        let pose = sections()[2];
        let field = |s: &SectionInfo, key: &str| *s.fields.iter().find(|f| f.key == key).unwrap();
        let k = field(&pose, "k");
        let up = field(&pose, "up");
        let init = field(&pose, "init");
        let overrides = [
            Override {
                section: "pose",
                key: "k",
                value: (k.parse)("5").unwrap(),
            },
            Override {
                section: "pose",
                key: "up",
                value: (up.parse)("0,0,-1").unwrap(),
            },
            Override {
                section: "pose",
                key: "init",
                value: (init.parse)("paper-axis").unwrap(),
            },
        ];
        let by_flags = Config::parse_with("[pose]\nk = 7\n", &overrides).unwrap();
        let by_file =
            Config::parse("[pose]\nk = 5\nup = [0, 0, -1]\ninit = \"paper-axis\"\n").unwrap();
        assert_eq!(by_flags, by_file);
        assert!((k.parse)("five").unwrap_err().contains("five"));
        assert!((init.parse)("sideways").is_err());
        let e = Config::parse_with(
            "",
            &[Override {
                section: "pipeline",
                key: "workers",
                value: toml::Value::Integer(0),
            }],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("pipeline.workers"), "{e}");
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
