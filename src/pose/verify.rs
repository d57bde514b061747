//! Is the detection a shoot? The geometric evidence of a bud's cloud and its fitted graph,
//! a pose confidence combining it with the detector's score, and the decision whether the
//! pose is a picking target.
//!
//! A detector trained on images learns what a bud looks like, and in a field it has not seen
//! it also fires on mature leaves, on patches of canopy and on the ground. Their clouds are
//! not shaped like a BL1 shoot (a stem, a bud 15-30 mm long and a young leaf 25-45 mm long,
//! meeting at the bifurcation): they are larger in metres than their box could hold for a
//! shoot, or a wide surface that the thin graph of a shoot leaves far from most of its points.
//! Each measure is physical, in millimetres, so it holds for any detector, renderer or field.
//!
//! Pure: the cloud, the graph and the detection in, the [`Verdict`] out.

use serde::Serialize;

use super::loss::Edge;
use crate::cloud::Point;
use crate::params::{ParamErrors, Positive, Section};

crate::section! {
    /// Which fitted poses are picking targets. A detection whose cloud is not shaped like a
    /// BL1 shoot (a mature leaf, a patch of canopy, the ground) keeps no pose: its record
    /// says `rejected` and why (docs/output.md).
    pub struct VerifyParams("verify"): Copy {
        /// Check the detections at all; false: every pose is a target, its confidence the
        /// detector's score.
        pub enabled: bool = true;
        /// Largest side of the box at the cloud's mean depth, mm: a BL1 shoot spans at most
        /// about 70 mm (stem, then the longer of bud and leaf); larger is a mature leaf or a
        /// patch of canopy.
        pub max_box_mm: f64 = 80.0, in Positive;
        /// Smallest longer side of the box at the cloud's mean depth, mm (below max_box_mm):
        /// a bud alone is 15 mm long.
        pub min_box_mm: f64 = 8.0, in Positive;
        /// Longest extent of the cloud along its main axis, mm.
        pub max_extent_mm: f64 = 80.0, in Positive;
        /// Median distance of the cloud's points from the fitted graph's edges, mm: a shoot's
        /// points lie on its thin stem and bud and on a leaf 10-20 mm wide; a mature leaf's
        /// or a canopy patch's spread far wider. The median, so that a piece of a neighbour
        /// in the cut does not count against a shoot.
        pub max_residual_mm: f64 = 7.0, in Positive;
        /// Fewest points of the cloud handed to the search.
        pub min_points: usize = 20;
        /// The pose confidence (the detector's score times the geometry's plausibility)
        /// below which a pose is rejected too; 0: only the checks above.
        pub min_confidence: f64 = 0.0, in 0.0..=1.0;
    }
}

impl VerifyParams {
    /// Checks every threshold; the error names each bad one, in declaration order.
    pub fn validate(&self) -> Result<(), ParamErrors> {
        let mut bad = ParamErrors::default();
        self.check_ranges(&mut bad);
        if self.min_box_mm >= self.max_box_mm {
            bad.push(
                "verify",
                "min_box_mm",
                format!("{} (must be below max_box_mm)", self.min_box_mm),
            );
        }
        bad.into_result()
    }
}

/// The geometric evidence of one detection, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Evidence {
    /// The box's longer side at the cloud's mean depth.
    pub box_mm: f64,
    /// The cloud's extent along its main axis.
    pub extent_mm: f64,
    /// The cloud's extent along its second axis (across the main one).
    pub width_mm: f64,
    /// Median distance of the cloud's points from the graph's edges.
    pub residual_mm: f64,
    /// Points of the cloud.
    pub points: usize,
}

impl Evidence {
    /// The evidence of `cloud` (camera frame, metres) with its fitted `vertices` (v0 first,
    /// then the ends of the edges from it), cut from `bbox` (pixels) of a camera with focal
    /// lengths `focal` (pixels); `scratch` is a buffer reused across calls. None for an empty
    /// cloud or fewer than two vertices.
    pub fn measure(
        cloud: &[Point],
        vertices: &[Point],
        bbox: [f32; 4],
        focal: [f32; 2],
        scratch: &mut Vec<f32>,
    ) -> Option<Self> {
        if cloud.is_empty() || vertices.len() < 2 {
            return None;
        }
        let n = cloud.len() as f64;
        let mut mean = [0.0f64; 3];
        for p in cloud {
            for (m, &c) in mean.iter_mut().zip(p) {
                *m += f64::from(c) / n;
            }
        }
        let mut cov = nalgebra::Matrix3::<f64>::zeros();
        for p in cloud {
            let d = nalgebra::Vector3::new(
                f64::from(p[0]) - mean[0],
                f64::from(p[1]) - mean[1],
                f64::from(p[2]) - mean[2],
            );
            cov += d * d.transpose() / n;
        }
        let eig = nalgebra::SymmetricEigen::new(cov);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let axes = order.map(|i| eig.eigenvectors.column(i).into_owned());
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in cloud {
            let q = nalgebra::Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            for k in 0..2 {
                let t = axes[k].dot(&q);
                lo[k] = lo[k].min(t);
                hi[k] = hi[k].max(t);
            }
        }
        let mut edges = heapless::Vec::<Edge, { super::MAX_VERTICES }>::new();
        for v in &vertices[1..] {
            let _ = edges.push(Edge::new(&vertices[0], v));
        }
        scratch.clear();
        scratch.extend(cloud.iter().map(|p| {
            edges
                .iter()
                .map(|e| e.dist2_segment(p))
                .fold(f32::INFINITY, f32::min)
        }));
        let mid = scratch.len() / 2;
        let (_, median2, _) = scratch.select_nth_unstable_by(mid, f32::total_cmp);
        let median = f64::from(median2.sqrt());
        let z = mean[2].max(1e-3);
        let box_px = [
            f64::from((bbox[2] - bbox[0]).max(0.0)) / f64::from(focal[0].max(1e-6)),
            f64::from((bbox[3] - bbox[1]).max(0.0)) / f64::from(focal[1].max(1e-6)),
        ];
        Some(Self {
            box_mm: box_px[0].max(box_px[1]) * z * 1e3,
            extent_mm: (hi[0] - lo[0]) * 1e3,
            width_mm: (hi[1] - lo[1]) * 1e3,
            residual_mm: median * 1e3,
            points: cloud.len(),
        })
    }
}

/// Why a detection is not a target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    /// The box is larger at its depth than a shoot.
    BoxTooLarge,
    /// The box is smaller at its depth than a bud.
    BoxTooSmall,
    /// The cloud is longer than a shoot.
    CloudTooLong,
    /// The graph of a shoot leaves the cloud's points far away: a surface, not a shoot.
    NotShootShaped,
    /// Too few points to tell.
    TooFewPoints,
    /// The combined confidence is below the threshold.
    LowConfidence,
}

impl Rejection {
    /// The reason's name, as in the record (`box_too_large`, ..).
    pub fn code(&self) -> &'static str {
        match self {
            Self::BoxTooLarge => "box_too_large",
            Self::BoxTooSmall => "box_too_small",
            Self::CloudTooLong => "cloud_too_long",
            Self::NotShootShaped => "not_shoot_shaped",
            Self::TooFewPoints => "too_few_points",
            Self::LowConfidence => "low_confidence",
        }
    }

    /// The reason as the record writes it, with the measured value and its limit.
    pub fn describe(&self, e: &Evidence, p: &VerifyParams, confidence: f64) -> String {
        match self {
            Self::BoxTooLarge => format!(
                "box {:.0} mm at its depth, larger than a shoot (max_box_mm {})",
                e.box_mm, p.max_box_mm
            ),
            Self::BoxTooSmall => format!(
                "box {:.1} mm at its depth, smaller than a bud (min_box_mm {})",
                e.box_mm, p.min_box_mm
            ),
            Self::CloudTooLong => format!(
                "cloud {:.0} mm long, longer than a shoot (max_extent_mm {})",
                e.extent_mm, p.max_extent_mm
            ),
            Self::NotShootShaped => format!(
                "points {:.1} mm (median) from the shoot's graph: a surface, not a shoot (max_residual_mm {})",
                e.residual_mm, p.max_residual_mm
            ),
            Self::TooFewPoints => format!(
                "{} points, too few to tell (min_points {})",
                e.points, p.min_points
            ),
            Self::LowConfidence => format!(
                "confidence {confidence:.2} below min_confidence {}",
                p.min_confidence
            ),
        }
    }
}

/// The decision on one detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// The pose confidence, 0..1: the detector's score times how plausible the geometry is.
    pub confidence: f64,
    /// Why it is not a target; None: it is one.
    pub rejected: Option<Rejection>,
}

/// How plausible `value` is under `limit` (1 well inside it, falling to 0.5 at the limit).
fn under(value: f64, limit: f64) -> f64 {
    let r = (value / limit).max(0.0);
    1.0 / (1.0 + r.powi(6))
}

/// The verdict on a detection of `score` with `evidence`, its stem seen with `stem_support`
/// (-1..1, [`super::Estimate::stem_support`]) or hidden (`stem_hidden`).
pub fn verify(
    score: f32,
    evidence: &Evidence,
    stem_support: Option<f64>,
    stem_hidden: bool,
    p: &VerifyParams,
) -> Verdict {
    let score = f64::from(score).clamp(0.0, 1.0);
    if !p.enabled {
        return Verdict {
            confidence: score,
            rejected: None,
        };
    }
    let e = evidence;
    // A clearly seen stem is evidence of a shoot; a hidden or barely supported one leaves
    // the geometry at 0.8 (the stem is often hidden on true buds, docs/pose.md step 8b).
    let stem = if stem_hidden {
        0.8
    } else {
        0.8 + 0.2 * stem_support.unwrap_or(0.0).clamp(0.0, 1.0)
    };
    let geometry = under(e.box_mm, p.max_box_mm)
        * under(e.extent_mm, p.max_extent_mm)
        * under(e.residual_mm, p.max_residual_mm)
        * stem;
    let confidence = (score * geometry).clamp(0.0, 1.0);
    let rejected = if e.points < p.min_points {
        Some(Rejection::TooFewPoints)
    } else if e.box_mm > p.max_box_mm {
        Some(Rejection::BoxTooLarge)
    } else if e.box_mm < p.min_box_mm {
        Some(Rejection::BoxTooSmall)
    } else if e.extent_mm > p.max_extent_mm {
        Some(Rejection::CloudTooLong)
    } else if e.residual_mm > p.max_residual_mm {
        Some(Rejection::NotShootShaped)
    } else if confidence < p.min_confidence {
        Some(Rejection::LowConfidence)
    } else {
        None
    };
    Verdict {
        confidence,
        rejected,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points along the segment a -> b, `n` of them.
    fn line(a: Point, b: Point, n: usize, out: &mut Vec<Point>) {
        for i in 0..n {
            let t = i as f32 / (n - 1) as f32;
            out.push([
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
                a[2] + t * (b[2] - a[2]),
            ]);
        }
    }

    #[test]
    fn a_thin_shoot_passes_and_a_wide_surface_is_not_shoot_shaped() {
        let z = 0.35;
        let v = [
            [0.0, 0.0, z],
            [0.0, 0.015, z],
            [0.0, -0.025, z],
            [0.02, -0.02, z],
        ];
        let mut shoot = Vec::new();
        for end in &v[1..] {
            line(v[0], *end, 40, &mut shoot);
        }
        // A 40 mm box at 0.35 m with fx = 615: 70 px.
        let bbox = [100.0, 100.0, 170.0, 170.0];
        let e = Evidence::measure(&shoot, &v, bbox, [615.0, 615.0], &mut Vec::new()).unwrap();
        assert!(
            (e.box_mm - 70.0 / 615.0 * f64::from(z) * 1e3).abs() < 0.5,
            "{e:?}"
        );
        assert!(
            e.residual_mm < 0.1 && (e.extent_mm - 40.0).abs() < 5.0,
            "{e:?}"
        );
        let p = VerifyParams::default();
        let ok = verify(0.8, &e, Some(0.6), false, &p);
        assert_eq!(ok.rejected, None);
        assert!(ok.confidence > 0.6 && ok.confidence <= 1.0, "{ok:?}");
        // A flat 40 x 40 mm patch with the same graph laid on it.
        let mut patch = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                patch.push([
                    -0.02 + i as f32 * 0.04 / 29.0,
                    -0.02 + j as f32 * 0.04 / 29.0,
                    z,
                ]);
            }
        }
        let e = Evidence::measure(&patch, &v, bbox, [615.0, 615.0], &mut Vec::new()).unwrap();
        let bad = verify(0.8, &e, Some(0.6), false, &p);
        assert_eq!(bad.rejected, Some(Rejection::NotShootShaped), "{e:?}");
        assert!(bad.confidence < ok.confidence);
        let text = Rejection::NotShootShaped.describe(&e, &p, bad.confidence);
        assert!(text.contains("max_residual_mm"), "{text}");
        // Off: the score, never rejected.
        let off = VerifyParams {
            enabled: false,
            ..p
        };
        assert_eq!(
            verify(0.8, &e, None, false, &off),
            Verdict {
                confidence: f64::from(0.8f32),
                rejected: None
            }
        );
    }

    #[test]
    fn sizes_and_counts_outside_a_shoot_are_rejected_in_order() {
        let p = VerifyParams::default();
        let e = Evidence {
            box_mm: 40.0,
            extent_mm: 40.0,
            width_mm: 20.0,
            residual_mm: 2.0,
            points: 200,
        };
        let r = |e: Evidence| verify(0.9, &e, None, true, &p).rejected;
        assert_eq!(r(e), None);
        assert_eq!(
            r(Evidence { points: 5, ..e }),
            Some(Rejection::TooFewPoints)
        );
        assert_eq!(
            r(Evidence { box_mm: 300.0, ..e }),
            Some(Rejection::BoxTooLarge)
        );
        assert_eq!(
            r(Evidence { box_mm: 3.0, ..e }),
            Some(Rejection::BoxTooSmall)
        );
        assert_eq!(
            r(Evidence {
                extent_mm: 150.0,
                ..e
            }),
            Some(Rejection::CloudTooLong)
        );
        let strict = VerifyParams {
            min_confidence: 0.99,
            ..p
        };
        assert_eq!(
            verify(0.5, &e, None, false, &strict).rejected,
            Some(Rejection::LowConfidence)
        );
    }

    #[test]
    fn bad_thresholds_are_all_named() {
        let p = VerifyParams {
            max_box_mm: f64::NAN,
            max_residual_mm: -1.0,
            min_confidence: 2.0,
            ..VerifyParams::default()
        };
        let fields = p.validate().unwrap_err().fields();
        assert_eq!(fields, ["max_box_mm", "max_residual_mm", "min_confidence"]);
        assert!(VerifyParams::default().validate().is_ok());
    }
}
