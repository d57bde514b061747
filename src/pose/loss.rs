//! The OPVSM loss (paper eqs. 3-7, read as `docs/pose.md` explains).
//!
//! Every cloud point belongs to exactly one element of the graph, the nearest: a vertex, or an
//! edge (the segment v0 -> v_{j+1}). Nearest is decided on squared distances, lowest index
//! first on exact ties. An edge claims a point only when the point's foot lies strictly
//! inside the segment (0 < t < 1) and the edge is nearer than the nearest vertex by more than
//! [`TIE_TOLERANCE`].
//!
//! [`loss`] is the plain, full recompute: the reference, and what `teabud loss` reports.
//! [`LossEvaluator`] is the search's fast path: when only vertex `q` moves it caches, per
//! point, the nearest of the elements that do not move, so one candidate costs two distances
//! per point (for q >= 1) instead of 2n + 1; and it skips the points no candidate near v_q
//! can take from their owner (summed once per query vertex, [`LossEvaluator::prepare_within`]). Both
//! take the same decisions; without the bound the totals are bit-identical, with it equal up
//! to the order of the f64 sums (tested).

use crate::cloud::Point;

/// Most vertices a graph may have (n <= 7: BL1 is n = 3, BL2 n = 4).
pub const MAX_VERTICES: usize = 8;
/// Least vertices a graph may have (v0, a stem and one more: n = 2).
pub const MIN_VERTICES: usize = 3;
/// Distance tolerance (metres) by which an edge must beat every vertex to own a point.
pub const TIE_TOLERANCE: f32 = 1e-6;

/// Per-vertex or per-edge set sizes, fixed capacity.
pub type Sizes = heapless::Vec<usize, MAX_VERTICES>;

/// The loss of one vertex set on one cloud, term by term.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LossParts {
    /// L = (1 + eta)(L_s + L_v + L_e).
    pub total: f64,
    /// L_s: mean + standard deviation of v0's set.
    pub ls: f64,
    /// L_v: sum over v1..vn of |P_vi|^2 / Z (mu + sigma).
    pub lv: f64,
    /// L_e: sum over edges of (1 + |P_ej| / Z)^2 (mu + sigma).
    pub le: f64,
    /// eta = eta_angle + eta_length.
    pub eta: f64,
    /// The angle penalty: 0.01, 0.1 or 5.
    pub eta_angle: f64,
    /// The length penalty: 0 or 5.
    pub eta_length: f64,
    /// Z, the number of cloud points.
    pub points: usize,
    /// |P_s|, |P_v1|, .. |P_vn|: points owned by each vertex.
    pub vertex_sets: Sizes,
    /// |P_e0| .. |P_e(n-1)|: points owned by each edge.
    pub edge_sets: Sizes,
}

/// A vertex set the loss cannot be computed for.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LossError {
    /// The graph has too few or too many vertices.
    #[error("a graph needs {MIN_VERTICES} to {MAX_VERTICES} vertices (v0..vn), got {0}")]
    VertexCount(usize),
    /// A vertex has a NaN or infinite coordinate.
    #[error("vertex v{0} has a non-finite coordinate")]
    NonFiniteVertex(usize),
}

/// Running sums of one element's point set.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u32,
    s: f64,
    s2: f64,
}

impl Acc {
    #[inline]
    fn add(&mut self, d: f32) {
        let d = d as f64;
        self.n += 1;
        self.s += d;
        self.s2 += d * d;
    }
    /// mu + sigma (population), 0 for an empty set.
    fn mu_sigma(&self) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let n = self.n as f64;
        let mu = self.s / n;
        mu + (self.s2 / n - mu * mu).max(0.0).sqrt()
    }
}

/// One edge, precomputed for distance queries.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Edge {
    a: Point,
    e: Point,
    inv_len2: f32,
}

impl Edge {
    #[inline]
    pub(crate) fn new(a: &Point, b: &Point) -> Self {
        let e = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let len2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
        Self {
            a: *a,
            e,
            inv_len2: if len2 > 0.0 { 1.0 / len2 } else { 0.0 },
        }
    }

    /// Squared distance to the segment (the foot clamped to its ends).
    #[inline]
    pub(crate) fn dist2_segment(&self, p: &Point) -> f32 {
        let w = [p[0] - self.a[0], p[1] - self.a[1], p[2] - self.a[2]];
        let t = ((w[0] * self.e[0] + w[1] * self.e[1] + w[2] * self.e[2]) * self.inv_len2)
            .clamp(0.0, 1.0);
        let q = [
            w[0] - t * self.e[0],
            w[1] - t * self.e[1],
            w[2] - t * self.e[2],
        ];
        q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
    }

    /// Squared distance to the segment when the foot is strictly inside it, else infinity.
    #[inline]
    fn dist2_inside(&self, p: &Point) -> f32 {
        let w = [p[0] - self.a[0], p[1] - self.a[1], p[2] - self.a[2]];
        let t = (w[0] * self.e[0] + w[1] * self.e[1] + w[2] * self.e[2]) * self.inv_len2;
        if t > 0.0 && t < 1.0 {
            let q = [
                w[0] - t * self.e[0],
                w[1] - t * self.e[1],
                w[2] - t * self.e[2],
            ];
            q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
        } else {
            f32::INFINITY
        }
    }

    /// [`Edge::dist2_inside`] for code that runs in lanes: the same value, computed whatever
    /// the foot's position and then selected. A branch there keeps the lanes from being one
    /// vector; one point at a time, the branch that skips the work is the faster.
    #[inline(always)]
    fn dist2_inside_selected(&self, p: &Point) -> f32 {
        let w = [p[0] - self.a[0], p[1] - self.a[1], p[2] - self.a[2]];
        inside_selected(w, self.e, self.inv_len2)
    }
}

/// [`Edge::dist2_inside_selected`] from the offset `w` of the point from the edge's start,
/// the edge's direction `e` and its inverse squared length: the form the candidate lanes
/// hold their edges in.
#[inline(always)]
fn inside_selected(w: [f32; 3], e: [f32; 3], inv_len2: f32) -> f32 {
    let t = (w[0] * e[0] + w[1] * e[1] + w[2] * e[2]) * inv_len2;
    let q = [w[0] - t * e[0], w[1] - t * e[1], w[2] - t * e[2]];
    let d = q[0] * q[0] + q[1] * q[1] + q[2] * q[2];
    if (t > 0.0) & (t < 1.0) {
        d
    } else {
        f32::INFINITY
    }
}

#[inline]
fn d2(a: &Point, b: &Point) -> f32 {
    crate::cloud::dist2(a, b)
}

/// Decides a point's owner from its nearest vertex and nearest edge (squared distances) and
/// adds its distance to that owner's sums. Element index: vertex i -> i, edge j -> n + 1 + j.
#[inline]
fn assign(accs: &mut [Acc], n: usize, dv2: f32, iv: usize, de2: f32, je: usize) {
    if edge_wins(dv2, de2) {
        accs[n + 1 + je].add(de2.sqrt());
    } else {
        accs[iv].add(dv2.sqrt());
    }
}

/// The ownership rule: the nearest edge owns the point only when it beats the nearest vertex
/// by more than the tie tolerance (squared distances in, compared as distances).
#[inline]
fn edge_wins(dv2: f32, de2: f32) -> bool {
    de2.is_finite() && de2.sqrt() < dv2.sqrt() - TIE_TOLERANCE
}

/// The nearest vertex and the nearest edge of `p` (squared distances, lowest index on ties).
#[inline]
fn nearest(p: &Point, vertices: &[Point], edges: &[Edge]) -> (f32, usize, f32, usize) {
    let (mut dv2, mut iv) = (f32::INFINITY, 0);
    for (i, v) in vertices.iter().enumerate() {
        let d = d2(p, v);
        if d < dv2 {
            (dv2, iv) = (d, i);
        }
    }
    let (mut de2, mut je) = (f32::INFINITY, 0);
    for (j, e) in edges.iter().enumerate() {
        let d = e.dist2_inside(p);
        if d < de2 {
            (de2, je) = (d, j);
        }
    }
    (dv2, iv, de2, je)
}

/// The structural penalty eta (eq. 7) of a vertex set: (eta_angle, eta_length).
pub fn eta(vertices: &[Point]) -> (f64, f64) {
    let n = vertices.len() - 1;
    let v0 = vertices[0];
    let mut edges = [[0.0f64; 3]; MAX_VERTICES];
    let mut lens = [0.0f64; MAX_VERTICES];
    for j in 0..n {
        let e = [
            (vertices[j + 1][0] - v0[0]) as f64,
            (vertices[j + 1][1] - v0[1]) as f64,
            (vertices[j + 1][2] - v0[2]) as f64,
        ];
        lens[j] = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
        edges[j] = e;
    }
    if lens[..n].contains(&0.0) {
        // A zero-length edge has no direction: the worst case of both penalties.
        return (5.0, 5.0);
    }
    let mut n_angle = 0usize;
    let mut n_acute = 0usize;
    let mut min_angle = f64::INFINITY;
    for a in 0..n {
        for b in a + 1..n {
            let dot =
                edges[a][0] * edges[b][0] + edges[a][1] * edges[b][1] + edges[a][2] * edges[b][2];
            let cos = (dot / (lens[a] * lens[b])).clamp(-1.0, 1.0);
            let angle = cos.acos();
            n_angle += 1;
            if angle < std::f64::consts::FRAC_PI_2 {
                n_acute += 1;
            }
            min_angle = min_angle.min(angle);
        }
    }
    let (na, nc) = (n_angle as f64, n_acute as f64);
    let eta_angle = if nc >= 0.7 * na || min_angle < std::f64::consts::PI / 18.0 {
        5.0
    } else if nc >= 0.35 * na {
        0.1
    } else {
        0.01
    };
    let mean = lens[..n].iter().sum::<f64>() / n as f64;
    let min = lens[..n].iter().cloned().fold(f64::INFINITY, f64::min);
    let eta_length = if min / mean <= 0.2 { 5.0 } else { 0.0 };
    (eta_angle, eta_length)
}

fn check(vertices: &[Point]) -> Result<(), LossError> {
    if !(MIN_VERTICES..=MAX_VERTICES).contains(&vertices.len()) {
        return Err(LossError::VertexCount(vertices.len()));
    }
    if let Some(i) = vertices
        .iter()
        .position(|v| !v.iter().all(|c| c.is_finite()))
    {
        return Err(LossError::NonFiniteVertex(i));
    }
    Ok(())
}

/// Turns the per-element sums into the loss terms.
fn combine(
    accs: &[Acc],
    n: usize,
    z: usize,
    (eta_angle, eta_length): (f64, f64),
) -> (f64, f64, f64, f64) {
    let zf = z.max(1) as f64;
    let ls = accs[0].mu_sigma();
    let lv: f64 = (1..=n)
        .map(|i| {
            let c = accs[i].n as f64;
            c * c / zf * accs[i].mu_sigma()
        })
        .sum();
    let le: f64 = (0..n)
        .map(|j| {
            let a = &accs[n + 1 + j];
            let w = 1.0 + a.n as f64 / zf;
            w * w * a.mu_sigma()
        })
        .sum();
    let eta = eta_angle + eta_length;
    ((1.0 + eta) * (ls + lv + le), ls, lv, le)
}

/// The loss of `vertices` (v0..vn) on `points`, full recompute, with every term.
///
/// Vertices need not be cloud points (for people tuning the loss by hand).
pub fn loss(points: &[Point], vertices: &[Point]) -> Result<LossParts, LossError> {
    check(vertices)?;
    let n = vertices.len() - 1;
    let mut edges = heapless::Vec::<Edge, MAX_VERTICES>::new();
    for j in 0..n {
        let _ = edges.push(Edge::new(&vertices[0], &vertices[j + 1]));
    }
    let mut accs = [Acc::default(); 2 * MAX_VERTICES];
    for p in points {
        let (dv2, iv, de2, je) = nearest(p, vertices, &edges);
        assign(&mut accs, n, dv2, iv, de2, je);
    }
    let (ea, el) = eta(vertices);
    let (total, ls, lv, le) = combine(&accs, n, points.len(), (ea, el));
    Ok(LossParts {
        total,
        ls,
        lv,
        le,
        eta: ea + el,
        eta_angle: ea,
        eta_length: el,
        points: points.len(),
        vertex_sets: (0..=n).map(|i| accs[i].n as usize).collect(),
        edge_sets: (0..n).map(|j| accs[n + 1 + j].n as usize).collect(),
    })
}

/// The per-point owner of a vertex set: `0..=n` a vertex, `n + 1 + j` edge j. Same rule as
/// [`loss`]; used by the refinement and by pictures of the fitted graph.
pub fn owners(points: &[Point], vertices: &[Point], out: &mut Vec<u8>) {
    let n = vertices.len() - 1;
    let edges: heapless::Vec<Edge, MAX_VERTICES> = (0..n)
        .map(|j| Edge::new(&vertices[0], &vertices[j + 1]))
        .collect();
    out.clear();
    for p in points {
        let (dv2, iv, de2, je) = nearest(p, vertices, &edges);
        out.push(if edge_wins(dv2, de2) {
            (n + 1 + je) as u8
        } else {
            iv as u8
        });
    }
}

/// The search's incremental loss: evaluates candidate positions for one query vertex while
/// the others stay put. Buffers are reused across calls.
#[derive(Debug, Default, Clone)]
pub struct LossEvaluator {
    q: usize,
    n: usize,
    /// Points in the cloud (Z of the loss).
    z: usize,
    fixed: heapless::Vec<Point, MAX_VERTICES>,
    /// Sums of the points no candidate can take from their owner.
    base: [Acc; 2 * MAX_VERTICES],
    /// The other points, the ones `eval` visits, in cloud order and contiguous: coordinates,
    /// squared distance and index of the nearest vertex other than v_q, and of the nearest
    /// edge that does not move.
    pts: Vec<Point>,
    other_v: Vec<(f32, u8)>,
    other_e: Vec<(f32, u8)>,
}

/// [`assign`]'s choice for one lane, from the squared distances and owners of the nearest
/// vertex and edge: the owner's distance and its element. Branch-free, so that it stays in
/// the lanes' vectors.
#[inline(always)]
fn owner_lane(n: usize, sv: f32, ov: u8, se: f32, oe: u8) -> (f32, u8) {
    let (rv, re) = (sv.sqrt(), se.sqrt());
    // `edge_wins` on the roots: the edge must beat the vertex by the tolerance.
    let edge = re < rv - TIE_TOLERANCE;
    (
        if edge { re } else { rv },
        if edge { (n + 1) as u8 + oe } else { ov },
    )
}

/// Adds the first `m` lanes' distances `r` to their owners' sums.
#[inline(always)]
fn add_lanes(
    accs: &mut [[Acc; 2 * MAX_VERTICES]; BATCH],
    m: usize,
    r: &[f32; BATCH],
    owner: &[u8; BATCH],
) {
    for c in 0..m {
        accs[c][owner[c] as usize].add(r[c]);
    }
}

/// Most candidates [`LossEvaluator::eval_batch`] takes at once (the search's k, 8 by default,
/// fits in one batch).
pub const BATCH: usize = 8;

/// Slack of the bound test, metres: far above f32 rounding of the distances (~1e-8 m) and
/// the tie tolerance, far below the point spacing.
const BOUND_MARGIN: f32 = 1e-5;

impl LossEvaluator {
    /// An evaluator with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Caches what does not change while `vertices[q]` moves anywhere; `eval` then visits
    /// every point and its totals are bit-identical to [`loss`]. `vertices` must be valid
    /// (3..=8 finite points).
    pub fn prepare(&mut self, points: &[Point], vertices: &[Point], q: usize) {
        self.prepare_within(points, vertices, q, f32::INFINITY);
    }

    /// As [`LossEvaluator::prepare`], for candidates within `radius` of the current v_q only
    /// (the search's k nearest points). A candidate vertex is then at least `|p - v_q| -
    /// radius` from a point p, and a moved edge at least its old segment's distance less
    /// `radius` (the segments share one end and their other ends are `radius` apart, so they
    /// are within `radius` of each other). A point whose owner among the elements that stay
    /// put is nearer than that, by a margin, keeps its owner for every such candidate: its
    /// distance is summed here once, and `eval` visits only the others. Per-point values are
    /// those of the full loss; only the order of the f64 sums differs (~1e-16 relative).
    pub fn prepare_within(&mut self, points: &[Point], vertices: &[Point], q: usize, radius: f32) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.prepare_within_avx2(points, vertices, q, radius) };
        }
        self.prepare_within_lanes(points, vertices, q, radius);
    }

    /// [`LossEvaluator::prepare_within`] with 8-wide vectors: the same code, so the same
    /// bits (Rust never fuses a multiply and an add, so no FMA changes a rounding).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn prepare_within_avx2(&mut self, points: &[Point], vertices: &[Point], q: usize, radius: f32) {
        self.prepare_within_lanes(points, vertices, q, radius);
    }

    /// The body of [`LossEvaluator::prepare_within`], inlined into each vector width.
    #[inline(always)]
    fn prepare_within_lanes(
        &mut self,
        points: &[Point],
        vertices: &[Point],
        q: usize,
        radius: f32,
    ) {
        let n = vertices.len() - 1;
        self.q = q;
        self.n = n;
        self.z = points.len();
        self.fixed.clear();
        self.fixed.extend(vertices.iter().copied());
        let vq = vertices[q];
        let edges: heapless::Vec<Edge, MAX_VERTICES> = (0..n)
            .map(|j| Edge::new(&vertices[0], &vertices[j + 1]))
            .collect();
        // The edges that move with v_q: all of them for v0, one otherwise.
        let moving = if q == 0 { 0..n } else { q - 1..q };
        self.base = [Acc::default(); 2 * MAX_VERTICES];
        self.pts.clear();
        self.other_v.clear();
        self.other_e.clear();
        let bounded = radius.is_finite();
        // Points in lanes of BATCH, coordinate by coordinate (so the distances below, `d2`
        // and the `Edge` methods on each lane's point, vectorise across lanes), then each
        // point is summed or kept in cloud order.
        for chunk in points.chunks(BATCH) {
            let m = chunk.len();
            // Unused lanes repeat the last point and are ignored.
            let lane = |c: usize| chunk[c.min(m - 1)];
            let px: [f32; BATCH] = std::array::from_fn(|c| lane(c)[0]);
            let py: [f32; BATCH] = std::array::from_fn(|c| lane(c)[1]);
            let pz: [f32; BATCH] = std::array::from_fn(|c| lane(c)[2]);
            let mut dv2 = [f32::INFINITY; BATCH];
            let mut iv = [0u8; BATCH];
            for (i, v) in vertices.iter().enumerate() {
                if i == q {
                    continue;
                }
                for c in 0..BATCH {
                    let d = d2(&[px[c], py[c], pz[c]], v);
                    let take = d < dv2[c];
                    dv2[c] = if take { d } else { dv2[c] };
                    iv[c] = if take { i as u8 } else { iv[c] };
                }
            }
            let mut de2 = [f32::INFINITY; BATCH];
            let mut je = [0u8; BATCH];
            if q != 0 {
                for (j, e) in edges.iter().enumerate() {
                    if j + 1 == q {
                        continue;
                    }
                    for c in 0..BATCH {
                        let d = e.dist2_inside_selected(&[px[c], py[c], pz[c]]);
                        let take = d < de2[c];
                        de2[c] = if take { d } else { de2[c] };
                        je[c] = if take { j as u8 } else { je[c] };
                    }
                }
            }
            let mut skip = [false; BATCH];
            let mut r = [0f32; BATCH];
            let mut owner = [0u8; BATCH];
            if bounded {
                let mut near2: [f32; BATCH] =
                    std::array::from_fn(|c| d2(&[px[c], py[c], pz[c]], &vq));
                for e in &edges[moving.clone()] {
                    for c in 0..BATCH {
                        near2[c] = near2[c].min(e.dist2_segment(&[px[c], py[c], pz[c]]));
                    }
                }
                for c in 0..BATCH {
                    (r[c], owner[c]) = owner_lane(n, dv2[c], iv[c], de2[c], je[c]);
                    skip[c] = near2[c].sqrt() - radius > r[c] + TIE_TOLERANCE + BOUND_MARGIN;
                }
            }
            for (c, p) in chunk.iter().enumerate() {
                if skip[c] {
                    self.base[owner[c] as usize].add(r[c]);
                } else {
                    self.pts.push(*p);
                    self.other_v.push((dv2[c], iv[c]));
                    self.other_e.push((de2[c], je[c]));
                }
            }
        }
    }

    /// Points `eval` visits (all after `prepare`, fewer after `prepare_within`).
    pub fn affected(&self) -> usize {
        self.pts.len()
    }

    /// The total losses with v_q moved to each of `cands` (at most [`BATCH`]), in one pass
    /// over the points: `out[c]` equals `eval(cands[c])` bit for bit (the same decisions
    /// and the same sums in the same order), but each point is read once for all of them,
    /// and the distances to the candidates are computed lane by lane (SIMD-friendly).
    pub fn eval_batch(&self, cands: &[Point], out: &mut [f64]) {
        assert!(cands.len() <= BATCH && out.len() >= cands.len());
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.eval_batch_avx2(cands, out) };
        }
        self.eval_batch_lanes(cands, out);
    }

    /// [`LossEvaluator::eval_batch`] with 8-wide vectors (one lane per candidate): the same
    /// code, so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn eval_batch_avx2(&self, cands: &[Point], out: &mut [f64]) {
        self.eval_batch_lanes(cands, out);
    }

    /// The body of [`LossEvaluator::eval_batch`], inlined into each vector width.
    #[inline(always)]
    fn eval_batch_lanes(&self, cands: &[Point], out: &mut [f64]) {
        let m = cands.len();
        if m == 0 {
            return;
        }
        let (q, n) = (self.q, self.n);
        if q == 0 {
            self.eval_batch_v0(cands, out);
            return;
        }
        // Candidates (and their edges) as lanes; unused lanes repeat the last candidate and
        // are ignored.
        let lane = |c: usize| cands[c.min(m - 1)];
        let v0 = self.fixed[0];
        let cx: [f32; BATCH] = std::array::from_fn(|c| lane(c)[0]);
        let cy: [f32; BATCH] = std::array::from_fn(|c| lane(c)[1]);
        let cz: [f32; BATCH] = std::array::from_fn(|c| lane(c)[2]);
        let edges: [Edge; BATCH] = std::array::from_fn(|c| Edge::new(&v0, &lane(c)));
        let ex: [f32; BATCH] = std::array::from_fn(|c| edges[c].e[0]);
        let ey: [f32; BATCH] = std::array::from_fn(|c| edges[c].e[1]);
        let ez: [f32; BATCH] = std::array::from_fn(|c| edges[c].e[2]);
        let il: [f32; BATCH] = std::array::from_fn(|c| edges[c].inv_len2);
        let jq = (q - 1) as u8;
        let mut accs = [self.base; BATCH];
        let rows = self.pts.iter().zip(&self.other_v).zip(&self.other_e);
        for ((p, &(dv2, iv)), &(de2, je)) in rows {
            let (wx, wy, wz) = (p[0] - v0[0], p[1] - v0[1], p[2] - v0[2]);
            let mut r = [0f32; BATCH];
            let mut owner = [0u8; BATCH];
            // Every lane's body is branch-free (`|` and `&`, selects), so it is one vector.
            for c in 0..BATCH {
                // The candidate as a vertex (as `d2`), ties to the lower index.
                let (dx, dy, dz) = (p[0] - cx[c], p[1] - cy[c], p[2] - cz[c]);
                let d = dx * dx + dy * dy + dz * dz;
                let take = (d < dv2) | ((d == dv2) & (q < iv as usize));
                let sv = if take { d } else { dv2 };
                let ov = if take { q as u8 } else { iv };
                // Its edge.
                let de = inside_selected([wx, wy, wz], [ex[c], ey[c], ez[c]], il[c]);
                let take = (de < de2) | ((de == de2) & de.is_finite() & (jq < je));
                let se = if take { de } else { de2 };
                let oe = if take { jq } else { je };
                (r[c], owner[c]) = owner_lane(n, sv, ov, se, oe);
            }
            add_lanes(&mut accs, m, &r, &owner);
        }
        self.combine_lanes(&accs, cands, out);
    }

    /// `eval_batch` for v0: every edge moves with it (edge j runs from the candidate to v_{j+1}).
    #[inline(always)]
    fn eval_batch_v0(&self, cands: &[Point], out: &mut [f64]) {
        let (m, n) = (cands.len(), self.n);
        // As in `eval_batch`: unused lanes repeat the last candidate.
        let lane = |c: usize| cands[c.min(m - 1)];
        let ax: [f32; BATCH] = std::array::from_fn(|c| lane(c)[0]);
        let ay: [f32; BATCH] = std::array::from_fn(|c| lane(c)[1]);
        let az: [f32; BATCH] = std::array::from_fn(|c| lane(c)[2]);
        // Per edge j and lane c: direction and inverse squared length, as `Edge::new`.
        let mut ex = [[0f32; BATCH]; MAX_VERTICES];
        let mut ey = [[0f32; BATCH]; MAX_VERTICES];
        let mut ez = [[0f32; BATCH]; MAX_VERTICES];
        let mut il = [[0f32; BATCH]; MAX_VERTICES];
        for j in 0..n {
            for c in 0..BATCH {
                let e = Edge::new(&lane(c), &self.fixed[j + 1]);
                (ex[j][c], ey[j][c], ez[j][c], il[j][c]) = (e.e[0], e.e[1], e.e[2], e.inv_len2);
            }
        }
        let mut accs = [self.base; BATCH];
        for (p, &(dv2, iv)) in self.pts.iter().zip(&self.other_v) {
            let mut sv = [0f32; BATCH];
            let mut ov = [0u8; BATCH];
            let mut se = [f32::INFINITY; BATCH];
            let mut oe = [0u8; BATCH];
            let (mut wx, mut wy, mut wz) = ([0f32; BATCH], [0f32; BATCH], [0f32; BATCH]);
            for c in 0..BATCH {
                (wx[c], wy[c], wz[c]) = (p[0] - ax[c], p[1] - ay[c], p[2] - az[c]);
                // v0 has the lowest index, so it wins exact ties.
                let d = wx[c] * wx[c] + wy[c] * wy[c] + wz[c] * wz[c];
                let take = d <= dv2;
                sv[c] = if take { d } else { dv2 };
                ov[c] = if take { 0 } else { iv };
            }
            for j in 0..n {
                let (ex, ey, ez, il) = (&ex[j], &ey[j], &ez[j], &il[j]);
                for c in 0..BATCH {
                    let de = inside_selected([wx[c], wy[c], wz[c]], [ex[c], ey[c], ez[c]], il[c]);
                    // The first nearest edge wins exact ties, as in `nearest`.
                    let take = de < se[c];
                    se[c] = if take { de } else { se[c] };
                    oe[c] = if take { j as u8 } else { oe[c] };
                }
            }
            let mut r = [0f32; BATCH];
            let mut owner = [0u8; BATCH];
            for c in 0..BATCH {
                (r[c], owner[c]) = owner_lane(n, sv[c], ov[c], se[c], oe[c]);
            }
            add_lanes(&mut accs, m, &r, &owner);
        }
        self.combine_lanes(&accs, cands, out);
    }

    /// The totals of a batch from its lanes' sums.
    fn combine_lanes(&self, accs: &[[Acc; 2 * MAX_VERTICES]], cands: &[Point], out: &mut [f64]) {
        for (c, cand) in cands.iter().enumerate() {
            let mut verts = self.fixed.clone();
            verts[self.q] = *cand;
            out[c] = combine(&accs[c], self.n, self.z, eta(&verts)).0;
        }
    }

    /// The total loss with v_q moved to `cand` (the prepared cloud, `q` and vertex set).
    pub fn eval(&self, cand: Point) -> f64 {
        let (q, n) = (self.q, self.n);
        let mut verts = self.fixed.clone();
        verts[q] = cand;
        let mut accs = self.base;
        let rows = self.pts.iter().zip(&self.other_v).zip(&self.other_e);
        if q == 0 {
            let edges: heapless::Vec<Edge, MAX_VERTICES> =
                (0..n).map(|j| Edge::new(&cand, &verts[j + 1])).collect();
            for ((p, &(mut dv2, mut iv)), _) in rows {
                let d = d2(p, &cand);
                // v0 has the lowest index, so it wins exact ties.
                if d <= dv2 {
                    (dv2, iv) = (d, 0);
                }
                let (mut de2, mut je) = (f32::INFINITY, 0);
                for (j, e) in edges.iter().enumerate() {
                    let d = e.dist2_inside(p);
                    if d < de2 {
                        (de2, je) = (d, j);
                    }
                }
                assign(&mut accs, n, dv2, iv as usize, de2, je);
            }
        } else {
            let edge = Edge::new(&verts[0], &cand);
            let jq = q - 1;
            for ((p, &(mut dv2, mut iv)), &(mut de2, mut je)) in rows {
                let d = d2(p, &cand);
                if d < dv2 || (d == dv2 && q < iv as usize) {
                    (dv2, iv) = (d, q as u8);
                }
                let d = edge.dist2_inside(p);
                if d < de2 || (d == de2 && d.is_finite() && jq < je as usize) {
                    (de2, je) = (d, jq as u8);
                }
                assign(&mut accs, n, dv2, iv as usize, de2, je as usize);
            }
        }
        combine(&accs, n, self.z, eta(&verts)).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-5;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < EPS * (1.0 + b.abs())
    }

    /// A hand-computed BL1 graph: v0 at the origin, v1 stem down 10 mm, v2 and v3 at +-45
    /// degrees upwards (an obtuse pair: 90 degrees apart, both obtuse to the stem).
    fn graph() -> Vec<Point> {
        vec![
            [0.0, 0.0, 0.0],
            [0.0, -0.01, 0.0],
            [0.01, 0.01, 0.0],
            [-0.01, 0.01, 0.0],
        ]
    }

    #[test]
    fn hand_computed_terms() {
        // Points: one on v0 (d = 0), one 1 mm off v0 diagonally-below (nearest v0, foot outside
        // every edge interior... see below), two beside the stem edge (1 and 3 mm off it), one
        // on v2 exactly, one 2 mm beyond v1 on the stem line (foot past the end: v1's).
        let pts: Vec<Point> = vec![
            [0.0, 0.0, 0.0],      // v0, d=0
            [0.0, 0.0, 0.001],    // above v0 in z: feet t=0 on all edges -> v0, d=1mm
            [0.001, -0.005, 0.0], // stem edge, d=1mm (vertex dist ~5.1mm)
            [0.003, -0.004, 0.0], // stem edge, d=3mm (v0 dist 5mm, v1 dist ~6.7mm)
            [0.01, 0.01, 0.0],    // on v2, d=0
            [0.0, -0.012, 0.0],   // beyond v1: v1's, d=2mm
        ];
        let l = loss(&pts, &graph()).unwrap();
        let z = 6.0;
        // v0 set {0, 1mm}: mu = 0.5mm, sigma = 0.5mm.
        assert!(close(l.ls, 0.001), "{l:?}");
        // v1 set {2mm}: mu 2mm sigma 0, lambda = 1/6; v2 set {0}: 0; v3 empty.
        assert!(close(l.lv, 1.0 / z * 0.002), "{l:?}");
        // stem edge {1mm, 3mm}: mu 2mm, sigma 1mm, lambda = (1 + 2/6)^2.
        assert!(close(l.le, (1.0 + 2.0 / z).powi(2) * 0.003), "{l:?}");
        assert_eq!(l.vertex_sets.as_slice(), &[2, 1, 1, 0]);
        assert_eq!(l.edge_sets.as_slice(), &[2, 0, 0]);
        // Angles: stem-v2 135, stem-v3 135, v2-v3 90: no acute angle -> 0.01; lengths
        // 10, 14.1, 14.1 mm -> ratio 0.8 -> 0.
        assert_eq!((l.eta_angle, l.eta_length), (0.01, 0.0));
        assert!(close(l.total, 1.01 * (l.ls + l.lv + l.le)));
    }

    #[test]
    fn eta_cases() {
        let o = [0.0, 0.0, 0.0];
        // One acute of three (1/3 < 0.35) -> 0.01: v2, v3 60 degrees apart, both obtuse to stem.
        let a60 = 30f32.to_radians();
        let g = [
            o,
            [0.0, -0.01, 0.0],
            [a60.sin() * 0.01, a60.cos() * 0.01, 0.0],
            [-a60.sin() * 0.01, a60.cos() * 0.01, 0.0],
        ];
        assert_eq!(eta(&g), (0.01, 0.0));
        // Two acute of three (>= 0.35, < 0.7) -> 0.1: v3 acute to both stem and v2.
        let g = [o, [0.0, -0.01, 0.0], [0.01, 0.0, 0.0], [0.01, -0.01, 0.001]];
        assert_eq!(eta(&g).0, 0.1);
        // All acute -> 5.
        let g = [o, [0.01, 0.0, 0.0], [0.01, 0.002, 0.0], [0.01, 0.0, 0.003]];
        assert_eq!(eta(&g).0, 5.0);
        // Smallest angle under 10 degrees -> 5, even with few acute angles.
        let g = [o, [0.0, -0.01, 0.0], [0.01, 0.0, 0.0], [0.01, 0.001, 0.0]];
        assert_eq!(eta(&g).0, 5.0);
        // Shortest edge at or under 0.2 of the mean -> eta_length 5.
        let g = [
            o,
            [0.0, -0.02, 0.0],
            [0.02, 0.01, 0.0],
            [-0.001, 0.0005, 0.0],
        ];
        assert_eq!(eta(&g).1, 5.0);
        // Zero-length edge: both worst.
        let g = [o, o, [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]];
        assert_eq!(eta(&g), (5.0, 5.0));
    }

    #[test]
    fn tie_tolerance_gives_the_point_under_a_vertex_to_the_vertex() {
        // A point exactly on v1, and v1 the end of the stem edge: the vertex owns it.
        let g = graph();
        let l = loss(&[g[1]], &g).unwrap();
        assert_eq!(l.vertex_sets[1], 1);
        // A point 1e-7 m nearer to the stem edge than to v0... never beats by 1e-6: v0 wins.
        let p = [0.0, -0.0000004, 0.0000001];
        let l = loss(&[p], &g).unwrap();
        assert_eq!(l.vertex_sets[0], 1, "{l:?}");
    }

    #[test]
    fn bad_vertex_sets() {
        assert_eq!(
            loss(&[], &graph()[..2]).unwrap_err(),
            LossError::VertexCount(2)
        );
        let mut g = graph();
        g[2][1] = f32::NAN;
        assert_eq!(loss(&[], &g).unwrap_err(), LossError::NonFiniteVertex(2));
        assert_eq!(loss(&[], &graph()).unwrap().total, 0.0);
    }

    /// A curve of `len` points through a 4 x 6 x 1 cm box.
    fn curve(len: usize) -> Vec<Point> {
        (0..len)
            .map(|i| {
                let t = i as f32 * 0.618;
                [
                    (t * 1.3).sin() * 0.02,
                    (t * 0.7).cos() * 0.03,
                    0.3 + (t * 2.1).sin() * 0.004,
                ]
            })
            .collect()
    }

    /// The 8 nearest candidates of `v` (not itself) and their radius, as the search takes them.
    fn nearest_eight(pts: &[Point], v: &Point) -> (Vec<usize>, f32) {
        let mut near: Vec<usize> = (0..pts.len()).collect();
        near.sort_by(|&a, &b| d2(&pts[a], v).total_cmp(&d2(&pts[b], v)));
        let cands = near[1..9].to_vec();
        let radius = d2(&pts[cands[7]], v).sqrt();
        (cands, radius)
    }

    /// The dispatched code (8-wide AVX2 on an x86_64 that has it) and the portable code
    /// take the same decisions and give the same sums, bit for bit; a cloud that is not a
    /// whole number of lanes included.
    #[test]
    fn vector_widths_agree_bit_for_bit() {
        let pts = curve(403);
        for n in [2usize, 3, 4, 7] {
            let verts: Vec<Point> = (0..=n).map(|i| pts[i * 41 % pts.len()]).collect();
            for q in 0..=n {
                let (cands, radius) = nearest_eight(&pts, &verts[q]);
                let (mut a, mut b) = (LossEvaluator::new(), LossEvaluator::new());
                a.prepare_within(&pts, &verts, q, radius);
                b.prepare_within_lanes(&pts, &verts, q, radius);
                assert_eq!(a.pts, b.pts, "n={n} q={q}");
                assert_eq!(a.other_v, b.other_v, "n={n} q={q}");
                assert_eq!(a.other_e, b.other_e, "n={n} q={q}");
                assert_eq!(
                    format!("{:?}", a.base),
                    format!("{:?}", b.base),
                    "n={n} q={q}"
                );
                let batch: Vec<Point> = cands.iter().map(|&c| pts[c]).collect();
                for m in [8, 5] {
                    let (mut oa, mut ob) = ([0f64; BATCH], [0f64; BATCH]);
                    a.eval_batch(&batch[..m], &mut oa);
                    b.eval_batch_lanes(&batch[..m], &mut ob);
                    for c in 0..m {
                        assert_eq!(oa[c].to_bits(), ob[c].to_bits(), "n={n} q={q} c={c}");
                    }
                }
            }
        }
    }

    #[test]
    fn fast_evaluator_equals_full_loss() {
        // 403: the last lanes of the bounded pass hold fewer points.
        for pts in [curve(400), curve(403)] {
            fast_evaluator_equals_full_loss_on(&pts);
        }
    }

    fn fast_evaluator_equals_full_loss_on(pts: &[Point]) {
        for n in [2usize, 3, 4, 7] {
            let mut verts: Vec<Point> = (0..=n).map(|i| pts[i * 37 % pts.len()]).collect();
            let mut ev = LossEvaluator::new();
            for q in 0..=n {
                ev.prepare(pts, &verts, q);
                for c in [5usize, 77, 150, 301, i_of(pts, &verts[q])] {
                    let mut vs = verts.clone();
                    vs[q] = pts[c];
                    let full = loss(pts, &vs).unwrap().total;
                    let fast = ev.eval(pts[c]);
                    assert_eq!(full.to_bits(), fast.to_bits(), "n={n} q={q} c={c}");
                }
                // Bounded to the 8 nearest candidates: the same values up to the order of the
                // sums, and fewer points visited.
                let (cands, radius) = nearest_eight(pts, &verts[q]);
                let cands = &cands[..];
                ev.prepare_within(pts, &verts, q, radius);
                assert!(
                    q == 0 || ev.affected() < pts.len(),
                    "n={n} q={q}: nothing bounded"
                );
                // A batch of the same candidates: each equal to its own evaluation, bit for bit.
                let batch: Vec<Point> = cands.iter().map(|&c| pts[c]).collect();
                let mut out = [0f64; BATCH];
                ev.eval_batch(&batch, &mut out);
                for (b, &c) in cands.iter().enumerate() {
                    assert_eq!(
                        out[b].to_bits(),
                        ev.eval(pts[c]).to_bits(),
                        "n={n} q={q} c={c}"
                    );
                }
                ev.eval_batch(&batch[..3], &mut out);
                assert_eq!(
                    out[2].to_bits(),
                    ev.eval(batch[2]).to_bits(),
                    "a short batch"
                );
                for &c in cands {
                    let mut vs = verts.clone();
                    vs[q] = pts[c];
                    let full = loss(pts, &vs).unwrap().total;
                    let fast = ev.eval(pts[c]);
                    assert!(
                        (full - fast).abs() <= 1e-12 * full.abs(),
                        "n={n} q={q} c={c}: {full} vs {fast}"
                    );
                }
                verts[q] = pts[(q * 91 + 13) % pts.len()];
            }
        }
    }

    fn i_of(pts: &[Point], p: &Point) -> usize {
        pts.iter().position(|x| x == p).unwrap()
    }
}
