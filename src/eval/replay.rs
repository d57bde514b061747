//! A replay scored against its recording's truth (`teabud eval-replay`): the scene's
//! `gt.json`, detection matching, correct poses and why the others are wrong.

use serde::{Deserialize, Serialize};

use crate::cloud::Point;
use crate::pose::{Deviation, Pose};

use super::pose::*;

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
    /// The bud's id, the same in every frame it is in (recordings without one cannot score
    /// tracking).
    #[serde(default)]
    pub id: Option<u64>,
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
    /// Which detection matched which true bud (`counted` says whether the bud counts), in
    /// scoring order.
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
    /// Whether the true bud is counted (visible enough, a box large enough): a detection
    /// on an uncounted bud is neither a hit nor a false detection.
    pub counted: bool,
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
                        pairs.push(MatchedBud {
                            seq: *seq,
                            detection: i,
                            truth: j,
                            counted: false,
                        });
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
                        counted: true,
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
