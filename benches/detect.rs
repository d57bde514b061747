//! Detection with the shipped model on a frame of the sample: the decoding of one view, the
//! fusion of two (mirror TTA), and the whole detection with one view and with both views
//! in turn (the service runs the mirrored view on a thread of its own).
//!
//! `cargo bench --bench detect`

use std::path::Path;

use divan::{Bencher, black_box};
use teabud::detect::tta::{mirror_input, unmirror_output};
use teabud::detect::{DecodeParams, Decoder, Detections, Detector, Fuser, Model};
use teabud::source::image::read_rgb_png;

fn main() {
    divan::main();
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The default model and the sample's second frame.
fn setup() -> (Detector, (u32, u32, Vec<u8>)) {
    let path = teabud::config::Config::default().detect.model;
    let model = Model::load(root().join(path), None, None).expect("the shipped model");
    let image = read_rgb_png(root().join("samples/field/000001.color.png")).expect("frame");
    (Detector::new(model), image)
}

/// The raw outputs of both views (the mirrored one mapped back), with the model.
fn raw_views() -> (Model, Vec<f32>, Vec<f32>) {
    let (mut d, (w, h, rgb)) = setup();
    d.prepare(&rgb, [w, h]);
    d.run().expect("inference");
    let own = d.raw_output().to_vec();
    let model = d.model().clone();
    let mut input = Vec::new();
    mirror_input(d.input_tensor(), model.input_size(), &mut input);
    let mut mirrored = Vec::new();
    model.run(&input, &mut mirrored).expect("inference");
    unmirror_output(&mut mirrored, model.output_shape(), model.input_size()[0]);
    (model, own, mirrored)
}

#[divan::bench]
fn decode_one_view(b: Bencher) {
    let (model, own, _) = raw_views();
    let params = DecodeParams {
        confidence: 0.25,
        mirror: false,
        ..DecodeParams::default()
    };
    let mut decoder = Decoder::new();
    let mut out = Detections::new();
    b.bench_local(|| {
        decoder.decode(black_box(&own), model.output_shape(), &params, &mut out);
        out.len()
    });
}

#[divan::bench]
fn fuse_two_views(b: Bencher) {
    let (model, own, mirrored) = raw_views();
    let params = DecodeParams::default();
    let (mut decoder, mut fuser) = (Decoder::new(), Fuser::new());
    let mut out = Detections::new();
    b.bench_local(|| {
        fuser.fuse(
            &mut decoder,
            black_box(&own),
            black_box(&mirrored),
            model.output_shape(),
            &params,
            &mut out,
        );
        out.len()
    });
}

#[divan::bench(sample_count = 20)]
fn detect_one_view(b: Bencher) {
    let (mut d, (w, h, rgb)) = setup();
    let params = DecodeParams {
        confidence: 0.25,
        mirror: false,
        ..DecodeParams::default()
    };
    let mut out = Detections::new();
    b.bench_local(|| {
        d.detect(black_box(&rgb), [w, h], &params, &mut out)
            .expect("inference");
        out.len()
    });
}

#[divan::bench(sample_count = 20)]
fn detect_both_views_in_turn(b: Bencher) {
    let (mut d, (w, h, rgb)) = setup();
    let params = DecodeParams::default();
    let mut out = Detections::new();
    b.bench_local(|| {
        d.detect(black_box(&rgb), [w, h], &params, &mut out)
            .expect("inference");
        out.len()
    });
}
