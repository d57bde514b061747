//! Recordings: the real D435 bag read natively against an independent decode (rosbags) and
//! librealsense's own values, the directory format round trip, and damaged files.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;
use teabud::source::camera_file::CameraFile;
use teabud::source::dir::{DirSource, DirWriter};
use teabud::source::{FrameSource, RgbdFrame, open};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/realsense");

fn bag() -> PathBuf {
    Path::new(DIR).join("single_depth_color_640x480.bag")
}

#[derive(Deserialize)]
struct Reference {
    images: Vec<RefImage>,
    depth_units: f32,
}

#[derive(Deserialize)]
struct RefImage {
    stream: String,
    stamp_ms: f64,
    width: u32,
    height: u32,
    checksum: String,
}

/// The reference script's checksum: h = h * 31 + byte (mod 2^64).
fn checksum(bytes: impl IntoIterator<Item = u8>) -> String {
    let h = bytes
        .into_iter()
        .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(u64::from(b)));
    format!("{h:016x}")
}

fn depth_checksum(f: &RgbdFrame) -> String {
    checksum(f.depth.iter().flat_map(|d| d.to_le_bytes()))
}

fn all_frames(src: &mut dyn FrameSource) -> Vec<RgbdFrame> {
    std::iter::from_fn(|| src.next_frame())
        .map(|f| f.expect("frame"))
        .collect()
}

#[test]
fn the_real_d435_bag_equals_an_independent_decode_and_the_sdk() {
    let reference: Reference = serde_json::from_str(
        &std::fs::read_to_string(Path::new(DIR).join("d435_bag_reference.json")).unwrap(),
    )
    .unwrap();
    let sdk = CameraFile::load(Path::new(DIR).join("d435_camera.json")).unwrap();
    let mut src = open(bag()).unwrap();
    let info = src.info().clone();
    assert_eq!(info.kind, "bag");
    // Exact intrinsics and depth unit, as librealsense reports them.
    assert_eq!(info.depth, sdk.depth);
    assert_eq!(info.color, Some(sdk.color));
    assert_eq!(info.depth_scale, sdk.depth_scale);
    assert_eq!(info.depth_scale, reference.depth_units);
    for (a, b) in info
        .depth_to_color
        .rotation
        .iter()
        .zip(&sdk.depth_to_color.rotation)
    {
        assert!(
            (a - b).abs() < 1e-6,
            "rotation {:?} vs SDK {:?}",
            info.depth_to_color.rotation,
            sdk.depth_to_color.rotation
        );
    }
    for (a, b) in info
        .depth_to_color
        .translation
        .iter()
        .zip(&sdk.depth_to_color.translation)
    {
        assert!((a - b).abs() < 1e-7);
    }
    assert!(!info.aligned);

    let frames = all_frames(src.as_mut());
    let depth_refs: Vec<&RefImage> = reference
        .images
        .iter()
        .filter(|i| i.stream == "depth")
        .collect();
    let color_refs: Vec<&RefImage> = reference
        .images
        .iter()
        .filter(|i| i.stream == "color")
        .collect();
    assert_eq!(
        (frames.len(), depth_refs.len(), color_refs.len()),
        (2, 2, 1)
    );
    for (f, r) in frames.iter().zip(&depth_refs) {
        assert_eq!(
            (f.depth_intrinsics.width, f.depth_intrinsics.height),
            (r.width, r.height)
        );
        assert_eq!(f.depth_timestamp_ms, r.stamp_ms);
        assert_eq!(depth_checksum(f), r.checksum, "depth frame {}", f.seq);
        // The one colour frame is paired with both depth frames (nearest in time).
        let c = f.color.as_ref().expect("paired with colour");
        assert_eq!(checksum(c.rgb.iter().copied()), color_refs[0].checksum);
        assert_eq!(f.color_timestamp_ms, Some(color_refs[0].stamp_ms));
    }
    assert!(Arc::ptr_eq(
        frames[0].color.as_ref().unwrap(),
        frames[1].color.as_ref().unwrap()
    ));
    // The second depth frame is the one pyrealsense2 exported (tests/fixtures/realsense).
    let sdk_depth =
        teabud::source::image::read_depth_png(Path::new(DIR).join("d435_depth.png")).unwrap();
    assert_eq!(frames[1].depth, sdk_depth.data);
}

#[test]
fn a_bag_exported_to_a_directory_reads_back_unchanged() {
    let frames = all_frames(open(bag()).unwrap().as_mut());
    let info = open(bag()).unwrap().info().clone();
    let dir = tempfile::tempdir().unwrap();
    let camera = CameraFile::of(&info);
    let mut w = DirWriter::create(dir.path(), &camera).unwrap();
    for f in &frames {
        w.write(f).unwrap();
    }
    w.finish().unwrap();
    // One colour file for the two frames that share it.
    let colours = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".color.png")
        })
        .count();
    assert_eq!(colours, 1);
    let mut back = open(dir.path()).unwrap();
    assert_eq!(back.info().kind, "dir");
    assert_eq!(back.info().depth, info.depth);
    let again = all_frames(back.as_mut());
    assert_eq!(again, frames);
    assert_eq!(DirSource::open(dir.path()).unwrap().len(), 2);
}

/// Every way of cutting or damaging the bag: never a panic; a cut file still gives every
/// frame whose bytes are all there.
#[test]
fn truncated_and_bit_flipped_bags_give_errors_not_panics() {
    let bytes = std::fs::read(bag()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.bag");
    let mut delivered = Vec::new();
    let cuts: Vec<usize> = (0..=200)
        .map(|k| bytes.len() * k / 200)
        .chain([13, 14, 100, 4000, 4100])
        .collect();
    for &cut in &cuts {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let mut n = 0;
        let mut errors = 0;
        if let Ok(mut src) = open(&path) {
            while let Some(f) = src.next_frame() {
                match f {
                    Ok(_) => n += 1,
                    Err(e) => {
                        errors += 1;
                        let msg = e.to_string();
                        assert!(msg.contains("cut.bag"), "{msg}");
                    }
                }
                assert!(errors <= 1, "one error ends the recording");
            }
        }
        delivered.push((cut, n));
    }
    delivered.sort();
    // More bytes never give fewer frames, the whole file gives both, and a file cut in its
    // second chunk still gives the frames of the first.
    assert!(
        delivered.windows(2).all(|w| w[0].1 <= w[1].1),
        "{delivered:?}"
    );
    assert_eq!(delivered.last().unwrap().1, 2);
    assert!(
        delivered
            .iter()
            .any(|&(cut, n)| n >= 1 && cut < bytes.len()),
        "{delivered:?}"
    );

    let mut state = 0x2545_f491_4f6c_dd1du64;
    for _ in 0..300 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let mut damaged = bytes.clone();
        let at = (state % bytes.len() as u64) as usize;
        damaged[at] ^= 1 << (state >> 61);
        std::fs::write(&path, &damaged).unwrap();
        if let Ok(mut src) = open(&path) {
            for f in std::iter::from_fn(|| src.next_frame()).take(10) {
                let _ = f;
            }
        }
    }
}

/// The fixture's chunks re-written plain and BZ2-compressed (it is LZ4): the same frames.
#[test]
fn plain_and_bz2_chunks_read_like_lz4_ones() {
    use std::io::{Read, Write};
    let bytes = std::fs::read(bag()).unwrap();
    let original = all_frames(open(bag()).unwrap().as_mut());
    let dir = tempfile::tempdir().unwrap();
    for compression in ["none", "bz2"] {
        let mut out = bytes[..13].to_vec();
        let mut i = 13;
        while i < bytes.len() {
            let u32_at =
                |k: usize| u32::from_le_bytes(bytes[k..k + 4].try_into().unwrap()) as usize;
            let hl = u32_at(i);
            let header = &bytes[i + 4..i + 4 + hl];
            let dl = u32_at(i + 4 + hl);
            let data = &bytes[i + 8 + hl..i + 8 + hl + dl];
            i += 8 + hl + dl;
            let fields = parse(header);
            if fields.iter().any(|(k, v)| k == b"op" && v == &[5]) {
                let mut plain = Vec::new();
                lz4_flex::frame::FrameDecoder::new(data)
                    .read_to_end(&mut plain)
                    .unwrap();
                let stored = if compression == "none" {
                    plain.clone()
                } else {
                    let mut enc =
                        bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::fast());
                    enc.write_all(&plain).unwrap();
                    enc.finish().unwrap()
                };
                let mut h = Vec::new();
                for (k, v) in &fields {
                    let v: Vec<u8> = if k == b"compression" {
                        compression.as_bytes().to_vec()
                    } else {
                        v.clone()
                    };
                    h.extend_from_slice(&((k.len() + 1 + v.len()) as u32).to_le_bytes());
                    h.extend_from_slice(k);
                    h.push(b'=');
                    h.extend_from_slice(&v);
                }
                out.extend_from_slice(&(h.len() as u32).to_le_bytes());
                out.extend_from_slice(&h);
                out.extend_from_slice(&(stored.len() as u32).to_le_bytes());
                out.extend_from_slice(&stored);
            } else {
                out.extend_from_slice(&bytes[i - (8 + hl + dl)..i]);
            }
        }
        let path = dir.path().join(format!("{compression}.bag"));
        std::fs::write(&path, &out).unwrap();
        assert_eq!(
            all_frames(open(&path).unwrap().as_mut()),
            original,
            "{compression} chunks"
        );
    }
}

fn parse(header: &[u8]) -> Vec<(Vec<u8>, Vec<u8>)> {
    let mut fields = Vec::new();
    let mut i = 0;
    while i < header.len() {
        let n = u32::from_le_bytes(header[i..i + 4].try_into().unwrap()) as usize;
        let f = &header[i + 4..i + 4 + n];
        let eq = f.iter().position(|&b| b == b'=').unwrap();
        fields.push((f[..eq].to_vec(), f[eq + 1..].to_vec()));
        i += 4 + n;
    }
    fields
}

#[derive(Deserialize)]
struct SwReference {
    depth: teabud::cloud::camera::Intrinsics,
    color: teabud::cloud::camera::Intrinsics,
    depth_scale: f32,
    depth_to_color: teabud::cloud::camera::Extrinsics,
    frames: SwFrames,
}

#[derive(Deserialize)]
struct SwFrames {
    depth: Vec<SwFrame>,
    color: Vec<SwFrame>,
}

#[derive(Deserialize)]
struct SwFrame {
    timestamp_ms: f64,
    pixels: Vec<u32>,
}

/// A .db3 the real SDK wrote (`tools/make_db3_fixture.py`: pyrealsense2 2.59 software device
/// and rs.recorder): identical pixels, intrinsics, timestamps; extrinsics within f32.
#[test]
fn a_db3_written_by_the_sdk_reads_back_with_identical_pixels() {
    let r: SwReference = serde_json::from_str(
        &std::fs::read_to_string(Path::new(DIR).join("sw_device_reference.json")).unwrap(),
    )
    .unwrap();
    let path = Path::new(DIR).join("sw_device.db3");
    let mut src = open(&path).unwrap();
    let info = src.info().clone();
    assert_eq!(info.kind, "db3");
    assert_eq!(info.depth, r.depth);
    assert_eq!(info.color, Some(r.color));
    assert_eq!(info.depth_scale, r.depth_scale);
    for (a, b) in info
        .depth_to_color
        .rotation
        .iter()
        .zip(&r.depth_to_color.rotation)
    {
        assert!(
            (a - b).abs() < 2e-6,
            "{:?} vs {:?}",
            info.depth_to_color,
            r.depth_to_color
        );
    }
    for (a, b) in info
        .depth_to_color
        .translation
        .iter()
        .zip(&r.depth_to_color.translation)
    {
        assert!(
            (a - b).abs() < 1e-6,
            "{:?} vs {:?}",
            info.depth_to_color,
            r.depth_to_color
        );
    }
    let frames = all_frames(src.as_mut());
    assert_eq!(frames.len(), r.frames.depth.len());
    for (k, (f, want)) in frames.iter().zip(&r.frames.depth).enumerate() {
        assert_eq!(f.depth_timestamp_ms, want.timestamp_ms);
        let want_px: Vec<u16> = want.pixels.iter().map(|&p| p as u16).collect();
        assert_eq!(f.depth, want_px, "depth frame {k}");
        let c = f.color.as_ref().expect("colour");
        assert_eq!(f.color_timestamp_ms, Some(r.frames.color[k].timestamp_ms));
        let want_rgb: Vec<u8> = r.frames.color[k].pixels.iter().map(|&p| p as u8).collect();
        assert_eq!(c.rgb, want_rgb, "colour frame {k}");
    }
}

#[test]
fn damaged_db3_files_give_errors_not_panics() {
    let bytes = std::fs::read(Path::new(DIR).join("sw_device.db3")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.db3");
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let cuts = (1..40).map(|k| bytes.len() * k / 40);
    let flips = (0..120).map(|_| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    });
    let mut variants: Vec<Vec<u8>> = cuts.map(|c| bytes[..c].to_vec()).collect();
    for s in flips.collect::<Vec<_>>() {
        let mut d = bytes.clone();
        let at = (s % d.len() as u64) as usize;
        d[at] ^= 1 << (s >> 61);
        variants.push(d);
    }
    for v in variants {
        std::fs::write(&path, &v).unwrap();
        if let Ok(mut src) = open(&path) {
            for f in std::iter::from_fn(|| src.next_frame()).take(10) {
                if let Err(e) = f {
                    assert!(e.to_string().contains("damaged.db3"), "{e}");
                }
            }
        }
    }
}

#[test]
fn a_db3_exported_to_a_directory_reads_back_unchanged() {
    let path = Path::new(DIR).join("sw_device.db3");
    let frames = all_frames(open(&path).unwrap().as_mut());
    let info = open(&path).unwrap().info().clone();
    let dir = tempfile::tempdir().unwrap();
    let camera = CameraFile::of(&info);
    let mut w = DirWriter::create(dir.path(), &camera).unwrap();
    frames.iter().for_each(|f| w.write(f).unwrap());
    w.finish().unwrap();
    assert_eq!(all_frames(open(dir.path()).unwrap().as_mut()), frames);
}

#[test]
fn a_damaged_directory_recording_names_the_file_and_line() {
    let frames = all_frames(open(bag()).unwrap().as_mut());
    let info = open(bag()).unwrap().info().clone();
    let dir = tempfile::tempdir().unwrap();
    let camera = CameraFile::of(&info);
    let mut w = DirWriter::create(dir.path(), &camera).unwrap();
    frames.iter().for_each(|f| w.write(f).unwrap());
    w.finish().unwrap();
    let index = dir.path().join("frames.jsonl");
    let text = std::fs::read_to_string(&index).unwrap();
    // A broken second line: the error names frames.jsonl, its byte offset and line.
    let first = text.lines().next().unwrap().len() + 1;
    std::fs::write(&index, format!("{}{{\"seq\": oops}}\n", &text[..first])).unwrap();
    let e = open(dir.path()).err().expect("an error").to_string();
    assert!(
        e.contains("frames.jsonl")
            && e.contains(&format!("at byte {first}"))
            && e.contains("line 2"),
        "{e}"
    );
    // A missing depth image: the first frame is still delivered, then the error names it.
    std::fs::write(&index, &text).unwrap();
    std::fs::remove_file(dir.path().join("000001.depth.png")).unwrap();
    let mut src = open(dir.path()).unwrap();
    assert!(src.next_frame().unwrap().is_ok());
    let e = src.next_frame().unwrap().unwrap_err().to_string();
    assert!(e.contains("000001.depth.png"), "{e}");
    // A camera.json with a bad value names the field.
    std::fs::write(
        dir.path().join("camera.json"),
        std::fs::read_to_string(dir.path().join("camera.json"))
            .unwrap()
            .replacen("\"depth_scale\": 0.001", "\"depth_scale\": -1", 1),
    )
    .unwrap();
    let e = open(dir.path()).err().expect("an error").to_string();
    assert!(
        e.contains("camera.json") && e.contains("depth_scale"),
        "{e}"
    );
}

#[test]
fn a_directory_recording_carries_each_frames_up_and_rejects_a_bad_one() {
    let mut frames = all_frames(open(bag()).unwrap().as_mut());
    let info = open(bag()).unwrap().info().clone();
    assert!(frames.iter().all(|f| f.up.is_none()), "a bag carries no up");
    let up = [0.0, -0.6, -0.8];
    frames[0].up = Some(up);
    let dir = tempfile::tempdir().unwrap();
    let mut w = DirWriter::create(dir.path(), &CameraFile::of(&info)).unwrap();
    frames.iter().for_each(|f| w.write(f).unwrap());
    w.finish().unwrap();
    let back = all_frames(open(dir.path()).unwrap().as_mut());
    assert_eq!(back[0].up, Some(up));
    assert_eq!(back[1].up, None);
    let index = dir.path().join("frames.jsonl");
    let text = std::fs::read_to_string(&index).unwrap();
    assert!(!text.lines().nth(1).unwrap().contains("up"), "{text}");
    // Not a unit vector: the error names the file, the line and the field.
    std::fs::write(&index, text.replacen("[0.0,-0.6,-0.8]", "[0.0,0.0,0.0]", 1)).unwrap();
    let e = open(dir.path()).err().expect("an error").to_string();
    assert!(
        e.contains("frames.jsonl") && e.contains("line 1") && e.contains("`up`"),
        "{e}"
    );
}
