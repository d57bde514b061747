//! PLY read and write.
//!
//! Reads ASCII, binary little-endian and binary big-endian files; `x`, `y`, `z` of the
//! `vertex` element may be any scalar type (float and double in practice). Every other vertex
//! property (colours, normals, texture coordinates) and every other element (faces, edges)
//! is skipped, so files written by Open3D and exported by realsense-viewer load. Writes
//! binary little-endian (default) or ASCII with float x/y/z and optional RGB colours.
//!
//! Errors name what is wrong and where (header line, vertex index, byte offset); the file
//! helpers add the path.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::{Point, PointCloud};

/// Why a PLY file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file was read but its content is not a valid PLY point cloud.
    #[error("{path}: {message}")]
    Format {
        /// The file (empty when parsing bytes that came from elsewhere).
        path: PathBuf,
        /// What is wrong, and where.
        message: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn read(self, b: &[u8], enc: Encoding) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().unwrap();
                (if enc == Encoding::BinaryBe {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f64
            }};
        }
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar {
        name: String,
        ty: Scalar,
    },
    List {
        name: String,
        count: Scalar,
        item: Scalar,
    },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// Reads a PLY file into a cloud (the `vertex` element's x, y, z).
pub fn read(path: impl AsRef<Path>) -> Result<PointCloud, PlyError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io {
        path: path.into(),
        source,
    })?;
    parse(&bytes).map_err(|message| PlyError::Format {
        path: path.into(),
        message,
    })
}

/// Parses PLY bytes; the error is a message saying what is wrong and where.
pub fn parse(bytes: &[u8]) -> Result<PointCloud, String> {
    let (encoding, elements, body_start) = parse_header(bytes)?;
    let mut points = Vec::new();
    let body = &bytes[body_start..];
    match encoding {
        Encoding::Ascii => read_ascii(body, &elements, &mut points)?,
        _ => read_binary(body, body_start, encoding, &elements, &mut points)?,
    }
    Ok(PointCloud::new(points))
}

fn parse_header(bytes: &[u8]) -> Result<(Encoding, Vec<Element>, usize), String> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut next_line = |pos: &mut usize| -> Option<String> {
        if *pos >= bytes.len() {
            return None;
        }
        let rest = &bytes[*pos..];
        let end = rest.iter().position(|&c| c == b'\n').unwrap_or(rest.len());
        *pos += (end + 1).min(rest.len());
        line_no += 1;
        Some(
            String::from_utf8_lossy(&rest[..end])
                .trim_end_matches('\r')
                .to_string(),
        )
    };
    match next_line(&mut pos) {
        Some(l) if l.trim() == "ply" => {}
        _ => return Err("not a PLY file: the first line is not `ply`".into()),
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut n = 1usize;
    loop {
        let Some(line) = next_line(&mut pos) else {
            return Err("header ends before `end_header`".into());
        };
        n += 1;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _version] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLe,
                    "binary_big_endian" => Encoding::BinaryBe,
                    other => return Err(format!("header line {n}: unknown format `{other}`")),
                })
            }
            ["element", name, count] => {
                let count = count.parse().map_err(|_| {
                    format!("header line {n}: element `{name}` has a bad count `{count}`")
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            ["property", "list", c, i, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| format!("header line {n}: property before any element"))?;
                let count = Scalar::parse(c)
                    .ok_or_else(|| format!("header line {n}: unknown type `{c}`"))?;
                let item = Scalar::parse(i)
                    .ok_or_else(|| format!("header line {n}: unknown type `{i}`"))?;
                el.props.push(Property::List {
                    name: name.to_string(),
                    count,
                    item,
                });
            }
            ["property", ty, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| format!("header line {n}: property before any element"))?;
                let ty = Scalar::parse(ty)
                    .ok_or_else(|| format!("header line {n}: unknown type `{ty}`"))?;
                el.props.push(Property::Scalar {
                    name: name.to_string(),
                    ty,
                });
            }
            ["end_header"] => break,
            _ => return Err(format!("header line {n}: cannot parse `{line}`")),
        }
    }
    let encoding = encoding.ok_or("header has no `format` line")?;
    let vertex = elements
        .iter()
        .find(|e| e.name == "vertex")
        .ok_or("header declares no `vertex` element")?;
    for axis in ["x", "y", "z"] {
        let found = vertex
            .props
            .iter()
            .any(|p| matches!(p, Property::Scalar { name, .. } if name == axis));
        if !found {
            return Err(format!(
                "the vertex element has no scalar property `{axis}`"
            ));
        }
    }
    Ok((encoding, elements, pos))
}

fn xyz_slots(el: &Element) -> [usize; 3] {
    let find = |axis: &str| {
        el.props
            .iter()
            .position(|p| matches!(p, Property::Scalar { name, .. } if name == axis))
            .unwrap_or(0)
    };
    [find("x"), find("y"), find("z")]
}

/// The shortest ASCII vertex line, `0 0 0\n`.
const MIN_ASCII_VERTEX_BYTES: usize = 6;

fn read_ascii(body: &[u8], elements: &[Element], points: &mut Vec<Point>) -> Result<(), String> {
    let text = std::str::from_utf8(body).map_err(|e| format!("ASCII body is not text: {e}"))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    for el in elements {
        let slots = xyz_slots(el);
        let is_vertex = el.name == "vertex";
        if is_vertex {
            // A vertex line holds at least "x y z\n": the count a header claims is capped by
            // what the body can hold before anything is reserved.
            points.reserve(el.count.min(body.len() / MIN_ASCII_VERTEX_BYTES + 1));
        }
        for i in 0..el.count {
            let line = lines.next().ok_or_else(|| {
                format!(
                    "truncated: the file ends at {} {i} of {}",
                    el.name, el.count
                )
            })?;
            if !is_vertex {
                continue;
            }
            let mut vals = [0.0f64; 3];
            let mut words = line.split_whitespace();
            for (pi, prop) in el.props.iter().enumerate() {
                match prop {
                    Property::Scalar { name, .. } => {
                        let w = words.next().ok_or_else(|| {
                            format!("vertex {i}: too few values (missing `{name}`)")
                        })?;
                        if let Some(a) = slots.iter().position(|&s| s == pi) {
                            vals[a] = w.parse().map_err(|_| {
                                format!("vertex {i}: `{name}` is not a number: `{w}`")
                            })?;
                        }
                    }
                    Property::List { name, .. } => {
                        let c: usize = words
                            .next()
                            .and_then(|w| w.parse().ok())
                            .ok_or_else(|| format!("vertex {i}: bad list count for `{name}`"))?;
                        for _ in 0..c {
                            words.next();
                        }
                    }
                }
            }
            points.push([vals[0] as f32, vals[1] as f32, vals[2] as f32]);
        }
    }
    Ok(())
}

fn read_binary(
    body: &[u8],
    body_offset: usize,
    enc: Encoding,
    elements: &[Element],
    points: &mut Vec<Point>,
) -> Result<(), String> {
    let mut pos = 0usize;
    let truncated = |el: &Element, i: usize, pos: usize| {
        format!(
            "truncated: the file ends in {} {i} of {} (byte offset {})",
            el.name,
            el.count,
            body_offset + pos
        )
    };
    for el in elements {
        let slots = xyz_slots(el);
        let is_vertex = el.name == "vertex";
        let fixed: Option<usize> = el
            .props
            .iter()
            .map(|p| match p {
                Property::Scalar { ty, .. } => Some(ty.size()),
                Property::List { .. } => None,
            })
            .sum();
        if !is_vertex {
            if let Some(stride) = fixed {
                let need = stride
                    .checked_mul(el.count)
                    .ok_or("element size overflows")?;
                if body.len() - pos < need {
                    return Err(truncated(el, (body.len() - pos) / stride.max(1), pos));
                }
                pos += need;
                continue;
            }
        } else {
            // Guard the reservation against a header that lies about the count.
            let min_stride = fixed.unwrap_or(1).max(1);
            points.reserve(el.count.min((body.len() - pos) / min_stride + 1));
        }
        for i in 0..el.count {
            let mut vals = [0.0f64; 3];
            for (pi, prop) in el.props.iter().enumerate() {
                match prop {
                    Property::Scalar { ty, .. } => {
                        let s = ty.size();
                        if body.len() - pos < s {
                            return Err(truncated(el, i, pos));
                        }
                        if is_vertex && let Some(a) = slots.iter().position(|&x| x == pi) {
                            vals[a] = ty.read(&body[pos..], enc);
                        }
                        pos += s;
                    }
                    Property::List { count, item, .. } => {
                        let cs = count.size();
                        if body.len() - pos < cs {
                            return Err(truncated(el, i, pos));
                        }
                        let c = count.read(&body[pos..], enc);
                        if !(0.0..=1e9).contains(&c) {
                            return Err(format!(
                                "{} {i}: bad list length {c} (byte offset {})",
                                el.name,
                                body_offset + pos
                            ));
                        }
                        pos += cs;
                        let need = c as usize * item.size();
                        if body.len() - pos < need {
                            return Err(truncated(el, i, pos));
                        }
                        pos += need;
                    }
                }
            }
            if is_vertex {
                points.push([vals[0] as f32, vals[1] as f32, vals[2] as f32]);
            }
        }
    }
    Ok(())
}

/// How to write a PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WriteFormat {
    /// Binary little-endian (compact, what Open3D writes by default).
    #[default]
    BinaryLe,
    /// ASCII (readable, larger).
    Ascii,
}

/// Serialises points (float x, y, z) with optional per-point RGB colours.
pub fn to_bytes(points: &[Point], colors: Option<&[[u8; 3]]>, format: WriteFormat) -> Vec<u8> {
    let mut out = Vec::with_capacity(64 + points.len() * 15);
    let fmt = match format {
        WriteFormat::BinaryLe => "binary_little_endian",
        WriteFormat::Ascii => "ascii",
    };
    let _ = write!(
        out,
        "ply\nformat {fmt} 1.0\ncomment written by teabud\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        points.len()
    );
    if colors.is_some() {
        out.extend_from_slice(b"property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    out.extend_from_slice(b"end_header\n");
    for (i, p) in points.iter().enumerate() {
        let c = colors.map(|c| c[i]);
        match format {
            WriteFormat::BinaryLe => {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                if let Some(c) = c {
                    out.extend_from_slice(&c);
                }
            }
            WriteFormat::Ascii => {
                let _ = write!(out, "{} {} {}", p[0], p[1], p[2]);
                if let Some(c) = c {
                    let _ = write!(out, " {} {} {}", c[0], c[1], c[2]);
                }
                out.push(b'\n');
            }
        }
    }
    out
}

/// Writes points to a PLY file.
pub fn write(
    path: impl AsRef<Path>,
    points: &[Point],
    colors: Option<&[[u8; 3]]>,
    format: WriteFormat,
) -> Result<(), PlyError> {
    let path = path.as_ref();
    std::fs::write(path, to_bytes(points, colors, format)).map_err(|source| PlyError::Io {
        path: path.into(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<Point> {
        vec![
            [0.001, -0.002, 0.3],
            [0.0105, 0.02, 0.35],
            [-0.5, 0.25, 1.0],
        ]
    }

    #[test]
    fn round_trip_both_formats() {
        for f in [WriteFormat::BinaryLe, WriteFormat::Ascii] {
            let b = to_bytes(&sample(), Some(&[[1, 2, 3], [4, 5, 6], [7, 8, 9]]), f);
            assert_eq!(parse(&b).unwrap().points, sample(), "{f:?}");
        }
    }

    #[test]
    fn open3d_style_doubles_normals_and_faces() {
        // What Open3D writes for a cloud with normals and colours, plus a face element.
        let mut b =
            b"ply\nformat binary_little_endian 1.0\ncomment Created by Open3D\nelement vertex 2\n\
property double x\nproperty double y\nproperty double z\nproperty double nx\nproperty double ny\n\
property double nz\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                .to_vec();
        for p in [[0.1f64, 0.2, 0.3], [0.4, 0.5, 0.6]] {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            for v in [0.0f64, 0.0, 1.0] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&[10, 20, 30]);
        }
        b.push(3);
        for i in [0i32, 1, 1] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        let c = parse(&b).unwrap();
        assert_eq!(c.points, vec![[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]);
    }

    #[test]
    fn realsense_viewer_style_faces_first_and_uv() {
        // librealsense's exporter writes float x y z, optional normals and uv, then faces.
        let text = "ply\nformat ascii 1.0\ncomment generated by librealsense\nelement vertex 2\n\
property float32 x\nproperty float32 y\nproperty float32 z\nproperty float32 u\nproperty float32 v\n\
element face 1\nproperty list uint8 int32 vertex_indices\nend_header\n\
0.1 0.2 0.3 0.5 0.5\n0.4 0.5 0.6 0.1 0.9\n3 0 1 1\n";
        let c = parse(text.as_bytes()).unwrap();
        assert_eq!(c.points, vec![[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]);
    }

    #[test]
    fn big_endian_and_element_before_vertex() {
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement camera 1\nproperty float k\n\
element vertex 1\nproperty float y\nproperty float x\nproperty float z\nend_header\n"
            .to_vec();
        for v in [9.0f32, 0.2, 0.1, 0.3] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        assert_eq!(parse(&b).unwrap().points, vec![[0.1, 0.2, 0.3]]);
    }

    #[test]
    fn malformed_files_say_what_is_wrong() {
        let cases: [(&[u8], &str); 6] = [
            (b"PK\x03\x04", "not a PLY"),
            (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty flaot x\nend_header\n", "unknown type `flaot`"),
            (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n", "no scalar property `z`"),
            (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n", "ends at vertex 1 of 2"),
            (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 two 3\n", "`y` is not a number"),
            (b"ply\nformat ascii 1.0\nelement vertex 1\n", "before `end_header`"),
        ];
        for (bytes, want) in cases {
            let e = parse(bytes).unwrap_err();
            assert!(e.contains(want), "{e:?} should contain {want:?}");
        }
        let mut b = to_bytes(&sample(), None, WriteFormat::BinaryLe);
        b.truncate(b.len() - 5);
        let e = parse(&b).unwrap_err();
        assert!(e.contains("ends in vertex 2 of 3 (byte offset"), "{e}");
    }

    /// A header that claims more vertices than memory holds is an error, not an abort.
    #[test]
    fn a_lying_vertex_count_is_refused_before_allocating() {
        for count in ["18446744073709551615", "1000000000000"] {
            for fmt in ["ascii", "binary_little_endian"] {
                let b = format!(
                    "ply\nformat {fmt} 1.0\nelement vertex {count}\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n"
                );
                let e = parse(b.as_bytes()).unwrap_err();
                assert!(e.contains(count), "{fmt} {count}: {e}");
            }
        }
    }

    #[test]
    fn file_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.ply");
        std::fs::write(&p, b"ply\nformat ascii 1.0\n").unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("bad.ply") && e.contains("end_header"), "{e}");
        let e = read(dir.path().join("missing.ply"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.ply"), "{e}");
    }
}
