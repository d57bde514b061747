//! The Optimal Pose-Vertices Search (paper section 2.2.3), as an anytime search.
//!
//! One *iteration* is one evaluation of the loss for one candidate vertex set (the count of
//! the paper's Table 5). For the query vertex v_q the search takes its k nearest cloud points
//! (near to far, not itself, not another vertex) and tries each in turn as the new v_q,
//! keeping it when the loss drops; then it moves on, cycling v0, v1, .., vn. It stops when a
//! whole cycle improves nothing, at T iterations, or at the deadline; the best set so far is
//! always what it returns.

use std::time::Duration;

use super::loss::{BATCH, LossEvaluator, MAX_VERTICES, loss};
use crate::clock::Clock;
use crate::cloud::{Point, dist2};

/// Vertex indices into the searched cloud, v0..vn.
pub type VertexIndices = heapless::Vec<u32, MAX_VERTICES>;

/// Why a search stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stop {
    /// A whole cycle over the vertices improved nothing: a local optimum.
    Converged,
    /// The iteration limit T was reached.
    Iterations,
    /// The time budget ran out.
    Budget,
}

/// Limits of one search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchLimits {
    /// Neighbours tried per query vertex.
    pub k: usize,
    /// Most loss evaluations (T).
    pub max_iterations: usize,
    /// Return the best so far once `clock` reads this or later.
    pub deadline: Option<Duration>,
    /// The clock the deadline is read on.
    pub clock: Clock,
}

/// The outcome of one search.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchOutcome {
    /// The best vertex set found, as indices into the cloud.
    pub vertices: VertexIndices,
    /// Its loss.
    pub loss: f64,
    /// Loss evaluations done, the initial one included.
    pub iterations: usize,
    /// Full cycles over the vertices.
    pub cycles: usize,
    /// Why it stopped.
    pub stop: Stop,
}

/// The search, with buffers reused across calls.
#[derive(Debug, Default, Clone)]
pub struct Searcher {
    eval: LossEvaluator,
    neighbours: Vec<(f32, u32)>,
    /// Each cloud point's nearest points, itself among them, as far as any query reads them.
    near: NearestCache,
    cands: heapless::Vec<Point, BATCH>,
    verts: heapless::Vec<Point, MAX_VERTICES>,
}

impl Searcher {
    /// A searcher with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Runs OPVSM from `init` (distinct indices into `points`, 3..=8 of them).
    ///
    /// `iterations_used` is added to the iteration count before the limit is checked, so
    /// restarts share one T.
    pub fn search(
        &mut self,
        points: &[Point],
        init: &[u32],
        limits: &SearchLimits,
        iterations_used: usize,
    ) -> SearchOutcome {
        let n = init.len() - 1;
        let mut idx: VertexIndices = init.iter().copied().collect();
        self.verts.clear();
        self.verts.extend(init.iter().map(|&i| points[i as usize]));
        let mut best = loss(points, &self.verts)
            .map(|l| l.total)
            .unwrap_or(f64::INFINITY);
        let mut iterations = 1usize;
        let mut cycles = 0usize;
        let k = limits.k.max(1);
        // Enough for any vertex count, so the hypotheses of one cloud share the lists.
        self.near.on(points, k + MAX_VERTICES);
        // Moves made so far, and per vertex the move count when its neighbours last failed to
        // improve the loss: while no vertex has moved since, trying them again would repeat
        // the same evaluations with the same outcome, so they are skipped (the search ends
        // where it did without the skip, on fewer iterations).
        let mut moves = 0usize;
        let mut failed_at = [usize::MAX; MAX_VERTICES];
        let stop = 'outer: loop {
            let moves_at_cycle_start = moves;
            for q in 0..=n {
                if failed_at[q] == moves {
                    continue;
                }
                if limits.deadline.is_some_and(|d| limits.clock.now() >= d) {
                    break 'outer Stop::Budget;
                }
                let moves_before = moves;
                self.nearest(points, &idx, q, k);
                if self.neighbours.is_empty() {
                    continue;
                }
                // The candidates lie within the farthest neighbour's distance of v_q.
                let radius = self.neighbours.last().map_or(0.0, |n| n.0.sqrt());
                self.eval.prepare_within(points, &self.verts, q, radius);
                // The k evaluations are independent (each moves v_q from where it stood), so
                // they run in batches; keeping each improvement in turn ends at the first best.
                for chunk in self.neighbours.chunks(BATCH) {
                    let left = limits
                        .max_iterations
                        .saturating_sub(iterations_used + iterations);
                    let take = chunk.len().min(left);
                    self.cands.clear();
                    self.cands
                        .extend(chunk[..take].iter().map(|c| points[c.1 as usize]));
                    let mut losses = [0f64; BATCH];
                    self.eval.eval_batch(&self.cands, &mut losses);
                    iterations += take;
                    for (c, &l) in chunk[..take].iter().zip(&losses) {
                        if l < best {
                            best = l;
                            idx[q] = c.1;
                            self.verts[q] = points[c.1 as usize];
                            moves += 1;
                        }
                    }
                    if take < chunk.len() {
                        break 'outer Stop::Iterations;
                    }
                }
                // A vertex that moved has new neighbours: it keeps its next turn.
                failed_at[q] = if moves == moves_before {
                    moves
                } else {
                    usize::MAX
                };
            }
            cycles += 1;
            if moves == moves_at_cycle_start {
                break Stop::Converged;
            }
        };
        // The bounded evaluator's sums may differ from the full loss in the last bits; report
        // the loss of the set exactly as `teabud loss` computes it.
        let best = loss(points, &self.verts).map_or(best, |l| l.total);
        SearchOutcome {
            vertices: idx,
            loss: best,
            iterations,
            cycles,
            stop,
        }
    }

    /// The k points nearest v_q, near to far, excluding the vertices themselves. Ties are
    /// broken by index, so the order is a function of the cloud alone.
    fn nearest(&mut self, points: &[Point], idx: &[u32], q: usize, k: usize) {
        // The k nearest that are not vertices are among the k + (n + 1) nearest of all
        // (the lists hold k + MAX_VERTICES).
        let list = self.near.of(points, idx[q]);
        self.neighbours.clear();
        self.neighbours
            .extend(list.iter().filter(|e| !idx.contains(&e.1)).take(k).copied());
    }
}

/// The `want` nearest points of each cloud point asked for, computed once per point and
/// cloud: a search's vertex asks again from the same point on each turn it has not moved,
/// and the hypotheses of one cloud revisit the same points.
#[derive(Debug, Default, Clone)]
struct NearestCache {
    /// Fingerprint and length of the cloud, and the list length, the lists were made for.
    built: Option<(u64, usize, usize)>,
    /// Per point: whether its list is made.
    made: Vec<bool>,
    /// The lists, `want` (or all points, when fewer) per point, near to far.
    lists: Vec<(f32, u32)>,
    scratch: Vec<(f32, u32)>,
}

impl NearestCache {
    /// Readies the lists of `want` points for `points`, keeping those made for the same
    /// cloud and length.
    fn on(&mut self, points: &[Point], want: usize) {
        let want = want.min(points.len());
        let key = (crate::cloud::fingerprint(points), points.len(), want);
        if self.built != Some(key) {
            self.built = Some(key);
            self.made.clear();
            self.made.resize(points.len(), false);
            self.lists.clear();
            self.lists.resize(points.len() * want, (0.0, 0));
        }
    }

    /// The points nearest point `c` of `points` (the cloud of the last [`Self::on`]), near
    /// to far, ties by index (so `c` itself comes first of those at distance 0).
    fn of(&mut self, points: &[Point], c: u32) -> &[(f32, u32)] {
        let want = self.built.map_or(0, |b| b.2);
        let at = c as usize * want;
        if !self.made[c as usize] {
            let p = points[c as usize];
            self.scratch.clear();
            self.scratch.extend(
                points
                    .iter()
                    .enumerate()
                    .map(|(i, x)| (dist2(x, &p), i as u32)),
            );
            // Squared distances are never negative, so their bits order as they do.
            let key = |e: &(f32, u32)| (e.0.to_bits(), e.1);
            if want < self.scratch.len() && want > 0 {
                self.scratch.select_nth_unstable_by_key(want - 1, key);
            }
            self.scratch.truncate(want);
            self.scratch.sort_unstable_by_key(key);
            self.lists[at..at + want].copy_from_slice(&self.scratch);
            self.made[c as usize] = true;
        }
        &self.lists[at..at + want]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The k nearest non-vertices of v_q by brute force: every other point's distance,
    /// sorted by (distance, index).
    fn nearest_by_sorting(points: &[Point], idx: &[u32], q: usize, k: usize) -> Vec<(f32, u32)> {
        let c = points[idx[q] as usize];
        let mut all: Vec<(f32, u32)> = (0..points.len() as u32)
            .filter(|i| !idx.contains(i))
            .map(|i| (dist2(&points[i as usize], &c), i))
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.truncate(k);
        all
    }

    #[test]
    fn cached_neighbours_are_those_of_a_full_sort() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut s = Searcher::new();
        for round in 0..60 {
            // Clouds on a 1 mm lattice (ties and duplicate points) or free; some smaller
            // than k + the vertices, so the lists hold the whole cloud.
            let len = rng.random_range(6..400);
            let lattice = round % 2 == 0;
            let points: Vec<Point> = (0..len)
                .map(|_| {
                    [0, 1, 2].map(|_| {
                        let x = rng.random_range(-0.01f32..0.01);
                        if lattice { (x * 1e3).round() * 1e-3 } else { x }
                    })
                })
                .collect();
            let k = [8, 3, 12][round % 3];
            // Several vertex sets on the same cloud: the lists are reused between them.
            for _ in 0..5 {
                let n = rng.random_range(3..=(MAX_VERTICES - 1).min(len - 1));
                let mut idx: VertexIndices = VertexIndices::new();
                while idx.len() <= n {
                    let i = rng.random_range(0..len as u32);
                    if !idx.contains(&i) {
                        let _ = idx.push(i);
                    }
                }
                s.near.on(&points, k + MAX_VERTICES);
                for q in 0..idx.len() {
                    s.nearest(&points, &idx, q, k);
                    assert_eq!(
                        s.neighbours,
                        nearest_by_sorting(&points, &idx, q, k),
                        "round {round}, q {q}"
                    );
                }
            }
        }
    }
}
