//! How well [`crate::pose::verify`] tells shoots from what a detector wrongly boxes: rendered
//! tea-field frames, cut with the boxes of true BL1 buds, of older (mature) leaves, and of
//! bare canopy, each through extraction, pose and verification.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::cloud::Point;
use crate::cloud::extract::{DepthView, ExtractParams, Extractor};
use crate::pose::verify::{Evidence, VerifyParams, verify};
use crate::pose::{PoseEstimator, PoseParams};
use crate::source::synth::scene::{Scene, SceneParams};

/// What a box holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BoxKind {
    /// A BL1 shoot (visible at least `min_visible`).
    Bud,
    /// An older leaf: a blade 1.6-2.2 times a young one on its stem, no bud.
    OlderLeaf,
    /// Canopy and ground only, the size of a bud's box.
    Canopy,
}

/// One box through extraction, pose and verification.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyTrial {
    /// Recording seed.
    pub seed: u64,
    /// Frame of the recording.
    pub frame: usize,
    /// What the box holds.
    pub kind: BoxKind,
    /// `[x1, y1, x2, y2]`, pixels.
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
    /// The evidence, when a pose was estimated.
    pub evidence: Option<Evidence>,
    /// The confidence at score 1.
    pub confidence: Option<f64>,
    /// Why it was rejected; None: kept as a target. `no_pose` when no pose was estimated.
    pub rejected: Option<String>,
}

/// Kept and rejected boxes of one kind.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct KindCounts {
    /// Boxes.
    pub boxes: usize,
    /// No cloud or no pose (never a target).
    pub no_pose: usize,
    /// Kept as targets.
    pub kept: usize,
    /// Rejected by the checks.
    pub rejected: usize,
}

/// The counts per kind and every trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyCheck {
    /// True buds.
    pub bud: KindCounts,
    /// Older leaves.
    pub older_leaf: KindCounts,
    /// Bare canopy.
    pub canopy: KindCounts,
    /// Every box, in order.
    pub trials: Vec<VerifyTrial>,
}

/// Least visible pixels of an older leaf for its box to be tried.
const MIN_LEAF_PIXELS: usize = 150;

/// Runs the check on `recordings` recordings (seeds `seed`, `seed + 1`, ..) of `frames`
/// frames 8 cm apart. Per frame: every bud at least `min_visible` visible, every older leaf
/// with at least 150 visible pixels, and as many canopy boxes as buds (a bud's box size at a
/// random place holding no shoot or leaf pixel).
#[allow(clippy::too_many_arguments)]
pub fn verify_check(
    seed: u64,
    recordings: u64,
    frames: usize,
    min_visible: f64,
    scene: &SceneParams,
    extract: &ExtractParams,
    pose: &PoseParams,
    params: &VerifyParams,
) -> VerifyCheck {
    let (mut ex, mut est) = (Extractor::new(), PoseEstimator::new());
    let mut cloud: Vec<Point> = Vec::new();
    let mut scratch = Vec::new();
    let cam = scene.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut trials = Vec::new();
    for r in 0..recordings {
        let s = Scene::new(seed + r, frames * 8, scene);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + r);
        for k in 0..frames {
            let f = s.render(k * 8);
            let view = DepthView {
                data: &f.depth,
                scale: scene.depth_unit_m as f32,
                rgb: Some(&f.rgb),
                up: Some(f.up),
            };
            let mut boxes: Vec<(BoxKind, [f32; 4])> = f
                .buds
                .iter()
                .filter(|b| b.visible >= min_visible)
                .map(|b| (BoxKind::Bud, b.bbox))
                .collect();
            // Older leaves' boxes from the owner map.
            let mut extents: std::collections::BTreeMap<u32, ([usize; 4], usize)> =
                Default::default();
            for (i, &o) in f.owner.iter().enumerate() {
                if o == 0 || s.is_bud(o) {
                    continue;
                }
                let (u, v) = (i % w, i / w);
                let e = extents.entry(o).or_insert(([u, v, u, v], 0));
                e.0 = [e.0[0].min(u), e.0[1].min(v), e.0[2].max(u), e.0[3].max(v)];
                e.1 += 1;
            }
            for (b, n) in extents.values() {
                let touches = b[0] == 0 || b[1] == 0 || b[2] + 1 == w || b[3] + 1 == h;
                if *n >= MIN_LEAF_PIXELS && !touches {
                    let bbox = [
                        b[0] as f32,
                        b[1] as f32,
                        b[2] as f32 + 1.0,
                        b[3] as f32 + 1.0,
                    ];
                    boxes.push((BoxKind::OlderLeaf, bbox));
                }
            }
            // Canopy boxes the size of the frame's bud boxes.
            let sizes: Vec<[f32; 2]> = f
                .buds
                .iter()
                .map(|b| [b.bbox[2] - b.bbox[0], b.bbox[3] - b.bbox[1]])
                .filter(|s| s[0] >= 8.0 && s[1] >= 8.0)
                .collect();
            let wanted = boxes.iter().filter(|b| b.0 == BoxKind::Bud).count();
            let mut placed = 0;
            for _ in 0..wanted * 20 {
                if placed == wanted || sizes.is_empty() {
                    break;
                }
                let [bw, bh] = sizes[rng.random_range(0..sizes.len())];
                let x0 = rng.random_range(0.0..(w as f32 - bw).max(1.0));
                let y0 = rng.random_range(0.0..(h as f32 - bh).max(1.0));
                let bbox = [x0, y0, x0 + bw, y0 + bh];
                let clean = (y0 as usize..(y0 + bh) as usize)
                    .all(|v| (x0 as usize..(x0 + bw) as usize).all(|u| f.owner[v * w + u] == 0));
                if clean {
                    boxes.push((BoxKind::Canopy, bbox));
                    placed += 1;
                }
            }
            for (kind, bbox) in boxes {
                let pp = PoseParams {
                    up: f.up,
                    up_measured: true,
                    ..*pose
                };
                let mut trial = VerifyTrial {
                    seed: seed + r,
                    frame: k * 8,
                    kind,
                    bbox,
                    evidence: None,
                    confidence: None,
                    rejected: Some("no_pose".into()),
                };
                if ex.extract(view, &cam, bbox, extract, &mut cloud).is_ok()
                    && let Ok(e) = est.estimate(&cloud, &pp)
                    && let Some(ev) = Evidence::measure(
                        est.used_cloud(),
                        &e.vertices,
                        bbox,
                        [cam.fx, cam.fy],
                        &mut scratch,
                    )
                {
                    let v = verify(1.0, &ev, e.stem_support, e.stem_hidden, params);
                    trial.evidence = Some(ev);
                    trial.confidence = Some(v.confidence);
                    trial.rejected = v.rejected.map(|r| r.code().to_string());
                }
                trials.push(trial);
            }
        }
    }
    let count = |kind: BoxKind| {
        let mut c = KindCounts::default();
        for t in trials.iter().filter(|t| t.kind == kind) {
            c.boxes += 1;
            match t.rejected.as_deref() {
                None => c.kept += 1,
                Some("no_pose") => c.no_pose += 1,
                Some(_) => c.rejected += 1,
            }
        }
        c
    };
    VerifyCheck {
        bud: count(BoxKind::Bud),
        older_leaf: count(BoxKind::OlderLeaf),
        canopy: count(BoxKind::Canopy),
        trials,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rendered frames cut with true, older-leaf and canopy boxes: the true buds are kept,
    /// the canopy boxes are never targets, the older leaves longer than a shoot are
    /// rejected, and without the checks they would all have been targets.
    #[test]
    fn true_buds_are_kept_and_mature_leaves_and_canopy_are_not_targets() {
        let scene = SceneParams::default();
        let pose = PoseParams {
            budget: std::time::Duration::from_secs(1),
            ..PoseParams::default()
        };
        let on = VerifyParams::default();
        let run = |p: &VerifyParams| {
            verify_check(910, 1, 3, 0.5, &scene, &ExtractParams::default(), &pose, p)
        };
        let r = run(&on);
        assert!(
            r.bud.boxes >= 20 && r.older_leaf.boxes >= 10,
            "{:?}",
            (r.bud, r.older_leaf)
        );
        let posed = r.bud.boxes - r.bud.no_pose;
        assert!(r.bud.kept as f64 >= 0.95 * posed as f64, "{:?}", r.bud);
        assert!(
            r.canopy.kept as f64 <= 0.1 * r.canopy.boxes as f64,
            "{:?}",
            r.canopy
        );
        assert!(r.older_leaf.rejected >= 3, "{:?}", r.older_leaf);
        for t in r.trials.iter().filter(|t| t.kind == BoxKind::OlderLeaf) {
            if let Some(e) = t.evidence
                && e.extent_mm > on.max_extent_mm
            {
                assert!(t.rejected.is_some(), "{t:?}");
            }
        }
        let off = run(&VerifyParams {
            enabled: false,
            ..on
        });
        assert_eq!(off.older_leaf.rejected, 0);
        assert_eq!(
            off.older_leaf.kept,
            r.older_leaf.kept + r.older_leaf.rejected
        );
    }
}
