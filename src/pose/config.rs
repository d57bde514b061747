//! `[pose]`: the estimator's parameters as the config file and the flags give them (mm and
//! degrees), and [`PoseConfig::params`], the estimator's own (metres and radians).

use std::time::Duration;

use super::init::Init;
use super::refine::Refine;
use super::{Denoise, Method, PoseParams};
use crate::cloud::voxel::{PAPER_CAP, PAPER_CELL};

/// The pose budget of a live bud, ms: the default of `[budget] pose_ms`.
pub const DEFAULT_BUDGET_MS: f64 = 20.0;

crate::section! {
    /// Pose estimation of each bud's cloud (docs/pose.md).
    pub struct PoseConfig("pose") {
        /// opvsm or pca (the baseline).
        pub method: Method = Method::Opvsm;
        /// Graph size n: vertices v0..vn (3: BL1, 4: BL2).
        pub n: usize = 3;
        /// Spare arms of the last start hypothesis (tried only when no other has a
        /// confidently supported stem): the stem is chosen among all arms, the spares
        /// dropped. 0: not tried.
        pub spare_arms: usize = 1;
        /// Points farther than this from the fitted graph (a piece of another shoot or an
        /// older leaf touching the bud) are dropped and the pose fitted again, when they are at
        /// least 10 % of the cloud; the refit is trimmed once more the same way, mm (0: off).
        pub trim_mm: f64 = 11.0;
        /// Neighbours tried per query vertex.
        pub k: usize = 8;
        /// The iteration limit T per bud (loss evaluations over all starts).
        pub max_iterations: usize = 20_000;
        /// The most start hypotheses fitted per bud, over the first fit and the trim's refits:
        /// a bound on the pose's work that is the same on any machine, unlike the time
        /// budget. 9, three hypotheses in each of the three fits, bounds nothing; 3 lets a
        /// refit run only when the first fit left fits over: the slowest poses (a refit
        /// after every hypothesis) go (docs/pose.md, the tail). At least 1.
        pub max_fits: usize = 9;
        /// Start of the search: hypotheses, geodesic, tips, axis, multi, or the paper's:
        /// paper (equal spacing in point order), paper-axis (equal spacing along the
        /// principal axis).
        pub init: Init = Init::Hypotheses;
        /// Refinement after the search: junction, stem, stemaxis, off (the paper's frame).
        pub refine: Refine = Refine::Junction;
        /// Picking point below the origin along the stem, mm.
        pub picking_mm: f64 = 5.0;
        /// World-up in the camera frame (x right, y down, z forward): the prior that tells
        /// the stem from the bud. Ignored when output.camera_to_base is set (the base's +Z is
        /// used), and for a frame that carries its own `up` (a recording's frames.jsonl,
        /// docs/recordings.md).
        pub up: [f64; 3] = [0.0, -1.0, 0.0];
        /// Ray-median denoising of clouds noisier than denoise_threshold_mm, radius in mm
        /// (0: off).
        pub denoise_mm: f32 = 1.5;
        /// Denoise only clouds whose estimated depth noise exceeds this, mm (0: every cloud).
        pub denoise_threshold_mm: f32 = 1.5;
        /// Depth of the stem's axis behind its visible surface, mm: the refined origin is
        /// moved this far away from the camera (0: keep it on the surface line).
        pub stem_axis_depth_mm: f64 = 1.1;
        /// A cloud that shows no stem (the camera lost the thin stem, or a leaf hides it)
        /// gets its pose from the bud and the leaf, marked stem_hidden in the output; false
        /// leaves the search's guess, which is usually 40-70 degrees off (docs/pose.md
        /// step 8b).
        pub hidden_stem: bool = true;
        /// How far the reported Z leans towards a measured up, as a share of the angle
        /// between them (0: not at all; 1: Z is up). A prior that a BL1 shoot grows near
        /// world-up: a short or partly hidden stem gives a noisy line whose errors mostly tilt
        /// Z away from up. A shoot tilted t degrees pays up_prior * t degrees when its stem
        /// is measured exactly (docs/pose.md step 7c). Only a measured up is leant towards:
        /// the base's +Z from output.camera_to_base, or a frame's own (a recording's
        /// frames.jsonl); `up` above is a guess and is not leant towards. A hidden stem's
        /// pose (from the bud and the leaf) is leant the same way.
        pub up_prior: f64 = 0.2;
        /// A stem found more than this from a measured up (as for up_prior) cannot be the
        /// shoot's stem: a BL1 shoot grows upwards, so the search took a leaf or another
        /// object for it. The pose is then built from the bud and the leaf, marked
        /// stem_hidden, as when the cloud shows no stem (docs/pose.md step 8c). Degrees, in
        /// (0, 180]; 180 turns it off.
        pub max_stem_tilt_deg: f64 = 60.0;
        /// How far a shoot's stem is expected to lean from a measured up (as for up_prior)
        /// within the plane through the camera and the stem, degrees. The D4xx measures a
        /// stem's direction across the image to a pixel but its slope in depth only through
        /// depth noise, so a short stem's line is mostly wrong in that plane. The reported
        /// stem is turned towards up in that plane by v / (v + prior^2) of the angle, v the
        /// variance of that slope as the stem's points measure it, and its bifurcation is
        /// found again on the turned line; then up_prior's lean. A long clean stem is hardly
        /// turned, a short noisy one far (docs/pose.md step 7d). 0: off.
        pub view_prior_deg: f64 = 10.0;
    }
}

impl PoseConfig {
    /// The estimator's parameters, with `budget` as its time budget. The voxel grid and cap
    /// (the paper's, as `[extract]`'s defaults), the viewpoint, whether up is measured and the
    /// clock take their defaults: the caller sets them (the pipeline the grid and cap of
    /// `[extract]`, so that one knob sets each).
    pub fn params(&self, budget: Duration) -> PoseParams {
        PoseParams {
            method: self.method,
            denoise: (self.denoise_mm > 0.0).then(|| Denoise {
                radius: self.denoise_mm / 1e3,
                threshold: self.denoise_threshold_mm / 1e3,
                gate: super::DENOISE_GATE,
            }),
            n: self.n,
            spare_arms: self.spare_arms,
            trim: self.trim_mm / 1e3,
            k: self.k,
            max_iterations: self.max_iterations,
            max_fits: self.max_fits,
            budget,
            voxel_cell: PAPER_CELL,
            max_points: PAPER_CAP,
            init: self.init,
            refine: self.refine,
            picking_distance: self.picking_mm / 1e3,
            up: self.up,
            up_measured: false,
            viewpoint: [0.0; 3],
            clock: crate::clock::Clock::monotonic(),
            stem_axis_depth: self.stem_axis_depth_mm / 1e3,
            hidden_stem: self.hidden_stem,
            up_prior: self.up_prior,
            max_stem_tilt: self.max_stem_tilt_deg.to_radians(),
            view_prior: self.view_prior_deg.to_radians(),
        }
    }
}
