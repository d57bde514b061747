//! Cloud extraction: the whole chain on a ~10 k-point synthetic detection (the box of
//! `tools/bench_extract.py`, which runs Open3D on the same box), its filters alone, every
//! true box of a rendered canopy frame with and without the colour step, and the software
//! alignment of the real D435 frame.
//!
//! `cargo bench --bench extract`

use divan::{Bencher, black_box};
use teabud::cloud::align::{AlignVariant, Aligner};
use teabud::cloud::dbscan::Dbscan;
use teabud::cloud::extract::{DepthView, ExtractParams, Extractor};
use teabud::cloud::radius::RadiusFilter;
use teabud::source::camera_file::CameraFile;
use teabud::source::image::read_depth_png;
use teabud::source::synth::boxes::{BoxScene, BoxSceneParams, box_scene};
use teabud::source::synth::scene::{Scene, SceneParams};

fn main() {
    divan::main();
}

/// The detection of seed 3 (shoots at 0.20-0.24 m) whose box holds nearest 10 000 valid
/// depth pixels, with the box margin off so that the box is the one measured.
fn ten_k_box() -> (BoxScene, ExtractParams) {
    let params = BoxSceneParams {
        distance_m: (0.2, 0.24),
        ..BoxSceneParams::default()
    };
    let scene = (0..40)
        .filter_map(|i| box_scene(3, i, &params))
        .min_by_key(|s| {
            let w = s.camera.width as usize;
            let [u0, v0, u1, v1] = s.detection.map(|c| c.round().max(0.0) as usize);
            let valid = (v0..v1.min(s.camera.height as usize))
                .flat_map(|v| (u0..u1.min(w)).map(move |u| v * w + u))
                .filter(|&k| s.depth[k] > 0)
                .count();
            valid.abs_diff(10_000)
        })
        .expect("scenes");
    (
        scene,
        ExtractParams {
            box_margin: 0.0,
            ..ExtractParams::default()
        },
    )
}

#[divan::bench]
fn chain_10k_box(bencher: Bencher) {
    let (scene, params) = ten_k_box();
    let mut ex = Extractor::new();
    let mut out = Vec::new();
    let view = DepthView {
        data: &scene.depth,
        scale: scene.depth_scale,
        rgb: None,
        up: None,
    };
    bencher.bench_local(|| {
        black_box(
            ex.extract(view, &scene.camera, scene.detection, &params, &mut out)
                .is_ok(),
        )
    });
}

/// Every true box of frame 0 of the recording of seed 1 (`samples/field`'s first frame),
/// the chain on depth alone and with the colour step.
#[divan::bench(args = ["depth", "colour"])]
fn chain_canopy_frame(bencher: Bencher, input: &str) {
    let params = SceneParams::default();
    let frame = Scene::new(1, 1, &params).render(0);
    let view = DepthView {
        data: &frame.depth,
        scale: params.depth_unit_m as f32,
        rgb: (input == "colour").then_some(frame.rgb.as_slice()),
        up: None,
    };
    let extract = ExtractParams::default();
    let mut ex = Extractor::new();
    let mut out = Vec::new();
    bencher.bench_local(|| {
        for b in &frame.buds {
            black_box(
                ex.extract(view, &params.camera, b.bbox, &extract, &mut out)
                    .is_ok(),
            );
        }
    });
}

/// The radius filter and DBSCAN on the points the chain hands them for that box.
#[divan::bench(args = ["radius", "dbscan"])]
fn filter_10k_box(bencher: Bencher, which: &str) {
    let (scene, params) = ten_k_box();
    let mut ex = Extractor::new();
    let mut out = Vec::new();
    let view = DepthView {
        data: &scene.depth,
        scale: scene.depth_scale,
        rgb: None,
        up: None,
    };
    let stats = ex
        .extract(view, &scene.camera, scene.detection, &params, &mut out)
        .expect("cloud");
    // The chain's input to the filters: every point in range (re-derived: pixels in range).
    let points: Vec<_> = {
        let w = scene.camera.width as usize;
        let [u0, v0, u1, v1] = stats.pixels_box.map(|c| c as usize);
        let lo = stats.near_depth_m - params.front_m;
        let hi = stats.near_depth_m + params.behind_m;
        (v0..v1)
            .flat_map(|v| (u0..u1).map(move |u| (u, v)))
            .filter_map(|(u, v)| {
                let z = f32::from(scene.depth[v * w + u]) * scene.depth_scale;
                (z > 0.0 && z >= lo - 1e-4 && z <= hi + 1e-4)
                    .then(|| scene.camera.deproject([u as f32, v as f32], z))
            })
            .collect()
    };
    let (mut keep, mut labels) = (Vec::new(), Vec::new());
    let (mut radius, mut dbscan) = (RadiusFilter::new(), Dbscan::new());
    match which {
        "radius" => bencher.bench_local(|| {
            radius.mask(
                &points,
                f64::from(stats.radius_m),
                params.radius_min_points,
                &mut keep,
            )
        }),
        _ => bencher.bench_local(|| {
            dbscan.run(
                &points,
                f64::from(stats.eps_m),
                params.dbscan_min_points,
                &mut labels,
            )
        }),
    }
}

#[divan::bench(args = [AlignVariant::Reference, AlignVariant::Sse])]
fn align_d435_frame(bencher: Bencher, variant: AlignVariant) {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/realsense");
    let cam = CameraFile::load(format!("{dir}/d435_camera.json")).expect("camera");
    let depth = read_depth_png(format!("{dir}/d435_depth.png")).expect("depth");
    let mut aligner = Aligner::with_variant(variant);
    let mut out = Vec::new();
    bencher.bench_local(|| {
        aligner
            .align(
                &depth.data,
                &cam.depth,
                cam.depth_scale,
                &cam.depth_to_color,
                &cam.color,
                &mut out,
            )
            .expect("sizes match")
    });
}
