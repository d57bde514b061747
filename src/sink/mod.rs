//! Where poses go: the output schema ([`record`], `docs/output.md`, versioned) and the sinks
//! that write it — JSON Lines to stdout or a file ([`jsonl`]), UDP datagrams for the arm
//! controller ([`udp`]), ROS 2 messages over DDS ([`ros2`]), annotated frames ([`annotate`]), bud clouds as PLY ([`clouds`]), a
//! progress bar ([`progress`]), an in-memory collection for scoring ([`collect`]). Sinks run
//! on the pipeline's sink thread; they see each frame once, in order.

pub mod annotate;
pub mod clouds;
pub mod collect;
pub mod draw;
pub mod jsonl;
pub mod progress;
pub mod record;
pub mod ros2;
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
    #[error("output `{0}`: expected `jsonl:-`, `jsonl:PATH`, `udp:HOST:PORT` or `ros2:TOPIC`")]
    Spec(String),
    /// A sink this build does not have (a cargo feature left out).
    #[error("output `{spec}`: this build has no {feature} output (cargo feature `{feature}`)")]
    NotBuilt {
        /// The sink's specification.
        spec: String,
        /// The cargo feature that has it.
        feature: &'static str,
    },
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

/// Whether the `n`th error of a best-effort sink is logged: the 1st, 10th, 100th, .., so that
/// a peer away for hours does not flood the log.
fn worth_logging(n: u64) -> bool {
    n > 0 && n == 10u64.pow(n.ilog10())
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
    /// ROS 2 messages on a topic and its subtopics (`ros2:TOPIC`, e.g. `ros2:teabud/poses`).
    Ros2(String),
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
            Some(("ros2", topic)) if ros2_topic_ok(topic) => Ok(OutputSpec::Ros2(topic.into())),
            _ => Err(SinkError::Spec(s.into())),
        }
    }
}

/// A ROS 2 topic name: `/`-separated tokens of letters, digits and `_`, none starting with a
/// digit (a leading `/` allowed).
fn ros2_topic_ok(topic: &str) -> bool {
    let t = topic.strip_prefix('/').unwrap_or(topic);
    !t.is_empty()
        && t.split('/').all(|tok| {
            tok.chars()
                .next()
                .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && tok.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

impl OutputSpec {
    /// Opens the sink (`ros2` takes its domain, frames and network from `[ros2]`).
    pub fn open(&self, ros2: &ros2::Ros2Config) -> Result<Box<dyn Sink>, SinkError> {
        Ok(match self {
            OutputSpec::Stdout => Box::new(JsonLines::stdout()),
            OutputSpec::File(p) => Box::new(JsonLines::create(p)?),
            OutputSpec::Udp(a) => Box::new(Udp::connect(a)?),
            #[cfg(feature = "ros2")]
            OutputSpec::Ros2(topic) => Box::new(ros2::Ros2::open(topic, ros2)?),
            #[cfg(not(feature = "ros2"))]
            OutputSpec::Ros2(topic) => {
                let _ = ros2;
                return Err(SinkError::NotBuilt {
                    spec: format!("ros2:{topic}"),
                    feature: "ros2",
                });
            }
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
        for (spec, topic) in [
            ("ros2:teabud/poses", "teabud/poses"),
            ("ros2:/a_1/b", "/a_1/b"),
        ] {
            assert_eq!(
                spec.parse::<OutputSpec>().unwrap(),
                OutputSpec::Ros2(topic.into())
            );
        }
        for bad in [
            "json:-",
            "udp:host",
            "udp:host:99999",
            "jsonl:",
            "stdout",
            "ros2:",
            "ros2:/",
            "ros2:1poses",
            "ros2:a//b",
            "ros2:a-b",
        ] {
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

    /// A frame of three buds with poses: a target on track 7, a tentative one (not a
    /// target), and a target with tracking off (no track id).
    fn frame_with_targets() -> FrameOutput {
        let mut f = frame(3);
        let pose = |o: f64| PoseRecord {
            origin: [o, 0.1, 0.4],
            quaternion: [0.5, 0.5, -0.5, 0.5],
            rotation: [[0.0; 3]; 3],
            picking_point: [o, 0.105, 0.4],
        };
        for (i, b) in f.record.buds.iter_mut().enumerate() {
            b.id = i;
            b.pose = Some(pose(i as f64));
            b.confidence = Some(0.5 + i as f64 / 10.0);
            b.target = i != 1;
        }
        f.record.buds[0].track_id = Some(7);
        f.record.buds[1].track_id = Some(8);
        f.record.capture_unix_ns = 1_766_400_000_123_456_789;
        f
    }

    #[test]
    fn ros2_messages_carry_the_targets_in_ros_order_and_frames() {
        let f = frame_with_targets();
        let config = ros2::Ros2Config::default();
        let (poses, picking, dets) = ros2::messages(&f.record, &config);
        assert_eq!(poses.header.stamp.sec, 1_766_400_000);
        assert_eq!(poses.header.stamp.nanosec, 123_456_789);
        assert_eq!(poses.header.frame_id, "camera_color_optical_frame");
        assert_eq!(poses.poses.len(), 2, "the tentative bud is not a target");
        let q = poses.poses[1].orientation;
        // The record's [w, x, y, z] as ROS's x, y, z, w.
        assert_eq!([q.x, q.y, q.z, q.w], [0.5, -0.5, 0.5, 0.5]);
        assert_eq!(poses.poses[1].position.x, 2.0);
        assert_eq!(picking.poses[1].position.y, 0.105);
        assert_eq!(picking.poses[1].orientation, q);
        let ids: Vec<&str> = dets.detections.iter().map(|d| d.id.as_str()).collect();
        assert_eq!(ids, ["7", "2"], "the track id, else the index in the frame");
        assert_eq!(dets.detections[1].results[0].hypothesis.score, 0.7);
        assert_eq!(dets.detections[1].results[0].hypothesis.class_id, "bl1");
        let mut base = f.record.clone();
        base.frame = "base";
        assert_eq!(
            ros2::messages(&base, &config).0.header.frame_id,
            "base_link"
        );
    }

    #[test]
    fn ros2_config_names_each_bad_field() {
        let bad = ros2::Ros2Config {
            domain_id: 300,
            interfaces: vec!["127.0.0.1".into(), "eth0".into()],
            base_frame: String::new(),
            depth: 0,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err();
        assert_eq!(
            e.fields(),
            ["domain_id", "depth", "interfaces", "base_frame"],
            "{e}"
        );
        assert!(e.to_string().contains("eth0"), "{e}");
    }

    /// The sink's messages read back by a DDS reader on 127.0.0.1 (CDR as ROS 2 lays it
    /// out; `tools/ros2_check.py` reads them with Cyclone DDS in CI).
    #[cfg(feature = "ros2")]
    #[test]
    fn ros2_sink_publishes_what_a_dds_reader_reads_back() {
        use rustdds::{DomainParticipantBuilder, TopicKind};
        // A domain of its own, so that parallel tests and other hosts' traffic stay apart.
        let config = ros2::Ros2Config {
            domain_id: 97,
            interfaces: vec!["127.0.0.1".into()],
            wait_subscriber_ms: 20_000,
            ..Default::default()
        };
        let dp = DomainParticipantBuilder::new(config.domain_id)
            .with_only_networks(["127.0.0.1".parse::<std::net::IpAddr>().unwrap()])
            .build()
            .unwrap();
        let qos = ros2::sensor_data_qos(64);
        let topic = dp
            .create_topic(
                ros2::dds_topic("/teabud/test"),
                ros2::msg::POSE_ARRAY.into(),
                &qos,
                TopicKind::NoKey,
            )
            .unwrap();
        let mut reader = dp
            .create_subscriber(&qos)
            .unwrap()
            .create_datareader_no_key_cdr::<ros2::msg::PoseArray>(&topic, None)
            .unwrap();
        let mut sink = OutputSpec::Ros2("/teabud/test".into())
            .open(&config)
            .unwrap();
        let f = frame_with_targets();
        for _ in 0..3 {
            sink.emit(&f).unwrap();
        }
        sink.flush().unwrap();
        let want = ros2::messages(&f.record, &config).0;
        let mut got = Vec::new();
        let until = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while got.len() < 3 && std::time::Instant::now() < until {
            while let Ok(Some(s)) = reader.take_next_sample() {
                got.push(s.into_value());
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert_eq!(got.len(), 3, "every frame's PoseArray arrives");
        assert!(got.iter().all(|m| *m == want));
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
