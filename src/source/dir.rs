//! The plain directory recording format (documented in `docs/recordings.md`):
//!
//! ```text
//! camera.json          both streams' intrinsics, depth scale, extrinsics, aligned flag
//! frames.jsonl         one line per frame: seq, file names, timestamps
//! 000000.depth.png     16-bit depth in the camera's depth units
//! 000000.color.png     8-bit RGB (absent for a frame without colour)
//! ```

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::camera_file::CameraFile;
use super::image::{
    DepthImage, read_depth_png, read_rgb_png, write_depth_png, write_rgb_bytes_png,
};
use crate::frame::{ColorImage, FrameSource, RgbdFrame, SourceError, StreamInfo};

/// One line of `frames.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameLine {
    /// Frame number.
    pub seq: u64,
    /// Depth PNG, relative to the directory.
    pub depth: String,
    /// Colour PNG, relative to the directory, if the frame has colour.
    pub color: Option<String>,
    /// Depth timestamp, ms.
    pub depth_timestamp_ms: f64,
    /// Colour timestamp, ms.
    pub color_timestamp_ms: Option<f64>,
    /// World-up in the camera frame at capture (unit vector; the arm's pose or an IMU), if
    /// known: the pose's stem prior for this frame, in place of the config's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<[f64; 3]>,
}

/// Frames of a directory recording.
pub struct DirSource {
    dir: PathBuf,
    camera: CameraFile,
    info: StreamInfo,
    lines: Vec<FrameLine>,
    next: usize,
    /// The last colour image read, shared by frames that name the same file.
    last_color: Option<(String, Arc<ColorImage>)>,
}

impl DirSource {
    /// Opens a directory recording (reads `camera.json` and `frames.jsonl`).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, SourceError> {
        let dir = dir.as_ref().to_path_buf();
        let camera =
            CameraFile::load(dir.join("camera.json")).map_err(|e| SourceError::Missing {
                path: dir.join("camera.json"),
                message: e.to_string(),
            })?;
        let index = dir.join("frames.jsonl");
        let file = std::fs::File::open(&index).map_err(|source| SourceError::Io {
            path: index.clone(),
            source,
        })?;
        let mut lines = Vec::new();
        let mut offset = 0u64;
        for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
            let line = line.map_err(|source| SourceError::Io {
                path: index.clone(),
                source,
            })?;
            let here = offset;
            offset += line.len() as u64 + 1;
            if line.trim().is_empty() {
                continue;
            }
            let parsed: FrameLine =
                serde_json::from_str(&line).map_err(|e| SourceError::Corrupt {
                    path: index.clone(),
                    offset: here,
                    message: format!("line {}: {e}", n + 1),
                })?;
            if let Some(up) = parsed.up {
                let norm = up.iter().map(|v| v * v).sum::<f64>().sqrt();
                // A NaN fails the range check too.
                if !(0.99..=1.01).contains(&norm) {
                    return Err(SourceError::Corrupt {
                        path: index.clone(),
                        offset: here,
                        message: format!(
                            "line {}: field `up` must be a unit vector, got {up:?}",
                            n + 1
                        ),
                    });
                }
            }
            lines.push(parsed);
        }
        let info = StreamInfo {
            kind: "dir",
            depth: camera.depth,
            color: Some(camera.color),
            depth_scale: camera.depth_scale,
            depth_to_color: camera.depth_to_color,
            aligned: camera.aligned,
        };
        Ok(Self {
            dir,
            camera,
            info,
            lines,
            next: 0,
            last_color: None,
        })
    }

    /// Number of frames listed.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// True when no frame is listed.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    fn read(&mut self, line: &FrameLine) -> Result<RgbdFrame, SourceError> {
        let image = |e: super::image::ImageError| SourceError::Missing {
            path: self.dir.clone(),
            message: e.to_string(),
        };
        let depth = read_depth_png(self.dir.join(&line.depth)).map_err(image)?;
        if (depth.width, depth.height) != (self.camera.depth.width, self.camera.depth.height) {
            return Err(SourceError::Missing {
                path: self.dir.join(&line.depth),
                message: format!(
                    "{}x{} pixels, camera.json says depth is {}x{}",
                    depth.width, depth.height, self.camera.depth.width, self.camera.depth.height
                ),
            });
        }
        let color = match &line.color {
            None => None,
            Some(name) => match &self.last_color {
                Some((last, c)) if last == name => Some(c.clone()),
                _ => {
                    let (width, height, rgb) = read_rgb_png(self.dir.join(name)).map_err(image)?;
                    let c = Arc::new(ColorImage { width, height, rgb });
                    self.last_color = Some((name.clone(), c.clone()));
                    Some(c)
                }
            },
        };
        Ok(RgbdFrame {
            seq: line.seq,
            depth_timestamp_ms: line.depth_timestamp_ms,
            color_timestamp_ms: line.color_timestamp_ms,
            color,
            depth: depth.data,
            depth_scale: self.camera.depth_scale,
            depth_intrinsics: self.camera.depth,
            color_intrinsics: self.camera.color,
            depth_to_color: self.camera.depth_to_color,
            aligned: self.camera.aligned,
            up: line.up,
        })
    }
}

impl FrameSource for DirSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        let line = self.lines.get(self.next)?.clone();
        self.next += 1;
        Some(self.read(&line))
    }
}

/// Writes frames in the directory format.
pub struct DirWriter {
    dir: PathBuf,
    index: std::io::BufWriter<std::fs::File>,
    /// The last colour image written and its file (frames sharing it point to one file).
    last_color: Option<(Arc<ColorImage>, String)>,
}

impl DirWriter {
    /// Creates `dir` (and parents) and writes `camera.json`.
    pub fn create(dir: impl AsRef<Path>, camera: &CameraFile) -> Result<Self, SourceError> {
        let dir = dir.as_ref().to_path_buf();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| SourceError::Io { path, source }
        };
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let cam = dir.join("camera.json");
        let text = serde_json::to_string_pretty(camera).expect("camera serialises");
        std::fs::write(&cam, text).map_err(io(&cam))?;
        let index = dir.join("frames.jsonl");
        let file = std::fs::File::create(&index).map_err(io(&index))?;
        Ok(Self {
            dir,
            index: std::io::BufWriter::new(file),
            last_color: None,
        })
    }

    /// Writes one frame (its colour once, when consecutive frames share it).
    pub fn write(&mut self, frame: &RgbdFrame) -> Result<(), SourceError> {
        let depth_name = format!("{:06}.depth.png", frame.seq);
        let image = |e: super::image::ImageError| SourceError::Missing {
            path: self.dir.clone(),
            message: e.to_string(),
        };
        let depth = DepthImage {
            width: frame.depth_intrinsics.width,
            height: frame.depth_intrinsics.height,
            data: frame.depth.clone(),
        };
        write_depth_png(self.dir.join(&depth_name), &depth).map_err(image)?;
        let color_name = match &frame.color {
            None => None,
            Some(c) => match &self.last_color {
                Some((last, name)) if Arc::ptr_eq(last, c) => Some(name.clone()),
                _ => {
                    let name = format!("{:06}.color.png", frame.seq);
                    write_rgb_bytes_png(self.dir.join(&name), c.width, c.height, &c.rgb)
                        .map_err(image)?;
                    self.last_color = Some((c.clone(), name.clone()));
                    Some(name)
                }
            },
        };
        let line = FrameLine {
            seq: frame.seq,
            depth: depth_name,
            color: color_name,
            depth_timestamp_ms: frame.depth_timestamp_ms,
            color_timestamp_ms: frame.color_timestamp_ms,
            up: frame.up,
        };
        let index = self.dir.join("frames.jsonl");
        writeln!(
            self.index,
            "{}",
            serde_json::to_string(&line).expect("line serialises")
        )
        .map_err(|source| SourceError::Io {
            path: index.clone(),
            source,
        })
    }

    /// Flushes `frames.jsonl`.
    pub fn finish(mut self) -> Result<(), SourceError> {
        let index = self.dir.join("frames.jsonl");
        self.index.flush().map_err(|source| SourceError::Io {
            path: index,
            source,
        })
    }
}
