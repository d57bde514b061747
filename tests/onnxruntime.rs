//! The onnxruntime backend against tract: the same boxes on the shipped models, both layouts
//! of the fixtures, and clear errors for a library or provider that is not there.
//!
//! Needs a build with `--features onnxruntime` and the library: `ORT_DYLIB_PATH` (CI points
//! it at the onnxruntime wheel's `libonnxruntime.so.*`). Without it each test says so and
//! passes.
#![cfg(feature = "onnxruntime")]

use std::path::{Path, PathBuf};

use teabud::detect::{
    Backend, DecodeParams, Detection, Detections, Detector, Inference, Model, ModelError,
};
use teabud::source::image::read_rgb_png;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The library, or None (the test is skipped, saying why).
fn library() -> Option<PathBuf> {
    let lib = std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from);
    if lib.is_none() {
        eprintln!("ORT_DYLIB_PATH not set: the onnxruntime backend is not checked");
    }
    lib
}

fn ort(lib: &Path, providers: &[&str]) -> Inference {
    Inference {
        backend: Backend::Onnxruntime,
        library: lib.to_path_buf(),
        providers: providers.iter().map(|p| p.to_string()).collect(),
        threads: 1,
    }
}

fn iou(a: &Detection, b: &Detection) -> f32 {
    teabud::detect::decode::iou(&a.bbox, &b.bbox)
}

/// Every detection of one backend has its twin in the other: same class, IoU >= 0.99, score
/// within 1e-3 (the raw outputs differ in the last digits: the two reorder float sums).
fn same_boxes(what: &str, a: &Detections, b: &Detections) {
    assert_eq!(a.len(), b.len(), "{what}: {} vs {} boxes", a.len(), b.len());
    for d in a {
        let twin = b
            .iter()
            .filter(|e| e.class_id == d.class_id)
            .max_by(|x, y| iou(d, x).total_cmp(&iou(d, y)))
            .unwrap_or_else(|| panic!("{what}: no twin for {d:?}"));
        assert!(
            iou(d, twin) >= 0.99 && (d.score - twin.score).abs() <= 1e-3,
            "{what}: {d:?} vs {twin:?}"
        );
    }
}

#[test]
fn both_backends_give_the_same_boxes_on_the_shipped_models() {
    let Some(lib) = library() else { return };
    let mut compared = 0;
    for (model, mirror) in [
        ("models/yolov5n-cbg-sim-352x288.onnx", true),
        ("models/yolov5n-cbg-field640.onnx", false),
        ("tests/fixtures/models/yolov8t_160.onnx", false),
        ("tests/fixtures/models/yolov5t_160.onnx", false),
    ] {
        let path = root().join(model);
        let mut tract = Detector::new(Model::load(&path, None, None).unwrap());
        let on_ort = Model::load_with(&path, None, None, &ort(&lib, &["cpu"])).unwrap();
        assert_eq!(on_ort.backend(), Backend::Onnxruntime);
        assert_eq!(on_ort.names(), tract.model().names());
        let mut onnx = Detector::new(on_ort);
        let params = DecodeParams {
            confidence: 0.05,
            mirror,
            ..DecodeParams::default()
        };
        for frame in 0..4 {
            let (w, h, rgb) =
                read_rgb_png(root().join(format!("samples/field/{frame:06}.color.png"))).unwrap();
            let (mut a, mut b) = (Detections::new(), Detections::new());
            tract.detect(&rgb, [w, h], &params, &mut a).unwrap();
            onnx.detect(&rgb, [w, h], &params, &mut b).unwrap();
            let (ra, rb) = (tract.raw_output(), onnx.raw_output());
            assert_eq!(ra.len(), rb.len());
            let worst = ra
                .iter()
                .zip(rb)
                .map(|(x, y)| (x - y).abs() / x.abs().max(1.0))
                .fold(0.0f32, f32::max);
            assert!(
                worst < 1e-3,
                "{model} frame {frame}: raw outputs differ by {worst}"
            );
            same_boxes(&format!("{model} frame {frame}"), &a, &b);
            compared += a.len();
        }
    }
    assert!(
        compared > 50,
        "{compared} boxes compared: too few to mean anything"
    );
}

#[test]
fn a_clone_runs_on_another_thread_while_the_original_runs() {
    let Some(lib) = library() else { return };
    let path = root().join("models/yolov5n-cbg-sim-352x288.onnx");
    let model = Model::load_with(&path, None, None, &ort(&lib, &["cpu"])).unwrap();
    let [w, h] = model.input_size().map(|v| v as usize);
    let input = vec![0.5f32; 3 * w * h];
    let mut want = Vec::new();
    model.run(&input, &mut want).unwrap();
    std::thread::scope(|s| {
        let runs: Vec<_> = (0..2)
            .map(|_| {
                let (m, input) = (model.clone(), &input);
                s.spawn(move || {
                    let mut out = Vec::new();
                    for _ in 0..3 {
                        m.run(input, &mut out).unwrap();
                    }
                    out
                })
            })
            .collect();
        for r in runs {
            assert_eq!(r.join().unwrap(), want);
        }
    });
}

#[test]
fn a_missing_library_or_provider_is_an_error_that_says_so() {
    let Some(lib) = library() else { return };
    let path = root().join("models/yolov5n-cbg-sim-352x288.onnx");
    // This process has loaded `lib` (or will): another library is refused by name.
    let _ = Model::load_with(&path, None, None, &ort(&lib, &["cpu"])).unwrap();
    let e = Model::load_with(
        &path,
        None,
        None,
        &ort(Path::new("/nowhere/libort.so"), &["cpu"]),
    )
    .unwrap_err();
    assert!(matches!(e, ModelError::Load { .. }));
    assert!(e.to_string().contains("/nowhere/libort.so"), "{e}");
    // No GPU here, and the CPU wheel has no CUDA provider: an error, not a quiet fall-back.
    if std::env::var_os("TEABUD_HAS_CUDA").is_none() {
        let e = Model::load_with(&path, None, None, &ort(&lib, &["cuda"])).unwrap_err();
        assert!(e.to_string().to_lowercase().contains("cuda"), "{e}");
    }
    // A provider onnxruntime has no name for is refused by name, not run on the CPU.
    let e = Model::load_with(&path, None, None, &ort(&lib, &["gpu"])).unwrap_err();
    assert!(e.to_string().contains("\"gpu\""), "{e}");
}
