//! Initial vertex sets of the search.
//!
//! The paper "selects vertices from the pointcloud at equal spacing" and loses its 10 % to
//! local optima from that start. [`Init::Paper`] reproduces it read as points at equal index
//! spacing in the cloud's canonical voxel order, [`Init::PaperAxis`] read as points at equal
//! steps along the cloud's principal axis. The others are ours, measured in
//! `docs/pose.md`: [`Init::Geodesic`] (the best single start), [`Init::Tips`], [`Init::Axis`],
//! and the estimator's [`Init::Hypotheses`] over them (the default). Every start is a
//! function of the point set alone (ties broken by coordinates or canonical index), so
//! shuffled clouds start alike.

use super::pca::Axes;
use super::search::VertexIndices;
use crate::cloud::{Point, dist2};

/// How to choose the initial vertex set(s).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Init {
    /// The paper's, read as equal spacing in the cloud's point order: one start.
    Paper,
    /// The paper's, read as equal spacing along the cloud's principal axis: the points
    /// nearest n + 1 equal steps of the cloud's extent along its first axis, given the roles
    /// their places suggest (v1, the stem's end, at one end; v0, the bifurcation, one step
    /// in; the tips beyond); each end tried as the stem's (the lower loss wins).
    #[value(name = "paper-axis")]
    #[serde(rename = "paper-axis")]
    PaperAxis,
    /// Ours: along the principal axis, both orientations.
    Axis,
    /// Ours: the cloud's extremities (farthest-point sampling) as stem, bud and leaf tips,
    /// v0 at the point nearest all tips (Euclidean).
    Tips,
    /// Ours: along the surface: v1 at the lowest point along `up`, the other tips by
    /// farthest-point sampling of geodesic distance on a 5 mm neighbour graph, v0 the
    /// geodesic median of the tips (the junction of a star-shaped cloud).
    Geodesic,
    /// Ours: every start above (geodesic, tips, axis both ways); the lowest final loss wins.
    Multi,
    /// Ours: up to three hypotheses (geodesic rooted at the lowest point, tips, then the
    /// geodesic again with spare arms, [`crate::pose::PoseParams::spare_arms`]), each searched
    /// and refined to a pose, tried in that order until one's stem is confidently supported
    /// by the cloud; the best supported wins ([`crate::pose::refine::stem_support`]).
    /// Handled by the estimator.
    Hypotheses,
}

impl Init {
    /// Whether this is one of the paper's starts (no stem choice or stem support after it).
    pub fn is_paper(self) -> bool {
        matches!(self, Init::Paper | Init::PaperAxis)
    }
}

/// Most initial sets one search may get (`Multi`: geodesic, tips and axis both ways).
pub const MAX_STARTS: usize = 4;
/// Most tips the geodesic start handles (n <= 5: BL1 and BL2, each with a spare arm); larger
/// graphs use `Tips`.
const GEO_TIPS: usize = 5;
/// Fraction of the axis extent, from the stem end, where v0 starts.
const V0_FRACTION: f64 = 0.35;

/// The initial sets for a cloud of at least n + 1 distinct points; `up` is world-up in the
/// camera frame (or zero), see [`Geodesic::start`]; `geo` is scratch.
pub fn initial_sets(
    cloud: &[Point],
    axes: &Axes,
    n: usize,
    init: Init,
    up: [f64; 3],
    geo: &mut Geodesic,
) -> heapless::Vec<VertexIndices, MAX_STARTS> {
    let mut out = heapless::Vec::new();
    let z = cloud.len();
    match init {
        Init::Paper => {
            let _ = out.push((0..=n).map(|i| (i * z / (n + 1)) as u32).collect());
        }
        Init::PaperAxis => {
            for sign in [1.0, -1.0] {
                let _ = out.push(equal_steps_along_axis(cloud, axes, n, sign));
            }
        }
        Init::Axis => {
            for sign in [1.0, -1.0] {
                let _ = out.push(axis_start(cloud, axes, n, sign));
            }
        }
        Init::Tips => tips_starts(cloud, axes, n, &mut out),
        // The estimator runs the hypotheses one by one; alone, this is the geodesic start.
        Init::Hypotheses => return initial_sets(cloud, axes, n, Init::Geodesic, up, geo),
        Init::Geodesic => {
            if let Some(v) = geo.start(cloud, n, up) {
                let _ = out.push(v);
            } else {
                tips_starts(cloud, axes, n, &mut out);
            }
        }
        Init::Multi => {
            if let Some(v) = geo.start(cloud, n, up) {
                let _ = out.push(v);
            }
            tips_starts(cloud, axes, n, &mut out);
            for sign in [1.0, -1.0] {
                let _ = out.push(axis_start(cloud, axes, n, sign));
            }
        }
    }
    out
}

/// Neighbour radius of the geodesic graph, metres: a voxel diagonal (2.4 mm) plus holes.
const GRAPH_RADIUS_M: f32 = 0.005;

/// Geodesic distances on the cloud's neighbour graph, with buffers reused.
#[derive(Debug, Default, Clone)]
pub struct Geodesic {
    /// Fingerprint of the cloud the graph was built for.
    built: Option<u64>,
    grid: crate::cloud::grid::CellGrid,
    offsets: Vec<u32>,
    edges: Vec<(u32, f32)>,
    /// Build scratch: each edge once (its squared length), and each row's fill position.
    pairs: Vec<(u32, u32, f32)>,
    cursor: Vec<u32>,
    dist: Vec<[f32; GEO_TIPS]>,
    heap: NodeHeap,
    /// Distances of the runs already made on the built graph, by source: the hypotheses'
    /// starts on one cloud share sources (the spare-arm start's first tips are the rooted
    /// start's), and a run from the same source gives the same distances.
    runs: Vec<(u32, Vec<f32>)>,
    /// How many entries of `runs` belong to the built graph (the rest are spare buffers).
    runs_valid: usize,
}

impl Geodesic {
    /// The neighbour graph in compressed rows. A cell grid of half the radius proposes the
    /// candidates (the 125 cells around each point); the edge test is the f32
    /// `0 < d^2 <= r^2` on the point pair, so the graph does not depend on the grid.
    fn build(&mut self, cloud: &[Point]) {
        let r = GRAPH_RADIUS_M;
        self.grid.build(cloud, f64::from(r) / 2.0);
        // Each pair once (`for_each_later_candidate_within`), counted into both rows'
        // degrees, then scattered into the rows. Dijkstra's distances do not depend on the
        // order of a row's edges, only on the set.
        self.pairs.clear();
        self.offsets.clear();
        self.offsets.resize(cloud.len() + 1, 0);
        // A quarter or so of the candidates are edges, at random: the test is branch-free
        // (`push_if`; the squared length kept, its root taken once per edge below).
        for (i, p) in cloud.iter().enumerate() {
            let (pairs, offsets) = (&mut self.pairs, &mut self.offsets);
            let mut degree = 0;
            self.grid.for_each_later_candidate_within(i, 2, |j, q| {
                let d = dist2(p, q);
                let edge = (d <= r * r) & (d > 0.0);
                crate::cloud::push_if(pairs, (i as u32, j, d), edge);
                degree += u32::from(edge);
                offsets[j as usize + 1] += u32::from(edge);
            });
            offsets[i + 1] += degree;
        }
        for i in 0..cloud.len() {
            self.offsets[i + 1] += self.offsets[i];
        }
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.offsets[..cloud.len()]);
        self.edges.clear();
        self.edges.resize(self.pairs.len() * 2, (0, 0.0));
        for &(i, j, d) in &self.pairs {
            let w = d.sqrt();
            for (a, b) in [(i, j), (j, i)] {
                let at = &mut self.cursor[a as usize];
                self.edges[*at as usize] = (b, w);
                *at += 1;
            }
        }
    }

    /// Dijkstra from `src` into slot `slot` of `dist` (infinity where unreachable), or a copy
    /// of an earlier run from `src` on the same graph.
    fn run(&mut self, src: u32, slot: usize) {
        let at = match self.runs[..self.runs_valid].iter().position(|r| r.0 == src) {
            Some(at) => at,
            None => {
                if self.runs_valid == self.runs.len() {
                    self.runs.push((src, Vec::new()));
                }
                let at = self.runs_valid;
                let mut done = std::mem::take(&mut self.runs[at].1);
                self.dijkstra(src, &mut done);
                self.runs[at] = (src, done);
                self.runs_valid += 1;
                at
            }
        };
        for (d, &x) in self.dist.iter_mut().zip(&self.runs[at].1) {
            d[slot] = x;
        }
    }

    /// Distances from `src` over the graph into `dist`, one per node.
    fn dijkstra(&mut self, src: u32, dist: &mut Vec<f32>) {
        dist.clear();
        dist.resize(self.offsets.len().saturating_sub(1), f32::INFINITY);
        self.heap.reset(dist.len());
        dist[src as usize] = 0.0;
        self.heap.push_or_decrease(src, 0.0);
        while let Some((du, u)) = self.heap.pop() {
            let row = self.offsets[u as usize] as usize..self.offsets[u as usize + 1] as usize;
            for &(v, w) in &self.edges[row] {
                let nd = du + w;
                let dv = &mut dist[v as usize];
                if nd < *dv {
                    *dv = nd;
                    self.heap.push_or_decrease(v, nd);
                }
            }
        }
    }

    /// v0 and n tips, or None when the graph is too broken to tell (then Euclidean tips).
    ///
    /// The first tip is the stem's end: the lowest point along `up` (a short stem's end is
    /// often not among the first extremities of a cloud whose leaf has wide corners); with a
    /// zero `up`, the point farthest from the graph's best-connected point. The others follow
    /// by farthest-point sampling of geodesic distance; v0 is the geodesic median of the tips.
    pub fn start(&mut self, cloud: &[Point], n: usize, up: [f64; 3]) -> Option<VertexIndices> {
        if n > GEO_TIPS || cloud.len() < n + 1 {
            return None;
        }
        // Starts on the same cloud (the estimator's hypotheses) share one graph.
        let print = crate::cloud::fingerprint(cloud);
        if self.built != Some(print) {
            self.build(cloud);
            self.built = Some(print);
            self.runs_valid = 0;
        }
        self.dist.clear();
        self.dist.resize(cloud.len(), [f32::INFINITY; GEO_TIPS]);
        let far = |dist: &[[f32; GEO_TIPS]], score: &dyn Fn(&[f32; GEO_TIPS]) -> f32| {
            let mut best = (f32::NEG_INFINITY, u32::MAX);
            for (i, d) in dist.iter().enumerate() {
                let s = score(d);
                if s.is_finite() && s > best.0 {
                    best = (s, i as u32);
                }
            }
            best.1
        };
        let height = |i: usize| {
            let p = cloud[i];
            p[0] as f64 * up[0] + p[1] as f64 * up[1] + p[2] as f64 * up[2]
        };
        let lowest = |ok: &dyn Fn(usize) -> bool| {
            (0..cloud.len())
                .filter(|&i| ok(i))
                .min_by(|&a, &b| height(a).total_cmp(&height(b)).then(a.cmp(&b)))
        };
        let rooted = up.iter().any(|&c| c != 0.0);
        let reached = |dist: &[[f32; GEO_TIPS]]| dist.iter().filter(|d| d[0].is_finite()).count();
        // The first tip, with slot 0 holding the distances from it.
        let mut t0 = u32::MAX;
        if rooted {
            // The lowest point along `up`: the stem's end, if it is in the main component.
            if let Some(i) = lowest(&|_| true) {
                self.run(i as u32, 0);
                if 2 * reached(&self.dist) >= cloud.len() {
                    t0 = i as u32;
                }
            }
        }
        if t0 == u32::MAX {
            // The point with the most neighbours lies in the main component.
            let seed = (0..cloud.len())
                .max_by_key(|&i| (self.offsets[i + 1] - self.offsets[i], std::cmp::Reverse(i)))
                .unwrap_or(0) as u32;
            self.run(seed, 0);
            let pick = if rooted {
                let dist = &self.dist;
                lowest(&|i| dist[i][0].is_finite()).map(|i| i as u32)
            } else {
                Some(far(&self.dist, &|d| {
                    if d[0].is_finite() {
                        d[0]
                    } else {
                        f32::NEG_INFINITY
                    }
                }))
            };
            t0 = pick?;
            if t0 == u32::MAX {
                return None;
            }
            self.run(t0, 0);
        }
        let mut tips = VertexIndices::new();
        let _ = tips.push(t0);
        while tips.len() < n {
            let k = tips.len();
            let t = far(&self.dist, &|d| {
                let m = d[..k].iter().cloned().fold(f32::INFINITY, f32::min);
                if m.is_finite() { m } else { f32::NEG_INFINITY }
            });
            if t == u32::MAX || tips.contains(&t) {
                return None;
            }
            let _ = tips.push(t);
            self.run(t, k);
        }
        let v0 = far(&self.dist, &|d| {
            let s: f32 = d[..n].iter().sum();
            if s.is_finite() { -s } else { f32::NEG_INFINITY }
        });
        if v0 == u32::MAX || tips.contains(&v0) {
            return None;
        }
        let mut v = VertexIndices::new();
        let _ = v.push(v0);
        v.extend(tips.iter().copied());
        Some(v)
    }
}

/// Dijkstra's queue: a binary min-heap of nodes with decrease-key (each node at most once,
/// so a run pops each reached node exactly once). Ordered by (distance, node): non-negative
/// f32 distances order like their bits, so a key is one u64 and ties go to the lower index.
#[derive(Debug, Default, Clone)]
struct NodeHeap {
    keys: Vec<u64>,
    /// Position of each node in `keys`, or `u32::MAX` when not queued.
    pos: Vec<u32>,
}

impl NodeHeap {
    fn reset(&mut self, nodes: usize) {
        self.keys.clear();
        self.pos.clear();
        self.pos.resize(nodes, u32::MAX);
    }

    fn key(dist: f32, node: u32) -> u64 {
        (u64::from(dist.to_bits()) << 32) | u64::from(node)
    }

    /// Queues `node` at `dist`, or lowers its queued distance to `dist` (never raises it).
    fn push_or_decrease(&mut self, node: u32, dist: f32) {
        let key = Self::key(dist, node);
        let at = match self.pos[node as usize] {
            u32::MAX => {
                self.keys.push(key);
                self.keys.len() - 1
            }
            p => p as usize,
        };
        self.sift_up(at, key);
    }

    fn pop(&mut self) -> Option<(f32, u32)> {
        let top = *self.keys.first()?;
        let last = self.keys.pop().expect("non-empty");
        self.pos[(top & 0xffff_ffff) as usize] = u32::MAX;
        if !self.keys.is_empty() {
            self.sift_down(0, last);
        }
        Some((
            f32::from_bits((top >> 32) as u32),
            (top & 0xffff_ffff) as u32,
        ))
    }

    fn place(&mut self, at: usize, key: u64) {
        self.keys[at] = key;
        self.pos[(key & 0xffff_ffff) as usize] = at as u32;
    }

    fn sift_up(&mut self, mut at: usize, key: u64) {
        while at > 0 {
            let parent = (at - 1) / 2;
            if self.keys[parent] <= key {
                break;
            }
            self.place(at, self.keys[parent]);
            at = parent;
        }
        self.place(at, key);
    }

    fn sift_down(&mut self, mut at: usize, key: u64) {
        let n = self.keys.len();
        loop {
            let l = 2 * at + 1;
            if l >= n {
                break;
            }
            let c = if l + 1 < n && self.keys[l + 1] < self.keys[l] {
                l + 1
            } else {
                l
            };
            if self.keys[c] >= key {
                break;
            }
            self.place(at, self.keys[c]);
            at = c;
        }
        self.place(at, key);
    }
}

/// Farthest-point sampling of n extremities (Euclidean) and their junction.
fn tips_starts(
    cloud: &[Point],
    axes: &Axes,
    n: usize,
    out: &mut heapless::Vec<VertexIndices, MAX_STARTS>,
) {
    let c = axes.centroid;
    let c = [c.x as f32, c.y as f32, c.z as f32];
    let mut tips = VertexIndices::new();
    let first = far_from(cloud, |p| dist2(p, &c));
    let _ = tips.push(first);
    while tips.len() < n {
        let t = far_from(cloud, |p| {
            tips.iter()
                .map(|&i| dist2(p, &cloud[i as usize]))
                .fold(f32::INFINITY, f32::min)
        });
        if tips.contains(&t) {
            break;
        }
        let _ = tips.push(t);
    }
    // v0: the point with the least summed distance to the tips (the junction of the arms).
    let v0 = (0..cloud.len() as u32)
        .filter(|i| !tips.contains(i))
        .min_by(|&a, &b| {
            let s = |i: u32| {
                tips.iter()
                    .map(|&t| dist2(&cloud[i as usize], &cloud[t as usize]).sqrt())
                    .sum::<f32>()
            };
            s(a).total_cmp(&s(b)).then(a.cmp(&b))
        })
        .unwrap_or(0);
    let mut v = VertexIndices::new();
    let _ = v.push(v0);
    v.extend(tips.iter().copied());
    if v.len() == n + 1 {
        let _ = out.push(v);
    }
}

fn far_from(cloud: &[Point], score: impl Fn(&Point) -> f32) -> u32 {
    let mut best = (f32::NEG_INFINITY, 0u32);
    for (i, p) in cloud.iter().enumerate() {
        let s = score(p);
        if s > best.0 {
            best = (s, i as u32);
        }
    }
    best.1
}

/// `n + 1` distinct points nearest equal steps of the cloud's extent along its first axis
/// (oriented by `sign`), from its low end to its high end (ties go to the lower index), as
/// v1, v0, v2, .., vn: the stem's end first along the axis, then the bifurcation.
fn equal_steps_along_axis(cloud: &[Point], axes: &Axes, n: usize, sign: f64) -> VertexIndices {
    let c = axes.centroid;
    let a = axes.axes[0] * sign;
    let proj = |p: &Point| {
        (p[0] as f64 - c.x) * a.x + (p[1] as f64 - c.y) * a.y + (p[2] as f64 - c.z) * a.z
    };
    let (lo, hi) = cloud
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let s = proj(p);
            (lo.min(s), hi.max(s))
        });
    let mut v = VertexIndices::new();
    for i in 0..=n {
        let target = lo + (hi - lo) * i as f64 / n as f64;
        let best = cloud
            .iter()
            .enumerate()
            .filter(|(k, _)| !v.contains(&(*k as u32)))
            .min_by(|(_, p), (_, q)| {
                (proj(p) - target)
                    .abs()
                    .total_cmp(&(proj(q) - target).abs())
            })
            .map(|(k, _)| k as u32);
        if let Some(k) = best {
            let _ = v.push(k);
        }
    }
    if v.len() > 1 {
        v.swap(0, 1);
    }
    v
}

fn axis_start(cloud: &[Point], axes: &Axes, n: usize, sign: f64) -> VertexIndices {
    let c = axes.centroid;
    let a1 = axes.axes[0] * sign;
    let a2 = axes.axes[1];
    let proj = |p: &Point, a: &nalgebra::Vector3<f64>| {
        (p[0] as f64 - c.x) * a.x + (p[1] as f64 - c.y) * a.y + (p[2] as f64 - c.z) * a.z
    };
    let (mut smin, mut smax, mut imin) = (f64::INFINITY, f64::NEG_INFINITY, 0u32);
    for (i, p) in cloud.iter().enumerate() {
        let s = proj(p, &a1);
        if s < smin {
            (smin, imin) = (s, i as u32);
        }
        smax = smax.max(s);
    }
    let range = smax - smin;
    let mut v = VertexIndices::new();
    let _ = v.push(0); // v0, set below
    let _ = v.push(imin);
    // Bud and leaf vertices: the extremes in directions fanned from the axis towards the
    // second axis (+-45 degrees for BL1), an argmax that rounding cannot reorder.
    let leaves = n - 1;
    for j in 0..leaves {
        let th = if leaves == 1 {
            0.0
        } else {
            (-45.0 + 90.0 * j as f64 / (leaves - 1) as f64).to_radians()
        };
        let d = a1 * th.cos() + a2 * th.sin();
        let mut best = (f64::NEG_INFINITY, 0u32);
        for (i, p) in cloud.iter().enumerate() {
            let s = proj(p, &d);
            if s > best.0 && !v.contains(&(i as u32)) {
                best = (s, i as u32);
            }
        }
        let _ = v.push(best.1);
    }
    // v0 on the axis between the stem end and the far end.
    let t = smin + V0_FRACTION * range;
    let target = [
        (c.x + a1.x * t) as f32,
        (c.y + a1.y * t) as f32,
        (c.z + a1.z * t) as f32,
    ];
    v[0] = nearest_free(cloud, &v[1..], &target);
    v
}

fn nearest_free(cloud: &[Point], taken: &[u32], target: &Point) -> u32 {
    let mut best = (f32::INFINITY, 0u32);
    for (i, p) in cloud.iter().enumerate() {
        let d = dist2(p, target);
        if d < best.0 && !taken.contains(&(i as u32)) {
            best = (d, i as u32);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The paper's axis reading puts the vertices at equal steps along the cloud's length,
    /// the stem's end and the bifurcation first, one start from each end.
    #[test]
    fn the_paper_axis_start_steps_evenly_along_the_cloud_from_both_ends() {
        // A line of 31 points 1 mm apart along x (shuffled order), slightly thick in y.
        let cloud: Vec<Point> = (0..31)
            .map(|i| ((i * 17) % 31) as f32)
            .map(|k| [k * 1e-3, (k as i32 % 2) as f32 * 1e-4, 0.3])
            .collect();
        let axes = super::super::pca::principal_axes(&cloud);
        let starts = initial_sets(
            &cloud,
            &axes,
            3,
            Init::PaperAxis,
            [0.0; 3],
            &mut Geodesic::default(),
        );
        assert_eq!(starts.len(), 2);
        let xs = |v: &VertexIndices| -> Vec<i32> {
            v.iter()
                .map(|&i| (cloud[i as usize][0] * 1e3).round() as i32)
                .collect()
        };
        let (a, b) = (xs(&starts[0]), xs(&starts[1]));
        let (mut fwd, mut back) = (a.clone(), b.clone());
        // Steps at 0, 10, 20, 30 mm from one end (v1 the first, v0 the second) and from the
        // other (the axis' sign is the eigen solver's).
        if fwd[1] != 0 {
            std::mem::swap(&mut fwd, &mut back);
        }
        assert_eq!(fwd, [10, 0, 20, 30], "{a:?} {b:?}");
        assert_eq!(back, [20, 30, 10, 0], "{a:?} {b:?}");
    }

    #[test]
    fn node_heap_pops_each_node_once_in_distance_order() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut heap = NodeHeap::default();
        for round in 0..20 {
            let nodes = 1 + round * 13;
            heap.reset(nodes);
            let mut best = vec![f32::INFINITY; nodes];
            for _ in 0..nodes * 3 {
                let v = rng.random_range(0..nodes);
                let d = rng.random_range(0.0f32..1.0);
                if d < best[v] {
                    best[v] = d;
                    heap.push_or_decrease(v as u32, d);
                }
            }
            let mut want: Vec<(f32, u32)> = (0..nodes as u32)
                .filter(|&v| best[v as usize].is_finite())
                .map(|v| (best[v as usize], v))
                .collect();
            want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let got: Vec<(f32, u32)> = std::iter::from_fn(|| heap.pop()).collect();
            assert_eq!(got, want, "round {round}");
        }
    }

    #[test]
    fn reused_runs_give_the_starts_of_a_fresh_graph() {
        // Three arms from a junction, so the rooted and unrooted starts share tips: the second
        // and later starts on one cloud copy earlier runs, and must match fresh ones.
        let mut cloud = Vec::new();
        for i in 1..=40 {
            let t = i as f32 * 0.0005;
            cloud.push([0.0, t, 0.3]);
            cloud.push([0.3 * t, -t, 0.3]);
            cloud.push([-t, -0.4 * t, 0.3 + 0.2 * t]);
        }
        let ups = [
            [0.0, -1.0, 0.0],
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
        ];
        let mut shared = Geodesic::default();
        for up in ups {
            let again = shared.start(&cloud, 3, up);
            let fresh = Geodesic::default().start(&cloud, 3, up);
            assert!(fresh.is_some());
            assert_eq!(again, fresh, "up {up:?}");
        }
        assert!(shared.runs_valid > 0 && shared.runs_valid < 3 * ups.len());
        // A new cloud starts from nothing.
        cloud.push([0.0, 0.021, 0.3]);
        assert_eq!(
            shared.start(&cloud, 3, ups[0]),
            Geodesic::default().start(&cloud, 3, ups[0])
        );
    }
}
