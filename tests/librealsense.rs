//! The real D435 recording (`tests/fixtures/realsense/single_depth_color_640x480.bag`) and the
//! ROS 2 bag fixture (`sw_device.db3`)
//! played through librealsense itself (feature `realsense`: `PlaybackSource`, librealsense's
//! rosbag reader and align block) against teabud's native reader (`teabud::source::open`).
//!
//! Raw depth is compared with raw depth and colour with colour, pixel for pixel; intrinsics
//! within 1e-4, the depth unit and the extrinsics exactly as the device wrote them; the
//! timestamps within 1 µs. librealsense's aligned depth is compared with the native
//! software alignment (`RgbdFrame::align_to_color`, SSE variant on x86, the one
//! `tests/realsense.rs` holds bit-exact to librealsense): equal in every pixel.
//!
//! Run with a librealsense2 that pkg-config finds (CI: `tools/realsense_from_wheel.sh`):
//! `cargo test --features realsense --test librealsense`.
#![cfg(feature = "realsense")]

use teabud::cloud::align::Aligner;
use teabud::cloud::camera::Intrinsics;
use teabud::source::realsense::PlaybackSource;
use teabud::source::{FrameSource, RgbdFrame, open};

const BAG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/realsense/single_depth_color_640x480.bag"
);

fn frames(mut src: Box<dyn FrameSource>) -> Vec<RgbdFrame> {
    let mut out = Vec::new();
    while let Some(f) = src.next_frame() {
        out.push(f.unwrap());
    }
    out
}

fn assert_intrinsics_close(a: &Intrinsics, b: &Intrinsics, what: &str) {
    assert_eq!(
        (a.width, a.height, a.model),
        (b.width, b.height, b.model),
        "{what}"
    );
    for (x, y) in [(a.fx, b.fx), (a.fy, b.fy), (a.ppx, b.ppx), (a.ppy, b.ppy)]
        .into_iter()
        .chain(a.coeffs.into_iter().zip(b.coeffs))
    {
        assert!((x - y).abs() <= 1e-4, "{what}: {a:?} vs {b:?}");
    }
}

/// Pairs each librealsense frame with the native frame of the same depth timestamp.
fn paired<'a>(
    sdk: &'a [RgbdFrame],
    native: &'a [RgbdFrame],
) -> Vec<(&'a RgbdFrame, &'a RgbdFrame)> {
    sdk.iter()
        .map(|s| {
            let n = native
                .iter()
                .find(|n| (n.depth_timestamp_ms - s.depth_timestamp_ms).abs() < 1e-3)
                .unwrap_or_else(|| {
                    panic!(
                        "librealsense frame at {} ms has no native frame (native: {:?})",
                        s.depth_timestamp_ms,
                        native
                            .iter()
                            .map(|n| n.depth_timestamp_ms)
                            .collect::<Vec<_>>()
                    )
                });
            (s, n)
        })
        .collect()
}

const DB3: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/realsense/sw_device.db3"
);

#[test]
fn raw_playback_equals_the_native_reader() {
    raw_playback_equals_native(BAG);
}

/// The ROS 2 bag librealsense 2.59 writes (`tools/make_db3_fixture.py`), through its reader
/// and ours.
#[test]
fn raw_db3_playback_equals_the_native_reader() {
    raw_playback_equals_native(DB3);
}

fn raw_playback_equals_native(path: &str) {
    let native_src = open(path).unwrap();
    let native_info = native_src.info().clone();
    let native = frames(native_src);
    let sdk_src = PlaybackSource::open(path, false).unwrap();
    let info = sdk_src.info().clone();
    let sdk = frames(Box::new(sdk_src));
    eprintln!(
        "native: {} frames at {:?} ms; librealsense: {} frames at {:?} ms (colour {:?})",
        native.len(),
        native
            .iter()
            .map(|f| f.depth_timestamp_ms)
            .collect::<Vec<_>>(),
        sdk.len(),
        sdk.iter().map(|f| f.depth_timestamp_ms).collect::<Vec<_>>(),
        sdk.iter().map(|f| f.color_timestamp_ms).collect::<Vec<_>>(),
    );

    assert!(!info.aligned && !native_info.aligned);
    assert_intrinsics_close(&info.depth, &native_info.depth, "depth intrinsics");
    assert_intrinsics_close(
        info.color.as_ref().unwrap(),
        native_info.color.as_ref().unwrap(),
        "colour intrinsics",
    );
    assert!((info.depth_scale - native_info.depth_scale).abs() < 1e-9);
    for (a, b) in info
        .depth_to_color
        .rotation
        .iter()
        .chain(&info.depth_to_color.translation)
        .zip(
            native_info
                .depth_to_color
                .rotation
                .iter()
                .chain(&native_info.depth_to_color.translation),
        )
    {
        assert!(
            (a - b).abs() <= 1e-6,
            "extrinsics {:?} vs {:?}",
            info.depth_to_color,
            native_info.depth_to_color
        );
    }

    assert!(!sdk.is_empty());
    // Depth by depth timestamp, colour by colour timestamp: librealsense's syncer may pair a
    // depth frame with the previous colour frame (it differs from run to run on the db3).
    for (s, n) in paired(&sdk, &native) {
        assert_eq!(s.depth.len(), n.depth.len());
        let differing = s.depth.iter().zip(&n.depth).filter(|(a, b)| a != b).count();
        assert_eq!(
            differing, 0,
            "depth at {} ms differs in {differing} pixels",
            s.depth_timestamp_ms
        );
        assert_eq!(s.depth_scale, n.depth_scale);
    }
    for s in &sdk {
        let (sc, st) = (s.color.as_ref().unwrap(), s.color_timestamp_ms.unwrap());
        let n = native
            .iter()
            .find(|n| n.color_timestamp_ms.is_some_and(|t| (t - st).abs() < 1e-3))
            .unwrap_or_else(|| panic!("librealsense colour at {st} ms has no native frame"));
        let nc = n.color.as_ref().unwrap();
        assert_eq!((sc.width, sc.height), (nc.width, nc.height));
        assert!(sc.rgb == nc.rgb, "colour at {st} ms differs");
    }
}

#[test]
fn aligned_playback_equals_the_native_software_alignment() {
    let mut native = frames(open(BAG).unwrap());
    let mut aligner = Aligner::new();
    for f in &mut native {
        f.align_to_color(&mut aligner).unwrap();
    }
    let sdk_src = PlaybackSource::open(BAG, true).unwrap();
    let info = sdk_src.info().clone();
    assert!(info.aligned);
    let sdk = frames(Box::new(sdk_src));
    assert!(!sdk.is_empty());
    for (s, n) in paired(&sdk, &native) {
        assert!(s.aligned && n.aligned);
        assert_intrinsics_close(
            &s.depth_intrinsics,
            &n.depth_intrinsics,
            "aligned intrinsics",
        );
        let differing = s.depth.iter().zip(&n.depth).filter(|(a, b)| a != b).count();
        let valid = s.depth.iter().filter(|&&d| d != 0).count();
        eprintln!(
            "aligned depth at {} ms: {differing} of {} pixels differ ({valid} valid)",
            s.depth_timestamp_ms,
            s.depth.len()
        );
        assert_eq!(differing, 0);
    }
}

#[test]
fn a_missing_file_is_a_clear_error() {
    let e = PlaybackSource::open("/nonexistent/x.bag", false)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("/nonexistent/x.bag"), "{e}");
}

#[test]
fn opening_the_camera_without_one_is_a_clear_error() {
    // CI has no camera: one try to open it must fail with an error saying so (no panic).
    // With a camera plugged in it opens and delivers a frame.
    use teabud::source::live::Device;
    let mut camera = teabud::source::realsense::RealsenseCamera::new(&Default::default()).unwrap();
    match camera.open() {
        Err(e) => {
            let e = e.to_string();
            assert!(e.contains("no RealSense camera connected"), "{e}");
        }
        Ok(()) => assert!(camera.read().unwrap().is_some()),
    }
}
