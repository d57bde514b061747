//! Where poses go: the output schema ([`record`], `docs/output.md`, versioned) and the sinks
//! that write it — JSON Lines to stdout or a file ([`jsonl`]), UDP datagrams for the arm
//! controller ([`udp`]), annotated frames ([`annotate`]), bud clouds as PLY ([`clouds`]), a
//! progress bar ([`progress`]), an in-memory collection for scoring ([`collect`]). Sinks run
//! on the pipeline's sink thread; they see each frame once, in order.

pub mod annotate;
pub mod clouds;
pub mod collect;
pub mod draw;
pub mod jsonl;
pub mod progress;
pub mod record;
pub mod udp;

use std::path::{Path, PathBuf};

pub use jsonl::JsonLines;
pub use record::*;
pub use udp::Udp;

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

/// A file sink's error for `path`.
fn io_error(path: &Path, e: impl std::fmt::Display) -> SinkError {
    SinkError::Io {
        target: path.display().to_string(),
        source: std::io::Error::other(e.to_string()),
    }
}

/// Creates a sink's output directory.
fn create_dir(dir: &Path) -> Result<PathBuf, SinkError> {
    std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;
    Ok(dir.to_path_buf())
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
    use std::net::UdpSocket;

    use super::udp::MAX_DATAGRAM;
    use super::*;
    use crate::cloud::camera::Intrinsics;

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
            track_id: None,
            target: false,
            times_ms: BudTimes::default(),
        };
        FrameOutput {
            record: FrameRecord {
                schema: SCHEMA,
                index: 0,
                seq: 7,
                capture_unix_ns: 1,
                depth_timestamp_ms: 1.0,
                color_timestamp_ms: Some(1.0),
                frame: "camera",
                source: "replay",
                recording: None,
                error: None,
                buds: vec![bud; buds],
                tracks: vec![],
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
