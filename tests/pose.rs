//! Properties of the pose core on synthetic clouds and on bad input.

use std::time::Duration;

use teabud::cloud::{Point, VoxelFilter, voxel};
use teabud::pose::init::Init;
use teabud::pose::search::{SearchLimits, Searcher, Stop};
use teabud::pose::{Deviation, EstimateError, Method, PoseEstimator, PoseParams, loss};
use teabud::source::synth::clouds::{CloudSynthParams, generate_one};

fn cloud(i: u64) -> teabud::source::synth::clouds::SynthCloud {
    generate_one(11, i, &CloudSynthParams::default())
}

/// The points moved by `t` (rounded to f32, as a real change of frame would be).
fn translated(points: &[Point], t: [f32; 3]) -> Vec<Point> {
    points
        .iter()
        .map(|p| [p[0] + t[0], p[1] + t[1], p[2] + t[2]])
        .collect()
}

fn unbounded() -> PoseParams {
    // Correctness tests must not depend on the machine's speed.
    PoseParams {
        budget: Duration::from_secs(3600),
        ..PoseParams::default()
    }
}

#[test]
fn search_never_raises_the_loss_and_vertices_are_cloud_points() {
    let mut vf = VoxelFilter::new();
    let mut s = Searcher::new();
    let mut cl = Vec::new();
    for i in 0..15 {
        let c = cloud(i);
        vf.filter_capped(&c.points, voxel::PAPER_CELL, 800, &mut cl);
        let init: Vec<u32> = (0..4).map(|j| (j * cl.len() / 4) as u32).collect();
        let v: Vec<Point> = init.iter().map(|&k| cl[k as usize]).collect();
        let l0 = loss(&cl, &v).unwrap().total;
        let lim = SearchLimits {
            k: 12,
            max_iterations: 50_000,
            deadline: None,
            clock: teabud::clock::Clock::monotonic(),
        };
        let o = s.search(&cl, &init, &lim, 0);
        assert!(o.loss <= l0, "cloud {i}: {} > {l0}", o.loss);
        let vs: Vec<Point> = o.vertices.iter().map(|&k| cl[k as usize]).collect();
        assert_eq!(
            loss(&cl, &vs).unwrap().total,
            o.loss,
            "reported loss is the loss of the set"
        );
        let mut uniq = o.vertices.to_vec();
        uniq.sort();
        uniq.dedup();
        assert_eq!(uniq.len(), 4, "distinct vertices");
        // A converged search is a local optimum: one more search from it changes nothing.
        if o.stop == Stop::Converged {
            let again = s.search(&cl, &o.vertices, &lim, 0);
            assert_eq!(again.vertices, o.vertices);
        }
    }
}

#[test]
fn estimate_vertices_are_cloud_points_and_cap_holds() {
    let mut e = PoseEstimator::new();
    let noisy = CloudSynthParams {
        noise_mm: 2.5,
        ..CloudSynthParams::default()
    };
    let mut denoised = 0;
    for i in 0..16 {
        // Half at 1 mm (raw points searched), half at 2.5 mm (most of them denoised).
        let c = if i % 2 == 0 {
            cloud(i)
        } else {
            generate_one(11, i, &noisy)
        };
        let r = e.estimate(&c.points, &unbounded()).unwrap();
        assert!(r.points_used <= 800 && e.used_cloud().len() == r.points_used);
        assert_eq!(r.vertices.len(), 4);
        denoised += r.denoised as usize;
        for v in &r.vertices {
            assert!(
                e.used_cloud().contains(v),
                "vertex {v:?} is not a point of the searched cloud"
            );
            if !r.denoised {
                assert!(c.points.contains(v), "vertex {v:?} is not an input point");
            }
        }
        let m = r.pose.rotation.matrix();
        assert!((m.determinant() - 1.0).abs() < 1e-9);
    }
    assert!(
        (1..16).contains(&denoised),
        "denoising should apply to some clouds, not all: {denoised}"
    );
}

#[test]
fn shuffled_and_translated_clouds_give_the_same_pose() {
    let mut e = PoseEstimator::new();
    for i in 0..8 {
        let c = cloud(i);
        let a = e.estimate(&c.points, &unbounded()).unwrap();
        // Shuffle deterministically (a fixed permutation).
        let mut sh = c.points.clone();
        let n = sh.len();
        for k in 0..n {
            sh.swap(k, (k * 7919 + 13) % n);
        }
        let b = e.estimate(&sh, &unbounded()).unwrap();
        assert_eq!(
            a.vertices, b.vertices,
            "cloud {i}: shuffle changed the vertices"
        );
        assert_eq!(a.pose, b.pose);
        // Translate, with the viewpoint (the refinement weighs depth noise along the rays from
        // the camera). The translated f32 coordinates are rounded (a few 1e-8 m), which may flip
        // a point across one of the refinement's thresholds: the searched vertices must be the
        // same points, the pose the same within a fraction of the correctness bounds.
        let t = [0.125f32, -0.0625, 0.25];
        let tr = translated(&c.points, t);
        // The automatic denoising is a threshold on an estimate that rounding moves by a few
        // per cent: off here, and tested with translation below.
        let raw = PoseParams {
            denoise: None,
            ..unbounded()
        };
        let a = e.estimate(&c.points, &raw).unwrap();
        let moved_view = PoseParams {
            viewpoint: t.map(|c| c as f64),
            ..raw
        };
        let d = e.estimate(&tr, &moved_view).unwrap();
        for (va, vd) in a.vertices.iter().zip(&d.vertices) {
            for k in 0..3 {
                assert!(
                    (va[k] + t[k] - vd[k]).abs() < 1e-6,
                    "cloud {i}: vertex moved {va:?} -> {vd:?}"
                );
            }
        }
        let mut moved = a.pose;
        moved.origin += nalgebra::Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64);
        let dev = Deviation::between(&d.pose, &moved);
        assert!(
            dev.origin_m < 1e-3 && dev.z_deg < 0.5,
            "cloud {i}: translation moved the pose: {dev:?}"
        );
    }
}

#[test]
fn budget_returns_best_so_far_marked_cut_short() {
    let c = cloud(3);
    let mut e = PoseEstimator::new();
    let p = PoseParams {
        budget: Duration::ZERO,
        ..PoseParams::default()
    };
    let r = e.estimate(&c.points, &p).unwrap();
    assert!(r.truncated);
    assert_eq!(r.stop, Some(Stop::Budget));
    assert_eq!(r.vertices.len(), 4);
    let p = PoseParams {
        max_iterations: 10,
        ..unbounded()
    };
    let r = e.estimate(&c.points, &p).unwrap();
    assert!(r.truncated && r.iterations <= 10, "{r:?}");
    assert_eq!(r.stop, Some(Stop::Iterations));
}

#[test]
fn bad_clouds_give_clear_errors_or_answers() {
    let mut e = PoseEstimator::new();
    let p = unbounded();
    assert_eq!(e.estimate(&[], &p).unwrap_err(), EstimateError::Empty);
    let three = [[0.0, 0.0, 0.3], [0.01, 0.0, 0.3], [0.0, 0.01, 0.3]];
    assert!(matches!(
        e.estimate(&three, &p),
        Err(EstimateError::TooFewPoints { points: 3, need: 4 })
    ));
    let same = vec![[0.01f32, 0.02, 0.3]; 500];
    assert!(matches!(
        e.estimate(&same, &p),
        Err(EstimateError::TooFewPoints { points: 1, .. })
    ));
    let line: Vec<Point> = (0..500).map(|i| [0.0, i as f32 * 1e-4, 0.3]).collect();
    assert!(matches!(
        e.estimate(&line, &p),
        Err(EstimateError::Collinear { .. })
    ));
    let mut nan = cloud(1).points;
    nan[17][1] = f32::NAN;
    assert_eq!(
        e.estimate(&nan, &p).unwrap_err(),
        EstimateError::NonFinite { index: 17 }
    );
    nan[17][1] = f32::INFINITY;
    assert!(
        e.estimate(&nan, &p)
            .unwrap_err()
            .to_string()
            .contains("point 17")
    );
    // 200 k points: the cap holds and an answer comes back under the default budget.
    let mut big = Vec::with_capacity(200_000);
    for i in 0..20 {
        big.extend(
            cloud(i)
                .points
                .iter()
                .map(|q| [q[0] + i as f32 * 0.01, q[1], q[2]]),
        );
    }
    big.truncate(200_000);
    while big.len() < 200_000 {
        let k = big.len();
        let q = big[k % 1000];
        big.push([q[0] + 1e-5, q[1], q[2]]);
    }
    let r = e.estimate(&big, &PoseParams::default()).unwrap();
    assert!(r.points_used <= 800 && r.points_in == 200_000);
    let bad = PoseParams {
        n: 9,
        ..PoseParams::default()
    };
    match e.estimate(&cloud(0).points, &bad) {
        Err(teabud::pose::EstimateError::Params(p)) => {
            assert_eq!(p.fields(), ["n", "spare_arms"], "{p}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bl2_graph_size_runs() {
    let mut e = PoseEstimator::new();
    for init in [
        Init::Paper,
        Init::Axis,
        Init::Tips,
        Init::Geodesic,
        Init::Multi,
        Init::Hypotheses,
    ] {
        let p = PoseParams {
            n: 4,
            init,
            ..unbounded()
        };
        let r = e.estimate(&cloud(2).points, &p).unwrap();
        assert_eq!(r.vertices.len(), 5, "{init:?}");
    }
}

/// Guards the accuracy in `docs/measurements.md`: the shipped OPVSM must
/// stay clearly ahead of the paper's start and the PCA baseline on 1 mm clouds.
#[test]
fn accuracy_on_synthetic_clouds_beats_baselines() {
    let mut e = PoseEstimator::new();
    let params = [
        PoseParams {
            method: Method::Pca,
            ..unbounded()
        },
        PoseParams {
            init: Init::Paper,
            refine: teabud::pose::refine::Refine::Off,
            ..unbounded()
        },
        unbounded(),
    ];
    let mut correct = [0usize; 3];
    let n = 60;
    for i in 0..n {
        let c = cloud(100 + i);
        let truth = teabud::pose::Pose::from_vertices(&c.vertices).unwrap();
        for (k, p) in params.iter().enumerate() {
            let r = e.estimate(&c.points, p).unwrap();
            correct[k] += Deviation::between(&r.pose, &truth).correct() as usize;
        }
    }
    let pct = correct.map(|c| 100.0 * c as f64 / n as f64);
    eprintln!("correct % (pca, paper, shipped): {pct:?}");
    assert!(pct[2] >= 85.0, "OPVSM correct {pct:?}");
    assert!(pct[2] > pct[0] + 50.0 && pct[2] > pct[1] + 50.0, "{pct:?}");
}

#[test]
fn denoised_poses_follow_a_translation() {
    // Noisy clouds, always denoised. A median over depths quantised to 1 mm changes by a
    // whole unit when rounding moves one ray across a cell or the radius, and the discrete
    // search can follow it: measured up to 2.5 mm and 8.6 degrees on these clouds. The bound
    // is well inside the correctness bounds (5 mm, 15 degrees), not exactness.
    let noisy = CloudSynthParams {
        noise_mm: 2.5,
        ..CloudSynthParams::default()
    };
    let always = PoseParams {
        denoise: PoseParams::default()
            .denoise
            .map(|d| teabud::pose::Denoise {
                threshold: 0.0,
                ..d
            }),
        ..unbounded()
    };
    let mut e = PoseEstimator::new();
    let mut worst = (0.0f64, 0.0f64);
    for i in 0..8 {
        let c = generate_one(12, i, &noisy);
        let a = e.estimate(&c.points, &always).unwrap();
        let t = [0.125f32, -0.0625, 0.25];
        let tr = translated(&c.points, t);
        let d = e
            .estimate(
                &tr,
                &PoseParams {
                    viewpoint: t.map(|c| c as f64),
                    ..always
                },
            )
            .unwrap();
        assert!(a.denoised && d.denoised);
        let mut moved = a.pose;
        moved.origin += nalgebra::Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64);
        let dev = Deviation::between(&d.pose, &moved);
        worst = (worst.0.max(dev.origin_m), worst.1.max(dev.z_deg));
    }
    eprintln!(
        "worst translation change: {:.2} mm, {:.2} deg",
        worst.0 * 1e3,
        worst.1
    );
    assert!(worst.0 < 3e-3 && worst.1 < 10.0, "{worst:?}");
}

/// Set 2000 (2 mm noise), cloud 42: an 8 mm stem beside a 44 mm leaf, seen at 0.30 m (693
/// points after the voxel filter). Fitted with three arms, the search covers the leaf with
/// two and leaves the stem without one, so every stem choice takes the leaf (Z off by more
/// than 90 degrees). The last hypothesis's spare arm gives the stem its own. (A pinned case:
/// a change elsewhere in the chain may move it; the cases the spares fix are listed by
/// comparing `eval-pose --spare-arms 0` with the default, see docs/pose.md.)
#[test]
fn a_spare_arm_gives_a_short_stem_beside_a_wide_leaf_its_arm() {
    let c = generate_one(
        2000,
        42,
        &CloudSynthParams {
            noise_mm: 2.0,
            ..Default::default()
        },
    );
    let truth = teabud::pose::Pose::from_vertices(&c.vertices).unwrap();
    let mut e = PoseEstimator::new();
    let without = PoseParams {
        spare_arms: 0,
        ..unbounded()
    };
    let r = e.estimate(&c.points, &without).unwrap();
    let d = Deviation::between(&r.pose, &truth);
    assert!(d.z_deg > 90.0, "the case this test is for: {d:?}");

    let r = e.estimate(&c.points, &unbounded()).unwrap();
    let d = Deviation::between(&r.pose, &truth);
    assert!(d.correct(), "{d:?}");
    // The spares are dropped: the graph's n + 1 vertices, and the loss reported is theirs.
    assert_eq!(r.vertices.len(), 4);
    // (To the last bits: with the trim's second fit this is the search's own running loss.)
    let l = loss(e.used_cloud(), &r.vertices).unwrap();
    let reported = r.loss.unwrap();
    assert!(
        (reported - l.total).abs() <= 1e-12 * l.total,
        "{reported} vs {}",
        l.total
    );
}

/// A cut cloud from a rendered frame (`tests/fixtures/pose/*.json`): the frame's `up`, the
/// true `vertices` v0..v3 and the cut's `points`, all in the camera frame.
#[derive(serde::Deserialize)]
struct RenderedCut {
    up: [f64; 3],
    vertices: [Point; 4],
    points: Vec<Point>,
}

/// The fixture, its true pose, and the default parameters with the frame's up and a budget
/// no fit reaches.
fn rendered_cut(json: &str) -> (RenderedCut, teabud::pose::Pose, PoseParams) {
    let f: RenderedCut = serde_json::from_str(json).expect("fixture");
    let truth = teabud::pose::Pose::from_vertices(&f.vertices).expect("a proper shoot");
    let params = PoseParams {
        up: f.up,
        budget: Duration::from_secs(60),
        ..PoseParams::default()
    };
    (f, truth, params)
}

/// A cut cloud from a rendered frame that holds a piece of something else
/// (`tests/fixtures/pose/two_trims.json`, see its `what`): the first trim leaves part of the
/// piece, the second cuts it off, and the pose is right.
#[test]
fn a_second_trim_round_cuts_what_the_first_left() {
    let (f, truth, params) = rendered_cut(include_str!("fixtures/pose/two_trims.json"));
    let right = |e: &teabud::pose::Estimate| Deviation::between(&e.pose, &truth).correct();
    let mut e = PoseEstimator::new();
    let est = e.estimate(&f.points, &params).unwrap();
    assert_eq!(
        e.used_cloud().len(),
        est.points_used,
        "the reported fit's cloud is kept"
    );
    // One round by hand: the first fit, its far points dropped, the refit.
    let untrimmed = PoseParams {
        trim: 0.0,
        ..params
    };
    let first = e.estimate(&f.points, &untrimmed).unwrap();
    let mut kept = Vec::new();
    teabud::pose::trim_far(&f.points, &first.vertices, params.trim, &mut kept);
    let once = e.estimate(&kept, &untrimmed).unwrap();
    // The reported bifurcation leaves out the points far beside the stem
    // (refine::reported_junction), so a piece beside the stem does not set it: the first
    // fit and one round are right on this cut, and the second round keeps the pose right.
    for (what, e) in [("no trim", &first), ("one round", &once)] {
        assert!(
            right(e),
            "{what}: {:?}",
            Deviation::between(&e.pose, &truth)
        );
    }
    assert!(
        est.trimmed > f.points.len() - kept.len(),
        "the second round drops more: {} after {}",
        est.trimmed,
        f.points.len() - kept.len()
    );
    assert!(right(&est), "{:?}", Deviation::between(&est.pose, &truth));
}

/// A rendered cut whose thin stem is not in the depth (`tests/fixtures/pose/hidden_stem.json`,
/// see its `what`): the search alone takes another arm for the stem, and the hidden-stem
/// step builds the pose from the bud and the leaf instead.
#[test]
fn a_cloud_without_its_stem_gets_z_from_the_bud_and_the_leaf() {
    let (f, truth, params) = rendered_cut(include_str!("fixtures/pose/hidden_stem.json"));
    let mut e = PoseEstimator::new();
    let est = e.estimate(&f.points, &params).unwrap();
    let dev = Deviation::between(&est.pose, &truth);
    assert!(est.stem_hidden && dev.correct(), "{dev:?}");
    // The first start already finds nothing below its origin at the cloud's bottom, so the
    // other starts are not searched (with the step off, every one is).
    let hidden_off = PoseParams {
        hidden_stem: false,
        ..params
    };
    let all = e.estimate(&f.points, &hidden_off).unwrap().searches;
    assert!(
        est.searches == 1 && all > 1,
        "{} searches, {all} with the step off",
        est.searches
    );
    // v1 is a stub down Z, so the vertices give the reported frame.
    let from_vertices = teabud::pose::Pose::from_vertices(&est.vertices).unwrap();
    assert!(from_vertices.z().angle(&est.pose.z()) < 1e-4);
    // With the step off, or with a single start (a study of the search), Z is far off.
    for alone in [
        hidden_off,
        PoseParams {
            init: Init::Geodesic,
            ..params
        },
    ] {
        let searched = e.estimate(&f.points, &alone).unwrap();
        assert!(!searched.stem_hidden);
        assert!(Deviation::between(&searched.pose, &truth).z_deg > 30.0);
    }
    // Without an up there is no bottom to find.
    let no_up = PoseParams {
        up: [0.0; 3],
        ..params
    };
    assert!(!e.estimate(&f.points, &no_up).unwrap().stem_hidden);
    // With the true stem put back (1 mm thick, 0.5 mm apart) the cloud shows it.
    let [v0, v1, ..] = f.vertices;
    let mut with_stem = f.points.clone();
    for i in 0..=40 {
        let t = i as f32 / 40.0;
        for dx in [-0.0005f32, 0.0, 0.0005] {
            with_stem.push([
                v0[0] + (v1[0] - v0[0]) * t + dx,
                v0[1] + (v1[1] - v0[1]) * t,
                v0[2] + (v1[2] - v0[2]) * t,
            ]);
        }
    }
    assert!(!e.estimate(&with_stem, &params).unwrap().stem_hidden);
}

/// A detector's cut whose stem the bud and the leaf hide, while the search takes an edge of
/// the leaf for it (`tests/fixtures/pose/implausible_stem.json`, see its `what`): that stem
/// leaves v0 far from the measured up, so the pose is built from the bud and the leaf.
#[test]
fn a_stem_far_from_a_measured_up_gives_way_to_the_bud_and_the_leaf() {
    let (f, truth, params) = rendered_cut(include_str!("fixtures/pose/implausible_stem.json"));
    let measured = PoseParams {
        up_measured: true,
        ..params
    };
    let mut e = PoseEstimator::new();
    let up = nalgebra::Vector3::from(f.up);
    // Without the rule (180 degrees, or an up that is only a guess) the leaf's edge stays
    // the stem: Z far from up and from the truth (with a measured up, the leans of steps 7c
    // and 7d bring it to 50 degrees from up, still 57 off the truth).
    for plain in [
        PoseParams {
            max_stem_tilt: std::f64::consts::PI,
            ..measured
        },
        params,
    ] {
        let est = e.estimate(&f.points, &plain).unwrap();
        assert!(!est.stem_hidden);
        assert!(est.pose.z().angle(&up).to_degrees() > 45.0);
        assert!(Deviation::between(&est.pose, &truth).z_deg > 45.0);
    }
    let est = e.estimate(&f.points, &measured).unwrap();
    let dev = Deviation::between(&est.pose, &truth);
    assert!(est.stem_hidden && dev.correct(), "{dev:?}");
    // The bud-and-leaf pose of a hidden stem: v1 a stub down Z.
    let from_vertices = teabud::pose::Pose::from_vertices(&est.vertices).unwrap();
    assert!(from_vertices.z().angle(&est.pose.z()) < 1e-4);
    // A limit above the found stem's tilt keeps it.
    let loose = PoseParams {
        max_stem_tilt: 120f64.to_radians(),
        ..measured
    };
    assert!(!e.estimate(&f.points, &loose).unwrap().stem_hidden);
}

/// A detector's cut from the sample with a short stem (`tests/fixtures/pose/view_lean.json`,
/// see its `what`): the fitted line is right in the image and wrong in depth; leant in view
/// towards the measured up, with its bifurcation found again, the pose is right.
#[test]
fn a_short_stem_leant_in_view_gives_the_right_pose() {
    let (f, truth, params) = rendered_cut(include_str!("fixtures/pose/view_lean.json"));
    let measured = PoseParams {
        up_measured: true,
        ..params
    };
    let mut e = PoseEstimator::new();
    let off = PoseParams {
        view_prior: 0.0,
        ..measured
    };
    let before = Deviation::between(&e.estimate(&f.points, &off).unwrap().pose, &truth);
    assert!(before.z_deg > 15.0 && before.origin_m > 0.005, "{before:?}");
    let est = e.estimate(&f.points, &measured).unwrap();
    let after = Deviation::between(&est.pose, &truth);
    assert!(!est.stem_hidden && after.correct(), "{after:?}");
    assert!(after.z_deg < before.z_deg - 5.0, "{after:?}");
}
