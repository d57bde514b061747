//! The shipped detector loads in teabud and finds buds on frames it never saw.
//!
//! `models/yolov5n-cbg-sim.onnx` was trained on synthetic frames of `teabud synth dataset
//! --seed 7` (scene seeds 7000..); `samples/field` is scene seed 1.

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

#[test]
fn the_sim_model_finds_the_buds_of_the_sample() {
    let mut d = detector("yolov5n-cbg-sim.onnx");
    assert_eq!(d.model().names(), ["bl1"]);
    let truth = SceneTruth::load(&root().join("samples/field/gt.json")).unwrap();
    let (mut found, mut total, mut detections) = (0, 0, 0);
    let mut dets = Detections::new();
    for f in &truth.frames {
        let (w, h, rgb) =
            read_rgb_png(root().join(format!("samples/field/{:06}.color.png", f.seq))).unwrap();
        d.detect(&rgb, [w, h], &DecodeParams::default(), &mut dets)
            .unwrap();
        detections += dets.len();
        for b in f.buds.iter().filter(|b| b.labelled(0.3)) {
            total += 1;
            found += usize::from(
                dets.iter()
                    .any(|x| teabud::detect::decode::iou(&x.bbox, &b.bbox) >= 0.5),
            );
        }
    }
    let recall = found as f64 / total as f64;
    assert!(
        recall >= 0.5,
        "recall {recall:.2} ({found} of {total}; {detections} detections)"
    );
    assert!(
        detections <= 2 * total,
        "{detections} detections for {total} buds"
    );
}
