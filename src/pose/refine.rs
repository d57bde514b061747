//! Refinement of the searched pose (beyond the paper; `docs/pose.md`).
//!
//! The paper's Z = unit(v0 - v1) rests on two surface points a short stem apart, so a
//! millimetre of noise tilts it by degrees, and its v0 drifts along the flat loss. The
//! searched vertices are not changed by any refinement, so the paper's loss of the result
//! stays what `teabud loss` reports; only the frame is re-estimated from the cloud.
//!
//! - [`Refine::Junction`] (default): the stem's direction as the densest thin ray from its
//!   end, a line through the stem's points (re-selected three times around the current line,
//!   below v0, the spread along the viewing ray down-weighted), then the bifurcation on that
//!   line where the bud's and the leaf's points leave it. On the held-out synthetic clouds
//!   the median Z error is 2.3 degrees with it and 8.3 without, the correct rate 87 % with it
//!   and 60 % without (`docs/pose.md`).
//! - [`Refine::StemAxis`], [`Refine::Stem`]: a line through the points the loss gives to the
//!   stem (v1 and e0); measured worse than no refinement (those sets mix in the bud's and
//!   leaf's points near v0), kept for comparison.
//! - [`Refine::Off`]: the paper's frame.

use nalgebra::{Unit, Vector3};

use super::frame::Pose;
use super::loss::owners;
use super::pca::principal_axes;
use crate::cloud::{Point, dist2};

/// Refinement after the search.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Refine {
    /// The paper's frame from the searched vertices, unchanged.
    Off,
    /// Z from a line fitted to the stem's points; origin unchanged.
    StemAxis,
    /// Z from the stem line and the origin projected onto it.
    Stem,
    /// Z from a robust stem line (points re-selected around the line, below v0), origin at
    /// the stem's top: where the bud's and leaf's points leave the stem line.
    Junction,
}

/// Stem points nearer v0 than this share of the stem edge are left out of the line fit:
/// around the bifurcation the stem's points mix with the bud's and the leaf's.
const STEM_TRIM: f64 = 0.3;
/// Least stem points for a line fit.
const MIN_STEM_POINTS: usize = 5;
/// The stem's points must be this much longer than wide (variance ratio) to define a line.
const MIN_ELONGATION: f64 = 4.0;
/// Largest tilt (degrees) the fit may apply to the searched Z; more means the fit is wrong.
const MAX_TILT_DEG: f64 = 45.0;

/// Buffers of the refinement, kept between clouds.
#[derive(Debug, Default, Clone)]
pub struct RefineBuffers {
    /// Which element owns each point (the stem-line modes).
    owners: Vec<u8>,
    /// The stem's points of the current fit.
    stem: Vec<Point>,
    /// Offsets from the stem's end of the points that can lie in a [`densest_ray`] cylinder,
    /// as columns (x, y, z) for a vectorised count.
    core: [Vec<f32>; 3],
    /// The candidate directions of [`densest_ray`].
    dirs: Vec<Vector3<f64>>,
    heights: Vec<(f64, u32)>,
    known: Supported,
}

/// Which points of one cloud are [`supported`], found as they are asked: a fit refines the
/// same cloud three times or more (the stem choice tries every arm), and each refinement asks
/// about the same points.
#[derive(Debug, Default, Clone)]
struct Supported {
    /// Fingerprint of the cloud the answers are for.
    cloud: Option<u64>,
    /// Per point: 0 not asked yet, 1 supported, 2 not.
    known: Vec<u8>,
}

impl Supported {
    /// Makes the answers those of `cloud`, forgetting them when it is another cloud.
    fn on(&mut self, cloud: &[Point]) {
        let print = crate::cloud::fingerprint(cloud);
        if self.cloud != Some(print) {
            self.cloud = Some(print);
            self.known.clear();
            self.known.resize(cloud.len(), 0);
        }
    }

    /// [`supported`] of `cloud[i]` (the cloud of the last [`Self::on`]).
    fn point(&mut self, cloud: &[Point], i: u32) -> bool {
        let k = &mut self.known[i as usize];
        if *k == 0 {
            *k = if supported(cloud, &cloud[i as usize]) {
                1
            } else {
                2
            };
        }
        *k == 1
    }
}

/// Applies `mode` to the paper's pose of `vertices` on `cloud`.
pub fn refine(
    cloud: &[Point],
    vertices: &[Point],
    paper: Pose,
    mode: Refine,
    eye: [f64; 3],
    bufs: &mut RefineBuffers,
) -> Pose {
    match mode {
        Refine::Off => return paper,
        Refine::Junction => {
            return junction(
                cloud,
                vertices,
                paper,
                Vector3::from(eye),
                f64::INFINITY,
                bufs,
            );
        }
        _ => {}
    }
    let n = vertices.len() - 1;
    let (owner_buf, stem_buf) = (&mut bufs.owners, &mut bufs.stem);
    owners(cloud, vertices, owner_buf);
    stem_buf.clear();
    let (v0, v1) = (vec3(&vertices[0]), vec3(&vertices[1]));
    let stem = v1 - v0;
    stem_buf.extend(
        cloud
            .iter()
            .zip(owner_buf.iter())
            .filter(|(p, o)| {
                **o as usize == 1
                    || (**o as usize == n + 1
                        && (vec3(p) - v0).dot(&stem) >= STEM_TRIM * stem.norm_squared())
            })
            .map(|(p, _)| *p),
    );
    if stem_buf.len() < MIN_STEM_POINTS {
        return paper;
    }
    let a = principal_axes(stem_buf);
    if a.variances[0] < MIN_ELONGATION * a.variances[1] {
        return paper;
    }
    let mut d = a.axes[0];
    if d.dot(&paper.z()) < 0.0 {
        d = -d;
    }
    if d.dot(&paper.z()).clamp(-1.0, 1.0).acos().to_degrees() > MAX_TILT_DEG {
        return paper;
    }
    let origin = match mode {
        Refine::Stem => a.centroid + d * (paper.origin - a.centroid).dot(&d),
        _ => paper.origin,
    };
    Pose::from_axes(origin, d, paper.x()).unwrap_or(paper)
}

/// Least points an arm's edge must own to be judged.
const MIN_ARM_POINTS: usize = 3;
/// Offset of the up prior: an arm pointing straight down scores `UP_PRIOR_OFFSET - 1`, one
/// pointing straight up `UP_PRIOR_OFFSET + 1` (an 11x spread).
const UP_PRIOR_OFFSET: f64 = 1.2;

/// Reorders `vertices` (v0..vn) so that v1 is the stem, and returns the arm chosen (0 when
/// the search's v1 was kept).
///
/// The loss is symmetric in v1..vn, so the search alone cannot tell the stem from the bud and
/// the leaves. Two cues decide: the stem is the thinnest arm, so its edge owns the fewest
/// points per millimetre of length (a 1-3 mm stem against a 4-7 mm bud and a 10-20 mm leaf
/// blade); and shoots grow upwards, so the stem leaves v0 downwards. `up` is world-up in the
/// camera frame (from the hand-eye calibration; image-up `[0, -1, 0]` when unknown); a zero
/// `up` leaves thinness alone to decide. Score per arm: points per metre x
/// (1.2 + cos(angle to up)), times `v1_weight` for the search's own v1 (below 1 favours the
/// start's choice); the lowest is the stem.
pub fn stem_first(
    cloud: &[Point],
    vertices: &mut [Point],
    up: [f64; 3],
    v1_weight: f64,
    owner_buf: &mut Vec<u8>,
) -> usize {
    let n = vertices.len() - 1;
    owners(cloud, vertices, owner_buf);
    let mut cnt = [0usize; super::loss::MAX_VERTICES];
    for &o in owner_buf.iter() {
        if o as usize > n {
            cnt[o as usize - n - 1] += 1;
        }
    }
    let up = Vector3::from(up);
    let up = if up.norm() > 0.0 { up.normalize() } else { up };
    let v0 = vec3(&vertices[0]);
    let mut best = (f64::INFINITY, 0usize);
    for j in 0..n {
        let arm = vec3(&vertices[j + 1]) - v0;
        let len = arm.norm();
        if cnt[j] < MIN_ARM_POINTS || len <= 0.0 {
            continue;
        }
        let mut score = cnt[j] as f64 / len * (UP_PRIOR_OFFSET + arm.dot(&up) / len);
        if j == 0 {
            score *= v1_weight;
        }
        if score < best.0 {
            best = (score, j);
        }
    }
    vertices.swap(1, best.1 + 1);
    bud_first(vertices);
    best.1
}

/// Orders the arms after the stem: v2 the bud, the arm that continues the stem's direction
/// best (a bud leans 5-25 degrees off the axis, a leaf 30-70), then the leaves by angle. The
/// loss cannot tell them apart; the order fixes the sign of X = (v2 - v0) x (v3 - v0), and so
/// on which side of the frame the leaf lies (measured: X has the true sign in 80 % of the
/// correct poses, against 16 % in the order the search left them; a thickness cue on top
/// gained under 2 points).
pub(crate) fn bud_first(vertices: &mut [Point]) {
    let v0 = vec3(&vertices[0]);
    let z = v0 - vec3(&vertices[1]);
    let cos = |v: &Point| {
        let a = vec3(v) - v0;
        a.dot(&z) / (a.norm() * z.norm()).max(f64::MIN_POSITIVE)
    };
    // Largest cosine (smallest angle to the growth direction) first.
    vertices[2..].sort_by(|a, b| cos(b).total_cmp(&cos(a)));
}

fn vec3(v: &Point) -> Vector3<f64> {
    Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64)
}

/// Points within this distance of the stem line belong to the stem.
const STEM_RADIUS_M: f64 = 0.0025;
/// Points farther than this from the stem line (laterally) belong to the bud or a leaf.
const OFF_STEM_M: f64 = 0.003;
/// In that lateral distance the component along the viewing ray counts this much: D4xx
/// depth noise (along the ray) would otherwise throw the stem's own points out of its band
/// and put the bifurcation too low (on 2 mm clouds 66 % correct with the weight, 57 %
/// without).
const LATERAL_RAY_WEIGHT: f64 = 0.25;
/// The stem line is fitted to points at least this far below v0.
const BELOW_V0_M: f64 = 0.002;
/// The bifurcation height is this low quantile of the off-stem points' heights (the rank
/// counted among all off-stem points, the points counted only if supported, see below)...
const JUNCTION_QUANTILE: f64 = 0.05;
/// ...less this: off-stem points start a little above the bifurcation (the bud and the
/// petiole need a few millimetres to leave the 3 mm band; measured best 4-5 mm).
const JUNCTION_BIAS_M: f64 = 0.0045;
/// An off-stem point counts for the bifurcation only with at least this many cloud points
/// (itself included) within this radius: isolated strays below the junction (flying pixels,
/// noise) otherwise set the low quantile. On the tuning clouds 93.6 % correct with the
/// count at 1 mm noise (92.4 % without), 90.0 % at 2 mm (88.0 % without); 3-5 mm and 3-8
/// points all within 0.4 points of each other.
const JUNCTION_NEIGHBOUR_RADIUS_M: f32 = 0.004;
const JUNCTION_NEIGHBOURS: usize = 5;
/// The off-stem points that mark the bifurcation are the lowest of one run without a gap
/// along the stem of more than [`JUNCTION_GAP_M`], walked down from this share of them (the
/// lower quartile): a piece of another shoot or a leaf beside the stem, below the junction
/// and apart from it along the stem, otherwise sets the low quantile and puts the
/// bifurcation too low. Gaps of 1.5-3 mm score alike on fresh rendered frames; the walk
/// from the lower quartile lets a piece beside the stem not set the bifurcation.
const JUNCTION_GAP_M: f64 = 0.002;
const JUNCTION_RUN_FROM: f64 = 0.25;
/// Heights sorted past the quartile and the rank before the rest are (`junction_height`).
const SORTED_PAST_RANK: usize = 32;

/// Depth noise of a D4xx lies along the viewing ray and is several times the lateral error,
/// so the stem line is fitted with the ray component of the spread shrunk by this factor
/// (on the synthetic clouds the median Z error is 2.1 degrees with the factor, 3.2 without).
const RAY_WEIGHT: f64 = 0.5;

/// Centroid and principal direction of `pts` (oriented like `like`), the spread along the
/// viewing ray down-weighted by [`RAY_WEIGHT`]; None unless clearly elongated. Overwrites
/// `pts` with the mapped coordinates.
fn ray_weighted_axis(
    pts: &mut [Point],
    eye: Vector3<f64>,
    like: Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let c = pts.iter().map(vec3).sum::<Vector3<f64>>() / pts.len() as f64;
    let ray = (c - eye).normalize();
    for p in pts.iter_mut() {
        let v = vec3(p) - c;
        let w = v - ray * ((1.0 - RAY_WEIGHT) * v.dot(&ray));
        *p = [w.x as f32, w.y as f32, w.z as f32];
    }
    let a = principal_axes(pts);
    if a.variances[0] < MIN_ELONGATION * a.variances[1] {
        return None;
    }
    let d = (a.axes[0] + ray * ((1.0 / RAY_WEIGHT - 1.0) * a.axes[0].dot(&ray))).normalize();
    Some((c, if d.dot(&like) < 0.0 { -d } else { d }))
}

/// Stem direction search: thin cylinder radius and length, and the range of candidate
/// directions (to points this far from the stem's end).
const RAY_RADIUS_M: f64 = 0.002;
const RAY_LENGTH_M: f64 = 0.016;
const RAY_CANDIDATES_M: (f64, f64) = (0.004, 0.020);
/// Candidate directions counted together in [`densest_ray`].
const RAY_LANES: usize = 8;

/// The direction from `from` along which the cloud is densest within a thin cylinder: the
/// stem leaving its end. Candidates are the directions to the points 4-20 mm away within
/// [`MAX_TILT_DEG`] of `like`; `bufs` is scratch.
fn densest_ray(
    cloud: &[Point],
    from: Vector3<f64>,
    like: Vector3<f64>,
    bufs: &mut RefineBuffers,
) -> Option<Vector3<f64>> {
    let cos_max = MAX_TILT_DEG.to_radians().cos();
    let reach = RAY_LENGTH_M.max(RAY_CANDIDATES_M.1);
    // One pass over the cloud, in its order: the candidate directions (to the points within
    // reach, 4-20 mm away, inside the cone), and the offsets of the points near enough to
    // lie in some cylinder (the only ones that can count; the others would add zeros), so
    // the sums are the same as over every point.
    let cyl = RAY_LENGTH_M + RAY_RADIUS_M;
    let (dirs, core) = (&mut bufs.dirs, &mut bufs.core);
    dirs.clear();
    core.iter_mut().for_each(Vec::clear);
    for p in cloud {
        let u = vec3(p) - from;
        let d2 = u.norm_squared();
        if d2 > reach * reach {
            continue;
        }
        if d2 < cyl * cyl {
            for (c, x) in core.iter_mut().zip(u.iter()) {
                c.push(*x as f32);
            }
        }
        let dist = u.norm();
        if (RAY_CANDIDATES_M.0..=RAY_CANDIDATES_M.1).contains(&dist) {
            let d = u / dist;
            if d.dot(&like) >= cos_max {
                dirs.push(d);
            }
        }
    }
    densest_of(dirs, core)
}

/// The direction of `dirs` with the highest smooth count of the points `core` (offsets from
/// the stem's end, coordinate by coordinate), the first on ties: [`densest_ray`]'s counting,
/// in 8-wide f32 vectors where the CPU has AVX2 (the same code, so the same bits).
fn densest_of(dirs: &[Vector3<f64>], core: &[Vec<f32>; 3]) -> Option<Vector3<f64>> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { densest_of_avx2(dirs, core) };
    }
    densest_of_lanes(dirs, core)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn densest_of_avx2(dirs: &[Vector3<f64>], core: &[Vec<f32>; 3]) -> Option<Vector3<f64>> {
    densest_of_lanes(dirs, core)
}

/// The body of [`densest_of`], inlined into each vector width.
#[inline(always)]
fn densest_of_lanes(dirs: &[Vector3<f64>], core: &[Vec<f32>; 3]) -> Option<Vector3<f64>> {
    // A smooth count per direction (weight 1 on the axis, 0 at the radius), so that a point
    // moved by rounding does not flip the choice. Directions go in lanes of RAY_LANES, each
    // lane summing its points in the cloud's order, in f32 (the offsets are within 18 mm,
    // the weights in 0..1: rounding moves a count by about 1e-5 of a point, and the same
    // code gives the same bits at either vector width).
    let [cx, cy, cz] = core;
    let (len, r2_max) = (RAY_LENGTH_M as f32, (RAY_RADIUS_M * RAY_RADIUS_M) as f32);
    let mut best = (0.0f32, None);
    for chunk in dirs.chunks(RAY_LANES) {
        let lane = |c: usize| chunk[c.min(chunk.len() - 1)];
        let dx: [f32; RAY_LANES] = std::array::from_fn(|c| lane(c).x as f32);
        let dy: [f32; RAY_LANES] = std::array::from_fn(|c| lane(c).y as f32);
        let dz: [f32; RAY_LANES] = std::array::from_fn(|c| lane(c).z as f32);
        let mut count = [0.0f32; RAY_LANES];
        for ((&ux, &uy), &uz) in cx.iter().zip(cy).zip(cz) {
            for c in 0..RAY_LANES {
                let s = ux * dx[c] + uy * dy[c] + uz * dz[c];
                let (px, py, pz) = (ux - dx[c] * s, uy - dy[c] * s, uz - dz[c] * s);
                let r2 = (px * px + py * py + pz * pz) / r2_max;
                let inside = (s > 0.0) & (s < len) & (r2 < 1.0);
                count[c] += if inside { 1.0 - r2 } else { 0.0 };
            }
        }
        for (d, &n) in chunk.iter().zip(&count) {
            if n > best.0 {
                best = (n, Some(*d));
            }
        }
    }
    best.1
}

/// The reported pose's bifurcation counts only the off-stem points within this of the stem
/// line (laterally): the bud and the leaf leave the stem at the bifurcation, at most about
/// 70 degrees off it, so a point far beside the stem and low is not theirs but a piece of
/// another shoot or an older leaf beside it (in the sample's clouds whose origin was 6-10 mm
/// too low, the lowest off-stem points lay 10-24 mm from the stem line, more than 6 mm from
/// the true shoot). Chosen on the set 700-705 from 8, 10, 12 and 15 mm; docs/pose.md step 7b.
pub const REPORTED_JUNCTION_REACH_M: f64 = 0.015;

/// [`Refine::Junction`] for the pose an estimate reports: the same stem line and bifurcation,
/// the bifurcation marked only by off-stem points within [`REPORTED_JUNCTION_REACH_M`] of the
/// stem line. (The hypotheses are compared with the plain refinement: applied to every one,
/// the reach also changes their stem support and so which one wins; that was no better on
/// the fresh sets and moved clean clouds, docs/pose.md step 7b.)
pub fn reported_junction(
    cloud: &[Point],
    vertices: &[Point],
    paper: Pose,
    eye: [f64; 3],
    bufs: &mut RefineBuffers,
) -> Pose {
    junction(
        cloud,
        vertices,
        paper,
        Vector3::from(eye),
        REPORTED_JUNCTION_REACH_M,
        bufs,
    )
}

/// [`Refine::Junction`]: a robust stem line, then the bifurcation on it, marked by the
/// off-stem points within `reach` of the line.
fn junction(
    cloud: &[Point],
    vertices: &[Point],
    paper: Pose,
    eye: Vector3<f64>,
    reach: f64,
    bufs: &mut RefineBuffers,
) -> Pose {
    let end = vec3(&supported_near(
        cloud,
        &vertices[1],
        &mut bufs.heights,
        &mut bufs.known,
    ));
    // The stem's direction from its end first: v0 may sit off the stem, and a line started
    // towards it would follow it. Both passes start from it.
    let start = densest_ray(cloud, end, paper.z(), bufs).unwrap_or(paper.z());
    let (origin, dir) = junction_pass(
        cloud,
        vec3(&vertices[0]),
        end,
        start,
        paper.z(),
        eye,
        reach,
        bufs,
    );
    // Again, with the stem's points taken only below the junction just found: the searched
    // v0 often lies above the junction, and the first pass's stem line then takes in the
    // bases of the bud and the leaf, which lie in front of the thin stem and tilt its top
    // towards the camera. Measured on nine sets (1 and 2 mm noise, 500-1000 clouds): -0.4
    // to +1.7 points, +0.4 on average, and the median Z error lower on every set (2.3 ->
    // 1.8 degrees on one); a third pass gained nothing.
    let (origin, dir) = junction_pass(
        cloud,
        origin + dir * BELOW_V0_M,
        end,
        start,
        paper.z(),
        eye,
        reach,
        bufs,
    );
    Pose::from_axes(origin, dir, paper.x()).unwrap_or(paper)
}

/// One pass of [`junction`]: the stem line from `end` along `start` (fitted to the points
/// below `v0`, less [`BELOW_V0_M`], never tilting more than [`MAX_TILT_DEG`] from `like`)
/// and the bifurcation on it, marked by the off-stem points within `reach` of the line.
/// Returns the origin and the direction.
#[allow(clippy::too_many_arguments)]
fn junction_pass(
    cloud: &[Point],
    v0: Vector3<f64>,
    end: Vector3<f64>,
    start: Vector3<f64>,
    like: Vector3<f64>,
    eye: Vector3<f64>,
    reach: f64,
    bufs: &mut RefineBuffers,
) -> (Vector3<f64>, Vector3<f64>) {
    let mut base = end;
    let mut dir = start;
    let stem_buf = &mut bufs.stem;
    // Re-select the stem's points around the current line and refit, three times.
    for _ in 0..3 {
        let top = (v0 - base).dot(&dir) - BELOW_V0_M;
        stem_buf.clear();
        for p in cloud {
            let w = vec3(p) - base;
            let s = w.dot(&dir);
            let near = ((w - dir * s).norm() < STEM_RADIUS_M) & (s > -BELOW_V0_M) & (s < top);
            crate::cloud::push_if(stem_buf, *p, near);
        }
        if stem_buf.len() < MIN_STEM_POINTS {
            break;
        }
        let Some((c, d)) = ray_weighted_axis(stem_buf, eye, dir) else {
            break;
        };
        if d.dot(&like).clamp(-1.0, 1.0).acos().to_degrees() > MAX_TILT_DEG {
            break;
        }
        base = c + d * (base - c).dot(&d);
        dir = d;
    }
    (
        bifurcation(
            cloud,
            base,
            dir,
            v0,
            eye,
            reach,
            &mut bufs.heights,
            &mut bufs.known,
        ),
        dir,
    )
}

/// The bifurcation on the stem line through `base` along `dir`: where the off-stem points
/// within `reach` of the line leave it (a low quantile of their heights, less
/// [`JUNCTION_BIAS_M`]); on too few off-stem points, `v0` projected onto the line.
/// `heights` is scratch.
#[allow(clippy::too_many_arguments)]
fn bifurcation(
    cloud: &[Point],
    base: Vector3<f64>,
    dir: Vector3<f64>,
    v0: Vector3<f64>,
    eye: Vector3<f64>,
    reach: f64,
    heights: &mut Vec<(f64, u32)>,
    known: &mut Supported,
) -> Vector3<f64> {
    // Heights along the stem line of the points that have left it (laterally: depth noise
    // along the ray is discounted, see LATERAL_RAY_WEIGHT): the lowest of them, a low
    // quantile robust to stray points, mark the bifurcation.
    let ray = (base - eye).normalize();
    let lateral = |u: Vector3<f64>| (u - ray * ((1.0 - LATERAL_RAY_WEIGHT) * u.dot(&ray))).norm();
    heights.clear();
    for (i, p) in cloud.iter().enumerate() {
        let w = vec3(p) - base;
        let s = w.dot(&dir);
        let off = (s > 0.0) & (lateral(w - dir * s) > OFF_STEM_M);
        crate::cloud::push_if(heights, (s, i as u32), off);
    }
    let count = heights.len();
    // A stray point (a flying pixel, a speck of noise) must not mark the bifurcation: only
    // points with neighbours count. Checked lazily, for the lowest points only.
    // Points beyond `reach` still count for the rank (the quantile is of all off-stem
    // points, as without a reach), but cannot mark the bifurcation.
    let within = |i: u32| {
        let w = vec3(&cloud[i as usize]) - base;
        lateral(w - dir * w.dot(&dir)) < reach
    };
    known.on(cloud);
    let supported = |i: u32| within(i) && known.point(cloud, i);
    if count >= MIN_STEM_POINTS {
        base + dir * (junction_height(heights, supported) - JUNCTION_BIAS_M)
    } else {
        base + dir * (v0 - base).dot(&dir)
    }
}

/// The height that marks the bifurcation among the off-stem points' `heights` along the stem
/// line ((height, point), heights positive, at least one): the [`JUNCTION_QUANTILE`]
/// quantile of them, counting only points that pass `supported`, from the foot of the run
/// of close heights that holds the lower quartile (off-stem points below a gap along the
/// stem are not the shoot's). Ties go to the lower point index.
///
/// Only the heights up to a little past the quartile are read as a rule: those are sorted
/// first, the rest only when the count runs past them.
fn junction_height(heights: &mut [(f64, u32)], mut supported: impl FnMut(u32) -> bool) -> f64 {
    let count = heights.len();
    let rank = ((count as f64 * JUNCTION_QUANTILE) as usize)
        .min(63)
        .min(count - 1);
    let lo0 = ((count as f64 * JUNCTION_RUN_FROM) as usize).min(count - 1);
    // `heights[..sorted]` are the least heights, in order.
    let mut sorted = (lo0 + rank + SORTED_PAST_RANK + 1).min(count);
    if sorted < count {
        heights.select_nth_unstable_by_key(sorted, value_point_key);
    }
    heights[..sorted].sort_unstable_by_key(value_point_key);
    let mut sort_through = |heights: &mut [(f64, u32)], at: usize| {
        if at >= sorted {
            heights[sorted..].sort_unstable_by_key(value_point_key);
            sorted = count;
        }
    };
    let mut lo = lo0;
    while lo > 0 && heights[lo].0 - heights[lo - 1].0 <= JUNCTION_GAP_M {
        lo -= 1;
    }
    let last = (lo + rank).min(count - 1);
    sort_through(heights, last);
    let mut h = heights[last].0;
    let mut k = 0;
    for at in lo..count {
        sort_through(heights, at);
        let (s, i) = heights[at];
        if supported(i) {
            if k == rank {
                h = s;
                break;
            }
            k += 1;
        }
    }
    h
}

/// A sort key of (value, point) pairs with non-negative values (the bifurcation's heights,
/// the snap's distances), whose bits order as the values do: by value, then by point.
fn value_point_key(e: &(f64, u32)) -> (u64, u32) {
    (e.0.to_bits(), e.1)
}

/// Whether `q` has at least [`JUNCTION_NEIGHBOURS`] cloud points (itself included, when it
/// is one) within [`JUNCTION_NEIGHBOUR_RADIUS_M`]: a point of a surface, not a stray.
fn supported(cloud: &[Point], q: &Point) -> bool {
    let r2 = JUNCTION_NEIGHBOUR_RADIUS_M * JUNCTION_NEIGHBOUR_RADIUS_M;
    // The answer is known at the JUNCTION_NEIGHBOURS-th neighbour.
    cloud
        .iter()
        .filter(|p| dist2(p, q) < r2)
        .take(JUNCTION_NEIGHBOURS)
        .count()
        >= JUNCTION_NEIGHBOURS
}

/// `from` when it is [`supported`], else the nearest supported cloud point among its 64
/// nearest (`from` itself when none is); `order` is scratch, `known` the cloud's answers so far.
///
/// The searched stem end is the cloud's extreme point in that direction, and on a thin stem
/// that is often a flying pixel pushed back from the stem's silhouette (3-30 mm behind
/// it) or a speck of noise: a stem line started there leaves from beside the stem and tilts
/// (measured: up to 6 mm off the stem's axis and Z 15-30 degrees off, with a clean fit of
/// the same stem 1-5 degrees). Snapping it to the nearest supported point changed the
/// correct rate by 0 to +1.1 points on each of seven sets (1 and 2 mm noise, 500-1000
/// clouds; +0.4 on average).
fn supported_near(
    cloud: &[Point],
    from: &Point,
    order: &mut Vec<(f64, u32)>,
    known: &mut Supported,
) -> Point {
    const SNAP_CANDIDATES: usize = 64;
    if supported(cloud, from) {
        return *from;
    }
    order.clear();
    order.extend(
        cloud
            .iter()
            .enumerate()
            .map(|(i, p)| (f64::from(dist2(p, from)), i as u32)),
    );
    // Only the nearest SNAP_CANDIDATES are read, so only they are sorted.
    if order.len() > SNAP_CANDIDATES {
        order.select_nth_unstable_by_key(SNAP_CANDIDATES - 1, value_point_key);
        order.truncate(SNAP_CANDIDATES);
    }
    order.sort_unstable_by_key(value_point_key);
    // Bounded: on a cloud of strays, the scan would otherwise be quadratic.
    known.on(cloud);
    order
        .iter()
        .take(SNAP_CANDIDATES)
        .find(|&&(_, i)| known.point(cloud, i))
        .map_or(*from, |&(_, i)| cloud[i as usize])
}

/// Stem support window below the origin, and the radii of the stem core and the ring around
/// it, metres.
const SUPPORT_WINDOW_M: (f64, f64) = (0.002, 0.012);
const SUPPORT_CORE_M: f64 = 0.002;
const SUPPORT_RING_M: f64 = 0.006;
const SUPPORT_RAMP_M: f64 = 0.0005;

/// How well the cloud supports `pose` as a bud on a stem: below the origin, along -Z, a stem
/// puts points in a 2 mm core and (nearly) none in the ring 2-6 mm around it; a pose whose
/// "stem" is a leaf or a bud has the ring full. Score: (core - ring) / (core + ring + 1),
/// in -1..1, plus the cosine between Z and `up` (shoots grow upwards; zero `up`: no term).
pub fn stem_support(cloud: &[Point], pose: &Pose, up: [f64; 3]) -> f64 {
    let up = Vector3::from(up);
    let upward = if up.norm() > 0.0 {
        pose.z().dot(&up.normalize())
    } else {
        0.0
    };
    stem_core_contrast(cloud, pose) + upward
}

/// The cloud's half of [`stem_support`]: (core - ring) / (core + ring + 1), in -1..1, of the
/// points 2-12 mm below the origin along -Z (core: within 2 mm of the line, ring: 2-6 mm).
pub fn stem_core_contrast(cloud: &[Point], pose: &Pose) -> f64 {
    let (core, ring) = stem_window(cloud, pose);
    (core - ring) / (core + ring + 1.0)
}

/// The points 2-12 mm below the origin along -Z, soft-counted: (within 2 mm of the line,
/// 2-6 mm from it).
pub fn stem_window(cloud: &[Point], pose: &Pose) -> (f64, f64) {
    let (o, z) = (pose.origin, pose.z());
    let (mut core, mut ring) = (0.0f64, 0.0f64);
    // Soft membership (a 0.5 mm ramp at every border), so that a point moved by rounding
    // cannot flip the choice between two hypotheses.
    let ramp = |x: f64| (x / SUPPORT_RAMP_M + 0.5).clamp(0.0, 1.0);
    for p in cloud {
        let w = vec3(p) - o;
        let s = -w.dot(&z);
        let along = ramp(s - SUPPORT_WINDOW_M.0) * ramp(SUPPORT_WINDOW_M.1 - s);
        if along == 0.0 {
            continue;
        }
        let d = (w + z * s).norm();
        let c = ramp(SUPPORT_CORE_M - d);
        core += along * c;
        ring += along * (1.0 - c) * ramp(SUPPORT_RING_M - d);
    }
    (core, ring)
}

/// A chosen pose whose stem window holds fewer points than this (soft count,
/// [`stem_window`]) shows no stem below its origin...
const HIDDEN_STEM_WINDOW_POINTS: f64 = 1.0;
/// ...and when the origin also lies within this of the cloud's bottom along `up`, nothing
/// hangs below the bifurcation: the stem is hidden, metres. (A stem in view, or a leaf
/// hanging below the bud, puts the bottom lower; measured on the generator's clouds, which
/// all show their stem, 5 mm changes no pose and 8 mm loses 3 of 511.)
const HIDDEN_STEM_BOTTOM_M: f64 = 0.005;
/// The cloud's bottom: the mean of this many lowest points along `up` (one point is noise).
const BOTTOM_POINTS: usize = 5;
/// The bud's tip is the farthest point from v0 at least this far off the leaf's direction:
/// the bud and the leaf open 35-95 degrees apart, a blade's corners lie within about 20
/// degrees of its tip (measured with `teabud eval-scene`: 20 degrees 83.4 %, 30 and 40
/// degrees 84.9 % correct).
const BUD_OFF_LEAF_DEG: f64 = 30.0;
/// Where the stem's axis lies between a BL1 shoot's bud and leaf, as a share of the angle
/// from the bud: the bud leans 5-25 degrees off the axis and the leaf 30-70 degrees to the
/// other side (the BL1 proportions the renderer also draws from, `source::synth::shoot`),
/// so the axis is about 15 / 65 of the way from the bud (over those ranges: median error
/// 4.3 degrees, 90 % within 8.7).
pub const BUD_SHARE_OF_OPENING: f64 = 0.23;
/// The stub v1 of a pose whose stem is hidden: this far down Z from v0, metres.
const HIDDEN_STEM_STUB_M: f64 = 0.01;
/// A bud-and-leaf pose's origin lies this far down Z from the cloud's bottom, metres. The
/// lowest points are on the near surface of the bud's and the petiole's bases, above the
/// stem's axis where the bud and the leaf meet: on the matched buds' clouds of four sets
/// (the sample, seeds 500-505, 600-605, 700-705), the bottom lay a median 0.9-1.2 mm above
/// the true bifurcation along it, where Z was right.
const HIDDEN_STEM_DROP_M: f64 = 0.001;

/// The pose of a shoot whose stem the cloud does not show (hidden behind a leaf, or lost by
/// the camera on a thin stem), or None when `pose` shows one: its stem window is empty and
/// its origin within 5 mm of the cloud's bottom along `up` (`HIDDEN_STEM_BOTTOM_M`). Without a stem
/// the search has no stem arm to find and its Z is a guess (usually 40-70 degrees off). The
/// pose is [`from_bud_and_leaf`]. `up` zero: None (no bottom to find).
pub fn hidden_stem(cloud: &[Point], pose: &Pose, up: [f64; 3]) -> Option<(Pose, [Point; 4])> {
    let up = Vector3::from(up).try_normalize(1e-9)?;
    let (core, ring) = stem_window(cloud, pose);
    if core + ring >= HIDDEN_STEM_WINDOW_POINTS {
        return None;
    }
    let v0 = bottom(cloud, &up)?;
    if (pose.origin - v0).dot(&up) > HIDDEN_STEM_BOTTOM_M {
        return None;
    }
    from_bud_and_leaf(cloud, v0)
}

/// The pose of a shoot whose found stem cannot be its stem: Z (`pose`'s, the stem the search
/// and the refinement found) lies more than `max_tilt` radians from `up`, which must be
/// measured (a BL1 shoot grows upwards; what the search took for the stem is then a leaf or
/// another object, and the shoot's own stem is hidden). The pose is [`from_bud_and_leaf`];
/// None when Z is within `max_tilt` of up, `up` is zero, or the cloud is too small.
pub fn implausible_stem(
    cloud: &[Point],
    pose: &Pose,
    up: [f64; 3],
    max_tilt: f64,
) -> Option<(Pose, [Point; 4])> {
    let up = Vector3::from(up).try_normalize(1e-9)?;
    if pose.z().angle(&up) <= max_tilt {
        return None;
    }
    from_bud_and_leaf(cloud, bottom(cloud, &up)?)
}

/// The cloud's bottom along the unit `up`: the mean of its [`BOTTOM_POINTS`] lowest points
/// (None for a smaller cloud).
fn bottom(cloud: &[Point], up: &Vector3<f64>) -> Option<Vector3<f64>> {
    if cloud.len() < BOTTOM_POINTS {
        return None;
    }
    // The lowest points, kept sorted by height in a fixed array.
    let mut lowest = [(f64::INFINITY, Vector3::zeros()); BOTTOM_POINTS];
    for p in cloud {
        let p = vec3(p);
        let h = p.dot(up);
        if h < lowest[BOTTOM_POINTS - 1].0 {
            let at = lowest
                .iter()
                .position(|l| h < l.0)
                .unwrap_or(BOTTOM_POINTS - 1);
            lowest.copy_within(at..BOTTOM_POINTS - 1, at + 1);
            lowest[at] = (h, p);
        }
    }
    Some(lowest.iter().map(|l| l.1).sum::<Vector3<f64>>() / BOTTOM_POINTS as f64)
}

/// A shoot's pose from its bud and leaf alone, given the cloud's bottom `v0` (the bud and
/// the leaf both grow upwards from it): the leaf's tip is the farthest point from v0,
/// the bud's the farthest point more than 30 degrees off the leaf's direction, and Z
/// lies between them ([`BUD_SHARE_OF_OPENING`]). The origin is 1 mm down Z from `v0`,
/// onto the bifurcation below the bases' surface. Returns the pose and v0..v3 (v0 the
/// origin), v1 a stub 10 mm down Z.
pub fn from_bud_and_leaf(cloud: &[Point], v0: Vector3<f64>) -> Option<(Pose, [Point; 4])> {
    let farthest = |keep: &dyn Fn(&Vector3<f64>) -> bool| {
        cloud
            .iter()
            .map(|p| vec3(p) - v0)
            .filter(|w| keep(w))
            .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))
    };
    let leaf_tip = farthest(&|_| true)?;
    let leaf = Unit::try_new(leaf_tip, 1e-6)?;
    let off = BUD_OFF_LEAF_DEG.to_radians();
    let bud_tip = farthest(&|w| w.angle(&leaf) > off)?;
    let bud = Unit::try_new(bud_tip, 1e-6)?;
    let z = bud.try_slerp(&leaf, BUD_SHARE_OF_OPENING, 1e-9)?;
    let z = z.into_inner();
    let origin = v0 - z * HIDDEN_STEM_DROP_M;
    let hidden = Pose::from_axes(origin, z, bud.cross(&leaf))?;
    let stub = origin - hidden.z() * HIDDEN_STEM_STUB_M;
    let p = |w: Vector3<f64>| -> Point { w.cast::<f32>().into() };
    Some((
        hidden,
        [p(origin), p(stub), p(v0 + bud_tip), p(v0 + leaf_tip)],
    ))
}

/// Leans the pose's Z `share` of the way towards `up` along the great circle between them,
/// keeping the origin and the bud-leaf plane (X is the old X made orthogonal to the new Z).
/// Unchanged when `up` is zero, `share` is 0, or Z points straight down (no single way to
/// lean). See [`super::PoseParams::up_prior`].
pub fn lean_towards_up(pose: Pose, up: [f64; 3], share: f64) -> Pose {
    let Some(up) = Unit::try_new(Vector3::from(up), 1e-9) else {
        return pose;
    };
    if share <= 0.0 {
        return pose;
    }
    Unit::try_new(pose.z(), 1e-9)
        .and_then(|z| z.try_slerp(&up, share, 1e-9))
        .and_then(|z| Pose::from_axes(pose.origin, z.into_inner(), pose.x()))
        .unwrap_or(pose)
}

/// The points that measure how well the reported stem line's direction is known
/// ([`lean_in_view`]): within this of the line (laterally), 1-25 mm below the origin.
const VIEW_BAND_M: f64 = 0.0025;
const VIEW_BELOW_M: (f64, f64) = (0.001, 0.025);
/// Least such points for a measure; with fewer, the stem is not leant in view.
const VIEW_MIN_POINTS: usize = 3;

/// The stem's points near the line of `pose` below its origin ([`VIEW_BAND_M`],
/// [`VIEW_BELOW_M`]): the variance of the line's direction along `in_view` (the unit normal
/// to Z in the plane through the camera and the line), squared radians (the points' scatter
/// about the line along it over n times their variance along the line: the least-squares
/// slope's), and their centroid. None on fewer than [`VIEW_MIN_POINTS`] or no spread along
/// the line.
fn in_view_variance(
    points: &[Point],
    pose: &Pose,
    in_view: Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    let (o, z) = (pose.origin, pose.z());
    let (mut n, mut s1, mut s2, mut e1, mut e2) = (0usize, 0.0, 0.0, 0.0, 0.0);
    let mut sum = Vector3::zeros();
    for p in points {
        let w = vec3(p) - o;
        let s = w.dot(&z);
        let across = w - z * s;
        if across.norm() < VIEW_BAND_M && (VIEW_BELOW_M.0..VIEW_BELOW_M.1).contains(&-s) {
            let e = across.dot(&in_view);
            n += 1;
            (s1, s2, e1, e2) = (s1 + s, s2 + s * s, e1 + e, e2 + e * e);
            sum += vec3(p);
        }
    }
    if n < VIEW_MIN_POINTS {
        return None;
    }
    let m = n as f64;
    let var = |x1: f64, x2: f64| (x2 / m - (x1 / m).powi(2)).max(0.0);
    let along = var(s1, s2) * m;
    (along > 1e-12).then(|| (var(e1, e2) / along, sum / m))
}

/// Leans the reported stem's Z towards `up` within the plane through the camera at `eye` and
/// the stem line, as far as the cloud leaves that angle unmeasured, and re-places the
/// bifurcation on the leant line (docs/pose.md step 7d).
///
/// A D4xx measures a stem's direction across the image to a pixel, but its slope in depth
/// only through depth noise several times larger: a short stem's line is mostly wrong in
/// that plane. The stem's points are those of `points` (the cloud before the voxel filter,
/// whose scatter this needs) within 2.5 mm of the line, 1-25 mm below the origin; v, the
/// variance of the line's slope in that plane, is their scatter about the line there over
/// n times their variance along it. With a prior spread `prior` (radians) of a shoot's tilt
/// from up in that plane, Z turns by v / (v + prior^2) of the in-plane angle to up: a short
/// noisy stem far, a long clean one hardly. The origin is then found again as
/// [`reported_junction`] finds it, on the line through the stem points' centroid along the
/// new Z, from `cloud` (the searched cloud). Unchanged when `prior` is 0, `up` zero, or
/// fewer than 3 stem points lie near the line.
pub fn lean_in_view(
    points: &[Point],
    cloud: &[Point],
    pose: Pose,
    eye: [f64; 3],
    up: [f64; 3],
    prior: f64,
    bufs: &mut RefineBuffers,
) -> Pose {
    let eye = Vector3::from(eye);
    let (Some(up), true) = (Vector3::from(up).try_normalize(1e-9), prior > 0.0) else {
        return pose;
    };
    let z = pose.z();
    let Some(across) = (pose.origin - eye).cross(&z).try_normalize(1e-12) else {
        return pose;
    };
    let in_view = across.cross(&z);
    let Some((variance, centroid)) = in_view_variance(points, &pose, in_view) else {
        return pose;
    };
    let angle = up.dot(&in_view).atan2(up.dot(&z));
    let turn = variance / (variance + prior * prior) * angle;
    let z = z * turn.cos() + in_view * turn.sin();
    let base = centroid + z * (pose.origin - centroid).dot(&z);
    let origin = bifurcation(
        cloud,
        base,
        z,
        pose.origin,
        eye,
        REPORTED_JUNCTION_REACH_M,
        &mut bufs.heights,
        &mut bufs.known,
    );
    Pose::from_axes(origin, z, pose.x()).unwrap_or(pose)
}

/// [`lean_towards_up`] for a bud-and-leaf pose ([`from_bud_and_leaf`]): its Z is leant the
/// same way, and the stub v1 follows it, so that `vertices` still give the reported frame.
pub fn lean_bud_and_leaf(pose: Pose, vertices: &mut [Point; 4], up: [f64; 3], share: f64) -> Pose {
    let leant = lean_towards_up(pose, up, share);
    let stub = leant.origin - leant.z() * HIDDEN_STEM_STUB_M;
    vertices[1] = stub.cast::<f32>().into();
    leant
}

/// Moves the origin `depth` metres away from the camera at `eye`, across Z: from the line
/// through the stem's visible surface to its axis, where the true bifurcation lies.
pub fn onto_axis(pose: Pose, eye: [f64; 3], depth: f64) -> Pose {
    let z = pose.z();
    let view = pose.origin - Vector3::from(eye);
    let back = view - z * view.dot(&z);
    let norm = back.norm();
    if depth > 0.0 && norm > 1e-9 {
        Pose {
            origin: pose.origin + back * (depth / norm),
            ..pose
        }
    } else {
        pose
    }
}

/// A shoot for tests: v0 at the image centre at 0.3 m; a thin stem down (+y, 15 mm,
/// `stem_columns` points wide), a thicker bud nearly up (20 mm, ~6 degrees), a wide leaf out
/// to the side. Returns the cloud and v0, the stem's end, the bud's tip, the leaf's tip.
#[cfg(test)]
pub(crate) fn three_arms(stem_columns: i32) -> (Vec<Point>, [Point; 4]) {
    let (z0, mut cloud) = (0.3f32, Vec::new());
    let half = stem_columns / 2;
    for i in 1..=20 {
        let t = i as f32 * 0.001;
        for k in -half..=half {
            cloud.push([k as f32 * 0.0004, t * 0.75, z0]);
        }
        for k in -2..=2 {
            cloud.push([0.1 * t + k as f32 * 0.0008, -t, z0]);
            for w in -4..=4 {
                cloud.push([
                    -t + w as f32 * 0.0007,
                    -0.4 * t + k as f32 * 0.0007,
                    z0 + 0.0005 * w as f32,
                ]);
            }
        }
    }
    let v = [
        [0.0, 0.0, z0],
        [0.0, 0.015, z0],
        [0.002, -0.02, z0],
        [-0.02, -0.008, z0],
    ];
    (cloud, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The f32 count picks the direction an f64 count of the same points picks, wherever
    /// the two best f64 counts are apart by more than the f32 rounding could move them.
    #[test]
    fn densest_count_in_f32_picks_the_f64_direction() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut decided = 0;
        for round in 0..200 {
            // A stem-like line of points along a random direction, and scattered ones.
            let axis = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                1.0,
            )
            .normalize();
            let pts: Vec<Vector3<f64>> = (0..rng.random_range(20..300))
                .map(|i| {
                    let jitter = Vector3::new(
                        rng.random_range(-0.003..0.003),
                        rng.random_range(-0.003..0.003),
                        rng.random_range(-0.003..0.003),
                    );
                    if i % 3 == 0 {
                        jitter * 5.0
                    } else {
                        axis * rng.random_range(0.0..0.018) + jitter
                    }
                })
                .collect();
            let dirs: Vec<Vector3<f64>> = pts
                .iter()
                .filter(|u| (0.004..0.02).contains(&u.norm()))
                .map(|u| u.normalize())
                .collect();
            let core: [Vec<f32>; 3] =
                std::array::from_fn(|k| pts.iter().map(|u| u[k] as f32).collect());
            let reference: Vec<f64> = dirs
                .iter()
                .map(|d| {
                    pts.iter()
                        .map(|u| {
                            let s = u.dot(d);
                            let r2 = (u - d * s).norm_squared() / (RAY_RADIUS_M * RAY_RADIUS_M);
                            if s > 0.0 && s < RAY_LENGTH_M && r2 < 1.0 {
                                1.0 - r2
                            } else {
                                0.0
                            }
                        })
                        .sum()
                })
                .collect();
            let mut order: Vec<usize> = (0..dirs.len()).collect();
            order.sort_by(|&a, &b| reference[b].total_cmp(&reference[a]).then(a.cmp(&b)));
            let got = densest_of(&dirs, &core);
            match order.as_slice() {
                [] => assert_eq!(got, None, "round {round}"),
                [best, rest @ ..] => {
                    if rest
                        .first()
                        .is_none_or(|&next| reference[*best] - reference[next] > 1e-3)
                    {
                        assert_eq!(got, Some(dirs[*best]), "round {round}");
                        decided += 1;
                    }
                }
            }
        }
        assert!(
            decided > 150,
            "only {decided} rounds had a clear best direction"
        );
    }

    fn pose(origin: [f64; 3], z: [f64; 3]) -> Pose {
        Pose::from_axes(Vector3::from(origin), Vector3::from(z), Vector3::z()).unwrap()
    }

    /// [`junction_height`] read off the fully sorted heights.
    fn junction_height_fully_sorted(
        heights: &[(f64, u32)],
        supported: impl Fn(u32) -> bool,
    ) -> f64 {
        let mut h = heights.to_vec();
        h.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let count = h.len();
        let rank = ((count as f64 * JUNCTION_QUANTILE) as usize)
            .min(63)
            .min(count - 1);
        let mut lo = ((count as f64 * JUNCTION_RUN_FROM) as usize).min(count - 1);
        while lo > 0 && h[lo].0 - h[lo - 1].0 <= JUNCTION_GAP_M {
            lo -= 1;
        }
        h[lo..]
            .iter()
            .filter(|e| supported(e.1))
            .nth(rank)
            .map_or(h[(lo + rank).min(count - 1)].0, |e| e.0)
    }

    #[test]
    fn junction_height_sorts_only_what_it_reads_and_reads_as_a_full_sort() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for round in 0..300 {
            let count = rng.random_range(1..900);
            // Heights on a 0.5 mm lattice (ties) or free, in one run or with gaps; up to every
            // point unsupported, so the count runs past the sorted part, or off the end.
            let pitch = if round % 2 == 0 { 0.0005 } else { 0.0 };
            let spread = [0.005, 0.04, 0.2][round % 3];
            let mut heights: Vec<(f64, u32)> = (0..count)
                .map(|i| {
                    let h: f64 = rng.random_range(1e-4..spread);
                    let h = if pitch > 0.0 {
                        (h / pitch).ceil() * pitch
                    } else {
                        h
                    };
                    (h, i as u32)
                })
                .collect();
            let cut = rng.random_range(0.0..1.0f64);
            let supported = |i: u32| ((i as f64 * 0.618_034).fract()) >= cut;
            let want = junction_height_fully_sorted(&heights, supported);
            assert_eq!(
                junction_height(&mut heights, supported),
                want,
                "round {round}"
            );
        }
    }

    /// [`Refine::Junction`] of the paper's frame of `vertices`, without the up prior.
    fn junction_of(cloud: &[Point], vertices: &[Point; 4]) -> Pose {
        let paper = Pose::from_vertices(vertices).unwrap();
        let mut bufs = RefineBuffers::default();
        refine(
            cloud,
            vertices,
            paper,
            Refine::Junction,
            [0.0; 3],
            &mut bufs,
        )
    }

    #[test]
    fn stem_support_prefers_a_thin_stem_below_the_origin() {
        // A 1 mm-thick stem from y = 0 down to y = +15 mm (image down), and a 20 mm wide blade
        // from y = 0 up to y = -30 mm, at 0.3 m.
        let mut cloud = Vec::new();
        for i in 0..30 {
            for k in -1..=1 {
                cloud.push([k as f32 * 0.0004, i as f32 * 0.0005, 0.3]);
            }
        }
        for i in 0..30 {
            for k in -10..=10 {
                cloud.push([k as f32 * 0.001, -(i as f32) * 0.001, 0.3]);
            }
        }
        let up = [0.0, -1.0, 0.0];
        let right = stem_support(&cloud, &pose([0.0, 0.0, 0.3], [0.0, -1.0, 0.0]), up);
        let upside_down = stem_support(&cloud, &pose([0.0, 0.0, 0.3], [0.0, 1.0, 0.0]), up);
        assert!(right > 1.5, "{right}");
        assert!(upside_down < 0.0, "{upside_down}");
        // Without the up prior, the stem still wins on thinness.
        let right0 = stem_support(&cloud, &pose([0.0, 0.0, 0.3], [0.0, -1.0, 0.0]), [0.0; 3]);
        let wrong0 = stem_support(&cloud, &pose([0.0, 0.0, 0.3], [0.0, 1.0, 0.0]), [0.0; 3]);
        assert!(right0 > wrong0 + 1.0, "{right0} vs {wrong0}");
    }

    #[test]
    fn a_flying_pixel_for_the_stem_end_does_not_tilt_the_stem() {
        // The searched stem end is a flying pixel 15 mm behind the stem's end: the stem line
        // starts at the nearest supported point instead, and Z stays along the stem (started
        // at the flying pixel, Z was 74 degrees off).
        let (mut cloud, [v0, stem, bud, leaf]) = three_arms(3);
        let flying = [stem[0], stem[1] + 0.0005, stem[2] + 0.015];
        cloud.push(flying);
        let (mut order, mut known) = (Vec::new(), Supported::default());
        let snapped = supported_near(&cloud, &flying, &mut order, &mut known);
        assert!(dist2(&snapped, &stem) < 0.002f32.powi(2), "{snapped:?}");
        assert_eq!(supported_near(&cloud, &stem, &mut order, &mut known), stem);

        let p = junction_of(&cloud, &[v0, flying, bud, leaf]);
        let tilt = p.z().dot(&Vector3::new(0.0, -1.0, 0.0)).acos().to_degrees();
        assert!(tilt < 3.0, "Z {tilt} degrees off the stem");
    }

    #[test]
    fn a_piece_beside_the_stem_below_the_junction_does_not_lower_it() {
        // A 6 x 6 mm patch (another shoot's leaf) 6-12 mm beside the stem, 7-12.5 mm below
        // v0: more points than the low quantile's rank, 7 mm below the bud's and the leaf's
        // lowest off-stem points. Counted, it put the origin 15 mm off v0, 11.6 mm below
        // where it is without the patch.
        let (mut cloud, [v0, stem, bud, leaf]) = three_arms(3);
        for i in 0..12 {
            for k in 0..9 {
                cloud.push([0.006 + k as f32 * 0.0007, 0.007 + i as f32 * 0.0005, 0.3]);
            }
        }
        let vertices = [v0, stem, bud, leaf];
        let p = junction_of(&cloud, &vertices);
        let p0 = junction_of(&three_arms(3).0, &vertices);
        let moved = (p.origin - p0.origin).norm();
        assert!(moved < 0.001, "origin moved {:.1} mm", moved * 1e3);
        let off = (p.origin - vec3(&v0)).norm();
        assert!(off < 0.005, "origin {:.1} mm off", off * 1e3);
    }

    #[test]
    fn the_reported_junction_leaves_out_a_piece_far_beside_the_stem() {
        // A 6 x 8 mm patch (an older leaf) 16-22 mm beside the stem, from 6 mm below v0 to
        // 2 mm above it: no gap along the stem between it and the bud's and leaf's points, so
        // only its distance from the stem line tells it apart. The plain refinement puts the
        // origin below the junction; the reported one as if the patch were not there.
        let (mut cloud, [v0, stem, bud, leaf]) = three_arms(3);
        for i in 0..12 {
            for k in 0..9 {
                cloud.push([0.016 + k as f32 * 0.0007, -0.002 + i as f32 * 0.0007, 0.3]);
            }
        }
        let vertices = [v0, stem, bud, leaf];
        let paper = Pose::from_vertices(&vertices).unwrap();
        let mut bufs = RefineBuffers::default();
        let reported = |c: &[Point], bufs: &mut RefineBuffers| {
            reported_junction(c, &vertices, paper, [0.0; 3], bufs)
        };
        let p = reported(&cloud, &mut bufs);
        let p0 = reported(&three_arms(3).0, &mut bufs);
        let moved = (p.origin - p0.origin).norm();
        assert!(moved < 0.001, "origin moved {:.1} mm", moved * 1e3);
        assert!((p.origin - vec3(&v0)).norm() < 0.005);
        // Without the patch the reach changes nothing here.
        let plain0 = junction_of(&three_arms(3).0, &vertices);
        assert!((plain0.origin - p0.origin).norm() < 1e-9);
        let plain = junction_of(&cloud, &vertices);
        let low = (plain.origin - p0.origin).dot(&p0.z());
        assert!(low < -0.003, "the plain refinement: {:.1} mm", low * 1e3);
    }

    #[test]
    fn stem_first_puts_the_stem_then_the_bud_then_the_leaf() {
        let (cloud, [v0, stem, bud, leaf]) = three_arms(1);
        let mut v = vec![v0, leaf, stem, bud];
        let mut owners = Vec::new();
        stem_first(&cloud, &mut v, [0.0, -1.0, 0.0], 1.0, &mut owners);
        assert_eq!(v, vec![v0, stem, bud, leaf]);
    }

    #[test]
    fn onto_axis_moves_away_from_the_camera_across_the_stem() {
        // Z along image-up, origin in front of the camera: moved 1 mm further in depth.
        let p = pose([0.01, 0.0, 0.3], [0.0, -1.0, 0.0]);
        let q = onto_axis(p, [0.0; 3], 0.001);
        let d = q.origin - p.origin;
        assert!((d.norm() - 0.001).abs() < 1e-12);
        assert!(
            d.dot(&p.z()).abs() < 1e-12,
            "stays at the same height on the stem"
        );
        assert!(d.dot(&p.origin) > 0.0, "away from the camera");
        assert_eq!(q.rotation, p.rotation);
        assert_eq!(onto_axis(p, [0.0; 3], 0.0), p);
    }

    #[test]
    fn lean_towards_up_tilts_z_by_its_share_of_the_angle_and_keeps_the_rest() {
        let up = [0.0, -1.0, 0.0];
        // Z 30 degrees from up, in the image plane.
        let t = 30f64.to_radians();
        let p = pose([0.01, 0.02, 0.3], [t.sin(), -t.cos(), 0.0]);
        let q = lean_towards_up(p, up, 0.2);
        let from_up = q.z().dot(&Vector3::from(up)).acos().to_degrees();
        assert!((from_up - 24.0).abs() < 1e-9, "{from_up}");
        // In the plane of Z and up, origin kept, still a proper rotation with X orthogonal.
        assert!(q.z().z.abs() < 1e-12);
        assert_eq!(q.origin, p.origin);
        assert!((q.rotation.matrix().determinant() - 1.0).abs() < 1e-9);
        assert!(q.x().dot(&q.z()).abs() < 1e-12);
        assert!(q.x().dot(&p.x()) > 0.99, "the bud-leaf plane kept");
        // No share, no up, or Z straight down: unchanged.
        assert_eq!(lean_towards_up(p, up, 0.0), p);
        assert_eq!(lean_towards_up(p, [0.0; 3], 0.2), p);
        let down = pose([0.0, 0.0, 0.3], [0.0, 1.0, 0.0]);
        assert_eq!(lean_towards_up(down, up, 0.2), down);
        // All the way: Z is up.
        let full = lean_towards_up(p, up, 1.0);
        assert!((full.z() - Vector3::from(up)).norm() < 1e-9);
    }

    #[test]
    fn a_bud_and_leaf_pose_sits_below_the_bases_surface_nearer_the_bifurcation() {
        // A bud (10 degrees off up) and a leaf (60 degrees to the other side) leaving the
        // junction j at 0.3 m; as on a real cloud, their surfaces start a little above j.
        let (j, up) = (Vector3::new(0.0, 0.0, 0.3), Vector3::new(0.0, -1.0, 0.0));
        let arm = |deg: f64| Vector3::new(deg.to_radians().sin(), -deg.to_radians().cos(), 0.0);
        // The leaf (40 mm) is longer than the bud (20 mm), as on a BL1 shoot.
        let cloud: Vec<Point> = (2..=80)
            .flat_map(|i| {
                let t = i as f64 * 0.0005;
                [j + arm(10.0) * t.min(0.02), j + arm(-60.0) * t]
            })
            .map(|p| p.cast::<f32>().into())
            .collect();
        let v0 = bottom(&cloud, &up).unwrap();
        let (pose, vertices) = from_bud_and_leaf(&cloud, v0).unwrap();
        let drop = (v0 - pose.origin).dot(&pose.z());
        assert!((drop - HIDDEN_STEM_DROP_M).abs() < 1e-9, "{drop}");
        assert!((pose.origin - j).norm() < (v0 - j).norm());
        assert!(
            (vec3(&vertices[0]) - pose.origin).norm() < 1e-6,
            "v0 is the origin"
        );
        // Z between the bud and the leaf, near the bud.
        let from_up = pose.z().angle(&up).to_degrees();
        assert!(from_up < 10.0, "{from_up}");
        // Leant towards up, the stub follows Z, so the vertices still give the frame.
        let mut leant_vertices = vertices;
        let leant = lean_bud_and_leaf(pose, &mut leant_vertices, up.into(), 0.5);
        let leant_up = leant.z().angle(&up).to_degrees();
        assert!((leant_up - 0.5 * from_up).abs() < 1e-6, "{leant_up}");
        assert_eq!(leant.origin, pose.origin);
        let framed = Pose::from_vertices(&leant_vertices).unwrap();
        assert!(framed.z().angle(&leant.z()) < 1e-4);
        assert!(framed.z().angle(&pose.z()) > 1e-3, "v1 moved with Z");
    }

    #[test]
    fn lean_in_view_turns_a_short_noisy_stem_towards_up_in_depth_only() {
        // A stem 20 degrees off up, its lower end leaning away from the camera at 0.3 m; its
        // points scatter in depth (within the plane through the camera and the stem).
        let (o, up) = (Vector3::new(0.01, 0.0, 0.3), Vector3::new(0.0, -1.0, 0.0));
        let tilt = 20f64.to_radians();
        let z = Vector3::new(0.0, -tilt.cos(), -tilt.sin());
        let across = o.cross(&z).normalize();
        let in_view = across.cross(&z);
        let stem = |n: usize, step: f64, scatter: f64| -> Vec<Point> {
            (0..n)
                .map(|i| {
                    let side = if i % 2 == 0 { scatter } else { -scatter };
                    let p = o - z * (0.002 + i as f64 * step) + in_view * side;
                    p.cast::<f32>().into()
                })
                .collect()
        };
        let prior = 10f64.to_radians();
        let lean = |cloud: &[Point], prior: f64, up: Vector3<f64>| {
            let mut bufs = RefineBuffers::default();
            let p = Pose::from_axes(o, z, Vector3::x()).unwrap();
            lean_in_view(cloud, cloud, p, [0.0; 3], up.into(), prior, &mut bufs)
        };
        // Six points over 5 mm, 1 mm of depth scatter: the slope's variance is the scatter's
        // over n times the spread along the line, and Z turns by its share of the 20 degrees.
        let short = stem(6, 0.001, 0.001);
        let leant = lean(&short, prior, up);
        let variance = 1e-6 / (6.0 * (35.0 / 12.0) * 1e-6);
        let share = variance / (variance + prior * prior);
        // (Up lies a little off that plane: the in-plane angle to it is not quite 20 degrees.)
        let to_up = up.dot(&in_view).atan2(up.dot(&z)).abs();
        let turned = leant.z().angle(&z);
        assert!(
            (turned - share * to_up).abs() < 1e-5,
            "{turned} vs {}",
            share * to_up
        );
        assert!(share > 0.5 && leant.z().angle(&up) < 0.5 * tilt);
        // Only the slope in depth: Z stays in the plane through the camera and the stem.
        assert!(leant.z().dot(&across).abs() < 1e-9);
        // No bud or leaf points: the origin is the old one moved onto the new line, which
        // turned about the stem points' centroid 4.5 mm below it.
        let moved = leant.origin - o;
        assert!(moved.dot(&leant.z()).abs() < 1e-6, "{moved:?}");
        assert!(
            (moved.norm() - 0.0045 * turned.sin()).abs() < 1e-5,
            "{moved:?}"
        );
        // 45 points over 22 mm, 0.1 mm of scatter: hardly leant.
        let long = stem(45, 0.0005, 0.0001);
        let kept = lean(&long, prior, up).z().angle(&z).to_degrees();
        assert!(kept < 0.1, "{kept}");
        // Unchanged without a prior, an up, or three points near the line.
        assert_eq!(
            lean(&short, 0.0, up),
            Pose::from_axes(o, z, Vector3::x()).unwrap()
        );
        assert_eq!(
            lean(&short, prior, Vector3::zeros()),
            Pose::from_axes(o, z, Vector3::x()).unwrap()
        );
        assert_eq!(
            lean(&short[..2], prior, up),
            Pose::from_axes(o, z, Vector3::x()).unwrap()
        );
    }
}
