//! The camera model and the software alignment against librealsense's own answers
//! (`tests/fixtures/realsense/`, written by `tools/make_realsense_fixtures.py` with
//! pyrealsense2), on the real D435 recording in `tests/fixtures/realsense/`.

use std::path::Path;

use serde::Deserialize;
use teabud::cloud::align::{AlignVariant, Aligner};
use teabud::cloud::camera::{Distortion, Extrinsics, Intrinsics};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/realsense");

#[derive(Deserialize)]
struct Projection {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    intrinsics: Intrinsics,
    samples: Vec<Sample>,
}

#[derive(Deserialize)]
struct Sample {
    pixel: [f32; 2],
    depth: f32,
    point: [f32; 3],
    reprojected: [f32; 2],
}

#[derive(Deserialize)]
struct Camera {
    depth_scale: f32,
    depth: Intrinsics,
    color: Intrinsics,
    depth_to_color: Extrinsics,
    aligned_intrinsics: Intrinsics,
}

fn read_png_u16(name: &str) -> (u32, u32, Vec<u16>) {
    let file = std::fs::File::open(Path::new(DIR).join(name)).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
    let data = buf[..info.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    (info.width, info.height, data)
}

#[test]
fn projection_equals_librealsense_for_every_model() {
    let p: Projection = serde_json::from_str(
        &std::fs::read_to_string(Path::new(DIR).join("projection.json")).unwrap(),
    )
    .unwrap();
    let models: Vec<Distortion> = p.cases.iter().map(|c| c.intrinsics.model).collect();
    assert_eq!(
        models,
        [
            Distortion::None,
            Distortion::BrownConrady,
            Distortion::InverseBrownConrady,
            Distortion::KannalaBrandt4
        ]
    );
    for case in &p.cases {
        let cam = case.intrinsics;
        let (mut worst_point, mut worst_sdk_pixel, mut worst_round_trip) = (0.0f32, 0.0f32, 0.0f32);
        for s in &case.samples {
            let point = cam.deproject(s.pixel, s.depth);
            for (ours, sdk) in point.iter().zip(&s.point) {
                worst_point = worst_point.max((ours - sdk).abs());
            }
            let px = cam.project(&s.point);
            let back = cam.project(&point);
            for a in 0..2 {
                worst_sdk_pixel = worst_sdk_pixel.max((px[a] - s.reprojected[a]).abs());
                worst_round_trip = worst_round_trip.max((back[a] - s.pixel[a]).abs());
            }
        }
        eprintln!(
            "{}: point {worst_point:e} m, pixel vs SDK {worst_sdk_pixel:e}, round trip {worst_round_trip:e} px",
            case.name
        );
        assert!(
            worst_point < 1e-6,
            "{}: deprojection differs from the SDK by {worst_point} m",
            case.name
        );
        assert!(
            worst_sdk_pixel < 1e-3,
            "{}: projection differs from the SDK by {worst_sdk_pixel} px",
            case.name
        );
        assert!(
            worst_round_trip < 0.01,
            "{}: pixel -> point -> pixel off by {worst_round_trip} px",
            case.name
        );
    }
}

#[test]
fn alignment_of_the_real_d435_recording_equals_the_sdk() {
    let cam: Camera = serde_json::from_str(
        &std::fs::read_to_string(Path::new(DIR).join("d435_camera.json")).unwrap(),
    )
    .unwrap();
    let (w, h, depth) = read_png_u16("d435_depth.png");
    assert_eq!((w, h), (cam.depth.width, cam.depth.height));
    let (_, _, reference) = read_png_u16("d435_aligned.png");
    // The SDK's aligned frame carries the colour stream's intrinsics.
    assert_eq!(cam.aligned_intrinsics, cam.color);

    let align = |variant| {
        let mut out = Vec::new();
        Aligner::with_variant(variant)
            .align(
                &depth,
                &cam.depth,
                cam.depth_scale,
                &cam.depth_to_color,
                &cam.color,
                &mut out,
            )
            .unwrap();
        assert_eq!(out.len(), cam.color.pixels());
        out
    };
    // The x86 SSE path of the SDK (what pyrealsense2 ran): bit for bit.
    let sse = align(AlignVariant::Sse);
    let differing = sse.iter().zip(&reference).filter(|(a, b)| a != b).count();
    assert_eq!(
        differing, 0,
        "SSE-variant alignment differs from librealsense's in {differing} pixels"
    );

    // The generic path (ARM builds) differs only where it drops a whole footprint that
    // leaves the image, which the SSE path clips: at the image border, where it has less
    // depth (a hole or a farther value), never more; inside the image only where the two
    // sum the rotation's terms in different orders and a corner lands on the other side of a
    // pixel edge by one f32 rounding.
    let out = align(AlignVariant::Reference);
    let (w, h) = (cam.color.width as usize, cam.color.height as usize);
    let (mut differing, mut interior) = (0, 0);
    for y in 0..h {
        for x in 0..w {
            let (ours, sdk) = (out[y * w + x], reference[y * w + x]);
            if ours == sdk {
                continue;
            }
            differing += 1;
            let border = x.min(y).min(w - 1 - x).min(h - 1 - y);
            if border < 3 {
                assert!(
                    ours == 0 || ours > sdk,
                    "reference variant has nearer depth at ({x}, {y})"
                );
            } else {
                interior += 1;
            }
        }
    }
    eprintln!(
        "reference variant: {differing} of {} pixels differ from the SDK, {interior} inside",
        out.len()
    );
    assert!(interior <= 10, "{interior} pixels differ inside the image");
}

#[test]
fn the_real_d435_frame_gives_clouds_at_the_border_and_no_cloud_in_holes() {
    use teabud::cloud::extract::{DepthView, ExtractParams, Extractor, NoCloud};
    use teabud::source::camera_file::CameraFile;
    let cam = CameraFile::load(Path::new(DIR).join("d435_camera.json")).unwrap();
    assert!(!cam.aligned);
    let (_, _, depth) = read_png_u16("d435_depth.png");
    let mut aligned = Vec::new();
    Aligner::new()
        .align(
            &depth,
            &cam.depth,
            cam.depth_scale,
            &cam.depth_to_color,
            &cam.color,
            &mut aligned,
        )
        .unwrap();
    // The office is 1.2-2 m away: widen the range and the radii for it.
    // (A box on a bare wall is all background surface, so that step is off.)
    let params = ExtractParams {
        max_depth_m: 3.0,
        behind_m: 0.2,
        background_tolerance_m: 0.0,
        ..ExtractParams::default()
    };
    let mut ex = Extractor::new();
    let mut out = Vec::new();
    let view = DepthView {
        data: &aligned,
        scale: cam.depth_scale,
        rgb: None,
        up: None,
    };
    // A box hanging over the top-left corner.
    let stats = ex
        .extract(
            view,
            &cam.color,
            [-30.0, -30.0, 60.0, 60.0],
            &params,
            &mut out,
        )
        .unwrap();
    assert_eq!(&stats.pixels_box[..2], &[0, 0]);
    assert!(out.len() >= 30 && out.len() <= 800);
    // A box over the frame's largest hole (aligned depth 0): a no-cloud result.
    let w = cam.color.width as usize;
    let (mut best, mut best_len) = ((0, 0), 0);
    for v in 0..cam.color.height as usize {
        let mut run = 0;
        for u in 0..w {
            run = if aligned[v * w + u] == 0 { run + 1 } else { 0 };
            if run > best_len {
                (best, best_len) = ((u + 1 - run, v), run);
            }
        }
    }
    assert!(best_len >= 4, "the frame has holes");
    let (u, v) = best;
    let hole = [
        u as f32 + 0.5,
        v as f32,
        (u + best_len) as f32 - 0.5,
        v as f32 + 1.0,
    ];
    let params = ExtractParams {
        box_margin: 0.0,
        ..params
    };
    assert!(
        matches!(
            ex.extract(view, &cam.color, hole, &params, &mut out),
            Err(NoCloud::NoDepth { .. })
        ),
        "{hole:?}"
    );
}
