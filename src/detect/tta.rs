//! Mirror test-time augmentation: the network also sees its input mirrored left to right,
//! and the two views' boxes are fused.
//!
//! A bud the network finds in both views keeps the score-weighted mean of the two boxes and
//! the mean of the two scores; a bud found in one view only keeps its box at half its score
//! (weighted box fusion's rule for a box one of two models missed). A false positive seldom
//! repeats in the mirror, so it loses half its score, while a true bud's box is averaged over
//! two looks. Measured in `models/yolov5n-cbg-sim.md` ("Mirror TTA").
//!
//! The mirror is taken of the network input, not of the image: the letterbox's padding is
//! then mirrored exactly, and a box maps back with `x -> width - x` in input pixels.
//!
//! Pure: raw outputs in, boxes in letterbox pixels out; buffers reused across frames.

use super::decode::{DecodeParams, Decoder, Detection, Detections, Layout, OutputShape, iou, nms};

/// IoU above which a box of one view and a box of the other are the same bud (weighted box
/// fusion's default).
pub const FUSE_IOU: f32 = 0.55;

/// Writes the `[1, 3, H, W]` tensor `input` (`size` = W, H) mirrored left to right into `out`.
pub fn mirror_input(input: &[f32], size: [u32; 2], out: &mut Vec<f32>) {
    let w = size[0] as usize;
    out.clear();
    out.extend_from_slice(input);
    if w == 0 {
        return;
    }
    for row in out.chunks_exact_mut(w) {
        row.reverse();
    }
}

/// Maps the box centres of a raw output made from a mirrored input of `width` input pixels
/// back to the unmirrored input (widths and heights are unchanged by a mirror).
pub fn unmirror_output(output: &mut [f32], shape: &OutputShape, width: u32) {
    let w = width as f32;
    match shape.layout {
        Layout::Yolov5 => {
            for row in output.chunks_exact_mut(shape.classes + 5) {
                row[0] = w - row[0];
            }
        }
        // Channels first: the first row is every box's cx.
        Layout::Yolov8 => {
            for cx in output.iter_mut().take(shape.boxes) {
                *cx = w - *cx;
            }
        }
    }
}

/// Fuses two views' raw outputs into boxes, with its buffers.
#[derive(Debug, Default, Clone)]
pub struct Fuser {
    own: Detections,
    mirrored: Detections,
    taken: Vec<bool>,
    fused: Vec<Detection>,
    suppressed: Vec<bool>,
}

impl Fuser {
    /// A fuser with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Decodes both views (`mirrored` already mapped back by [`unmirror_output`]) at half the
    /// confidence threshold, fuses them and keeps the fused boxes above the threshold, with
    /// the class-aware NMS of [`Decoder::decode`] ([`nms`]), into `out` (cleared first).
    pub fn fuse(
        &mut self,
        decoder: &mut Decoder,
        own: &[f32],
        mirrored: &[f32],
        shape: &OutputShape,
        params: &DecodeParams,
        out: &mut Detections,
    ) {
        // Half the threshold: a box seen in one view only keeps half its score.
        let loose = DecodeParams {
            confidence: params.confidence * 0.5,
            ..*params
        };
        decoder.decode(own, shape, &loose, &mut self.own);
        decoder.decode(mirrored, shape, &loose, &mut self.mirrored);
        fuse_views(&self.own, &self.mirrored, &mut self.taken, &mut self.fused);
        self.fused.retain(|d| d.score > params.confidence);
        // Highest first; ties keep the own view's order (a stable sort).
        self.fused.sort_by(|a, b| b.score.total_cmp(&a.score));
        nms(&self.fused, &mut self.suppressed, params, out);
    }
}

/// Pairs each box of `own` (best first) with the unpaired box of `mirrored` of its class
/// that overlaps it most, above [`FUSE_IOU`]: a pair becomes one box (score-weighted mean,
/// mean score), an unpaired box of either view keeps half its score. Into `fused` (cleared).
fn fuse_views(
    own: &[Detection],
    mirrored: &[Detection],
    taken: &mut Vec<bool>,
    fused: &mut Vec<Detection>,
) {
    taken.clear();
    taken.resize(mirrored.len(), false);
    fused.clear();
    for a in own {
        let mut best: Option<(usize, f32)> = None;
        for (j, b) in mirrored.iter().enumerate() {
            if taken[j] || b.class_id != a.class_id {
                continue;
            }
            let v = iou(&a.bbox, &b.bbox);
            if v > FUSE_IOU && best.is_none_or(|(_, bv)| v > bv) {
                best = Some((j, v));
            }
        }
        fused.push(match best {
            Some((j, _)) => {
                taken[j] = true;
                let b = &mirrored[j];
                let w = a.score + b.score;
                Detection {
                    class_id: a.class_id,
                    score: 0.5 * w,
                    bbox: std::array::from_fn(|k| (a.bbox[k] * a.score + b.bbox[k] * b.score) / w),
                }
            }
            None => Detection {
                score: 0.5 * a.score,
                ..*a
            },
        });
    }
    for (b, &t) in mirrored.iter().zip(taken.iter()) {
        if !t {
            fused.push(Detection {
                score: 0.5 * b.score,
                ..*b
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(score: f32, bbox: [f32; 4]) -> Detection {
        Detection {
            class_id: 0,
            score,
            bbox,
        }
    }

    #[test]
    fn mirroring_the_input_twice_gives_it_back_and_flips_each_row() {
        let input: Vec<f32> = (0..2 * 3 * 3).map(|v| v as f32).collect();
        let mut once = Vec::new();
        mirror_input(&input, [3, 2], &mut once);
        assert_eq!(&once[..6], &[2.0, 1.0, 0.0, 5.0, 4.0, 3.0]);
        let mut twice = Vec::new();
        mirror_input(&once, [3, 2], &mut twice);
        assert_eq!(twice, input);
    }

    #[test]
    fn unmirroring_moves_only_the_centre_in_both_layouts() {
        // YOLOv5 rows: cx cy w h obj c0.
        let mut v5 = [
            10.0, 20.0, 4.0, 6.0, 0.9, 0.8, 300.0, 5.0, 2.0, 2.0, 0.5, 0.5,
        ];
        let shape = OutputShape {
            layout: Layout::Yolov5,
            boxes: 2,
            classes: 1,
        };
        unmirror_output(&mut v5, &shape, 352);
        assert_eq!(
            v5,
            [
                342.0, 20.0, 4.0, 6.0, 0.9, 0.8, 52.0, 5.0, 2.0, 2.0, 0.5, 0.5
            ]
        );
        // YOLOv8 channels first: cx of both boxes, then cy, w, h, c0.
        let mut v8 = [10.0, 300.0, 20.0, 5.0, 4.0, 2.0, 6.0, 2.0, 0.8, 0.5];
        let shape = OutputShape {
            layout: Layout::Yolov8,
            boxes: 2,
            classes: 1,
        };
        unmirror_output(&mut v8, &shape, 352);
        assert_eq!(v8, [342.0, 52.0, 20.0, 5.0, 4.0, 2.0, 6.0, 2.0, 0.8, 0.5]);
    }

    #[test]
    fn a_pair_is_averaged_by_score_and_a_lone_box_keeps_half_its_score() {
        let own = [
            det(0.6, [10.0, 10.0, 30.0, 30.0]),
            det(0.5, [100.0, 100.0, 120.0, 120.0]),
        ];
        let mirrored = [
            det(0.2, [14.0, 10.0, 34.0, 34.0]), // IoU 0.63 with the first: its pair
            det(0.7, [200.0, 10.0, 220.0, 30.0]),
        ];
        let (mut taken, mut fused) = (Vec::new(), Vec::new());
        fuse_views(&own, &mirrored, &mut taken, &mut fused);
        assert_eq!(fused.len(), 3);
        assert!((fused[0].score - 0.4).abs() < 1e-6);
        let want = [11.0, 10.0, 31.0, 31.0]; // 0.75 of the own box, 0.25 of the mirrored
        for (got, want) in fused[0].bbox.iter().zip(want) {
            assert!((got - want).abs() < 1e-5, "{:?}", fused[0].bbox);
        }
        assert_eq!(fused[1], det(0.25, own[1].bbox));
        assert_eq!(fused[2], det(0.35, mirrored[1].bbox));
    }

    #[test]
    fn boxes_of_other_classes_or_too_little_overlap_are_not_paired() {
        let own = [det(0.6, [0.0, 0.0, 20.0, 20.0])];
        let other_class = [Detection {
            class_id: 1,
            ..own[0]
        }];
        let apart = [det(0.6, [10.0, 0.0, 30.0, 20.0])]; // IoU 1/3
        let (mut taken, mut fused) = (Vec::new(), Vec::new());
        for m in [&other_class[..], &apart[..]] {
            fuse_views(&own, m, &mut taken, &mut fused);
            assert_eq!(fused.len(), 2);
            assert!(fused.iter().all(|d| (d.score - 0.3).abs() < 1e-6));
        }
    }

    #[test]
    fn fusing_keeps_what_both_views_see_and_drops_a_weak_lone_box() {
        // YOLOv5 rows: cx cy w h obj c0 (score = obj * c0).
        let own = [
            50.0, 50.0, 20.0, 20.0, 0.9, 0.9, // 0.81, also in the mirror
            150.0, 50.0, 20.0, 20.0, 0.6, 0.5, // 0.30, alone: 0.15 after fusion, dropped
            250.0, 50.0, 20.0, 20.0, 0.9, 1.0, // 0.90, alone: 0.45, kept
        ];
        let mirrored = [52.0, 50.0, 20.0, 20.0, 0.8, 1.0];
        let shape = OutputShape {
            layout: Layout::Yolov5,
            boxes: 3,
            classes: 1,
        };
        let params = DecodeParams::default();
        let mut out = Detections::new();
        let mut fuser = Fuser::new();
        let mut decoder = Decoder::new();
        // Both views decode with the same shape: pad the mirror with a row under the threshold.
        let mut m = mirrored.to_vec();
        m.extend_from_slice(&[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
        fuser.fuse(&mut decoder, &own, &m, &shape, &params, &mut out);
        let scores: Vec<f32> = out.iter().map(|d| d.score).collect();
        assert_eq!(out.len(), 2, "{scores:?}");
        assert!((out[0].score - 0.805).abs() < 1e-5);
        assert!((out[1].score - 0.45).abs() < 1e-6);
        assert!(out[0].bbox[0] > 40.0 && out[0].bbox[0] < 42.0);
    }
}
