//! Detection accuracy against labelled images: precision, recall, mAP50 and mAP50-95, with
//! the semantics of the yolov5 trainer's validation (`val.py`), so that a number printed by
//! `teabud eval-detect` can be set beside the trainer's.
//!
//! - **Labels**: YOLO text, one object a line, `class cx cy w h` (a box) or `class x1 y1 x2 y2
//!   ...` (a polygon, at least three points), normalised to the image; a polygon's box is its
//!   extent, clipped to the image.
//! - **Matching**, per image and per IoU threshold 0.50, 0.55 .. 0.95: every pair of a label
//!   and a detection of the same class with IoU >= the threshold is a candidate; each
//!   detection keeps its candidate of highest IoU, and each label then keeps the detection
//!   that ranks first by score among those that kept it. The kept detections are true
//!   positives at that threshold.
//! - **AP** per class: detections ranked by score; the precision envelope integrated over
//!   recall at 101 points (COCO's interpolation). mAP is the mean over the classes that have
//!   labels.
//! - **P and R**: per class at the one confidence where the classes' mean F1 (smoothed over
//!   a tenth of the confidence range) is highest, at IoU 0.5.
//!
//! Pure: detections and labels in, numbers out.

use serde::Serialize;

use super::Detection;

/// The IoU thresholds of mAP50-95.
pub const IOU_THRESHOLDS: [f32; 10] = [0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95];
const N_IOU: usize = IOU_THRESHOLDS.len();

/// The yolov5 trainer's validation thresholds: a detection counts from this confidence.
pub const VAL_CONFIDENCE: f32 = 0.001;
/// The yolov5 trainer's NMS IoU at validation.
pub const VAL_IOU: f32 = 0.6;

/// One labelled object, its box in image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Label {
    /// Class index.
    pub class_id: u32,
    /// `[x1, y1, x2, y2]`, pixels.
    pub bbox: [f32; 4],
}

/// A line of a YOLO label file that is not a box or a polygon.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelError {
    /// A value that is not a number, or a class that is not an index.
    #[error("line {line}: field {field} ({text:?}) is not {what}")]
    Field {
        /// Line number, from 1.
        line: usize,
        /// Field number on the line, from 1.
        field: usize,
        /// The field's text.
        text: String,
        /// What the field must be.
        what: &'static str,
    },
    /// A line with a count of values that is neither a box (5) nor a polygon (odd, >= 7).
    #[error(
        "line {line}: {count} values: a box has 5 (class cx cy w h), a polygon an odd number >= 7 (class x1 y1 ..)"
    )]
    Count {
        /// Line number, from 1.
        line: usize,
        /// Values on the line.
        count: usize,
    },
}

/// Parses a YOLO label file's text for an image of `size` (width, height) pixels. Blank
/// lines are skipped; boxes with no area inside the image are dropped (the trainer drops
/// them too).
pub fn parse_labels(text: &str, size: [u32; 2]) -> Result<Vec<Label>, LabelError> {
    let (w, h) = (size[0] as f32, size[1] as f32);
    let mut out = Vec::new();
    let mut values: Vec<f32> = Vec::new();
    for (i, row) in text.lines().enumerate() {
        let line = i + 1;
        let mut fields = row.split_whitespace();
        let Some(first) = fields.next() else {
            continue;
        };
        let class_id = first
            .parse::<f32>()
            .ok()
            .filter(|c| c.fract() == 0.0 && (0.0..=u32::MAX as f32).contains(c))
            .ok_or_else(|| LabelError::Field {
                line,
                field: 1,
                text: first.to_string(),
                what: "a class index",
            })? as u32;
        values.clear();
        for (j, f) in fields.enumerate() {
            let v = f
                .parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| LabelError::Field {
                    line,
                    field: j + 2,
                    text: f.to_string(),
                    what: "a finite number",
                })?;
            values.push(v);
        }
        let [x0, y0, x1, y1] = match values.len() {
            4 => {
                let [cx, cy, bw, bh] = [values[0], values[1], values[2], values[3]];
                [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0]
            }
            n if n >= 6 && n % 2 == 0 => {
                let xs = values.iter().step_by(2);
                let ys = values.iter().skip(1).step_by(2);
                let (lo, hi) = (f32::INFINITY, f32::NEG_INFINITY);
                let (x0, x1) = xs.fold((lo, hi), |(a, b), &x| (a.min(x), b.max(x)));
                let (y0, y1) = ys.fold((lo, hi), |(a, b), &y| (a.min(y), b.max(y)));
                [x0, y0, x1, y1]
            }
            n => return Err(LabelError::Count { line, count: n + 1 }),
        };
        let bbox = [
            x0.clamp(0.0, 1.0) * w,
            y0.clamp(0.0, 1.0) * h,
            x1.clamp(0.0, 1.0) * w,
            y1.clamp(0.0, 1.0) * h,
        ];
        if bbox[2] > bbox[0] && bbox[3] > bbox[1] {
            out.push(Label { class_id, bbox });
        }
    }
    Ok(out)
}

/// Intersection over union, with the trainer's epsilon (a zero-area pair gives 0).
fn box_iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let area = |r: &[f32; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    inter / (area(a) + area(b) - inter + 1e-7)
}

/// One detection as the metric sees it: its score, class and whether it is a true positive
/// at each IoU threshold.
#[derive(Debug, Clone, Copy)]
struct Scored {
    score: f32,
    class_id: u32,
    tp: [bool; N_IOU],
}

/// Collects detections and labels image by image; [`Accumulator::summary`] gives the
/// numbers. With `agnostic`, every class counts as one (class-agnostic metrics).
#[derive(Debug, Clone, Default)]
pub struct Accumulator {
    agnostic: bool,
    scored: Vec<Scored>,
    label_classes: Vec<u32>,
    images: usize,
    pairs: Vec<(usize, usize, f32)>,
}

impl Accumulator {
    /// An empty accumulator; `agnostic` merges the classes.
    pub fn new(agnostic: bool) -> Self {
        Self {
            agnostic,
            ..Self::default()
        }
    }

    /// Adds one image: its detections (any order) and its labels.
    pub fn add(&mut self, detections: &[Detection], labels: &[Label]) {
        self.images += 1;
        let class = |c: u32| if self.agnostic { 0 } else { c };
        // The trainer ranks an image's detections by score before matching.
        let mut order: Vec<usize> = (0..detections.len()).collect();
        order.sort_by(|&a, &b| detections[b].score.total_cmp(&detections[a].score));
        let start = self.scored.len();
        for &i in &order {
            let d = &detections[i];
            self.scored.push(Scored {
                score: d.score,
                class_id: class(d.class_id),
                tp: [false; N_IOU],
            });
        }
        self.label_classes
            .extend(labels.iter().map(|l| class(l.class_id)));
        for (t, &thr) in IOU_THRESHOLDS.iter().enumerate() {
            // Candidates (label, detection rank, IoU), best IoU first.
            self.pairs.clear();
            for (li, l) in labels.iter().enumerate() {
                for (rank, &di) in order.iter().enumerate() {
                    let d = &detections[di];
                    if class(l.class_id) != class(d.class_id) {
                        continue;
                    }
                    let v = box_iou(&l.bbox, &d.bbox);
                    if v >= thr {
                        self.pairs.push((li, rank, v));
                    }
                }
            }
            self.pairs.sort_by(|a, b| b.2.total_cmp(&a.2));
            // Each detection keeps its best pair...
            let mut det_best: Vec<Option<usize>> = vec![None; order.len()];
            for &(li, rank, _) in &self.pairs {
                det_best[rank].get_or_insert(li);
            }
            // ... and each label the first-ranked detection that kept it.
            let mut label_taken = vec![false; labels.len()];
            for (rank, best) in det_best.iter().enumerate() {
                if let Some(li) = *best
                    && !label_taken[li]
                {
                    label_taken[li] = true;
                    self.scored[start + rank].tp[t] = true;
                }
            }
        }
    }

    /// Images added.
    pub fn images(&self) -> usize {
        self.images
    }

    /// The metrics of everything added.
    pub fn summary(&self) -> Summary {
        let mut scored = self.scored.clone();
        scored.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut classes: Vec<u32> = self.label_classes.clone();
        classes.sort_unstable();
        classes.dedup();
        const PX: usize = 1000;
        let px = |k: usize| k as f64 / (PX - 1) as f64;
        let mut per_class = Vec::with_capacity(classes.len());
        let mut p_curves = Vec::with_capacity(classes.len());
        let mut r_curves = Vec::with_capacity(classes.len());
        for &c in &classes {
            let labels = self.label_classes.iter().filter(|&&l| l == c).count();
            let dets: Vec<&Scored> = scored.iter().filter(|s| s.class_id == c).collect();
            let mut ap = [0.0; N_IOU];
            let (mut p_curve, mut r_curve) = (vec![0.0; PX], vec![0.0; PX]);
            if !dets.is_empty() {
                // Scores fall down the list; numpy reads the curves at -confidence.
                let neg_conf: Vec<f64> = dets.iter().map(|s| -(s.score as f64)).collect();
                for (t, ap_t) in ap.iter_mut().enumerate() {
                    let (mut tpc, mut fpc) = (0.0, 0.0);
                    let mut recall = Vec::with_capacity(dets.len());
                    let mut precision = Vec::with_capacity(dets.len());
                    for s in &dets {
                        if s.tp[t] {
                            tpc += 1.0;
                        } else {
                            fpc += 1.0;
                        }
                        recall.push(tpc / (labels as f64 + 1e-16));
                        precision.push(tpc / (tpc + fpc));
                    }
                    *ap_t = average_precision(&recall, &precision);
                    if t == 0 {
                        for k in 0..PX {
                            r_curve[k] = interp(-px(k), &neg_conf, &recall, 0.0);
                            p_curve[k] = interp(-px(k), &neg_conf, &precision, 1.0);
                        }
                    }
                }
            }
            per_class.push(ClassMetrics {
                class_id: c,
                labels,
                detections: dets.len(),
                precision: 0.0,
                recall: 0.0,
                map50: ap[0],
                map50_95: ap.iter().sum::<f64>() / N_IOU as f64,
            });
            p_curves.push(p_curve);
            r_curves.push(r_curve);
        }
        // The confidence of the best smoothed mean F1.
        let n = classes.len().max(1) as f64;
        let f1: Vec<f64> = (0..PX)
            .map(|k| {
                let mut sum = 0.0;
                for (p, r) in p_curves.iter().zip(&r_curves) {
                    sum += 2.0 * p[k] * r[k] / (p[k] + r[k] + 1e-16);
                }
                sum / n
            })
            .collect();
        let best = smooth(&f1, 0.1)
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |(bi, bv), (i, &v)| {
                if v > bv { (i, v) } else { (bi, bv) }
            })
            .0;
        for (m, (p, r)) in per_class.iter_mut().zip(p_curves.iter().zip(&r_curves)) {
            m.precision = p[best];
            m.recall = r[best];
        }
        let mean = |f: fn(&ClassMetrics) -> f64| {
            if per_class.is_empty() {
                0.0
            } else {
                per_class.iter().map(f).sum::<f64>() / per_class.len() as f64
            }
        };
        Summary {
            images: self.images,
            labels: self.label_classes.len(),
            detections: self.scored.len(),
            precision: mean(|m| m.precision),
            recall: mean(|m| m.recall),
            map50: mean(|m| m.map50),
            map50_95: mean(|m| m.map50_95),
            confidence: px(best),
            per_class,
        }
    }
}

/// `numpy.interp(x, xp, fp, left=left)` for increasing `xp`: `left` before its first point,
/// its last value from the last point on, linear between.
fn interp(x: f64, xp: &[f64], fp: &[f64], left: f64) -> f64 {
    let last = xp.len() - 1;
    if x < xp[0] {
        return left;
    }
    if x >= xp[last] {
        return fp[last];
    }
    // xp[i - 1] <= x < xp[i].
    let i = xp.partition_point(|&v| v <= x);
    let (x0, x1) = (xp[i - 1], xp[i]);
    fp[i - 1] + (fp[i] - fp[i - 1]) * (x - x0) / (x1 - x0)
}

/// COCO's 101-point interpolated AP of a ranked list's recall and precision.
fn average_precision(recall: &[f64], precision: &[f64]) -> f64 {
    let n = recall.len() + 2;
    let mut mrec = Vec::with_capacity(n);
    mrec.push(0.0);
    mrec.extend_from_slice(recall);
    mrec.push(1.0);
    let mut mpre = Vec::with_capacity(n);
    mpre.push(1.0);
    mpre.extend_from_slice(precision);
    mpre.push(0.0);
    for i in (0..n - 1).rev() {
        mpre[i] = mpre[i].max(mpre[i + 1]);
    }
    // numpy.interp(x, mrec, mpre) at 101 points, then the trapezoid rule.
    let ys: Vec<f64> = (0..101)
        .map(|k| interp(k as f64 / 100.0, &mrec, &mpre, mpre[0]))
        .collect();
    ys.windows(2).map(|w| (w[0] + w[1]) / 2.0 * 0.01).sum()
}

/// A box filter over a fraction `f` of `y` (odd width), the ends padded with their values.
fn smooth(y: &[f64], f: f64) -> Vec<f64> {
    let nf = ((y.len() as f64 * f * 2.0).round() as usize) / 2 + 1;
    let pad = nf / 2;
    let at = |i: isize| y[i.clamp(0, y.len() as isize - 1) as usize];
    (0..y.len())
        .map(|i| {
            let i = i as isize;
            (i - pad as isize..=i + pad as isize).map(at).sum::<f64>() / nf as f64
        })
        .collect()
}

/// The metrics of one class.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassMetrics {
    /// Class index.
    pub class_id: u32,
    /// Labelled objects.
    pub labels: usize,
    /// Detections of this class.
    pub detections: usize,
    /// Precision at the summary's confidence, IoU 0.5.
    pub precision: f64,
    /// Recall at the summary's confidence, IoU 0.5.
    pub recall: f64,
    /// AP at IoU 0.5.
    pub map50: f64,
    /// AP averaged over IoU 0.50 .. 0.95.
    pub map50_95: f64,
}

/// The metrics of a set of images: means over the classes that have labels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Images.
    pub images: usize,
    /// Labelled objects.
    pub labels: usize,
    /// Detections.
    pub detections: usize,
    /// Mean precision at `confidence`, IoU 0.5.
    pub precision: f64,
    /// Mean recall at `confidence`, IoU 0.5.
    pub recall: f64,
    /// mAP at IoU 0.5.
    pub map50: f64,
    /// mAP over IoU 0.50 .. 0.95.
    pub map50_95: f64,
    /// The confidence where P and R are read (best smoothed mean F1).
    pub confidence: f64,
    /// Per class.
    pub per_class: Vec<ClassMetrics>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(class_id: u32, score: f32, bbox: [f32; 4]) -> Detection {
        Detection {
            class_id,
            score,
            bbox,
        }
    }

    fn label(class_id: u32, bbox: [f32; 4]) -> Label {
        Label { class_id, bbox }
    }

    #[test]
    fn labels_parse_boxes_and_polygons_and_name_the_bad_field() {
        let text = "0 0.5 0.5 0.2 0.4\n\n1 0.1 0.1 0.3 0.1 0.2 0.3\n2 0.9 0.9 0.4 0.4\n";
        let l = parse_labels(text, [100, 50]).unwrap();
        assert_eq!(l.len(), 3);
        let near = |a: [f32; 4], b: [f32; 4]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-4);
        assert!(
            l[0].class_id == 0 && near(l[0].bbox, [40.0, 15.0, 60.0, 35.0]),
            "{l:?}"
        );
        assert_eq!(l[1].class_id, 1);
        let b = l[1].bbox;
        assert!((b[0] - 10.0).abs() < 1e-4 && (b[2] - 30.0).abs() < 1e-4);
        assert!((b[1] - 5.0).abs() < 1e-4 && (b[3] - 15.0).abs() < 1e-4);
        // Clipped to the image.
        assert_eq!(l[2].bbox, [70.0, 35.0, 100.0, 50.0]);
        assert_eq!(
            parse_labels("0 0.5 x 0.1 0.1", [10, 10]),
            Err(LabelError::Field {
                line: 1,
                field: 3,
                text: "x".into(),
                what: "a finite number"
            })
        );
        assert!(matches!(
            parse_labels("0 0.5 0.5 0.1\n", [10, 10]),
            Err(LabelError::Count { line: 1, count: 4 })
        ));
        assert!(matches!(
            parse_labels("0.5 0.5 0.5 0.1 0.1", [10, 10]),
            Err(LabelError::Field { field: 1, .. })
        ));
        assert!(parse_labels("0 0.5 0.5 0.1 NaN", [10, 10]).is_err());
    }

    /// The trainer's AP of a perfect ranking: the 101-point curve reads precision 0 at
    /// recall 1 (the appended end point), so its last step counts half.
    const PERFECT_AP: f64 = 0.995;

    #[test]
    fn perfect_detections_score_0_995_and_none_score_zero() {
        let labels = [
            label(0, [0.0, 0.0, 10.0, 10.0]),
            label(0, [20.0, 20.0, 30.0, 40.0]),
        ];
        let dets: Vec<Detection> = labels.iter().map(|l| det(0, 0.9, l.bbox)).collect();
        let mut acc = Accumulator::new(false);
        acc.add(&dets, &labels);
        let s = acc.summary();
        assert!((s.map50 - PERFECT_AP).abs() < 1e-9, "{s:?}");
        assert!((s.map50_95 - PERFECT_AP).abs() < 1e-9);
        assert!((s.precision - 1.0).abs() < 1e-9 && (s.recall - 1.0).abs() < 1e-9);
        let mut none = Accumulator::new(false);
        none.add(&[], &labels);
        let s = none.summary();
        assert_eq!((s.map50, s.recall, s.labels), (0.0, 0.0, 2));
    }

    #[test]
    fn a_ranked_list_gives_the_hand_computed_ap() {
        // Two labels; ranked: a hit, a miss, a hit: recall 0.5, 0.5, 1; precision 1, 0.5, 2/3.
        let labels = [
            label(0, [0.0, 0.0, 10.0, 10.0]),
            label(0, [50.0, 50.0, 60.0, 60.0]),
        ];
        let dets = [
            det(0, 0.9, [0.0, 0.0, 10.0, 10.0]),
            det(0, 0.8, [100.0, 100.0, 110.0, 110.0]),
            det(0, 0.7, [50.0, 50.0, 60.0, 60.0]),
        ];
        let mut acc = Accumulator::new(false);
        acc.add(&dets, &labels);
        let s = acc.summary();
        // mrec [0, .5, .5, 1, 1], mpre after the envelope [1, 1, 2/3, 2/3, 0]. numpy.interp
        // at x = 0.5 takes the right-most of equal xp, 2/3; at 1.0 the last, 0. Points 0 ..
        // 0.49 read 1, 0.5 .. 0.99 read 2/3, 1.0 reads 0.
        let ys: Vec<f64> = (0..101)
            .map(|k| match k {
                0..=49 => 1.0,
                50..=99 => 2.0 / 3.0,
                _ => 0.0,
            })
            .collect();
        let want: f64 = ys.windows(2).map(|w| (w[0] + w[1]) / 2.0 * 0.01).sum();
        assert!((s.map50 - want).abs() < 1e-9, "{} vs {want}", s.map50);
    }

    #[test]
    fn a_label_counts_once_and_iou_thresholds_grade_the_fit() {
        // Two detections on one label: the higher-scored is the hit, the other a false
        // positive. A detection shifted to IoU 0.54 counts at 0.5 only.
        let l = [label(0, [0.0, 0.0, 10.0, 10.0])];
        let mut acc = Accumulator::new(false);
        acc.add(
            &[
                det(0, 0.5, [0.0, 0.0, 10.0, 10.0]),
                det(0, 0.9, [0.0, 0.0, 10.0, 10.0]),
            ],
            &l,
        );
        assert_eq!(acc.scored.iter().filter(|s| s.tp[0]).count(), 1);
        assert!(acc.scored[0].tp[0] && acc.scored[0].score == 0.9);
        // IoU of [0,0,10,10] and [3,0,13,10] is 70 / 130 = 0.54.
        let mut shifted = Accumulator::new(false);
        shifted.add(&[det(0, 0.9, [3.0, 0.0, 13.0, 10.0])], &l);
        let tp = shifted.scored[0].tp;
        assert_eq!(
            tp,
            [
                true, false, false, false, false, false, false, false, false, false
            ]
        );
        let s = shifted.summary();
        assert!((s.map50 - PERFECT_AP).abs() < 1e-9);
        assert!((s.map50_95 - PERFECT_AP / 10.0).abs() < 1e-9);
    }

    #[test]
    fn classes_are_kept_apart_unless_agnostic() {
        let l = [label(1, [0.0, 0.0, 10.0, 10.0])];
        let d = [det(0, 0.9, [0.0, 0.0, 10.0, 10.0])];
        let mut per = Accumulator::new(false);
        per.add(&d, &l);
        let s = per.summary();
        assert_eq!(s.map50, 0.0);
        assert_eq!(s.per_class.len(), 1);
        assert_eq!(s.per_class[0].class_id, 1);
        let mut agn = Accumulator::new(true);
        agn.add(&d, &l);
        assert!((agn.summary().map50 - PERFECT_AP).abs() < 1e-9);
    }
}
