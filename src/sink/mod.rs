//! Where poses go: the output schema (`docs/output.md`, versioned) and the sinks that write
//! it — JSON Lines to stdout or a file, UDP datagrams (one per frame) for the arm controller.
//! Sinks run on the pipeline's sink thread; they see each frame once, in order.

use std::io::Write;
use std::net::{ToSocketAddrs, UdpSocket};
use std::path::{Path, PathBuf};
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
    /// Stage times of the frame, ms (timing fields: differ from run to run).
    pub times_ms: FrameTimes,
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

/// A sink that cannot write.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    /// Writing to a file or stream failed.
    #[error("{target}: {source}")]
    Io {
        /// The file, `stdout`, or `udp:HOST:PORT`.
        target: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A sink specification that does not parse.
    #[error("output `{0}`: expected `jsonl:-`, `jsonl:PATH` or `udp:HOST:PORT`")]
    Spec(String),
}

/// A consumer of frame results.
pub trait Sink: Send {
    /// Handles one frame.
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError>;
    /// Writes out anything buffered (called at the end and on shutdown).
    fn flush(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
}

/// JSON Lines: one record per line, to stdout or a file (flushed each frame, so a reader
/// tailing it, or a crash, loses nothing already written).
pub struct JsonLines {
    out: Box<dyn Write + Send>,
    target: String,
}

impl JsonLines {
    /// To standard output.
    pub fn stdout() -> Self {
        Self {
            out: Box::new(std::io::stdout()),
            target: "stdout".into(),
        }
    }

    /// To a new file (truncated if it exists).
    pub fn create(path: &Path) -> Result<Self, SinkError> {
        let file = std::fs::File::create(path).map_err(|source| SinkError::Io {
            target: path.display().to_string(),
            source,
        })?;
        Ok(Self {
            out: Box::new(std::io::BufWriter::new(file)),
            target: path.display().to_string(),
        })
    }
}

impl Sink for JsonLines {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let io = |source| SinkError::Io {
            target: self.target.clone(),
            source,
        };
        serde_json::to_writer(&mut self.out, &frame.record).map_err(|e| io(e.into()))?;
        self.out.write_all(b"\n").map_err(io)?;
        self.out.flush().map_err(io)
    }

    fn flush(&mut self) -> Result<(), SinkError> {
        self.out.flush().map_err(|source| SinkError::Io {
            target: self.target.clone(),
            source,
        })
    }
}

/// UDP: one datagram per frame holding its JSON record (the arm controller's socket). A
/// datagram carries at most 65 507 bytes (about 150 buds); a larger record keeps its
/// highest-scoring buds (the list is halved until it fits), so a UDP consumer sees the
/// frame's best buds rather than nothing.
///
/// Fire and forget: the socket is not connected, so a controller that is not listening (an
/// ICMP port unreachable) or a network that is down loses those datagrams and nothing else.
/// Send errors are counted ([`Udp::send_errors`]) and logged at the 1st, 10th, 100th, ..
/// error, never returned: the service and its other sinks go on.
pub struct Udp {
    socket: UdpSocket,
    dest: std::net::SocketAddr,
    target: String,
    buf: Vec<u8>,
    send_errors: u64,
}

/// Largest UDP payload over IPv4.
const MAX_DATAGRAM: usize = 65_507;

impl Udp {
    /// A sink sending to `addr` (`HOST:PORT`).
    pub fn connect(addr: &str) -> Result<Self, SinkError> {
        let target = format!("udp:{addr}");
        let io = |source| SinkError::Io {
            target: target.clone(),
            source,
        };
        let dest = addr
            .to_socket_addrs()
            .map_err(io)?
            .next()
            .ok_or_else(|| SinkError::Spec(target.clone()))?;
        let bind = if dest.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(bind).map_err(io)?;
        Ok(Self {
            socket,
            dest,
            target,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            send_errors: 0,
        })
    }

    /// Datagrams that could not be sent so far.
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }
}

impl Sink for Udp {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let mut record = std::borrow::Cow::Borrowed(&frame.record);
        loop {
            self.buf.clear();
            serde_json::to_writer(&mut self.buf, &*record).expect("records serialise");
            if self.buf.len() <= MAX_DATAGRAM || record.buds.is_empty() {
                break;
            }
            let n = record.buds.len() / 2;
            record.to_mut().buds.truncate(n);
        }
        if let Err(e) = self.socket.send_to(&self.buf, self.dest) {
            self.send_errors += 1;
            let n = self.send_errors;
            // 1, 10, 100, ..: a controller away for hours does not flood the log.
            if n == 10u64.pow(n.ilog10()) {
                tracing::warn!(target = %self.target, error = %e, errors = n, "datagram not sent");
            }
        }
        Ok(())
    }
}

impl Drop for Udp {
    fn drop(&mut self) {
        if self.send_errors > 0 {
            tracing::warn!(target = %self.target, errors = self.send_errors, "datagrams not sent in all");
        }
    }
}

/// A parsed `--output` specification.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OutputSpec {
    /// JSON Lines to stdout (`jsonl:-`).
    Stdout,
    /// JSON Lines to a file (`jsonl:PATH`).
    File(PathBuf),
    /// UDP datagrams (`udp:HOST:PORT`).
    Udp(String),
}

impl std::str::FromStr for OutputSpec {
    type Err = SinkError;

    fn from_str(s: &str) -> Result<Self, SinkError> {
        match s.split_once(':') {
            Some(("jsonl", "-")) => Ok(OutputSpec::Stdout),
            Some(("jsonl", path)) if !path.is_empty() => Ok(OutputSpec::File(path.into())),
            Some(("udp", addr))
                if addr
                    .rsplit_once(':')
                    .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok()) =>
            {
                Ok(OutputSpec::Udp(addr.into()))
            }
            _ => Err(SinkError::Spec(s.into())),
        }
    }
}

impl OutputSpec {
    /// Opens the sink.
    pub fn open(&self) -> Result<Box<dyn Sink>, SinkError> {
        Ok(match self {
            OutputSpec::Stdout => Box::new(JsonLines::stdout()),
            OutputSpec::File(p) => Box::new(JsonLines::create(p)?),
            OutputSpec::Udp(a) => Box::new(Udp::connect(a)?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(buds: usize) -> FrameOutput {
        let bud = BudRecord {
            id: 0,
            class_id: 0,
            class: "bl1".into(),
            score: 0.9,
            bbox: [1.0, 2.0, 3.0, 4.0],
            cloud_points: 100,
            points_used: 100,
            pose: None,
            loss: None,
            iterations: 0,
            truncated: false,
            trimmed: 0,
            stem_support: None,
            stem_hidden: false,
            no_pose: Some("no cluster".into()),
            confidence: None,
            rejected: None,
            evidence: None,
            times_ms: BudTimes::default(),
        };
        FrameOutput {
            record: FrameRecord {
                schema: SCHEMA,
                index: 0,
                seq: 7,
                depth_timestamp_ms: 1.0,
                color_timestamp_ms: Some(1.0),
                frame: "camera",
                source: "replay",
                recording: None,
                error: None,
                buds: vec![bud; buds],
                times_ms: FrameTimes::default(),
            },
            color: None,
            camera: Intrinsics::pinhole(4, 4, 1.0, 1.0, 2.0, 2.0),
            clouds: vec![],
            camera_poses: vec![],
        }
    }

    #[test]
    fn specs_parse_and_bad_ones_are_named() {
        assert_eq!("jsonl:-".parse::<OutputSpec>().unwrap(), OutputSpec::Stdout);
        assert_eq!(
            "jsonl:/tmp/a.jsonl".parse::<OutputSpec>().unwrap(),
            OutputSpec::File("/tmp/a.jsonl".into())
        );
        assert_eq!(
            "udp:127.0.0.1:9000".parse::<OutputSpec>().unwrap(),
            OutputSpec::Udp("127.0.0.1:9000".into())
        );
        for bad in ["json:-", "udp:host", "udp:host:99999", "jsonl:", "stdout"] {
            let e = bad.parse::<OutputSpec>().unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn udp_sends_one_datagram_per_frame_and_fits_large_frames() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_secs(5)))
            .unwrap();
        let mut sink = Udp::connect(&rx.local_addr().unwrap().to_string()).unwrap();
        sink.emit(&frame(2)).unwrap();
        sink.emit(&frame(2000)).unwrap();
        let mut buf = vec![0u8; 70_000];
        let n = rx.recv(&mut buf).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
        assert_eq!(v["schema"], SCHEMA);
        assert_eq!(v["buds"].as_array().unwrap().len(), 2);
        let n = rx.recv(&mut buf).unwrap();
        assert!(n <= MAX_DATAGRAM);
        let v: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
        let kept = v["buds"].as_array().unwrap().len();
        assert!(kept > 0 && kept < 2000, "{kept}");
    }

    #[test]
    fn jsonl_writes_one_line_per_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.jsonl");
        let mut sink = JsonLines::create(&path).unwrap();
        sink.emit(&frame(1)).unwrap();
        sink.emit(&frame(0)).unwrap();
        drop(sink);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 2);
        let v: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        assert_eq!(v["seq"], 7);
        assert_eq!(v["buds"][0]["box"][2], 3.0);
        let Err(e) = JsonLines::create(&dir.path().join("no/such/dir.jsonl")) else {
            panic!("created a file in a missing directory")
        };
        assert!(e.to_string().contains("dir.jsonl"), "{e}");
    }
}
