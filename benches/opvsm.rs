//! Micro-benchmarks of the pose core (the paper's cap is 800 points).
//!
//! `cargo bench --bench opvsm`. `estimate_default` is the whole estimate on raw synthetic
//! clouds at 0.2-0.25 m (denoising check, voxel filter: 230-620 points searched);
//! `estimate_800_points` the estimate on clouds of exactly 800 points. The optimised loss (`loss_fast`: the search's incremental
//! evaluator) runs beside the plain full recompute (`loss_full`) on the same candidates.

use std::time::Duration;

use divan::Bencher;
use teabud::cloud::{Point, VoxelFilter, voxel};
use teabud::pose::init::{Geodesic, Init, initial_sets};
use teabud::pose::loss::{LossEvaluator, loss};
use teabud::pose::pca::principal_axes;
use teabud::pose::{PoseEstimator, PoseParams};
use teabud::source::synth::clouds::{CloudSynthParams, generate_one};

fn main() {
    divan::main();
}

/// Raw clouds near the camera (many points) and their voxel-filtered, capped versions.
fn clouds() -> Vec<(Vec<Point>, Vec<Point>)> {
    let p = CloudSynthParams {
        distance_m: (0.2, 0.25),
        ..Default::default()
    };
    let mut vf = VoxelFilter::new();
    (0..8)
        .map(|i| {
            let raw = generate_one(5, i, &p).points;
            let mut used = Vec::new();
            vf.filter_capped(&raw, voxel::PAPER_CELL, voxel::PAPER_CAP, &mut used);
            (raw, used)
        })
        .collect()
}

#[divan::bench(sample_count = 200)]
fn estimate_default(b: Bencher) {
    let cs = clouds();
    let params = PoseParams {
        budget: Duration::from_secs(10),
        ..Default::default()
    };
    let mut e = PoseEstimator::new();
    let mut i = 0;
    b.bench_local(|| {
        i = (i + 1) % cs.len();
        e.estimate(&cs[i].0, &params).unwrap()
    });
}

/// The yardstick: OPVSM (start, search, stem choice, refinement) on clouds of exactly
/// 800 points (a seeded random subset of each raw cloud; voxel filter and denoising off, so
/// the 800 points are what is searched).
#[divan::bench(sample_count = 200)]
fn estimate_800_points(b: Bencher) {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let cs: Vec<Vec<Point>> = clouds()
        .into_iter()
        .filter(|(raw, _)| raw.len() >= 800)
        .enumerate()
        .map(|(i, (mut raw, _))| {
            raw.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(i as u64));
            raw.truncate(800);
            raw
        })
        .collect();
    let params = PoseParams {
        budget: Duration::from_secs(10),
        voxel_cell: [1e-7; 3],
        denoise: None,
        ..Default::default()
    };
    let mut e = PoseEstimator::new();
    let mut i = 0;
    b.bench_local(|| {
        i = (i + 1) % cs.len();
        let r = e.estimate(&cs[i], &params).unwrap();
        // All 800 searched, less what a trim's second fit dropped.
        assert_eq!(r.points_used + r.trimmed, 800);
        r
    });
}

#[divan::bench]
fn voxel_filter_raw(b: Bencher) {
    let cs = clouds();
    let mut vf = VoxelFilter::new();
    let mut out = Vec::new();
    let mut i = 0;
    b.bench_local(|| {
        i = (i + 1) % cs.len();
        vf.filter_capped(&cs[i].0, voxel::PAPER_CELL, voxel::PAPER_CAP, &mut out)
    });
}

#[divan::bench]
fn init_geodesic(b: Bencher) {
    let cs = clouds();
    let mut geo = Geodesic::default();
    let mut i = 0;
    b.bench_local(|| {
        i = (i + 1) % cs.len();
        let c = &cs[i].1;
        initial_sets(
            c,
            &principal_axes(c),
            3,
            Init::Geodesic,
            [0.0, -1.0, 0.0],
            &mut geo,
        )
    });
}

fn candidates(c: &[Point]) -> (Vec<Point>, Vec<Point>) {
    let verts: Vec<Point> = (0..4).map(|j| c[j * c.len() / 4]).collect();
    let cands: Vec<Point> = (0..16).map(|j| c[(j * 37 + 5) % c.len()]).collect();
    (verts, cands)
}

/// One candidate evaluation for v2, full recompute.
#[divan::bench]
fn loss_full(b: Bencher) {
    let cs = clouds();
    let c = &cs[0].1;
    let (verts, cands) = candidates(c);
    let mut j = 0;
    b.bench_local(|| {
        j = (j + 1) % cands.len();
        let mut v = verts.clone();
        v[2] = cands[j];
        loss(c, &v).unwrap().total
    });
}

/// One candidate evaluation for v2, the search's incremental evaluator.
#[divan::bench]
fn loss_fast(b: Bencher) {
    fast_eval(b, 2);
}

/// One candidate evaluation for v0 (all edges move), the incremental evaluator.
#[divan::bench]
fn loss_fast_v0(b: Bencher) {
    fast_eval(b, 0);
}

/// The incremental evaluator prepared for vertex `q` moving on the first benchmark cloud,
/// and the candidates to try.
fn prepared(q: usize) -> (LossEvaluator, Vec<Point>) {
    let cs = clouds();
    let c = &cs[0].1;
    let (verts, cands) = candidates(c);
    let mut ev = LossEvaluator::new();
    ev.prepare(c, &verts, q);
    (ev, cands)
}

/// Candidate evaluations with vertex `q` moving, through the incremental evaluator.
fn fast_eval(b: Bencher, q: usize) {
    let (ev, cands) = prepared(q);
    let mut j = 0;
    b.bench_local(|| {
        j = (j + 1) % cands.len();
        ev.eval(cands[j])
    });
}

/// Eight candidate evaluations for v2 in one pass (`eval_batch`, as the search runs them);
/// divide by 8 to compare with `loss_fast`.
#[divan::bench]
fn loss_batch8(b: Bencher) {
    batch_eval(b, 2);
}

/// The same for v0 (every edge moves).
#[divan::bench]
fn loss_batch8_v0(b: Bencher) {
    batch_eval(b, 0);
}

/// Batches of eight candidates with vertex `q` moving, through `eval_batch`.
fn batch_eval(b: Bencher, q: usize) {
    let (ev, cands) = prepared(q);
    let mut out = [0f64; teabud::pose::loss::BATCH];
    let mut j = 0;
    b.bench_local(|| {
        j = (j + 8) % cands.len();
        ev.eval_batch(&cands[j..j + 8], &mut out);
        out[0]
    });
}
