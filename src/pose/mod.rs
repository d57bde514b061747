//! Pose estimation of one bud from its cloud: depth denoising of noisy clouds, the voxel
//! filter and cap, then OPVSM from one or more starts (or the PCA baseline), the choice of the
//! stem arm, the refinement, and the frame and picking point. `docs/pose.md` has the why and
//! the measurements.
//!
//! Pure: plain data in, plain data out. Time is read only on the clock the caller gives
//! ([`PoseParams::clock`]), for the anytime search's deadline.

pub mod config;
pub mod frame;
pub mod init;
pub mod loss;
pub mod pca;
pub mod refine;
pub mod search;
pub mod verify;

use std::time::Duration;

use nalgebra::Vector3;

pub use config::PoseConfig;
pub use frame::{Deviation, Pose};
pub use loss::{LossParts, MAX_VERTICES, loss};
pub use search::{SearchLimits, Searcher, Stop};

use crate::cloud::{Point, VoxelFilter, VoxelOutcome, first_non_finite};
use crate::params::ParamErrors;

/// Which estimator to run.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The Optimal Pose-Vertices Search.
    Opvsm,
    /// Principal axis of the cloud (baseline).
    Pca,
}

/// The depth denoising step before the voxel filter ([`crate::cloud::denoise::RayMedian`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Denoise {
    /// Lateral radius of the ray median, metres.
    pub radius: f32,
    /// Range gate: rays farther apart in range do not mix, metres.
    pub gate: f32,
    /// Denoise only clouds whose estimated depth noise (mean absolute change the filter would
    /// make) exceeds this, metres; 0 denoises every cloud.
    pub threshold: f32,
}

/// The default of [`Denoise::gate`], metres.
pub const DENOISE_GATE: f32 = 0.01;

/// Parameters of [`PoseEstimator::estimate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseParams {
    /// Estimator.
    pub method: Method,
    /// Depth denoising of noisy clouds before the voxel filter (None: never).
    pub denoise: Option<Denoise>,
    /// Graph size n: vertices v0..vn (BL1 = 3, BL2 = 4).
    pub n: usize,
    /// Arms beyond the graph's n that the last start hypothesis fits ([`init::Init::Hypotheses`]
    /// only; tried when no other hypothesis has a confidently supported stem). The stem is
    /// chosen among all arms, then the spare ones are dropped: a short, thin stem next to a
    /// wide leaf is otherwise often left without an arm (the loss covers the leaf with two),
    /// and no stem choice can then find it. See `keep_arms`. 0: the hypothesis is not tried.
    pub spare_arms: usize,
    /// Points farther than this from every edge of the fitted graph are dropped and the pose
    /// fitted again, up to [`MAX_TRIM_ROUNDS`] times, metres (0: off). In a canopy the cut
    /// cloud often holds a whole piece of another shoot or an older leaf that touches the
    /// bud; the first fit seldom puts an arm on it, and the refit no longer feels its pull.
    /// See [`trim_far`].
    pub trim: f64,
    /// Neighbours tried per query vertex.
    pub k: usize,
    /// Iteration limit T over all starts and hypotheses.
    pub max_iterations: usize,
    /// Most start hypotheses fitted over the whole estimate, the trim's refits included (at
    /// least 1): the hypotheses of a fit stop at it, and a refit starts only while fits are
    /// left. Deterministic, unlike [`Self::budget`]; reaching it is not a truncation.
    pub max_fits: usize,
    /// Time budget of the whole estimate; at it the search stops and the best result so far is
    /// returned, marked truncated.
    pub budget: Duration,
    /// Voxel grid, metres (x, y, z).
    pub voxel_cell: [f32; 3],
    /// Most points handed to the search.
    pub max_points: usize,
    /// Initial vertex sets.
    pub init: init::Init,
    /// Refinement after the search.
    pub refine: refine::Refine,
    /// Distance of the picking point below the origin along the stem, metres.
    pub picking_distance: f64,
    /// World-up in the camera frame (unit, or zero for none): a prior that tells the stem
    /// (below the bifurcation) from the bud and leaf. See [`refine::stem_first`].
    pub up: [f64; 3],
    /// How far the stem's axis lies behind the line through its visible surface, metres: the
    /// junction refinement's origin is moved this far away from the camera, across the stem
    /// (the truth is on the axis). Measured on the synthetic stems (0.8-1.5 mm radius): the
    /// median offset is 1.1 mm, and moving it lifts the correct rate by 0.5 point and cuts the
    /// median origin error from 2.0 to 1.6 mm. 0 leaves the origin on the surface line.
    pub stem_axis_depth: f64,
    /// A cloud that shows no stem gets its pose from the bud and the leaf
    /// ([`refine::hidden_stem`], [`Estimate::stem_hidden`]); false leaves the search's
    /// guess. Measured with `teabud eval-scene` (511 buds cut with the true boxes): 84.9 %
    /// correct with it, 82.8 % without; the generator's clouds (all with their stem) 88.6 %
    /// with, 88.5 % without.
    pub hidden_stem: bool,
    /// How far the reported Z leans towards `up`, as a share of the angle between them
    /// (0: not at all; [`refine::lean_towards_up`]). A prior that a BL1 shoot grows near
    /// world-up: a short or partly hidden stem gives a noisy line, and its errors mostly tilt
    /// Z away from up. It costs a shoot tilted by t degrees `up_prior * t` degrees of Z error
    /// when its stem is measured exactly. Applied only with [`Self::up_measured`], also to
    /// a hidden stem's pose (built from the bud and the leaf), and not
    /// without the junction refinement (the paper's frame).
    pub up_prior: f64,
    /// Whether `up` is measured (the hand-eye calibration, a recording's or the truth's up)
    /// rather than a guess such as image-up. Only a measured up is leant towards: with
    /// image-up on a camera pitched 0-60 degrees, the lean cost the generator's clouds 1.0
    /// and 1.4 points of correct poses (docs/pose.md step 7c).
    pub up_measured: bool,
    /// A stem found more than this from a measured up, radians, is taken for a leaf or
    /// another object: the shoot's own stem is hidden, and the pose is built from the bud and
    /// the leaf as for a hidden stem ([`refine::implausible_stem`], [`Estimate::stem_hidden`]).
    /// Needs [`Self::up_measured`] and [`Self::hidden_stem`]; pi turns it off. At 60 degrees
    /// (the middle of the 55-70 degree plateau), shoots tilted up to 45 degrees lose nothing
    /// (docs/pose.md step 8c).
    pub max_stem_tilt: f64,
    /// The spread of a shoot's tilt from a measured up within the plane through the camera
    /// and its stem, radians: the reported stem's Z turns towards up in that plane by
    /// v / (v + view_prior^2) of the angle, v the variance of the line's slope there as its
    /// points measure it ([`refine::lean_in_view`]), and the bifurcation is found again on the
    /// leant line. Depth noise blurs a stem's slope in that plane, so a short stem's line is
    /// leant far, a long clean one hardly. Before the lean of [`Self::up_prior`]; only with
    /// [`Self::up_measured`]; 0 turns it off. 10 degrees: the middle of the 8-11 degree
    /// plateau on the set it was chosen on (docs/pose.md step 7d).
    pub view_prior: f64,
    /// The camera centre in the cloud's frame (the origin for clouds in the camera frame):
    /// the refinement discounts depth noise along the rays from it. A cloud moved into
    /// another frame must bring its viewpoint along.
    pub viewpoint: [f64; 3],
    /// The clock the budget is measured on (the host's monotonic clock unless the caller
    /// gives another).
    pub clock: crate::clock::Clock,
}

impl Default for PoseParams {
    /// The `[pose]` section's defaults, with the live pose budget.
    fn default() -> Self {
        PoseConfig::default().params(Duration::from_secs_f64(config::DEFAULT_BUDGET_MS / 1e3))
    }
}

/// A cloud no pose can be estimated from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// The cloud has no point.
    #[error("the cloud is empty")]
    Empty,
    /// Fewer points than the graph has vertices.
    #[error(
        "the cloud has {points} distinct points; a graph of {need} vertices needs at least that many"
    )]
    TooFewPoints {
        /// Points (after the voxel filter when that is what fell short).
        points: usize,
        /// Vertices of the graph.
        need: usize,
    },
    /// A point is NaN or infinite.
    #[error("point {index} has a NaN or infinite coordinate")]
    NonFinite {
        /// Index of the first such point.
        index: usize,
    },
    /// All points coincide (within 0.1 mm).
    #[error("all points coincide (spread {spread_m:.2e} m): no shape to fit")]
    Identical {
        /// Standard deviation along the principal axis, metres.
        spread_m: f64,
    },
    /// The points lie on a line (within 0.1 mm): the bud-leaf plane is undefined.
    #[error("the points lie on a line (spread across it {spread_m:.2e} m): no bud-leaf plane")]
    Collinear {
        /// Standard deviation across the principal axis, metres.
        spread_m: f64,
    },
    /// Bad parameters.
    #[error("bad pose parameters: {0}")]
    Params(ParamErrors),
}

/// With the geodesic start rooted at the lowest point, the search's v1 began at the stem's
/// end: its arm's stem score counts this much (lower is more stem-like), a prior the thinness
/// and up cues must overcome (on the tuning set 88.5 % correct with the weight, 85.5 %
/// without).
const ROOTED_STEM_WEIGHT: f64 = 0.5;

/// Stem support (see [`refine::stem_support`], -2..2) at which a hypothesis is accepted
/// without trying the next. Measured on the tuning sets: from 1.0 to 1.4 the accuracy of
/// trying every hypothesis is kept and the median time falls from 5.5 to about 2.1 ms.
const CONFIDENT_STEM_SUPPORT: f64 = 1.2;

/// A hypothesis fitted with spare arms must have a stem supported by this much more than
/// the best of the starts without spares to win: the graph of n arms is the shoot's own
/// shape, and near-ties between them otherwise flip with rounding (a translated noisy cloud
/// changed pose by 10 mm). Measured on seven sets of 500-1000 clouds: margins of 0 and 0.2 within 0.8 point
/// of each other on every set (0.2 better by 0.14 point on average); 0.3 lost 0.2-0.5 point
/// on each of four.
const SPARE_MARGIN: f64 = 0.2;

/// Spread (metres, one standard deviation) under which a cloud is degenerate.
const DEGENERATE_SPREAD_M: f64 = 1e-4;

/// One pose estimate and how it was reached.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Points given.
    pub points_in: usize,
    /// Points handed to the search (after the voxel filter and cap).
    pub points_used: usize,
    /// Whether the cloud was denoised (its estimated depth noise was over the threshold).
    pub denoised: bool,
    /// What the voxel filter did.
    pub voxel: VoxelOutcome,
    /// The searched vertices v0..vn (points of the searched cloud: input points unless the
    /// cloud was denoised); empty for the PCA baseline.
    pub vertices: heapless::Vec<Point, MAX_VERTICES>,
    /// The pose (after refinement when on).
    pub pose: Pose,
    /// The picking point, metres, camera frame.
    pub picking_point: Vector3<f64>,
    /// The paper's loss of `vertices` on the used cloud (None for PCA).
    pub loss: Option<f64>,
    /// Loss evaluations over all searches (a search repeated from the same start on the
    /// same cloud counts again, though its outcome is reused).
    pub iterations: usize,
    /// Searches (over the starts of every hypothesis tried; repeated ones counted as above).
    pub searches: usize,
    /// Start hypotheses fitted (searched, stem chosen, refined), over every fit.
    pub fits: usize,
    /// Fits again after a trim (0..=[`MAX_TRIM_ROUNDS`]) that are reported.
    pub refits: usize,
    /// The start hypothesis whose fit is reported, as an index into the order they are tried
    /// in (`hypotheses`: 0 the rooted geodesic start, 1 the tips, 2 the rooted with spare
    /// arms; 0 with a single start). None for PCA.
    pub hypothesis: Option<usize>,
    /// Why the search stopped (None for PCA).
    pub stop: Option<Stop>,
    /// True when the time budget or the iteration limit cut the search short.
    pub truncated: bool,
    /// Input points dropped before the second fit for lying far from the first fit's graph
    /// ([`PoseParams::trim`]); 0 when the first fit is reported (no second fit ran, or it
    /// failed or was cut short).
    pub trimmed: usize,
    /// How well the cloud shows a stem below the reported origin, along -Z
    /// ([`refine::stem_core_contrast`], -1..1): near 1 when the points 2-12 mm below the origin
    /// lie on a thin line (a stem was seen), 0 or less when there are none or they spread
    /// (the stem is hidden and Z is a guess). None for the PCA baseline.
    pub stem_support: Option<f64>,
    /// The cloud shows no stem below the bifurcation ([`refine::hidden_stem`]): the pose is
    /// the bud and leaf's, Z from the shoot's proportions, v1 a stub along -Z, and the
    /// picking point lies on the stem's expected line, not on seen points. `loss` stays the
    /// search's.
    pub stem_hidden: bool,
    /// Time of the whole estimate: denoising, voxel filter, searches, refinement.
    pub elapsed: Duration,
}

/// The estimator, with every buffer reused across clouds.
#[derive(Debug, Default, Clone)]
pub struct PoseEstimator {
    voxel: VoxelFilter,
    cloud: Vec<Point>,
    searcher: Searcher,
    owners: Vec<u8>,
    refine: refine::RefineBuffers,
    geodesic: init::Geodesic,
    denoiser: crate::cloud::denoise::RayMedian,
    denoised: Vec<Point>,
    trimmed: Vec<Point>,
    /// The points the next trim round trims (the last round's kept points).
    trim_source: Vec<Point>,
    /// The standing fit's cloud while a trim's refit runs (restored if the refit fails).
    first_cloud: Vec<Point>,
    /// Start hypotheses the estimate may still fit ([`PoseParams::max_fits`]).
    fits_left: usize,
    /// This cloud's searches so far, by start: the hypotheses often begin from the same
    /// vertex set (the Euclidean tips can be the geodesic ones), and a search from the same
    /// start on the same cloud is the same search.
    searched: Vec<(search::VertexIndices, search::SearchOutcome)>,
    /// This cloud's refinements so far, by the vertices they started from (after the stem
    /// choice): the same vertices give the same refined pose, vertices and support.
    refined: Vec<(Vertices, Refined)>,
}

/// Vertices v0..vn (points).
type Vertices = heapless::Vec<Point, MAX_VERTICES>;

/// What [`PoseEstimator::fit`] makes of a vertex set after its stem choice: the refined pose,
/// the vertices after the other stems were tried, and the support of the pose (None when no
/// other stem was tried).
#[derive(Debug, Clone, PartialEq)]
struct Refined {
    pose: Pose,
    vertices: Vertices,
    support: Option<f64>,
}

impl PoseParams {
    /// Checks every field; the error names each bad one, as in `[pose]` where it is there.
    pub fn validate(&self) -> Result<(), ParamErrors> {
        let mut bad = ParamErrors::default();
        let mut err = |field, problem: String| bad.push("pose", field, problem);
        if !(loss::MIN_VERTICES..=MAX_VERTICES).contains(&(self.n + 1)) {
            err(
                "n",
                format!("{} (must be 2..={})", self.n, MAX_VERTICES - 1),
            );
        }
        if self.n + self.spare_arms + 1 > MAX_VERTICES {
            err(
                "spare_arms",
                format!(
                    "n + spare_arms = {} (must be <= {})",
                    self.n + self.spare_arms,
                    MAX_VERTICES - 1
                ),
            );
        }
        if self.k == 0 {
            err("k", "0 (must be >= 1)".into());
        }
        if self.max_iterations == 0 {
            err("max_iterations", "0 (must be >= 1)".into());
        }
        if self.max_fits == 0 {
            err("max_fits", "0 (must be >= 1)".into());
        }
        if !self.voxel_cell.iter().all(|c| c.is_finite() && *c > 0.0) {
            err(
                "voxel_cell",
                format!("{:?} (each must be > 0)", self.voxel_cell),
            );
        }
        if self.max_points < self.n + 1 {
            err(
                "max_points",
                format!("{} (must be >= n + 1)", self.max_points),
            );
        }
        if let Some(d) = self.denoise {
            if !(d.radius > 0.0 && d.radius.is_finite() && d.gate > 0.0 && d.gate.is_finite()) {
                err(
                    "denoise_mm",
                    format!("radius {} m and gate {} m (must be > 0)", d.radius, d.gate),
                );
            }
            if !(d.threshold >= 0.0 && d.threshold.is_finite()) {
                err(
                    "denoise_threshold_mm",
                    format!("{} m (must be >= 0)", d.threshold),
                );
            }
        }
        if !(self.stem_axis_depth.is_finite() && self.stem_axis_depth >= 0.0) {
            err(
                "stem_axis_depth_mm",
                format!("{} m (must be >= 0)", self.stem_axis_depth),
            );
        }
        if !(self.up_prior.is_finite() && (0.0..=1.0).contains(&self.up_prior)) {
            err("up_prior", format!("{} (must be in 0..=1)", self.up_prior));
        }
        if !(self.max_stem_tilt > 0.0 && self.max_stem_tilt <= std::f64::consts::PI) {
            err(
                "max_stem_tilt_deg",
                format!("{} (must be in (0, 180])", self.max_stem_tilt.to_degrees()),
            );
        }
        if !(self.view_prior.is_finite()
            && (0.0..=std::f64::consts::FRAC_PI_2).contains(&self.view_prior))
        {
            err(
                "view_prior_deg",
                format!("{} (must be in 0..=90)", self.view_prior.to_degrees()),
            );
        }
        if !(self.trim.is_finite() && self.trim >= 0.0) {
            err("trim_mm", format!("{} m (must be >= 0)", self.trim));
        }
        if !self.viewpoint.iter().all(|c| c.is_finite()) {
            err(
                "viewpoint",
                format!("{:?} (must be finite)", self.viewpoint),
            );
        }
        if !self.up.iter().all(|c| c.is_finite()) {
            err("up", format!("{:?} (must be finite)", self.up));
        }
        if !(self.picking_distance.is_finite() && self.picking_distance >= 0.0) {
            err(
                "picking_mm",
                format!("{} m (must be >= 0)", self.picking_distance),
            );
        }
        bad.into_result()
    }
}

/// Most trim rounds (refits) of one estimate. Measured with `teabud eval-scene` (511 buds cut
/// with the true boxes): 1 round 81.4 %, 2 rounds 82.4 % correct poses.
pub const MAX_TRIM_ROUNDS: usize = 2;

/// A refit runs only when at least this many points, and this share of them, are
/// dropped (a foreign piece is 15-70 % of a cut cloud; a clean cloud's far points are a few
/// leaf-edge points, and refitting without them only costs time)...
const MIN_TRIMMED: usize = 10;
const MIN_TRIMMED_SHARE: f64 = 0.1;
/// ...at least this many are kept...
const MIN_TRIM_KEPT: usize = 30;
/// ...and at least this much of the budget is left.
const MIN_TRIM_BUDGET: Duration = Duration::from_millis(1);

/// The points of `points` within `within` metres of an edge v0-vj of `vertices` (all of them
/// when there is no graph), into `out`.
pub fn trim_far(points: &[Point], vertices: &[Point], within: f64, out: &mut Vec<Point>) {
    out.clear();
    if vertices.len() < 2 {
        out.extend_from_slice(points);
        return;
    }
    let edges: heapless::Vec<loss::Edge, MAX_VERTICES> = vertices[1..]
        .iter()
        .map(|v| loss::Edge::new(&vertices[0], v))
        .collect();
    let w2 = (within * within) as f32;
    out.extend(
        points
            .iter()
            .filter(|p| edges.iter().any(|e| e.dist2_segment(p) <= w2)),
    );
}

/// The graph's vertices v0..vn from a fit with spare arms: v0, the stem v1, and the n - 1
/// arms after it in [`refine::bud_first`] order (the bud, then the leaves nearest the growth
/// direction). Measured: keeping instead the arms that own the most points, or the longest,
/// changed neither the correct rate nor the plane error.
fn keep_arms(vertices: &[Point], n: usize) -> heapless::Vec<Point, MAX_VERTICES> {
    vertices.iter().take(n + 1).copied().collect()
}

/// One hypothesis carried to the end: searched vertices, their loss, the refined pose.
struct Fit {
    vertices: heapless::Vec<Point, MAX_VERTICES>,
    loss: f64,
    stop: Stop,
    pose: Pose,
    /// `refine::stem_support` of `pose`, when the fit already measured it.
    support: Option<f64>,
}

impl PoseEstimator {
    /// Start(s) of one kind, the search, the stem choice and the refinement.
    #[allow(clippy::too_many_arguments)]
    fn fit(
        &mut self,
        cloud: &[Point],
        axes: &pca::Axes,
        params: &PoseParams,
        start: init::Init,
        up: [f64; 3],
        spare: usize,
        deadline: Duration,
        est: &mut Estimate,
    ) -> Fit {
        let limits = SearchLimits {
            k: params.k,
            max_iterations: params.max_iterations,
            deadline: Some(deadline),
            clock: params.clock,
        };
        let n = params.n + spare;
        // A cloud too small for the spare arms is searched with the graph's n.
        let n = if cloud.len() > n { n } else { params.n };
        let mut starts = init::initial_sets(cloud, axes, n, start, up, &mut self.geodesic);
        if starts.is_empty() {
            // Never seen (every start handles n + 1 distinct points), but never a panic either.
            starts = init::initial_sets(cloud, axes, n, init::Init::Paper, up, &mut self.geodesic);
        }
        let mut best: Option<search::SearchOutcome> = None;
        let mut stop = Stop::Converged;
        for s in &starts {
            let o = self.search_once(cloud, s, &limits, est.iterations);
            est.iterations += o.iterations;
            est.searches += 1;
            let cut = o.stop != Stop::Converged;
            if cut {
                stop = o.stop;
            }
            if best.as_ref().is_none_or(|b| o.loss < b.loss) {
                best = Some(o);
            }
            if cut {
                break;
            }
        }
        let best = best.expect("at least one initial set");
        let mut vertices: heapless::Vec<Point, MAX_VERTICES> =
            best.vertices.iter().map(|&i| cloud[i as usize]).collect();
        if !start.is_paper() {
            let rooted = start == init::Init::Geodesic && up.iter().any(|&c| c != 0.0);
            let weight = if rooted { ROOTED_STEM_WEIGHT } else { 1.0 };
            refine::stem_first(cloud, &mut vertices, up, weight, &mut self.owners);
        }
        let other_stems = !start.is_paper() && params.refine == refine::Refine::Junction;
        let Refined {
            pose,
            vertices,
            support,
        } = match self
            .refined
            .iter()
            .find(|r| r.0 == vertices && r.1.support.is_some() == other_stems)
        {
            Some(r) => r.1.clone(),
            None => {
                let from = vertices.clone();
                let r = self.refine_fit(cloud, params, other_stems, vertices, est.pose);
                self.refined.push((from, r.clone()));
                r
            }
        };
        Fit {
            vertices,
            loss: best.loss,
            stop,
            pose,
            support,
        }
    }

    /// The search from `init` on `cloud`, or the outcome of the same search made earlier on
    /// this cloud. An earlier outcome stands for the search only when it converged within the
    /// iterations left (`used` spent already): the search would then make the same moves.
    fn search_once(
        &mut self,
        cloud: &[Point],
        init: &[u32],
        limits: &SearchLimits,
        used: usize,
    ) -> search::SearchOutcome {
        if let Some((_, o)) = self.searched.iter().find(|s| s.0 == init)
            && o.stop == Stop::Converged
            && used + o.iterations <= limits.max_iterations
        {
            return o.clone();
        }
        let o = self.searcher.search(cloud, init, limits, used);
        if o.stop == Stop::Converged {
            self.searched
                .push((init.iter().copied().collect(), o.clone()));
        }
        o
    }

    /// The refinement of a searched vertex set after its stem choice, then, when
    /// `other_stems`, the other arms tried as the stem. `fallback`: the pose of vertices that
    /// give no frame.
    fn refine_fit(
        &mut self,
        cloud: &[Point],
        params: &PoseParams,
        other_stems: bool,
        mut vertices: Vertices,
        fallback: Pose,
    ) -> Refined {
        let kept = keep_arms(&vertices, params.n);
        let paper = Pose::from_vertices(&kept).unwrap_or(fallback);
        let mut pose = refine::refine(
            cloud,
            &kept,
            paper,
            params.refine,
            params.viewpoint,
            &mut self.refine,
        );
        let support =
            other_stems.then(|| self.other_stems(cloud, params, &mut vertices, &mut pose));
        Refined {
            pose,
            vertices,
            support,
        }
    }

    /// The stem choice (`refine::stem_first`: thinness and the up prior) is a guess. When the
    /// cloud does not confidently support the refined pose, each other arm is tried as the
    /// stem, refined, and kept if the cloud supports it better ([`refine::stem_support`]).
    /// Returns the support of the pose kept.
    /// On the tuning sets: 94.4 % correct at 1 mm with the other stems tried, 93.6 % without;
    /// 90.0 % at 2 mm either way (trying them always: 94.6 %, for two more refinements on
    /// every cloud).
    fn other_stems(
        &mut self,
        cloud: &[Point],
        params: &PoseParams,
        vertices: &mut heapless::Vec<Point, MAX_VERTICES>,
        pose: &mut Pose,
    ) -> f64 {
        let mut support = refine::stem_support(cloud, pose, params.up);
        if support >= CONFIDENT_STEM_SUPPORT {
            return support;
        }
        let chosen = vertices.clone();
        for j in 2..chosen.len() {
            let mut alt = chosen.clone();
            alt.swap(1, j);
            refine::bud_first(&mut alt);
            let kept = keep_arms(&alt, params.n);
            let Some(paper) = Pose::from_vertices(&kept) else {
                continue;
            };
            let p = refine::refine(
                cloud,
                &kept,
                paper,
                params.refine,
                params.viewpoint,
                &mut self.refine,
            );
            let s = refine::stem_support(cloud, &p, params.up);
            if s > support {
                (support, *pose, *vertices) = (s, p, alt);
            }
        }
        support
    }

    /// An estimator with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// The cloud the reported fit searched (after the voxel filter and cap): after a trim,
    /// the second fit's cloud when the second fit is reported, the first's otherwise.
    pub fn used_cloud(&self) -> &[Point] {
        &self.cloud
    }

    /// Estimates the pose of the bud in `points`: one fit, then, when [`PoseParams::trim`] is
    /// on and enough points lie far from the fitted graph, a fit again without them in what is
    /// left of the budget, up to [`MAX_TRIM_ROUNDS`] times: a foreign piece that pulled the
    /// first fit half-way towards it is often only cut clean by the second trim. A refit is
    /// reported when it completes (not cut by the budget); otherwise the fit before it stands.
    pub fn estimate(
        &mut self,
        points: &[Point],
        params: &PoseParams,
    ) -> Result<Estimate, EstimateError> {
        self.fits_left = params.max_fits;
        let mut best = self.estimate_once(points, params, None)?;
        if params.trim <= 0.0 || params.method != Method::Opvsm {
            return Ok(best);
        }
        let points_in = best.points_in;
        for _ in 0..MAX_TRIM_ROUNDS {
            let left = params.budget.saturating_sub(best.elapsed);
            if best.truncated || left < MIN_TRIM_BUDGET || self.fits_left == 0 {
                break;
            }
            // The cloud each round trims: `points`, then (once a refit stands, which dropped
            // points) the last round's kept points.
            let source: &[Point] = if best.trimmed > 0 {
                &self.trim_source
            } else {
                points
            };
            trim_far(source, &best.vertices, params.trim, &mut self.trimmed);
            let dropped = source.len() - self.trimmed.len();
            let enough = MIN_TRIMMED.max((MIN_TRIMMED_SHARE * source.len() as f64) as usize);
            if dropped < enough || self.trimmed.len() < MIN_TRIM_KEPT.max(params.n + 1) {
                break;
            }
            // The refit overwrites the cloud buffer; the standing fit's is kept in case it
            // stays.
            std::mem::swap(&mut self.cloud, &mut self.first_cloud);
            let again = PoseParams {
                budget: left,
                ..*params
            };
            let kept = std::mem::take(&mut self.trimmed);
            // The refit tries the start that won the standing fit first: the trimmed cloud
            // is mostly the same shoot, so it is usually confident at once.
            let refit = self.estimate_once(&kept, &again, best.hypothesis);
            self.trimmed = kept;
            match refit {
                Ok(mut next) if !next.truncated => {
                    next.points_in = points_in;
                    next.iterations += best.iterations;
                    next.searches += best.searches;
                    next.fits += best.fits;
                    next.refits = best.refits + 1;
                    next.trimmed = best.trimmed + dropped;
                    next.elapsed += best.elapsed;
                    best = next;
                    std::mem::swap(&mut self.trim_source, &mut self.trimmed);
                }
                // A refit that failed or was cut short: the fit before it stands.
                _ => {
                    std::mem::swap(&mut self.cloud, &mut self.first_cloud);
                    break;
                }
            }
        }
        Ok(best)
    }

    /// One fit of the bud in `points` (no trimming); `lead` is the index of the start
    /// hypothesis to try first (the others follow in their order); the estimate names the
    /// hypothesis whose fit it reports ([`Estimate::hypothesis`]).
    fn estimate_once(
        &mut self,
        points: &[Point],
        params: &PoseParams,
        lead: Option<usize>,
    ) -> Result<Estimate, EstimateError> {
        let start = params.clock.now();
        params.validate().map_err(EstimateError::Params)?;
        let deadline = start + params.budget;
        let need = params.n + 1;
        if points.is_empty() {
            return Err(EstimateError::Empty);
        }
        if let Some(index) = first_non_finite(points) {
            return Err(EstimateError::NonFinite { index });
        }
        if points.len() < need {
            return Err(EstimateError::TooFewPoints {
                points: points.len(),
                need,
            });
        }
        let mut denoised = false;
        let input = points;
        let points = match params.denoise {
            Some(d) => {
                let eye = params.viewpoint.map(|c| c as f32);
                let (_, used) = self.denoiser.filter_if_noisy(
                    points,
                    eye,
                    d.radius,
                    d.gate,
                    d.threshold,
                    &mut self.denoised,
                );
                denoised = used;
                if used { &self.denoised[..] } else { points }
            }
            None => points,
        };
        self.searched.clear();
        self.refined.clear();
        let voxel = self.voxel.filter_capped(
            points,
            params.voxel_cell,
            params.max_points,
            &mut self.cloud,
        );
        if self.cloud.len() < need {
            return Err(EstimateError::TooFewPoints {
                points: self.cloud.len(),
                need,
            });
        }
        let axes = pca::principal_axes(&self.cloud);
        let spread = |i: usize| axes.variances[i].sqrt();
        if spread(0) < DEGENERATE_SPREAD_M {
            return Err(EstimateError::Identical {
                spread_m: spread(0),
            });
        }
        if spread(1) < DEGENERATE_SPREAD_M {
            return Err(EstimateError::Collinear {
                spread_m: spread(1),
            });
        }
        // Taken out for the estimate so the hypotheses can borrow the other buffers mutably
        // (the points before the voxel filter too: the reported stem's lean reads them).
        let owned = std::mem::take(&mut self.cloud);
        let cloud: &[Point] = &owned;
        let denoised_points = std::mem::take(&mut self.denoised);
        let points: &[Point] = if denoised { &denoised_points } else { input };
        let mut est = Estimate {
            points_in: points.len(),
            points_used: cloud.len(),
            denoised,
            voxel,
            vertices: heapless::Vec::new(),
            pose: Pose::from_axes(axes.centroid, axes.axes[0], axes.axes[2]).expect("unit axis"),
            picking_point: Vector3::zeros(),
            loss: None,
            iterations: 0,
            searches: 0,
            fits: 0,
            refits: 0,
            hypothesis: None,
            stop: None,
            truncated: false,
            trimmed: 0,
            stem_support: None,
            stem_hidden: false,
            elapsed: Duration::ZERO,
        };
        match params.method {
            Method::Pca => {
                if let Some(p) = pca::pca_pose_with(cloud, &axes) {
                    est.pose = p;
                }
            }
            Method::Opvsm => {
                let single = [(params.init, params.up, 0)];
                // The hypotheses in order: the rooted geodesic start, the Euclidean tips,
                // then the first again with spare arms. (Two more starts, the geodesic
                // without up and the principal axis, changed the correct poses by -7 to +1
                // on each of seven tuning sets, -8 of 2 400 in all, for a third more time
                // at the p99.)
                let all = [
                    (init::Init::Geodesic, params.up, 0),
                    (init::Init::Tips, params.up, 0),
                    (init::Init::Geodesic, params.up, params.spare_arms),
                ];
                let hypotheses: &[(init::Init, [f64; 3], usize)] =
                    match (params.init, params.spare_arms) {
                        (init::Init::Hypotheses, 0) => &all[..2],
                        (init::Init::Hypotheses, _) => &all,
                        _ => &single,
                    };
                let (fit, i) =
                    self.best_of_starts(cloud, &axes, params, hypotheses, deadline, lead, &mut est);
                est.hypothesis = Some(i);
                self.report(points, cloud, params, hypotheses.len() > 1, fit, &mut est);
            }
        }
        est.picking_point = est.pose.picking_point(params.picking_distance);
        est.elapsed = params.clock.now().saturating_sub(start);
        self.cloud = owned;
        self.denoised = denoised_points;
        Ok(est)
    }

    /// Steps 3-4: the search from each start hypothesis in turn (`lead` first), until one
    /// finds a confidently supported stem, shows a hidden stem, or the budget ends. Returns
    /// the best-supported fit and the index of its hypothesis.
    #[allow(clippy::too_many_arguments)]
    fn best_of_starts(
        &mut self,
        cloud: &[Point],
        axes: &pca::Axes,
        params: &PoseParams,
        hypotheses: &[(init::Init, [f64; 3], usize)],
        deadline: Duration,
        lead: Option<usize>,
        est: &mut Estimate,
    ) -> (Fit, usize) {
        let mut won = 0;
        let mut best: Option<(f64, Fit)> = None;
        let mut best_hidden = false;
        let lead = lead.filter(|&i| i < hypotheses.len());
        let order = lead
            .into_iter()
            .chain((0..hypotheses.len()).filter(|&i| Some(i) != lead));
        for i in order {
            // The estimate's fits are spent (never before a round's first: a round starts
            // only with fits left).
            if self.fits_left == 0 && best.is_some() {
                break;
            }
            let (start, up, spare) = hypotheses[i];
            let fit = self.fit(cloud, axes, params, start, up, spare, deadline, est);
            est.fits += 1;
            self.fits_left = self.fits_left.saturating_sub(1);
            let score = if hypotheses.len() > 1 {
                fit.support
                    .unwrap_or_else(|| refine::stem_support(cloud, &fit.pose, params.up))
            } else {
                0.0
            } - if spare > 0 { SPARE_MARGIN } else { 0.0 };
            let stop = fit.stop;
            if best.as_ref().is_none_or(|b| score > b.0) {
                // Whether this fit shows a hidden stem (see below), tested once per
                // new best; a confident one cannot (its stem window is full) and ends
                // the starts anyway.
                best_hidden = score < CONFIDENT_STEM_SUPPORT
                    && params.hidden_stem
                    && hypotheses.len() > 1
                    && refine::hidden_stem(cloud, &fit.pose, params.up).is_some();
                best = Some((score, fit));
                won = i;
            }
            if stop != Stop::Converged {
                // Report why the search was cut, even when an earlier, converged
                // hypothesis is the one kept.
                est.stop = Some(stop);
                est.truncated = true;
                break;
            }
            // A well-supported stem ends the search for hypotheses: most clouds need
            // only the first (and the median time stays near one search).
            if best.as_ref().is_some_and(|b| b.0 >= CONFIDENT_STEM_SUPPORT) {
                break;
            }
            // So does a best fit with nothing below its origin at the cloud's bottom
            // (tested on the fit's own pose, before step 7's move onto the axis):
            // the stem is hidden, the pose comes from the bud and the leaf (below)
            // whichever start found that origin, and the other starts would only
            // take a bud or a leaf for the stem. Stopping here saves a quarter of the
            // pose time at the same accuracy (docs/pose.md step 4).
            if best_hidden {
                break;
            }
        }
        let (_, fit) = best.expect("at least one hypothesis");
        (fit, won)
    }

    /// Steps 7-8: the reported vertices, loss and frame of the chosen fit: onto the stem's
    /// axis, a hidden or implausible stem's pose from the bud and the leaf (only when the
    /// estimator chose among `several` hypotheses), otherwise the reported bifurcation and the
    /// leans towards a measured up.
    fn report(
        &mut self,
        points: &[Point],
        cloud: &[Point],
        params: &PoseParams,
        several: bool,
        fit: Fit,
        est: &mut Estimate,
    ) {
        est.vertices = keep_arms(&fit.vertices, params.n);
        // The loss of the vertices reported (the search's, when it fitted no spare).
        est.loss = Some(if est.vertices.len() == fit.vertices.len() {
            fit.loss
        } else {
            loss(cloud, &est.vertices).map_or(fit.loss, |l| l.total)
        });
        est.pose = fit.pose;
        if params.refine == refine::Refine::Junction {
            est.pose = refine::onto_axis(est.pose, params.viewpoint, params.stem_axis_depth);
        }
        if !est.truncated {
            est.stop = Some(fit.stop);
        }
        // Only the estimator's own choice among hypotheses, with an up to find the
        // cloud's bottom by (a single start is a study of that start). A stem found
        // far from a measured up is no stem of this shoot either.
        if params.hidden_stem
            && several
            && !est.truncated
            && let Some((pose, mut vertices)) = refine::hidden_stem(cloud, &est.pose, params.up)
                .or_else(|| {
                    params.up_measured.then(|| {
                        refine::implausible_stem(cloud, &est.pose, params.up, params.max_stem_tilt)
                    })?
                })
        {
            // Z from the shoot's proportions is a guess too: leant towards a measured
            // up as a found stem's is (docs/pose.md step 8b).
            est.pose = if params.up_measured {
                refine::lean_bud_and_leaf(pose, &mut vertices, params.up, params.up_prior)
            } else {
                pose
            };
            est.vertices = vertices.into_iter().collect();
            est.stem_hidden = true;
        } else if params.refine == refine::Refine::Junction
            && let Some(paper) = Pose::from_vertices(&est.vertices)
        {
            // The reported bifurcation leaves out the points far beside the stem
            // (refine::reported_junction); the same stem line otherwise.
            let pose = refine::reported_junction(
                cloud,
                &est.vertices,
                paper,
                params.viewpoint,
                &mut self.refine,
            );
            // Then leant in view as far as the stem leaves its slope in depth
            // unmeasured (docs/pose.md step 7d), before the lean of step 7c.
            let pose = if params.up_measured {
                refine::lean_in_view(
                    points,
                    cloud,
                    pose,
                    params.viewpoint,
                    params.up,
                    params.view_prior,
                    &mut self.refine,
                )
            } else {
                pose
            };
            let pose = refine::onto_axis(pose, params.viewpoint, params.stem_axis_depth);
            est.pose = if params.up_measured {
                refine::lean_towards_up(pose, params.up, params.up_prior)
            } else {
                pose
            };
        }
        est.stem_support = Some(refine::stem_core_contrast(cloud, &est.pose));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn other_stems_corrects_a_leaf_taken_for_the_stem() {
        // Given the leaf as v1, the cloud does not support that stem; the stem does.
        let (cloud, [v0, stem, bud, leaf]) = refine::three_arms(3);
        let params = PoseParams::default();
        let mut e = PoseEstimator::new();
        let mut vertices: heapless::Vec<Point, MAX_VERTICES> =
            [v0, leaf, bud, stem].into_iter().collect();
        let paper = Pose::from_vertices(&vertices).unwrap();
        let mut pose = refine::refine(
            &cloud,
            &vertices,
            paper,
            params.refine,
            params.viewpoint,
            &mut e.refine,
        );
        let wrong = refine::stem_support(&cloud, &pose, params.up);
        assert!(wrong < CONFIDENT_STEM_SUPPORT, "{wrong}");
        let kept = e.other_stems(&cloud, &params, &mut vertices, &mut pose);
        assert_eq!(vertices[1], stem);
        assert_eq!(kept, refine::stem_support(&cloud, &pose, params.up));
        assert!(kept > wrong);
        assert!(
            pose.z().dot(&Vector3::new(0.0, -1.0, 0.0)) > 0.9,
            "{:?}",
            pose.z()
        );
    }

    #[test]
    fn z_leans_towards_a_measured_up_only() {
        // The shoot's stem runs along image-up; world-up is 20 degrees off it, in the image
        // plane. The lean turns the reported Z 0.2 of the way towards up when up is
        // measured, and leaves it alone when it is a guess.
        let (cloud, _) = refine::three_arms(3);
        let t = 20f64.to_radians();
        let up = [t.sin(), -t.cos(), 0.0];
        let mut e = PoseEstimator::new();
        let mut z_of = |up_measured: bool, up_prior: f64| {
            let params = PoseParams {
                up,
                up_measured,
                up_prior,
                budget: Duration::from_secs(1),
                ..PoseParams::default()
            };
            e.estimate(&cloud, &params).unwrap().pose.z()
        };
        let plain = z_of(true, 0.0);
        assert_eq!(z_of(false, 0.2), plain, "a guessed up is not leant towards");
        let leant = z_of(true, 0.2);
        let up = Vector3::from(up);
        let angle = |a: Vector3<f64>, b: Vector3<f64>| a.dot(&b).clamp(-1.0, 1.0).acos();
        let (before, after) = (angle(plain, up), angle(leant, up));
        assert!(
            (after - 0.8 * before).abs() < 1e-6,
            "{} -> {} degrees from up",
            before.to_degrees(),
            after.to_degrees()
        );
        assert!(before.to_degrees() > 10.0, "{}", before.to_degrees());
    }

    #[test]
    fn trim_far_keeps_the_points_near_an_edge_and_drops_the_rest() {
        let v = [[0.0, 0.0, 0.3], [0.0, 0.01, 0.3], [0.02, 0.0, 0.3]];
        let points = [
            [0.0, 0.005, 0.3],   // on the first edge
            [0.019, 0.004, 0.3], // 4 mm from the second edge, near its end
            [0.03, 0.0, 0.3],    // 10 mm past the second edge's end
            [0.01, -0.006, 0.3], // 6 mm beside the second edge
            [-0.004, 0.0, 0.3],  // 4 mm from v0
        ];
        let mut out = Vec::new();
        trim_far(&points, &v, 0.005, &mut out);
        assert_eq!(out, vec![points[0], points[1], points[4]]);
        trim_far(&points, &v, 0.011, &mut out);
        assert_eq!(out, points.to_vec());
        // No graph (the PCA baseline): nothing is dropped.
        trim_far(&points, &[], 0.005, &mut out);
        assert_eq!(out, points.to_vec());
    }

    thread_local! {
        static TICKS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
    }

    /// A clock that advances 10 us each time it is read, on this thread only.
    fn ticking() -> Duration {
        TICKS.with(|t| {
            t.set(t.get() + 1);
            Duration::from_micros(10 * t.get())
        })
    }

    /// The search stops where the caller's clock says the budget ends: with a clock that
    /// advances by rule, the same cloud stops at the same iteration on every run, on any
    /// machine; the host's clock with an hour's budget never stops it.
    #[test]
    fn the_budget_runs_on_the_callers_clock() {
        let (cloud, _) = refine::three_arms(3);
        let mut e = PoseEstimator::new();
        let rule = PoseParams {
            budget: Duration::from_micros(30),
            clock: crate::clock::Clock::new(ticking),
            ..PoseParams::default()
        };
        let runs: Vec<Estimate> = (0..3)
            .map(|_| {
                TICKS.with(|t| t.set(0));
                e.estimate(&cloud, &rule).unwrap()
            })
            .collect();
        assert!(
            runs[0].truncated,
            "three clock reads cannot finish the search"
        );
        for r in &runs[1..] {
            assert_eq!(r.iterations, runs[0].iterations);
            assert_eq!(r.vertices, runs[0].vertices);
            assert_eq!(r.elapsed, runs[0].elapsed);
        }
        let host = PoseParams {
            budget: Duration::from_secs(3600),
            ..PoseParams::default()
        };
        assert!(!e.estimate(&cloud, &host).unwrap().truncated);
    }

    #[test]
    fn a_warm_estimator_gives_a_fresh_ones_estimates() {
        use crate::source::synth::clouds::{CloudSynthParams, generate_one};
        // Hard clouds (2 mm noise, seen from above, a part hidden): most run several
        // hypotheses, whose repeated searches and refinements are reused within a cloud and
        // must never leak into the next.
        let synth = CloudSynthParams {
            noise_mm: 2.0,
            elevation_deg: (60.0, 90.0),
            occlusion: (0.1, 0.4),
            ..Default::default()
        };
        let params = PoseParams {
            budget: Duration::from_secs(60),
            ..PoseParams::default()
        };
        let clouds: Vec<_> = (0..8).map(|i| generate_one(41, i, &synth).points).collect();
        let mut warm = PoseEstimator::new();
        let mut several = 0;
        for c in clouds.iter().chain(clouds.iter().rev()) {
            let mut a = warm.estimate(c, &params).unwrap();
            let mut b = PoseEstimator::new().estimate(c, &params).unwrap();
            (a.elapsed, b.elapsed) = (Duration::ZERO, Duration::ZERO);
            assert_eq!(a, b);
            several += usize::from(a.fits > 1);
        }
        assert!(
            several >= 4,
            "{several} of 16 estimates tried several hypotheses"
        );
    }

    #[test]
    fn max_fits_bounds_the_hypotheses_and_refits_of_an_estimate() {
        use crate::source::synth::clouds::{CloudSynthParams, generate_one};
        let synth = CloudSynthParams {
            noise_mm: 2.0,
            ..Default::default()
        };
        let unbounded = PoseParams {
            budget: Duration::from_secs(60),
            max_fits: 99,
            ..PoseParams::default()
        };
        let mut e = PoseEstimator::new();
        let mut bound = 0;
        for i in 0..60 {
            let c = generate_one(2000, i, &synth).points;
            let free = e.estimate(&c, &unbounded).unwrap();
            // The default bounds nothing: three hypotheses in each of the three fits.
            let default = PoseParams {
                max_fits: PoseParams::default().max_fits,
                ..unbounded
            };
            assert_eq!(e.estimate(&c, &default).unwrap().pose, free.pose);
            let one = e
                .estimate(
                    &c,
                    &PoseParams {
                        max_fits: 1,
                        ..unbounded
                    },
                )
                .unwrap();
            assert_eq!((one.fits, one.refits), (1, 0), "cloud {i}");
            // One fit: the first hypothesis, the rooted geodesic start, is the one reported.
            assert_eq!(one.hypothesis, Some(0), "cloud {i}");
            assert!(!one.truncated);
            // The hypothesis named is one of those fitted: without a refit they run in
            // order, so one of the first `fits`.
            let h = free.hypothesis.expect("OPVSM names its hypothesis");
            assert!(h < 3, "cloud {i}: hypothesis {h}");
            if free.refits == 0 {
                assert!(
                    h < free.fits,
                    "cloud {i}: hypothesis {h} of {} fits",
                    free.fits
                );
            }
            let three = e
                .estimate(
                    &c,
                    &PoseParams {
                        max_fits: 3,
                        ..unbounded
                    },
                )
                .unwrap();
            assert!(three.fits <= 3, "cloud {i}: {} fits", three.fits);
            if free.fits <= 3 {
                assert_eq!(three.pose, free.pose, "cloud {i}: the bound not reached");
            } else {
                bound += 1;
            }
        }
        assert!(bound > 0, "no cloud of the 60 needed more than three fits");
        let bad = PoseParams {
            max_fits: 0,
            ..unbounded
        };
        assert!(matches!(
            e.estimate(&[[0.0; 3]; 8], &bad),
            Err(EstimateError::Params(_))
        ));
    }

    #[test]
    fn a_search_is_reused_only_from_the_same_start_within_the_iterations_left() {
        let (cloud, _) = refine::three_arms(3);
        let mut e = PoseEstimator::new();
        let limits = SearchLimits {
            k: 8,
            max_iterations: 20_000,
            deadline: None,
            clock: crate::clock::Clock::monotonic(),
        };
        let start = [0u32, 5, 40, 80];
        let first = e.search_once(&cloud, &start, &limits, 0);
        assert_eq!(first.stop, Stop::Converged);
        assert!(first.iterations > 8);
        assert_eq!(e.search_once(&cloud, &start, &limits, 100), first);
        assert_eq!(e.searched.len(), 1, "reused, not searched again");
        // With fewer iterations left than it took, the search runs and is cut.
        let short = e.search_once(&cloud, &start, &limits, 20_000 - first.iterations + 1);
        assert_eq!(short.stop, Stop::Iterations);
        let other = e.search_once(&cloud, &[1, 5, 40, 80], &limits, 0);
        assert_eq!(e.searched.len(), 2);
        assert_eq!(
            other,
            e.searcher
                .clone()
                .search(&cloud, &[1, 5, 40, 80], &limits, 0)
        );
    }

    #[test]
    fn a_foreign_piece_far_from_the_fitted_graph_is_trimmed_and_the_pose_refitted() {
        let (mut cloud, [v0, ..]) = refine::three_arms(3);
        let clean = cloud.len();
        // A 12 x 12 mm patch of another object, 25 mm beside the shoot and 5 mm behind it.
        for i in 0..12 {
            for j in 0..12 {
                cloud.push([
                    0.025 + i as f32 * 0.001,
                    -0.012 + j as f32 * 0.001,
                    v0[2] + 0.005,
                ]);
            }
        }
        let mut e = PoseEstimator::new();
        // A budget no machine reaches: under qemu the default 20 ms can leave no time for the
        // second fit, and this test is about what the trim does, not about time.
        let params = PoseParams {
            budget: Duration::from_secs(60),
            ..PoseParams::default()
        };
        let est = e.estimate(&cloud, &params).unwrap();
        assert_eq!(
            est.trimmed,
            cloud.len() - clean,
            "the whole patch, nothing else"
        );
        assert_eq!(est.points_in, cloud.len());
        // The cloud kept for pictures is the reported (second) fit's: no patch in it.
        assert_eq!(e.used_cloud().len(), est.points_used);
        assert!(e.used_cloud().iter().all(|p| p[0] < 0.0245));
        // The refit is the fit of the shoot alone.
        let alone = e.estimate(&cloud[..clean], &params).unwrap();
        assert_eq!(alone.trimmed, 0);
        let moved = (est.pose.origin - alone.pose.origin).norm();
        assert!(moved < 0.001, "origin {moved} m from the shoot's own fit");
        assert!(est.pose.z().dot(&alone.pose.z()) > 0.999);
        // Off, no second fit runs.
        let off = e
            .estimate(
                &cloud,
                &PoseParams {
                    trim: 0.0,
                    ..params
                },
            )
            .unwrap();
        assert_eq!(off.trimmed, 0);
        assert!(off.searches < est.searches);
        // Too little far away (the patch cut to 4 points, under the 10 % share): the first fit
        // stands, and so does its cloud, patch included.
        let few = &cloud[..clean + 4];
        let first = e.estimate(few, &params).unwrap();
        assert_eq!(first.trimmed, 0);
        assert_eq!(e.used_cloud().len(), first.points_used);
        assert!(e.used_cloud().iter().any(|p| p[0] >= 0.0245));
    }
}
