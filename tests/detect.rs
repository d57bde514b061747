//! The detector on ultralytics exports of both layouts (tiny random-weight models in
//! tests/fixtures/models, written by tools/export_yolo_models.py). CI also compares them with
//! onnxruntime (tools/crosscheck_onnxruntime.py).

use std::path::Path;

use teabud::detect::{DecodeParams, Detections, Detector, Layout, Model, ModelError};
use teabud::source::image::read_rgb_png;

const MODELS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/models");

#[test]
fn both_ultralytics_layouts_load_and_decode() {
    let (w, h, rgb) =
        read_rgb_png(Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field/000000.color.png"))
            .unwrap();
    for (file, layout, boxes) in [
        ("yolov8t_160.onnx", Layout::Yolov8, 525),
        ("yolov5t_160.onnx", Layout::Yolov5, 1575),
    ] {
        let model = Model::load(Path::new(MODELS).join(file), None, None).unwrap();
        assert_eq!(model.input_size(), [160, 160]);
        let shape = *model.output_shape();
        assert_eq!(
            (shape.layout, shape.boxes, shape.classes),
            (layout, boxes, 1),
            "{file}"
        );
        assert_eq!(model.names(), ["bl1"], "names from the ONNX metadata");
        let mut det = Detector::new(model);
        let mut out = Detections::new();
        let params = DecodeParams {
            confidence: 1e-4,
            mirror: false,
            ..DecodeParams::default()
        };
        det.detect(&rgb, [w, h], &params, &mut out).unwrap();
        assert_eq!(
            det.raw_output().len(),
            boxes * 5 + usize::from(layout == Layout::Yolov5) * boxes
        );
        assert!(
            !out.is_empty() && out.len() <= 300,
            "{file}: {} boxes",
            out.len()
        );
        for d in &out {
            assert!(
                d.bbox[0] >= 0.0
                    && d.bbox[2] <= w as f32
                    && d.bbox[1] >= 0.0
                    && d.bbox[3] <= h as f32,
                "{d:?}"
            );
            assert!(d.score > 1e-4);
        }
        assert!(
            out.windows(2).all(|p| p[0].score >= p[1].score),
            "sorted by score"
        );
    }
}

#[test]
fn a_file_that_is_not_a_model_names_itself() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("not_a_model.onnx");
    std::fs::write(&bad, b"this is not protobuf").unwrap();
    let e = Model::load(&bad, None, None).unwrap_err();
    assert!(matches!(e, ModelError::Load { .. }));
    assert!(e.to_string().contains("not_a_model.onnx"), "{e}");
}
