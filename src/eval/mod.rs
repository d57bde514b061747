//! Judging poses against ground truth: the `gt.json` schema and summary statistics.

use serde::{Deserialize, Serialize};

use crate::cloud::Point;
use crate::pose::{Deviation, Pose};

pub mod verify;

/// `gt.json` of a directory of synthetic clouds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Always `"m"`.
    pub units: String,
    /// One entry per cloud file.
    pub clouds: Vec<GtCloud>,
}

/// The true vertices of one cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtCloud {
    /// PLY file name, relative to the directory of `gt.json`.
    pub file: String,
    /// Bifurcation.
    pub v0: Point,
    /// Stem end.
    pub v1: Point,
    /// Bud tip.
    pub v2: Point,
    /// Leaf tip.
    pub v3: Point,
    /// Depth noise the cloud was generated with, mm at 0.35 m (informative).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_mm: Option<f64>,
    /// Camera-to-bifurcation distance, metres (informative).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// World-up in the camera frame, as the robot knows it from its calibration (optional;
    /// `teabud eval-pose --up-from-gt` uses it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<[f64; 3]>,
}

impl GtCloud {
    /// The true pose.
    pub fn pose(&self) -> Option<Pose> {
        Pose::from_vertices(&[self.v0, self.v1, self.v2, self.v3])
    }
}

/// Summary of one method over a set of clouds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Method label.
    pub method: String,
    /// Clouds given.
    pub clouds: usize,
    /// Clouds with a pose (the rest failed with an error).
    pub estimated: usize,
    /// Share of all clouds with a correct pose, percent.
    pub correct_pct: f64,
    /// Median and 90th percentile of the Z-axis error, degrees.
    pub z_deg: (f64, f64),
    /// Median and 90th percentile of the origin error, mm.
    pub origin_mm: (f64, f64),
    /// Median plane (X axis) error, degrees.
    pub plane_deg_median: f64,
    /// Share of the correct poses whose X points to the true side, percent.
    pub x_side_pct: f64,
    /// Median and 99th percentile of the time per cloud, ms.
    pub time_ms: (f64, f64),
    /// Median points handed to the search.
    pub points_used_median: f64,
    /// Estimates cut short by the budget or T.
    pub truncated: usize,
}

/// Nearest-rank percentile (q in 0..=1) of unsorted values; NaN when empty.
pub fn percentile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

/// One cloud's result for [`summarise`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// Errors against the truth, or None when the estimate failed.
    pub deviation: Option<Deviation>,
    /// Time, ms.
    pub time_ms: f64,
    /// Points handed to the search.
    pub points_used: usize,
    /// Cut short.
    pub truncated: bool,
}

impl Trial {
    /// The trial of one estimate (or of its failure) against the true pose.
    pub fn of(
        result: &Result<crate::pose::Estimate, crate::pose::EstimateError>,
        truth: &Pose,
    ) -> Self {
        match result {
            Ok(e) => Trial {
                deviation: Some(Deviation::between(&e.pose, truth)),
                time_ms: e.elapsed.as_secs_f64() * 1e3,
                points_used: e.points_used,
                truncated: e.truncated,
            },
            Err(_) => Trial::FAILED,
        }
    }

    /// A cloud that gave no estimate.
    pub const FAILED: Trial = Trial {
        deviation: None,
        time_ms: 0.0,
        points_used: 0,
        truncated: false,
    };
}

/// Summarises trials of one method.
pub fn summarise(method: &str, trials: &[Trial]) -> Summary {
    let ok: Vec<Deviation> = trials.iter().filter_map(|t| t.deviation).collect();
    let col = |f: fn(&Deviation) -> f64| ok.iter().map(f).collect::<Vec<_>>();
    let z = col(|d| d.z_deg);
    let o = col(|d| d.origin_m * 1e3);
    let pl = col(|d| d.plane_deg);
    let t: Vec<f64> = trials.iter().map(|t| t.time_ms).collect();
    let pts: Vec<f64> = trials.iter().map(|t| t.points_used as f64).collect();
    Summary {
        method: method.to_string(),
        clouds: trials.len(),
        estimated: ok.len(),
        correct_pct: 100.0 * ok.iter().filter(|d| d.correct()).count() as f64
            / trials.len().max(1) as f64,
        z_deg: (percentile(&z, 0.5), percentile(&z, 0.9)),
        origin_mm: (percentile(&o, 0.5), percentile(&o, 0.9)),
        plane_deg_median: percentile(&pl, 0.5),
        x_side_pct: {
            let correct: Vec<&Deviation> = ok.iter().filter(|d| d.correct()).collect();
            100.0 * correct.iter().filter(|d| d.x_same_side).count() as f64
                / correct.len().max(1) as f64
        },
        time_ms: (percentile(&t, 0.5), percentile(&t, 0.99)),
        points_used_median: percentile(&pts, 0.5),
        truncated: trials.iter().filter(|t| t.truncated).count(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A shoot at 0.3 m (stem down the image 15 mm, bud up, leaf to the side) and a cloud
    /// along its segments, 1 mm apart, the stem's points first.
    fn shoot() -> ([Point; 4], Vec<Point>) {
        let v = [
            [0.0, 0.0, 0.3],
            [0.0, 0.015, 0.3],
            [0.003, -0.02, 0.3],
            [-0.025, -0.015, 0.3],
        ];
        let mut cloud = Vec::new();
        for end in [v[1], v[2], v[3]] {
            for k in 1..=25 {
                let t = k as f32 / 25.0;
                cloud.push([0, 1, 2].map(|i| v[0][i] + (end[i] - v[0][i]) * t));
            }
        }
        (v, cloud)
    }

    fn dev(z_deg: f64, origin_m: f64) -> Deviation {
        Deviation {
            z_deg,
            origin_m,
            plane_deg: 0.0,
            x_same_side: true,
        }
    }

    #[test]
    fn wrong_poses_are_told_apart_by_what_the_cloud_holds() {
        let (v, cloud) = shoot();
        let miss = |c: &[Point], d: Option<Deviation>| classify_miss(c, &v, d.as_ref());
        assert_eq!(miss(&cloud, Some(dev(3.0, 0.002))), None);
        assert_eq!(miss(&cloud, None), Some(PoseMiss::NoPose));
        assert_eq!(miss(&cloud, Some(dev(30.0, 0.002))), Some(PoseMiss::ZOff));
        assert_eq!(
            miss(&cloud, Some(dev(5.0, 0.008))),
            Some(PoseMiss::OriginOff)
        );
        // Without the stem's 25 points (only the bud's and the leaf's near v0 stay).
        assert_eq!(
            miss(&cloud[25..], Some(dev(5.0, 0.008))),
            Some(PoseMiss::NoStem)
        );
        // Half the cloud a piece 5 cm beside the shoot.
        let mut mixed = cloud.clone();
        mixed.extend(cloud.iter().map(|p| [p[0] + 0.05, p[1], p[2]]));
        assert_eq!(miss(&mixed, Some(dev(30.0, 0.002))), Some(PoseMiss::Mixed));
        // All of it there.
        assert_eq!(
            miss(&mixed[cloud.len()..], Some(dev(30.0, 0.002))),
            Some(PoseMiss::WrongPiece)
        );
    }

    #[test]
    fn the_breakdown_counts_only_when_clouds_are_given() {
        let (v, cloud) = shoot();
        let truth = SceneTruth {
            classes: vec!["bl1".into()],
            frames: vec![SceneTruthFrame {
                seq: 0,
                up: [0.0, -1.0, 0.0],
                buds: vec![SceneTruthBud {
                    class: 0,
                    bbox: [10.0, 10.0, 50.0, 50.0],
                    visible: 1.0,
                    vertices: v,
                }],
            }],
        };
        let right = Pose::from_vertices(&v).unwrap();
        let tilted = Pose::from_axes(right.origin, right.z() + right.x(), right.x()).unwrap();
        fn frame(pose: Pose, c: Option<&[Point]>) -> Vec<(u64, Vec<ScoredDetection<'_>>)> {
            vec![(0, vec![([10.0, 10.0, 50.0, 50.0], 0.9, Some(pose), c)])]
        }
        let none = score_replay(&truth, &frame(tilted, None), 0.3);
        assert_eq!((none.misses, none.wrong_poses), (None, None));
        let score = score_replay(&truth, &frame(tilted, Some(&cloud)), 0.3);
        let m = score.misses.unwrap();
        assert_eq!((m.correct, m.z_off), (0, 1));
        let w = &score.wrong_poses.unwrap()[0];
        assert_eq!((w.seq, w.miss), (0, PoseMiss::ZOff));
        assert!((w.z_deg.unwrap() - 45.0).abs() < 1e-9 && w.origin_mm.unwrap() < 1e-9);
        let score = score_replay(&truth, &frame(right, Some(&cloud)), 0.3);
        assert_eq!(score.misses.unwrap().correct, 1);
        assert_eq!(score.wrong_poses, Some(vec![]));
    }

    #[test]
    fn percentiles() {
        let v = [5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(percentile(&v, 0.5), 3.0);
        assert_eq!(percentile(&v, 0.9), 5.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn gt_schema_round_trip() {
        let j = r#"{"units":"m","clouds":[{"file":"a.ply","v0":[0,0,0.3],"v1":[0,0.01,0.3],"v2":[0.01,-0.01,0.3],"v3":[-0.01,-0.01,0.31]}]}"#;
        let g: GroundTruth = serde_json::from_str(j).unwrap();
        assert_eq!(g.clouds[0].file, "a.ply");
        assert!(g.clouds[0].pose().is_some());
        let back: GroundTruth = serde_json::from_str(&serde_json::to_string(&g).unwrap()).unwrap();
        assert_eq!(back, g);
    }
}

/// One synthetic detection through cloud extraction and pose, against its truth.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtractTrial {
    /// The chain's report, or why there was no cloud.
    pub outcome: Result<crate::cloud::extract::ExtractStats, crate::cloud::extract::NoCloud>,
    /// Share of the chosen cluster's points that the shoot measured.
    pub precision: f64,
    /// Share of the shoot's measured pixels inside the box that the cluster holds.
    pub recall: f64,
    /// Extraction time, ms.
    pub extract_ms: f64,
    /// The pose from the extracted cloud.
    pub pose: Trial,
    /// The pose from the shoot's own measured pixels (a perfect extraction).
    pub ideal: Trial,
}

/// Runs `scene`'s detection through `extractor` and `estimator`, and the perfect cloud (the
/// shoot's measured pixels) through `estimator`, with the scene's `up`.
pub fn extraction_trial(
    scene: &crate::source::synth::boxes::BoxScene,
    params: &crate::cloud::extract::ExtractParams,
    pose: &crate::pose::PoseParams,
    extractor: &mut crate::cloud::extract::Extractor,
    estimator: &mut crate::pose::PoseEstimator,
) -> ExtractTrial {
    use crate::cloud::extract::DepthView;
    use crate::source::synth::boxes::Owner;
    let truth = Pose::from_vertices(&scene.vertices).expect("generator gives a proper shoot");
    let pose = crate::pose::PoseParams {
        up: scene.up,
        ..*pose
    };
    let mut run =
        |points: &[crate::cloud::Point]| Trial::of(&estimator.estimate(points, &pose), &truth);
    let depth = DepthView {
        data: &scene.depth,
        scale: scene.depth_scale,
        rgb: None,
        up: Some(scene.up),
    };
    let mut cloud = Vec::new();
    let t0 = std::time::Instant::now();
    let outcome = extractor.extract(depth, &scene.camera, scene.detection, params, &mut cloud);
    let extract_ms = t0.elapsed().as_secs_f64() * 1e3;
    let w = scene.camera.width as usize;
    let target = Owner::Target as u8;
    let (mut precision, mut recall) = (0.0, 0.0);
    let extracted = if let Ok(stats) = &outcome {
        let px = extractor.cluster_pixels();
        let hits = px
            .iter()
            .filter(|&&k| scene.owner[k as usize] == target)
            .count();
        let [u0, v0, u1, v1] = stats.pixels_box.map(|c| c as usize);
        let in_box = (v0..v1)
            .flat_map(|v| (u0..u1).map(move |u| v * w + u))
            .filter(|&k| scene.owner[k] == target)
            .count();
        precision = hits as f64 / px.len().max(1) as f64;
        recall = hits as f64 / in_box.max(1) as f64;
        run(&cloud)
    } else {
        Trial::FAILED
    };
    let ideal_cloud: Vec<crate::cloud::Point> = (0..scene.depth.len())
        .filter(|&k| scene.owner[k] == target)
        .map(|k| {
            let z = f32::from(scene.depth[k]) * scene.depth_scale;
            scene.camera.deproject([(k % w) as f32, (k / w) as f32], z)
        })
        .collect();
    ExtractTrial {
        outcome,
        precision,
        recall,
        extract_ms,
        pose: extracted,
        ideal: run(&ideal_cloud),
    }
}

/// Pose accuracy on clouds cut from rendered tea-field frames with their true boxes (the
/// extraction chain, then the estimator), against the cloud-level generator's clouds seen
/// by the same camera from the same elevations, one at each rendered bud's distance: the
/// check that the renderer's clouds are as realistic as the generator's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneCheck {
    /// Buds evaluated (visible at least `min_visible`, v0 at 0.2-0.6 m).
    pub buds: usize,
    /// Buds whose box gave no cloud.
    pub no_cloud: usize,
    /// Pose from the clouds cut from the frames.
    pub rendered: Summary,
    /// Pose from each bud's own measured pixels (a perfect cut of the same frames).
    pub ideal: Summary,
    /// Pose from as many cloud-level generator clouds.
    pub generated: Summary,
    /// Where the cut loses against the perfect cut.
    pub cut: CutBreakdown,
}

/// What the cut with the true boxes takes that is not the bud's, and what it leaves.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CutBreakdown {
    /// Pose from the cut's own points only (every point of another object taken out): the
    /// accuracy of a cut that took nothing foreign but missed what it missed.
    pub own_only: Summary,
    /// Cuts holding points of another BL1 shoot.
    pub with_other_bud: usize,
    /// Cuts holding points of an older leaf.
    pub with_older_leaf: usize,
    /// Cuts whose pose is wrong while their own points alone give a right one, holding points
    /// of another BL1 shoot (a cut may hold both kinds).
    pub lost_to_other_bud: usize,
    /// The same, holding points of an older leaf.
    pub lost_to_older_leaf: usize,
    /// Mean share of each bud's measured points that its cut missed, %.
    pub own_missed_pct: f64,
}

/// Runs [`SceneCheck`] on `recordings` recordings (seeds `seed`, `seed + 1`, ..) of
/// `frames` frames taken 8 cm apart.
pub fn scene_check(
    seed: u64,
    recordings: u64,
    frames: usize,
    min_visible: f64,
    scene: &crate::source::synth::scene::SceneParams,
    extract: &crate::cloud::extract::ExtractParams,
    pose: &crate::pose::PoseParams,
) -> SceneCheck {
    use crate::cloud::extract::{DepthView, Extractor};
    use crate::source::synth::clouds::{CloudSynthParams, generate_one};
    use crate::source::synth::scene::Scene;
    let (mut ex, mut est) = (Extractor::new(), crate::pose::PoseEstimator::new());
    let (mut rendered, mut ideal, mut no_cloud) = (Vec::new(), Vec::new(), 0);
    let (mut own_only, mut own_cut) = (Vec::new(), Vec::new());
    let (mut with, mut lost, mut missed) = ([0usize; 2], [0usize; 2], 0.0);
    let mut distances = Vec::new();
    let w = scene.camera.width as usize;
    let mut cloud = Vec::new();
    for r in 0..recordings {
        let s = Scene::new(seed + r, frames * 8, scene);
        for k in 0..frames {
            let f = s.render(k * 8);
            let view = DepthView {
                data: &f.depth,
                scale: scene.depth_unit_m as f32,
                rgb: Some(&f.rgb),
                up: Some(f.up),
            };
            for b in f.buds.iter().filter(|b| b.visible >= min_visible) {
                let v0 = b.vertices[0];
                let d = (v0[0] * v0[0] + v0[1] * v0[1] + v0[2] * v0[2]).sqrt();
                if !(0.2..=0.6).contains(&d) {
                    continue;
                }
                let truth =
                    Pose::from_vertices(&b.vertices).expect("generator gives a proper shoot");
                let params = crate::pose::PoseParams {
                    up: f.up,
                    up_measured: true,
                    ..*pose
                };
                let own: Vec<Point> = (0..f.depth.len())
                    .filter(|&k| f.owner[k] == b.id && f.depth[k] > 0)
                    .map(|k| {
                        let z = f32::from(f.depth[k]) * scene.depth_unit_m as f32;
                        scene.camera.deproject([(k % w) as f32, (k / w) as f32], z)
                    })
                    .collect();
                ideal.push(Trial::of(&est.estimate(&own, &params), &truth));
                distances.push(f64::from(d));
                match ex.extract(view, &scene.camera, b.bbox, extract, &mut cloud) {
                    Ok(_) => {
                        let cut = Trial::of(&est.estimate(&cloud, &params), &truth);
                        rendered.push(cut);
                        // The cut sorted by owner: the bud's own points, another shoot's,
                        // an older leaf's.
                        own_cut.clear();
                        let mut foreign = [false; 2];
                        for (&k, p) in ex.cluster_pixels().iter().zip(ex.cluster_points()) {
                            match f.owner[k as usize] {
                                o if o == b.id => own_cut.push(*p),
                                0 => {}
                                o => foreign[usize::from(!s.is_bud(o))] = true,
                            }
                        }
                        missed += 1.0 - own_cut.len() as f64 / own.len().max(1) as f64;
                        let clean = Trial::of(&est.estimate(&own_cut, &params), &truth);
                        own_only.push(clean);
                        let right = |t: &Trial| t.deviation.is_some_and(|d| d.correct());
                        for kind in 0..2 {
                            with[kind] += usize::from(foreign[kind]);
                            lost[kind] +=
                                usize::from(foreign[kind] && right(&clean) && !right(&cut));
                        }
                    }
                    Err(_) => {
                        no_cloud += 1;
                        rendered.push(Trial::FAILED);
                        own_only.push(Trial::FAILED);
                        missed += 1.0;
                    }
                }
            }
        }
    }
    let cam = scene.camera;
    let gen_params = CloudSynthParams {
        noise_mm: scene.noise_mm,
        distance_m: (0.2, 0.6),
        focal_px: f64::from(cam.fx),
        size: (cam.width, cam.height),
        depth_unit_m: scene.depth_unit_m,
        elevation_deg: crate::source::synth::scene::ELEVATION_DEG,
        ..CloudSynthParams::default()
    };
    // One generator cloud per rendered bud, at that bud's distance.
    let generated: Vec<Trial> = distances
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            let at = CloudSynthParams {
                distance_m: (d, d + 1e-3),
                ..gen_params
            };
            let c = generate_one(seed ^ 0xC10D, i as u64, &at);
            let truth = Pose::from_vertices(&c.vertices).expect("generator gives a proper shoot");
            let params = crate::pose::PoseParams {
                up: c.up,
                up_measured: true,
                ..*pose
            };
            Trial::of(&est.estimate(&c.points, &params), &truth)
        })
        .collect();
    SceneCheck {
        buds: rendered.len(),
        no_cloud,
        rendered: summarise("rendered frames, true boxes", &rendered),
        ideal: summarise("rendered frames, perfect cut", &ideal),
        generated: summarise("cloud generator", &generated),
        cut: CutBreakdown {
            own_only: summarise("rendered frames, cut's own points", &own_only),
            with_other_bud: with[0],
            with_older_leaf: with[1],
            lost_to_other_bud: lost[0],
            lost_to_older_leaf: lost[1],
            own_missed_pct: 100.0 * missed / own_only.len().max(1) as f64,
        },
    }
}

/// `gt.json` of a synthetic tea-field recording (`teabud synth scene`, `docs/scene.md`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SceneTruth {
    /// Class names.
    pub classes: Vec<String>,
    /// One entry per frame.
    pub frames: Vec<SceneTruthFrame>,
}

/// The truth of one frame.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SceneTruthFrame {
    /// The frame's `seq`.
    pub seq: u64,
    /// World-up in the camera frame.
    pub up: [f64; 3],
    /// The buds in view.
    pub buds: Vec<SceneTruthBud>,
}

/// The truth of one bud in one frame.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SceneTruthBud {
    /// Class index.
    pub class: u32,
    /// Box of its visible pixels.
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
    /// Share of its pixels the camera sees (not hidden, inside the image).
    pub visible: f64,
    /// v0..v3, metres, camera frame.
    pub vertices: [Point; 4],
}

/// Boxes narrower or lower than this (pixels) are not labelled in `teabud synth dataset`
/// and not counted when a replay is scored.
pub const MIN_LABEL_BOX_PX: f32 = 4.0;

impl SceneTruthBud {
    /// Whether the bud counts as a labelled bud: visible at least `min_visible` and a box of
    /// at least [`MIN_LABEL_BOX_PX`] each way (the YOLO dataset's rule).
    pub fn labelled(&self, min_visible: f64) -> bool {
        let [x1, y1, x2, y2] = self.bbox;
        self.visible >= min_visible && x2 - x1 >= MIN_LABEL_BOX_PX && y2 - y1 >= MIN_LABEL_BOX_PX
    }
}

impl SceneTruth {
    /// Reads `gt.json`, naming the file in errors.
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// Detection accuracy and pose accuracy of a replay against a recording's truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayScore {
    /// Frames scored.
    pub frames: usize,
    /// True buds (visible at least the threshold).
    pub truth_buds: usize,
    /// Detections.
    pub detections: usize,
    /// Detections matched to a true bud at IoU >= 0.5 (greedy, highest score first).
    pub matched: usize,
    /// matched / detections.
    pub precision: f64,
    /// matched / true buds.
    pub recall: f64,
    /// Matched buds with a pose.
    pub poses: usize,
    /// Detections with a published pose (a picking target: not rejected by the
    /// verification), those matched to an uncounted bud left out.
    pub published: usize,
    /// Published poses on a true bud / published poses: how often the arm is sent to a bud.
    pub published_precision: f64,
    /// Correct poses (Z within 15 degrees, origin within 5 mm) / matched buds.
    pub pose_correct_rate: f64,
    /// Correct poses / true buds (detection and pose together).
    pub pose_correct_of_truth: f64,
    /// Median origin error of the matched poses, mm.
    pub origin_mm_median: f64,
    /// Median Z error of the matched poses, degrees.
    pub z_deg_median: f64,
    /// Why the matched buds have no correct pose, when the detections carried their clouds
    /// (`teabud eval-replay --breakdown`).
    pub misses: Option<MissCounts>,
    /// The matched buds without a correct pose, one by one, with the same breakdown (frame
    /// and box, to find them in `teabud replay --annotate` pictures and `--save-clouds`
    /// PLYs of the same recording).
    pub wrong_poses: Option<Vec<WrongPose>>,
    /// Which detection matched which true bud (counted ones only), in scoring order.
    #[serde(skip)]
    pub pairs: Vec<MatchedBud>,
}

/// A detection matched to a counted true bud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MatchedBud {
    /// The frame's `seq`.
    pub seq: u64,
    /// Index of the detection in the frame's detections.
    pub detection: usize,
    /// Index of the true bud in the frame's truth.
    pub truth: usize,
}

/// One matched bud without a correct pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WrongPose {
    /// The frame's `seq`.
    pub seq: u64,
    /// The detection's box, colour image pixels.
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
    /// Why, by what its cloud holds.
    pub miss: PoseMiss,
    /// Z error, degrees (None without a pose).
    pub z_deg: Option<f64>,
    /// Origin error, mm (None without a pose).
    pub origin_mm: Option<f64>,
}

/// One detection of a replay to score: box, score, camera-frame pose and, for the breakdown
/// of wrong poses, the cloud the pose was fitted to (camera frame).
pub type ScoredDetection<'a> = ([f32; 4], f32, Option<Pose>, Option<&'a [Point]>);

/// Why a matched bud has no correct pose: what the cut cloud holds, judged against the true
/// shoot (the segments v0-v1, v0-v2, v0-v3). The first that applies, in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseMiss {
    /// No pose (no usable cloud, or a degenerate one).
    NoPose,
    /// At least 80 % of the cloud lies more than 12 mm from the true shoot: the cut took
    /// another object (an older leaf in front, the shoot beside it).
    WrongPiece,
    /// The cloud holds (almost) no point of the true stem: Z, the stem's direction, had
    /// nothing to rest on (the stem is hidden in the frame, outside the box, or cut away).
    NoStem,
    /// The stem is there, and 20-80 % of the cloud is foreign.
    Mixed,
    /// A clean cloud with the stem, and Z more than 15 degrees off.
    ZOff,
    /// A clean cloud with the stem, Z right, and the origin more than 5 mm off.
    OriginOff,
}

/// Counts of [`PoseMiss`] over a replay's matched buds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct MissCounts {
    /// Matched buds with a correct pose.
    pub correct: usize,
    /// See [`PoseMiss::NoPose`].
    pub no_pose: usize,
    /// See [`PoseMiss::WrongPiece`].
    pub wrong_piece: usize,
    /// See [`PoseMiss::NoStem`].
    pub no_stem: usize,
    /// See [`PoseMiss::Mixed`].
    pub mixed: usize,
    /// See [`PoseMiss::ZOff`].
    pub z_off: usize,
    /// See [`PoseMiss::OriginOff`].
    pub origin_off: usize,
}

impl MissCounts {
    /// The counts of `correct` poses and of the `wrong` ones by class.
    fn of(correct: usize, wrong: &[WrongPose]) -> Self {
        let mut m = Self {
            correct,
            ..Self::default()
        };
        for w in wrong {
            *match w.miss {
                PoseMiss::NoPose => &mut m.no_pose,
                PoseMiss::WrongPiece => &mut m.wrong_piece,
                PoseMiss::NoStem => &mut m.no_stem,
                PoseMiss::Mixed => &mut m.mixed,
                PoseMiss::ZOff => &mut m.z_off,
                PoseMiss::OriginOff => &mut m.origin_off,
            } += 1;
        }
        m
    }

    /// The counts with a label each, in [`PoseMiss`] order after the correct ones.
    pub fn rows(&self) -> [(&'static str, usize); 7] {
        [
            ("correct", self.correct),
            ("no pose", self.no_pose),
            (
                "wrong piece (>= 80 % of the cloud off the shoot)",
                self.wrong_piece,
            ),
            ("no stem in the cloud", self.no_stem),
            ("stem in the cloud, 20-80 % foreign", self.mixed),
            ("clean cloud with stem: Z > 15 deg off", self.z_off),
            ("clean cloud with stem: origin > 5 mm off", self.origin_off),
        ]
    }
}

/// A cloud point belongs to the shoot when it lies this close to one of its segments...
const SHOOT_REACH_M: f32 = 0.012;
/// ...and to the stem when this close to the stem's segment (and nearer it than to the bud's
/// and the leaf's; the stem is 0.8-1.5 mm in radius, the depth noise about 1 mm).
const STEM_REACH_M: f32 = 0.0025;
/// A cloud with at most this many stem points has no stem.
const MAX_STEMLESS_POINTS: usize = 2;

/// Why a pose is wrong, or None when it is correct (`dev` None: no pose). `truth` is v0..v3
/// of the true shoot, `cloud` the points the pose was fitted to, both in one frame.
pub fn classify_miss(
    cloud: &[Point],
    truth: &[Point; 4],
    dev: Option<&Deviation>,
) -> Option<PoseMiss> {
    let dev = match dev {
        None => return Some(PoseMiss::NoPose),
        Some(d) if d.correct() => return None,
        Some(d) => d,
    };
    use crate::pose::loss::Edge;
    let stem_edge = Edge::new(&truth[1], &truth[0]);
    let (bud, leaf) = (
        Edge::new(&truth[0], &truth[2]),
        Edge::new(&truth[0], &truth[3]),
    );
    let (mut foreign, mut stem) = (0usize, 0usize);
    for p in cloud {
        let ds = stem_edge.dist2_segment(p);
        let other = bud.dist2_segment(p).min(leaf.dist2_segment(p));
        if ds.min(other) > SHOOT_REACH_M * SHOOT_REACH_M {
            foreign += 1;
        } else if ds <= STEM_REACH_M * STEM_REACH_M && ds < other {
            stem += 1;
        }
    }
    let share = foreign as f64 / cloud.len().max(1) as f64;
    Some(if share >= 0.8 {
        PoseMiss::WrongPiece
    } else if stem <= MAX_STEMLESS_POINTS {
        PoseMiss::NoStem
    } else if share >= 0.2 {
        PoseMiss::Mixed
    } else if dev.z_deg > crate::pose::frame::CORRECT_Z_DEG {
        PoseMiss::ZOff
    } else {
        PoseMiss::OriginOff
    })
}

/// Scores frames' detections and camera-frame poses against the truth. `frames` holds per
/// frame its `seq` and its detections; true buds that are not labelled
/// ([`SceneTruthBud::labelled`]) are not counted, and a detection matching one is not a
/// false positive either.
pub fn score_replay(
    truth: &SceneTruth,
    frames: &[(u64, Vec<ScoredDetection<'_>>)],
    min_visible: f64,
) -> ReplayScore {
    use crate::detect::decode::iou;
    let by_seq: std::collections::HashMap<u64, &SceneTruthFrame> =
        truth.frames.iter().map(|f| (f.seq, f)).collect();
    let (mut truth_buds, mut detections, mut matched, mut poses, mut correct) = (0, 0, 0, 0, 0);
    let (mut published, mut published_on_bud) = (0, 0);
    let (mut origin, mut z) = (Vec::new(), Vec::new());
    let mut scored = 0;
    // The breakdown of wrong poses, when the detections carry their clouds.
    let breakdown = frames.iter().any(|(_, d)| d.iter().any(|x| x.3.is_some()));
    let mut wrong_poses = breakdown.then(Vec::new);
    let mut pairs = Vec::new();
    for (seq, dets) in frames {
        let Some(t) = by_seq.get(seq) else { continue };
        scored += 1;
        let mut taken = vec![false; t.buds.len()];
        let counted = |b: &SceneTruthBud| b.labelled(min_visible);
        truth_buds += t.buds.iter().filter(|b| counted(b)).count();
        let mut order: Vec<usize> = (0..dets.len()).collect();
        order.sort_by(|&a, &b| dets[b].1.total_cmp(&dets[a].1));
        for i in order {
            let (bbox, _, pose, cloud) = &dets[i];
            let best = (0..t.buds.len())
                .filter(|&j| !taken[j])
                .map(|j| (j, iou(bbox, &t.buds[j].bbox)))
                .filter(|&(_, o)| o >= 0.5)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((j, _)) => {
                    taken[j] = true;
                    if !counted(&t.buds[j]) {
                        continue;
                    }
                    detections += 1;
                    matched += 1;
                    published += usize::from(pose.is_some());
                    published_on_bud += usize::from(pose.is_some());
                    pairs.push(MatchedBud {
                        seq: *seq,
                        detection: i,
                        truth: j,
                    });
                    let mut dev = None;
                    if let (Some(p), Some(tp)) = (pose, Pose::from_vertices(&t.buds[j].vertices)) {
                        poses += 1;
                        let d = Deviation::between(p, &tp);
                        correct += usize::from(d.correct());
                        origin.push(d.origin_m * 1e3);
                        z.push(d.z_deg);
                        dev = Some(d);
                    }
                    if let Some(w) = wrong_poses.as_mut() {
                        let v = &t.buds[j].vertices;
                        if let Some(miss) = classify_miss(cloud.unwrap_or(&[]), v, dev.as_ref()) {
                            w.push(WrongPose {
                                seq: *seq,
                                bbox: *bbox,
                                miss,
                                z_deg: dev.map(|d| d.z_deg),
                                origin_mm: dev.map(|d| d.origin_m * 1e3),
                            });
                        }
                    }
                }
                None => {
                    detections += 1;
                    published += usize::from(pose.is_some());
                }
            }
        }
    }
    let ratio = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    ReplayScore {
        frames: scored,
        truth_buds,
        detections,
        matched,
        precision: ratio(matched, detections),
        recall: ratio(matched, truth_buds),
        poses,
        published,
        published_precision: ratio(published_on_bud, published),
        pose_correct_rate: ratio(correct, matched),
        pose_correct_of_truth: ratio(correct, truth_buds),
        origin_mm_median: percentile(&origin, 0.5),
        z_deg_median: percentile(&z, 0.5),
        misses: wrong_poses.as_deref().map(|w| MissCounts::of(correct, w)),
        wrong_poses,
        pairs,
    }
}

/// A detector that returns a recording's true boxes (score 1), for measuring the stages
/// after detection on their own (`teabud replay --detector truth`).
pub struct TruthDetect {
    names: Vec<String>,
    boxes: std::collections::HashMap<u64, Vec<(u32, [f32; 4])>>,
}

impl TruthDetect {
    /// The true boxes of the labelled buds ([`SceneTruthBud::labelled`]).
    pub fn new(truth: &SceneTruth, min_visible: f64) -> Self {
        let boxes = truth
            .frames
            .iter()
            .map(|f| {
                let b = f
                    .buds
                    .iter()
                    .filter(|b| b.labelled(min_visible))
                    .map(|b| (b.class, b.bbox))
                    .collect();
                (f.seq, b)
            })
            .collect();
        Self {
            names: truth.classes.clone(),
            boxes,
        }
    }
}

impl crate::pipeline::Detect for TruthDetect {
    fn names(&self) -> &[String] {
        &self.names
    }

    fn detect(
        &mut self,
        frame: &crate::source::RgbdFrame,
        _hurry: bool,
        out: &mut crate::detect::Detections,
    ) -> Result<bool, crate::pipeline::DetectError> {
        out.clear();
        for &(class_id, bbox) in self.boxes.get(&frame.seq).into_iter().flatten() {
            let d = crate::detect::Detection {
                class_id,
                score: 1.0,
                bbox,
            };
            if out.push(d).is_err() {
                break;
            }
        }
        Ok(false)
    }
}
