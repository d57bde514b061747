//! ROS 2 bags (rosbag2, sqlite3 storage, CDR messages) as librealsense 2.59+ records them,
//! read natively: no librealsense, no ROS.
//!
//! What librealsense writes there, and what teabud reads (facts read off a recording the
//! SDK made, `tools/make_db3_fixture.py`):
//! - `/device_0/sensor_N/Depth_0/image/data/compressedDepth`: `sensor_msgs/CompressedImage`,
//!   format `16UC1; compressedDepth png`: a 12-byte compressedDepth header, then a 16-bit PNG;
//! - `/device_0/sensor_N/Color_0/image/data/compressed`: `CompressedImage`, format
//!   `rgb8; png compressed bgr8`: a PNG whose channels are in the original (RGB) order;
//!   (`.../image/data` as a plain `sensor_msgs/Image` is read too);
//! - `.../<stream>/image/metadata`: `std_msgs/String` `key=value;..` with the frame's device
//!   `timestamp` (ms); the message header stamps are recording times, not frame times;
//! - `.../<stream>/image/camera_info`: `sensor_msgs/CameraInfo` (K and D exact, but
//!   `distortion_model` is `plumb_bob`), and `.../<stream>/camera_info`: `std_msgs/String`
//!   with the SDK's model name (`model=Inverse Brown Conrady`);
//! - `/device_0/sensor_N/option/Depth_Units/value`: `std_msgs/String`, e.g. `0.001000`;
//! - `/tf_static`: `tf2_msgs/TFMessage`, each stream (child frame `Depth`, `Color`) in the
//!   reference stream's frame (parent `ref_1`); depth-to-colour is `tf(Color)^-1 * tf(Depth)`.
//!
//! The message index (ids, topics, timestamps) and the small messages are read at open; the
//! images are fetched and decoded one at a time.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rusqlite::{Connection, OpenFlags};

use super::ros::{MAX_PAIR_SKEW_MS, distortion_from_name, extrinsics_of, intrinsics_from};
use crate::cloud::camera::{Extrinsics, Intrinsics};
use crate::frame::{ColorImage, FrameSource, RgbdFrame, SourceError, StreamInfo};

/// The first bytes of every SQLite 3 database.
pub const MAGIC: &[u8] = b"SQLite format 3\0";

/// A CDR (little- or big-endian) deserialiser over one message.
struct Cdr<'a> {
    b: &'a [u8],
    i: usize,
    le: bool,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Result<Self, String> {
        let head = b.get(..4).ok_or("message shorter than its CDR header")?;
        let le = match head[1] {
            0 => false,
            1 => true,
            k => return Err(format!("not a plain CDR message (encapsulation {k})")),
        };
        Ok(Self {
            b: &b[4..],
            i: 0,
            le,
        })
    }
    fn align(&mut self, n: usize) {
        self.i = self.i.div_ceil(n) * n;
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.i.checked_add(n).ok_or("length overflow")?;
        let s = self
            .b
            .get(self.i..end)
            .ok_or_else(|| format!("message cut short at byte {}", self.i + 4))?;
        self.i = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, String> {
        self.align(4);
        let b: [u8; 4] = self.take(4)?.try_into().expect("4 bytes");
        Ok(if self.le {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }
    fn f64(&mut self) -> Result<f64, String> {
        self.align(8);
        let b: [u8; 8] = self.take(8)?.try_into().expect("8 bytes");
        Ok(if self.le {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }
    fn bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn string(&mut self) -> Result<String, String> {
        let s = self.bytes()?;
        let s = s.strip_suffix(&[0]).unwrap_or(s);
        Ok(String::from_utf8_lossy(s).into_owned())
    }
    /// `std_msgs/Header` (stamp, frame_id): returns the frame id.
    fn header(&mut self) -> Result<String, String> {
        self.u32()?;
        self.u32()?;
        self.string()
    }
}

/// What teabud reads of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Image { depth: bool, compressed: bool },
    Metadata { depth: bool },
    CameraInfo { depth: bool },
    ModelName { depth: bool },
    DepthUnits,
    TfStatic,
}

fn classify(topic: &str) -> Option<Kind> {
    let parts: Vec<&str> = topic.trim_start_matches('/').split('/').collect();
    if topic == "/tf_static" {
        return Some(Kind::TfStatic);
    }
    if parts.len() < 3 || !parts[0].starts_with("device_") || !parts[1].starts_with("sensor_") {
        return None;
    }
    if parts[2..] == ["option", "Depth_Units", "value"]
        || parts[2..] == ["option", "Depth Units", "value"]
    {
        return Some(Kind::DepthUnits);
    }
    let depth = if parts[2].starts_with("Depth_") {
        true
    } else if parts[2].starts_with("Color_") {
        false
    } else {
        return None;
    };
    match &parts[3..] {
        ["image", "data"] => Some(Kind::Image {
            depth,
            compressed: false,
        }),
        ["image", "data", "compressedDepth" | "compressed"] => Some(Kind::Image {
            depth,
            compressed: true,
        }),
        ["image", "metadata"] => Some(Kind::Metadata { depth }),
        ["image", "camera_info"] => Some(Kind::CameraInfo { depth }),
        ["camera_info"] => Some(Kind::ModelName { depth }),
        _ => None,
    }
}

/// `key=value;key=value` of librealsense's String messages.
fn key_values(s: &str) -> HashMap<&str, &str> {
    s.split(';')
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.trim(), v.trim()))
        .collect()
}

fn string_msg(data: &[u8]) -> Result<String, String> {
    Cdr::new(data)?.string()
}

/// Size, K and D of a CameraInfo.
struct CameraInfoMsg {
    width: u32,
    height: u32,
    k: Vec<f64>,
    d: Vec<f64>,
}

fn camera_info(data: &[u8]) -> Result<CameraInfoMsg, String> {
    let mut m = Cdr::new(data)?;
    m.header()?;
    let (height, width) = (m.u32()?, m.u32()?);
    let _model = m.string()?;
    let nd = m.u32()? as usize;
    if nd > 64 {
        return Err(format!("D has {nd} coefficients"));
    }
    let d = (0..nd).map(|_| m.f64()).collect::<Result<Vec<_>, _>>()?;
    let k = (0..9).map(|_| m.f64()).collect::<Result<Vec<_>, _>>()?;
    Ok(CameraInfoMsg {
        width,
        height,
        k,
        d,
    })
}

fn tf_static(data: &[u8]) -> Result<Vec<(String, Isometry3<f64>)>, String> {
    let mut m = Cdr::new(data)?;
    let n = m.u32()? as usize;
    if n > 1024 {
        return Err(format!("{n} transforms"));
    }
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        m.header()?;
        let child = m.string()?;
        let t: Vec<f64> = (0..3).map(|_| m.f64()).collect::<Result<_, _>>()?;
        let q: Vec<f64> = (0..4).map(|_| m.f64()).collect::<Result<_, _>>()?;
        let q = Quaternion::new(q[3], q[0], q[1], q[2]);
        if q.norm().is_nan() || q.norm() <= 0.5 {
            return Err("rotation quaternion is not a rotation".into());
        }
        out.push((
            child,
            Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_quaternion(q),
            ),
        ));
    }
    Ok(out)
}

/// Decodes an image message: `(width, height, pixels)` with depth as u16 and colour as RGB.
enum Pixels {
    Depth(u32, u32, Vec<u16>),
    Color(ColorImage),
}

fn decode_image(data: &[u8], depth: bool, compressed: bool) -> Result<Pixels, String> {
    let mut m = Cdr::new(data)?;
    m.header()?;
    if compressed {
        let format = m.string()?;
        let body = m.bytes()?;
        if !format.contains("png") {
            return Err(format!(
                "compressed image format `{format}` is not supported (PNG only)"
            ));
        }
        // compressedDepth puts a 12-byte header (format, two quantisation floats) first.
        let png_at = body
            .windows(8)
            .position(|w| w == b"\x89PNG\r\n\x1a\n")
            .ok_or("no PNG in the message")?;
        let png = crate::source::image::decode_png(std::io::Cursor::new(&body[png_at..]))
            .map_err(|e| format!("PNG: {e}"))?;
        let (color, bits) = (png.color, png.bits);
        return if depth {
            let d = png
                .into_depth()
                .ok_or_else(|| format!("depth PNG is {color:?} {bits:?}, not 16-bit grey"))?;
            Ok(Pixels::Depth(d.width, d.height, d.data))
        } else {
            let (width, height, rgb) = png
                .into_rgb()
                .ok_or_else(|| format!("colour PNG is {color:?} {bits:?}, not 8-bit RGB"))?;
            Ok(Pixels::Color(ColorImage { width, height, rgb }))
        };
    }
    let (height, width) = (m.u32()?, m.u32()?);
    let encoding = m.string()?;
    let big = m.take(1)?[0] != 0;
    let step = m.u32()? as usize;
    let px = m.bytes()?;
    let (w, h) = (width as usize, height as usize);
    let bpp = match encoding.as_str() {
        "16UC1" | "mono16" if depth => 2,
        "rgb8" | "bgr8" if !depth => 3,
        "rgba8" | "bgra8" if !depth => 4,
        e => return Err(format!("image encoding `{e}` is not supported")),
    };
    let fits = w.checked_mul(bpp).is_some_and(|row| step >= row)
        && step.checked_mul(h).is_some_and(|n| px.len() >= n);
    if !fits {
        return Err(format!(
            "{encoding} image {width}x{height} with step {step} has only {} bytes",
            px.len()
        ));
    }
    let rows = (0..h).flat_map(|r| &px[r * step..r * step + w * bpp]);
    if depth {
        let bytes: Vec<u8> = rows.copied().collect();
        let d = bytes
            .chunks_exact(2)
            .map(|b| {
                if big {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                }
            })
            .collect();
        return Ok(Pixels::Depth(width, height, d));
    }
    let bytes: Vec<u8> = rows.copied().collect();
    let bgr = encoding.starts_with("bgr");
    let rgb = bytes
        .chunks_exact(bpp)
        .flat_map(|p| {
            if bgr {
                [p[2], p[1], p[0]]
            } else {
                [p[0], p[1], p[2]]
            }
        })
        .collect();
    Ok(Pixels::Color(ColorImage { width, height, rgb }))
}

/// An image message: its row, and the device timestamp from the metadata after it.
#[derive(Debug, Clone, Copy)]
struct ImageRow {
    id: i64,
    compressed: bool,
    timestamp_ms: f64,
}

/// Frames of a rosbag2 sqlite recording made by librealsense.
pub struct Db3Source {
    path: PathBuf,
    db: Connection,
    info: StreamInfo,
    depth_rows: Vec<ImageRow>,
    color_rows: Vec<ImageRow>,
    next: usize,
    color_cache: Option<(i64, Arc<ColorImage>)>,
    failed: bool,
}

impl Db3Source {
    /// Opens a `.db3` file, or a rosbag2 directory holding one.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, SourceError> {
        let path = path.as_ref().to_path_buf();
        let db_err = |e: rusqlite::Error, what: &str| SourceError::Database {
            path: path.clone(),
            message: format!("{what}: {e}"),
        };
        let db = Connection::open_with_flags(
            &path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| db_err(e, "cannot open the database"))?;
        let topics = read_topics(&db, &db_err)?;
        let Scan {
            mut depth_rows,
            mut color_rows,
            model,
            k_d,
            scale,
            tf,
        } = scan_messages(&db, &topics, &path, &db_err)?;
        let missing = |message: String| SourceError::Missing {
            path: path.clone(),
            message,
        };
        let intr = |i: usize| -> Result<Option<Intrinsics>, SourceError> {
            let Some(CameraInfoMsg {
                width,
                height,
                k,
                d,
            }) = &k_d[i]
            else {
                return Ok(None);
            };
            let name = model[i].as_deref().unwrap_or("None");
            if distortion_from_name(name).is_none() {
                return Err(missing(format!(
                    "distortion model `{name}` is not supported"
                )));
            }
            intrinsics_from(*width, *height, name, k, d)
                .map(Some)
                .map_err(missing)
        };
        let depth = intr(0)?.ok_or_else(|| {
            missing("no depth camera_info (not a librealsense recording?)".into())
        })?;
        let color = intr(1)?;
        let depth_to_color = match (tf.get("Depth"), tf.get("Color")) {
            (Some(d), Some(c)) => extrinsics_of(&(c.inverse() * d)),
            _ => Extrinsics::IDENTITY,
        };
        for r in depth_rows.iter_mut().chain(color_rows.iter_mut()) {
            if r.timestamp_ms.is_nan() {
                r.timestamp_ms = 0.0;
            }
        }
        let info = StreamInfo {
            kind: "db3",
            depth,
            color,
            depth_scale: scale.unwrap_or(0.001),
            depth_to_color,
            aligned: false,
        };
        Ok(Self {
            path,
            db,
            info,
            depth_rows,
            color_rows,
            next: 0,
            color_cache: None,
            failed: false,
        })
    }

    fn fetch(&self, row: ImageRow, depth: bool) -> Result<Pixels, SourceError> {
        let data: Vec<u8> = self
            .db
            .query_row("SELECT data FROM messages WHERE id = ?1", [row.id], |r| {
                r.get(0)
            })
            .map_err(|e| SourceError::Database {
                path: self.path.clone(),
                message: format!("message row {}: {e}", row.id),
            })?;
        decode_image(&data, depth, row.compressed).map_err(|e| SourceError::Database {
            path: self.path.clone(),
            message: format!("message row {}: {e}", row.id),
        })
    }

    fn frame(&mut self, row: ImageRow) -> Result<RgbdFrame, SourceError> {
        let Pixels::Depth(w, h, depth) = self.fetch(row, true)? else {
            unreachable!("depth rows decode to depth")
        };
        let ts = row.timestamp_ms;
        let nearest = self
            .color_rows
            .iter()
            .copied()
            .min_by(|a, b| {
                (a.timestamp_ms - ts)
                    .abs()
                    .total_cmp(&(b.timestamp_ms - ts).abs())
            })
            .filter(|c| (c.timestamp_ms - ts).abs() <= MAX_PAIR_SKEW_MS);
        let color = match nearest {
            None => None,
            Some(c) => match &self.color_cache {
                Some((id, img)) if *id == c.id => Some((c.timestamp_ms, img.clone())),
                _ => {
                    let Pixels::Color(img) = self.fetch(c, false)? else {
                        unreachable!("colour rows decode to colour")
                    };
                    let img = Arc::new(img);
                    self.color_cache = Some((c.id, img.clone()));
                    Some((c.timestamp_ms, img))
                }
            },
        };
        let mut depth_intrinsics = self.info.depth;
        (depth_intrinsics.width, depth_intrinsics.height) = (w, h);
        let seq = self.next as u64 - 1;
        Ok(RgbdFrame {
            seq,
            depth_timestamp_ms: ts,
            color_timestamp_ms: color.as_ref().map(|(t, _)| *t),
            color: color.map(|(_, c)| c),
            depth,
            depth_scale: self.info.depth_scale,
            depth_intrinsics,
            color_intrinsics: self.info.color.unwrap_or(self.info.depth),
            depth_to_color: self.info.depth_to_color,
            aligned: false,
            up: None,
        })
    }
}

impl FrameSource for Db3Source {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        if self.failed {
            return None;
        }
        let row = *self.depth_rows.get(self.next)?;
        self.next += 1;
        let f = self.frame(row);
        self.failed = f.is_err();
        Some(f)
    }
}

/// The rosbag2 topics this reader uses, by their id.
fn read_topics(
    db: &Connection,
    db_err: &dyn Fn(rusqlite::Error, &str) -> SourceError,
) -> Result<HashMap<i64, Kind>, SourceError> {
    let mut topics: HashMap<i64, Kind> = HashMap::new();
    {
        let mut st = db
            .prepare("SELECT id, name FROM topics")
            .map_err(|e| db_err(e, "no rosbag2 topics table"))?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)))
            .map_err(|e| db_err(e, "reading topics"))?;
        for row in rows {
            let (id, name) = row.map_err(|e| db_err(e, "reading topics"))?;
            if let Some(k) = classify(&name) {
                topics.insert(id, k);
            }
        }
    }
    Ok(topics)
}

/// What one pass over the messages table finds: the image rows with their timestamps, and
/// the streams' camera info, distortion models, depth unit and static transforms.
#[derive(Default)]
struct Scan {
    depth_rows: Vec<ImageRow>,
    color_rows: Vec<ImageRow>,
    model: [Option<String>; 2],
    k_d: [Option<CameraInfoMsg>; 2],
    scale: Option<f32>,
    tf: HashMap<String, Isometry3<f64>>,
}

/// Reads every message of the used topics once, in time order (images by row id only:
/// their data is read when the frame is).
fn scan_messages(
    db: &Connection,
    topics: &HashMap<i64, Kind>,
    path: &Path,
    db_err: &dyn Fn(rusqlite::Error, &str) -> SourceError,
) -> Result<Scan, SourceError> {
    let corrupt = |id: i64, e: String| SourceError::Database {
        path: path.to_path_buf(),
        message: format!("message row {id}: {e}"),
    };
    let mut scan = Scan::default();
    let Scan {
        depth_rows,
        color_rows,
        model,
        k_d,
        scale,
        tf,
    } = &mut scan;
    let mut st = db
        .prepare("SELECT id, topic_id, CASE WHEN length(data) < 65536 THEN data END FROM messages ORDER BY timestamp, id")
        .map_err(|e| db_err(e, "no rosbag2 messages table"))?;
    let rows = st
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, Option<Vec<u8>>>(2)?,
            ))
        })
        .map_err(|e| db_err(e, "reading messages"))?;
    for row in rows {
        let (id, topic, data) = row.map_err(|e| db_err(e, "reading messages"))?;
        let Some(&kind) = topics.get(&topic) else {
            continue;
        };
        let small = || {
            data.as_deref()
                .ok_or_else(|| corrupt(id, "unexpectedly large message".into()))
        };
        let s = |d: bool| usize::from(!d);
        match kind {
            Kind::Image { depth, compressed } => {
                let r = ImageRow {
                    id,
                    compressed,
                    timestamp_ms: f64::NAN,
                };
                if depth {
                    depth_rows.push(r)
                } else {
                    color_rows.push(r)
                }
            }
            Kind::Metadata { depth } => {
                let text = string_msg(small()?).map_err(|e| corrupt(id, e))?;
                let ts = key_values(&text)
                    .get("timestamp")
                    .and_then(|v| v.parse::<f64>().ok());
                let rows = if depth {
                    &mut *depth_rows
                } else {
                    &mut *color_rows
                };
                if let (Some(last), Some(ts)) = (rows.last_mut(), ts)
                    && last.timestamp_ms.is_nan()
                {
                    last.timestamp_ms = ts;
                }
            }
            Kind::CameraInfo { depth } => {
                if k_d[s(depth)].is_none() {
                    k_d[s(depth)] = Some(camera_info(small()?).map_err(|e| corrupt(id, e))?);
                }
            }
            Kind::ModelName { depth } => {
                let text = string_msg(small()?).map_err(|e| corrupt(id, e))?;
                if let Some(m) = key_values(&text).get("model") {
                    model[s(depth)] = Some(m.to_string());
                }
            }
            Kind::DepthUnits => {
                let text = string_msg(small()?).map_err(|e| corrupt(id, e))?;
                let v: f32 = text
                    .trim()
                    .parse()
                    .map_err(|_| corrupt(id, format!("depth unit `{text}`")))?;
                if !(v.is_finite() && v > 0.0) {
                    return Err(corrupt(
                        id,
                        format!("depth unit {v} is not a positive number"),
                    ));
                }
                *scale = Some(v);
            }
            Kind::TfStatic => {
                for (child, iso) in tf_static(small()?).map_err(|e| corrupt(id, e))? {
                    tf.insert(child, iso);
                }
            }
        }
    }
    drop(st);
    Ok(scan)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn librealsense_ros2_topics_are_recognised() {
        assert_eq!(
            classify("/device_0/sensor_0/Depth_0/image/data/compressedDepth"),
            Some(Kind::Image {
                depth: true,
                compressed: true
            })
        );
        assert_eq!(
            classify("/device_0/sensor_1/Color_0/image/metadata"),
            Some(Kind::Metadata { depth: false })
        );
        assert_eq!(
            classify("/device_0/sensor_1/Color_0/camera_info"),
            Some(Kind::ModelName { depth: false })
        );
        assert_eq!(
            classify("/device_0/sensor_0/option/Depth_Units/value"),
            Some(Kind::DepthUnits)
        );
        assert_eq!(classify("/tf_static"), Some(Kind::TfStatic));
        assert_eq!(classify("/device_0/sensor_0/option/Gain/value"), None);
        assert_eq!(key_values("a=1;timestamp=1000.5;")["timestamp"], "1000.5");
    }

    #[test]
    fn cdr_strings_align_and_damage_is_an_error() {
        // Encapsulation (CDR_LE), then u32 length 3, "ab\0", pad, u32 7.
        let msg = [0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0, 0, 7, 0, 0, 0];
        let mut c = Cdr::new(&msg).unwrap();
        assert_eq!(c.string().unwrap(), "ab");
        assert_eq!(c.u32().unwrap(), 7);
        assert!(c.u32().is_err());
        assert!(Cdr::new(&[0, 1]).is_err());
        assert!(string_msg(&[0, 1, 0, 0, 255, 255, 255, 255]).is_err());
    }
}
