//! Mutation fuzzing of every reader of outside input, on stable Rust: each target's valid
//! seeds (shipped files) are mutated by a seeded generator (bit flips, special bytes, cut,
//! spliced and duplicated spans, numbers replaced by extreme ones) and parsed; a parser may
//! refuse an input, never panic, abort or hang. Deterministic: the same count gives the same
//! inputs on any machine. `TEABUD_FUZZ_ITERS` sets the mutations per target (default 200;
//! CI runs more).

use std::io::Cursor;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn iterations() -> usize {
    std::env::var("TEABUD_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200)
}

/// Numbers a hostile file would put where a count, a size or a value goes.
const EXTREMES: [&str; 8] = [
    "18446744073709551615",
    "1000000000000",
    "4294967296",
    "-1",
    "1e300",
    "1e-46",
    "nan",
    "0",
];

/// One mutation of `seed`.
fn mutate(seed: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..rng.random_range(1..4) {
        if b.is_empty() {
            b.push(rng.random());
        }
        let n = b.len();
        match rng.random_range(0..7) {
            0 => {
                let i = rng.random_range(0..n);
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 => {
                let i = rng.random_range(0..n);
                b[i] = [0u8, 0xff, 0x7f, 0x80, b'\n', b' '][rng.random_range(0..6)];
            }
            2 => b.truncate(rng.random_range(0..n)),
            3 => {
                let (i, len) = (rng.random_range(0..n), rng.random_range(1..64));
                b.drain(i..(i + len).min(n));
            }
            4 => {
                let (i, len) = (rng.random_range(0..n), rng.random_range(1..256));
                let span: Vec<u8> = b[i..(i + len).min(n)].to_vec();
                let at = rng.random_range(0..b.len());
                b.splice(at..at, span);
            }
            5 => {
                // A run of digits replaced by an extreme number.
                let start = rng.random_range(0..n);
                if let Some(i) = (start..n).find(|&i| b[i].is_ascii_digit()) {
                    let j = (i..n).find(|&j| !b[j].is_ascii_digit()).unwrap_or(n);
                    let x = EXTREMES[rng.random_range(0..EXTREMES.len())];
                    b.splice(i..j, x.bytes());
                }
            }
            _ => {
                // Four bytes set to a large little- or big-endian integer (a binary count).
                if n >= 4 {
                    let i = rng.random_range(0..n - 3);
                    let v: u32 =
                        [u32::MAX, 0x7fff_ffff, 0x0100_0000, 65_536][rng.random_range(0..4)];
                    let bytes = if rng.random() {
                        v.to_le_bytes()
                    } else {
                        v.to_be_bytes()
                    };
                    b[i..i + 4].copy_from_slice(&bytes);
                }
            }
        }
    }
    b
}

/// Runs `parse` on `iterations()` mutations of each seed; returns the panics, naming the
/// seed file and the mutation's number (rerun with the same count to see it again).
fn fuzz(name: &str, seeds: &[PathBuf], mut parse: impl FnMut(&[u8])) {
    let mut failures = Vec::new();
    let n = iterations();
    for (si, seed_path) in seeds.iter().enumerate() {
        let seed = std::fs::read(seed_path).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0xF022 + si as u64);
        for k in 0..n {
            let input = mutate(&seed, &mut rng);
            if let Err(e) = catch_unwind(AssertUnwindSafe(|| parse(&input))) {
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                failures.push(format!("{} mutation {k}: {msg}", seed_path.display()));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{name}: {} of {} inputs panicked:\n{}",
        failures.len(),
        n * seeds.len(),
        failures.join("\n")
    );
    eprintln!(
        "fuzz {name}: {} inputs from {} seed(s), none panicked",
        n * seeds.len(),
        seeds.len()
    );
}

/// Reads up to a few frames of a recording opened from `path`.
fn read_some(path: &Path) {
    if let Ok(mut src) = teabud::source::open(path) {
        for _ in 0..4 {
            match src.next_frame() {
                Some(Ok(_)) => {}
                _ => break,
            }
        }
    }
}

#[test]
fn ply_parser() {
    let seeds = [
        root().join("samples/clouds/cloud_00000.ply"),
        root().join("tests/fixtures/open3d_ascii.ply"),
        root().join("tests/fixtures/open3d_binary.ply"),
    ];
    fuzz("ply", &seeds, |b| {
        let _ = teabud::cloud::ply::parse(b);
    });
}

#[test]
fn config_parser() {
    let dir = tempfile::tempdir().unwrap();
    let seed = dir.path().join("teabud.toml");
    std::fs::write(&seed, teabud::config::default_toml()).unwrap();
    fuzz("config", &[seed], |b| {
        let _ = teabud::config::Config::parse(&String::from_utf8_lossy(b));
    });
}

#[test]
fn png_and_jpeg_decoders() {
    let seeds = [
        root().join("tests/fixtures/realsense/d435_depth.png"),
        root().join("samples/field/000000.depth.png"),
    ];
    fuzz("png", &seeds, |b| {
        if let Ok(p) = teabud::source::image::decode_png(Cursor::new(b)) {
            let _ = p.into_depth();
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.jpg");
    let seeds = [root().join("tests/fixtures/two_blocks_16x8.jpg")];
    fuzz("jpeg", &seeds, |b| {
        std::fs::write(&path, b).unwrap();
        let _ = teabud::source::image::read_rgb_image(&path);
    });
}

/// A directory recording with its camera.json or its frames.jsonl mutated.
#[test]
fn directory_recording_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir(&rec).unwrap();
    let sample = root().join("samples/field");
    for f in std::fs::read_dir(&sample).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, rec.join(f.file_name().unwrap())).unwrap();
    }
    for file in ["camera.json", "frames.jsonl"] {
        let original = std::fs::read(sample.join(file)).unwrap();
        fuzz(file, &[sample.join(file)], |b| {
            std::fs::write(rec.join(file), b).unwrap();
            read_some(&rec);
        });
        std::fs::write(rec.join(file), original).unwrap();
    }
}

/// ROS 1 bag and ROS 2 .db3 recordings, their bytes mutated.
#[test]
fn bag_and_db3_recordings() {
    let dir = tempfile::tempdir().unwrap();
    for (name, seed) in [
        (
            "x.bag",
            "tests/fixtures/realsense/single_depth_color_640x480.bag",
        ),
        ("x.db3", "tests/fixtures/realsense/sw_device.db3"),
    ] {
        let path = dir.path().join(name);
        // Fewer mutations: each parses a whole recording.
        let seeds = [root().join(seed)];
        fuzz(name, &seeds, |b| {
            std::fs::write(&path, b).unwrap();
            read_some(&path);
        });
    }
}
