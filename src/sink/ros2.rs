//! ROS 2 output without a ROS installation: the targets of each frame published over DDS
//! (RTPS, through the pure-Rust `rustdds`) as the standard message types a ROS 2 node
//! subscribes to. `docs/ros2.md` has the topics, types, frames and QoS, and how to see them
//! in `ros2 topic echo` and RViz.
//!
//! Three topics, one message each per frame, index-aligned (the frame's targets in the
//! record's order, the same `header`):
//! - `TOPIC`: `geometry_msgs/msg/PoseArray`, each target's pose (origin at the
//!   bifurcation, orientation the bud's axes, Z the growth direction);
//! - `TOPIC/picking`: `geometry_msgs/msg/PoseArray`, each target's picking point with the
//!   bud's orientation;
//! - `TOPIC/detections`: `vision_msgs/msg/Detection3DArray` (vision_msgs 4: Humble and
//!   later), each target's id (its track id, else its index in the frame), class,
//!   confidence and pose.
//!
//! `header.stamp` is the host's wall-clock capture time (`capture_unix_ns`), so the arm can
//! match a pose to its joint states; `header.frame_id` is `[ros2] camera_frame` or
//! `base_frame`, as the record's `frame`. QoS: sensor data (best effort, volatile, keep
//! last `[ros2] depth`).

use std::net::IpAddr;
use std::time::{Duration, Instant};

use serde::{Serialize, Serializer};

use super::{FrameOutput, Sink, SinkError};
use crate::sink::{BudRecord, FrameRecord, PoseRecord};

crate::section! {
    /// ROS 2 output (`ros2:TOPIC` sinks): the DDS domain, the frame ids and the network.
    pub struct Ros2Config("ros2") {
        /// DDS domain (ROS_DOMAIN_ID of the robot's ROS 2 nodes).
        pub domain_id: u16 = 0, in 0..=232;
        /// header.frame_id of poses in the camera frame (no camera_to_base): the colour
        /// camera's optical frame, as the RealSense ROS driver names it.
        pub camera_frame: String = "camera_color_optical_frame".into();
        /// header.frame_id of poses in the robot-base frame (output.camera_to_base set).
        pub base_frame: String = "base_link".into();
        /// IPv4 addresses of the network interfaces DDS announces and sends multicast on,
        /// e.g. ["192.168.10.2"] for the robot's network; ["127.0.0.1"] keeps discovery
        /// and data on this host (no multicast, unicast to 127.0.0.1). Empty: every
        /// interface.
        pub interfaces: Vec<String> = Vec::new();
        /// Depth of the keep-last history (sensor-data QoS: best effort, volatile).
        pub depth: u32 = 5, in 1..=1000;
        /// At start, wait up to this long for a subscriber of the poses topic before the
        /// first frame is published (a replay for a listener that starts with it); 0:
        /// publish at once, as the service on the robot does.
        pub wait_subscriber_ms: u64 = 0;
    }
}

impl Ros2Config {
    /// Checks the fields the declaration cannot: every interface an IP address.
    pub fn validate(&self) -> Result<(), crate::params::ParamErrors> {
        let mut bad = crate::params::ParamErrors::default();
        crate::params::Section::check_ranges(self, &mut bad);
        for (i, a) in self.interfaces.iter().enumerate() {
            if a.parse::<IpAddr>().is_err() {
                bad.push(
                    "ros2",
                    "interfaces",
                    format!("[{i}] {a:?} is not an IP address"),
                );
            }
        }
        for (key, v) in [
            ("camera_frame", &self.camera_frame),
            ("base_frame", &self.base_frame),
        ] {
            if v.is_empty() {
                bad.push("ros2", key, "empty (a frame id is needed)".to_string());
            }
        }
        bad.into_result()
    }
}

/// The ROS 2 messages, as their DDS types (field order and types as the `.msg` files;
/// CDR, little endian).
pub mod msg {
    use super::*;

    /// `builtin_interfaces/msg/Time`.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
    pub struct Time {
        /// Seconds since the epoch.
        pub sec: i32,
        /// Nanoseconds within the second.
        pub nanosec: u32,
    }

    /// `std_msgs/msg/Header`.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    pub struct Header {
        /// Capture time.
        pub stamp: Time,
        /// The frame the poses are in.
        pub frame_id: String,
    }

    /// `geometry_msgs/msg/Point` (also `Vector3`'s layout).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
    pub struct Point {
        /// x, metres.
        pub x: f64,
        /// y, metres.
        pub y: f64,
        /// z, metres.
        pub z: f64,
    }

    /// `geometry_msgs/msg/Quaternion` (x, y, z, w).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
    pub struct Quaternion {
        /// x.
        pub x: f64,
        /// y.
        pub y: f64,
        /// z.
        pub z: f64,
        /// w (the scalar part).
        pub w: f64,
    }

    /// `geometry_msgs/msg/Pose`.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
    pub struct Pose {
        /// Position.
        pub position: Point,
        /// Orientation.
        pub orientation: Quaternion,
    }

    /// `geometry_msgs/msg/PoseArray`.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    pub struct PoseArray {
        /// Stamp and frame.
        pub header: Header,
        /// The poses.
        pub poses: Vec<Pose>,
    }

    /// `vision_msgs/msg/ObjectHypothesis`.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    pub struct ObjectHypothesis {
        /// The class name.
        pub class_id: String,
        /// Its score: the bud's pose confidence.
        pub score: f64,
    }

    /// A row-major 6 x 6 covariance (`float64[36]`, a fixed array: no length on the wire).
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Covariance(pub [f64; 36]);

    impl Serialize for Covariance {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            use serde::ser::SerializeTuple;
            let mut t = s.serialize_tuple(36)?;
            for v in &self.0 {
                t.serialize_element(v)?;
            }
            t.end()
        }
    }

    impl<'de> serde::Deserialize<'de> for Covariance {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct V;
            impl<'de> serde::de::Visitor<'de> for V {
                type Value = Covariance;
                fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                    f.write_str("36 numbers")
                }
                fn visit_seq<A: serde::de::SeqAccess<'de>>(
                    self,
                    mut seq: A,
                ) -> Result<Covariance, A::Error> {
                    let mut c = [0.0; 36];
                    for (i, v) in c.iter_mut().enumerate() {
                        *v = seq
                            .next_element()?
                            .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                    }
                    Ok(Covariance(c))
                }
            }
            d.deserialize_tuple(36, V)
        }
    }

    /// `geometry_msgs/msg/PoseWithCovariance`.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
    pub struct PoseWithCovariance {
        /// The pose.
        pub pose: Pose,
        /// Its covariance (not estimated: zeros).
        pub covariance: Covariance,
    }

    /// `vision_msgs/msg/ObjectHypothesisWithPose`.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    pub struct ObjectHypothesisWithPose {
        /// Class and score.
        pub hypothesis: ObjectHypothesis,
        /// The bud's pose.
        pub pose: PoseWithCovariance,
    }

    /// `vision_msgs/msg/BoundingBox3D`.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
    pub struct BoundingBox3D {
        /// Centre and orientation: the bud's pose.
        pub center: Pose,
        /// Size (not estimated: zeros).
        pub size: Point,
    }

    /// `vision_msgs/msg/Detection3D`.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    pub struct Detection3D {
        /// The frame's header.
        pub header: Header,
        /// One hypothesis: the bud.
        pub results: Vec<ObjectHypothesisWithPose>,
        /// The bud's pose as a box of no size.
        pub bbox: BoundingBox3D,
        /// The track id (tracking on), else the bud's index in the frame.
        pub id: String,
    }

    /// `vision_msgs/msg/Detection3DArray`.
    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    pub struct Detection3DArray {
        /// Stamp and frame.
        pub header: Header,
        /// The targets.
        pub detections: Vec<Detection3D>,
    }

    /// DDS type names of the messages (`package::msg::dds_::Name_`, as ROS 2's rmw
    /// layers name them).
    pub const POSE_ARRAY: &str = "geometry_msgs::msg::dds_::PoseArray_";
    /// See [`POSE_ARRAY`].
    pub const DETECTION3D_ARRAY: &str = "vision_msgs::msg::dds_::Detection3DArray_";
}

/// One frame's three messages: the targets' poses, their picking points, their detections.
pub fn messages(
    record: &FrameRecord,
    config: &Ros2Config,
) -> (msg::PoseArray, msg::PoseArray, msg::Detection3DArray) {
    let ns = record.capture_unix_ns;
    let header = msg::Header {
        stamp: msg::Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        },
        frame_id: if record.frame == "base" {
            config.base_frame.clone()
        } else {
            config.camera_frame.clone()
        },
    };
    let targets: Vec<(&BudRecord, &PoseRecord)> = record
        .buds
        .iter()
        .filter(|b| b.target)
        .filter_map(|b| b.pose.as_ref().map(|p| (b, p)))
        .collect();
    let pose = |p: &PoseRecord, at: [f64; 3]| {
        let [w, x, y, z] = p.quaternion;
        msg::Pose {
            position: msg::Point {
                x: at[0],
                y: at[1],
                z: at[2],
            },
            orientation: msg::Quaternion { x, y, z, w },
        }
    };
    let poses = msg::PoseArray {
        header: header.clone(),
        poses: targets.iter().map(|(_, p)| pose(p, p.origin)).collect(),
    };
    let picking = msg::PoseArray {
        header: header.clone(),
        poses: targets
            .iter()
            .map(|(_, p)| pose(p, p.picking_point))
            .collect(),
    };
    let detections = msg::Detection3DArray {
        header: header.clone(),
        detections: targets
            .iter()
            .map(|(b, p)| {
                let at = pose(p, p.origin);
                msg::Detection3D {
                    header: header.clone(),
                    results: vec![msg::ObjectHypothesisWithPose {
                        hypothesis: msg::ObjectHypothesis {
                            class_id: b.class.clone(),
                            score: b.confidence.unwrap_or(b.score as f64),
                        },
                        pose: msg::PoseWithCovariance {
                            pose: at,
                            covariance: msg::Covariance([0.0; 36]),
                        },
                    }],
                    bbox: msg::BoundingBox3D {
                        center: at,
                        size: msg::Point {
                            x: 0.0,
                            y: 0.0,
                            z: 0.0,
                        },
                    },
                    id: b
                        .track_id
                        .map_or_else(|| b.id.to_string(), |t| t.to_string()),
                }
            })
            .collect(),
    };
    (poses, picking, detections)
}

#[cfg(feature = "ros2")]
mod dds {
    use rustdds::no_key::DataWriter;
    use rustdds::policy::{Durability, History, Reliability};
    use rustdds::{
        CDRSerializerAdapter, DataWriterStatus, DomainParticipant, DomainParticipantBuilder,
        QosPolicies, QosPolicyBuilder, StatusEvented, TopicKind,
    };

    use super::*;

    type Writer<T> = DataWriter<T, CDRSerializerAdapter<T>>;

    /// The `ros2:TOPIC` sink: a DDS participant with three writers.
    pub struct Ros2 {
        // Writers before the participant: they are dropped first.
        poses: Writer<msg::PoseArray>,
        picking: Writer<msg::PoseArray>,
        detections: Writer<msg::Detection3DArray>,
        _participant: DomainParticipant,
        config: Ros2Config,
        target: String,
        /// When to stop waiting for a subscriber (before the first frame only).
        wait_until: Option<Instant>,
        write_errors: u64,
    }

    /// The sensor-data QoS profile of ROS 2 (rmw_qos_profile_sensor_data).
    pub fn sensor_data_qos(depth: u32) -> QosPolicies {
        QosPolicyBuilder::new()
            .reliability(Reliability::BestEffort)
            .durability(Durability::Volatile)
            .history(History::KeepLast {
                depth: depth.min(i32::MAX as u32) as i32,
            })
            .build()
    }

    /// A ROS topic's DDS name: `rt/` and the name without its leading slash.
    pub fn dds_topic(topic: &str) -> String {
        format!("rt/{}", topic.trim_start_matches('/'))
    }

    impl Ros2 {
        /// Joins the DDS domain and creates the writers of `topic`.
        pub fn open(topic: &str, config: &Ros2Config) -> Result<Self, SinkError> {
            let target = format!("ros2:{topic}");
            let err = |what: &str, e: &dyn std::fmt::Display| SinkError::Io {
                target: target.clone(),
                source: std::io::Error::other(format!("{what}: {e}")),
            };
            config.validate().map_err(|e| err("[ros2]", &e))?;
            let mut builder = DomainParticipantBuilder::new(config.domain_id);
            if !config.interfaces.is_empty() {
                let addrs: Vec<IpAddr> = config
                    .interfaces
                    .iter()
                    .filter_map(|a| a.parse().ok())
                    .collect();
                builder = builder.with_only_networks(addrs);
            }
            let participant = builder.build().map_err(|e| err("DDS participant", &e))?;
            let qos = sensor_data_qos(config.depth);
            let publisher = participant
                .create_publisher(&qos)
                .map_err(|e| err("DDS publisher", &e))?;
            let topic_of = |name: String, ty: &str| {
                participant
                    .create_topic(name.clone(), ty.to_string(), &qos, TopicKind::NoKey)
                    .map_err(|e| err(&format!("DDS topic {name}"), &e))
            };
            let base = dds_topic(topic);
            let t_poses = topic_of(base.clone(), msg::POSE_ARRAY)?;
            let t_picking = topic_of(format!("{base}/picking"), msg::POSE_ARRAY)?;
            let t_detections = topic_of(format!("{base}/detections"), msg::DETECTION3D_ARRAY)?;
            let writer_err = |e: &dyn std::fmt::Display| err("DDS writer", e);
            let poses = publisher
                .create_datawriter_no_key_cdr(&t_poses, None)
                .map_err(|e| writer_err(&e))?;
            let picking = publisher
                .create_datawriter_no_key_cdr(&t_picking, None)
                .map_err(|e| writer_err(&e))?;
            let detections = publisher
                .create_datawriter_no_key_cdr(&t_detections, None)
                .map_err(|e| writer_err(&e))?;
            let wait = config.wait_subscriber_ms;
            Ok(Self {
                poses,
                picking,
                detections,
                _participant: participant,
                config: config.clone(),
                target,
                wait_until: (wait > 0).then(|| Instant::now() + Duration::from_millis(wait)),
                write_errors: 0,
            })
        }

        /// Waits (once, before the first frame) until a subscriber of the poses topic is
        /// matched or `wait_subscriber_ms` has passed.
        fn wait_for_subscriber(&mut self) {
            let Some(until) = self.wait_until.take() else {
                return;
            };
            let matched = |w: &Writer<msg::PoseArray>| {
                std::iter::from_fn(|| w.try_recv_status()).any(|s| {
                    matches!(s, DataWriterStatus::PublicationMatched { current, .. }
                        if current.count() > 0)
                })
            };
            while Instant::now() < until {
                if matched(&self.poses) {
                    // Let the subscriber's other readers (picking, detections) match too.
                    std::thread::sleep(Duration::from_millis(200));
                    return;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            tracing::warn!(target = %self.target, "no subscriber within [ros2] wait_subscriber_ms");
        }

        /// Notes a failed write (logged at the 1st, 10th, 100th, .. error).
        fn count_error(&mut self, e: impl std::fmt::Debug) {
            self.write_errors += 1;
            let n = self.write_errors;
            if super::super::worth_logging(n) {
                tracing::warn!(target = %self.target, error = ?e, errors = n, "ROS 2 message not written");
            }
        }
    }

    impl Sink for Ros2 {
        fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
            self.wait_for_subscriber();
            let (poses, picking, detections) = messages(&frame.record, &self.config);
            // Best effort, like the UDP sink: a write that fails loses that message only.
            if let Err(e) = self.poses.write(poses, None) {
                self.count_error(e);
            }
            if let Err(e) = self.picking.write(picking, None) {
                self.count_error(e);
            }
            if let Err(e) = self.detections.write(detections, None) {
                self.count_error(e);
            }
            Ok(())
        }

        fn flush(&mut self) -> Result<(), SinkError> {
            // The writers hand samples to the participant's event loop, which sends them:
            // give it a moment before the process may exit.
            std::thread::sleep(Duration::from_millis(100));
            Ok(())
        }
    }
}

#[cfg(feature = "ros2")]
pub use dds::{Ros2, dds_topic, sensor_data_qos};
