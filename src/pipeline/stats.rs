//! Run statistics with fixed memory: a log-bucketed latency histogram (percentiles to about
//! 2 %, any run length) and the counters of the closing summary.

use serde::Serialize;

/// Buckets per decade of the histogram.
const PER_DECADE: usize = 128;
/// Smallest value resolved, ms (1 us); values below fall in the first bucket.
const MIN_MS: f64 = 1e-3;
/// Decades covered: 1 us .. 100 s.
const DECADES: usize = 8;
const BUCKETS: usize = PER_DECADE * DECADES;

/// A histogram of durations in milliseconds, fixed size (8 KiB), for p50/p95/p99/max.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Box<[u32; BUCKETS]>,
    n: u64,
    max: f64,
    sum: f64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: Box::new([0; BUCKETS]),
            n: 0,
            max: 0.0,
            sum: 0.0,
        }
    }
}

impl Histogram {
    /// Records one value, ms (non-finite values are ignored).
    pub fn record(&mut self, ms: f64) {
        if !ms.is_finite() {
            return;
        }
        let ms = ms.max(0.0);
        let b = if ms <= MIN_MS {
            0
        } else {
            (((ms / MIN_MS).log10() * PER_DECADE as f64) as usize).min(BUCKETS - 1)
        };
        self.counts[b] = self.counts[b].saturating_add(1);
        self.n += 1;
        self.sum += ms;
        self.max = self.max.max(ms);
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The `q` quantile (0..=1), ms: the upper edge of the bucket holding it (never above
    /// the maximum); NaN when empty.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.n == 0 {
            return f64::NAN;
        }
        let rank = ((q * self.n as f64).ceil() as u64).clamp(1, self.n);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                let upper = MIN_MS * 10f64.powf((b + 1) as f64 / PER_DECADE as f64);
                return upper.min(self.max);
            }
        }
        self.max
    }

    /// The summary of this histogram.
    pub fn stat(&self) -> Stat {
        Stat {
            n: self.n,
            mean: if self.n == 0 {
                f64::NAN
            } else {
                self.sum / self.n as f64
            },
            p50: self.quantile(0.5),
            p95: self.quantile(0.95),
            p99: self.quantile(0.99),
            max: if self.n == 0 { f64::NAN } else { self.max },
        }
    }
}

/// Percentiles of one stage, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    /// Values.
    pub n: u64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// Deadline misses per stage (a stage over its `[budget]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Misses {
    /// Frames whose detection took longer than `budget.detect_ms`.
    pub detect: u64,
    /// Buds whose extraction took longer than `budget.extract_ms`.
    pub extract: u64,
    /// Buds whose pose took longer than `budget.pose_ms`.
    pub pose: u64,
    /// Frames whose capture-to-poses latency exceeded `budget.total_ms`.
    pub total: u64,
}

/// Per-stage percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stages {
    /// Waiting for the detector, per frame.
    pub queue: Stat,
    /// Alignment + detection, per frame.
    pub detect: Stat,
    /// Extraction, per bud.
    pub extract: Stat,
    /// Pose, per bud.
    pub pose: Stat,
    /// Capture to record complete, per frame.
    pub latency: Stat,
}

/// The closing summary of a run. `captured == processed + dropped` always.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Frames read from the source.
    pub captured: u64,
    /// Frames that went through the pipeline to the sinks.
    pub processed: u64,
    /// Frames dropped under the live policy (a newer frame arrived while they waited).
    pub dropped: u64,
    /// Processed frames that failed as a whole (no colour, a model error).
    pub frame_errors: u64,
    /// Buds whose worker panicked (their record says `error: ...`; the run went on).
    pub bud_errors: u64,
    /// Detections.
    pub buds: u64,
    /// Buds with a pose.
    pub poses: u64,
    /// Poses whose search was cut short by its budget.
    pub truncated: u64,
    /// Frames detected without the mirrored view (`[detect] mirror`) because the pipeline
    /// was behind: a frame waiting for detection, or buds waiting for a worker (live policy
    /// only).
    pub hurried: u64,
    /// Stage percentiles.
    pub stages: Stages,
    /// Deadline misses.
    pub misses: Misses,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
    /// Processed frames per second of wall time.
    pub fps: f64,
    /// The source's error, if it stopped on one (frames before it were processed).
    pub source_error: Option<String>,
    /// A stage thread that died (the run ended there; frames it held are lost).
    pub stage_error: Option<String>,
    /// The first sink error, if a sink failed (that sink was dropped from the run, the others
    /// went on; the run stopped when none was left).
    pub sink_error: Option<String>,
    /// The run was stopped by a signal or a stop request.
    pub stopped: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_two_percent() {
        let mut h = Histogram::default();
        for i in 1..=1000 {
            h.record(i as f64 * 0.1);
        }
        assert_eq!(h.count(), 1000);
        for (q, want) in [(0.5, 50.0), (0.95, 95.0), (0.99, 99.0)] {
            let got = h.quantile(q);
            assert!((got - want).abs() / want < 0.02, "q {q}: {got} vs {want}");
        }
        assert_eq!(h.quantile(1.0), 100.0);
        assert_eq!(h.stat().max, 100.0);
        assert!(Histogram::default().quantile(0.5).is_nan());
        h.record(f64::NAN);
        h.record(1e9);
        assert_eq!(h.count(), 1001);
    }
}
