//! Cloud extraction on synthetic detections (depth frames with a shoot, the foliage behind
//! it and other shoots beside it, and a detector-like box), against their truth.

use teabud::cloud::extract::{DepthView, ExtractParams, Extractor, NoCloud};
use teabud::eval::{extraction_trial, summarise};
use teabud::pose::{PoseEstimator, PoseParams};
use teabud::source::synth::boxes::{BoxSceneParams, Owner, box_scene};

#[test]
fn the_chain_finds_the_shoot_and_its_pose_is_nearly_as_good_as_from_a_perfect_cut() {
    let (params, pose) = (ExtractParams::default(), PoseParams::default());
    let (mut ex, mut est) = (Extractor::new(), PoseEstimator::new());
    let scenes = BoxSceneParams::default();
    let trials: Vec<_> = (0..120)
        .filter_map(|i| box_scene(11, i, &scenes))
        .map(|s| extraction_trial(&s, &params, &pose, &mut ex, &mut est))
        .collect();
    assert!(trials.len() >= 115);
    let ok: Vec<_> = trials.iter().filter(|t| t.outcome.is_ok()).collect();
    assert!(
        ok.len() * 100 >= trials.len() * 97,
        "{} of {} boxes gave a cloud",
        ok.len(),
        trials.len()
    );
    let mean = |f: fn(&&teabud::eval::ExtractTrial) -> f64| {
        ok.iter().map(f).sum::<f64>() / ok.len() as f64
    };
    let (precision, recall) = (mean(|t| t.precision), mean(|t| t.recall));
    assert!(precision > 0.93, "precision {precision}");
    assert!(recall > 0.85, "recall {recall}");
    let extracted = summarise(
        "extracted",
        &trials.iter().map(|t| t.pose).collect::<Vec<_>>(),
    );
    let ideal = summarise("ideal", &trials.iter().map(|t| t.ideal).collect::<Vec<_>>());
    eprintln!(
        "precision {precision:.3}, recall {recall:.3}; pose {:.1} % from extracted, {:.1} % from ideal clouds",
        extracted.correct_pct, ideal.correct_pct
    );
    // Extraction has a cost: foliage tilted in front of the shoot, shoots touching the
    // foliage or another shoot, shoot ends outside the range (docs/extract.md measures it).
    assert!(
        extracted.correct_pct >= 75.0,
        "{:.1} % correct from extracted clouds",
        extracted.correct_pct
    );
    assert!(
        extracted.correct_pct >= ideal.correct_pct - 15.0,
        "extraction costs {:.1} points of pose accuracy",
        ideal.correct_pct - extracted.correct_pct
    );
}

#[test]
fn the_output_never_exceeds_the_cap_and_buffers_are_reused_across_boxes() {
    let scenes = BoxSceneParams {
        distance_m: (0.2, 0.25),
        ..BoxSceneParams::default()
    };
    let params = ExtractParams {
        max_points: 300,
        ..ExtractParams::default()
    };
    let mut ex = Extractor::new();
    let mut out = Vec::new();
    for i in 0..6 {
        let s = box_scene(5, i, &scenes).unwrap();
        let view = DepthView {
            data: &s.depth,
            scale: s.depth_scale,
            rgb: None,
            up: None,
        };
        let stats = ex
            .extract(view, &s.camera, s.detection, &params, &mut out)
            .unwrap();
        assert!(
            out.len() <= 300 && stats.cluster_points > 300,
            "{} of {}",
            out.len(),
            stats.cluster_points
        );
        // The same box again gives the same cloud (nothing left over from the last one).
        let first = out.clone();
        ex.extract(view, &s.camera, s.detection, &params, &mut out)
            .unwrap();
        assert_eq!(first, out);
    }
}

#[test]
fn boxes_in_holes_or_off_the_image_are_no_cloud_results() {
    let s = box_scene(2, 0, &BoxSceneParams::default()).unwrap();
    let params = ExtractParams::default();
    let mut ex = Extractor::new();
    let mut out = Vec::new();
    let mut depth = s.depth.clone();
    let [x1, y1, x2, y2] = s.truth_box;
    // Punch the whole (grown) box out of the depth: a bud in a hole.
    let w = s.camera.width as usize;
    let (mx, my) = ((x2 - x1) * 0.3 + 2.0, (y2 - y1) * 0.3 + 2.0);
    for v in 0..s.camera.height as usize {
        for u in 0..w {
            let (u, v) = (u as f32, v as f32);
            if u >= x1 - mx && u < x2 + mx && v >= y1 - my && v < y2 + my {
                depth[v as usize * w + u as usize] = 0;
            }
        }
    }
    let view = DepthView {
        data: &depth,
        scale: s.depth_scale,
        rgb: None,
        up: None,
    };
    assert!(matches!(
        ex.extract(view, &s.camera, s.truth_box, &params, &mut out),
        Err(NoCloud::NoDepth { .. })
    ));
    let view = DepthView {
        data: &s.depth,
        scale: s.depth_scale,
        rgb: None,
        up: None,
    };
    assert!(matches!(
        ex.extract(
            view,
            &s.camera,
            [700.0, 10.0, 800.0, 50.0],
            &params,
            &mut out
        ),
        Err(NoCloud::EmptyBox(_))
    ));
    // A box half off the image still gives the shoot's visible part.
    let shifted = [x1 - (x2 - x1) * 0.5, y1, x2, y2];
    let ok = ex.extract(view, &s.camera, shifted, &params, &mut out);
    assert!(ok.is_ok(), "{ok:?}");
    assert!(
        ex.cluster_pixels()
            .iter()
            .filter(|&&k| s.owner[k as usize] == Owner::Target as u8)
            .count()
            > 100
    );
}
