//! Buds tracked across frames: stable ids, a confirmed/tentative/lost state, and a pose
//! fused over each track's recent observations with outliers left out.
//!
//! Tracks are associated in the image, on the detection boxes, as SORT does: a box moves
//! with the camera by a few pixels a frame and keeps its size, while the pose origin of a
//! bud can jump by a centimetre between frames (a neighbour's leaf in the cut), often more
//! than buds in a dense canopy lie apart. The scene is still and the camera moves (the arm
//! carries it), so every box moves alike: each frame the tracker estimates that common
//! motion first, as the displacement from a track's predicted box centre to an observed one
//! (within [`TrackParams::search_px`]) that the most other such displacements agree with (to
//! [`TrackParams::agree_px`]); with fewer than two agreeing the constant-velocity prediction
//! stands. Then tracks and observations are paired greedily, highest overlap first, at an
//! IoU of at least [`TrackParams::min_iou`], and what is left on both sides at
//! [`TrackParams::reacquire_iou`]. The poses' own motion (in the camera frame, or none in
//! the robot-base frame) is the median of the paired poses' displacements.
//!
//! A track's fused origin is the median of its recent origins (each carried along by the
//! motions since it was seen); its fused Z the mean of the recent Z axes that agree with the
//! most others to [`TrackParams::z_inlier_deg`], so a single-frame pose that took a leaf
//! for the stem does not move it. A track is confirmed after [`TrackParams::confirm_hits`]
//! observations; only a confirmed track is a picking target. A tentative track that misses a
//! frame is dropped; a confirmed one is kept (lost) for [`TrackParams::max_misses`] frames.
//!
//! Pure: observations and the frame's time in, the tracks out; fixed capacity
//! ([`MAX_TRACKS`] tracks, [`HISTORY`] observations each).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::params::{ParamErrors, Positive, Section};

/// Most tracks held at once; observations beyond them start no track.
pub const MAX_TRACKS: usize = 128;
/// Most observations a track fuses (the newest).
pub const HISTORY: usize = 16;
/// Most (track, observation) pairs the motion estimate weighs.
const MAX_PAIRS: usize = 1024;

crate::section! {
    /// Buds tracked across frames: stable ids, fused poses, and which are picking targets.
    pub struct TrackParams("track"): Copy {
        /// Track the buds; false: every frame stands alone and every verified pose is a
        /// target.
        pub enabled: bool = true;
        /// An observation joins a track when its box overlaps the track's predicted box
        /// (after the scene's estimated motion) by at least this IoU.
        pub min_iou: f64 = 0.3, in 0.0..=1.0;
        /// An observation that no track took at min_iou joins a track that no observation
        /// took at this IoU, before it starts a track of its own: a box that changed shape
        /// (a leaf moved over the bud, the image's edge) keeps its bud's id.
        pub reacquire_iou: f64 = 0.1, in 0.0..=1.0;
        /// Largest motion of a box between two frames that the motion estimate considers,
        /// pixels (the camera's speed over the frame interval, with margin).
        pub search_px: f64 = 80.0, in Positive;
        /// Box displacements within this of each other agree on the scene's motion, pixels.
        pub agree_px: f64 = 3.0, in Positive;
        /// Observations that confirm a track: from then on it is a picking target.
        pub confirm_hits: u32 = 3, in 1..=1000;
        /// Frames a confirmed track is kept without an observation (lost) before it is
        /// dropped.
        pub max_misses: u32 = 5, in 0..=1000;
        /// Recent observations fused into a track's pose.
        pub history: usize = 16, in 1..=HISTORY;
        /// Z axes within this angle of each other agree; the largest agreeing group is fused
        /// and the others are outliers, degrees.
        pub z_inlier_deg: f64 = 20.0, in Positive;
    }
}

impl TrackParams {
    /// Checks every value; the error names each bad one.
    pub fn validate(&self) -> Result<(), ParamErrors> {
        let mut bad = ParamErrors::default();
        self.check_ranges(&mut bad);
        if self.reacquire_iou > self.min_iou {
            bad.push(
                "track",
                "reacquire_iou",
                format!("{} (must be at most min_iou)", self.reacquire_iou),
            );
        }
        if self.search_px < self.agree_px {
            bad.push(
                "track",
                "search_px",
                format!("{} (must be at least agree_px)", self.search_px),
            );
        }
        bad.into_result()
    }
}

/// One bud's pose in one frame, in the frame tracking runs in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The detection's box `[x1, y1, x2, y2]`, image pixels.
    pub bbox: [f32; 4],
    /// Origin (the bifurcation), metres.
    pub origin: Vector3<f64>,
    /// The bud frame's X axis (unit).
    pub x: Vector3<f64>,
    /// The bud frame's Z axis, the growth direction (unit).
    pub z: Vector3<f64>,
}

/// Where a track stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackState {
    /// Seen fewer than `confirm_hits` times: not a target yet.
    Tentative,
    /// Seen often enough, and in this frame: a picking target.
    Confirmed,
    /// Confirmed, but not seen in this frame: kept for `max_misses` frames, not a target.
    Lost,
}

/// A track as one frame leaves it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackView {
    /// Stable id (1, 2, ..; never reused in a run).
    pub id: u64,
    /// Its state.
    pub state: TrackState,
    /// Frames since the track began (0 in its first frame).
    pub age: u32,
    /// Observations so far.
    pub hits: u32,
    /// Frames in a row without an observation.
    pub misses: u32,
    /// The observation (its index in the frame's list) that joined the track this frame.
    pub observation: Option<usize>,
    /// Fused origin, metres.
    pub origin: Vector3<f64>,
    /// Fused rotation: Z fused, X the newest agreeing observation's, made orthogonal.
    pub rotation: Rotation3<f64>,
    /// Observations in the history whose Z agrees with the fused one.
    pub inliers: usize,
}

impl TrackView {
    /// The fused Z axis.
    pub fn z(&self) -> Vector3<f64> {
        self.rotation.matrix().column(2).into_owned()
    }

    /// The fused rotation as a unit quaternion.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&self.rotation)
    }
}

#[derive(Debug, Clone)]
struct Track {
    id: u64,
    state: TrackState,
    age: u32,
    hits: u32,
    misses: u32,
    /// Fused origin, carried along by the scene's motion.
    origin: Vector3<f64>,
    /// The last box, moved by the image motion since.
    bbox: [f64; 4],
    /// Recent observations, oldest first, their origins carried along too.
    history: heapless::Deque<Observation, HISTORY>,
    rotation: Rotation3<f64>,
    inliers: usize,
}

/// The tracker of one stream.
#[derive(Debug, Clone)]
pub struct Tracker {
    params: TrackParams,
    tracks: heapless::Vec<Track, MAX_TRACKS>,
    next_id: u64,
    last_time_s: Option<f64>,
    /// The boxes' velocity in the image, pixels per second.
    image_velocity: [f64; 2],
    /// The poses' velocity in the tracking frame, metres per second.
    velocity: Vector3<f64>,
    pairs: Vec<(usize, usize, f64)>,
    shifts: Vec<[f64; 2]>,
    moves: Vec<Vector3<f64>>,
    taken: Vec<bool>,
}

impl Tracker {
    /// A tracker with no tracks.
    pub fn new(params: TrackParams) -> Self {
        Self {
            params,
            tracks: heapless::Vec::new(),
            next_id: 1,
            last_time_s: None,
            image_velocity: [0.0; 2],
            velocity: Vector3::zeros(),
            pairs: Vec::with_capacity(MAX_PAIRS),
            shifts: Vec::with_capacity(MAX_PAIRS),
            moves: Vec::new(),
            taken: Vec::new(),
        }
    }

    /// Takes one frame's observations (None: a bud without a pose, not tracked) at
    /// `time_s`, and writes every track the frame leaves into `out`. A frame older than the
    /// last one (frames completed out of order) is not tracked: returns false, `out` empty.
    pub fn update(
        &mut self,
        time_s: f64,
        observations: &[Option<Observation>],
        out: &mut Vec<TrackView>,
    ) -> bool {
        out.clear();
        let dt = match self.last_time_s {
            _ if !time_s.is_finite() => return false,
            Some(last) if time_s < last => return false,
            Some(last) => time_s - last,
            None => 0.0,
        };
        self.last_time_s = Some(time_s);
        let p = self.params;
        // The boxes' motion: predicted, then the shift the observations agree on.
        let predicted = self.image_velocity.map(|v| v * dt);
        let shift = self.image_shift(predicted, observations, p.search_px, p.agree_px);
        let motion = [0, 1].map(|a| predicted[a] + shift.map_or(0.0, |s| s[a]));
        if let Some(s) = shift
            && dt > 0.0
        {
            for (v, s) in self.image_velocity.iter_mut().zip(s) {
                *v += s / dt;
            }
        }
        for t in self.tracks.iter_mut() {
            for (k, c) in t.bbox.iter_mut().enumerate() {
                *c += motion[k % 2];
            }
        }
        // Pairs by overlap, highest first, each track and observation used once; then the
        // lower overlap for what is left.
        let mut matched_track = [None::<usize>; MAX_TRACKS];
        self.taken.clear();
        self.taken.resize(observations.len(), false);
        for least in [p.min_iou, p.reacquire_iou] {
            self.pairs.clear();
            for (i, t) in self.tracks.iter().enumerate() {
                if matched_track[i].is_some() {
                    continue;
                }
                for (j, o) in observations.iter().enumerate() {
                    if let Some(o) = o
                        && !self.taken[j]
                    {
                        let overlap = iou(&t.bbox, &o.bbox.map(f64::from));
                        if overlap >= least && overlap > 0.0 {
                            self.pairs.push((i, j, overlap));
                        }
                    }
                }
            }
            self.pairs
                .sort_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(&b.0)));
            for &(i, j, _) in &self.pairs {
                if matched_track[i].is_none() && !self.taken[j] {
                    matched_track[i] = Some(j);
                    self.taken[j] = true;
                }
            }
        }
        // The poses' motion: predicted, then the median of the paired displacements.
        let predicted = self.velocity * dt;
        self.moves.clear();
        for (i, t) in self.tracks.iter().enumerate() {
            if let Some(o) = matched_track[i].and_then(|j| observations[j]) {
                self.moves.push(o.origin - (t.origin + predicted));
            }
        }
        let correction = median3(&mut self.moves);
        if let Some(c) = correction
            && dt > 0.0
        {
            self.velocity += c / dt;
        }
        let carried = predicted + correction.unwrap_or_else(Vector3::zeros);
        for t in self.tracks.iter_mut() {
            t.origin += carried;
            for o in t.history.iter_mut() {
                o.origin += carried;
            }
        }
        let cos_inlier = p.z_inlier_deg.to_radians().cos();
        for (i, t) in self.tracks.iter_mut().enumerate() {
            t.age += 1;
            match matched_track[i].and_then(|j| observations[j].map(|o| (j, o))) {
                Some((_, o)) => {
                    if t.history.len() >= p.history {
                        t.history.pop_front();
                    }
                    let _ = t.history.push_back(o);
                    t.bbox = o.bbox.map(f64::from);
                    t.hits += 1;
                    t.misses = 0;
                    t.state = if t.hits >= p.confirm_hits {
                        TrackState::Confirmed
                    } else {
                        TrackState::Tentative
                    };
                    fuse(t, cos_inlier);
                }
                None => {
                    t.misses += 1;
                    if t.state != TrackState::Tentative {
                        t.state = TrackState::Lost;
                    }
                }
            }
        }
        // Views of the tracks kept, then the dropped ones removed.
        for (i, t) in self.tracks.iter().enumerate() {
            let keep = match t.state {
                TrackState::Tentative => t.misses == 0,
                _ => t.misses <= p.max_misses,
            };
            if keep {
                out.push(view(t, matched_track[i]));
            }
        }
        let mut i = 0;
        while i < self.tracks.len() {
            let t = &self.tracks[i];
            let dropped = match t.state {
                TrackState::Tentative => t.misses > 0,
                _ => t.misses > p.max_misses,
            };
            if dropped {
                self.tracks.remove(i);
            } else {
                i += 1;
            }
        }
        // New tracks for the observations no track took.
        for (j, o) in observations.iter().enumerate() {
            let Some(o) = o else { continue };
            if self.taken[j] {
                continue;
            }
            let mut t = Track {
                id: self.next_id,
                state: if p.confirm_hits <= 1 {
                    TrackState::Confirmed
                } else {
                    TrackState::Tentative
                },
                age: 0,
                hits: 1,
                misses: 0,
                origin: o.origin,
                bbox: o.bbox.map(f64::from),
                history: heapless::Deque::new(),
                rotation: Rotation3::identity(),
                inliers: 1,
            };
            let _ = t.history.push_back(*o);
            fuse(&mut t, cos_inlier);
            if self.tracks.push(t.clone()).is_ok() {
                self.next_id += 1;
                out.push(view(&t, Some(j)));
            }
        }
        out.sort_by_key(|v| v.id);
        true
    }

    /// The boxes' motion since the last frame beyond `predicted`: the displacement from a
    /// track's predicted box centre to an observed one that the most other such
    /// displacements agree with (to `agree`), averaged over those; None when fewer than two
    /// agree.
    fn image_shift(
        &mut self,
        predicted: [f64; 2],
        observations: &[Option<Observation>],
        search: f64,
        agree: f64,
    ) -> Option<[f64; 2]> {
        self.shifts.clear();
        'fill: for t in self.tracks.iter() {
            let at = centre(&t.bbox);
            let at = [at[0] + predicted[0], at[1] + predicted[1]];
            for o in observations.iter().flatten() {
                let c = centre(&o.bbox.map(f64::from));
                let d = [c[0] - at[0], c[1] - at[1]];
                if d[0].hypot(d[1]) < search {
                    if self.shifts.len() == MAX_PAIRS {
                        break 'fill;
                    }
                    self.shifts.push(d);
                }
            }
        }
        let near = |a: &[f64; 2], b: &[f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < agree;
        let mut best: Option<(usize, f64, [f64; 2])> = None;
        for c in &self.shifts {
            let support = self.shifts.iter().filter(|d| near(d, c)).count();
            let size = c[0].hypot(c[1]);
            if best.is_none_or(|(s, n, _)| support > s || (support == s && size < n)) {
                best = Some((support, size, *c));
            }
        }
        let (support, _, c) = best?;
        if support < 2 {
            return None;
        }
        let (mut sx, mut sy) = (0.0, 0.0);
        for d in self.shifts.iter().filter(|d| near(d, &c)) {
            sx += d[0];
            sy += d[1];
        }
        Some([sx / support as f64, sy / support as f64])
    }
}

fn centre(b: &[f64; 4]) -> [f64; 2] {
    [0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])]
}

fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let area = |r: &[f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// The median of each coordinate; None for no vectors.
fn median3(v: &mut [Vector3<f64>]) -> Option<Vector3<f64>> {
    if v.is_empty() {
        return None;
    }
    let mut m = Vector3::zeros();
    for a in 0..3 {
        v.sort_by(|x, y| x[a].total_cmp(&y[a]));
        let n = v.len();
        m[a] = if n % 2 == 1 {
            v[n / 2][a]
        } else {
            0.5 * (v[n / 2 - 1][a] + v[n / 2][a])
        };
    }
    Some(m)
}

/// The track's fused origin (the median of its history's) and rotation (Z: the mean of the
/// largest agreeing group of its history's Z axes; X: the newest agreeing one's).
fn fuse(t: &mut Track, cos_inlier: f64) {
    let n = t.history.len();
    let obs: heapless::Vec<Observation, HISTORY> = t.history.iter().copied().collect();
    let mut best = (0usize, n - 1);
    for (i, a) in obs.iter().enumerate() {
        let agree = obs.iter().filter(|b| a.z.dot(&b.z) >= cos_inlier).count();
        // Ties go to the newer observation.
        if agree >= best.0 {
            best = (agree, i);
        }
    }
    let centre = obs[best.1].z;
    let inliers = obs.iter().filter(|b| centre.dot(&b.z) >= cos_inlier);
    let z = inliers
        .clone()
        .map(|b| b.z)
        .sum::<Vector3<f64>>()
        .normalize();
    let newest = obs
        .iter()
        .rev()
        .find(|b| centre.dot(&b.z) >= cos_inlier)
        .expect("the centre agrees with itself");
    let mut x = newest.x - z * newest.x.dot(&z);
    if x.norm() < 1e-9 {
        x = z.cross(&Vector3::x()).cross(&z);
        if x.norm() < 1e-9 {
            x = z.cross(&Vector3::y()).cross(&z);
        }
    }
    let x = x.normalize();
    let y = z.cross(&x);
    t.rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    t.inliers = best.0;
    let mut origins: heapless::Vec<Vector3<f64>, HISTORY> = obs.iter().map(|o| o.origin).collect();
    t.origin = median3(&mut origins).expect("a track has an observation");
}

fn view(t: &Track, observation: Option<usize>) -> TrackView {
    TrackView {
        id: t.id,
        state: t.state,
        age: t.age,
        hits: t.hits,
        misses: t.misses,
        observation,
        origin: t.origin,
        rotation: t.rotation,
        inliers: t.inliers,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bud at `origin` with growth direction `z`, its box 30 px square around the origin
    /// as a 600 px focal length camera sees it.
    fn obs(origin: [f64; 3], z: [f64; 3]) -> Option<Observation> {
        let z = Vector3::from(z).normalize();
        let x = z.cross(&Vector3::y()).normalize();
        let (u, v) = (
            320.0 + 600.0 * origin[0] / origin[2],
            240.0 + 600.0 * origin[1] / origin[2],
        );
        Some(Observation {
            bbox: [u - 15.0, v - 15.0, u + 15.0, v + 15.0].map(|c| c as f32),
            origin: origin.into(),
            x,
            z,
        })
    }

    /// Three buds seen from a camera moving 12 mm (24 px) a frame, most of a box: ids hold,
    /// tracks confirm at the third hit, a one-frame false detection never confirms, and a
    /// wrong single-frame Z does not move the fused one.
    #[test]
    fn ids_hold_under_camera_motion_and_outliers_do_not_move_the_fused_pose() {
        let mut tr = Tracker::new(TrackParams::default());
        let buds = [[0.0, 0.0, 0.3], [0.03, 0.01, 0.32], [-0.025, 0.02, 0.31]];
        let mut out = Vec::new();
        let mut ids = Vec::new();
        for f in 0..10 {
            let shift = [0.012 * f as f64, -0.004 * f as f64, 0.0];
            let mut frame: Vec<Option<Observation>> = buds
                .iter()
                .map(|b| {
                    let o = [b[0] + shift[0], b[1] + shift[1], b[2]];
                    obs(o, [0.0, -1.0, 0.0])
                })
                .collect();
            if f == 4 {
                // Bud 1's pose took a leaf for the stem: Z 70 degrees off.
                frame[1] = obs(
                    [buds[1][0] + shift[0], buds[1][1] + shift[1], buds[1][2]],
                    [0.94, -0.34, 0.0],
                );
                // A false detection, one frame only.
                frame.push(obs([0.1, 0.1, 0.4], [0.0, -1.0, 0.0]));
            }
            assert!(tr.update(f as f64 / 30.0, &frame, &mut out));
            let mut by_obs = [0u64; 3];
            for v in &out {
                if let Some(j) = v.observation
                    && j < 3
                {
                    by_obs[j] = v.id;
                    assert!(v.z().dot(&Vector3::new(0.0, -1.0, 0.0)) > 0.99, "frame {f}");
                    let want = if f >= 2 {
                        TrackState::Confirmed
                    } else {
                        TrackState::Tentative
                    };
                    assert_eq!(v.state, want, "frame {f}");
                }
            }
            ids.push(by_obs);
            if f == 4 {
                assert!(
                    out.iter()
                        .any(|v| v.observation == Some(3) && v.state == TrackState::Tentative)
                );
            }
            if f == 5 {
                assert_eq!(out.len(), 3, "the false detection's track is dropped");
            }
        }
        assert!(ids.iter().all(|f| *f == ids[0]), "{ids:?}");
        assert_eq!(ids[0], [1, 2, 3]);
    }

    /// A confirmed track that misses frames is lost, then found again under its id; after
    /// `max_misses` frames it is dropped. Frames out of order are not tracked.
    #[test]
    fn a_lost_track_keeps_its_id_until_it_is_dropped() {
        let p = TrackParams {
            max_misses: 2,
            ..TrackParams::default()
        };
        let mut tr = Tracker::new(p);
        let mut out = Vec::new();
        let at = |f: usize| obs([0.0, 0.0, 0.3 + 0.0001 * f as f64], [0.0, -1.0, 0.0]);
        let other = |f: usize| obs([0.04, 0.0, 0.3 + 0.0001 * f as f64], [0.0, -1.0, 0.0]);
        for f in 0..4 {
            tr.update(f as f64, &[at(f), other(f)], &mut out);
        }
        assert!(out.iter().all(|v| v.state == TrackState::Confirmed));
        tr.update(4.0, &[None, other(4)], &mut out);
        let lost = out.iter().find(|v| v.id == 1).unwrap();
        assert_eq!(
            (lost.state, lost.misses, lost.observation),
            (TrackState::Lost, 1, None)
        );
        tr.update(5.0, &[at(5), other(5)], &mut out);
        assert_eq!(
            out.iter().find(|v| v.id == 1).unwrap().state,
            TrackState::Confirmed
        );
        for f in 6..9 {
            tr.update(f as f64, &[None, other(f)], &mut out);
        }
        assert!(out.iter().all(|v| v.id != 1), "dropped after 2 misses");
        assert!(
            !tr.update(3.0, &[at(3)], &mut out),
            "older than the last frame"
        );
        assert!(out.is_empty());
        tr.update(9.0, &[at(9), other(9)], &mut out);
        let new = out.iter().find(|v| v.observation == Some(0)).unwrap();
        assert!(new.id > 2, "a new id, never reused: {}", new.id);
    }

    #[test]
    fn bad_params_are_named() {
        let p = TrackParams {
            min_iou: 2.0,
            history: 99,
            ..TrackParams::default()
        };
        let e = p.validate().unwrap_err().to_string();
        assert!(
            e.contains("track.min_iou") && e.contains("track.history"),
            "{e}"
        );
    }
}
