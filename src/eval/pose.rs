//! The pose stage scored on clouds with known vertices (`teabud eval-pose`): the `gt.json`
//! of a directory of clouds, per-cloud trials and their summary.

use serde::{Deserialize, Serialize};

use crate::cloud::Point;
use crate::pose::{Deviation, Pose};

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
