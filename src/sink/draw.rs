//! Drawing on RGB pictures: boxes, lines and a bud's pose axes projected by the camera.

use crate::cloud::camera::Intrinsics;
use crate::pose::Pose;

/// An RGB picture being drawn on.
pub struct Canvas {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// The pixels, row-major.
    pub rgb: Vec<[u8; 3]>,
}

impl Canvas {
    /// A canvas from packed RGB bytes.
    pub fn from_bytes(width: u32, height: u32, bytes: &[u8]) -> Self {
        let rgb = bytes.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        Self {
            width: width as usize,
            height: height as usize,
            rgb,
        }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.rgb[y as usize * self.width + x as usize] = c;
        }
    }

    /// A line, `thick` pixels wide.
    pub fn line(&mut self, a: [f32; 2], b: [f32; 2], c: [u8; 3], thick: i64) {
        let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 4096);
        for k in 0..=n {
            let t = k as f32 / n as f32;
            let (x, y) = (
                (a[0] + (b[0] - a[0]) * t) as i64,
                (a[1] + (b[1] - a[1]) * t) as i64,
            );
            for dy in 0..thick {
                for dx in 0..thick {
                    self.put(x + dx, y + dy, c);
                }
            }
        }
    }

    /// A rectangle outline `[x1, y1, x2, y2]`.
    pub fn rect(&mut self, b: [f32; 4], c: [u8; 3]) {
        let (x1, y1, x2, y2) = (b[0], b[1], b[2] - 1.0, b[3] - 1.0);
        self.line([x1, y1], [x2, y1], c, 1);
        self.line([x2, y1], [x2, y2], c, 1);
        self.line([x2, y2], [x1, y2], c, 1);
        self.line([x1, y2], [x1, y1], c, 1);
    }

    /// A text label (8x8 glyphs of `font8x8`, ASCII) on a filled background, its top-left
    /// corner at `(x, y)`; moved inside the picture when it would leave it. For box captions:
    /// put it just above the box (`y = y1 - 10`), it drops inside when the box is at the top.
    pub fn label(&mut self, x: f32, y: f32, text: &str, fg: [u8; 3], bg: [u8; 3]) {
        let glyphs: Vec<[u8; 8]> = text
            .chars()
            .map(|c| {
                font8x8::legacy::BASIC_LEGACY[if c.is_ascii() {
                    c as usize
                } else {
                    b'?' as usize
                }]
            })
            .collect();
        let (w, h) = (glyphs.len() as i64 * 8 + 2, 10i64);
        let x0 = (x as i64).clamp(0, (self.width as i64 - w).max(0));
        let y0 = if y < 0.0 {
            (y + 10.0 + h as f32) as i64
        } else {
            y as i64
        }
        .clamp(0, (self.height as i64 - h).max(0));
        for dy in 0..h {
            for dx in 0..w {
                self.put(x0 + dx, y0 + dy, bg);
            }
        }
        for (k, g) in glyphs.iter().enumerate() {
            for (row, bits) in g.iter().enumerate() {
                for col in 0..8 {
                    // font8x8: bit 0 is the leftmost pixel.
                    if bits >> col & 1 == 1 {
                        self.put(x0 + 1 + k as i64 * 8 + col, y0 + 1 + row as i64, fg);
                    }
                }
            }
        }
    }

    /// The pose's X (red), Y (green) and Z (blue, the growth direction) axes, `len` metres
    /// long, projected by `camera`.
    pub fn axes(&mut self, pose: &Pose, camera: &Intrinsics, len: f64) {
        let o = pose.origin;
        let project =
            |p: nalgebra::Vector3<f64>| camera.project(&[p.x as f32, p.y as f32, p.z as f32]);
        let m = pose.rotation.matrix();
        for (axis, colour) in [(0, [255, 40, 40]), (1, [40, 230, 40]), (2, [60, 120, 255])] {
            let tip = o + m.column(axis) * len;
            if o.z > 0.01 && tip.z > 0.01 {
                self.line(project(o), project(tip), colour, 2);
            }
        }
    }

    /// Places `other` (same height) to the right of this canvas.
    pub fn beside(&self, other: &Canvas) -> Canvas {
        let width = self.width + other.width;
        let height = self.height.max(other.height);
        let mut rgb = vec![[0u8; 3]; width * height];
        for y in 0..height {
            for x in 0..width {
                let p = if x < self.width {
                    self.rgb.get(y * self.width + x)
                } else {
                    other.rgb.get(y * other.width + x - self.width)
                };
                rgb[y * width + x] = p.copied().unwrap_or([0; 3]);
            }
        }
        Canvas { width, height, rgb }
    }

    /// Half the size in each direction (2 x 2 pixel means): small pictures for docs.
    pub fn half(&self) -> Canvas {
        let (width, height) = (self.width / 2, self.height / 2);
        let mut rgb = vec![[0u8; 3]; width * height];
        for y in 0..height {
            for x in 0..width {
                let px = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .map(|(dx, dy)| self.rgb[(2 * y + dy) * self.width + 2 * x + dx]);
                rgb[y * width + x] =
                    [0, 1, 2].map(|c| (px.iter().map(|p| u32::from(p[c])).sum::<u32>() / 4) as u8);
            }
        }
        Canvas { width, height, rgb }
    }

    /// Places `other` (same width) below this canvas.
    pub fn above(mut self, other: &Canvas) -> Canvas {
        self.rgb.extend_from_slice(&other.rgb);
        self.height += other.height;
        self
    }
}
