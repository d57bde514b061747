//! Tracking scored against a recording's truth, whose buds keep their id across frames: the
//! CLEAR-MOT counts over the picking targets (hits, misses, false targets, identity switches,
//! fragmentations, MOTA), and the fused poses beside the single-frame poses of the same buds.

use serde::Serialize;

use super::replay::{MatchedBud, SceneTruth};
use crate::pose::{Deviation, Pose};

/// What scoring needs of one published bud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedBud {
    /// The track its pose joined.
    pub track: Option<u64>,
    /// A picking target (its track confirmed).
    pub target: bool,
    /// Its own pose, camera frame.
    pub single: Option<Pose>,
    /// Its track's fused pose, camera frame.
    pub fused: Option<Pose>,
}

/// Tracking scores of a replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackScore {
    /// Distinct true buds counted in at least one frame.
    pub true_buds: usize,
    /// True buds counted, summed over frames.
    pub true_bud_frames: usize,
    /// Counted true buds covered by a picking target, summed over frames.
    pub hits: usize,
    /// Counted true buds without a picking target on them.
    pub misses: usize,
    /// Picking targets on no true bud.
    pub false_targets: usize,
    /// A true bud's target carried another track id than the last time it had one.
    pub id_switches: usize,
    /// A true bud's coverage by a target broke off and resumed.
    pub fragmentations: usize,
    /// Identity switches per 100 distinct true buds.
    pub id_switches_per_100: f64,
    /// Fragmentations per 100 distinct true buds.
    pub fragmentations_per_100: f64,
    /// 1 - (misses + false targets + identity switches) / true bud frames.
    pub mota: f64,
    /// Matched buds with both a single-frame and a fused pose: the set the two rates below
    /// are measured on.
    pub compared: usize,
    /// Correct single-frame poses of those.
    pub single_correct_rate: f64,
    /// Correct fused poses of the same buds.
    pub fused_correct_rate: f64,
}

/// Scores `frames` (per frame `seq`, its buds in record order) against `truth`, with the
/// detection-to-truth pairs of [`super::score_replay`]. None when the truth's buds carry no
/// ids.
pub fn score_tracks(
    truth: &SceneTruth,
    frames: &[(u64, Vec<TrackedBud>)],
    pairs: &[MatchedBud],
    min_visible: f64,
) -> Option<TrackScore> {
    use std::collections::{HashMap, HashSet};
    let by_seq: HashMap<u64, usize> = truth
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| (f.seq, i))
        .collect();
    if truth
        .frames
        .iter()
        .any(|f| f.buds.iter().any(|b| b.id.is_none()))
    {
        return None;
    }
    let pair_of: HashMap<(u64, usize), &MatchedBud> =
        pairs.iter().map(|m| ((m.seq, m.detection), m)).collect();
    let mut seen = HashSet::new();
    let mut last_track: HashMap<u64, u64> = HashMap::new();
    let mut covered_before: HashMap<u64, bool> = HashMap::new();
    let mut s = TrackScore {
        true_buds: 0,
        true_bud_frames: 0,
        hits: 0,
        misses: 0,
        false_targets: 0,
        id_switches: 0,
        fragmentations: 0,
        id_switches_per_100: f64::NAN,
        fragmentations_per_100: f64::NAN,
        mota: f64::NAN,
        compared: 0,
        single_correct_rate: f64::NAN,
        fused_correct_rate: f64::NAN,
    };
    let (mut single_ok, mut fused_ok) = (0usize, 0usize);
    for (seq, buds) in frames {
        let Some(&fi) = by_seq.get(seq) else { continue };
        let t = &truth.frames[fi];
        // The target on each counted true bud this frame.
        let mut target_on: HashMap<usize, u64> = HashMap::new();
        for (i, b) in buds.iter().enumerate() {
            let pair = pair_of.get(&(*seq, i));
            if let Some(m) = pair
                && m.counted
            {
                if let (Some(single), Some(fused), Some(tp)) = (
                    b.single,
                    b.fused,
                    Pose::from_vertices(&t.buds[m.truth].vertices),
                ) {
                    s.compared += 1;
                    single_ok += usize::from(Deviation::between(&single, &tp).correct());
                    fused_ok += usize::from(Deviation::between(&fused, &tp).correct());
                }
                if b.target {
                    target_on.insert(m.truth, b.track.unwrap_or(0));
                }
            } else if b.target && pair.is_none() {
                s.false_targets += 1;
            }
        }
        for (j, tb) in t.buds.iter().enumerate() {
            if !tb.labelled(min_visible) {
                continue;
            }
            let id = tb.id.expect("checked above");
            seen.insert(id);
            s.true_bud_frames += 1;
            let covered = target_on.get(&j).copied();
            let covered_earlier = last_track.contains_key(&id);
            match covered {
                Some(track) => {
                    s.hits += 1;
                    if last_track
                        .insert(id, track)
                        .is_some_and(|last| last != track)
                    {
                        s.id_switches += 1;
                    }
                }
                None => s.misses += 1,
            }
            // Covered again after a gap in its coverage.
            let before = covered_before.insert(id, covered.is_some());
            if before == Some(false) && covered.is_some() && covered_earlier {
                s.fragmentations += 1;
            }
        }
    }
    s.true_buds = seen.len();
    let per = |n: usize| 100.0 * n as f64 / s.true_buds as f64;
    if s.true_buds > 0 {
        s.id_switches_per_100 = per(s.id_switches);
        s.fragmentations_per_100 = per(s.fragmentations);
    }
    if s.true_bud_frames > 0 {
        s.mota =
            1.0 - (s.misses + s.false_targets + s.id_switches) as f64 / s.true_bud_frames as f64;
    }
    if s.compared > 0 {
        s.single_correct_rate = single_ok as f64 / s.compared as f64;
        s.fused_correct_rate = fused_ok as f64 / s.compared as f64;
    }
    Some(s)
}
