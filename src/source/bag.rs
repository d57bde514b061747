//! ROS 1 bags as librealsense records them (`rs2::recorder`, realsense-viewer, SDK < 2.59),
//! read natively: no librealsense, no ROS.
//!
//! The format (ROS bag 2.0): after the `#ROSBAG V2.0` line, records of `header length,
//! header fields (name=value), data length, data`. Chunk records (op 5) hold the other
//! records, stored plain or compressed with LZ4 (frame format) or BZ2; connection records
//! (op 7) name a topic and its message type; message records (op 2) carry one serialised
//! message. The reader walks the records in file order and never needs the index at the end,
//! so a truncated recording still yields every frame before the damage.
//!
//! librealsense's topics, of which teabud reads:
//! - `/device_0/sensor_N/Depth_0/image/data`, `.../Color_0/image/data`: `sensor_msgs/Image`
//!   (depth `mono16`/`16UC1`; colour `rgb8`, `bgr8`, `rgba8`, `bgra8`);
//! - `.../<stream>/info/camera_info`: `sensor_msgs/CameraInfo`, K = fx 0 ppx 0 fy ppy 0 0 1,
//!   D = the five coefficients, `distortion_model` the SDK's name of the model;
//! - `/device_0/sensor_N/option/Depth Units/value`: `std_msgs/Float32`, metres per unit;
//! - `.../<stream>/tf/0`: `geometry_msgs/Transform`, each stream's pose in the device's
//!   reference frame; depth-to-colour is `tf(colour) * tf(depth)^-1`.
//!
//! Every other topic is skipped. Each depth frame is delivered with the colour frame nearest
//! to it in time (of the colour frames before and after it), if within
//! [`MAX_PAIR_SKEW_MS`].
//!
//! Why not the `rosbag` crate: it memory-maps the file and reads it through the index at the
//! end (a recording cut short by a power loss has none), and it decompresses through C
//! libraries (lz4-sys, bzip2-sys); this reader streams, has no unsafe code, and
//! uses pure-Rust decompressors (lz4_flex, bzip2 with libbz2-rs-sys) that cross-compile
//! anywhere.

use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::ros::{MAX_PAIR_SKEW_MS, extrinsics_of, intrinsics_from};
use crate::cloud::camera::{Extrinsics, Intrinsics};
use crate::frame::{ColorImage, FrameSource, RgbdFrame, SourceError, StreamInfo};

/// The first line of every ROS 1 bag.
pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
/// Largest record header accepted (librealsense's are under 1 kB).
const MAX_HEADER: u32 = 1 << 20;

/// A record header's fields, `name=value` pairs.
type Fields = Vec<(Vec<u8>, Vec<u8>)>;

/// One record: its header fields, its data, where it starts.
struct Record {
    offset: u64,
    fields: Fields,
    data: Vec<u8>,
}

impl Record {
    fn field(&self, name: &[u8]) -> Option<&[u8]> {
        self.fields
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_slice())
    }
    fn op(&self) -> Option<u8> {
        self.field(b"op").and_then(|v| v.first().copied())
    }
    fn u32_field(&self, name: &[u8]) -> Option<u32> {
        self.field(name)
            .and_then(|v| Some(u32::from_le_bytes(v.get(..4)?.try_into().ok()?)))
    }
}

/// Parses the header fields of a record.
fn parse_fields(header: &[u8]) -> Result<Fields, String> {
    let mut fields = Vec::new();
    let mut i = 0;
    while i < header.len() {
        let len = header
            .get(i..i + 4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
            .ok_or("header field length cut short")?;
        i += 4;
        let field = header
            .get(i..i + len)
            .ok_or("header field runs past the header")?;
        i += len;
        let eq = field
            .iter()
            .position(|&b| b == b'=')
            .ok_or("header field without '='")?;
        fields.push((field[..eq].to_vec(), field[eq + 1..].to_vec()));
    }
    Ok(fields)
}

/// Reads records one at a time from a byte stream.
struct RecordStream<R> {
    inner: R,
    offset: u64,
    /// Bytes left in the stream (the file's or the chunk's length).
    remaining: u64,
}

impl<R: Read> RecordStream<R> {
    /// The next record, `Ok(None)` at a clean end.
    fn next(&mut self) -> Result<Option<Record>, (u64, String)> {
        if self.remaining == 0 {
            return Ok(None);
        }
        let offset = self.offset;
        let header_len = self.read_u32().map_err(|e| (offset, e))?;
        if header_len > MAX_HEADER {
            return Err((
                offset,
                format!("record header of {header_len} bytes: not a record"),
            ));
        }
        let header = self.read_exact(header_len).map_err(|e| (offset, e))?;
        let fields = parse_fields(&header).map_err(|e| (offset, e))?;
        let data_len = self.read_u32().map_err(|e| (offset, e))?;
        let data = self.read_exact(data_len).map_err(|e| (offset, e))?;
        Ok(Some(Record {
            offset,
            fields,
            data,
        }))
    }

    fn read_u32(&mut self) -> Result<u32, String> {
        let b = self.read_exact(4)?;
        Ok(u32::from_le_bytes(b.try_into().expect("4 bytes")))
    }

    fn read_exact(&mut self, n: u32) -> Result<Vec<u8>, String> {
        if u64::from(n) > self.remaining {
            return Err(format!(
                "needs {n} bytes, {} left: cut short",
                self.remaining
            ));
        }
        let mut buf = vec![0; n as usize];
        self.inner
            .read_exact(&mut buf)
            .map_err(|e| format!("cannot read {n} bytes: {e}"))?;
        self.offset += u64::from(n);
        self.remaining -= u64::from(n);
        Ok(buf)
    }
}

/// A ROS 1 message deserialiser over one message's bytes.
struct Msg<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Msg<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { b, i: 0 }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self
            .b
            .get(self.i..self.i.checked_add(n).ok_or("length overflow")?)
            .ok_or_else(|| format!("message cut short at byte {} (needs {n} more)", self.i))?;
        self.i += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f32(&mut self) -> Result<f32, String> {
        Ok(f32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn string(&mut self) -> Result<String, String> {
        Ok(String::from_utf8_lossy(self.bytes()?).into_owned())
    }
    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, String> {
        (0..n).map(|_| self.f64()).collect()
    }
    /// `std_msgs/Header`: returns the stamp in milliseconds.
    fn header(&mut self) -> Result<f64, String> {
        let _seq = self.u32()?;
        let (sec, nsec) = (self.u32()?, self.u32()?);
        let _frame_id = self.bytes()?;
        Ok(f64::from(sec) * 1e3 + f64::from(nsec) * 1e-6)
    }
}

/// Which librealsense stream a topic belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Depth,
    Color,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    Image(Stream),
    CameraInfo(Stream),
    Tf(Stream),
    DepthUnits,
    Other,
}

fn classify(topic: &str) -> Topic {
    let parts: Vec<&str> = topic.trim_start_matches('/').split('/').collect();
    let stream = |s: &str| {
        if s.starts_with("Depth_") {
            Some(Stream::Depth)
        } else if s.starts_with("Color_") {
            Some(Stream::Color)
        } else {
            None
        }
    };
    match parts[..] {
        [d, s, st, "image", "data"] if d.starts_with("device_") && s.starts_with("sensor_") => {
            stream(st).map_or(Topic::Other, Topic::Image)
        }
        [d, s, st, "info", "camera_info"]
            if d.starts_with("device_") && s.starts_with("sensor_") =>
        {
            stream(st).map_or(Topic::Other, Topic::CameraInfo)
        }
        [d, s, st, "tf", _] if d.starts_with("device_") && s.starts_with("sensor_") => {
            stream(st).map_or(Topic::Other, Topic::Tf)
        }
        [d, s, "option", "Depth Units", "value"]
            if d.starts_with("device_") && s.starts_with("sensor_") =>
        {
            Topic::DepthUnits
        }
        _ => Topic::Other,
    }
}

/// An image decoded from a bag.
enum Image {
    Depth {
        ts: f64,
        width: u32,
        height: u32,
        data: Vec<u16>,
    },
    Color {
        ts: f64,
        image: ColorImage,
    },
}

fn decode_image(stream: Stream, data: &[u8]) -> Result<Image, String> {
    let mut m = Msg::new(data);
    let ts = m.header()?;
    let (height, width) = (m.u32()?, m.u32()?);
    let encoding = m.string()?;
    let big_endian = m.u8()? != 0;
    let step = m.u32()? as usize;
    let pixels = m.bytes()?;
    let (w, h) = (width as usize, height as usize);
    let need = |bpp: usize| -> Result<(), String> {
        let fits = w.checked_mul(bpp).is_some_and(|row| step >= row)
            && step.checked_mul(h).is_some_and(|n| pixels.len() >= n);
        if !fits {
            Err(format!(
                "{encoding} image {width}x{height} with step {step} has only {} bytes",
                pixels.len()
            ))
        } else {
            Ok(())
        }
    };
    match (stream, encoding.as_str()) {
        (Stream::Depth, "mono16" | "16UC1") => {
            need(2)?;
            let mut out = Vec::with_capacity(w * h);
            for row in 0..h {
                let r = &pixels[row * step..row * step + 2 * w];
                out.extend(r.chunks_exact(2).map(|b| {
                    let b = [b[0], b[1]];
                    if big_endian {
                        u16::from_be_bytes(b)
                    } else {
                        u16::from_le_bytes(b)
                    }
                }));
            }
            Ok(Image::Depth {
                ts,
                width,
                height,
                data: out,
            })
        }
        (Stream::Color, "rgb8" | "bgr8" | "rgba8" | "bgra8") => {
            let bpp = if encoding.len() == 5 { 4 } else { 3 };
            need(bpp)?;
            let bgr = encoding.starts_with("bgr");
            let mut rgb = Vec::with_capacity(w * h * 3);
            for row in 0..h {
                for px in pixels[row * step..row * step + bpp * w].chunks_exact(bpp) {
                    if bgr {
                        rgb.extend_from_slice(&[px[2], px[1], px[0]]);
                    } else {
                        rgb.extend_from_slice(&px[..3]);
                    }
                }
            }
            Ok(Image::Color {
                ts,
                image: ColorImage { width, height, rgb },
            })
        }
        (s, e) => Err(format!("{s:?} image encoding `{e}` is not supported")),
    }
}

fn decode_camera_info(data: &[u8]) -> Result<Intrinsics, String> {
    let mut m = Msg::new(data);
    m.header()?;
    let (height, width) = (m.u32()?, m.u32()?);
    let model = m.string()?;
    let nd = m.u32()? as usize;
    if nd > 64 {
        return Err(format!("D has {nd} coefficients"));
    }
    let d = m.f64s(nd)?;
    let k = m.f64s(9)?;
    intrinsics_from(width, height, &model, &k, &d)
}

fn decode_transform(data: &[u8]) -> Result<Isometry3<f64>, String> {
    let mut m = Msg::new(data);
    let t = m.f64s(3)?;
    let q = m.f64s(4)?;
    let q = Quaternion::new(q[3], q[0], q[1], q[2]);
    if q.norm().is_nan() || q.norm() <= 0.5 {
        return Err("rotation quaternion is not a rotation".into());
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Frames of a ROS 1 bag recorded by librealsense.
pub struct BagSource {
    path: PathBuf,
    file: RecordStream<BufReader<File>>,
    /// Records of the chunk being read.
    chunk: Option<RecordStream<std::io::Cursor<Vec<u8>>>>,
    chunk_offset: u64,
    connections: HashMap<u32, Topic>,
    info: StreamInfo,
    /// Images read ahead while opening, or waiting for a colour frame to pair with.
    images: VecDeque<Image>,
    pending_depth: VecDeque<(f64, u32, u32, Vec<u16>)>,
    prev_color: Option<(f64, Arc<ColorImage>)>,
    ready: VecDeque<RgbdFrame>,
    seq: u64,
    error: Option<SourceError>,
    done: bool,
    tf: [Option<Isometry3<f64>>; 2],
}

/// Header data gathered before the first image.
#[derive(Default)]
struct Setup {
    depth: Option<Intrinsics>,
    color: Option<Intrinsics>,
    scale: Option<f32>,
}

impl BagSource {
    /// Opens a bag and reads its stream descriptions (everything before the first image).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, SourceError> {
        let path = path.as_ref().to_path_buf();
        let io = |source| SourceError::Io {
            path: path.clone(),
            source,
        };
        let f = File::open(&path).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        let mut inner = BufReader::new(f);
        let mut magic = [0u8; 13];
        if len < 13 || inner.read_exact(&mut magic).is_err() || magic != MAGIC {
            return Err(SourceError::Unknown {
                path,
                why: "no `#ROSBAG V2.0` line".into(),
            });
        }
        let placeholder = Intrinsics::pinhole(1, 1, 1.0, 1.0, 0.0, 0.0);
        let mut src = BagSource {
            path: path.clone(),
            file: RecordStream {
                inner,
                offset: 13,
                remaining: len - 13,
            },
            chunk: None,
            chunk_offset: 0,
            connections: HashMap::new(),
            info: StreamInfo {
                kind: "bag",
                depth: placeholder,
                color: None,
                depth_scale: 0.001,
                depth_to_color: Extrinsics::IDENTITY,
                aligned: false,
            },
            images: VecDeque::new(),
            pending_depth: VecDeque::new(),
            prev_color: None,
            ready: VecDeque::new(),
            seq: 0,
            error: None,
            done: false,
            tf: [None, None],
        };
        let mut setup = Setup::default();
        // Read ahead until the stream descriptions are in: librealsense writes the camera
        // infos first and each stream's transform after its first image. A recording without
        // transforms is read 16 images ahead before giving up on them.
        let seen = |images: &VecDeque<Image>, depth: bool| {
            images
                .iter()
                .any(|i| matches!(i, Image::Depth { .. }) == depth)
        };
        loop {
            let have_color = setup.color.is_none() || seen(&src.images, false);
            let have_tf = src.tf.iter().all(Option::is_some);
            if (seen(&src.images, true) && have_color && have_tf) || src.images.len() >= 16 {
                break;
            }
            // Damage after the depth stream is described still lets the frames before it
            // out; damage before it means there is nothing to read.
            let step = match src.next_message() {
                Ok(None) => break,
                Ok(Some((topic, offset, data))) => src.absorb(topic, offset, &data, &mut setup),
                Err(e) => Err(e),
            };
            if let Err(e) = step {
                if setup.depth.is_none() {
                    return Err(e);
                }
                src.error = Some(e);
                break;
            }
        }
        src.info.depth = setup.depth.ok_or_else(|| SourceError::Missing {
            path: path.clone(),
            message: "no depth camera_info before the first image (not a librealsense recording?)"
                .into(),
        })?;
        src.info.color = setup.color;
        src.info.depth_scale = setup.scale.unwrap_or(0.001);
        src.update_extrinsics();
        Ok(src)
    }

    fn corrupt(&self, offset: u64, message: String) -> SourceError {
        SourceError::Corrupt {
            path: self.path.clone(),
            offset,
            message,
        }
    }

    fn update_extrinsics(&mut self) {
        if let [Some(d), Some(c)] = self.tf {
            self.info.depth_to_color = extrinsics_of(&(c * d.inverse()));
        }
    }

    /// Handles one message of a known topic.
    fn absorb(
        &mut self,
        topic: Topic,
        offset: u64,
        data: &[u8],
        setup: &mut Setup,
    ) -> Result<(), SourceError> {
        let bad = |e: String| self.corrupt(offset, format!("{topic:?}: {e}"));
        match topic {
            Topic::Image(s) => self.images.push_back(decode_image(s, data).map_err(bad)?),
            Topic::CameraInfo(Stream::Depth) => {
                setup.depth = Some(decode_camera_info(data).map_err(bad)?)
            }
            Topic::CameraInfo(Stream::Color) => {
                setup.color = Some(decode_camera_info(data).map_err(bad)?)
            }
            Topic::DepthUnits => {
                let v = Msg::new(data).f32().map_err(bad)?;
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(format!("depth unit {v} is not a positive number")));
                }
                setup.scale = Some(v);
            }
            Topic::Tf(s) => {
                self.tf[usize::from(s == Stream::Color)] =
                    Some(decode_transform(data).map_err(bad)?);
                self.update_extrinsics();
            }
            Topic::Other => {}
        }
        Ok(())
    }

    /// The next message of a known topic: its topic, the offset of its record (or chunk),
    /// its bytes.
    fn next_message(&mut self) -> Result<Option<(Topic, u64, Vec<u8>)>, SourceError> {
        loop {
            let (rec, in_chunk) = match self.chunk.as_mut() {
                Some(c) => match c.next() {
                    Ok(Some(r)) => (r, true),
                    Ok(None) => {
                        self.chunk = None;
                        continue;
                    }
                    Err((_, e)) => {
                        return Err(
                            self.corrupt(self.chunk_offset, format!("inside the chunk: {e}"))
                        );
                    }
                },
                None => match self.file.next() {
                    Ok(Some(r)) => (r, false),
                    Ok(None) => return Ok(None),
                    Err((off, e)) => return Err(self.corrupt(off, e)),
                },
            };
            let offset = if in_chunk {
                self.chunk_offset
            } else {
                rec.offset
            };
            match rec.op() {
                Some(0x05) if !in_chunk => {
                    let size = rec
                        .u32_field(b"size")
                        .ok_or_else(|| self.corrupt(offset, "chunk without size".into()))?;
                    let compression = rec.field(b"compression").unwrap_or(b"none").to_vec();
                    let data = decompress(&compression, rec.data, size)
                        .map_err(|e| self.corrupt(offset, e))?;
                    self.chunk_offset = offset;
                    let remaining = data.len() as u64;
                    self.chunk = Some(RecordStream {
                        inner: std::io::Cursor::new(data),
                        offset: 0,
                        remaining,
                    });
                }
                Some(0x07) => {
                    let conn = rec
                        .u32_field(b"conn")
                        .ok_or_else(|| self.corrupt(offset, "connection without id".into()))?;
                    let topic = rec
                        .field(b"topic")
                        .map(|t| String::from_utf8_lossy(t).into_owned())
                        .unwrap_or_default();
                    self.connections.insert(conn, classify(&topic));
                }
                Some(0x02) => {
                    let conn = rec
                        .u32_field(b"conn")
                        .ok_or_else(|| self.corrupt(offset, "message without connection".into()))?;
                    match self.connections.get(&conn) {
                        Some(Topic::Other) => {}
                        Some(&t) => return Ok(Some((t, offset, rec.data))),
                        None => {
                            return Err(self
                                .corrupt(offset, format!("message on unknown connection {conn}")));
                        }
                    }
                }
                // Bag header, index data, chunk info: not needed when reading in order.
                Some(0x03 | 0x04 | 0x06) => {}
                Some(op) => {
                    return Err(self.corrupt(offset, format!("unknown record op {op:#04x}")));
                }
                None => return Err(self.corrupt(offset, "record without op".into())),
            }
        }
    }

    /// Pairs waiting depth frames with colour frames; `next_color` is the colour frame just
    /// read (None at the end of the recording: pair with the previous one).
    fn pair(&mut self, next_color: Option<(f64, Arc<ColorImage>)>) {
        while let Some(&(ts, ..)) = self.pending_depth.front() {
            if next_color.as_ref().is_some_and(|(tn, _)| *tn < ts) {
                break;
            }
            let (ts, w, h, depth) = self.pending_depth.pop_front().expect("front exists");
            let dist = |c: &Option<(f64, Arc<ColorImage>)>| {
                c.as_ref().map_or(f64::INFINITY, |(t, _)| (t - ts).abs())
            };
            let best = if dist(&next_color) < dist(&self.prev_color) {
                &next_color
            } else {
                &self.prev_color
            };
            let color = best
                .as_ref()
                .filter(|(t, _)| (t - ts).abs() <= MAX_PAIR_SKEW_MS);
            let mut depth_intrinsics = self.info.depth;
            (depth_intrinsics.width, depth_intrinsics.height) = (w, h);
            self.ready.push_back(RgbdFrame {
                seq: self.seq,
                depth_timestamp_ms: ts,
                color_timestamp_ms: color.map(|(t, _)| *t),
                color: color.map(|(_, c)| c.clone()),
                depth,
                depth_scale: self.info.depth_scale,
                depth_intrinsics,
                color_intrinsics: self.info.color.unwrap_or(self.info.depth),
                depth_to_color: self.info.depth_to_color,
                aligned: false,
                up: None,
            });
            self.seq += 1;
        }
        if let Some(c) = next_color {
            self.prev_color = Some(c);
        }
    }

    fn fill(&mut self) {
        while self.ready.is_empty() && !self.done {
            let image = match self.images.pop_front() {
                Some(i) => Some(i),
                // After damage nothing more is read.
                None if self.error.is_some() => None,
                None => loop {
                    match self.next_message() {
                        Ok(Some((Topic::Image(s), offset, data))) => match decode_image(s, &data) {
                            Ok(i) => break Some(i),
                            Err(e) => {
                                self.error =
                                    Some(self.corrupt(offset, format!("{s:?} image: {e}")));
                                break None;
                            }
                        },
                        Ok(Some((topic, offset, data))) => {
                            let mut setup = Setup::default();
                            if let Err(e) = self.absorb(topic, offset, &data, &mut setup) {
                                self.error = Some(e);
                                break None;
                            }
                        }
                        Ok(None) => break None,
                        Err(e) => {
                            self.error = Some(e);
                            break None;
                        }
                    }
                },
            };
            match image {
                Some(Image::Depth {
                    ts,
                    width,
                    height,
                    data,
                }) => {
                    self.pending_depth.push_back((ts, width, height, data));
                    // No colour frame for this long (a recording without colour, or its
                    // colour stream stopped): the waiting frames go out with the colour
                    // they have, so memory stays bounded.
                    if self.pending_depth.len() > MAX_PENDING_DEPTH {
                        self.pair(None);
                    }
                }
                Some(Image::Color { ts, image }) => self.pair(Some((ts, Arc::new(image)))),
                None => {
                    // End or damage: what is waiting goes out with the colour it has.
                    self.pair(None);
                    self.done = true;
                }
            }
        }
    }
}

/// Depth frames kept waiting for a colour frame to pair with, at most: more than the
/// pairing skew ([`MAX_PAIR_SKEW_MS`]) holds at 90 frames/s, so only a colour stream that
/// is missing or stopped reaches it (about 80 MB of 640 x 480 depth).
const MAX_PENDING_DEPTH: usize = 128;

/// The largest chunk a bag may claim, decompressed (ROS writes 768 KiB, librealsense a few
/// MiB): a header claiming more is corrupt or a decompression bomb.
const MAX_CHUNK_BYTES: u32 = 256 << 20;

fn decompress(kind: &[u8], data: Vec<u8>, size: u32) -> Result<Vec<u8>, String> {
    let name = String::from_utf8_lossy(kind).into_owned();
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "{name} chunk claims {size} bytes decompressed, more than the {MAX_CHUNK_BYTES} allowed"
        ));
    }
    let mut out = Vec::with_capacity((size as usize).min(64 << 20));
    match kind {
        b"none" => {
            return if data.len() == size as usize {
                Ok(data)
            } else {
                Err(format!("plain chunk of {} bytes says {size}", data.len()))
            };
        }
        b"lz4" => lz4_flex::frame::FrameDecoder::new(data.as_slice())
            .take(u64::from(size) + 1)
            .read_to_end(&mut out)
            .map_err(|e| format!("lz4 chunk: {e}"))?,
        b"bz2" => bzip2::read::BzDecoder::new(data.as_slice())
            .take(u64::from(size) + 1)
            .read_to_end(&mut out)
            .map_err(|e| format!("bz2 chunk: {e}"))?,
        _ => return Err(format!("chunk compression `{name}` is not supported")),
    };
    if out.len() != size as usize {
        return Err(format!(
            "{name} chunk decompresses to {} bytes, its header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

impl FrameSource for BagSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        self.fill();
        if let Some(f) = self.ready.pop_front() {
            return Some(Ok(f));
        }
        self.error.take().map(Err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn librealsense_topics_are_recognised() {
        assert_eq!(
            classify("/device_0/sensor_0/Depth_0/image/data"),
            Topic::Image(Stream::Depth)
        );
        assert_eq!(
            classify("/device_0/sensor_1/Color_0/info/camera_info"),
            Topic::CameraInfo(Stream::Color)
        );
        assert_eq!(
            classify("/device_0/sensor_1/Color_0/tf/0"),
            Topic::Tf(Stream::Color)
        );
        assert_eq!(
            classify("/device_0/sensor_0/option/Depth Units/value"),
            Topic::DepthUnits
        );
        assert_eq!(
            classify("/device_0/sensor_0/Depth_0/image/metadata"),
            Topic::Other
        );
        assert_eq!(
            classify("/device_0/sensor_2/Infrared_1/image/data"),
            Topic::Other
        );
        assert_eq!(classify("/file_version"), Topic::Other);
    }

    #[test]
    fn header_fields_parse_and_damage_is_reported() {
        let mut h = Vec::new();
        for f in [&b"op=\x02"[..], b"conn=\x01\x00\x00\x00"] {
            h.extend_from_slice(&(f.len() as u32).to_le_bytes());
            h.extend_from_slice(f);
        }
        let fields = parse_fields(&h).unwrap();
        assert_eq!(fields[0], (b"op".to_vec(), vec![2]));
        assert!(parse_fields(&h[..h.len() - 1]).is_err());
        assert!(parse_fields(&[3, 0, 0, 0, b'a', b'b', b'c']).is_err());
    }

    /// A chunk header claiming 4 GiB decompressed is refused before anything is
    /// decompressed or reserved; one whose data decompresses to another size is named.
    #[test]
    fn chunk_sizes_are_checked() {
        let e = decompress(b"lz4", vec![0; 16], u32::MAX).unwrap_err();
        assert!(e.contains("4294967295") && e.contains("allowed"), "{e}");
        let e = decompress(b"none", vec![0; 16], 17).unwrap_err();
        assert!(e.contains("16 bytes says 17"), "{e}");
        assert_eq!(decompress(b"none", vec![1; 4], 4).unwrap(), vec![1; 4]);
    }

    /// An image message whose size and row step overflow on multiplication is an error.
    #[test]
    fn image_sizes_that_overflow_are_refused() {
        let mut m = Vec::new();
        m.extend_from_slice(&0u32.to_le_bytes()); // seq
        m.extend_from_slice(&0u32.to_le_bytes()); // stamp secs
        m.extend_from_slice(&0u32.to_le_bytes()); // stamp nsecs
        m.extend_from_slice(&0u32.to_le_bytes()); // frame_id ""
        m.extend_from_slice(&u32::MAX.to_le_bytes()); // height
        m.extend_from_slice(&u32::MAX.to_le_bytes()); // width
        m.extend_from_slice(&6u32.to_le_bytes());
        m.extend_from_slice(b"mono16");
        m.push(0); // little endian
        m.extend_from_slice(&u32::MAX.to_le_bytes()); // step
        m.extend_from_slice(&4u32.to_le_bytes());
        m.extend_from_slice(&[0; 4]);
        assert!(decode_image(Stream::Depth, &m).is_err());
    }
}
