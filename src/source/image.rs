//! PNG files of the frame formats: 16-bit depth (raw depth units, as librealsense and
//! the directory recording format store it) and 8-bit RGB pictures; JPEG photos read for
//! the detector ([`read_rgb_image`]).

use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// A PNG that cannot be read or written, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The file cannot be opened or created.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a PNG, truncated, or corrupt.
    #[error("{path}: not a readable PNG: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// What the decoder says.
        message: String,
    },
    /// Not a JPEG, truncated, corrupt, or not 8-bit colour / greyscale.
    #[error("{path}: not a readable JPEG: {message}")]
    Jpeg {
        /// The file.
        path: PathBuf,
        /// What the decoder says.
        message: String,
    },
    /// A PNG, but not 16-bit greyscale.
    #[error("{path}: a depth image must be 16-bit greyscale, this one is {color:?} {bits:?}")]
    NotDepth {
        /// The file.
        path: PathBuf,
        /// Its colour type.
        color: png::ColorType,
        /// Its bit depth.
        bits: png::BitDepth,
    },
    /// Encoding failed.
    #[error("{path}: cannot write PNG: {message}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// What the encoder says.
        message: String,
    },
}

/// A 16-bit depth image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DepthImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Row-major raw depth units, 0 where invalid.
    pub data: Vec<u16>,
}

/// A decoded PNG: its size, colour type, bit depth and packed samples (16-bit samples
/// big-endian, as PNG stores them).
pub struct DecodedPng {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Colour type.
    pub color: png::ColorType,
    /// Bit depth.
    pub bits: png::BitDepth,
    /// The samples.
    pub bytes: Vec<u8>,
}

/// The most bytes one decoded image may take (256 MiB: an 8K 16-bit RGB frame fits).
pub const MAX_IMAGE_BYTES: usize = 256 << 20;

/// Decodes a PNG from any reader (a file, or the bytes of a recorded message).
pub fn decode_png(input: impl std::io::Read + std::io::Seek) -> Result<DecodedPng, String> {
    let mut reader = png::Decoder::new(std::io::BufReader::new(input))
        .read_info()
        .map_err(|e| e.to_string())?;
    let (color, bits) = reader.output_color_type();
    let size = reader.output_buffer_size().ok_or("image too large")?;
    // The header's size is checked before allocating: a corrupt or hostile header claiming
    // 10 000 x 2^31 pixels must be an error, not an allocation failure.
    if size > MAX_IMAGE_BYTES {
        let i = reader.info();
        return Err(format!(
            "header claims {} x {} pixels ({size} bytes), more than the {MAX_IMAGE_BYTES} bytes an image may take",
            i.width, i.height
        ));
    }
    let mut bytes = vec![0; size];
    let info = reader.next_frame(&mut bytes).map_err(|e| e.to_string())?;
    bytes.truncate(info.buffer_size());
    Ok(DecodedPng {
        width: info.width,
        height: info.height,
        color,
        bits,
        bytes,
    })
}

impl DecodedPng {
    /// 16-bit greyscale as depth units, if it is that.
    pub fn into_depth(self) -> Option<DepthImage> {
        (self.color == png::ColorType::Grayscale && self.bits == png::BitDepth::Sixteen).then(
            || DepthImage {
                width: self.width,
                height: self.height,
                data: self
                    .bytes
                    .chunks_exact(2)
                    .map(|b| u16::from_be_bytes([b[0], b[1]]))
                    .collect(),
            },
        )
    }

    /// 8-bit RGB (alpha dropped), if it is RGB or RGBA.
    pub fn into_rgb(self) -> Option<(u32, u32, Vec<u8>)> {
        match (self.color, self.bits) {
            (png::ColorType::Rgb, png::BitDepth::Eight) => {
                Some((self.width, self.height, self.bytes))
            }
            (png::ColorType::Rgba, png::BitDepth::Eight) => Some((
                self.width,
                self.height,
                self.bytes
                    .chunks_exact(4)
                    .flat_map(|p| [p[0], p[1], p[2]])
                    .collect(),
            )),
            _ => None,
        }
    }
}

fn read_png(path: &Path) -> Result<DecodedPng, ImageError> {
    let file = std::fs::File::open(path).map_err(|source| ImageError::Io {
        path: path.into(),
        source,
    })?;
    decode_png(file).map_err(|message| ImageError::Decode {
        path: path.into(),
        message,
    })
}

/// Reads a 16-bit greyscale PNG.
pub fn read_depth_png(path: impl AsRef<Path>) -> Result<DepthImage, ImageError> {
    let path = path.as_ref();
    let png = read_png(path)?;
    let (color, bits) = (png.color, png.bits);
    png.into_depth().ok_or_else(|| ImageError::NotDepth {
        path: path.into(),
        color,
        bits,
    })
}

/// Reads an 8-bit RGB (or RGBA, alpha dropped) PNG.
pub fn read_rgb_png(path: impl AsRef<Path>) -> Result<(u32, u32, Vec<u8>), ImageError> {
    let path = path.as_ref();
    rgb_of_png(path, read_png(path)?)
}

/// The 8-bit RGB samples of a decoded PNG of `path`, or the error naming its format.
fn rgb_of_png(path: &Path, png: DecodedPng) -> Result<(u32, u32, Vec<u8>), ImageError> {
    let (color, bits) = (png.color, png.bits);
    png.into_rgb().ok_or_else(|| ImageError::Decode {
        path: path.into(),
        message: format!("a colour image must be 8-bit RGB, this one is {color:?} {bits:?}"),
    })
}

/// Reads an 8-bit colour picture, PNG (as [`read_rgb_png`]) or JPEG (baseline or
/// progressive; greyscale is expanded to RGB), told apart by the file's first bytes.
pub fn read_rgb_image(path: impl AsRef<Path>) -> Result<(u32, u32, Vec<u8>), ImageError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| ImageError::Io {
        path: path.into(),
        source,
    })?;
    if !bytes.starts_with(&[0xff, 0xd8]) {
        let png =
            decode_png(std::io::Cursor::new(&bytes)).map_err(|message| ImageError::Decode {
                path: path.into(),
                message,
            })?;
        return rgb_of_png(path, png);
    }
    let jpeg = |message: String| ImageError::Jpeg {
        path: path.into(),
        message,
    };
    let mut dec = jpeg_decoder::Decoder::new(&bytes[..]);
    dec.set_max_decoding_buffer_size(MAX_IMAGE_BYTES);
    let pixels = dec.decode().map_err(|e| jpeg(e.to_string()))?;
    let info = dec.info().ok_or_else(|| jpeg("no image header".into()))?;
    let rgb = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => pixels,
        jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&l| [l, l, l]).collect(),
        other => {
            return Err(jpeg(format!(
                "{other:?} pixels (8-bit RGB or greyscale only)"
            )));
        }
    };
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    if rgb.len() != w as usize * h as usize * 3 {
        return Err(jpeg(format!("{} bytes for {w} x {h} pixels", rgb.len())));
    }
    Ok((w, h, rgb))
}

/// The picture of a depth frame: [`colorize_depth`] over the 2nd to 98th percentile of its
/// valid depth, so near and far outliers do not wash it out.
pub fn depth_preview(depth: &[u16]) -> Vec<[u8; 3]> {
    let mut valid: Vec<u16> = depth.iter().copied().filter(|&d| d > 0).collect();
    valid.sort_unstable();
    let at = |q: f64| {
        valid
            .get(((valid.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(0)
    };
    colorize_depth(depth, at(0.02), at(0.98))
}

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    bits: png::BitDepth,
    bytes: &[u8],
) -> Result<(), ImageError> {
    let file = std::fs::File::create(path).map_err(|source| ImageError::Io {
        path: path.into(),
        source,
    })?;
    let encode = |e: png::EncodingError| ImageError::Encode {
        path: path.into(),
        message: e.to_string(),
    };
    let mut enc = png::Encoder::new(BufWriter::new(file), width, height);
    enc.set_color(color);
    enc.set_depth(bits);
    let mut w = enc.write_header().map_err(encode)?;
    w.write_image_data(bytes).map_err(encode)?;
    w.finish().map_err(encode)
}

/// Writes a 16-bit greyscale PNG (`data.len()` must be `width * height`).
pub fn write_depth_png(path: impl AsRef<Path>, image: &DepthImage) -> Result<(), ImageError> {
    let bytes: Vec<u8> = image.data.iter().flat_map(|d| d.to_be_bytes()).collect();
    write_png(
        path.as_ref(),
        image.width,
        image.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
    )
}

/// Writes an 8-bit RGB PNG (`rgb.len()` must be `width * height`).
pub fn write_rgb_png(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    rgb: &[[u8; 3]],
) -> Result<(), ImageError> {
    write_rgb_bytes_png(path, width, height, rgb.as_flattened())
}

/// Writes an 8-bit RGB PNG from packed bytes (`3 * width * height`).
pub fn write_rgb_bytes_png(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    rgb: &[u8],
) -> Result<(), ImageError> {
    write_png(
        path.as_ref(),
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        rgb,
    )
}

/// A depth colour map for pictures: near red through yellow and green to far blue, black
/// where there is no depth; `near`..`far` in raw units.
pub fn colorize_depth(depth: &[u16], near: u16, far: u16) -> Vec<[u8; 3]> {
    let span = f32::from(far.saturating_sub(near).max(1));
    depth
        .iter()
        .map(|&d| {
            if d == 0 {
                return [0, 0, 0];
            }
            let t = (f32::from(d.saturating_sub(near)) / span).clamp(0.0, 1.0);
            // Piecewise-linear hue ramp: red -> yellow -> green -> cyan -> blue.
            let seg = t * 4.0;
            let f = seg.fract();
            let (r, g, b) = match seg as u32 {
                0 => (1.0, f, 0.0),
                1 => (1.0 - f, 1.0, 0.0),
                2 => (0.0, 1.0, f),
                3 => (0.0, 1.0 - f, 1.0),
                _ => (0.0, 0.0, 1.0),
            };
            [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_pictures_read_as_png_or_jpeg_and_bad_jpegs_are_named() {
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
        for name in ["two_blocks_16x8.jpg", "two_blocks_grey_16x8.jpg"] {
            let (w, h, rgb) = read_rgb_image(fixtures.join(name)).unwrap();
            assert_eq!((w, h, rgb.len()), (16, 8, 16 * 8 * 3), "{name}");
            // Left block red (200, 40, 40), right block blue, in JPEG's tolerance; the grey
            // file is their luma on every channel.
            let px = |x: usize, y: usize| &rgb[(y * 16 + x) * 3..][..3];
            let grey = name.contains("grey");
            let (left, right) = if grey {
                ([88; 3], [57; 3])
            } else {
                ([200, 40, 40], [40, 40, 200])
            };
            for y in 0..8 {
                for (x, want) in [(1, left), (14, right)] {
                    let got = px(x, y);
                    assert!(
                        got.iter().zip(want).all(|(&g, w)| g.abs_diff(w) <= 6),
                        "{name} ({x}, {y}): {got:?} against {want:?}"
                    );
                }
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("c.png");
        write_rgb_png(&png, 2, 1, &[[1, 2, 3], [4, 5, 6]]).unwrap();
        assert_eq!(
            read_rgb_image(&png).unwrap(),
            (2, 1, vec![1, 2, 3, 4, 5, 6])
        );
        let bytes = std::fs::read(fixtures.join("two_blocks_16x8.jpg")).unwrap();
        let cut = dir.path().join("cut.jpg");
        std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
        let e = read_rgb_image(&cut).unwrap_err().to_string();
        assert!(e.contains("cut.jpg") && e.contains("JPEG"), "{e}");
        let e = read_rgb_image(dir.path().join("none.jpg"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.jpg"), "{e}");
    }

    /// CRC-32 (ISO-HDLC, as PNG chunks use).
    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    (c >> 1) ^ 0xEDB8_8320
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    /// A PNG whose header claims 10 000 x (2^31 - 1) pixels (valid CRC): an error naming
    /// the size, before anything that size is allocated.
    #[test]
    fn a_png_header_claiming_a_huge_image_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("huge.depth.png");
        let img = DepthImage {
            width: 1,
            height: 1,
            data: vec![7],
        };
        write_depth_png(&path, &img).unwrap();
        let mut b = std::fs::read(&path).unwrap();
        assert_eq!(&b[12..16], b"IHDR");
        b[16..20].copy_from_slice(&10_000u32.to_be_bytes());
        b[20..24].copy_from_slice(&(i32::MAX as u32).to_be_bytes());
        let crc = crc32(&b[12..29]);
        b[29..33].copy_from_slice(&crc.to_be_bytes());
        std::fs::write(&path, &b).unwrap();
        let e = read_depth_png(&path).unwrap_err().to_string();
        assert!(
            e.contains("huge.depth.png") && e.contains("10000 x 2147483647"),
            "{e}"
        );
    }

    #[test]
    fn depth_round_trip_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let img = DepthImage {
            width: 3,
            height: 2,
            data: vec![0, 1, 300, 65535, 1000, 7],
        };
        let path = dir.path().join("d.png");
        write_depth_png(&path, &img).unwrap();
        assert_eq!(read_depth_png(&path).unwrap(), img);
        let rgb = dir.path().join("c.png");
        write_rgb_png(&rgb, 1, 1, &[[1, 2, 3]]).unwrap();
        let e = read_depth_png(&rgb).unwrap_err().to_string();
        assert!(e.contains("c.png") && e.contains("16-bit"), "{e}");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_depth_png(&path).unwrap_err().to_string();
        assert!(e.contains("d.png"), "{e}");
        assert!(
            read_depth_png(dir.path().join("none.png"))
                .unwrap_err()
                .to_string()
                .contains("none.png")
        );
    }
}
