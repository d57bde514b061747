//! PLY files written by the real Open3D (0.20, `tools/make_open3d_ply.py`) load with the
//! points Open3D was given: binary doubles with normals and colours, ASCII, and a mesh with
//! a face element.

use std::path::Path;

use teabud::cloud::ply;

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

#[test]
fn open3d_files_load_with_their_points() {
    let text = std::fs::read_to_string(fixture("open3d_points.txt")).unwrap();
    let want: Vec<[f32; 3]> = text
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|w| w.parse().unwrap()).collect();
            [v[0] as f32, v[1] as f32, v[2] as f32]
        })
        .collect();
    assert_eq!(want.len(), 50);
    for f in ["open3d_binary.ply", "open3d_ascii.ply", "open3d_mesh.ply"] {
        let got = ply::read(fixture(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(got.points.len(), want.len(), "{f}");
        for (g, w) in got.points.iter().zip(&want) {
            for k in 0..3 {
                // ASCII holds the doubles to some digits; binary holds them exactly.
                assert!((g[k] - w[k]).abs() <= 1e-6, "{f}: {g:?} vs {w:?}");
            }
        }
    }
}
