//! Extraction scored (`teabud eval-extract`, `teabud eval-scene`): a synthetic detection
//! through the chain and the estimator against its truth, and the rendered frames' cut
//! against a perfect one.

use serde::Serialize;

use super::pose::*;
use crate::cloud::Point;
use crate::pose::Pose;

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
