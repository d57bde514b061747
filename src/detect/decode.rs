//! Decoding ultralytics YOLO outputs into boxes, with the semantics of ultralytics'
//! `non_max_suppression` (single label per box, class-aware NMS by offsetting each class's
//! boxes by `class * 7680`, torchvision's NMS: suppress when IoU > threshold).
//!
//! Two layouts, told apart by the output shape:
//! - **YOLOv5** `[1, N, 5 + nc]`: cx, cy, w, h, objectness, class scores; a box is a
//!   candidate when its objectness exceeds the threshold, and its score is
//!   `objectness * class score`;
//! - **YOLOv8 / YOLO11** `[1, 4 + nc, N]`: cx, cy, w, h, class scores (no objectness),
//!   channels first.
//!
//! Pure: a raw output slice in, boxes in letterbox pixels out; [`super::Letterbox`] maps them
//! back to the image.

use serde::Serialize;

use super::config::DetectConfig;
pub use super::config::MAX_DETECTIONS;

/// Most candidates entering NMS (ultralytics' `max_nms`).
pub const MAX_NMS: usize = 30_000;
/// The class offset of class-aware NMS (ultralytics' `max_wh`).
const MAX_WH: f32 = 7680.0;

/// The two output layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `[1, N, 5 + nc]` with objectness.
    Yolov5,
    /// `[1, 4 + nc, N]` without.
    Yolov8,
}

/// A model output that is neither layout.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "model output shape {shape:?} is neither YOLOv5 [1, N, 5+nc] nor YOLOv8 [1, 4+nc, N]{hint}"
)]
pub struct ShapeError {
    /// The shape found.
    pub shape: Vec<usize>,
    /// Why, when the shape is close.
    pub hint: String,
}

/// What the output shape says: layout, number of candidate boxes, number of classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct OutputShape {
    /// The layout.
    pub layout: Layout,
    /// Candidate boxes (anchors).
    pub boxes: usize,
    /// Classes.
    pub classes: usize,
}

impl OutputShape {
    /// Tells the layout from the shape. With `classes` known (from the model's names), the
    /// ambiguous case is settled by it; otherwise the boxes axis is the longer one (there are
    /// always more anchors than channels).
    pub fn from_shape(shape: &[usize], classes: Option<usize>) -> Result<Self, ShapeError> {
        let err = |hint: &str| ShapeError {
            shape: shape.to_vec(),
            hint: hint.to_string(),
        };
        let [1, a, b] = shape[..] else {
            return Err(err(" (expected a batch of 1 and 3 dimensions)"));
        };
        let v5 = (b >= 6).then_some(OutputShape {
            layout: Layout::Yolov5,
            boxes: a,
            classes: b - 5,
        });
        let v8 = (a >= 5).then_some(OutputShape {
            layout: Layout::Yolov8,
            boxes: b,
            classes: a - 4,
        });
        let candidates: Vec<OutputShape> = [v5, v8].into_iter().flatten().collect();
        if let Some(nc) = classes {
            return candidates
                .into_iter()
                .find(|c| c.classes == nc)
                .ok_or_else(|| err(&format!(" for {nc} classes")));
        }
        candidates
            .into_iter()
            .max_by_key(|c| c.boxes)
            .ok_or_else(|| err(""))
    }
}

/// One detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Detection {
    /// Class index.
    pub class_id: u32,
    /// Score (objectness * class score for YOLOv5, class score for YOLOv8).
    pub score: f32,
    /// `[x1, y1, x2, y2]`, pixels (letterbox pixels until mapped back).
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
}

/// The detections of one image, fixed capacity.
pub type Detections = heapless::Vec<Detection, MAX_DETECTIONS>;

/// Decoding settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecodeParams {
    /// Confidence threshold (ultralytics' `conf_thres`).
    pub confidence: f32,
    /// IoU threshold of NMS (ultralytics' `iou_thres`).
    pub iou: f32,
    /// Most detections kept (at most [`MAX_DETECTIONS`]).
    pub max_detections: usize,
    /// Mirror test-time augmentation ([`super::tta`]): the network also sees its input
    /// mirrored, and `confidence` applies to the fused score.
    pub mirror: bool,
}

impl Default for DecodeParams {
    /// The `[detect]` section's defaults.
    fn default() -> Self {
        DetectConfig::default().decode()
    }
}

impl DetectConfig {
    /// The decoder's settings.
    pub fn decode(&self) -> DecodeParams {
        DecodeParams {
            confidence: self.confidence,
            iou: self.iou,
            max_detections: self.max_detections,
            mirror: self.mirror,
        }
    }
}

/// The decoder, with its candidate buffer (reused across frames).
#[derive(Debug, Default, Clone)]
pub struct Decoder {
    candidates: Vec<Detection>,
    suppressed: Vec<bool>,
}

impl Decoder {
    /// A decoder with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Decodes `output` (row-major, of `shape`) into `out` (cleared first).
    pub fn decode(
        &mut self,
        output: &[f32],
        shape: &OutputShape,
        params: &DecodeParams,
        out: &mut Detections,
    ) {
        out.clear();
        self.candidates.clear();
        let (n, nc) = (shape.boxes, shape.classes);
        let layout = shape.layout;
        let at = |i: usize, c: usize| match layout {
            Layout::Yolov5 => output[i * (nc + 5) + c],
            Layout::Yolov8 => output[c * n + i],
        };
        let first_class = match shape.layout {
            Layout::Yolov5 => 5,
            Layout::Yolov8 => 4,
        };
        for i in 0..n {
            let objectness = if shape.layout == Layout::Yolov5 {
                let o = at(i, 4);
                // Candidates by objectness first, as ultralytics filters `xc` (NaN fails).
                if o.is_nan() || o <= params.confidence {
                    continue;
                }
                o
            } else {
                1.0
            };
            // The best class (the first on ties, as torch's max).
            let (mut class_id, mut best) = (0usize, f32::NEG_INFINITY);
            for c in 0..nc {
                let s = at(i, first_class + c) * objectness;
                if s > best {
                    (class_id, best) = (c, s);
                }
            }
            if best.is_nan() || best <= params.confidence {
                continue;
            }
            let (cx, cy, w, h) = (at(i, 0), at(i, 1), at(i, 2), at(i, 3));
            let bbox = [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0];
            if bbox.iter().all(|v| v.is_finite()) {
                self.candidates.push(Detection {
                    class_id: class_id as u32,
                    score: best,
                    bbox,
                });
            }
        }
        // Highest score first; ties keep the anchor order (a stable sort).
        self.candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
        self.candidates.truncate(MAX_NMS);
        nms(&self.candidates, &mut self.suppressed, params, out);
    }
}

/// Greedy class-aware NMS of `candidates` (best first) into `out` (cleared first), with
/// ultralytics' semantics: each class's boxes offset by the class, a box suppressed by a
/// kept one when their IoU exceeds `params.iou`, at most `params.max_detections` kept.
/// `suppressed` is a reused buffer.
pub fn nms(
    candidates: &[Detection],
    suppressed: &mut Vec<bool>,
    params: &DecodeParams,
    out: &mut Detections,
) {
    out.clear();
    suppressed.clear();
    suppressed.resize(candidates.len(), false);
    let keep = params.max_detections.min(MAX_DETECTIONS);
    for i in 0..candidates.len() {
        if out.len() == keep {
            break;
        }
        if suppressed[i] {
            continue;
        }
        let a = offset(&candidates[i]);
        let _ = out.push(candidates[i]);
        for j in i + 1..candidates.len() {
            if !suppressed[j] && iou(&a, &offset(&candidates[j])) > params.iou {
                suppressed[j] = true;
            }
        }
    }
}

/// The box moved by its class's offset, so boxes of different classes never overlap.
fn offset(d: &Detection) -> [f32; 4] {
    let o = d.class_id as f32 * MAX_WH;
    [d.bbox[0] + o, d.bbox[1] + o, d.bbox[2] + o, d.bbox[3] + o]
}

/// Intersection over union of two `[x1, y1, x2, y2]` boxes (torchvision's box_iou).
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let area = |r: &[f32; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    inter / (area(a) + area(b) - inter)
}

/// Class names as ultralytics' exporters write them into the ONNX metadata (`names`): a
/// Python dict literal, `{0: 'person', 1: 'bicycle'}`. Returns the names in index order, or
/// `None` when the text is not such a dict with indices 0..n.
pub fn parse_names(text: &str) -> Option<Vec<String>> {
    let body = text.trim().strip_prefix('{')?.strip_suffix('}')?;
    let mut names: Vec<(usize, String)> = Vec::new();
    let mut rest = body.trim();
    while !rest.is_empty() {
        let (key, after) = rest.split_once(':')?;
        let index: usize = key.trim().parse().ok()?;
        let after = after.trim_start();
        let quote = after.chars().next().filter(|c| *c == '\'' || *c == '"')?;
        let close = after[1..].find(quote)? + 1;
        names.push((index, after[1..close].to_string()));
        rest = after[close + 1..].trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    names.sort_by_key(|(i, _)| *i);
    names
        .iter()
        .enumerate()
        .all(|(k, (i, _))| k == *i)
        .then(|| names.into_iter().map(|(_, n)| n).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_told_apart_by_shape() {
        let v5 = OutputShape::from_shape(&[1, 25200, 85], None).unwrap();
        assert_eq!(
            (v5.layout, v5.boxes, v5.classes),
            (Layout::Yolov5, 25200, 80)
        );
        let v8 = OutputShape::from_shape(&[1, 84, 8400], None).unwrap();
        assert_eq!(
            (v8.layout, v8.boxes, v8.classes),
            (Layout::Yolov8, 8400, 80)
        );
        let one = OutputShape::from_shape(&[1, 5, 2100], Some(1)).unwrap();
        assert_eq!(one.layout, Layout::Yolov8);
        let one5 = OutputShape::from_shape(&[1, 6300, 6], Some(1)).unwrap();
        assert_eq!(one5.layout, Layout::Yolov5);
        assert!(OutputShape::from_shape(&[1, 100], None).is_err());
        assert!(OutputShape::from_shape(&[2, 84, 8400], None).is_err());
        let e = OutputShape::from_shape(&[1, 84, 8400], Some(3))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("[1, 84, 8400]") && e.contains("3 classes"),
            "{e}"
        );
    }

    /// Builds a YOLOv8 output from rows (cx, cy, w, h, scores..).
    fn v8(rows: &[Vec<f32>]) -> (Vec<f32>, OutputShape) {
        let (n, ch) = (rows.len(), rows[0].len());
        let mut out = vec![0.0; n * ch];
        for (i, r) in rows.iter().enumerate() {
            for (c, v) in r.iter().enumerate() {
                out[c * n + i] = *v;
            }
        }
        (
            out,
            OutputShape {
                layout: Layout::Yolov8,
                boxes: n,
                classes: ch - 4,
            },
        )
    }

    #[test]
    fn nms_is_per_class_and_keeps_the_best() {
        let (out, shape) = v8(&[
            vec![50.0, 50.0, 20.0, 20.0, 0.9, 0.1],
            vec![52.0, 50.0, 20.0, 20.0, 0.8, 0.1], // overlaps the first, same class: gone
            vec![51.0, 50.0, 20.0, 20.0, 0.1, 0.7], // overlaps, other class: kept
            vec![150.0, 50.0, 20.0, 20.0, 0.3, 0.0], // apart: kept
            vec![250.0, 50.0, 20.0, 20.0, 0.2, 0.1], // under the threshold: gone
        ]);
        let mut d = Decoder::new();
        let mut dets = Detections::new();
        let params = DecodeParams {
            confidence: 0.25,
            ..DecodeParams::default()
        };
        d.decode(&out, &shape, &params, &mut dets);
        let got: Vec<(u32, f32)> = dets.iter().map(|x| (x.class_id, x.score)).collect();
        assert_eq!(got, [(0, 0.9), (1, 0.7), (0, 0.3)]);
        assert_eq!(dets[0].bbox, [40.0, 40.0, 60.0, 60.0]);
        let few = DecodeParams {
            max_detections: 2,
            ..params
        };
        d.decode(&out, &shape, &few, &mut dets);
        assert_eq!(dets.len(), 2);
    }

    #[test]
    fn yolov5_scores_are_objectness_times_class() {
        // Rows: cx cy w h obj c0 c1.
        let out = [
            10.0, 10.0, 4.0, 4.0, 0.9, 0.2, 0.5, //
            30.0, 30.0, 4.0, 4.0, 0.2, 1.0, 0.0, // objectness under 0.25: not a candidate
            50.0, 50.0, 4.0, 4.0, 0.5, 0.4, 0.3, // 0.5 * 0.4 = 0.2: under the threshold
        ];
        let shape = OutputShape {
            layout: Layout::Yolov5,
            boxes: 3,
            classes: 2,
        };
        let mut dets = Detections::new();
        let params = DecodeParams {
            confidence: 0.25,
            ..DecodeParams::default()
        };
        Decoder::new().decode(&out, &shape, &params, &mut dets);
        assert_eq!(dets.len(), 1);
        assert_eq!(dets[0].class_id, 1);
        assert!((dets[0].score - 0.45).abs() < 1e-6);
    }

    #[test]
    fn iou_and_names() {
        assert_eq!(iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]), 2.0 / 6.0);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
        assert_eq!(
            parse_names("{0: 'bl1', 1: \"old leaf\"}").unwrap(),
            ["bl1", "old leaf"]
        );
        assert_eq!(parse_names("{1: 'b', 0: 'a'}").unwrap(), ["a", "b"]);
        assert!(parse_names("{0: 'a', 2: 'c'}").is_none());
        assert!(parse_names("['a', 'b']").is_none());
        assert_eq!(parse_names("{}").unwrap(), Vec::<String>::new());
    }
}
