//! The synthetic tea-field renderer: truthful, deterministic.

use std::path::Path;

use teabud::source::synth::scene::{Scene, SceneParams};

#[test]
fn a_bud_cut_by_the_image_border_is_not_fully_visible() {
    // `visible` counts the pixels a bud would cover beyond the border as unseen: a bud cut
    // to a sliver by the border is not a fully visible bud (nor a label of the dataset).
    let p = SceneParams::default();
    let (mut cut, mut slivers) = (0, 0);
    for seed in [1, 2] {
        let s = Scene::new(seed, 20, &p);
        for k in [0, 10] {
            for b in s.render(k).buds.iter().filter(|b| b.truncated) {
                cut += 1;
                assert!(
                    b.visible < 1.0,
                    "seed {seed} frame {k} bud {}: cut by the border, visible {}",
                    b.id,
                    b.visible
                );
                slivers += usize::from(b.pixels < 50 && b.visible < 0.3);
            }
        }
    }
    assert!(
        cut >= 10 && slivers >= 1,
        "{cut} buds cut, {slivers} slivers"
    );
}

#[test]
fn projected_truth_lies_in_its_box_and_on_the_depth_surface() {
    let p = SceneParams::default();
    let cam = p.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut checked = 0;
    for seed in [1, 2] {
        let s = Scene::new(seed, 20, &p);
        for k in [0, 10] {
            let f = s.render(k);
            assert_eq!(
                (f.depth.len(), f.rgb.len(), f.owner.len()),
                (w * h, 3 * w * h, w * h)
            );
            assert!(
                f.buds.len() >= 3,
                "seed {seed} frame {k}: {} buds in view",
                f.buds.len()
            );
            for b in f
                .buds
                .iter()
                .filter(|b| b.visible > 0.9 && b.pixels > 200 && !b.truncated)
            {
                // v0 (bifurcation) and v2 (bud tip) project inside the box, within the
                // stem's and the bud's radius.
                for v in [b.vertices[0], b.vertices[2]] {
                    let px = cam.project(&v);
                    assert!(
                        px[0] > b.bbox[0] - 3.0
                            && px[0] < b.bbox[2] + 3.0
                            && px[1] > b.bbox[1] - 3.0
                            && px[1] < b.bbox[3] + 3.0,
                        "seed {seed} frame {k} bud {}: {px:?} outside {:?}",
                        b.id,
                        b.bbox
                    );
                }
                // v0 lies on the measured surface: some depth pixel within 3 px of its
                // projection is within 8 mm of its depth (stem radius, noise at 0.6 m).
                let px = cam.project(&b.vertices[0]);
                let (u, v) = (px[0].round() as i64, px[1].round() as i64);
                let near = (-3..=3)
                    .flat_map(|dy| (-3..=3).map(move |dx| (u + dx, v + dy)))
                    .filter(|&(x, y)| x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h)
                    .map(|(x, y)| f.depth[y as usize * w + x as usize])
                    .filter(|&d| d > 0)
                    .map(|d| (f64::from(d) * p.depth_unit_m - f64::from(b.vertices[0][2])).abs())
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    near < 0.008,
                    "seed {seed} frame {k} bud {}: surface {near} m from v0",
                    b.id
                );
                // Every visible pixel of the bud is inside its box.
                assert!((0..w * h).filter(|&i| f.owner[i] == b.id).all(|i| {
                    let (x, y) = ((i % w) as f32, (i / w) as f32);
                    x >= b.bbox[0] && x < b.bbox[2] && y >= b.bbox[1] && y < b.bbox[3]
                }));
                checked += 1;
            }
        }
    }
    assert!(checked >= 10, "{checked} buds checked");
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    for d in &dirs {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_teabud"))
            .args([
                "synth",
                "scene",
                d.path().to_str().unwrap(),
                "--frames",
                "2",
                "--seed",
                "9",
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let list = |p: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(p)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let names = list(dirs[0].path());
    assert_eq!(names, list(dirs[1].path()));
    assert!(names.len() >= 7, "{names:?}");
    for n in names {
        assert_eq!(
            std::fs::read(dirs[0].path().join(&n)).unwrap(),
            std::fs::read(dirs[1].path().join(&n)).unwrap(),
            "{n:?}"
        );
    }
    let p = SceneParams::default();
    assert_ne!(
        Scene::new(9, 2, &p).render(0),
        Scene::new(10, 2, &p).render(0)
    );
}

#[test]
fn a_scene_recording_reads_back_as_a_recording_and_a_dataset_exports_yolo_labels() {
    let d = tempfile::tempdir().unwrap();
    let rec = d.path().join("rec");
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_teabud"))
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    run(&[
        "synth",
        "scene",
        rec.to_str().unwrap(),
        "--frames",
        "2",
        "--seed",
        "3",
    ]);
    let mut src = teabud::source::open(&rec).unwrap();
    assert!(src.info().aligned);
    let frames: Vec<_> = std::iter::from_fn(|| src.next_frame())
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(frames.len(), 2);
    let gt: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("gt.json")).unwrap()).unwrap();
    assert_eq!(gt["frames"].as_array().unwrap().len(), 2);
    let bud = &gt["frames"][0]["buds"][0];
    for key in [
        "id",
        "class",
        "box",
        "visible",
        "pixels",
        "truncated",
        "vertices",
    ] {
        assert!(!bud[key].is_null(), "gt.json bud lacks `{key}`");
    }

    let ds = d.path().join("ds");
    run(&[
        "synth",
        "dataset",
        ds.to_str().unwrap(),
        "--images",
        "12",
        "--seed",
        "4",
    ]);
    let yaml = std::fs::read_to_string(ds.join("data.yaml")).unwrap();
    assert!(
        yaml.contains("train: images/train")
            && yaml.contains("val: images/val")
            && yaml.contains("names: [\"bl1\"]")
    );
    let count = |p: &Path| std::fs::read_dir(p).unwrap().count();
    assert_eq!(
        count(&ds.join("images/train")) + count(&ds.join("images/val")),
        12
    );
    assert_eq!(
        count(&ds.join("images/train")),
        10,
        "whole recordings on one side: 10 train, then validation"
    );
    let mut labels = 0;
    for e in std::fs::read_dir(ds.join("labels/train")).unwrap() {
        for line in std::fs::read_to_string(e.unwrap().path()).unwrap().lines() {
            let v: Vec<f64> = line.split(' ').map(|t| t.parse().unwrap()).collect();
            assert_eq!(v.len(), 5);
            assert_eq!(v[0], 0.0);
            assert!(v[1..].iter().all(|x| (0.0..=1.0).contains(x)), "{line}");
            labels += 1;
        }
    }
    assert!(labels > 20, "{labels} labels");
}

#[test]
fn the_scene_check_sorts_each_cut_by_owner() {
    let p = SceneParams::default();
    // Owners: every bud in view is a BL1 shoot; the older leaves in front of the canopy are
    // not.
    let s = Scene::new(1, 8, &p);
    let f = s.render(0);
    assert!(f.buds.iter().all(|b| s.is_bud(b.id)));
    assert!(!s.is_bud(0));
    assert!(
        f.owner.iter().any(|&o| o != 0 && !s.is_bud(o)),
        "no older leaf in view"
    );
    let r = teabud::eval::scene_check(1, 2, 2, 0.9, &p, &Default::default(), &Default::default());
    let c = &r.cut;
    assert!(r.buds >= 20, "{} buds", r.buds);
    // The canopy puts foreign pieces into some cuts, not into most.
    for (with, lost) in [
        (c.with_other_bud, c.lost_to_other_bud),
        (c.with_older_leaf, c.lost_to_older_leaf),
    ] {
        assert!(
            lost <= with && with < r.buds / 2,
            "{with} cuts, {lost} lost"
        );
    }
    assert!(c.with_other_bud + c.with_older_leaf > 0);
    assert!((0.0..=100.0).contains(&c.own_missed_pct) && c.own_missed_pct > 0.0);
    // Taking the foreign points out cannot be judged on fewer clouds than the cut itself.
    assert_eq!(c.own_only.clouds, r.rendered.clouds);
}
