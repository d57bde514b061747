//! YOLOv5's letterbox: the image scaled to fit the network input keeping its aspect ratio,
//! centred, the rest padded with grey 114; RGB, channels first, values / 255. And the way
//! back, from network-input pixels to image pixels (ultralytics' `scale_boxes`).

/// The padding grey.
pub const PAD: u8 = 114;

/// How an image maps into the network input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Image size, pixels.
    pub image: [u32; 2],
    /// Network input size (width, height), pixels.
    pub input: [u32; 2],
    /// Scale from image to input.
    pub gain: f32,
    /// Size of the scaled image inside the input.
    pub scaled: [u32; 2],
    /// Left and top padding, pixels.
    pub pad: [u32; 2],
}

impl Letterbox {
    /// The letterbox of an image of `image` size into an input of `input` size (YOLOv5's
    /// `letterbox(auto=False, scaleup=True)`: ratio `min(in_h / h, in_w / w)`, the scaled size
    /// and the padding rounded as Python rounds, half to even).
    pub fn new(image: [u32; 2], input: [u32; 2]) -> Self {
        let (w, h) = (image[0] as f64, image[1] as f64);
        let r = (f64::from(input[1]) / h).min(f64::from(input[0]) / w);
        let scaled = [
            (w * r).round_ties_even() as u32,
            (h * r).round_ties_even() as u32,
        ];
        let dw = (f64::from(input[0]) - f64::from(scaled[0])) / 2.0;
        let dh = (f64::from(input[1]) - f64::from(scaled[1])) / 2.0;
        let pad = [
            (dw - 0.1).round_ties_even().max(0.0) as u32,
            (dh - 0.1).round_ties_even().max(0.0) as u32,
        ];
        Self {
            image,
            input,
            gain: r as f32,
            scaled,
            pad,
        }
    }

    /// Fills `out` (resized to 3 x height x width) with the network input from packed RGB8
    /// `rgb` of the image size: bilinear resampling with pixel centres at half-integers (as
    /// OpenCV's `INTER_LINEAR`), padding 114, / 255, channels first.
    pub fn fill(&self, rgb: &[u8], out: &mut Vec<f32>) {
        let [iw, ih] = self.input.map(|v| v as usize);
        let [sw, sh] = self.scaled.map(|v| v as usize);
        let [pl, pt] = self.pad.map(|v| v as usize);
        let [w, h] = self.image.map(|v| v as usize);
        let plane = iw * ih;
        out.clear();
        out.resize(3 * plane, f32::from(PAD) / 255.0);
        let (fx, fy) = (w as f32 / sw.max(1) as f32, h as f32 / sh.max(1) as f32);
        for y in 0..sh.min(ih - pt) {
            let sy = ((y as f32 + 0.5) * fy - 0.5).max(0.0);
            let y0 = (sy as usize).min(h - 1);
            let y1 = (y0 + 1).min(h - 1);
            let ty = sy - y0 as f32;
            for x in 0..sw.min(iw - pl) {
                let sx = ((x as f32 + 0.5) * fx - 0.5).max(0.0);
                let x0 = (sx as usize).min(w - 1);
                let x1 = (x0 + 1).min(w - 1);
                let tx = sx - x0 as f32;
                let o = (y + pt) * iw + x + pl;
                for c in 0..3 {
                    let p = |xx: usize, yy: usize| f32::from(rgb[(yy * w + xx) * 3 + c]);
                    let top = p(x0, y0) * (1.0 - tx) + p(x1, y0) * tx;
                    let bottom = p(x0, y1) * (1.0 - tx) + p(x1, y1) * tx;
                    out[c * plane + o] = (top * (1.0 - ty) + bottom * ty) / 255.0;
                }
            }
        }
    }

    /// A box in input pixels mapped to image pixels and clipped to the image.
    pub fn to_image(&self, b: [f32; 4]) -> [f32; 4] {
        let [pl, pt] = self.pad.map(|v| v as f32);
        let [w, h] = self.image.map(|v| v as f32);
        [
            ((b[0] - pl) / self.gain).clamp(0.0, w),
            ((b[1] - pt) / self.gain).clamp(0.0, h),
            ((b[2] - pl) / self.gain).clamp(0.0, w),
            ((b[3] - pt) / self.gain).clamp(0.0, h),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yolov5_geometry() {
        // 640 x 480 into 640 x 640: no scaling, 80 px of grey above and below.
        let l = Letterbox::new([640, 480], [640, 640]);
        assert_eq!((l.gain, l.scaled, l.pad), (1.0, [640, 480], [0, 80]));
        // 1280 x 720 into 320 x 320: scale 0.25, 320 x 180, 70 px above.
        let l = Letterbox::new([1280, 720], [320, 320]);
        assert_eq!((l.gain, l.scaled, l.pad), (0.25, [320, 180], [0, 70]));
        assert_eq!(
            l.to_image([10.0, 80.0, 30.0, 100.0]),
            [40.0, 40.0, 120.0, 120.0]
        );
        assert_eq!(
            l.to_image([-5.0, 0.0, 400.0, 400.0]),
            [0.0, 0.0, 1280.0, 720.0]
        );
    }

    #[test]
    fn fill_pads_grey_and_keeps_a_flat_image_flat() {
        let l = Letterbox::new([8, 4], [8, 8]);
        let rgb: Vec<u8> = (0..8 * 4).flat_map(|_| [255u8, 0, 51]).collect();
        let mut t = Vec::new();
        l.fill(&rgb, &mut t);
        assert_eq!(t.len(), 3 * 64);
        let pad = f32::from(PAD) / 255.0;
        // Rows 0-1 and 6-7 are padding; 2-5 the image; channel order R, G, B.
        assert_eq!(t[0], pad);
        assert_eq!(t[2 * 8 + 3], 1.0);
        assert_eq!(t[64 + 2 * 8 + 3], 0.0);
        assert!((t[128 + 5 * 8 + 7] - 0.2).abs() < 1e-6);
        assert_eq!(t[128 + 6 * 8], pad);
    }
}
