//! The shipped detector loads in teabud and finds buds on frames it never saw.
//!
//! `models/yolov5n-cbg-sim*.onnx` (one set of weights, three input sizes) were trained on
//! synthetic frames of `teabud synth dataset --seed 7` (scene seeds 7000..); `samples/field`
//! is scene seed 1.

use std::path::Path;

use teabud::detect::{DecodeParams, Detections, Detector, Model};
use teabud::eval::SceneTruth;
use teabud::source::image::read_rgb_png;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn detector(name: &str) -> Detector {
    let model = Model::load(root().join("models").join(name), None, None).unwrap();
    Detector::new(model)
}

/// Recall at IoU 0.5 of the labelled buds of `samples/field`, and the detections made,
/// with the service's decoding.
fn sample_recall(name: &str) -> (f64, usize, usize) {
    sample_recall_with(name, &DecodeParams::default())
}

/// [`sample_recall`] with `params`.
fn sample_recall_with(name: &str, params: &DecodeParams) -> (f64, usize, usize) {
    let mut d = detector(name);
    assert_eq!(d.model().names(), ["bl1"]);
    let truth = SceneTruth::load(&root().join("samples/field/gt.json")).unwrap();
    let (mut found, mut total, mut detections) = (0, 0, 0);
    let mut dets = Detections::new();
    for f in &truth.frames {
        let (w, h, rgb) =
            read_rgb_png(root().join(format!("samples/field/{:06}.color.png", f.seq))).unwrap();
        d.detect(&rgb, [w, h], params, &mut dets).unwrap();
        detections += dets.len();
        for b in f.buds.iter().filter(|b| b.labelled(0.3)) {
            total += 1;
            found += usize::from(
                dets.iter()
                    .any(|x| teabud::detect::decode::iou(&x.bbox, &b.bbox) >= 0.5),
            );
        }
    }
    (found as f64 / total as f64, total, detections)
}

/// The service's default model, as a file name under `models/`.
fn default_model() -> String {
    let path = teabud::config::Config::default().detect.model;
    assert!(path.starts_with("models"), "{}", path.display());
    path.file_name().unwrap().to_string_lossy().into_owned()
}

#[test]
fn the_default_model_finds_the_buds_of_the_sample() {
    let name = default_model();
    let (recall, total, detections) = sample_recall(&name);
    assert!(
        recall >= 0.5,
        "recall {recall:.2} of {total}; {detections} detections"
    );
    assert!(
        detections <= 2 * total,
        "{detections} detections for {total} buds"
    );
}

/// The default is the 320 export's weights at 352 x 288: the frame's 4:3 (352 x 264) and 24
/// rows of padding, where the square 320 export spends a quarter of its input on padding
/// around a 320 x 240 image. About the same pixels, so about the same time, and a larger
/// image: it finds more of the sample's buds.
#[test]
fn the_default_model_is_the_frame_shaped_export_and_finds_more_buds_than_the_square_one() {
    let name = default_model();
    let d = detector(&name);
    assert_eq!(d.model().input_size(), [352, 288]);
    let l = teabud::detect::Letterbox::new([640, 480], d.model().input_size());
    assert_eq!((l.scaled, l.pad), ([352, 264], [0, 12]));
    let (rect, total, detections) = sample_recall(&name);
    let (square, ..) = sample_recall("yolov5n-cbg-sim.onnx");
    assert!(
        rect > square,
        "recall {rect:.3} at 352 x 288, {square:.3} at 320 x 320"
    );
    assert!(
        detections <= 2 * total,
        "{detections} detections for {total} buds"
    );
}

/// The same weights exported at 384: the model declares its input size, and the larger input
/// finds more of the small and border-cut buds than the 320 export.
#[test]
fn the_384_export_runs_at_384_and_finds_more_buds() {
    let d = detector("yolov5n-cbg-sim-384.onnx");
    assert_eq!(d.model().input_size(), [384, 384]);
    let (r384, total, detections) = sample_recall("yolov5n-cbg-sim-384.onnx");
    let (r320, ..) = sample_recall("yolov5n-cbg-sim.onnx");
    assert!(r384 > r320, "recall {r384:.3} at 384, {r320:.3} at 320");
    assert!(
        detections <= 2 * total,
        "{detections} detections for {total} buds"
    );
}

/// The real tea canopy photos (`../shared/datasets/tea-shoot/train`, not in the repository):
/// `TEABUD_TEA_SHOOT`, or found next to the checkout. CI sets the variable; without it and
/// without the data set nearby the test says so and passes.
fn tea_shoot() -> Option<std::path::PathBuf> {
    if let Some(dir) = std::env::var_os("TEABUD_TEA_SHOOT") {
        let dir = std::path::PathBuf::from(dir);
        assert!(
            dir.join("images").is_dir(),
            "TEABUD_TEA_SHOOT={}: no images/ there",
            dir.display()
        );
        return Some(dir);
    }
    let near = root().join("../shared/datasets/tea-shoot/train");
    near.join("images").is_dir().then_some(near)
}

/// Boxes (pixels) of a tea-shoot label file: the extents of its polygons.
fn polygon_boxes(path: &Path, w: f32, h: f32) -> Vec<[f32; 4]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|line| {
            let v: Vec<f32> = line
                .split_whitespace()
                .skip(1)
                .map(|x| x.parse().unwrap())
                .collect();
            (v.len() >= 6).then(|| {
                let xs = v.iter().step_by(2).map(|x| x.clamp(0.0, 1.0) * w);
                let ys = v.iter().skip(1).step_by(2).map(|y| y.clamp(0.0, 1.0) * h);
                let (x0, x1) = xs.fold((f32::MAX, f32::MIN), |a, x| (a.0.min(x), a.1.max(x)));
                let (y0, y1) = ys.fold((f32::MAX, f32::MIN), |a, y| (a.0.min(y), a.1.max(y)));
                [x0, y0, x1, y1]
            })
        })
        .collect()
}

/// With the mirror on (the default), detection is symmetric: the mirrored frame gives the
/// mirrored boxes, as the two views only swap. A box of the mirrored view left unmapped, or
/// mapped with the wrong width, breaks it. And on the sample the fused boxes find no fewer
/// buds than one view at ultralytics' threshold (counted as here, any box at IoU 0.5: 54 of
/// 59 either way; `teabud eval-replay` matches one to one, 53 -> 54: models/yolov5n-cbg-sim.md,
/// "Mirror TTA").
#[test]
fn the_mirror_is_symmetric_and_finds_more_of_the_sample() {
    let mut d = detector(&default_model());
    let (w, h, rgb) = read_rgb_png(root().join("samples/field/000001.color.png")).unwrap();
    let mirrored: Vec<u8> = rgb
        .chunks_exact(3 * w as usize)
        .flat_map(|row| row.chunks_exact(3).rev().flatten().copied())
        .collect();
    let params = DecodeParams::default();
    assert!(params.mirror);
    let (mut a, mut b) = (Detections::new(), Detections::new());
    d.detect(&rgb, [w, h], &params, &mut a).unwrap();
    d.detect(&mirrored, [w, h], &params, &mut b).unwrap();
    assert!(a.len() >= 10, "{} boxes", a.len());
    let flip = |x: &[f32; 4]| [w as f32 - x[2], x[1], w as f32 - x[0], x[3]];
    let iou = teabud::detect::decode::iou;
    let paired = a
        .iter()
        .filter(|x| {
            b.iter()
                .any(|y| iou(&flip(&x.bbox), &y.bbox) > 0.98 && (x.score - y.score).abs() < 1e-3)
        })
        .count();
    // Resampling rounds differently on the two sides, so a box on the threshold may differ.
    assert!(
        paired + 1 >= a.len() && a.len().abs_diff(b.len()) <= 1,
        "{paired} of {} boxes mirrored ({} in the mirrored frame)",
        a.len(),
        b.len()
    );
    let (fused, total, detections) = sample_recall(&default_model());
    let (single, ..) = sample_recall_with(
        &default_model(),
        &DecodeParams {
            confidence: 0.25,
            mirror: false,
            ..params
        },
    );
    assert!(
        fused >= single,
        "recall {fused:.3} with the mirror, {single:.3} without ({total} buds)"
    );
    assert!(detections <= 2 * total, "{detections} detections");
}

/// Least recall and precision (IoU 0.5, confidence 0.25) of the field model on every 4th
/// validation photo: below what it measured (models/yolov5n-cbg-field.md), above chance.
const RECALL_FLOOR: f64 = 0.08;
const PRECISION_FLOOR: f64 = 0.12;

/// The field model finds tea shoots in real canopy photos of the validation split (source
/// crops it never saw in training: `tests/fixtures/tea_shoot_val.txt`, the split of
/// `models/train.py real`).
#[test]
fn the_field_model_finds_shoots_in_real_photos_it_never_saw() {
    let Some(data) = tea_shoot() else {
        eprintln!("tea-shoot data set not found (set TEABUD_TEA_SHOOT): not checked");
        return;
    };
    let mut d = detector("yolov5n-cbg-field.onnx");
    assert_eq!(d.model().names(), ["shoot"]);
    let list = std::fs::read_to_string(root().join("tests/fixtures/tea_shoot_val.txt")).unwrap();
    let (mut found, mut total, mut detections, mut hits) = (0, 0, 0, 0);
    let mut dets = Detections::new();
    // One view at ultralytics' threshold, as the floors were measured.
    let params = DecodeParams {
        confidence: 0.25,
        mirror: false,
        ..DecodeParams::default()
    };
    for name in list.lines().step_by(4) {
        let (w, h, rgb) =
            teabud::source::image::read_rgb_image(data.join("images").join(name)).unwrap();
        d.detect(&rgb, [w, h], &params, &mut dets).unwrap();
        let label = data
            .join("labels")
            .join(Path::new(name).with_extension("txt"));
        let truth = polygon_boxes(&label, w as f32, h as f32);
        let iou = teabud::detect::decode::iou;
        total += truth.len();
        found += truth
            .iter()
            .filter(|t| dets.iter().any(|x| iou(&x.bbox, t) >= 0.5))
            .count();
        detections += dets.len();
        hits += dets
            .iter()
            .filter(|x| truth.iter().any(|t| iou(&x.bbox, t) >= 0.5))
            .count();
    }
    let recall = found as f64 / total as f64;
    let precision = hits as f64 / detections.max(1) as f64;
    eprintln!("{found} of {total} shoots found, {hits} of {detections} detections right");
    assert!(
        recall >= RECALL_FLOOR && precision >= PRECISION_FLOOR,
        "recall {recall:.2} ({found} of {total}), precision {precision:.2} ({hits} of {detections})"
    );
}
