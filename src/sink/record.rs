//! The output schema (`docs/output.md`, versioned): what a frame's record holds, and what the
//! pipeline hands the sinks beside it.

use std::sync::Arc;

use serde::Serialize;

use crate::cloud::Point;
use crate::cloud::camera::Intrinsics;
use crate::frame::ColorImage;

/// The schema name and version every record carries; bumped on any incompatible change.
pub const SCHEMA: &str = "teabud.poses/1";

/// One frame's result: the record the arm reads.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameRecord {
    /// Always [`SCHEMA`].
    pub schema: &'static str,
    /// Position of the frame in the pipeline's input (0, 1, ..; gaps are dropped frames).
    pub index: u64,
    /// The frame's sequence number in its recording or stream.
    pub seq: u64,
    /// The host's wall-clock time when the pipeline read the frame, ns since the Unix epoch:
    /// the clock an arm controller matches its joint states on (a timing field: differs from
    /// run to run).
    pub capture_unix_ns: u64,
    /// Depth timestamp, ms (device clock).
    pub depth_timestamp_ms: f64,
    /// Colour timestamp, ms, when there is colour.
    pub color_timestamp_ms: Option<f64>,
    /// Frame of the poses: `camera` (x right, y down, z forward) or `base` (the robot base,
    /// through `output.camera_to_base`).
    pub frame: &'static str,
    /// Where the frame came from: `live` (the camera) or `replay` (a recording), so that an
    /// arm controller can refuse targets that are not in front of it now.
    pub source: &'static str,
    /// The recording's path, for a replay.
    pub recording: Option<String>,
    /// Why the frame gave no detections, when it failed (no colour, a model error).
    pub error: Option<String>,
    /// The buds, in detection order (score, high first).
    pub buds: Vec<BudRecord>,
    /// Every track the frame leaves (`[track]`), by id: the confirmed ones seen in this
    /// frame are the picking targets; empty when tracking is off or the frame came out of
    /// order.
    pub tracks: Vec<TrackRecord>,
    /// Stage times of the frame, ms (timing fields: differ from run to run).
    pub times_ms: FrameTimes,
}

impl FrameRecord {
    /// Buds with a pose.
    pub fn poses(&self) -> usize {
        self.buds.iter().filter(|b| b.pose.is_some()).count()
    }

    /// Buds that are picking targets.
    pub fn targets(&self) -> usize {
        self.buds.iter().filter(|b| b.target).count()
    }
}

/// Frame-level times, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct FrameTimes {
    /// Waiting for the detector.
    pub queue: f64,
    /// Alignment (if the depth was not aligned) and detection.
    pub detect: f64,
    /// Capture (frame read) to the record complete.
    pub latency: f64,
}

/// One detected bud.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BudRecord {
    /// Index of the detection in the frame.
    pub id: usize,
    /// Class index and name.
    pub class_id: u32,
    /// Class name.
    pub class: String,
    /// Detector score.
    pub score: f32,
    /// `[x1, y1, x2, y2]`, colour image pixels.
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
    /// Points of the bud's cloud after the voxel filter (0 when none).
    pub cloud_points: usize,
    /// Points handed to the search.
    pub points_used: usize,
    /// The pose, when one was estimated.
    pub pose: Option<PoseRecord>,
    /// The paper's loss of the searched vertices.
    pub loss: Option<f64>,
    /// Loss evaluations.
    pub iterations: usize,
    /// The search was cut short by its budget or the iteration limit.
    pub truncated: bool,
    /// Points of the cloud dropped as too far from the first fit's graph before the reported
    /// fit (`pose.trim_mm`); 0 when the first fit is reported.
    pub trimmed: usize,
    /// How clearly the cloud shows a stem below the origin (-1..1, see
    /// [`crate::pose::Estimate::stem_support`]); null without a pose.
    pub stem_support: Option<f64>,
    /// The cloud showed no stem: Z comes from the bud and the leaf, and the picking point lies
    /// where the stem should be ([`crate::pose::Estimate::stem_hidden`]).
    pub stem_hidden: bool,
    /// Why there is no pose (no usable cloud, a degenerate cloud).
    pub no_pose: Option<String>,
    /// The pose confidence, 0..1: the detector's score times how plausible the cloud and
    /// its graph are for a shoot ([`crate::pose::verify`]); null without a pose.
    pub confidence: Option<f64>,
    /// Why the detection is not a picking target although a pose was fitted (`code: text`,
    /// [`crate::pose::verify::Rejection`]); `pose` is then null. Null for a target.
    pub rejected: Option<String>,
    /// What the verification measured, when a pose was fitted.
    pub evidence: Option<crate::pose::verify::Evidence>,
    /// The track the bud's pose joined (`tracks[].id`); null without a pose, or when
    /// tracking is off.
    pub track_id: Option<u64>,
    /// A picking target: a verified pose, and (with tracking on) on a confirmed track.
    pub target: bool,
    /// Stage times of the bud, ms (timing fields).
    pub times_ms: BudTimes,
}

/// A bud's pose, in the record's frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseRecord {
    /// Origin (the bifurcation v0), metres.
    pub origin: [f64; 3],
    /// Rotation as a unit quaternion `[w, x, y, z]`.
    pub quaternion: [f64; 4],
    /// Rotation matrix, rows; columns are the bud's X, Y, Z (Z: growth direction).
    pub rotation: [[f64; 3]; 3],
    /// Picking point on the stem below the origin, metres.
    pub picking_point: [f64; 3],
}

/// A bud tracked across frames, in the record's frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackRecord {
    /// Stable id, never reused in a run.
    pub id: u64,
    /// `tentative` (not a target yet), `confirmed` (seen in this frame: a target), `lost`
    /// (not seen in this frame, kept a few frames).
    pub state: crate::track::TrackState,
    /// Frames since the track began.
    pub age: u32,
    /// Observations so far.
    pub hits: u32,
    /// Frames in a row without an observation.
    pub misses: u32,
    /// Index in `buds` of the bud that joined the track this frame.
    pub bud: Option<usize>,
    /// The pose fused over the track's recent observations (outliers left out).
    pub pose: PoseRecord,
}

/// Bud-level times, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BudTimes {
    /// Cloud extraction.
    pub extract: f64,
    /// Pose estimation (denoising, voxel filter, search, refinement).
    pub pose: f64,
}

/// What the pipeline hands the sinks: the record plus what pictures need.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// The record.
    pub record: FrameRecord,
    /// The colour image, when there is one.
    pub color: Option<Arc<ColorImage>>,
    /// The colour camera (the frame of boxes and camera-frame poses).
    pub camera: Intrinsics,
    /// Per bud (same order as `record.buds`): its cloud and fitted graph in the camera frame,
    /// kept only when the pipeline is asked to.
    pub clouds: Vec<Option<BudCloud>>,
    /// Per bud: the pose in the camera frame (for drawing), when one was estimated.
    pub camera_poses: Vec<Option<crate::pose::Pose>>,
}

/// A bud's cloud (as handed to the search) and its searched vertices, camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BudCloud {
    /// Points.
    pub points: Vec<Point>,
    /// Vertices v0..vn.
    pub vertices: Vec<Point>,
    /// The cloud as extracted, before the pose stage's own filters (denoising, the voxel
    /// grid, a trim): what the pose estimator was given.
    pub extracted: Vec<Point>,
}
