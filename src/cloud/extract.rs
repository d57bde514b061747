//! From a depth frame aligned to colour and one detection box to the bud's clean cloud: the
//! chain of the paper's section 2.2.1, each step a pure function of the step before.
//!
//! 1. **Deprojection** of the valid (non-zero) depth pixels inside the box, grown or shrunk
//!    by `box_margin`, through the colour camera's model (rays cached per camera).
//! 2. **Passthrough**: an absolute depth range (`min_depth_m`..`max_depth_m`), then a range
//!    relative to the box's *nearest dense depth*, `front_m` in front of it to `behind_m`
//!    behind it, which drops the foliage behind the bud. The nearest dense depth is the
//!    smallest depth d such that at least `dense_fraction` of the box's valid pixels (and at
//!    least `dense_min_pixels`) lie within `dense_window_m` behind d: isolated flying pixels
//!    in front of the bud cannot set it, the bud's own surface does.
//!
//!    2b. **Occluder skip**: when the nearest dense depth of the box's central half lies more
//!    than `occluder_gap_m` behind the whole box's, the box's front surface is an occluder
//!    across its edge (a leaf in front of the bud), and the range is set from the central
//!    one instead: the detector centres its box on the bud.
//! 3. **Radius outlier filter** (Open3D's `remove_radius_outlier`, see [`super::radius`]).
//! 4. **DBSCAN** (Open3D's `cluster_dbscan`, see [`super::dbscan`]).
//! 5. **The bud's cluster**: the detector centres its box on the bud, so each cluster
//!    scores its size times its centrality, `max(0.05, 1 - r^2)`, where r is the distance of
//!    the cluster's pixel centroid from the box centre in half-box units (r = 1 at the middle
//!    of an edge). The highest score wins; ties go to the nearer cluster.
//!
//!    5a. **Colour rescue** (with a colour image and a background surface): the pixels the
//!    background step dropped in front of the surface whose colour is likelier under a
//!    Gaussian fitted to the cluster than under one fitted to the background ring, grown
//!    from the cluster through image neighbours. The stem's base, where it rises out of
//!    the foliage, lies in that band.
//!
//!    5b. **Stem join** (with the frame's up): looking down on a shoot, its bud and leaf hide
//!    the top of its stem, so what the camera sees of the stem is often a cluster of its own a
//!    little more than eps below the bud. The nearest cluster that is thin (at most 1.5 mm
//!    across), long (2.5 times that along), upright (within 35 degrees of up), reaching at
//!    least eps below the chosen cluster's lowest point and within 3 eps of it joins it. (The
//!    stem's cluster may hold the bud's base too, when DBSCAN kept the leaf apart.)
//! 6. **Voxel filter and cap** of the pose stage ([`super::voxel`]).
//!
//! Radii and eps are set for a reference distance of 0.35 m and, with `scale_with_depth`,
//! scale in proportion to the nearest dense depth: the pixel spacing of a camera grows with
//! distance, so a neighbourhood that holds 10 points at 0.35 m would hold 3 at 0.6 m, and 30
//! at 0.2 m (where it would only cost time).
//!
//! The defaults were chosen on synthetic detections (`teabud eval-extract`, seeds 1, 300
//! scenes; `docs/extract.md` has the table): a box grown by 15 % because detector boxes cut
//! the shoot's ends, 35 mm kept behind the nearest surface, and neighbourhoods wide enough to
//! keep the thin stem joined to the bud.
//!
//! A box that yields no cloud is a [`NoCloud`] result for that bud, never an error that
//! stops the frame. Buffers live in the [`Extractor`] and are reused across boxes and frames.

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::camera::Intrinsics;
use super::dbscan::{Dbscan, NOISE};
use super::radius::RadiusFilter;
use super::voxel::{PAPER_CAP, PAPER_CELL, VoxelFilter, VoxelOutcome};
use super::{Point, dist2};
use crate::clock::Clock;
use crate::params::{NonNegative, ParamErrors, Positive, Section};

/// Distance at which the radius filter's and DBSCAN's radii are given, metres.
pub const REFERENCE_DEPTH_M: f32 = 0.35;

crate::section! {
    /// Cloud extraction: from a detection box and the depth frame to the bud's cloud
    /// (passthrough, radius filter, DBSCAN, the bud's cluster, voxel filter; docs/extract.md).
    pub struct ExtractParams("extract"): Copy {
        /// Box growth on each side, share of its width/height (negative shrinks).
        pub box_margin: f32 = 0.05, in -0.49..=10.0;
        /// Nearest depth kept, metres.
        pub min_depth_m: f32 = 0.1, in Positive;
        /// Farthest depth kept, metres (beyond min_depth_m).
        pub max_depth_m: f32 = 1.5, in Positive;
        /// The box's "nearest dense depth" is the nearest depth window of this size holding at
        /// least dense_fraction of the box's valid pixels and at least dense_min_pixels,
        /// metres: isolated flying pixels in front of the bud cannot set it.
        pub dense_window_m: f32 = 0.005, in Positive;
        /// Share of the box's valid pixels that must fall in the dense window.
        pub dense_fraction: f32 = 0.03, in 0.0..=1.0;
        /// Fewest pixels that must fall in the dense window.
        pub dense_min_pixels: usize = 10;
        /// Background surface removal: depth tolerance of the surface fitted to the box's
        /// outer ring at 0.35 m (grows with the square of depth, as depth noise does), metres;
        /// points less than 1.5 tolerances in front of the surface, or behind it, are dropped.
        /// 0 turns the step off.
        pub background_tolerance_m: f32 = 0.003, in NonNegative;
        /// Occluder skip: when the nearest dense depth of the box's central half lies more
        /// than this behind the whole box's, the box's front is an occluder across its edge
        /// (a leaf in front of the bud) and the central depth sets the passthrough range,
        /// metres; 0 turns the step off.
        pub occluder_gap_m: f32 = 0.02, in NonNegative;
        /// Passthrough: kept in front of the nearest dense depth, metres.
        pub front_m: f32 = 0.01, in NonNegative;
        /// Passthrough: kept behind the nearest dense depth, metres.
        pub behind_m: f32 = 0.05, in NonNegative;
        /// Radius of the outlier filter at 0.35 m (Open3D remove_radius_outlier's radius),
        /// metres.
        pub radius_m: f32 = 0.004, in Positive;
        /// Open3D's nb_points: neighbours (beyond the point itself) a point needs to stay.
        pub radius_min_points: usize = 3;
        /// DBSCAN neighbourhood at 0.35 m (Open3D cluster_dbscan's eps), metres.
        pub dbscan_eps_m: f32 = 0.006, in Positive;
        /// DBSCAN min_points (the point itself included).
        pub dbscan_min_points: usize = 6, in 1..=usize::MAX;
        /// Grow radius_m and dbscan_eps_m in proportion to depth beyond 0.35 m.
        pub scale_with_depth: bool = true;
        /// Voxel filter cell (x, y, z), metres: the paper's 2 x 2 x 1 mm. The pose stage
        /// grids its (denoised) cloud on the same cell.
        pub voxel_cell: [f32; 3] = PAPER_CELL, in Positive;
        /// Most points handed to the pose stage and its search: the voxel grid grows until the
        /// cloud fits.
        pub max_points: usize = PAPER_CAP, in 4..=usize::MAX;
        /// Fewest points a usable bud cloud has after the voxel filter.
        pub min_points: usize = 30;
        /// Give back the pixels the background step dropped that are coloured like the bud's
        /// cluster, not like the background, and join the cluster (the stem's base by the
        /// foliage). Needs the colour image; frames without one get the depth-only chain.
        pub colour_rescue: bool = true;
        /// Join the bud's stem when DBSCAN split it off: a thin upright cluster near the
        /// chosen one reaching below it (the bud and leaf hide the stem's top from a camera
        /// looking down). Uses `[pose] up`, or the frame's up where the source gives one.
        pub stem_join: bool = true;
    }
}

impl ExtractParams {
    /// Checks every value; the error names each bad one.
    pub fn validate(&self) -> Result<(), ParamErrors> {
        let mut bad = ParamErrors::default();
        self.check_ranges(&mut bad);
        if self.max_depth_m <= self.min_depth_m {
            bad.push(
                "extract",
                "max_depth_m",
                format!(
                    "{} must exceed min_depth_m {}",
                    self.max_depth_m, self.min_depth_m
                ),
            );
        }
        bad.into_result()
    }
}

/// A depth frame aligned to the colour camera: raw units, row-major.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// The depth values, 0 where invalid.
    pub data: &'a [u16],
    /// Metres per unit.
    pub scale: f32,
    /// The colour image the depth is aligned to (RGB8, row-major, the same size), for the
    /// colour step; `None` runs the chain on depth alone.
    pub rgb: Option<&'a [u8]>,
    /// World-up in the camera frame, when known (the pose stage's `up`), for the stem step;
    /// `None` skips that step.
    pub up: Option<[f64; 3]>,
}

/// Why a box gave no usable cloud (a result for that bud, not an error of the frame).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoCloud {
    /// The depth frame does not match the camera.
    #[error("depth frame has {got} pixels, the camera {expected}")]
    FrameMismatch {
        /// Pixels in the frame.
        got: usize,
        /// Pixels the camera has.
        expected: usize,
    },
    /// The box is empty, not finite, or outside the image.
    #[error("box {0:?} covers no pixel of the image")]
    EmptyBox([f32; 4]),
    /// No pixel of the box has depth.
    #[error("no valid depth in the box ({pixels} pixels, all holes)")]
    NoDepth {
        /// Pixels in the box.
        pixels: usize,
    },
    /// Every valid pixel of the box lies on the background surface.
    #[error("all {valid} valid pixels of the box lie on the background surface")]
    AllBackground {
        /// Valid pixels in the box.
        valid: usize,
    },
    /// No depth in the passthrough range.
    #[error("no depth of the box's {valid} valid pixels is in range")]
    OutOfRange {
        /// Valid pixels in the box.
        valid: usize,
    },
    /// The outlier filter or DBSCAN left no cluster.
    #[error("no cluster among {points} points")]
    NoCluster {
        /// Points given to DBSCAN.
        points: usize,
    },
    /// The colour image does not match the depth frame.
    #[error("colour image has {got} bytes, the depth frame's size needs {expected}")]
    ColourMismatch {
        /// Bytes of the colour image.
        got: usize,
        /// `3 * width * height`.
        expected: usize,
    },
    /// The bud's cluster is too small to fit a pose to.
    #[error("the bud's cluster has {points} points after the voxel filter, fewer than {min}")]
    TooFewPoints {
        /// Points left.
        points: usize,
        /// The minimum.
        min: usize,
    },
}

/// What each step of one extraction did (for logs, tuning and the output schema).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ExtractStats {
    /// The pixel rectangle used, `[u0, v0, u1, v1)`.
    pub pixels_box: [u32; 4],
    /// Pixels in it.
    pub pixels: usize,
    /// Pixels with depth.
    pub valid: usize,
    /// Whether a background surface was found in the box's outer ring (and removed).
    pub background: bool,
    /// The nearest dense depth, metres.
    pub near_depth_m: f32,
    /// Whether step 2b took the box's front surface for an occluder and skipped it.
    pub occluder_skipped: bool,
    /// Points after the passthrough filter.
    pub in_range: usize,
    /// Points after the radius outlier filter.
    pub after_radius: usize,
    /// DBSCAN clusters.
    pub clusters: usize,
    /// Points of the chosen cluster.
    pub cluster_points: usize,
    /// Points the colour step gave back to the cluster (counted in `cluster_points`).
    pub rescued: usize,
    /// Points of the stem the stem step joined to the cluster (counted in `cluster_points`).
    pub stem_joined: usize,
    /// Radius filter radius and DBSCAN eps used, metres.
    pub radius_m: f32,
    /// DBSCAN eps used, metres.
    pub eps_m: f32,
    /// The voxel filter's report (points handed to the pose stage: `points_out`).
    #[serde(skip)]
    pub voxel: Option<VoxelOutcome>,
    /// Time of each step.
    pub times: StepTimes,
}

/// Time of each step of one extraction, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StepTimes {
    /// Box pixels, nearest dense depth, passthrough and deprojection.
    pub passthrough_us: f64,
    /// Radius outlier filter.
    pub radius_us: f64,
    /// DBSCAN.
    pub dbscan_us: f64,
    /// Choice of the bud's cluster.
    pub choose_us: f64,
    /// Voxel filter and cap.
    pub voxel_us: f64,
}

impl StepTimes {
    /// All steps together.
    pub fn total_us(&self) -> f64 {
        self.passthrough_us + self.radius_us + self.dbscan_us + self.choose_us + self.voxel_us
    }
}

/// Microseconds since `t` on `clock`, and restarts it.
fn lap(clock: &Clock, t: &mut std::time::Duration) -> f64 {
    let now = clock.now();
    let us = now.saturating_sub(*t).as_secs_f64() * 1e6;
    *t = now;
    us
}

/// The chain, with every buffer it needs (reused across boxes and frames).
#[derive(Debug, Default, Clone)]
pub struct Extractor {
    camera: Option<Intrinsics>,
    rays: Vec<[f32; 2]>,
    depths: Vec<u16>,
    centre_depths: Vec<u16>,
    points: Vec<Point>,
    pixels: Vec<u32>,
    keep: Vec<bool>,
    kept: Vec<Point>,
    kept_pixels: Vec<u32>,
    labels: Vec<i32>,
    scores: Vec<ClusterScore>,
    moments: Vec<Moments>,
    ring: Vec<[f64; 3]>,
    cluster: Vec<Point>,
    cluster_pixels: Vec<u32>,
    mask: Vec<u8>,
    queue: Vec<u32>,
    /// Pixels the colour step appended to `cluster_pixels` in the last extraction.
    rescued: usize,
    radius: RadiusFilter,
    dbscan: Dbscan,
    voxel: VoxelFilter,
    /// What the step timings ([`StepTimes`]) are read on.
    clock: Clock,
}

/// First and second moments of a cluster's points, and its lowest point along up.
#[derive(Debug, Clone, Copy)]
struct Moments {
    n: usize,
    sum: Vector3<f64>,
    outer: Matrix3<f64>,
    low: f64,
}

impl Default for Moments {
    fn default() -> Self {
        Self {
            n: 0,
            sum: Vector3::zeros(),
            outer: Matrix3::zeros(),
            low: f64::INFINITY,
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct ClusterScore {
    n: usize,
    u: f64,
    v: f64,
    z: f64,
}

impl Extractor {
    /// An extractor with empty buffers, timing its steps on the host's monotonic clock.
    pub fn new() -> Self {
        Self::default()
    }

    /// An extractor that times its steps on `clock`.
    pub fn with_clock(clock: Clock) -> Self {
        Self {
            clock,
            ..Self::default()
        }
    }

    /// Pixel indices (row-major) of the chosen cluster's points, before the voxel filter,
    /// from the last successful [`Extractor::extract`].
    pub fn cluster_pixels(&self) -> &[u32] {
        &self.cluster_pixels
    }

    /// The chosen cluster's points before the voxel filter.
    pub fn cluster_points(&self) -> &[Point] {
        &self.cluster
    }

    /// The pixels of [`Extractor::cluster_pixels`] the colour step gave back (its tail).
    pub fn rescued_pixels(&self) -> &[u32] {
        &self.cluster_pixels[self.cluster_pixels.len() - self.rescued..]
    }

    /// Step 2b: an occluder across the box's edge (a leaf in front of the bud) can be the
    /// nearest dense surface of the box; the bud, which the detector centres, is the nearest
    /// dense surface of the box's central half. Returns the depth the passthrough is set
    /// from, and whether it is the central one (more than `gap` behind `near`).
    fn skip_occluder(
        &mut self,
        near: u16,
        params: &ExtractParams,
        window: u16,
        gap: u16,
    ) -> (u16, bool) {
        if params.occluder_gap_m <= 0.0 {
            return (near, false);
        }
        self.centre_depths.sort_unstable();
        match nearest_dense(
            &self.centre_depths,
            self.centre_depths.len(),
            params,
            window,
        ) {
            Some(c) if c > near.saturating_add(gap) => (c, true),
            _ => (near, false),
        }
    }

    /// Step 3: keeps in `kept` (and their pixels in `kept_pixels`) the deprojected points
    /// with at least `min_points` neighbours within `radius`; returns how many.
    fn radius_filter(&mut self, radius: f32, min_points: usize) -> usize {
        self.radius
            .mask(&self.points, f64::from(radius), min_points, &mut self.keep);
        self.kept.clear();
        self.kept_pixels.clear();
        for ((p, k), keep) in self.points.iter().zip(&self.pixels).zip(&self.keep) {
            if *keep {
                self.kept.push(*p);
                self.kept_pixels.push(*k);
            }
        }
        self.kept.len()
    }

    /// Step 5: the points (and pixels) of DBSCAN's cluster `label` into `cluster`.
    fn take_cluster(&mut self, label: i32) {
        for ((p, k), l) in self.kept.iter().zip(&self.kept_pixels).zip(&self.labels) {
            if *l == label {
                self.cluster.push(*p);
                self.cluster_pixels.push(*k);
            }
        }
    }

    /// Runs the chain on `bbox` (`[x1, y1, x2, y2]`, colour pixels) of `depth`, aligned to
    /// `camera`; the bud's cloud goes into `out` (cleared first). `params` must be valid.
    pub fn extract(
        &mut self,
        depth: DepthView<'_>,
        camera: &Intrinsics,
        bbox: [f32; 4],
        params: &ExtractParams,
        out: &mut Vec<Point>,
    ) -> Result<ExtractStats, NoCloud> {
        out.clear();
        self.cluster.clear();
        self.cluster_pixels.clear();
        self.rescued = 0;
        let (w, h) = (camera.width as usize, camera.height as usize);
        if depth.data.len() != w * h {
            return Err(NoCloud::FrameMismatch {
                got: depth.data.len(),
                expected: w * h,
            });
        }
        if let Some(rgb) = depth.rgb
            && rgb.len() != 3 * w * h
        {
            return Err(NoCloud::ColourMismatch {
                got: rgb.len(),
                expected: 3 * w * h,
            });
        }
        let mut stats = ExtractStats::default();
        let mut clock = self.clock.now();
        let rect = pixel_rect(bbox, params.box_margin, camera).ok_or(NoCloud::EmptyBox(bbox))?;
        stats.pixels_box = rect;
        let [u0, v0, u1, v1] = rect.map(|c| c as usize);
        stats.pixels = (u1 - u0) * (v1 - v0);

        // Absolute range and the nearest dense depth, on raw units.
        let to_raw = |m: f32| (m / depth.scale).round().clamp(0.0, f32::from(u16::MAX)) as u16;
        let (lo, hi) = (
            to_raw(params.min_depth_m).max(1),
            to_raw(params.max_depth_m),
        );
        stats.valid = (v0..v1)
            .map(|v| {
                depth.data[v * w + u0..v * w + u1]
                    .iter()
                    .filter(|&&d| d > 0)
                    .count()
            })
            .sum();
        let background = if params.background_tolerance_m > 0.0 {
            self.background_surface(depth, w, rect, params)
        } else {
            None
        };
        stats.background = background.is_some();
        let foreground = |u: usize, v: usize, d: u16| match &background {
            Some(b) => f64::from(d) * f64::from(depth.scale) < b.band(u, v).0,
            None => true,
        };
        // The box's central half, for the occluder skip (step 2b), in the same pass.
        let (du, dv) = ((u1 - u0) / 4, (v1 - v0) / 4);
        let central =
            |u: usize, v: usize| (u0 + du..u1 - du).contains(&u) && (v0 + dv..v1 - dv).contains(&v);
        self.depths.clear();
        self.centre_depths.clear();
        for v in v0..v1 {
            for u in u0..u1 {
                let d = depth.data[v * w + u];
                if d > 0 && foreground(u, v, d) {
                    self.depths.push(d);
                    if central(u, v) && (lo..=hi).contains(&d) {
                        self.centre_depths.push(d);
                    }
                }
            }
        }
        if stats.valid == 0 {
            return Err(NoCloud::NoDepth {
                pixels: stats.pixels,
            });
        }
        self.depths.retain(|&d| (lo..=hi).contains(&d));
        if self.depths.is_empty() {
            let in_range = (v0..v1)
                .flat_map(|v| &depth.data[v * w + u0..v * w + u1])
                .any(|d| (lo..=hi).contains(d));
            return Err(if in_range {
                NoCloud::AllBackground { valid: stats.valid }
            } else {
                NoCloud::OutOfRange { valid: stats.valid }
            });
        }
        self.depths.sort_unstable();
        let window = to_raw(params.dense_window_m);
        let near = nearest_dense(&self.depths, stats.valid, params, window)
            .expect("self.depths is not empty");
        // Step 2b.
        let near = self.skip_occluder(near, params, window, to_raw(params.occluder_gap_m));
        stats.occluder_skipped = near.1;
        let near = near.0;
        stats.near_depth_m = f32::from(near) * depth.scale;
        let keep_lo = to_raw(stats.near_depth_m - params.front_m).max(lo);
        let keep_hi = to_raw(stats.near_depth_m + params.behind_m).min(hi);

        // Deprojection of the pixels in range.
        if self.camera.as_ref() != Some(camera) {
            camera.ray_table(&mut self.rays);
            self.camera = Some(*camera);
        }
        self.points.clear();
        self.pixels.clear();
        for v in v0..v1 {
            for u in u0..u1 {
                let k = v * w + u;
                let d = depth.data[k];
                if d >= keep_lo && d <= keep_hi && foreground(u, v, d) {
                    let z = f32::from(d) * depth.scale;
                    let r = self.rays[k];
                    self.points.push([z * r[0], z * r[1], z]);
                    self.pixels.push(k as u32);
                }
            }
        }
        stats.in_range = self.points.len();
        stats.times.passthrough_us = lap(&self.clock, &mut clock);

        let scale = if params.scale_with_depth {
            stats.near_depth_m / REFERENCE_DEPTH_M
        } else {
            1.0
        };
        stats.radius_m = params.radius_m * scale;
        stats.eps_m = params.dbscan_eps_m * scale;
        stats.after_radius = self.radius_filter(stats.radius_m, params.radius_min_points);
        stats.times.radius_us = lap(&self.clock, &mut clock);
        stats.clusters = self.dbscan.run(
            &self.kept,
            f64::from(stats.eps_m),
            params.dbscan_min_points,
            &mut self.labels,
        );
        stats.times.dbscan_us = lap(&self.clock, &mut clock);
        let chosen = self.choose_cluster(stats.clusters, bbox, w);
        let Some(best) = chosen else {
            return Err(NoCloud::NoCluster {
                points: stats.after_radius,
            });
        };
        self.take_cluster(best);
        if params.stem_join
            && let Some(up) = depth.up.map(Vector3::from).filter(|u| u.norm() > 0.0)
        {
            stats.stem_joined = self.join_stem(
                best,
                stats.clusters,
                &up.normalize(),
                f64::from(stats.eps_m),
            );
        }
        if params.colour_rescue
            && let (Some(rgb), Some(bg)) = (depth.rgb, &background)
        {
            let range = keep_lo..=keep_hi;
            stats.rescued = self.colour_rescue(depth, rgb, camera, rect, bg, range, stats.eps_m);
            self.rescued = stats.rescued;
        }
        stats.cluster_points = self.cluster.len();
        stats.times.choose_us = lap(&self.clock, &mut clock);
        let voxel =
            self.voxel
                .filter_capped(&self.cluster, params.voxel_cell, params.max_points, out);
        stats.voxel = Some(voxel);
        stats.times.voxel_us = lap(&self.clock, &mut clock);
        if voxel.points_out < params.min_points.max(4) {
            return Err(NoCloud::TooFewPoints {
                points: voxel.points_out,
                min: params.min_points.max(4),
            });
        }
        Ok(stats)
    }

    /// Step 2a: a smooth surface (depth quadratic in the pixel coordinates) fitted robustly to
    /// the valid depth of the box's outer ring, when most of the ring lies on one: the
    /// foliage the shoot stands in front of. `None` when the ring is not mostly one surface.
    fn background_surface(
        &mut self,
        depth: DepthView<'_>,
        w: usize,
        rect: [u32; 4],
        params: &ExtractParams,
    ) -> Option<Background> {
        let [u0, v0, u1, v1] = rect.map(|c| c as usize);
        let band = ((u1 - u0).min(v1 - v0) as f64 * RING_SHARE).ceil().max(2.0) as usize;
        self.ring.clear();
        for v in v0..v1 {
            for u in u0..u1 {
                let inner = u >= u0 + band && u + band < u1 && v >= v0 + band && v + band < v1;
                let d = depth.data[v * w + u];
                if !inner && d > 0 {
                    self.ring
                        .push([u as f64, v as f64, f64::from(d) * f64::from(depth.scale)]);
                }
            }
        }
        if self.ring.len() < 30 {
            return None;
        }
        // A smooth surface needs few points: an even subsample keeps the fit cheap on big
        // boxes.
        if self.ring.len() > MAX_RING_POINTS {
            let stride = self.ring.len().div_ceil(MAX_RING_POINTS);
            let mut k = 0;
            self.ring.retain(|_| {
                k += 1;
                (k - 1) % stride == 0
            });
        }
        let mut zs: Vec<f64> = self.ring.iter().map(|p| p[2]).collect();
        let mid = zs.len() / 2;
        let median = *zs.select_nth_unstable_by(mid, f64::total_cmp).1;
        let tolerance = f64::from(params.background_tolerance_m)
            * (median / f64::from(REFERENCE_DEPTH_M)).powi(2).max(1.0);
        let frame = SurfaceFrame::of(rect);
        let surface = fit_surface(&self.ring, &frame, tolerance)?;
        let inliers = self
            .ring
            .iter()
            .filter(|p| (p[2] - surface.at(p[0] as usize, p[1] as usize)).abs() < tolerance)
            .count();
        (inliers * 2 >= self.ring.len()).then_some(Background { surface, tolerance })
    }

    /// Step 5a: the pixels the background step dropped (up to the surface itself) whose
    /// colour is likelier under the cluster's colour than under the background's, grown from
    /// the cluster through image neighbours (within [`RESCUE_REACH_PX`]) no farther than `eps`
    /// in depth. Returns how many joined the cluster.
    #[allow(clippy::too_many_arguments)]
    fn colour_rescue(
        &mut self,
        depth: DepthView<'_>,
        rgb: &[u8],
        camera: &Intrinsics,
        rect: [u32; 4],
        bg: &Background,
        range: std::ops::RangeInclusive<u16>,
        eps: f32,
    ) -> usize {
        let w = camera.width as usize;
        let colour = |k: usize| Vector3::new(rgb[3 * k], rgb[3 * k + 1], rgb[3 * k + 2]).cast();
        let scale = f64::from(depth.scale);
        let Some(fg_model) =
            ColourModel::fit(self.cluster_pixels.iter().map(|&k| colour(k as usize)))
        else {
            return 0;
        };
        let background_colours = self.ring.iter().filter_map(|p| {
            let (u, v) = (p[0] as usize, p[1] as usize);
            ((p[2] - bg.surface.at(u, v)).abs() < bg.tolerance).then(|| colour(v * w + u))
        });
        let Some(bg_model) = ColourModel::fit(background_colours) else {
            return 0;
        };
        // A bud that does not stand out from the foliage in colour gets nothing back: its
        // colour cannot tell its pixels from the foliage's.
        if fg_model.separation(&bg_model) < MIN_COLOUR_SEPARATION {
            return 0;
        }
        let [u0, v0, u1, v1] = rect.map(|c| c as usize);
        let rw = u1 - u0;
        // 0: not a candidate, 1: candidate, 2: in the cluster.
        self.mask.clear();
        self.mask.resize(rw * (v1 - v0), 0);
        for v in v0..v1 {
            for u in u0..u1 {
                let k = v * w + u;
                let d = depth.data[k];
                if !range.contains(&d) {
                    continue;
                }
                let z = f64::from(d) * scale;
                let (front, surface) = bg.band(u, v);
                if z < front || z >= surface {
                    continue;
                }
                let c = colour(k);
                if fg_model.log_likelihood(&c) > bg_model.log_likelihood(&c) {
                    self.mask[(v - v0) * rw + u - u0] = 1;
                }
            }
        }
        self.queue.clear();
        for &k in &self.cluster_pixels {
            let (u, v) = (k as usize % w, k as usize / w);
            self.mask[(v - v0) * rw + u - u0] = 2;
            self.queue.push(k);
        }
        let reach = eps / depth.scale;
        let before = self.cluster.len();
        let r = RESCUE_REACH_PX as isize;
        while let Some(k) = self.queue.pop() {
            let (u, v) = ((k as usize % w) as isize, (k as usize / w) as isize);
            let d = f32::from(depth.data[k as usize]);
            for dv in -r..=r {
                for du in -r..=r {
                    let (nu, nv) = (u + du, v + dv);
                    if nu < u0 as isize
                        || nv < v0 as isize
                        || nu >= u1 as isize
                        || nv >= v1 as isize
                    {
                        continue;
                    }
                    let m = (nv as usize - v0) * rw + nu as usize - u0;
                    let nk = nv as usize * w + nu as usize;
                    if self.mask[m] != 1 || (f32::from(depth.data[nk]) - d).abs() > reach {
                        continue;
                    }
                    self.mask[m] = 2;
                    self.queue.push(nk as u32);
                    let z = f32::from(depth.data[nk]) * depth.scale;
                    let ray = self.rays[nk];
                    self.cluster.push([z * ray[0], z * ray[1], z]);
                    self.cluster_pixels.push(nk as u32);
                }
            }
        }
        self.cluster.len() - before
    }

    /// Step 5b: the bud's stem when DBSCAN cut it off the bud. Looking down on a shoot, the
    /// bud and leaf hide the top of the stem, so what the camera sees of it is often a
    /// separate cluster a little more than eps below the bud. A cluster is taken for the
    /// stem when it is thin (its middle spread at most [`STEM_MAX_SPREAD_M`]) and long (its
    /// largest spread [`STEM_MIN_ELONGATION`] times that), upright (its axis within
    /// [`STEM_MAX_TILT_COS`] of up), reaches at least eps below the chosen cluster's lowest
    /// point and comes within [`STEM_MAX_GAP_EPS`] eps of the cluster. Of several, the
    /// nearest joins. Returns the points joined.
    fn join_stem(&mut self, best: i32, clusters: usize, up: &Vector3<f64>, eps: f64) -> usize {
        let height = |p: &Point| up.dot(&Vector3::from(*p).cast());
        let bottom = self
            .cluster
            .iter()
            .map(height)
            .fold(f64::INFINITY, f64::min);
        if clusters < 2 || !bottom.is_finite() {
            return 0;
        }
        self.moments.clear();
        self.moments.resize(clusters, Moments::default());
        for (p, &l) in self.kept.iter().zip(&self.labels) {
            if l == NOISE || l == best {
                continue;
            }
            let m = &mut self.moments[l as usize];
            let x = Vector3::from(*p).cast::<f64>();
            m.n += 1;
            m.sum += x;
            m.outer += x * x.transpose();
            m.low = m.low.min(up.dot(&x));
        }
        let mut joined: Option<(i32, f64)> = None;
        for (c, m) in self.moments.iter().enumerate() {
            if m.n < 3 || m.low > bottom - eps {
                continue;
            }
            let n = m.n as f64;
            let mean = m.sum / n;
            let cov = m.outer / n - mean * mean.transpose();
            let eig = nalgebra::SymmetricEigen::new(cov);
            let mut order = [0, 1, 2];
            order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
            let spread = order.map(|k| eig.eigenvalues[k].max(0.0).sqrt());
            let axis = eig.eigenvectors.column(order[0]);
            if spread[1] > STEM_MAX_SPREAD_M
                || spread[0] < STEM_MIN_ELONGATION * spread[1]
                || axis.dot(up).abs() < STEM_MAX_TILT_COS
            {
                continue;
            }
            let gap2 = self
                .kept
                .iter()
                .zip(&self.labels)
                .filter(|&(_, &l)| l == c as i32)
                .flat_map(|(p, _)| self.cluster.iter().map(move |q| f64::from(dist2(p, q))))
                .fold(f64::INFINITY, f64::min);
            let gap = gap2.sqrt();
            if gap <= STEM_MAX_GAP_EPS * eps && joined.is_none_or(|(_, g)| gap < g) {
                joined = Some((c as i32, gap));
            }
        }
        let Some((stem, _)) = joined else { return 0 };
        let before = self.cluster.len();
        for ((p, k), &l) in self.kept.iter().zip(&self.kept_pixels).zip(&self.labels) {
            if l == stem {
                self.cluster.push(*p);
                self.cluster_pixels.push(*k);
            }
        }
        self.cluster.len() - before
    }

    /// The rule of step 5: size times centrality; ties to the nearer cluster.
    fn choose_cluster(&mut self, clusters: usize, bbox: [f32; 4], width: usize) -> Option<i32> {
        if clusters == 0 {
            return None;
        }
        self.scores.clear();
        self.scores.resize(clusters, ClusterScore::default());
        for ((p, k), l) in self.kept.iter().zip(&self.kept_pixels).zip(&self.labels) {
            if *l == NOISE {
                continue;
            }
            let s = &mut self.scores[*l as usize];
            s.n += 1;
            s.u += (*k as usize % width) as f64;
            s.v += (*k as usize / width) as f64;
            s.z += f64::from(p[2]);
        }
        let centre = [
            f64::from(bbox[0] + bbox[2]) / 2.0,
            f64::from(bbox[1] + bbox[3]) / 2.0,
        ];
        let half = [
            (f64::from(bbox[2] - bbox[0]) / 2.0).max(1.0),
            (f64::from(bbox[3] - bbox[1]) / 2.0).max(1.0),
        ];
        let score = |s: &ClusterScore| {
            let n = s.n as f64;
            let du = (s.u / n + 0.5 - centre[0]) / half[0];
            let dv = (s.v / n + 0.5 - centre[1]) / half[1];
            (n * (1.0 - (du * du + dv * dv)).max(0.05), -s.z / n)
        };
        (0..clusters)
            .filter(|&c| self.scores[c].n > 0)
            .max_by(|&a, &b| {
                let (sa, sb) = (score(&self.scores[a]), score(&self.scores[b]));
                sa.0.total_cmp(&sb.0)
                    .then(sa.1.total_cmp(&sb.1))
                    .then(b.cmp(&a))
            })
            .map(|c| c as i32)
    }
}

/// The nearest dense depth of sorted raw depths (see the module's step 2): `valid` is the
/// count `dense_fraction` is a share of, `window` the dense window in raw units. `None` for
/// no depths.
fn nearest_dense(sorted: &[u16], valid: usize, params: &ExtractParams, window: u16) -> Option<u16> {
    let first = *sorted.first()?;
    let need = ((params.dense_fraction * valid as f32).ceil() as usize)
        .max(params.dense_min_pixels)
        .clamp(1, sorted.len());
    Some(
        sorted
            .windows(need)
            .find(|w| w[need - 1] - w[0] <= window)
            .map_or(first, |w| w[0]),
    )
}

/// Largest middle spread (standard deviation across the axis) of a cluster taken for the
/// stem in step 5b, metres: a stem is 2-3 mm thick.
const STEM_MAX_SPREAD_M: f64 = 0.0015;
/// Least ratio of a stem cluster's spread along its axis to its middle spread.
const STEM_MIN_ELONGATION: f64 = 2.5;
/// Least |cos| between a stem cluster's axis and up (35 degrees).
const STEM_MAX_TILT_COS: f64 = 0.82;
/// Farthest a stem cluster may lie from the chosen cluster, in eps.
const STEM_MAX_GAP_EPS: f64 = 3.0;

/// How far in the image (pixels) the colour step grows the cluster from one pixel: far
/// enough to bridge a stem's dropouts.
const RESCUE_REACH_PX: usize = 2;

/// Least [`ColourModel::separation`] of the cluster's and the background's colours for the
/// colour step to run. On rendered canopy frames the median is 2.9 and 1 % of the boxes
/// fall below 1.1; 1.5 costs nothing there, 2.0 half a point.
const MIN_COLOUR_SEPARATION: f64 = 1.5;

/// A Gaussian over RGB (0-255) for the colour step: one for the bud's cluster, one for the
/// background ring.
#[derive(Debug, Clone, Copy)]
struct ColourModel {
    mean: Vector3<f64>,
    cov: Matrix3<f64>,
    inverse: Matrix3<f64>,
    log_det: f64,
}

impl ColourModel {
    /// Fewest samples a model is fitted from.
    const MIN_SAMPLES: usize = 20;
    /// Variance added to each channel (3 grey levels squared): sensor noise, and a floor
    /// that keeps a flat-coloured set's covariance invertible.
    const FLOOR: f64 = 9.0;

    fn fit(samples: impl Iterator<Item = Vector3<f64>> + Clone) -> Option<Self> {
        let n = samples.clone().count();
        if n < Self::MIN_SAMPLES {
            return None;
        }
        let mean = samples.clone().sum::<Vector3<f64>>() / n as f64;
        let cov = samples
            .map(|c| (c - mean) * (c - mean).transpose())
            .sum::<Matrix3<f64>>()
            / n as f64
            + Matrix3::identity() * Self::FLOOR;
        let inverse = cov.try_inverse()?;
        Some(Self {
            mean,
            cov,
            inverse,
            log_det: cov.determinant().ln(),
        })
    }

    /// How far apart two colour models are: the distance between their means in units of
    /// their pooled spread (Mahalanobis, 0 for the same colour).
    fn separation(&self, other: &Self) -> f64 {
        let d = self.mean - other.mean;
        ((self.cov + other.cov) * 0.5)
            .try_inverse()
            .map_or(0.0, |inv| d.dot(&(inv * d)).sqrt())
    }

    fn log_likelihood(&self, c: &Vector3<f64>) -> f64 {
        let d = c - self.mean;
        -0.5 * (d.dot(&(self.inverse * d)) + self.log_det)
    }
}

/// Share of the box's smaller side that makes its outer ring.
const RING_SHARE: f64 = 0.12;
/// Most ring points the background fit uses.
const MAX_RING_POINTS: usize = 800;

/// The background found in a box.
struct Background {
    surface: Surface,
    tolerance: f64,
}

impl Background {
    /// Tolerances in front of the surface within which a pixel counts as background.
    const FRONT_TOLERANCES: f64 = 1.5;

    /// At pixel (u, v), metres: the depth nearer than which a pixel is foreground, and the
    /// surface's depth. The background step drops what lies between them, and behind.
    fn band(&self, u: usize, v: usize) -> (f64, f64) {
        let s = self.surface.at(u, v);
        (s - Self::FRONT_TOLERANCES * self.tolerance, s)
    }
}

/// Pixel coordinates normalised to the box (centre 0, half-size 1), for a well-conditioned fit.
#[derive(Debug, Clone, Copy)]
struct SurfaceFrame {
    cu: f64,
    cv: f64,
    su: f64,
    sv: f64,
}

impl SurfaceFrame {
    fn of(rect: [u32; 4]) -> Self {
        let [u0, v0, u1, v1] = rect.map(f64::from);
        Self {
            cu: (u0 + u1) / 2.0,
            cv: (v0 + v1) / 2.0,
            su: ((u1 - u0) / 2.0).max(1.0),
            sv: ((v1 - v0) / 2.0).max(1.0),
        }
    }

    fn terms(&self, u: f64, v: f64) -> [f64; 6] {
        let (x, y) = ((u - self.cu) / self.su, (v - self.cv) / self.sv);
        [1.0, x, y, x * x, x * y, y * y]
    }
}

/// Depth over the pixel grid: z = c . [1, x, y, x^2, xy, y^2].
#[derive(Debug, Clone, Copy)]
struct Surface {
    frame: SurfaceFrame,
    c: [f64; 6],
}

impl Surface {
    fn at(&self, u: usize, v: usize) -> f64 {
        let t = self.frame.terms(u as f64, v as f64);
        t.iter().zip(&self.c).map(|(a, b)| a * b).sum()
    }
}

/// RANSAC over planes through three ring points (a fixed, evenly spread set of triples, so
/// the result is deterministic), then least squares of the quadratic on the inliers, twice.
fn fit_surface(ring: &[[f64; 3]], frame: &SurfaceFrame, tolerance: f64) -> Option<Surface> {
    let n = ring.len();
    let mut best: Option<(usize, [f64; 6])> = None;
    for i in 0..64usize {
        let idx = [
            (i * 7919) % n,
            (i * 104_729 + n / 3) % n,
            (i * 1_299_709 + 2 * n / 3) % n,
        ];
        let p = idx.map(|k| {
            let t = frame.terms(ring[k][0], ring[k][1]);
            nalgebra::Vector3::new(t[1], t[2], ring[k][2])
        });
        let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
        if normal.z.abs() < 1e-12 {
            continue;
        }
        // z = a + b x + c y through the three points.
        let (b, c) = (-normal.x / normal.z, -normal.y / normal.z);
        let a = p[0].z - b * p[0].x - c * p[0].y;
        let coeffs = [a, b, c, 0.0, 0.0, 0.0];
        let plane = Surface {
            frame: *frame,
            c: coeffs,
        };
        let count = ring
            .iter()
            .filter(|q| (q[2] - plane.at(q[0] as usize, q[1] as usize)).abs() < tolerance)
            .count();
        if best.is_none_or(|(m, _)| count > m) {
            best = Some((count, coeffs));
        }
    }
    let mut surface = Surface {
        frame: *frame,
        c: best?.1,
    };
    for _ in 0..2 {
        let mut ata = nalgebra::Matrix6::<f64>::zeros();
        let mut atb = nalgebra::Vector6::<f64>::zeros();
        let mut used = 0;
        for q in ring {
            if (q[2] - surface.at(q[0] as usize, q[1] as usize)).abs() < tolerance {
                let t = nalgebra::Vector6::from_row_slice(&frame.terms(q[0], q[1]));
                ata += t * t.transpose();
                atb += t * q[2];
                used += 1;
            }
        }
        if used < 12 {
            break;
        }
        match ata.cholesky() {
            Some(ch) => {
                let c = ch.solve(&atb);
                surface.c = [c[0], c[1], c[2], c[3], c[4], c[5]];
            }
            None => break,
        }
    }
    Some(surface)
}

/// The box grown by `margin` and clipped to the image, as whole pixels `[u0, v0, u1, v1)`
/// (a pixel is in when its centre is); `None` when nothing is left.
fn pixel_rect(bbox: [f32; 4], margin: f32, camera: &Intrinsics) -> Option<[u32; 4]> {
    if !bbox.iter().all(|c| c.is_finite()) {
        return None;
    }
    let (mx, my) = ((bbox[2] - bbox[0]) * margin, (bbox[3] - bbox[1]) * margin);
    let clip = |a: f32, max: u32| (a - 0.5).ceil().clamp(0.0, max as f32) as u32;
    let r = [
        clip(bbox[0] - mx, camera.width),
        clip(bbox[1] - my, camera.height),
        clip(bbox[2] + mx, camera.width),
        clip(bbox[3] + my, camera.height),
    ];
    (r[2] > r[0] && r[3] > r[1]).then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A depth frame in millimetres, without colour or up.
    fn mm_view(data: &[u16]) -> DepthView<'_> {
        DepthView {
            data,
            scale: 0.001,
            rgb: None,
            up: None,
        }
    }

    fn camera() -> Intrinsics {
        Intrinsics::pinhole(64, 48, 60.0, 60.0, 31.5, 23.5)
    }

    /// Width of the wall scene.
    const WALL_W: usize = 96;
    /// The box of the wall scene's tests.
    const WALL_BOX: [f32; 4] = [24.0, 8.0, 72.0, 70.0];

    /// The wall's depth in column `u`, mm: a tilted wall (the foliage).
    fn wall_mm(u: usize) -> f64 {
        330.0 + 0.3 * u as f64
    }

    fn on_plate(u: usize, v: usize) -> bool {
        (36..60).contains(&u) && (20..44).contains(&v)
    }

    fn on_stem(u: usize, v: usize) -> bool {
        (46..50).contains(&u) && (44..64).contains(&v)
    }

    /// 96 x 72 pixels of depth (mm): the wall, a plate 25 mm in front of it (the bud) and a
    /// stem running from the plate's lower edge back into the wall.
    fn wall_scene() -> (Intrinsics, Vec<u16>) {
        let cam = Intrinsics::pinhole(WALL_W as u32, 72, 600.0, 600.0, 47.5, 35.5);
        let depth = (0..WALL_W * 72)
            .map(|k| {
                let (u, v) = (k % WALL_W, k / WALL_W);
                let proud = if on_plate(u, v) {
                    25.0
                } else if on_stem(u, v) {
                    25.0 * (1.0 - (v - 44) as f64 / 20.0)
                } else {
                    0.0
                };
                (wall_mm(u) - proud).round() as u16
            })
            .collect();
        (cam, depth)
    }

    fn wall_params() -> ExtractParams {
        ExtractParams {
            box_margin: 0.0,
            min_points: 10,
            ..ExtractParams::default()
        }
    }

    #[test]
    fn boxes_at_the_border_are_clipped_and_empty_ones_refused() {
        let cam = camera();
        assert_eq!(
            pixel_rect([-10.0, -5.0, 8.0, 4.0], 0.0, &cam),
            Some([0, 0, 8, 4])
        );
        assert_eq!(
            pixel_rect([60.0, 40.0, 90.0, 90.0], 0.0, &cam),
            Some([60, 40, 64, 48])
        );
        assert_eq!(pixel_rect([70.0, 10.0, 90.0, 20.0], 0.0, &cam), None);
        assert_eq!(pixel_rect([10.0, 10.0, 10.0, 20.0], 0.0, &cam), None);
        assert_eq!(pixel_rect([f32::NAN, 10.0, 20.0, 20.0], 0.0, &cam), None);
        assert_eq!(
            pixel_rect([10.0, 10.0, 20.0, 20.0], 0.5, &cam),
            Some([5, 5, 25, 25])
        );
    }

    #[test]
    fn holes_and_missing_depth_give_a_no_cloud_result() {
        let cam = camera();
        let params = ExtractParams {
            box_margin: 0.0,
            ..ExtractParams::default()
        };
        let mut ex = Extractor::new();
        let mut out = vec![[1.0; 3]];
        let zeros = vec![0u16; 64 * 48];
        let view = mm_view(&zeros);
        assert_eq!(
            ex.extract(view, &cam, [10.0, 10.0, 20.0, 20.0], &params, &mut out),
            Err(NoCloud::NoDepth { pixels: 100 })
        );
        assert!(out.is_empty());
        let far = vec![5000u16; 64 * 48];
        let view = mm_view(&far);
        assert!(matches!(
            ex.extract(view, &cam, [10.0, 10.0, 20.0, 20.0], &params, &mut out),
            Err(NoCloud::OutOfRange { valid: 100 })
        ));
        let short = vec![300u16; 10];
        let view = mm_view(&short);
        assert!(matches!(
            ex.extract(view, &cam, [10.0, 10.0, 20.0, 20.0], &params, &mut out),
            Err(NoCloud::FrameMismatch { .. })
        ));
    }

    #[test]
    fn the_stem_base_by_the_foliage_comes_back_by_its_colour_and_foliage_does_not() {
        // The wall scene, the wall dark green, plate and stem pale, and beside the stem's
        // base a patch of foliage 2 mm proud of the wall: the stem's last millimetres lie
        // in the band the background step drops, and so does the patch.
        let (cam, mut depth) = wall_scene();
        let w = WALL_W;
        let patch = |u: usize, v: usize| (40..46).contains(&u) && (56..66).contains(&v);
        let mut rgb: Vec<u8> = (0..depth.len())
            .flat_map(|k| {
                let t = (k * 7919 % 11) as u8;
                [40 + t, 90 + t, 25 + t / 2]
            })
            .collect();
        for (k, d) in depth.iter_mut().enumerate() {
            let (u, v) = (k % w, k / w);
            let c = &mut rgb[3 * k..3 * k + 3];
            if on_plate(u, v) {
                c.copy_from_slice(&[160 + (k % 5) as u8, 180, 90]);
            } else if on_stem(u, v) {
                c.copy_from_slice(&[150 + (k % 7) as u8, 170, 80]);
            } else if patch(u, v) {
                *d = (wall_mm(u) - 2.0).round() as u16;
            }
        }
        let params = wall_params();
        let mut ex = Extractor::new();
        let mut out = Vec::new();
        let bbox = WALL_BOX;
        let with = |rgb| DepthView {
            rgb,
            ..mm_view(&depth)
        };
        let stem_kept = |ex: &Extractor| {
            ex.cluster_pixels()
                .iter()
                .filter(|&&k| on_stem(k as usize % w, k as usize / w))
                .count()
        };
        let stats = ex
            .extract(with(None), &cam, bbox, &params, &mut out)
            .unwrap();
        let depth_only = stem_kept(&ex);
        assert!(depth_only < 80, "the background step drops the stem's base");
        assert_eq!(stats.rescued, 0);

        let stats = ex
            .extract(with(Some(&rgb)), &cam, bbox, &params, &mut out)
            .unwrap();
        assert_eq!(stem_kept(&ex), 80, "every stem pixel");
        assert_eq!(stats.rescued, 80 - depth_only);
        assert_eq!(ex.rescued_pixels().len(), stats.rescued);
        for &k in ex.rescued_pixels() {
            let (u, v) = (k as usize % w, k as usize / w);
            assert!(
                on_stem(u, v) && v >= 56,
                "({u}, {v}) is not the stem's base"
            );
        }
        for &k in ex.cluster_pixels() {
            let (u, v) = (k as usize % w, k as usize / w);
            assert!(
                on_plate(u, v) || on_stem(u, v),
                "foliage pixel ({u}, {v}) joined"
            );
        }
        assert_eq!(out.len(), stats.voxel.unwrap().points_out);

        let off = ExtractParams {
            colour_rescue: false,
            ..params
        };
        ex.extract(with(Some(&rgb)), &cam, bbox, &off, &mut out)
            .unwrap();
        assert_eq!(stem_kept(&ex), depth_only, "the step can be turned off");

        // A bud barely lighter than the foliage (3 grey levels, within the foliage's own
        // spread) gets nothing back by its colour.
        let faint: Vec<u8> = (0..depth.len())
            .flat_map(|k| {
                let t = (k * 7919 % 11) as u8;
                let lift = if on_plate(k % w, k / w) || on_stem(k % w, k / w) {
                    3
                } else {
                    0
                };
                [40 + t + lift, 90 + t + lift, 25 + t / 2 + lift]
            })
            .collect();
        let stats = ex
            .extract(with(Some(&faint)), &cam, bbox, &params, &mut out)
            .unwrap();
        assert_eq!((stats.rescued, stem_kept(&ex)), (0, depth_only));

        let short = &rgb[..rgb.len() - 3];
        assert!(matches!(
            ex.extract(with(Some(short)), &cam, bbox, &params, &mut out),
            Err(NoCloud::ColourMismatch { .. })
        ));
    }

    #[test]
    fn a_shoot_joined_to_the_foliage_behind_it_is_cut_off_the_foliage() {
        // The wall scene: one DBSCAN cluster without the background step, the plate and the
        // free part of the stem with it.
        let (cam, depth) = wall_scene();
        let view = mm_view(&depth);
        let params = wall_params();
        let mut ex = Extractor::new();
        let mut out = Vec::new();
        let bbox = WALL_BOX;
        let stats = ex.extract(view, &cam, bbox, &params, &mut out).unwrap();
        assert!(stats.background);
        let on_wall = |k: u32| {
            let (u, v) = (k as usize % WALL_W, k as usize / WALL_W);
            !(on_plate(u, v) || on_stem(u, v))
        };
        assert_eq!(
            ex.cluster_pixels().iter().filter(|&&k| on_wall(k)).count(),
            0
        );
        assert!(
            stats.cluster_points >= 24 * 24,
            "the plate is kept: {}",
            stats.cluster_points
        );
        let off = ExtractParams {
            background_tolerance_m: 0.0,
            ..params
        };
        let stats = ex.extract(view, &cam, bbox, &off, &mut out).unwrap();
        assert!(!stats.background);
        assert!(
            ex.cluster_pixels().iter().any(|&k| on_wall(k)),
            "without the step the wall joins"
        );
    }

    #[test]
    fn a_plate_in_front_of_a_wall_is_cut_out_with_its_holes_skipped() {
        // A 20 x 20 pixel plate at 0.30 m (with a hole) in front of a wall at 0.45 m, seen
        // by a long lens (0.5 mm between pixels).
        let cam = Intrinsics::pinhole(64, 48, 600.0, 600.0, 31.5, 23.5);
        let mut depth = vec![450u16; 64 * 48];
        for v in 14..34 {
            for u in 22..42 {
                depth[v * 64 + u] = if (v, u) == (20, 30) { 0 } else { 300 };
            }
        }
        let params = ExtractParams {
            min_points: 10,
            box_margin: 0.0,
            ..ExtractParams::default()
        };
        let mut ex = Extractor::new();
        let mut out = Vec::new();
        let view = mm_view(&depth);
        let stats = ex
            .extract(view, &cam, [18.0, 10.0, 46.0, 38.0], &params, &mut out)
            .unwrap();
        assert_eq!(stats.valid, 28 * 28 - 1);
        assert!((stats.near_depth_m - 0.3).abs() < 1e-6);
        assert_eq!(
            stats.in_range, 399,
            "the plate without its hole, none of the wall"
        );
        assert_eq!(stats.cluster_points, 399);
        assert!(out.iter().all(|p| (p[2] - 0.3).abs() < 1e-6));
        assert!(!ex.cluster_pixels().contains(&(20 * 64 + 30)));
    }

    /// 96 x 72 pixels (0.5 mm apart at 0.30 m) of a wall at 0.45 m, a 24 x 24 pixel plate at
    /// 0.30 m (the bud) and, 14 pixels (7 mm) below it in the image, a stem 3 pixels wide and
    /// 20 long at the same depth: a cluster of its own, eps being 5 mm there.
    fn split_stem_scene() -> (Intrinsics, Vec<u16>, impl Fn(u32) -> bool) {
        let cam = Intrinsics::pinhole(96, 72, 600.0, 600.0, 47.5, 35.5);
        let stem = |k: u32| {
            let (u, v) = (k as usize % 96, k as usize / 96);
            (47..50).contains(&u) && (38..58).contains(&v)
        };
        let depth = (0..96 * 72u32)
            .map(|k| {
                let (u, v) = (k as usize % 96, k as usize / 96);
                if (36..60).contains(&u) && (0..24).contains(&v) || stem(k) {
                    300
                } else {
                    450
                }
            })
            .collect();
        (cam, depth, stem)
    }

    #[test]
    fn a_stem_split_off_below_the_bud_joins_it_only_when_upright_and_below() {
        let (cam, depth, on_stem) = split_stem_scene();
        let params = wall_params();
        let bbox = [30.0, 0.0, 66.0, 62.0];
        let mut ex = Extractor::new();
        let mut out = Vec::new();
        let mut run = |up: Option<[f64; 3]>, params: &ExtractParams| {
            let view = DepthView {
                up,
                ..mm_view(&depth)
            };
            let stats = ex.extract(view, &cam, bbox, params, &mut out).unwrap();
            let stem = ex.cluster_pixels().iter().filter(|&&k| on_stem(k)).count();
            (stats, stem)
        };
        // Image up is -y in the camera frame.
        let (stats, stem) = run(Some([0.0, -1.0, 0.0]), &params);
        assert_eq!(stats.clusters, 2, "the stem is a cluster of its own");
        assert_eq!((stats.stem_joined, stem), (60, 60), "the whole stem joins");
        assert_eq!(stats.cluster_points, 24 * 24 + 60);
        // Without an up, with up sideways (the stem lies flat) or with up reversed (the
        // "stem" stands above the bud), nothing joins.
        for up in [None, Some([1.0, 0.0, 0.0]), Some([0.0, 1.0, 0.0])] {
            let (stats, stem) = run(up, &params);
            assert_eq!((stats.stem_joined, stem), (0, 0), "up {up:?}");
            assert_eq!(stats.cluster_points, 24 * 24);
        }
        let off = ExtractParams {
            stem_join: false,
            ..params
        };
        assert_eq!(
            run(Some([0.0, -1.0, 0.0]), &off).1,
            0,
            "the step can be turned off"
        );
    }

    #[test]
    fn an_occluder_across_the_box_edge_is_skipped_for_the_bud_at_its_centre() {
        // A wall at 0.45 m, the bud (a 20 x 20 pixel plate at 0.30 m) at the box's centre and a
        // leaf at 0.24 m across the box's left edge, 6 cm in front of the bud: by the nearest
        // dense depth alone the range would hold the leaf and drop the bud.
        let cam = Intrinsics::pinhole(64, 48, 600.0, 600.0, 31.5, 23.5);
        let on_plate = |u: usize, v: usize| (22..42).contains(&u) && (14..34).contains(&v);
        let on_leaf = |u: usize, v: usize| (10..20).contains(&u) && (8..40).contains(&v);
        let depth: Vec<u16> = (0..64 * 48)
            .map(|k| match (k % 64, k / 64) {
                (u, v) if on_leaf(u, v) => 240,
                (u, v) if on_plate(u, v) => 300,
                _ => 450,
            })
            .collect();
        let view = mm_view(&depth);
        let params = wall_params();
        let bbox = [12.0, 10.0, 52.0, 38.0];
        let mut ex = Extractor::new();
        let mut out = Vec::new();
        let stats = ex.extract(view, &cam, bbox, &params, &mut out).unwrap();
        assert!(stats.occluder_skipped);
        assert!((stats.near_depth_m - 0.30).abs() < 1e-6);
        assert_eq!(stats.cluster_points, 400, "the plate, none of the leaf");
        assert!(out.iter().all(|p| (p[2] - 0.3).abs() < 1e-6));
        let off = ExtractParams {
            occluder_gap_m: 0.0,
            ..params
        };
        let stats = ex.extract(view, &cam, bbox, &off, &mut out).unwrap();
        assert!(!stats.occluder_skipped);
        assert!(
            (stats.near_depth_m - 0.24).abs() < 1e-6,
            "the leaf sets the range"
        );
        assert!(out.iter().all(|p| (p[2] - 0.24).abs() < 1e-6));
    }
}
