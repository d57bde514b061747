//! The `teabud` command line as users and other tools meet it.

use std::path::Path;
use std::process::{Command, Output};

fn teabud(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teabud"))
        .args(args)
        .output()
        .expect("run teabud")
}

fn sample() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("samples/clouds/cloud_00000.ply")
        .display()
        .to_string()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object on stdout")
}

#[test]
fn pose_json_has_the_documented_fields() {
    for method in ["opvsm", "pca"] {
        let v = json(&teabud(&["pose", &sample(), "--method", method, "--json"]));
        for key in [
            "points_in",
            "points_used",
            "vertices",
            "origin",
            "rotation",
            "quaternion",
            "picking_point",
            "loss",
            "iterations",
            "truncated",
            "trimmed",
            "stem_support",
            "elapsed_ms",
        ] {
            assert!(v.get(key).is_some(), "{method}: missing {key}");
        }
        assert!(v["points_used"].as_u64().unwrap() <= 800);
        let r = &v["rotation"];
        let m: Vec<Vec<f64>> = (0..3)
            .map(|i| (0..3).map(|j| r[i][j].as_f64().unwrap()).collect())
            .collect();
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        assert!((det - 1.0).abs() < 1e-6, "{method}: det {det}");
        let q: Vec<f64> = (0..4)
            .map(|i| v["quaternion"][i].as_f64().unwrap())
            .collect();
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-9);
        if method == "opvsm" {
            assert_eq!(v["vertices"].as_array().unwrap().len(), 4);
            assert!(v["loss"].as_f64().unwrap() > 0.0);
            let s = v["stem_support"].as_f64().unwrap();
            assert!((-1.0..=1.0).contains(&s), "{s}");
        } else {
            assert!(v["loss"].is_null());
            assert!(v["stem_support"].is_null());
        }
    }
}

#[test]
fn the_shipped_samples_are_mostly_correct_against_their_ground_truth() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/clouds");
    let v = json(&teabud(&[
        "eval-pose",
        dir.to_str().unwrap(),
        "--json",
        "--methods",
        "pca,opvsm",
    ]));
    let (pca, opvsm) = (&v[0], &v[1]);
    assert_eq!(opvsm["clouds"], 20);
    assert!(opvsm["correct_pct"].as_f64().unwrap() >= 70.0, "{opvsm}");
    assert!(opvsm["correct_pct"].as_f64().unwrap() > pca["correct_pct"].as_f64().unwrap());
}

#[test]
fn loss_command_reports_the_vertices_loss_on_the_cloud_as_given() {
    let pose = json(&teabud(&[
        "pose",
        &sample(),
        "--json",
        "--voxel",
        "0.000001,0.000001,0.000001",
        "--max-points",
        "100000",
    ]));
    let verts: Vec<String> = pose["vertices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| format!("{},{},{}", v[0], v[1], v[2]))
        .collect();
    let l = json(&teabud(&[
        "loss",
        &sample(),
        "--vertices",
        &verts.join(";"),
        "--json",
    ]));
    for key in [
        "total",
        "ls",
        "lv",
        "le",
        "eta",
        "vertex_sets",
        "edge_sets",
        "points",
    ] {
        assert!(l.get(key).is_some(), "missing {key}");
    }
    // No voxel filter in `pose` (a 1 um grid) and none in `loss`: the same cloud, the same loss.
    let (a, b) = (l["total"].as_f64().unwrap(), pose["loss"].as_f64().unwrap());
    assert!((a - b).abs() <= 1e-9 * b.abs(), "{a} vs {b}");
    let sizes: u64 = ["vertex_sets", "edge_sets"]
        .iter()
        .flat_map(|k| l[k].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()))
        .sum();
    assert_eq!(
        sizes,
        l["points"].as_u64().unwrap(),
        "every point has one owner"
    );
}

#[test]
fn synth_is_deterministic_and_eval_pose_reads_it() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    for dir in [&a, &b] {
        let o = teabud(&[
            "synth",
            "clouds",
            dir.to_str().unwrap(),
            "--n",
            "6",
            "--seed",
            "9",
            "--noise",
            "1",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    for f in ["gt.json", "cloud_00000.ply", "cloud_00005.ply"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
    let v = json(&teabud(&[
        "eval-pose",
        a.to_str().unwrap(),
        "--json",
        "--methods",
        "pca,opvsm-paper,opvsm",
    ]));
    let arr = v.as_array().unwrap();
    assert_eq!(arr.len(), 3);
    for s in arr {
        assert_eq!(s["clouds"], 6);
        assert!(s["correct_pct"].as_f64().unwrap() >= 0.0);
    }
    let text = teabud(&["eval-pose", a.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&text.stdout).contains("correct"));
    // `--extracted` hands each estimate the voxel-filtered, capped cloud; without it the
    // estimate takes the whole PLY.
    let points_in = |extracted: bool| -> Vec<u64> {
        let rows = d.path().join("rows.jsonl");
        let mut args = vec![
            "eval-pose",
            a.to_str().unwrap(),
            "--methods",
            "opvsm",
            "--max-points",
            "150",
            "--per-cloud",
            rows.to_str().unwrap(),
        ];
        if extracted {
            args.push("--extracted");
        }
        let o = teabud(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(&rows)
            .unwrap()
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["points_in"]
                    .as_u64()
                    .unwrap()
            })
            .collect()
    };
    let (whole, extracted) = (points_in(false), points_in(true));
    assert_eq!(whole.len(), 6);
    assert!(whole.iter().all(|&n| n > 150), "{whole:?}");
    assert!(extracted.iter().all(|&n| n <= 150), "{extracted:?}");
}

#[test]
fn pictures_of_the_fit() {
    let d = tempfile::tempdir().unwrap();
    let (svg, ply_out) = (d.path().join("fit.svg"), d.path().join("fit.ply"));
    let o = teabud(&[
        "pose",
        &sample(),
        "--save-svg",
        svg.to_str().unwrap(),
        "--save-ply",
        ply_out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"));
    assert!(text.matches("<circle").count() > 100, "points drawn");
    let cloud = teabud::cloud::ply::read(&ply_out).unwrap();
    // The searched cloud plus a 12-point cross per vertex.
    let v = json(&teabud(&["pose", &sample(), "--json"]));
    assert_eq!(
        cloud.len() as u64,
        v["points_used"].as_u64().unwrap() + 4 * 12
    );
}

#[test]
fn errors_name_the_file_and_exit_nonzero() {
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("broken.ply");
    std::fs::write(&bad, b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").unwrap();
    let o = teabud(&["pose", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("broken.ply") && err.contains("ends at vertex 1 of 3"),
        "{err}"
    );
    let nan = d.path().join("nan.ply");
    std::fs::write(&nan, b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0.3\n0.01 0 0.3\nnan 0 0.3\n0 0.01 0.3\n0.01 0.01 0.31\n").unwrap();
    let o = teabud(&["pose", nan.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("nan.ply") && err.contains("point 2"),
        "{err}"
    );
    let o = teabud(&["pose", &sample(), "--n", "12"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("pose.n: 12"));
    let o = teabud(&["loss", &sample(), "--vertices", "0,0,0;1,1"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("v1"));
    let o = teabud(&["pose", d.path().join("missing.ply").to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("missing.ply"));
}

#[test]
fn cloud_filters_write_what_they_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.ply");
    let o = teabud(&[
        "cloud",
        "radius",
        &sample(),
        out.to_str().unwrap(),
        "--radius",
        "0.003",
        "--min-points",
        "5",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let kept = teabud::cloud::ply::read(&out).unwrap().len();
    let total = teabud::cloud::ply::read(sample()).unwrap().len();
    assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("kept {kept} of {total} points")));
    assert!(kept > 0 && kept < total);

    let labels = dir.path().join("labels.txt");
    let o = teabud(&[
        "cloud",
        "dbscan",
        &sample(),
        "--eps",
        "0.003",
        "--min-points",
        "8",
        "--labels",
        labels.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&labels).unwrap();
    let l: Vec<i32> = text.lines().map(|s| s.parse().unwrap()).collect();
    assert_eq!(l.len(), total, "one label per input point");
    assert!(l.iter().all(|&x| x >= -1) && l.contains(&0));

    let o = teabud(&[
        "cloud",
        "voxel",
        &sample(),
        out.to_str().unwrap(),
        "--size",
        "0.004,0.004,0.004",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(teabud::cloud::ply::read(&out).unwrap().len() < total);
}

#[test]
fn cloud_filter_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.ply");
    let o = teabud(&[
        "cloud",
        "radius",
        &sample(),
        out.to_str().unwrap(),
        "--radius",
        "-1",
        "--min-points",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--radius"));
    let bad = dir.path().join("nan.ply");
    std::fs::write(&bad, "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\nnan 0 1\n").unwrap();
    let o = teabud(&[
        "cloud",
        "dbscan",
        bad.to_str().unwrap(),
        "--eps",
        "0.01",
        "--min-points",
        "2",
        "--labels",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("nan.ply") && e.contains("vertex 1"), "{e}");
    let o = teabud(&[
        "cloud",
        "voxel",
        &sample(),
        out.to_str().unwrap(),
        "--size",
        "0.002,0,0.001",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn synthetic_detections_are_extracted_by_the_cloud_extract_command() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = teabud(&[
        "synth",
        "detections",
        d.to_str().unwrap(),
        "--n",
        "2",
        "--seed",
        "4",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let det: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("detections.json")).unwrap()).unwrap();
    let frame = &det["frames"][0];
    let bbox: Vec<String> = frame["box"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.to_string())
        .collect();
    let depth = d.join(frame["depth"].as_str().unwrap());
    let (ply, png) = (d.join("bud.ply"), d.join("bud.png"));
    let v = json(&teabud(&[
        "cloud",
        "extract",
        depth.to_str().unwrap(),
        "--camera",
        d.join("camera.json").to_str().unwrap(),
        "--box",
        &bbox.join(","),
        "--out",
        ply.to_str().unwrap(),
        "--annotate",
        png.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["status"], "ok");
    let n = v["points"].as_u64().unwrap() as usize;
    assert!((30..=800).contains(&n), "{n} points");
    assert_eq!(teabud::cloud::ply::read(&ply).unwrap().len(), n);
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    // A box with no depth under it is a result, not an error.
    let zeros = d.join("zeros.png");
    teabud::source::image::write_depth_png(
        &zeros,
        &teabud::source::image::DepthImage {
            width: 640,
            height: 480,
            data: vec![0; 640 * 480],
        },
    )
    .unwrap();
    let v = json(&teabud(&[
        "cloud",
        "extract",
        zeros.to_str().unwrap(),
        "--camera",
        d.join("camera.json").to_str().unwrap(),
        "--box",
        "10,10,50,50",
        "--json",
    ]));
    assert_eq!(v["status"], "no_cloud");
    assert!(v["reason"].as_str().unwrap().contains("no valid depth"));
    // A depth image of the wrong size names both files.
    let small = d.join("small.png");
    teabud::source::image::write_depth_png(
        &small,
        &teabud::source::image::DepthImage {
            width: 4,
            height: 4,
            data: vec![0; 16],
        },
    )
    .unwrap();
    let o = teabud(&[
        "cloud",
        "extract",
        small.to_str().unwrap(),
        "--camera",
        d.join("camera.json").to_str().unwrap(),
        "--box",
        "1,1,3,3",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("small.png") && e.contains("camera.json"), "{e}");
}

#[test]
fn cloud_extract_with_the_colour_frame_gives_the_stems_base_back() {
    // A bud of the shipped sample whose stem meets the foliage: with its colour frame the
    // chain's colour step gives pixels back; without it the cluster is depth's alone.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field");
    let (depth, color, camera) = (
        dir.join("000000.depth.png"),
        dir.join("000000.color.png"),
        dir.join("camera.json"),
    );
    let run = |extra: &[&str]| {
        let mut args = vec![
            "cloud",
            "extract",
            depth.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--box",
            "179,12,230,55",
            "--json",
        ];
        args.extend_from_slice(extra);
        teabud(&args)
    };
    let plain = json(&run(&[]));
    let coloured = json(&run(&["--color", color.to_str().unwrap()]));
    assert_eq!(plain["stats"]["rescued"], 0);
    let rescued = coloured["stats"]["rescued"].as_u64().unwrap();
    assert!(rescued > 0);
    assert_eq!(
        coloured["stats"]["cluster_points"].as_u64().unwrap(),
        plain["stats"]["cluster_points"].as_u64().unwrap() + rescued
    );
    // A colour frame of the wrong size names both files.
    let o = run(&["--color", depth.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("000000.depth.png"), "{e}");
}

#[test]
fn frames_info_and_export_of_the_real_d435_bag() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/realsense");
    let bag = fixtures.join("single_depth_color_640x480.bag");
    let v = json(&teabud(&[
        "frames",
        "info",
        bag.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["kind"], "bag");
    assert_eq!(
        (v["depth_frames"].as_u64(), v["color_frames"].as_u64()),
        (Some(2), Some(1))
    );
    assert_eq!(v["depth"]["fx"].as_f64().unwrap() as f32, 390.431_46);
    assert!((v["duration_s"].as_f64().unwrap() - 0.166_676).abs() < 1e-6);

    let dir = tempfile::tempdir().unwrap();
    let (raw, aligned) = (dir.path().join("raw"), dir.path().join("aligned"));
    for (out, flag) in [(&raw, None), (&aligned, Some("--align"))] {
        let mut args = vec![
            "frames",
            "export",
            bag.to_str().unwrap(),
            out.to_str().unwrap(),
        ];
        args.extend(flag);
        let o = teabud(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(out.join("000001.preview.png").is_file());
    }
    // Without --align the depth pixels are exactly the recorded ones (pyrealsense2 exported
    // the same second frame); with it, exactly the SDK's aligned frame.
    let read = |p: &Path| teabud::source::image::read_depth_png(p).unwrap().data;
    assert_eq!(
        read(&raw.join("000001.depth.png")),
        read(&fixtures.join("d435_depth.png"))
    );
    assert_eq!(
        read(&aligned.join("000001.depth.png")),
        read(&fixtures.join("d435_aligned.png"))
    );
    let v = json(&teabud(&[
        "frames",
        "info",
        aligned.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(
        (v["kind"].as_str(), v["aligned"].as_bool()),
        (Some("dir"), Some(true))
    );
    assert_eq!(v["depth"], v["color"]);

    // Not a recording, and a truncated one: errors naming the file.
    let o = teabud(&[
        "frames",
        "info",
        fixtures.join("d435_camera.json").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("d435_camera.json"));
    let cut = dir.path().join("cut.bag");
    let bytes = std::fs::read(&bag).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() - 100_000]).unwrap();
    let o = teabud(&["frames", "info", cut.to_str().unwrap()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(2), "{out}");
    assert!(
        out.contains("stopped early") && out.contains("cut.bag") && out.contains("at byte"),
        "{out}"
    );
    assert!(
        out.contains("1 depth frames"),
        "the frame before the damage is delivered: {out}"
    );
}

#[test]
fn config_print_default_is_a_valid_config_and_check_names_bad_keys() {
    let o = teabud(&["config", "--print-default"]);
    assert!(o.status.success());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("teabud.toml");
    std::fs::write(&path, &o.stdout).unwrap();
    let o = teabud(&["config", "--check", path.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::write(&path, "[pipeline]\nworkrs = 2\n").unwrap();
    let o = teabud(&["config", "--check", path.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("teabud.toml") && err.contains("workrs"),
        "{err}"
    );
}

/// The three faces of the parameters agree: `config --print-default` is the shipped
/// `deploy/teabud.toml`; every `key = value` of it has its flag `--SECTION-KEY` on the
/// service's commands (and no flag lacks its key); and each flag, given the file's default,
/// yields the default configuration, while a value given by flag equals the same value given
/// in the file.
#[test]
fn default_toml_print_default_and_flags_agree() {
    let printed = teabud(&["config", "--print-default"]);
    assert!(printed.status.success());
    let printed = String::from_utf8(printed.stdout).unwrap();
    let shipped =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/teabud.toml"))
            .unwrap();
    assert_eq!(
        printed, shipped,
        "deploy/teabud.toml is not `config --print-default`"
    );
    // Every `key = value` line, as a flag with the file's value.
    let (mut section, mut flags) = (String::new(), Vec::new());
    for line in printed.lines() {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.to_string();
        } else if let Some((key, value)) = line.split_once(" = ")
            && !line.starts_with('#')
        {
            flags.push((
                format!("--{section}-{}", key.replace('_', "-")),
                Some(value.to_string()),
            ));
        } else if let Some(key) = line
            .strip_prefix("# ")
            .and_then(|l| l.strip_suffix(" is unset by default."))
        {
            flags.push((format!("--{section}-{}", key.replace('_', "-")), None));
        }
    }
    assert!(flags.len() > 60, "{} fields", flags.len());
    let help = teabud(&["replay", "--help"]);
    let help = String::from_utf8(help.stdout).unwrap();
    let sections: Vec<&str> = printed
        .lines()
        .filter_map(|l| l.strip_prefix('[').and_then(|l| l.strip_suffix(']')))
        .collect();
    for word in help.split_whitespace() {
        let Some(flag) = word.strip_prefix("--") else {
            continue;
        };
        if sections.iter().any(|s| flag.starts_with(&format!("{s}-"))) {
            assert!(
                flags.iter().any(|(f, _)| f == word),
                "{word} is a flag but not a key of the default file"
            );
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.toml");
    std::fs::write(&empty, "").unwrap();
    let check = |extra: &[String]| {
        let mut args = vec![
            "config".to_string(),
            "--check".into(),
            empty.display().to_string(),
        ];
        args.extend(extra.iter().cloned());
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = teabud(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let default = check(&[]);
    let every: Vec<String> = flags
        .iter()
        .filter_map(|(f, v)| Some([f.clone(), v.clone()?]))
        .flatten()
        .collect();
    assert_eq!(
        check(&every),
        default,
        "a flag given its default changed the config"
    );
    // A value by flag is the value in the file.
    let by_file = dir.path().join("set.toml");
    std::fs::write(
        &by_file,
        "[pose]\nk = 5\ninit = \"paper\"\n[extract]\nvoxel_cell = [0.003, 0.003, 0.001]\n\
         [pipeline]\nworkers = 1\n[detect]\nmodel = \"m.onnx\"\n",
    )
    .unwrap();
    let o = teabud(&["config", "--check", by_file.to_str().unwrap()]);
    let file_view = String::from_utf8(o.stdout).unwrap();
    let flag_view = check(
        &[
            "--pose-k",
            "5",
            "--pose-init",
            "paper",
            "--extract-voxel-cell",
            "0.003,0.003,0.001",
            "--workers",
            "1",
            "--model",
            "m.onnx",
        ]
        .map(String::from),
    );
    assert_eq!(flag_view, file_view);
    assert_ne!(flag_view, default);
    // A bad value is named by its flag.
    let o = teabud(&[
        "config",
        "--check",
        empty.to_str().unwrap(),
        "--pose-k",
        "many",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--pose-k"));
}

/// `teabud eval-replay samples/field --detector truth --json` with `extra` options.
fn eval_sample_with_true_boxes(extra: &[&str]) -> serde_json::Value {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field");
    let mut args = vec![
        "eval-replay",
        sample.to_str().unwrap(),
        "--detector",
        "truth",
        "--json",
    ];
    args.extend_from_slice(extra);
    json(&teabud(&args))
}

#[test]
fn eval_replay_json_has_the_documented_keys() {
    let v = eval_sample_with_true_boxes(&[]);
    // With the true boxes every labelled bud is found.
    assert_eq!(v["precision"], 1.0);
    assert_eq!(v["recall"], 1.0);
    let rate = v["pose_correct_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate), "{rate}");
    assert_eq!(
        v["summary"]["captured"].as_u64(),
        v["summary"]["processed"].as_u64()
    );
    // No breakdown unless asked for.
    assert!(v["score"]["misses"].is_null() && v["score"]["wrong_poses"].is_null());
}

#[test]
fn eval_replay_breakdown_accounts_for_every_matched_bud() {
    let v = eval_sample_with_true_boxes(&["--breakdown"]);
    let m = &v["score"]["misses"];
    let keys = [
        "correct",
        "no_pose",
        "wrong_piece",
        "no_stem",
        "mixed",
        "z_off",
        "origin_off",
    ];
    let total: u64 = keys.iter().map(|k| m[k].as_u64().unwrap()).sum();
    assert_eq!(total, v["score"]["matched"].as_u64().unwrap());
    let rate = m["correct"].as_u64().unwrap() as f64 / total as f64;
    assert!((rate - v["pose_correct_rate"].as_f64().unwrap()).abs() < 1e-12);
    // The sample has buds whose stem the camera does not see (hidden behind their leaf).
    assert!(m["no_stem"].as_u64().unwrap() > 0, "{m}");
    // One entry per wrong pose, each with its class.
    let wrong = v["score"]["wrong_poses"].as_array().unwrap();
    assert_eq!(wrong.len() as u64, total - m["correct"].as_u64().unwrap());
    let no_stem = wrong.iter().filter(|w| w["miss"] == "no_stem").count() as u64;
    assert_eq!(no_stem, m["no_stem"].as_u64().unwrap());
}

#[test]
fn eval_replay_saves_the_matched_clouds_so_eval_pose_gives_the_same_poses() {
    let tmp = tempfile::tempdir().unwrap();
    // Budgets lifted: both commands must fit every pose to the end.
    let lifted = tmp.path().join("lifted.toml");
    std::fs::write(
        &lifted,
        "[budget]\npose_ms = 5000.0\nextract_ms = 5000.0\ntotal_ms = 60000.0\n",
    )
    .unwrap();
    let dir = tmp.path().join("matched");
    let v = eval_sample_with_true_boxes(&[
        "--config",
        lifted.to_str().unwrap(),
        "--save-matched",
        dir.to_str().unwrap(),
    ]);
    let gt: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("gt.json")).unwrap()).unwrap();
    let clouds = gt["clouds"].as_array().unwrap();
    // Every matched bud with a pose, each with its truth and its frame's up.
    assert_eq!(clouds.len() as u64, v["score"]["poses"].as_u64().unwrap());
    assert!(
        clouds
            .iter()
            .all(|c| c["up"].is_array() && c["v0"].is_array())
    );
    // The pose stage on the saved clouds, with each frame's up, is the replay's pose stage:
    // the same share of correct poses, cloud by cloud in the per-cloud file.
    let per_cloud = tmp.path().join("pc.jsonl");
    let o = teabud(&[
        "eval-pose",
        dir.to_str().unwrap(),
        "--up-from-gt",
        "--budget-ms",
        "5000",
        "--methods",
        "opvsm",
        "--json",
        "--per-cloud",
        per_cloud.to_str().unwrap(),
    ]);
    let e = json(&o);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&per_cloud)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), clouds.len());
    let correct = lines.iter().filter(|l| l["correct"] == true).count();
    let matched = v["score"]["matched"].as_u64().unwrap() as f64;
    let replay_correct = v["pose_correct_rate"].as_f64().unwrap() * matched;
    assert_eq!(correct, replay_correct.round() as usize);
    let pct = e[0]["correct_pct"].as_f64().unwrap();
    assert!((pct - 100.0 * correct as f64 / clouds.len() as f64).abs() < 1e-9);
    for (l, c) in lines.iter().zip(clouds) {
        assert_eq!(l["file"], c["file"]);
        assert_eq!(l["method"], "opvsm");
        let (z, o) = (
            l["z_deg"].as_f64().unwrap(),
            l["origin_mm"].as_f64().unwrap(),
        );
        assert_eq!(l["correct"] == true, z <= 15.0 && o <= 5.0, "{l}");
    }
}

/// The poses (origin and rotation) of a replay's JSON Lines, frame by frame.
fn replay_poses(recording: &Path, extra: &[&str], out: &Path) -> Vec<serde_json::Value> {
    let target = format!("jsonl:{}", out.display());
    let mut args = vec!["replay", recording.to_str().unwrap(), "--output", &target];
    args.extend_from_slice(extra);
    let o = teabud(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read_to_string(out)
        .unwrap()
        .lines()
        .flat_map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["buds"].as_array().unwrap().clone()
        })
        .map(|b| b["pose"].clone())
        .collect()
}

#[test]
fn replay_takes_each_frames_up_from_the_recording_before_the_config() {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field");
    let tmp = tempfile::tempdir().unwrap();
    // Budgets lifted: a pose cut short by a busy machine would differ between runs.
    let budgets = "[budget]\npose_ms = 5000.0\nextract_ms = 5000.0\ntotal_ms = 60000.0\n";
    let lifted = tmp.path().join("lifted.toml");
    std::fs::write(&lifted, budgets).unwrap();
    let lifted = ["--config", lifted.to_str().unwrap()];
    let shipped = replay_poses(&sample, &lifted, &tmp.path().join("a.jsonl"));
    assert!(shipped.iter().filter(|p| !p.is_null()).count() > 30);
    // The sample's frames carry their up: a config's other up changes nothing.
    let config = tmp.path().join("sideways.toml");
    std::fs::write(&config, format!("{budgets}[pose]\nup = [1.0, 0.0, 0.0]\n")).unwrap();
    let sideways = replay_poses(
        &sample,
        &["--config", config.to_str().unwrap()],
        &tmp.path().join("b.jsonl"),
    );
    assert_eq!(shipped, sideways);
    // Without it the config's (image-up, 50 degrees off the camera's true up) is used.
    let bare = tmp.path().join("bare");
    std::fs::create_dir(&bare).unwrap();
    for e in std::fs::read_dir(&sample).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), bare.join(e.file_name())).unwrap();
    }
    let lines: Vec<String> = std::fs::read_to_string(bare.join("frames.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("up").expect("an up");
            v.to_string()
        })
        .collect();
    std::fs::write(bare.join("frames.jsonl"), lines.join("\n") + "\n").unwrap();
    let image_up = replay_poses(&bare, &lifted, &tmp.path().join("c.jsonl"));
    assert_eq!(image_up.len(), shipped.len());
    assert_ne!(image_up, shipped);
}

#[test]
fn replay_of_a_missing_recording_or_bad_output_is_a_clear_error() {
    let o = teabud(&["replay", "/no/such/recording", "--detector", "truth"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/no/such/recording"));
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field");
    let o = teabud(&[
        "replay",
        sample.to_str().unwrap(),
        "--detector",
        "truth",
        "--output",
        "udp:nowhere",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("udp:nowhere"));
}

/// A reader that goes away (`teabud pose .. | head`) ends the command quietly: a broken pipe
/// is no panic and no error.
#[test]
fn a_closed_stdout_ends_a_command_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_teabud"))
        .args(["pose", "samples/clouds/cloud_00000.ply", "--json"])
        .stdout(writer)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{:?}: {stderr}", o.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// `eval-detect` on two frames of the sample labelled with the model's own detections
/// (score >= 0.5): known answers, as the labels are moved or added to.
#[test]
fn eval_detect_gives_the_known_answers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = root.join("models/yolov5n-cbg-sim-352x288.onnx");
    let model = model.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (images, labels) = (dir.path().join("images"), dir.path().join("labels"));
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&labels).unwrap();
    let (w, h) = (640.0, 480.0);
    let mut frames = Vec::new();
    // Names with dots of their own, as exporters write them (`crop_jpg.rf.HASH.jpg`).
    for name in ["000000.rf.a", "000002.rf.b"] {
        let src = root.join(format!("samples/field/{}.color.png", &name[..6]));
        std::fs::copy(&src, images.join(format!("{name}.png"))).unwrap();
        let v = json(&teabud(&[
            "detect",
            model,
            src.to_str().unwrap(),
            "--conf",
            "0.5",
            "--iou",
            "0.6",
            "--json",
        ]));
        let boxes: Vec<[f64; 4]> = v["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                let b = d["box"].as_array().unwrap();
                [0, 1, 2, 3].map(|i| b[i].as_f64().unwrap())
            })
            .collect();
        assert!(boxes.len() >= 3, "{name}: {} detections", boxes.len());
        frames.push((name, boxes));
    }
    // Labels from boxes shrunk about their centre to `scale` of their sides; every other one written as
    // its outline (a polygon), the rest as `cx cy w h`; `extra` adds a shoot where nothing
    // was detected.
    let write = |scale: f64, extra: bool| {
        let mut n = 0;
        for (name, boxes) in &frames {
            let mut text = String::new();
            for (i, b) in boxes.iter().enumerate() {
                let (dx, dy) = (
                    (1.0 - scale) / 2.0 * (b[2] - b[0]),
                    (1.0 - scale) / 2.0 * (b[3] - b[1]),
                );
                let [x0, y0, x1, y1] = [
                    (b[0] + dx) / w,
                    (b[1] + dy) / h,
                    (b[2] - dx) / w,
                    (b[3] - dy) / h,
                ];
                if i % 2 == 0 {
                    text += &format!(
                        "0 {:.6} {:.6} {:.6} {:.6}\n",
                        (x0 + x1) / 2.0,
                        (y0 + y1) / 2.0,
                        x1 - x0,
                        y1 - y0
                    );
                } else {
                    text += &format!(
                        "0 {x0:.6} {y0:.6} {x1:.6} {y0:.6} {x1:.6} {y1:.6} {x0:.6} {y1:.6}\n"
                    );
                }
                n += 1;
            }
            if extra {
                text += "0 0.01 0.01 0.01 0.01\n";
                n += 1;
            }
            std::fs::write(labels.join(format!("{name}.txt")), text).unwrap();
        }
        n
    };
    let eval = || {
        let v = json(&teabud(&[
            "eval-detect",
            model,
            images.to_str().unwrap(),
            labels.to_str().unwrap(),
            "--conf",
            "0.5",
            "--json",
        ]));
        let a = v["agnostic"].clone();
        let f = |k: &str| a[k].as_f64().unwrap();
        (
            f("precision"),
            f("recall"),
            f("map50"),
            f("map50_95"),
            a["labels"].as_u64().unwrap(),
        )
    };
    let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
    // The detections themselves: P and R 1, AP the trainer's perfect 0.995 (its 101-point
    // curve ends at precision 0 at recall 1, so the last step counts half).
    let perfect = 0.995;
    let n = write(1.0, false);
    let (p, r, m50, m, labels_seen) = eval();
    assert_eq!(labels_seen, n as u64);
    assert!(
        close(p, 1.0) && close(r, 1.0) && close(m50, perfect) && close(m, perfect),
        "{p} {r} {m50} {m}"
    );
    // Shrunk to 0.7874 of their sides: IoU 0.7874^2 = 0.62, a hit at 0.50, 0.55 and 0.60
    // only, so mAP50-95 = 3 / 10 of it.
    write(0.7874, false);
    let (_, _, m50, m, _) = eval();
    assert!(close(m50, perfect) && close(m, 0.3 * perfect), "{m50} {m}");
    // One shoot per image that nothing found: recall n / (n + 2), precision still 1.
    let all = write(1.0, true);
    let (p, r, m50, _, _) = eval();
    let want = n as f64 / all as f64;
    assert!(close(p, 1.0) && close(r, want), "P {p} R {r} want {want}");
    assert!(m50 < 1.0 && m50 > want - 0.02, "mAP50 {m50}");
}

/// An arm controller that is not listening costs its datagrams only: the replay ends well
/// and the other sink gets every frame.
#[test]
fn udp_to_a_port_nobody_listens_on_loses_nothing_else() {
    // A loopback port that was just free: bound, then closed.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("poses.jsonl");
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field");
    let o = teabud(&[
        "replay",
        sample.to_str().unwrap(),
        "--output",
        &format!("udp:127.0.0.1:{port}"),
        "--output",
        &format!("jsonl:{}", file.display()),
    ]);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines = std::fs::read_to_string(&file).unwrap();
    assert_eq!(lines.lines().count(), 4, "{lines}");
    // Every record says it is a replay, and of what.
    for l in lines.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        assert_eq!(v["source"], "replay");
        assert!(
            v["recording"].as_str().unwrap().ends_with("samples/field"),
            "{v}"
        );
    }
}

/// Under systemd, `teabud run` feeds the watchdog while the process runs, also while no
/// frame comes (a camera away while the source retries), here a recording with a 3 s gap
/// between its two frames.
#[test]
fn the_watchdog_is_fed_while_no_frame_comes() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir(&rec).unwrap();
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/field");
    for f in [
        "camera.json",
        "000000.depth.png",
        "000000.color.png",
        "000001.depth.png",
        "000001.color.png",
    ] {
        std::fs::copy(sample.join(f), rec.join(f)).unwrap();
    }
    let frames = std::fs::read_to_string(sample.join("frames.jsonl")).unwrap();
    let mut lines: Vec<serde_json::Value> = frames
        .lines()
        .take(2)
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    lines[1]["depth_timestamp_ms"] = 3000.0.into();
    lines[1]["color_timestamp_ms"] = 3000.0.into();
    let text: String = lines.iter().map(|v| format!("{v}\n")).collect();
    std::fs::write(rec.join("frames.jsonl"), text).unwrap();
    let config = dir.path().join("teabud.toml");
    std::fs::write(
        &config,
        format!(
            "[source]\ninput = \"recording\"\nrecording = \"{}\"\n[output]\nsinks = [\"jsonl:{}\"]\n",
            rec.display(),
            dir.path().join("out.jsonl").display()
        ),
    )
    .unwrap();
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(std::time::Duration::from_millis(200)))
        .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_teabud"))
        .args(["run", "--config", config.to_str().unwrap()])
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", "200000")
        .env_remove("WATCHDOG_PID")
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let (mut pings, mut buf) = (0, [0u8; 512]);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while std::time::Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        if let Ok(n) = socket.recv(&mut buf) {
            pings += usize::from(String::from_utf8_lossy(&buf[..n]).contains("WATCHDOG=1"));
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success());
    // Fed every 0.1 s for about 3 s of which at most two moments carry a frame.
    assert!(pings >= 10, "{pings} watchdog pings");
}

/// Tracking on a recording with the camera moving about 10 mm a frame (true boxes): every
/// true bud keeps one track id, a bud is a target only once its track is confirmed (its third
/// observation), the fused poses are correct at least as often as the single-frame ones on the
/// same buds, and with tracking off every verified pose is a target and no track is kept.
#[test]
fn tracks_keep_their_ids_across_a_moving_camera() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let r = rec.to_str().unwrap();
    let o = teabud(&["synth", "scene", r, "--frames", "8", "--seed", "41"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&teabud(&[
        "eval-replay",
        r,
        "--detector",
        "truth",
        "--json",
    ]));
    let t = &v["tracking"];
    assert!(t["true_buds"].as_u64().unwrap() >= 10, "{t}");
    assert_eq!(t["id_switches"], 0, "{t}");
    assert!(
        t["fused_correct_rate"].as_f64().unwrap() >= t["single_correct_rate"].as_f64().unwrap(),
        "{t}"
    );
    let records = |extra: &[&str]| -> Vec<serde_json::Value> {
        let mut args = vec!["replay", r, "--detector", "truth", "--quiet"];
        args.extend_from_slice(extra);
        let o = teabud(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let tracked = records(&[]);
    assert_eq!(tracked.len(), 8);
    for (k, f) in tracked.iter().enumerate() {
        let tracks = f["tracks"].as_array().unwrap();
        assert!(!tracks.is_empty(), "frame {k}");
        for b in f["buds"].as_array().unwrap() {
            let track = tracks.iter().find(|t| t["id"] == b["track_id"]);
            assert_eq!(
                b["track_id"].is_null(),
                b["pose"].is_null(),
                "frame {k}: {b}"
            );
            let confirmed = track.is_some_and(|t| t["state"] == "confirmed");
            assert_eq!(b["target"].as_bool().unwrap(), confirmed, "frame {k}: {b}");
            if k < 2 {
                assert!(
                    !confirmed,
                    "frame {k}: confirmed before its third observation"
                );
            }
        }
        assert!(f["capture_unix_ns"].as_u64().unwrap() > 1_600_000_000_000_000_000);
    }
    assert!(
        tracked[7]["buds"]
            .as_array()
            .unwrap()
            .iter()
            .any(|b| b["target"] == true)
    );
    for f in records(&["--track-enabled", "false"]) {
        assert!(f["tracks"].as_array().unwrap().is_empty());
        for b in f["buds"].as_array().unwrap() {
            assert_eq!(b["target"].as_bool().unwrap(), !b["pose"].is_null(), "{b}");
        }
    }
    let off = json(&teabud(&[
        "eval-replay",
        r,
        "--detector",
        "truth",
        "--json",
        "--track-enabled",
        "false",
    ]));
    assert!(off["tracking"].is_null());
}
